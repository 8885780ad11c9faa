"""One control tick: bus feedback in, drive commands out (estimate, then control).

ControlCore composes the pieces of the controller and runs them in order; each piece is one concept with
its settings in control_core/controller.toml (control_core.tuning) and its own test file:
- control_core.modes: for each hand mode, the ordered levels while the arm is shaped and once the law runs,
  and the factors on the operator's gains (guide mode: COM > hand > base > posture; goal mode: COM > hand >
  heading > posture > base);
- control_core.goal_shaping: goals glide to their targets (the COM to the support's middle, the posture to
  the nominal) and the hand goal follows the operator's target at a bounded speed, a jump slower;
- control_core.gain_glide: gains glide to new values, never at once;
- control_core.modifiers: the terrain's tilt rate for the COM task, the operator's pull fed forward into the
  model, the lead admittance, parking, and the arm's shaping after enabling;
- control_core.limits: the support guard, every wheel pressed on the ground;
- control_core.torque_pipeline: the fault timer, the enable mask, traction, the enable ramp and the crossfade.

The operator's Intent becomes drive commands without jumps:
- enabling the upper body ramps its torque in while every task goal follows the measured coordinate (the
  law only holds and damps); then the arm is shaped and the goals glide to their targets. Enabling the base
  hands the wheels' load from their brakes to the drives in one tick (the hold torque the brakes were
  carrying, so nothing moves). Disabling or an e-stop drops the torque at once: the drives' brakes and
  dynamic braking take over;
- a change of hand mode starts the new task at the hand's current coordinate, and the torque blends from
  the old law's (the same for a change of posture law or of the force feed-forward);
- while the base is disabled its braked wheels are constraints of the model;
- a non-finite law, or a cycle of non-finite feedback, holds the previous torque; if that lasts the fault
  hold time, every drive is disabled;
- a drive fault in the feedback (a latched EMCY, lost feedback) disables every drive, like an e-stop, for
  as long as it is reported;
- led by the hand (guide mode), the support guard limits what the references take off a wheel's load, the
  more the further the COM is off its goal: the torso's lean after the ramp's foot can take enough off a
  rear wheel for the rollers' ripple to lift it. In goal mode the base follows the goal through the
  posture, the lowest level, and a guard that often held it back would make it lag the goal.
"""

from __future__ import annotations

import enum
import logging
import math
from typing import NamedTuple

import numpy as np

from control_core.backend import BusFeedback, DriveCommand
from control_core.constraints import ConstrainedDynamics
from control_core.controller import ControlOutput, WholeBodyController
from control_core.dynamics import RobotDynamics
from control_core.estimator import EstimatedState, StateEstimator
from control_core.gain_glide import GainGlide, GainTarget, scaled
from control_core.goal_shaping import FixedGlide, LedTarget, glide_step
from control_core.intent import HandMode, Intent, IntentBox
from control_core.limits.support_guard import SupportGuard
from control_core.linalg import all_finite
from control_core.modes import Mode, mode_table
from control_core.modifiers.arm_shaping import ArmShaping
from control_core.modifiers.force_feedforward import ForceFeedforward
from control_core.modifiers.lead import LeadAdmittance
from control_core.modifiers.parking import Parking
from control_core.modifiers.tilt import TiltCompensation
from control_core.tasks import (
    NOMINAL_POSTURE,
    BaseTask,
    ComTask,
    Gains,
    HandGuideTask,
    HandWorldTask,
    HeadingTask,
    PostureTask,
    Task,
)
from control_core.torque_pipeline import TorquePipeline, WheelSlip
from control_core.tuning import Tuning, load_tuning
from models.controller_model import ControllerModel
from models.joints import BASE, N_ACTUATED, UPPER_BODY

log = logging.getLogger(__name__)

