"""What the operator wants, handed from any thread to the 1 kHz loop.

The UI (or a scenario script) never computes control: it replaces the frozen
Intent in an IntentBox, validated there, and the loop picks it up at its next
tick. Replacing a reference is atomic in CPython, so the loop reads a
consistent snapshot without a lock; the lock only serialises writers.

Every tunable scalar of the intent is declared once in FIELDS (key, unit,
range, default): the Intent's defaults and validation and the UI's sliders are
all generated from that table, so a range is never written twice.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from control_core.errors import ConfigError
from control_core.posture import PostureMode
from control_core.tasks import Gains


class HandMode(enum.Enum):
    """How the hand is led."""

    GUIDE = "guide"  # the hand relative to the base: a person leads the robot by the hand
    GOAL = "goal"  # the hand in the world: the operator drags its goal


@dataclass(frozen=True)
class FieldSpec:
    """One tunable scalar of the intent: key ("com.kp"), label, unit, accepted range [low, high], default."""

    key: str
    label: str
    unit: str
    low: float
    high: float
    default: float

    def check(self, value: object) -> float:
        """The value as a float, or a ConfigError naming it and the range."""
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if not (ok and self.low <= value <= self.high):
            raise ConfigError(self.key, value, f"a finite number in [{self.low:g}, {self.high:g}] {self.unit}")
        return float(value)


def _gain_specs(task: str, label: str, kp: tuple[float, float], kv: tuple[float, float]) -> tuple[FieldSpec, ...]:
    """kp = (high, default) in 1/s^2, kv = (high, default) in 1/s."""
    return (
        FieldSpec(f"{task}.kp", f"{label} kp", "1/s^2", 0.0, kp[0], kp[1]),
        FieldSpec(f"{task}.kv", f"{label} kv", "1/s", 0.0, kv[0], kv[1]),
    )


# The tasks' gains as the operator sets them (the core scales some per mode: control_core.core). Heading:
# stiff (2.1 Hz, critically damped): the pull's moment about the base at the ramp's foot swung a 0.7 Hz
# heading (20, 9) by +-3 deg, which moved the hand across the grip and rocked the COM.
FIELDS: tuple[FieldSpec, ...] = (
    *_gain_specs("com", "COM", (1000.0, 120.0), (100.0, 22.0)),
    *_gain_specs("hand", "hand", (2000.0, 400.0), (200.0, 40.0)),
    *_gain_specs("posture", "posture", (300.0, 30.0), (60.0, 11.0)),
    *_gain_specs("heading", "heading", (1000.0, 180.0), (100.0, 27.0)),
    FieldSpec("base.damping", "base damping", "1/s", 0.0, 10.0, 0.5),
)
FIELD = {spec.key: spec for spec in FIELDS}
GAIN_TASKS = ("com", "hand", "posture", "heading")  # each has an Intent field <task>_gains


def _default_gains(task: str) -> Gains:
    return Gains(FIELD[f"{task}.kp"].default, FIELD[f"{task}.kv"].default)


@dataclass(frozen=True)
class Intent:
    """The operator's commands.

    hand_goal: (3,) m, read-only; in GUIDE mode the hand's position relative to the base in
    base axes, in GOAL mode its position in the world; None holds the hand where
    it is when the mode is entered. Gains per task, base_damping (1/s): ranges in FIELDS.
    Enable flags per drive group.
    hand_force_feedforward: in guide mode, the law models the estimated pull on the hand (control_core.hand_force).
    estop: every drive disabled (brakes on) until cleared.
    seq, set_at_s, client: stamped by IntentBox.update: how many updates made it, when (time.monotonic(), s)
    and who ("" for a script).
    """

    upper_body_enabled: bool = False
    base_enabled: bool = False
    estop: bool = False
    hand_mode: HandMode = HandMode.GUIDE
    hand_goal: np.ndarray | None = None
    com_gains: Gains = field(default_factory=lambda: _default_gains("com"))
    hand_gains: Gains = field(default_factory=lambda: _default_gains("hand"))
    posture_gains: Gains = field(default_factory=lambda: _default_gains("posture"))
    heading_gains: Gains = field(default_factory=lambda: _default_gains("heading"))
    base_damping: float = FIELD["base.damping"].default
    posture_mode: PostureMode = PostureMode.SELF_MOTION
    hand_force_feedforward: bool = True  # estimate the operator's pull on the hand and compensate it
    seq: int = 0
    set_at_s: float = 0.0
    client: str = ""

    def __post_init__(self) -> None:
        if self.hand_goal is not None:
            goal = np.array(self.hand_goal, dtype=float)  # a copy: the caller's array may change later
            if goal.shape != (3,) or not np.all(np.isfinite(goal)) or np.any(np.abs(goal) > 1e3):
                raise ConfigError("hand_goal", self.hand_goal, "3 finite numbers, |x| <= 1000 m")
            goal.setflags(write=False)
            object.__setattr__(self, "hand_goal", goal)
        FIELD["base.damping"].check(self.base_damping)
        for task in GAIN_TASKS:
            gains = getattr(self, f"{task}_gains")
            if not isinstance(gains, Gains):
                raise ConfigError(f"{task}_gains", gains, "a Gains(kp, kv)")
            FIELD[f"{task}.kp"].check(gains.kp)
            FIELD[f"{task}.kv"].check(gains.kv)
        for name in ("upper_body_enabled", "base_enabled", "estop", "hand_force_feedforward"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, getattr(self, name), "true or false")
        if not isinstance(self.hand_mode, HandMode):
            raise ConfigError("hand_mode", self.hand_mode, "guide or goal")
        if not isinstance(self.posture_mode, PostureMode):
            raise ConfigError("posture_mode", self.posture_mode, "self_motion or naive")

    def value(self, key: str) -> float:
        """The value of a FIELDS key, e.g. "com.kp"."""
        task, name = _split(key)
        if task == "base":
            return self.base_damping
        return getattr(getattr(self, f"{task}_gains"), name)

    def with_values(self, values: dict[str, float]) -> dict[str, object]:
        """The Intent fields (for IntentBox.update) that set FIELDS keys to values; ConfigError if one is
        unknown or out of its range."""
        changes: dict[str, object] = {}
        for key, value in values.items():
            checked = FIELD[key].check(value) if key in FIELD else _unknown(key)
            task, name = _split(key)
            if task == "base":
                changes["base_damping"] = checked
                continue
            gains = changes.get(f"{task}_gains", getattr(self, f"{task}_gains"))
            changes[f"{task}_gains"] = dataclasses.replace(gains, **{name: checked})
        return changes


def _split(key: str) -> tuple[str, str]:
    task, _, name = key.partition(".")
    return task, name


def _unknown(key: str) -> float:
    raise ConfigError("intent field", key, f"one of {', '.join(FIELD)}")


class IntentBox:
    """Thread-safe holder of the current Intent."""

    def __init__(self, intent: Intent | None = None) -> None:
        self._intent = intent or Intent()
        self._lock = threading.Lock()

    def get(self) -> Intent:
        """The current Intent (a frozen snapshot)."""
        return self._intent

    def update(self, client: str = "", **changes: object) -> Intent:
        """Replace some fields, stamping the update (seq, time, client); raises ConfigError (and changes
        nothing) if a value is invalid."""
        with self._lock:
            return self._replace(client, changes)

    def set_values(self, values: dict[str, float], client: str = "") -> Intent:
        """Set FIELDS keys (e.g. {"com.kp": 150.0}); ConfigError, and nothing changes, if one is refused."""
        with self._lock:
            return self._replace(client, self._intent.with_values(values))

    def _replace(self, client: str, changes: dict[str, object]) -> Intent:
        stamps = {"seq": self._intent.seq + 1, "set_at_s": time.monotonic(), "client": client}
        self._intent = dataclasses.replace(self._intent, **changes, **stamps)
        return self._intent
