"""What the operator wants, handed from any thread to the 1 kHz loop.

The UI (or a scenario script) never computes control: it replaces the frozen
Intent in an IntentBox, validated there, and the loop picks it up at its next
tick. Replacing a reference is atomic in CPython, so the loop reads a
consistent snapshot without a lock; the lock only serialises writers.
"""

from __future__ import annotations

import dataclasses
import enum
import threading
from dataclasses import dataclass, field

import numpy as np

from control_core.errors import ConfigError
from control_core.posture import PostureMode
from control_core.tasks import Gains


class HandMode(enum.Enum):
    GUIDE = "guide"  # the hand relative to the base: a person leads the robot by the hand
    GOAL = "goal"  # the hand in the world: the operator drags its goal


@dataclass(frozen=True)
class Intent:
    """The operator's commands.

    hand_goal: (3,) m; in GUIDE mode the hand's position relative to the base in
    base axes, in GOAL mode its position in the world; None holds the hand where
    it is when the mode is entered. Gains per task; enable flags per drive group.
    hand_force_feedforward: in guide mode, the law models the estimated pull on the hand (control_core.hand_force).
    estop: every drive disabled (brakes on) until cleared.
    """

    upper_body_enabled: bool = False
    base_enabled: bool = False
    estop: bool = False
    hand_mode: HandMode = HandMode.GUIDE
    hand_goal: np.ndarray | None = None
    com_gains: Gains = field(default_factory=lambda: Gains(120.0, 22.0))
    hand_gains: Gains = field(default_factory=lambda: Gains(400.0, 40.0))
    posture_gains: Gains = field(default_factory=lambda: Gains(30.0, 11.0))
    base_damping: float = 0.5  # 1/s, damping of base translation left free by the tasks
    # Holding the base's heading: stiff (2.1 Hz, critically damped). The pull's moment about the base at the
    # ramp's foot swung a 0.7 Hz heading (20, 9) by +-3 deg, which moved the hand across the grip: a +-16 N
    # lateral pull that rocked the COM (slope-guide: COM max 6.4 -> 5.0 mm, heading within 2 deg, not 6-11).
    heading_gains: Gains = field(default_factory=lambda: Gains(180.0, 27.0))
    posture_mode: PostureMode = PostureMode.SELF_MOTION
    hand_force_feedforward: bool = True  # estimate the operator's pull on the hand and compensate it

    def __post_init__(self) -> None:
        if self.hand_goal is not None:
            goal = np.asarray(self.hand_goal, dtype=float)
            if goal.shape != (3,) or not np.all(np.isfinite(goal)) or np.any(np.abs(goal) > 1e3):
                raise ConfigError("hand_goal", self.hand_goal, "3 finite numbers, |x| <= 1000 m")
            object.__setattr__(self, "hand_goal", goal)
        if not (np.isfinite(self.base_damping) and 0.0 <= self.base_damping <= 100.0):
            raise ConfigError("base_damping", self.base_damping, "a number in [0, 100] 1/s")
        if not isinstance(self.hand_mode, HandMode):
            raise ConfigError("hand_mode", self.hand_mode, "guide or goal")
        if not isinstance(self.hand_force_feedforward, bool):
            raise ConfigError("hand_force_feedforward", self.hand_force_feedforward, "true or false")
        if not isinstance(self.posture_mode, PostureMode):
            raise ConfigError("posture_mode", self.posture_mode, "self_motion or naive")


class IntentBox:
    """Thread-safe holder of the current Intent."""

    def __init__(self, intent: Intent | None = None) -> None:
        self._intent = intent or Intent()
        self._lock = threading.Lock()

    def get(self) -> Intent:
        return self._intent

    def update(self, **changes: object) -> Intent:
        """Replace some fields; raises ConfigError (and changes nothing) if a value is invalid."""
        with self._lock:
            new = dataclasses.replace(self._intent, **changes)
            self._intent = new
            return new
