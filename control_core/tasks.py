"""Operational tasks behind one small abstraction.

A Task has two methods: `evaluate(dyn)` gives its coordinate x, Jacobian J
(dim, nv) and drift Jdot qdot at the dynamics' state, and
`reference(state, xdot)` gives the acceleration it wants (a PD law on its
goal). `coordinate(dyn)` is x alone, for whoever needs no more (goals set
bumplessly, ground-truth metrics). The controller only sees TaskState, so adding a task (an orientation, a
joint limit) does not touch it.

The built-in tasks' kinematics run compiled (control_core/_dynamics.cpp, from the
tick's terms it already holds); a new task can compute its own here from
RobotDynamics' accessors.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from control_core import _dynamics
from control_core.dynamics import RobotDynamics
from control_core.errors import ConfigError
from control_core.linalg import all_finite
from models.joints import HOME_JOINTS, UPPER_BODY_JOINTS


class TaskState(NamedTuple):
    """A task at one tick. x: (dim,), jacobian: (dim, nv), drift: (dim,) = Jdot qdot."""

    x: np.ndarray
    jacobian: np.ndarray
    drift: np.ndarray


MAX_KP, MAX_KV = 1e5, 1e3  # 1/s^2, 1/s: the largest gains a task accepts


@dataclass(frozen=True)
class Gains:
    """PD gains of a task: kp (1/s^2) in [0, MAX_KP] and kv (1/s) in [0, MAX_KV], finite."""

    kp: float
    kv: float

    def __post_init__(self) -> None:
        for name, value, top in (("kp", self.kp, MAX_KP), ("kv", self.kv, MAX_KV)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= top):
                raise ConfigError(f"gain {name}", value, f"a finite number in [0, {top:g}]")


class Task(ABC):
    """A controlled coordinate with a goal and PD gains.

    max_error: the PD law sees the error clipped to +-max_error per coordinate, so
    a far goal (or a limp arm being enabled) asks for a bounded acceleration.
    singular_threshold: relative eigenvalue of the level's metric below which
    its inverse is damped (control_core.linalg.psd_pinv).
    yields: False (the strict hierarchy) makes the level cancel whatever the
    higher levels' torques do to its coordinate; True makes it an impedance that
    adds its own force and lets the higher levels move it; a (dim,) bool array
    says it per coordinate, and a (dim,) float array of fractions in [0, 1]
    lets that fraction through (cancels the rest).
    """

    name: str
    dim: int
    max_error: float = np.inf
    singular_threshold: float = 0.0
    yields: bool | np.ndarray = False

    def __init__(self, goal: np.ndarray, gains: Gains) -> None:
        self.goal = self._checked_goal(goal)
        self.goal_velocity = np.zeros(self.dim)  # fed forward to the damping (dim,), per s
        self._goal_rate = np.zeros(self.dim)  # the first smoothing stage of it
        self.gains = gains

    def _checked_goal(self, goal: np.ndarray) -> np.ndarray:
        goal = np.array(goal, dtype=float)  # a copy: the caller's array stays the caller's
        if goal.shape != (self.dim,) or not all_finite(goal):
            raise ConfigError(f"{self.name} goal", goal.tolist(), f"{self.dim} finite numbers")
        return goal

    def set_goal(self, goal: np.ndarray) -> None:
        """A goal at rest."""
        self.goal = self._checked_goal(goal)
        self.goal_velocity = np.zeros(self.dim)
        self._goal_rate = np.zeros(self.dim)

    def move_goal(self, goal: np.ndarray, dt: float, smoothing: float = 1.0) -> None:
        """The goal's next value, dt (s) after the last: its rate is fed forward, so a goal moving at
        speed v is tracked without the PD's lag of kv v / kp. smoothing (0, 1]: the fed-forward rate
        follows the goal's through two first-order stages of this weight per call, so that it starts
        with zero slope (a goal that starts moving at once would otherwise step the torque)."""
        new = self._checked_goal(goal)
        rate, velocity = [], []  # in floats: at 3 entries, numpy's eight calls cost more than the arithmetic
        old = zip(self.goal.tolist(), self._goal_rate.tolist(), self.goal_velocity.tolist(), strict=True)
        for n, (g, r, v) in zip(new.tolist(), old, strict=True):
            r += smoothing * ((n - g) / dt - r)
            rate.append(r)
            velocity.append(v + smoothing * (r - v))
        self._goal_rate, self.goal_velocity, self.goal = np.array(rate), np.array(velocity), new

    @abstractmethod
    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        """x, J and Jdot qdot at the dynamics' (q, v)."""

    def coordinate(self, dyn: RobotDynamics) -> np.ndarray:
        """x (dim,) alone, a new array; tasks whose J or drift cost more than x compute it directly."""
        return self.evaluate(dyn).x.copy()

    def reference(self, state: TaskState, xdot: np.ndarray) -> np.ndarray:
        """Desired acceleration (dim,): a_ref = -kp clip(x - goal) - kv (xdot - goal_velocity).

        In Python floats: at 2 to 9 entries, numpy's seven calls cost more than the arithmetic (a NaN
        anywhere stays NaN, which the controller's guard catches)."""
        return self._pd(state.x.tolist(), xdot.tolist())

    def _pd(self, x: list[float], rate: list[float]) -> np.ndarray:
        """reference()'s law on x and xdot as floats (dim each)."""
        kp, kv, limit = self.gains.kp, self.gains.kv, self.max_error
        return np.array(
            [
                -kp * min(max(xi - g, -limit), limit) - kv * (r - gv)
                for xi, g, r, gv in zip(x, self.goal.tolist(), rate, self.goal_velocity.tolist(), strict=True)
            ]
        )


