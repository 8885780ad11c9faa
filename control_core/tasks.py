"""Operational tasks behind one small abstraction.

A Task has two methods: `evaluate(dyn)` gives its coordinate x, Jacobian J
(dim, nv) and drift Jdot qdot at the dynamics' state, and
`reference(state, xdot)` gives the acceleration it wants (a PD law on its
goal). The controller only sees TaskState, so adding a task (an orientation, a
joint limit) does not touch it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from control_core.constraints import skew
from control_core.dynamics import RobotDynamics
from control_core.errors import ConfigError


@dataclass(frozen=True)
class TaskState:
    """A task at one tick. x: (dim,), jacobian: (dim, nv), drift: (dim,) = Jdot qdot."""

    x: np.ndarray
    jacobian: np.ndarray
    drift: np.ndarray


@dataclass(frozen=True)
class Gains:
    """PD gains of a task: kp (1/s^2) and kv (1/s), both finite and >= 0."""

    kp: float
    kv: float

    def __post_init__(self) -> None:
        for name, value, top in (("kp", self.kp, 1e5), ("kv", self.kv, 1e3)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= top):
                raise ConfigError(f"gain {name}", value, f"a finite number in [0, {top:g}]")


class Task(ABC):
    """A controlled coordinate with a goal and PD gains."""

    name: str
    dim: int

    def __init__(self, goal: np.ndarray, gains: Gains) -> None:
        self.goal = self._checked_goal(goal)
        self.gains = gains

    def _checked_goal(self, goal: np.ndarray) -> np.ndarray:
        goal = np.asarray(goal, dtype=float)
        if goal.shape != (self.dim,) or not np.all(np.isfinite(goal)):
            raise ConfigError(f"{self.name} goal", goal.tolist(), f"{self.dim} finite numbers")
        return goal

    def set_goal(self, goal: np.ndarray) -> None:
        self.goal = self._checked_goal(goal)

    @abstractmethod
    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        """x, J and Jdot qdot at the dynamics' (q, v)."""

    def reference(self, state: TaskState, xdot: np.ndarray) -> np.ndarray:
        """Desired acceleration (dim,): a_ref = -kp (x - goal) - kv xdot."""
        return -self.gains.kp * (state.x - self.goal) - self.gains.kv * xdot


class ComTask(Task):
    """Horizontal position of the whole-robot COM relative to the wheels' contact centroid.

    x = S (c - (1/3) sum_i p_i), S the world x, y rows, p_i = wheel centre - R n
    (n the base z-axis). The contact points are geometric points, not material
    ones: p_i moves with the base and the wheel centre, not with the spin, so
    J_p = J_centre + R [n]x J_w,base (from n_dot = w_base x n).
    Goal zero: the COM over the middle of the support triangle.
    """

    name, dim = "com", 2

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        n = dyn.base_rotation()[:, 2]
        jw_base = dyn.base_jacobian()[3:]
        _, w = dyn.base_velocity()
        _, alpha = dyn.base_drift()
        n_ddot = np.cross(alpha, n) + np.cross(w, np.cross(w, n))
        wheels = dyn.cm.wheels
        centroid = np.zeros(3)
        j_centroid = np.zeros((3, dyn.nv))
        a_centroid = np.zeros(3)
        for i, wheel in enumerate(wheels):
            centroid += dyn.wheel_center(i) - wheel.radius * n
            j_centroid += dyn.wheel_jacobian(i)[:3] + wheel.radius * skew(n) @ jw_base
            a_centroid += dyn.wheel_drift(i)[0] - wheel.radius * n_ddot
        k = 1.0 / len(wheels)
        return TaskState(
            x=(dyn.com() - k * centroid)[:2],
            jacobian=(dyn.com_jacobian() - k * j_centroid)[:2],
            drift=(dyn.com_drift() - k * a_centroid)[:2],
        )


class HandWorldTask(Task):
    """Goal mode: the hand point in the world (3,), m."""

    name, dim = "hand", 3

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        frame = dyn.cm.hand_frame
        return TaskState(
            x=dyn.frame_position(frame).copy(),
            jacobian=dyn.frame_jacobian(frame)[:3],
            drift=dyn.frame_drift(frame)[0],
        )


class HandGuideTask(Task):
    """Guide mode: the hand point relative to the base, in base axes (3,), m.

    x = R^T r with r = p_hand - p_base. Then xdot = R^T (rdot - w x r), so
    J = R^T (J_hand - J_base + [r]x J_w,base), and at zero joint acceleration
    xddot = R^T (rddot - alpha x r - w x rdot - w x (rdot - w x r)).
    Its equilibrium puts the body at the goal offset behind the hand, so the
    base follows wherever the hand is led.
    """

    name, dim = "hand", 3

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        frame = dyn.cm.hand_frame
        rot = dyn.base_rotation()
        r = dyn.frame_position(frame) - dyn.base_position()
        j_base = dyn.base_jacobian()
        jacobian = rot.T @ (dyn.frame_jacobian(frame)[:3] - j_base[:3] + skew(r) @ j_base[3:])
        v_hand, _ = dyn.frame_velocity(frame)
        v_base, w = dyn.base_velocity()
        a_hand, _ = dyn.frame_drift(frame)
        a_base, alpha = dyn.base_drift()
        r_dot = v_hand - v_base
        relative = r_dot - np.cross(w, r)
        drift = rot.T @ (a_hand - a_base - np.cross(alpha, r) - np.cross(w, r_dot) - np.cross(w, relative))
        return TaskState(x=rot.T @ r, jacobian=jacobian, drift=drift)


class PostureTask(Task):
    """The 9 actuated upper-body joints (waist, hip, arm_j0..6), rad.

    Wheels are left out so that the base stays free for the hand task; the
    thorax follows the hip through the wire.
    """

    name, dim = "posture", 9
    JOINTS = ("waist", "hip", "arm_j0", "arm_j1", "arm_j2", "arm_j3", "arm_j4", "arm_j5", "arm_j6")

    def __init__(self, goal: np.ndarray, gains: Gains, dyn: RobotDynamics) -> None:
        super().__init__(goal, gains)
        self._q_index = np.array([dyn.cm.q_index(j) for j in self.JOINTS])
        self._jacobian = np.zeros((self.dim, dyn.nv))
        self._jacobian[np.arange(self.dim), [dyn.cm.v_index(j) for j in self.JOINTS]] = 1.0
        self._drift = np.zeros(self.dim)

    def evaluate(self, dyn: RobotDynamics) -> TaskState:
        return TaskState(x=dyn.q[self._q_index], jacobian=self._jacobian, drift=self._drift)


# The posture of DESIGN.md: zero except the elbow at 90 degrees.
NOMINAL_POSTURE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0])
