"""One control tick: bus feedback in, drive commands out (estimate, then control).

ControlCore owns the controller model's workspace, the estimator, the tasks
(COM > hand > base > posture in guide mode, COM > hand > heading > posture >
base damping in goal mode) and the controller, and turns the
operator's Intent into drive commands without jumps:
- enabling the upper body ramps its torque in over ENABLE_RAMP_S while every
  task goal follows the measured coordinate (the law only holds and damps);
  then the goals glide to their targets. Enabling the base hands the wheels'
  load from their brakes to the drives in one tick (the hold torque the brakes
  were carrying, so nothing moves). Disabling or an e-stop drops the torque at
  once: the drives' brakes and dynamic braking take over;
- hand goals move at most GOAL_SPEED toward their target (in goal mode: a
  target led continuously; one that jumps is glided to at GOAL_JUMP_SPEED);
  gains glide to new
  values with time constant GAIN_TAU_S, and a change of hand mode starts the
  new task at the hand's current coordinate, and the torque blends from the old
  law's over CROSSFADE_S (the same for a change of posture law);
- while the base is disabled its braked wheels are constraints of the model;
- a non-finite law, or a cycle of non-finite feedback, holds the previous
  torque; if that lasts FAULT_HOLD_S, every drive is disabled;
- a drive fault in the feedback (a latched EMCY, lost feedback) disables every
  drive, like an e-stop, for as long as it is reported;
- while the law drives a free base in guide mode, the operator's force on the
  hand is estimated (control_core.hand_force) and put into the model of the tick;
- the COM task's damping sees the terrain's tilt rate (ComTask.tilt_rate,
  TILT_CUTOFF_HZ, TILT_LOAD_N), held back as much as the support guard holds
  the references;
- led by the hand (guide mode), the base drives toward the pull (LEAD_ADMITTANCE,
  LEAD_DAMPING), the hand rests at a level offset, the support guard limits what
  the references take off a wheel's load (LEAD_LOAD_SWING) and the COM task runs
  the operator's gains scaled by LEAD_COM_GAINS;
- in goal mode the hand task runs the operator's gains scaled by GOAL_HAND_GAINS.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np

from control_core.backend import BusFeedback, DriveCommand
from control_core.constraints import ConstrainedDynamics
from control_core.controller import ControlOutput, WholeBodyController
from control_core.dynamics import RobotDynamics
from control_core.estimator import EstimatedState, StateEstimator
from control_core.hand_force import HandForceObserver
from control_core.intent import HandMode, Intent, IntentBox
from control_core.linalg import all_finite
from control_core.tasks import (
    MAX_KP,
    MAX_KV,
    NOMINAL_POSTURE,
    BaseTask,
    ComTask,
    Gains,
    HandGuideTask,
    HandWorldTask,
    HeadingTask,
    PostureTask,
)
from control_core.tilt_rate import TiltRate
from models.controller_model import ControllerModel
from models.joints import BASE, N_ACTUATED, UPPER_BODY

ENABLE_RAMP_S = 0.3
# How fast task goals follow their targets (and glide in after enabling).
GOAL_SPEED = 0.5  # m/s, hand
# A hand goal that jumps glides at GOAL_JUMP_SPEED (ControlCore._hand_goal_speed). In goal mode the base
# must drive the whole way: gliding at 0.5 m/s, a 0.35 m jump drove it to 0.87 m/s and the stop at the
# goal tipped it; at 0.25 m/s no jump from 0.25 to 0.5 m did.
GOAL_JUMP_SPEED = 0.25  # m/s
GOAL_JUMP_DISTANCE = 0.05  # m in one update: a jump (a drag at 0.5 m/s updated at 30 Hz moves 1.7 cm)
TARGET_RATE_TAU_S = 0.2  # s, the low-pass of the operator's target rate
TARGET_RATE_MARGIN = 1.25  # a led target is followed at up to this times its rate (at most GOAL_SPEED)
COM_GOAL_SPEED = 0.1  # m/s
POSTURE_GOAL_SPEED = 1.0  # rad/s (norm over the 9 joints)
# After enabling, the arm is shaped first: the hand task joins once the posture is within
# POSTURE_SHAPED (rad, norm) of its nominal, or after SHAPE_MAX_S. A limp arm hangs nearly
# straight, and a hand task engaged from there reaches with the shoulder and waist instead
# of bending the elbow: the arm stays straight against its elbow limit, far from nominal, and
# the posture, the lowest level, cannot bend it out.
# On a slope the COM task leans the torso, so "shaped" is also a posture that has come to rest
# (below POSTURE_AT_REST, rad/s) AT_REST_AFTER_S after its goal reached the nominal.
POSTURE_SHAPED = 0.15
POSTURE_AT_REST = 0.05
AT_REST_AFTER_S = 0.5  # s after the posture goal reached the nominal
SHAPE_MAX_S = 3.0
# Parking: a base that stood still (below PARK_SPEED for PARK_AFTER_S) is held
# where it is by a weak spring, so a small model error cannot creep it away (on
# the ramp, gravity along the slope); moving again or a hand led away releases it.
PARK_SPEED, UNPARK_SPEED = 0.02, 0.05  # m/s
PARK_AFTER_S = 0.5
PARK_KP = 4.0  # 1/s^2
UNPARK_HAND_ERROR = 0.03  # m
# An operator leading by the hand (guide mode, control_core.hand_force): a horizontal pull above
# LEAD_FORCE releases the parked base, and the base's velocity goal is LEAD_ADMITTANCE times it.
LEAD_FORCE = 15.0  # N
LEAD_ADMITTANCE = 0.02  # m/s per N
LEAD_DAMPING = 2.0  # 1/s
LEAD_LOAD_SWING = 60.0  # N
LEAD_SWING_FREE_M, LEAD_SWING_PER_M = 0.003, 20000.0  # m, N/m
# Led by the hand, the COM task's gains are the intent's scaled by these (kp, kv): its error to a velocity it
# cannot see (the base tilting over a change of slope, ComTask.tilt_rate) is kv v / kp, and the support guard
# (LEAD_LOAD_SWING) holds its corrections back at the ramp's edges (120, 22 -> 180, 16).
LEAD_COM_GAINS = (1.5, 16.0 / 22.0)
# In goal mode the hand task's gains are the intent's scaled by these (kp, kv): at the intent's 400 / 40 a
# world goal that stops at once stopped the hand, and the base with it, within 80 ms (4.4 m/s^2 from
# 0.35 m/s), and a wheel unloaded (slope-goal: 47 ms in all). At 80 / 20 none does (slope-goal's least
# wheel load 13-16 N, COM max 4.6-5.0 mm); 100 / 20-24 and 150 / 24 left the COM at 5.1-5.4 mm on one path.
GOAL_HAND_GAINS = (0.2, 0.5)
CROSSFADE_S = 0.1  # s, blend from the old law's torque after a change of hand or posture mode
GAIN_TAU_S = 0.05
# The hand-force estimate's low-pass (control_core.hand_force): slow enough to leave the roller
# bumps (7-16 Hz at walking speed) out, fast enough for an operator's pull.
HAND_FORCE_CUTOFF_HZ = 5.0
# The terrain's tilt rate for the COM task (ComTask.tilt_rate): the IMU's roll and pitch rate through
# control_core.tilt_rate's pair of low passes at TILT_CUTOFF_HZ (slow, fast), and faded out as the
# smallest predicted wheel load falls from TILT_LOAD_N[1] to TILT_LOAD_N[0]: over a lifting wheel the
# base tilts because it is tipping, and fed back, that tilt would drive the wheel further up. Led by
# the hand the rate follows the end of a slope change (the smaller of the two): the fast one follows
# where the slope ends, the slow one keeps the wheels' roller ripple out. In goal mode the slow one
# alone: there the fast one disturbs the COM where the front wheel's pitch change ends going up. The
# figures of each choice are in CHANGELOG.md.
TILT_CUTOFF_HZ = (1.0, 20.0)
TILT_LOAD_N = (40.0, 100.0)
FAULT_HOLD_S = 0.05
# Traction: a wheel the odometry finds slipping (control_core.odometry; lifted, it spins freely under
# the law's torque) is instead damped toward the speed of the estimated base motion, with
# TRACTION_DAMPING, until TRACTION_HOLD_S after its slip was last found: it lands rolling, not
# spinning (a wheel spinning at metres per second of slip kicks the base when it lands).
TRACTION_DAMPING = 0.5  # N m per rad/s (a free wheel, ~0.005 kg m^2, settles in ~10 ms)
TRACTION_HOLD_S = 0.05
# What a tick reports for a level that did not run (read-only: shared by every report).
_NO_COM, _NO_HAND, _NO_POSTURE = (np.full(n, np.nan) for n in (2, 3, PostureTask.dim))
_COM_TARGET = np.zeros(2)  # the COM over the middle of the support
for _unset in (_NO_COM, _NO_HAND, _NO_POSTURE, _COM_TARGET):
    _unset.setflags(write=False)


def _glided(gains: Gains, kp: float, kv: float, alpha: float) -> Gains:
    """One first-order step of weight alpha from gains toward (kp, kv), landing on them once within 1e-9.

    (A first-order glide never arrives: without the landing, every tick would build new Gains.)"""
    if gains.kp == kp and gains.kv == kv:
        return gains
    if abs(gains.kp - kp) <= 1e-9 * (1.0 + abs(kp)) and abs(gains.kv - kv) <= 1e-9 * (1.0 + abs(kv)):
        return Gains(kp, kv)
    return Gains(gains.kp + alpha * (kp - gains.kp), gains.kv + alpha * (kv - gains.kv))


def _scaled(gains: Gains, factors: tuple[float, float]) -> tuple[float, float]:
    """(kp, kv) of gains times factors, capped at what a task accepts: an operator's valid gain scaled
    past the cap would otherwise be refused by the task in the middle of a tick, a ConfigError that
    would stop the loop."""
    return min(factors[0] * gains.kp, MAX_KP), min(factors[1] * gains.kv, MAX_KV)


def feedback_is_sane(fb: BusFeedback) -> bool:
    """Finite encoders, rates and gyro, and a unit IMU quaternion (within 10 %)."""
    quat = fb.imu_quat
    # ndarray.dot here and on the rest of the 1 kHz path: half of @'s dispatch cost at these sizes.
    return all_finite(fb.position, fb.velocity, quat, fb.imu_gyro) and 0.81 < quat.dot(quat) < 1.21


class Stage(enum.Enum):
    """Where the enable sequence is: the upper body off (or stopped), its torque ramping in, the arm being
    shaped to the nominal posture before the hand task starts, or the whole-body law running."""

    DISABLED = "disabled"
    RAMPING = "ramping"
    SHAPING = "shaping the arm"
    ACTIVE = "active"


class TickReport(NamedTuple):
    """What one tick did. q (20,), v (19,): estimate; tau (12,) N m: commanded;
    saturated (12,) bool; com_error (2,) m; hand_error (3,) m; posture_error (9,) rad;
    enable (12,) bool; valid: the law gave finite torques; hand_force (3,) N: the estimated
    pull on the hand, world axes (zero while not estimated). A NamedTuple: built every tick, a
    third of a frozen dataclass's cost."""

    time_s: float
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    saturated: np.ndarray
    com_error: np.ndarray
    hand_error: np.ndarray
    posture_error: np.ndarray
    enable: np.ndarray
    valid: bool
    hand_force: np.ndarray