class ComTask(Task):
    """Horizontal offset of the whole-robot COM from the wheels' contact centroid, in heading axes.

    d = c - (1/3) sum_i p_i with p_i = wheel centre - R n (n the base z-axis);
    x = H^T S d, S the world x, y rows and H = [h, h_perp] the base's heading
    (its x-axis projected on the floor). The support triangle turns with the
    base, so the offset is measured in axes that turn with it: in world axes the
    offset of a yawing robot changes without any change in balance, and the
    controller would "balance" by spinning the base.
    The contact points are geometric, not material: each is fixed in the base
    frame, and so is their centroid (the model's `support_centre` frame): its
    Jacobian and drift are those of a base point, from the base's motion.
    The axes turn at the heading rate psi_dot, so with y = H^T d_dot:
    J = H^T S (J_com - J_s) + (x1, -x0) J_psi (J_s has R on the free flyer's linear columns and
    -[r]x R on its angular ones, r = s - p), and at zero joint acceleration
    xddot = H^T S d_ddot + 2 psi_dot (y1, -y0) + psi_ddot (x1, -x0) - psi_dot^2 x.
    Goal zero: the COM over the middle of the support triangle.
    """

    name, dim = "com", 2
    max_error, singular_threshold = 0.05, 0.02

    def __init__(self, goal: np.ndarray, gains: Gains) -> None:
        super().__init__(goal, gains)
        # The base's roll and pitch rate (2,) rad/s, base axes, that the terrain imposes (set each
        # tick by the core). The model's contacts hold them at zero, so J v misses the COM's
        # motion over the support while the floor's slope changes under the wheels: at the ramp's
        # foot the damping then held the COM ~11 mm behind the support centre for the whole
        # ~1 s pitch change (e = kv v_unseen / kp).
        self.tilt_rate = np.zeros(2)

    def reference(self, state: TaskState, xdot: np.ndarray) -> np.ndarray:
        """The PD acceleration (2,), with the terrain's tilt rate added to xdot through the base's roll and pitch
        columns of J (the COM motion the model's contacts cannot see)."""
        (j03, j04), (j13, j14) = state.jacobian[:, 3:5].tolist()  # the base's roll and pitch columns
        t0, t1 = self.tilt_rate.tolist()
        r0, r1 = xdot.tolist()
        return self._pd(state.x.tolist(), [r0 + j03 * t0 + j04 * t1, r1 + j13 * t0 + j14 * t1])

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        """x (2,) m, J (2, nv) and drift (2,), compiled."""
        return TaskState(*dyn.task_state(_dynamics.TASK_COM, self.dim))

    def coordinate(self, dyn: RobotDynamics) -> np.ndarray:
        """x (2,) m from the placements alone (valid after update_positions)."""
        d0, d1 = (dyn.com() - dyn.frame_position(dyn.cm.support_frame))[:2].tolist()
        h0, h1 = dyn.heading_direction()
        return np.array([h0 * d0 + h1 * d1, h0 * d1 - h1 * d0])


