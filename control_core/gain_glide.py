"""Gains that glide: a task's gains move to new values through a first-order step each tick, never at once.

GainGlide holds the targets worked out for one key (the intent's gains, the hand mode, whether the base is
parked) and steps only the gains not yet on theirs: a glide lasts about a second, and the rest of the time
a tick costs one comparison of keys.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any

from control_core.tasks import MAX_KP, MAX_KV, Gains

# (owner, attribute, kp, kv): the gains `getattr(owner, attribute)` glide to (kp, kv).
GainTarget = tuple[object, str, float, float]


def glided(gains: Gains, kp: float, kv: float, alpha: float) -> Gains:
    """One first-order step of weight alpha from gains toward (kp, kv), landing on them once within 1e-9.

    (A first-order glide never arrives: without the landing, every tick would build new Gains.)"""
    if gains.kp == kp and gains.kv == kv:
        return gains
    if abs(gains.kp - kp) <= 1e-9 * (1.0 + abs(kp)) and abs(gains.kv - kv) <= 1e-9 * (1.0 + abs(kv)):
        return Gains(kp, kv)
    return Gains(gains.kp + alpha * (kp - gains.kp), gains.kv + alpha * (kv - gains.kv))


def scaled(gains: Gains, factors: tuple[float, float]) -> tuple[float, float]:
    """(kp, kv) of gains times factors, capped at what a task accepts: an operator's valid gain scaled
    past the cap would otherwise be refused by the task in the middle of a tick, a ConfigError that
    would stop the loop."""
    return min(factors[0] * gains.kp, MAX_KP), min(factors[1] * gains.kv, MAX_KV)


class GainGlide:
    """Glides owners' gains to the targets of the current key. alpha: the first-order weight a tick."""

    def __init__(self, alpha: float) -> None:
        self.alpha = alpha
        self._key: Hashable | None = None
        self._gliding: list[GainTarget] = []

    def step(self, key: Hashable, targets: Callable[..., list[GainTarget]], *args: Any) -> None:
        """One tick: `targets(*args)` is worked out again only when `key` changes; every gain not yet on its
        target takes one step toward it."""
        if key != self._key:
            self._key = key
            self._gliding = targets(*args)
        if self._gliding:
            still = []
            for owner, name, kp, kv in self._gliding:
                new = glided(getattr(owner, name), kp, kv, self.alpha)
                setattr(owner, name, new)
                if new.kp != kp or new.kv != kv:
                    still.append((owner, name, kp, kv))
            self._gliding = still