class ControlCore:
    """The control of one robot at the tick rate: the operator's Intent and the bus feedback in, drive commands out,
    with the enable sequence, glides, crossfades and fault holds the module describes.

    cm: the controller model; dt: the tick period, s; intents: where the operator's Intent is read each tick;
    start_position: the base origin (3,) at the first tick, world, m (the odometry's start).
    """

    def __init__(self, cm: ControllerModel, dt: float, intents: IntentBox, start_position: np.ndarray) -> None:
        self.cm = cm
        self.dt = dt
        self.intents = intents
        self.dyn = RobotDynamics(cm)
        self.cons = ConstrainedDynamics(self.dyn)
        self.estimator = StateEstimator(self.cons, dt, start_position)
        self.hand_force = HandForceObserver(self.cons, dt, HAND_FORCE_CUTOFF_HZ)
        intent = intents.get()
        self.nominal_guide_offset = self._hand_offset_at_home()
        self.com = ComTask(np.zeros(2), intent.com_gains)
        self.guide = HandGuideTask(self.nominal_guide_offset, intent.hand_gains)
        self.world_hand = HandWorldTask(np.zeros(3), intent.hand_gains)
        self.posture = PostureTask(NOMINAL_POSTURE, intent.posture_gains, self.dyn)
        self.base = BaseTask(np.zeros(3), Gains(0.0, intent.base_damping), intent.heading_gains)
        self.heading = HeadingTask(np.zeros(1), intent.heading_gains)
        self._hand_mode = intent.hand_mode
        self._shaping_s: float | None = 0.0  # time spent shaping the arm; None once the hand task is on
        self._guide_rest = self.nominal_guide_offset  # the guide goal with no operator goal
        self._last_hand_target: np.ndarray | None = None  # the operator's hand target of the last tick
        self._target_rate = 0.0  # its rate, m/s, low-passed
        self._target_rate_weight = 1.0 - math.exp(-dt / TARGET_RATE_TAU_S)
        self._glided_s = 0.0  # how long the posture goal has been at the nominal while shaping
        self._at_target: dict = {}  # task -> its goal array when that was set on the task's fixed target
        self.controller = WholeBodyController(
            self.cons, self._tasks(), cm.torque_limits, dt, posture_mode=intent.posture_mode
        )
        self._tilt = TiltRate(dt, *TILT_CUTOFF_HZ)
        self._glide = 1.0 - math.exp(-dt / GAIN_TAU_S)  # first-order weight a tick, gains and goal rates
        # _glide_gains: the key its targets were worked out for, and the gains still gliding to them.
        self._gain_key: tuple | None = None
        self._gliding: list[tuple[object, str, float, float]] = []
        self._stopped = False
        self._ramp = 0.0  # 0..1, the upper body's torque ramp
        self._invalid_s = 0.0
        self._held_world_goal = np.zeros(3)
        self._intent = intent
        self._force_feedforward = intent.hand_force_feedforward
        self._feedback_ok = True
        self._last_tau = np.zeros(N_ACTUATED)
        self._fade_from = np.zeros(N_ACTUATED)
        self._fade_left = 0.0
        self._traction_s = np.zeros(3)  # per wheel: how long its traction damping still holds
        self._parked = False
        self._still_s = 0.0
        self._last_hand_error = np.zeros(3)
        self._last_com_error = np.zeros(2)
        self._last_estimate = EstimatedState(cm.neutral(), np.zeros(cm.model.nv))

    @property
    def arm_shaped(self) -> bool:
        """The enable sequence has shaped the arm and the hand task is on."""
        return self._shaping_s is None

    @property
    def intent(self) -> Intent:
        """The Intent the last tick ran (one snapshot per tick)."""
        return self._intent

    @property
    def stage(self) -> Stage:
        """The enable sequence's stage at the last tick."""
        if self._stopped or not self._intent.upper_body_enabled:
            return Stage.DISABLED
        if self._ramp < 1.0:
            return Stage.RAMPING
        return Stage.SHAPING if self._shaping_s is not None else Stage.ACTIVE

    def effective_gains(self) -> dict[str, float]:
        """The gains the tasks run now, by the intent's FIELDS keys: the operator's after the mode's scaling
        and the glide (led by the hand the COM runs LEAD_COM_GAINS times the operator's; in goal mode the
        hand GOAL_HAND_GAINS times), the heading's where it is held (the base level in guide mode)."""
        hand = self._hand_task().gains
        heading = self.base.heading_gains if self._hand_mode is HandMode.GUIDE else self.heading.gains
        com, posture = self.com.gains, self.posture.gains
        return {
            "com.kp": com.kp,
            "com.kv": com.kv,
            "hand.kp": hand.kp,
            "hand.kv": hand.kv,
            "posture.kp": posture.kp,
            "posture.kv": posture.kv,
            "heading.kp": heading.kp,
            "heading.kv": heading.kv,
            "base.damping": self.base.gains.kv,
        }

    @property
    def parked(self) -> bool:
        """The base stood still and is held where it stopped."""
        return self._parked

    def _hand_offset_at_home(self) -> np.ndarray:
        self.dyn.update(self.cm.neutral(), np.zeros(self.dyn.nv))
        rot = self.dyn.base_rotation()
        return rot.T @ (self.dyn.frame_position(self.cm.hand_frame) - self.dyn.base_position())

    def _hand_task(self) -> HandGuideTask | HandWorldTask:
        return self.guide if self._hand_mode is HandMode.GUIDE else self.world_hand

    def _tasks(self) -> list:
        if self._shaping_s is not None:
            return [self.com, self.posture, self.base]  # the arm is being shaped: no hand task yet
        if self._hand_mode is HandMode.GUIDE:
            # An operator's pull on the hand turns the base unless its heading ranks above the
            # posture (below it, the pull's moment turns the base by tens of degrees) and is strict.
            return [self.com, self.guide, self.base, self.posture]
        # Goal mode: the posture brings the arm back under a moving goal by driving the base, so
        # only the heading ranks above it (the whole base level there tipped slope-goal at the
        # goal's first motion; the heading below it let the robot turn 95 degrees).
        return [self.com, self.world_hand, self.heading, self.posture, self.base]

    def _select_tasks(self) -> None:
        """The controller's levels for the current stage and hand mode, and whether the base level holds
        its heading: while the arm is shaped and in guide mode (goal mode holds it in its own level)."""
        self.controller.tasks = self._tasks()
        self.base.hold_heading(self._shaping_s is not None or self._hand_mode is HandMode.GUIDE)

    # -- intent to task settings ----------------------------------------------
    def _apply_intent(self, intent: Intent, active: bool, ramped: bool) -> None:
        """Task goals, gains and modes for this tick.

        active: the whole-body law runs; ramped: its enable ramp is complete.
        """
        switched = intent.hand_mode is not self._hand_mode
        self._hand_mode = intent.hand_mode
        hand = self._hand_task()
        if switched:
            self._select_tasks()
            self._start_crossfade()
            self._held_world_goal = self.world_hand.coordinate(self.dyn)
            hand.set_goal(hand.coordinate(self.dyn))  # bumpless
        if not active and self._shaping_s is None:  # the next enable shapes the arm again
            self._shaping_s = 0.0
            self._select_tasks()
        if not ramped:
            # While the law is off or ramping in, every goal sits on the current
            # coordinate, so enabling starts from zero error and glides to the targets.
            for task in (self.com, hand, self.posture):
                task.set_goal(task.coordinate(self.dyn))
            self._held_world_goal = self.world_hand.coordinate(self.dyn)
            self._glide_gains(intent)
            return
        if self._shaping_s is not None:
            self._shape_arm(hand)
        hand_target = intent.hand_goal
        if hand_target is None:
            hand_target = self._guide_rest_target() if self._hand_mode is HandMode.GUIDE else self._held_world_goal
        for task, target, speed in (
            (self.com, _COM_TARGET, COM_GOAL_SPEED),
            (hand, hand_target, self._hand_goal_speed(hand_target, switched)),
            (self.posture, NOMINAL_POSTURE, POSTURE_GOAL_SPEED),
        ):
            # COM and posture on their fixed targets since their goals last moved: nothing to glide. (Any
            # other setting of a goal replaces its array, so the identity tells.)
            if task.goal is self._at_target.get(task):
                continue
            step = target - task.goal
            dist = math.sqrt(step.dot(step))
            limit = speed * self.dt
            goal = target if dist <= limit else task.goal + step * (limit / dist)
            if task is hand:  # the operator's moving goal: its rate is fed forward
                task.move_goal(goal, self.dt, self._glide)
                continue
            if dist > 0.0:  # COM and posture only glide to fixed targets after enabling
                task.set_goal(goal)
            if goal is target:
                self._at_target[task] = task.goal
        self._glide_gains(intent)

    def _hand_goal_speed(self, target: np.ndarray, switched: bool) -> float:
        """How fast (m/s) the hand goal may move toward the operator's target this tick.

        In goal mode a target led continuously is followed at up to GOAL_SPEED, and one that jumps (a
        click far from the hand: more than GOAL_JUMP_DISTANCE at once) is glided to at GOAL_JUMP_SPEED.
        A led target's speed is its rate low-passed over TARGET_RATE_TAU_S, so a target updated at a
        UI's rate (a step every 30 ms, zero between) reads at its mean speed; a jump resets it. A
        guide-mode target is an offset from the base: a jump of it moves the arm, not the base, and
        goes at GOAL_SPEED.
        """
        last = self._last_hand_target
        self._last_hand_target = target
        if self._hand_mode is HandMode.GUIDE:
            return GOAL_SPEED
        if last is None or switched:
            return GOAL_JUMP_SPEED
        move = target - last
        distance = math.sqrt(move @ move)
        if distance > GOAL_JUMP_DISTANCE:
            self._target_rate = 0.0
        else:
            self._target_rate += self._target_rate_weight * (distance / self.dt - self._target_rate)
        return min(GOAL_SPEED, max(GOAL_JUMP_SPEED, TARGET_RATE_MARGIN * self._target_rate))

    def _shape_arm(self, hand: HandGuideTask | HandWorldTask) -> None:
        """While the posture glides to its nominal, the hand goal follows the hand; then the hand task joins."""
        self._shaping_s += self.dt
        current = hand.coordinate(self.dyn)
        self._held_world_goal = self.world_hand.coordinate(self.dyn)
        posture = self.posture.evaluate(self.dyn)
        error, rate = posture.x - NOMINAL_POSTURE, posture.jacobian @ self.dyn.v
        if not np.array_equal(self.posture.goal, NOMINAL_POSTURE):
            self._glided_s = 0.0
        else:
            self._glided_s += self.dt
        shaped = self._glided_s > 0 and (
            math.sqrt(error @ error) < POSTURE_SHAPED
            or (self._glided_s >= AT_REST_AFTER_S and math.sqrt(rate @ rate) < POSTURE_AT_REST)
        )
        if shaped or self._shaping_s >= SHAPE_MAX_S:
            self._shaping_s = None
            self._select_tasks()
            self._start_crossfade()
            # With no goal from the operator the hand rests at the home offset, which the nominal
            # posture puts it at; a posture that came to rest elsewhere (the torso leaning on a
            # slope) would fight that offset from the lowest level, so the hand rests where the
            # arm holds it (the home offset would draw the arm off nominal and the base would creep
            # on the ramp). On the flat the hand rests at the home offset: short of it, the body's
            # equilibrium sits behind the support when the robot is led down the ramp.
            near = math.sqrt(error @ error) < POSTURE_SHAPED
            rest = self.nominal_guide_offset if near else self._levelled(self.guide.coordinate(self.dyn))
            self._guide_rest = rest
        hand.set_goal(current)  # bumpless when it joins

    def _levelled(self, offset: np.ndarray) -> np.ndarray:
        """A hand offset in base axes (3,) in heading axes (the base's yaw only)."""
        h0, h1 = self.dyn.heading_direction()
        x, y, z = (self.dyn.base_rotation() @ offset).tolist()
        return np.array([h0 * x + h1 * y, h0 * y - h1 * x, z])

    def _guide_rest_target(self) -> np.ndarray:
        """The guide goal with no operator goal, in base axes: the rest offset held in heading axes, so a
        base that tilts over a change of slope does not swing the hand back and up under the operator's
        grip (far enough, at the ramp's foot, to stretch the grip to its cap)."""
        h0, h1 = self.dyn.heading_direction()
        x, y, z = self._guide_rest.tolist()
        return np.array([h0 * x - h1 * y, h1 * x + h0 * y, z]).dot(self.dyn.base_rotation())  # R^T v

    def _glide_gains(self, intent: Intent) -> None:
        guide = self._hand_mode is HandMode.GUIDE
        # The targets depend on this key alone: they are worked out when it changes, and each tick
        # glides only the gains not yet on theirs (a glide lasts ~1 s; the rest of the time, none).
        key = (intent.com_gains, intent.hand_gains, intent.posture_gains, intent.heading_gains)
        key += (intent.base_damping, self._parked, guide)
        if key != self._gain_key:
            self._gain_key = key
            self._gliding = self._gain_targets(intent, guide)
        if self._gliding:
            still = []
            for owner, name, kp, kv in self._gliding:
                glided = _glided(getattr(owner, name), kp, kv, self._glide)
                setattr(owner, name, glided)
                if glided.kp != kp or glided.kv != kv:
                    still.append((owner, name, kp, kv))
            self._gliding = still
        if intent.posture_mode is not self.controller.posture_mode:
            self.controller.posture_mode = intent.posture_mode
            self._start_crossfade()

    def _gain_targets(self, intent: Intent, guide: bool) -> list[tuple[object, str, float, float]]:
        """(owner, attribute, kp, kv) of every task gain's target for this intent and mode (the glide
        drops those already on theirs at its first step)."""
        com, heading = intent.com_gains, intent.heading_gains
        if guide:  # led by the hand: a stiffer, less damped COM (LEAD_COM_GAINS)
            com = _scaled(com, LEAD_COM_GAINS)
        else:
            com = (com.kp, com.kv)
        # A base led by the hand damps its translation toward the lead's velocity goal at least
        # LEAD_DAMPING. In goal mode the heading task holds the heading; the base level (last) only damps it.
        damping = max(intent.base_damping, LEAD_DAMPING) if guide else intent.base_damping
        base_heading = (heading.kp, heading.kv) if guide else (0.0, intent.base_damping)
        hand, posture = intent.hand_gains, intent.posture_gains
        return [
            (self.com, "gains", *com),
            (self.guide, "gains", hand.kp, hand.kv),
            (self.world_hand, "gains", *_scaled(hand, GOAL_HAND_GAINS)),  # goal mode's hand
            (self.posture, "gains", posture.kp, posture.kv),
            (self.heading, "gains", heading.kp, heading.kv),
            (self.base, "gains", PARK_KP if self._parked else 0.0, damping),
            (self.base, "heading_gains", *base_heading),
        ]

    def _start_crossfade(self) -> None:
        # Another law starts: its torque differs even at zero error (other
        # projections), so blend from the last torque sent over CROSSFADE_S.
        self._fade_from = self._last_tau.copy()
        self._fade_left = CROSSFADE_S

    # -- the tick ---------------------------------------------------------------
    def tick(self, fb: BusFeedback) -> tuple[DriveCommand, TickReport]:
        """One tick: estimate(fb), then control(fb, that estimate)."""
        return self.control(fb, self.estimate(fb))

    def estimate(self, fb: BusFeedback) -> EstimatedState:
        """Phase 1: the state, and every model term of this tick."""
        intent = self.intents.get()
        self._intent = intent  # one snapshot for the whole tick
        # A drive fault (latched by the bus master, or a drive in Fault) stops everything
        # until the operator resets it: brakes and dynamic braking hold the robot.
        # (np.count_nonzero: a fifth of ndarray.any()'s cost at these sizes.)
        self._stopped = intent.estop or np.count_nonzero(fb.fault) > 0
        self.cons.set_wheels_locked(self._stopped or not intent.base_enabled)
        self._feedback_ok = feedback_is_sane(fb)
        if self._feedback_ok:
            self._last_estimate = self.estimator.update(fb)
            self._observe_hand_force(fb, intent)
            self._observe_tilt(fb)
        return self._last_estimate

    def _observe_tilt(self, fb: BusFeedback) -> None:
        """The terrain's tilt rate for the COM task, faded out over a lightly loaded wheel (TILT_LOAD_N)."""
        # This tick's mode (the tasks switch to it in control()).
        tilt = self._tilt.update(fb.imu_gyro[:2], follow_ends=self._intent.hand_mode is HandMode.GUIDE)
        low, high = TILT_LOAD_N
        fade = min(1.0, max(0.0, (self.controller.least_wheel_load - low) / (high - low)))
        # Where the support guard holds the references back, the tilt term is held back as much.
        self.com.tilt_rate = (fade * self.controller.support_scale) * tilt

    def _observe_hand_force(self, fb: BusFeedback, intent: Intent) -> None:
        """The operator's pull, estimated while the whole-body law drives a free base, into this tick's model."""
        if intent.hand_force_feedforward is not self._force_feedforward:
            self._force_feedforward = intent.hand_force_feedforward
            self._start_crossfade()  # the model changes: blend the torque over
        # Only in guide mode does the operator hold the hand; in goal mode the estimate would be the
        # model's errors read as a hand force, which disturbs the COM task.
        observing = (
            intent.hand_force_feedforward
            and intent.hand_mode is HandMode.GUIDE
            and intent.upper_body_enabled
            and intent.base_enabled
            and not self._stopped
        )
        if not observing:
            self.hand_force.reset()
            return
        force = self.hand_force.update(self.estimator.qdot_act, fb.torque)
        self.cons.set_external(force.dot(self.dyn.frame_jacobian(self.cm.hand_frame)[:3]))  # J_hand^T F

    def control(self, fb: BusFeedback, est: EstimatedState) -> tuple[DriveCommand, TickReport]:
        """Phase 2: the drive commands for the estimated state."""
        intent = self._intent
        stopped = self._stopped
        active = intent.upper_body_enabled and not stopped
        self._ramp = min(self._ramp + self.dt / ENABLE_RAMP_S, 1.0) if active else 0.0
        self._apply_intent(intent, active, ramped=self._ramp >= 1.0)
        enable = np.zeros(N_ACTUATED, bool)
        if not stopped:
            enable[UPPER_BODY] = intent.upper_body_enabled
            enable[BASE] = intent.base_enabled
        self._update_parking(intent, active)
        if not self._feedback_ok:
            out = self.controller.held()  # a malformed cycle: hold the last torque
        elif active:
            # Led by the hand, the COM task's corrections may not swing a wheel's load by more than
            # LEAD_LOAD_SWING, the more the further the COM is off: the torso's lean after the ramp's foot
            # can take enough off a rear wheel for the rollers' ripple to lift it. In goal mode the base
            # follows the goal through the posture, the lowest level, and a guard that often held it back
            # would make it lag the goal.
            swing = None
            if self._hand_mode is HandMode.GUIDE:
                off = math.sqrt(self._last_com_error.dot(self._last_com_error)) - LEAD_SWING_FREE_M
                swing = LEAD_LOAD_SWING + LEAD_SWING_PER_M * max(0.0, off)
            self.controller.max_load_swing = swing
            out = self.controller.compute()
        else:
            out = self._hold_base(fb)
        self._invalid_s = 0.0 if out.valid else self._invalid_s + self.dt
        if self._invalid_s >= FAULT_HOLD_S:
            enable[:] = False
        tau = np.where(enable, out.tau, 0.0)
        if self._feedback_ok:  # a malformed cycle holds the last torque, traction's included
            self._traction(fb, tau, enable)
        if self._ramp < 1.0:
            tau[UPPER_BODY] *= self._ramp
        if self._fade_left > 0:
            weight = self._fade_left / CROSSFADE_S
            tau = np.where(enable, weight * self._fade_from + (1.0 - weight) * tau, 0.0)
            self._fade_left -= self.dt
        self._last_tau = tau
        return DriveCommand(torque=tau, enable=enable), self._report(fb, est, out, tau, enable)

    def _traction(self, fb: BusFeedback, tau: np.ndarray, enable: np.ndarray) -> None:
        """Damp a slipping wheel toward the estimated base motion's speed (TRACTION_DAMPING), in place."""
        slipping = self.estimator.wheels.slipping
        if slipping is not None:
            self._traction_s[slipping] = TRACTION_HOLD_S
        if np.count_nonzero(self._traction_s):
            held = (self._traction_s > 0) & enable[BASE]
            damping = -TRACTION_DAMPING * (fb.velocity[BASE] - self.estimator.qdot_act[BASE])
            limit = self.cm.torque_limits[BASE]
            tau[BASE] = np.where(held, np.clip(damping, -limit, limit), tau[BASE])
            self._traction_s = np.maximum(self._traction_s - self.dt, 0.0)

    def _update_parking(self, intent: Intent, active: bool) -> None:
        vx, vy, _ = self.dyn.base_velocity().tolist()
        speed = math.hypot(vx, vy)
        self._still_s = self._still_s + self.dt if speed < PARK_SPEED else 0.0
        # The hand error of the previous tick: evaluating the task again here would
        # repeat work the controller does anyway.
        fx, fy, _ = self.hand_force.force.tolist()
        pull = math.hypot(fx, fy)
        led = math.sqrt(self._last_hand_error.dot(self._last_hand_error)) > UNPARK_HAND_ERROR or pull > LEAD_FORCE
        # The base drives toward the pull (an admittance): rolling with it alone, the robot stalls
        # where the floor's slope changes under it (a 60 N pull does not get it past the ramp's foot).
        self.base.goal_velocity = np.array([LEAD_ADMITTANCE * fx, LEAD_ADMITTANCE * fy, 0.0])
        if self._parked and (speed > UNPARK_SPEED or led or not (active and intent.base_enabled)):
            self._parked = False
        elif not self._parked and active and intent.base_enabled and self._still_s >= PARK_AFTER_S and not led:
            self._parked = True
            self._hold_base_here()
        if not (active and intent.base_enabled and self._ramp >= 1.0):
            # The heading is held from where the law takes the base over.
            self._hold_base_here()

    def _hold_base_here(self) -> None:
        here = self.base.coordinate(self.dyn)
        self.base.set_goal(here)
        self.heading.set_goal(here[2:])

    def _hold_base(self, fb: BusFeedback) -> ControlOutput:
        """Upper body off: no whole-body law; an enabled base only damps its wheels."""
        self.controller.reset()
        tau = np.zeros(N_ACTUATED)
        tau[BASE] = -2.0 * fb.velocity[BASE]
        tau = np.clip(tau, -self.cm.torque_limits, self.cm.torque_limits)
        return ControlOutput(tau, tau, np.zeros(N_ACTUATED, bool), (), valid=True)

    def _report(self, fb, est: EstimatedState, out: ControlOutput, tau, enable) -> TickReport:
        levels = {lvl.name: lvl.error for lvl in out.levels}
        if "hand" in levels:
            self._last_hand_error = levels["hand"]
        com_error = levels.get("com", _NO_COM)
        if "com" in levels:
            self._last_com_error = com_error
        return TickReport(
            time_s=fb.time_s,
            q=est.q,
            v=est.v,
            tau=tau,
            saturated=out.saturated,
            com_error=com_error,
            hand_error=levels.get("hand", _NO_HAND),
            posture_error=levels.get("posture", _NO_POSTURE),
            enable=enable,
            valid=out.valid,
            hand_force=self.hand_force.force,
        )
