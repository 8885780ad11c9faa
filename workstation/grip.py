"""The operator's grip on the simulated hand, from a handle dragged in the browser.

In simulation, leading the robot by the hand is a force on the simulated hand: the spring-damper
of the scenarios' grip (workstation.operator.Grip, capped at 60 N) between the handle and the
hand. The controller never sees it: it estimates the pull from the drives, as it would on the
real robot. The handle's updates come from another thread (the UI's commands); the loop applies
the force each tick.

Dead man: a drag whose updates stop for DEAD_MAN_S without an end (a browser closed, a network
gone) is ended as if released. A held handle sends no updates, so a still hand is released too:
the next update grips again.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from hw_bridge.sim_world import WorldView
from workstation.errors import WorkstationError
from workstation.operator import Grip

DEAD_MAN_S = 0.25
HANDLE_RATE_TAU_S = 0.1  # s: the handle's velocity is its updates' rate, low-passed (updates come at ~30-60 Hz)
MAX_REACH_M = 1.0  # the handle may be at most this far from the hand (a farther one is a UI error)


class _Held(NamedTuple):
    point: np.ndarray  # (3,) m
    velocity: np.ndarray  # (3,) m/s
    time_s: float  # clock() of the update


class HandGrip:
    """The handle's grip on `world`'s hand. hold() / release() from any thread, apply() in the loop."""

    def __init__(self, world: WorldView, grip: Grip | None = None, clock: Callable[[], float] = time.monotonic):
        self.world = world
        self.grip = grip or Grip()
        self.clock = clock
        self._held: _Held | None = None  # replaced whole: the loop reads one consistent value
        self.force = np.zeros(3)  # N, applied at the last apply()
        self.released_by_dead_man = 0  # how many drags the dead man ended

    @property
    def point(self) -> np.ndarray | None:
        """The handle (3,) m while gripped, else None."""
        held = self._held
        return None if held is None else held.point

    def hold(self, point: object) -> None:
        """The handle is at `point` (3,) m, world: grip there (a WorkstationError if it is not 3 finite
        numbers within MAX_REACH_M of the hand)."""
        p = np.array(point, dtype=float) if _is_vector(point) else None
        if p is None or p.shape != (3,) or not np.all(np.isfinite(p)):
            raise WorkstationError(f"grip point {point!r}: expected 3 finite numbers (m)")
        reach = float(np.linalg.norm(p - self.world.hand()[0]))
        if reach > MAX_REACH_M:
            raise WorkstationError(f"grip point {p.round(3).tolist()}: {reach:.2f} m from the hand, expected <= 1 m")
        now = self.clock()
        last = self._held
        velocity = np.zeros(3)
        if last is not None and now > last.time_s:
            weight = 1.0 - math.exp(-(now - last.time_s) / HANDLE_RATE_TAU_S)
            velocity = last.velocity + weight * ((p - last.point) / (now - last.time_s) - last.velocity)
        self._held = _Held(p, velocity, now)

    def release(self) -> None:
        """End the pull (the handle let go)."""
        self._held = None

    def apply(self) -> None:
        """The loop's tick: the grip's force on the hand, or none once released or stale."""
        held = self._held
        if held is not None and self.clock() - held.time_s > DEAD_MAN_S:
            self._held = held = None
            self.released_by_dead_man += 1
        if held is None:
            if self.force.any():
                self.force = np.zeros(3)
                self.world.apply_hand_force(self.force)
            return
        self.force = self.grip.force(held.point, held.velocity, *self.world.hand())
        self.world.apply_hand_force(self.force)


def _is_vector(value: object) -> bool:
    return isinstance(value, (list, tuple, np.ndarray)) and all(
        isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool) for x in value
    )
