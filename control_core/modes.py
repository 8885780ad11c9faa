"""The mode table: for each hand mode, the controller's ordered levels while the arm is shaped and once the
whole-body law runs, and how that mode's tasks run the operator's gains. Data, read by control_core.core.

A Level names its task by role: "com", "hand" (the mode's hand task), "base", "heading", "posture". A new
task is a class in control_core.tasks and a role in these rows; ControlCore maps roles to its task objects.

Guide mode (the operator holds the hand and leads the robot by it): COM > hand > base > posture. An
operator's pull on the hand turns the base unless its heading ranks above the posture (below it, the pull's
moment turns the base by tens of degrees) and is strict, so the base level holds its heading; a hard pull
relaxes it (control_core.modifiers.lead). The COM runs
stiffer and less damped (guide_com_gains): its error to a velocity it cannot see (the base tilting over a
change of slope) is kv v / kp, and the support guard holds its corrections back at the ramp's edges.

Goal mode (the operator places a world goal): COM > hand > heading > posture > base. The posture brings the
arm back under a moving goal by driving the base, so only the heading ranks above it (the whole base level
there tips the robot at the goal's first motion; the heading below it lets the robot turn by tens of
degrees); the base level, last, only damps. The hand runs softer (goal_hand_gains): at the operator's full
gains a world goal that stops at once stops the hand, and the base with it, within 80 ms, and a wheel
unloads.

While the arm is shaped (no hand task yet, control_core.modifiers.arm_shaping), both modes run COM >
posture > base with the base's heading strict.

Where the full law would leave a wheel under its floor, the support guard (control_core.limits.support_guard)
cuts the levels' shares from the lowest up in guide mode, so the COM keeps its correction; in goal mode it
gives them one weight, since there the heading and the posture, below the hand, drive the base after the
goal and cut first they would leave the heading unheld.
"""

from __future__ import annotations

from dataclasses import dataclass

from control_core.errors import ConfigError
from control_core.intent import HandMode
from control_core.tuning import ModeSettings

ROLES = ("com", "hand", "base", "heading", "posture")


@dataclass(frozen=True)
class Level:
    """One priority level: its task's role, and for the base whether its heading is strict (held against what
    turns the base) rather than yielding like its translation."""

    role: str
    holds_heading: bool = False

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ConfigError("level role", self.role, f"one of {', '.join(ROLES)}")


@dataclass(frozen=True)
class Mode:
    """A hand mode's row. led_by_hand: the operator holds the hand (the hand goal is an offset from the base, the
    pull is estimated and fed forward, the base drives toward it, the support guard limits the load swing);
    shaping, active: the levels in priority order; com_gains, hand_gains: the (kp, kv) factors on the operator's
    gains for the COM and this mode's hand task; guard_by_level: the support guard cuts the
    levels' shares from the lowest up (control_core.limits.support_guard), else gives them one weight."""

    led_by_hand: bool
    shaping: tuple[Level, ...]
    active: tuple[Level, ...]
    com_gains: tuple[float, float]
    hand_gains: tuple[float, float]
    guard_by_level: bool

    @property
    def base_heading_held(self) -> bool:
        """The base level of the active row holds the heading (runs the operator's heading gains)."""
        return any(level.holds_heading for level in self.active if level.role == "base")

    def levels(self, shaping: bool) -> tuple[Level, ...]:
        """The levels while the arm is shaped, or once the law runs."""
        return self.shaping if shaping else self.active


_SHAPING = (Level("com"), Level("posture"), Level("base", holds_heading=True))


def mode_table(settings: ModeSettings) -> dict[HandMode, Mode]:
    """{hand mode: its row} with the gain factors of `settings`."""
    return {
        HandMode.GUIDE: Mode(
            led_by_hand=True,
            shaping=_SHAPING,
            active=(Level("com"), Level("hand"), Level("base", holds_heading=True), Level("posture")),
            com_gains=settings.guide_com_gains,
            hand_gains=(1.0, 1.0),
            guard_by_level=True,
        ),
        HandMode.GOAL: Mode(
            led_by_hand=False,
            shaping=_SHAPING,
            active=(Level("com"), Level("hand"), Level("heading"), Level("posture"), Level("base")),
            com_gains=(1.0, 1.0),
            hand_gains=settings.goal_hand_gains,
            guard_by_level=False,
        ),
    }