# What a tick reports for a level that did not run (read-only: shared by every report).
_NO_COM, _NO_HAND, _NO_POSTURE = (np.full(n, np.nan) for n in (2, 3, PostureTask.dim))
_COM_TARGET = np.zeros(2)  # the COM over the middle of the support
for _unset in (_NO_COM, _NO_HAND, _NO_POSTURE, _COM_TARGET):
    _unset.setflags(write=False)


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
    start_position: the base origin (3,) at the first tick, world, m (the odometry's start); tuning: the pieces'
    settings (default: control_core/controller.toml), logged at construction.
    """

    def __init__(
        self,
        cm: ControllerModel,
        dt: float,
        intents: IntentBox,
        start_position: np.ndarray,
        tuning: Tuning | None = None,
    ) -> None:
        self.tuning = t = load_tuning() if tuning is None else tuning
        log.info("controller tuning from %s: %s", t.source, t.summary())
        self.cm = cm
        self.dt = dt
        self.intents = intents
        self.modes = mode_table(t.modes)
        self.dyn = RobotDynamics(cm)
        self.cons = ConstrainedDynamics(self.dyn)
        self.estimator = StateEstimator(self.cons, dt, start_position)
        intent = intents.get()
        self.feedforward = ForceFeedforward(self.cons, dt, t.hand_force, intent.hand_force_feedforward)
        self.hand_force = self.feedforward.observer
        self.nominal_guide_offset = self._hand_offset_at_home()
        self.com = ComTask(np.zeros(2), intent.com_gains)
        self.guide = HandGuideTask(self.nominal_guide_offset, intent.hand_gains)
        self.world_hand = HandWorldTask(np.zeros(3), intent.hand_gains)
        self.posture = PostureTask(NOMINAL_POSTURE, intent.posture_gains, self.dyn)
        self.base = BaseTask(np.zeros(3), Gains(0.0, intent.base_damping), intent.heading_gains)
        self.heading = HeadingTask(np.zeros(1), intent.heading_gains)
        self._hand_tasks: dict[HandMode, HandGuideTask | HandWorldTask] = {
            HandMode.GUIDE: self.guide,
            HandMode.GOAL: self.world_hand,
        }
        self._hand_mode = intent.hand_mode
        self._mode = self.modes[intent.hand_mode]
        self.shaping = ArmShaping(t.shaping, dt)
        self.parking = Parking(t.parking, dt)
        self.lead = LeadAdmittance(t.lead)
        self.tilt = TiltCompensation(t.tilt, dt)
        self.torque = TorquePipeline(t.torque, dt, cm.torque_limits)
        self.support = SupportGuard(t.support)
        self._guide_rest = self.nominal_guide_offset  # the guide goal with no operator goal
        self._led_target = LedTarget(t.goals, dt)
        self._fixed_glides = (
            FixedGlide(self.com, _COM_TARGET, t.goals.com_speed),
            FixedGlide(self.posture, NOMINAL_POSTURE, t.goals.posture_speed),
        )
        self.controller = WholeBodyController(
            self.cons,
            self._tasks(),
            cm.torque_limits,
            dt,
            posture_mode=intent.posture_mode,
            posture_ke=t.modes.posture_ke,
            limits=[self.support],
        )
        # The first-order weight a tick of the gains' glide and of the hand goal's rate (gains.alpha).
        self.gains = GainGlide(1.0 - math.exp(-dt / t.goals.gain_tau_s))
        self._stopped = False
        self._held_world_goal = np.zeros(3)
        self._intent = intent
        self._feedback_ok = True
        self._last_hand_error = np.zeros(3)
        self._last_com_error = np.zeros(2)
        self._last_estimate = EstimatedState(cm.neutral(), np.zeros(cm.model.nv))

    @property
    def arm_shaped(self) -> bool:
        """The enable sequence has shaped the arm and the hand task is on."""
        return not self.shaping.shaping

    @property
    def intent(self) -> Intent:
        """The Intent the last tick ran (one snapshot per tick)."""
        return self._intent

    @property
    def mode(self) -> Mode:
        """The mode table's row the last tick ran."""
        return self._mode

    @property
    def stage(self) -> Stage:
        """The enable sequence's stage at the last tick."""
        if self._stopped or not self._intent.upper_body_enabled:
            return Stage.DISABLED
        if not self.torque.ramped:
            return Stage.RAMPING
        return Stage.SHAPING if self.shaping.shaping else Stage.ACTIVE

    def effective_gains(self) -> dict[str, float]:
        """The gains the tasks run now, by the intent's FIELDS keys: the operator's after the mode's factors
        (control_core.modes) and the glide, the heading's where it is held (the base level in guide mode)."""
        hand = self._hand_task().gains
        heading = self.base.heading_gains if self.mode.base_heading_held else self.heading.gains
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
        return self.parking.parked

    def _hand_offset_at_home(self) -> np.ndarray:
        self.dyn.update(self.cm.neutral(), np.zeros(self.dyn.nv))
        rot = self.dyn.base_rotation()
        return rot.T @ (self.dyn.frame_position(self.cm.hand_frame) - self.dyn.base_position())

    def _hand_task(self) -> HandGuideTask | HandWorldTask:
        return self._hand_tasks[self._hand_mode]

    def _tasks(self) -> list[Task]:
        """The task of each level of the current mode and stage, in priority order."""
        roles = {
            "com": self.com,
            "hand": self._hand_task(),
            "base": self.base,
            "heading": self.heading,
            "posture": self.posture,
        }
        return [roles[level.role] for level in self.mode.levels(self.shaping.shaping)]

    def _select_tasks(self) -> None:
        """The controller's levels for the current stage and hand mode, and whether the base level holds its
        heading strictly."""
        levels = self.mode.levels(self.shaping.shaping)
        self.controller.tasks = self._tasks()
        self.base.hold_heading(any(level.holds_heading for level in levels if level.role == "base"))

    # -- intent to task settings ----------------------------------------------
    def _apply_intent(self, intent: Intent, active: bool, ramped: bool) -> None:
        """Task goals, gains and modes for this tick.

        active: the whole-body law runs; ramped: its enable ramp is complete.
        """
        switched = intent.hand_mode is not self._hand_mode
        self._hand_mode = intent.hand_mode
        self._mode = self.modes[intent.hand_mode]
        hand = self._hand_task()
        if switched:
            self._select_tasks()
            self.torque.start_crossfade()
            self._held_world_goal = self.world_hand.coordinate(self.dyn)
            hand.set_goal(hand.coordinate(self.dyn))  # bumpless
        if not active and not self.shaping.shaping:  # the next enable shapes the arm again
            self.shaping.restart()
            self._select_tasks()
        if not ramped:
            # While the law is off or ramping in, every goal sits on the current
            # coordinate, so enabling starts from zero error and glides to the targets.
            for task in (self.com, hand, self.posture):
                task.set_goal(task.coordinate(self.dyn))
            self._held_world_goal = self.world_hand.coordinate(self.dyn)
            self._glide_gains(intent)
            return
        if self.shaping.shaping:
            self._shape_arm(hand)
        led_by_hand = self._mode.led_by_hand
        hand_target = intent.hand_goal
        if hand_target is None:
            hand_target = self._guide_rest_target() if led_by_hand else self._held_world_goal
        speed = self._led_target.speed(hand_target, led_by_hand, restart=switched)
        com_glide, posture_glide = self._fixed_glides
        com_glide.step(self.dt)
        # The operator's moving goal: its rate is fed forward.
        hand.move_goal(glide_step(hand.goal, hand_target, speed, self.dt)[0], self.dt, self.gains.alpha)
        posture_glide.step(self.dt)
        self._glide_gains(intent)

    def _shape_arm(self, hand: HandGuideTask | HandWorldTask) -> None:
        """While the posture glides to its nominal, the hand goal follows the hand; then the hand task joins."""
        current = hand.coordinate(self.dyn)
        self._held_world_goal = self.world_hand.coordinate(self.dyn)
        posture = self.posture.evaluate(self.dyn)
        error, rate = posture.x - NOMINAL_POSTURE, posture.jacobian @ self.dyn.v
        if self.shaping.update(error, rate, goal_at_nominal=np.array_equal(self.posture.goal, NOMINAL_POSTURE)):
            self._select_tasks()
            self.torque.start_crossfade()
            # With no goal from the operator the hand rests at the home offset, which the nominal
            # posture puts it at; a posture that came to rest elsewhere (the torso leaning on a
            # slope) would fight that offset from the lowest level, so the hand rests where the
            # arm holds it (the home offset would draw the arm off nominal and the base would creep
            # on the ramp). On the flat the hand rests at the home offset: short of it, the body's
            # equilibrium sits behind the support when the robot is led down the ramp.
            rest = self.nominal_guide_offset if self.shaping.near else self._levelled(self.guide.coordinate(self.dyn))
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
        # The targets depend on this key alone (control_core.gain_glide).
        key = (intent.com_gains, intent.hand_gains, intent.posture_gains, intent.heading_gains)
        key += (intent.base_damping, self.parking.parked, self._hand_mode)
        self.gains.step(key, self._gain_targets, intent)
        if intent.posture_mode is not self.controller.posture_mode:
            self.controller.posture_mode = intent.posture_mode
            self.torque.start_crossfade()

    def _gain_targets(self, intent: Intent) -> list[GainTarget]:
        """(owner, attribute, kp, kv) of every task gain's target for this intent and mode: the operator's
        gains times the mode's factors (each hand task's those of the mode it serves), the base's damping
        at least the lead's when led by the hand, and its heading gains the operator's where it holds the
        heading, else only its damping."""
        mode, heading, hand, posture = self.mode, intent.heading_gains, intent.hand_gains, intent.posture_gains
        damping = max(intent.base_damping, self.tuning.lead.damping) if mode.led_by_hand else intent.base_damping
        base_heading = (heading.kp, heading.kv) if mode.base_heading_held else (0.0, intent.base_damping)
        hands = [(task, "gains", *scaled(hand, self.modes[m].hand_gains)) for m, task in self._hand_tasks.items()]
        return [
            (self.com, "gains", *scaled(intent.com_gains, mode.com_gains)),
            *hands,
            (self.posture, "gains", posture.kp, posture.kv),
            (self.heading, "gains", heading.kp, heading.kv),
            (self.base, "gains", self.tuning.parking.kp if self.parking.parked else 0.0, damping),
            (self.base, "heading_gains", *base_heading),
        ]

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
            # This tick's mode (the tasks switch to it in control()).
            led_by_hand = self.modes[intent.hand_mode].led_by_hand
            observing = led_by_hand and intent.upper_body_enabled and intent.base_enabled and not self._stopped
            if self.feedforward.update(intent.hand_force_feedforward, observing, self.estimator.qdot_act, fb.torque):
                self.torque.start_crossfade()
            self.com.tilt_rate = self.tilt.update(
                fb.imu_gyro[:2], led_by_hand, self.support.least_wheel_load, self.controller.support_scale
            )
        return self._last_estimate

    def control(self, fb: BusFeedback, est: EstimatedState) -> tuple[DriveCommand, TickReport]:
        """Phase 2: the drive commands for the estimated state."""
        intent = self._intent
        stopped = self._stopped
        active = intent.upper_body_enabled and not stopped
        self.torque.advance_ramp(active)
        self._apply_intent(intent, active, ramped=self.torque.ramped)
        enable = np.zeros(N_ACTUATED, bool)
        if not stopped:
            enable[UPPER_BODY] = intent.upper_body_enabled
            enable[BASE] = intent.base_enabled
        self._update_base(intent, active)
        if not self._feedback_ok:
            out = self.controller.held()  # a malformed cycle: hold the last torque
        elif active:
            self.support.update(self._mode.led_by_hand, self._mode.guard_by_level, self._last_com_error)
            out = self.controller.compute()
        else:
            out = self._hold_base(fb)
        wheels = WheelSlip(fb.velocity, self.estimator.qdot_act, self.estimator.wheels.slipping)
        tau = self.torque.run(out, enable, wheels if self._feedback_ok else None)
        return DriveCommand(torque=tau, enable=enable), self._report(fb, est, out, tau, enable)

    def _update_base(self, intent: Intent, active: bool) -> None:
        """The base level's goals: the lead's velocity goal, parking, and the hold where the law takes it over."""
        vx, vy, _ = self.dyn.base_velocity().tolist()
        force = self.hand_force.force
        self.base.goal_velocity, pulled = self.lead.update(force, (vx, vy), self.base.gains.kv)
        self.base.relax_heading(self.lead.heading_yield(force))
        engaged = active and intent.base_enabled
        # The hand error of the previous tick: evaluating the task again here would repeat work the
        # controller does anyway.
        if self.parking.update(math.hypot(vx, vy), self._last_hand_error, pulled, engaged):
            self._hold_base_here()
        if not (engaged and self.torque.ramped):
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
        tau[BASE] = -self.tuning.torque.base_hold_damping * fb.velocity[BASE]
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