class HandWorldTask(Task):
    """Goal mode: the hand point in the world (3,), m."""

    name, dim = "hand", 3
    max_error, singular_threshold = 0.1, 0.02

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        """x (3,) m, J (3, nv) and drift (3,), compiled."""
        return TaskState(*dyn.task_state(_dynamics.TASK_HAND_WORLD, self.dim))

    def coordinate(self, dyn: RobotDynamics) -> np.ndarray:
        """The hand point (3,), world, m; a new array."""
        return dyn.frame_position(dyn.cm.hand_frame).copy()


class HandGuideTask(Task):
    """Guide mode: the hand point relative to the base, in base axes (3,), m.

    x = R^T r with r = p_hand - p_base. Then xdot = R^T (rdot - w x r), so
    J = R^T (J_hand - J_base + [r]x J_w,base), and at zero joint acceleration
    xddot = R^T (rddot - alpha x r - w x rdot - w x (rdot - w x r)).
    The base's angular drift is zero, which leaves xddot = R^T (rddot - w x (2 rdot - w x r)).
    Its equilibrium puts the body at the goal offset behind the hand, so the
    base follows wherever the hand is led.
    """

    name, dim = "hand", 3
    max_error, singular_threshold = 0.1, 0.02

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        """x (3,) m, J (3, nv) and drift (3,), compiled."""
        return TaskState(*dyn.task_state(_dynamics.TASK_HAND_GUIDE, self.dim))

    def coordinate(self, dyn: RobotDynamics) -> np.ndarray:
        """The hand point relative to the base (3,), base axes, m; a new array."""
        return dyn.base_rotation().T @ (dyn.frame_position(dyn.cm.hand_frame) - dyn.base_position())


class PostureTask(Task):
    """The 9 actuated upper-body joints (waist, hip, arm_j0..6), rad.

    Wheels are left out so that the base stays free for the hand task; the
    thorax follows the hip through the wire.
    """

    JOINTS = UPPER_BODY_JOINTS
    name, dim = "posture", len(JOINTS)
    # The posture level keeps weakly controllable directions (through the base's
    # coupling) whose eigenvalues sit just above the rank cut: undamped, they
    # would flicker in and out of the rank with gains of 1e5.
    max_error, singular_threshold = 0.5, 1e-4

    def __init__(self, goal: np.ndarray, gains: Gains, dyn: RobotDynamics) -> None:
        super().__init__(goal, gains)
        self._q_index = np.array([dyn.cm.q_index(j) for j in self.JOINTS])
        self._jacobian = np.zeros((self.dim, dyn.nv))
        self._jacobian[np.arange(self.dim), [dyn.cm.v_index(j) for j in self.JOINTS]] = 1.0
        self._drift = np.zeros(self.dim)

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        """x (9,) rad read from q; J (9, nv) the constant selection of the joints' velocity columns, drift zero (the
        arrays are the task's own, shared between calls)."""
        return TaskState(dyn.q[self._q_index], self._jacobian, self._drift)


class BaseTask(Task):
    """The base on the floor: world x, y of its origin (m) and its heading psi (rad), (3,).

    The translation has `gains` (kp = 0: it only damps what the other tasks
    leave free) and yields: as a strict level it would cancel the push that the
    hand task's reaction, or an operator's pull, gives the base, and the base
    would not follow the hand. The heading has `heading_gains` and is strict:
    it holds its goal (the short way round) against the pull's moment, which
    would otherwise turn the robot (by tens of degrees over slope-guide, the arm
    pulled off the base's centre line). A hard pull lets a fraction through
    (relax_heading, control_core.modifiers.lead).
    """

    name, dim = "base", 3
    singular_threshold = 1e-4

    def __init__(self, goal: np.ndarray, gains: Gains, heading_gains: Gains | None = None) -> None:
        super().__init__(goal, gains)
        self.heading_gains = Gains(0.0, 0.0) if heading_gains is None else heading_gains
        self.yields = np.array([1.0, 1.0, 0.0])  # per row, the fraction it yields (the hierarchy kernel's)
        self._holds_heading = True

    def hold_heading(self, hold: bool) -> None:
        """Make the heading strict (held against what turns the base) or let it yield like the translation."""
        self._holds_heading = hold
        self.yields[2] = 0.0 if hold else 1.0

    def relax_heading(self, fraction: float) -> None:
        """While the heading is held: let `fraction` (0..1) of what turns the base through (0: strict)."""
        if self._holds_heading:
            self.yields[2] = fraction

    def reference(self, state: TaskState, xdot: np.ndarray) -> np.ndarray:
        """Desired acceleration (3,): the translation's PD on `gains` (m/s^2), the heading's on `heading_gains`
        (rad/s^2, the error taken the short way round); the errors unclipped."""
        ex, ey, epsi = (state.x - self.goal).tolist()
        vx, vy, vpsi = (xdot - self.goal_velocity).tolist()
        g = self.gains
        return np.array([-g.kp * ex - g.kv * vx, -g.kp * ey - g.kv * vy, _heading_pd(epsi, vpsi, self.heading_gains)])

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        """x (3,) m, m, rad, J (3, nv) and drift (3,), compiled."""
        return TaskState(*dyn.task_state(_dynamics.TASK_BASE, self.dim))

    def coordinate(self, dyn: RobotDynamics) -> np.ndarray:
        """(x, y, psi) (3,) m, m, rad from the placements alone."""
        px, py, _ = dyn.base_position().tolist()
        return np.array((px, py, _heading_angle(dyn)))


class HeadingTask(Task):
    """The base's heading psi (rad), (1,): BaseTask's third row as a level of its own.

    Goal mode needs it apart: the posture can only bring the arm back under a
    moving world goal by driving the base, so a base level above the posture
    must leave the translation free (the whole base level there tips the robot
    at the goal's first motion), while a heading left to the levels below it
    turns the robot by tens of degrees over slope-goal.
    """

    name, dim = "heading", 1
    singular_threshold = 1e-4

    def reference(self, state: TaskState, xdot: np.ndarray) -> np.ndarray:
        """The heading's PD acceleration (1,) rad/s^2, the error taken the short way round."""
        error, rate = float(state.x[0] - self.goal[0]), float(xdot[0] - self.goal_velocity[0])
        return np.array((_heading_pd(error, rate, self.gains),))

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        """x (1,) rad, J (1, nv) and drift (1,), compiled."""
        return TaskState(*dyn.task_state(_dynamics.TASK_HEADING, self.dim))

    def coordinate(self, dyn: RobotDynamics) -> np.ndarray:
        """psi (1,) rad from the placements alone."""
        return np.array((_heading_angle(dyn),))


def _heading_angle(dyn: RobotDynamics) -> float:
    """psi (rad) from the placements alone."""
    h0, h1 = dyn.heading_direction()
    return math.atan2(h1, h0)


def _heading_pd(error: float, rate_error: float, gains: Gains) -> float:
    """The heading's PD acceleration (rad/s^2), the error taken the short way round."""
    return -gains.kp * math.remainder(error, math.tau) - gains.kv * rate_error


# The posture of docs/design.md section 3, the model's home: zero except the elbow at 90 degrees.
NOMINAL_POSTURE = np.array([HOME_JOINTS.get(j, 0.0) for j in PostureTask.JOINTS])
