"""Building the controller stack at a state, for the control-core tests."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from control_core.constraints import ConstrainedDynamics
from control_core.controller import WholeBodyController
from control_core.dynamics import RobotDynamics
from control_core.linalg import psd_pinv
from control_core.posture import PostureMode
from control_core.tasks import (
    NOMINAL_POSTURE,
    BaseTask,
    ComTask,
    Gains,
    HandGuideTask,
    HandWorldTask,
    HeadingTask,
    PostureTask,
)


class Stack:
    """The controller on its own model. Guide mode: COM > hand (base axes) > posture (the first `levels`);
    goal mode (the core's order and its default gains as scaled there): COM > hand (world) > heading >
    posture > base."""

    def __init__(self, cm, levels=3, posture_mode=PostureMode.SELF_MOTION, goal_mode=False):
        self.cm = cm
        self.dyn = RobotDynamics(cm)
        self.cons = ConstrainedDynamics(self.dyn)
        if goal_mode:
            base = BaseTask(np.zeros(3), Gains(0.0, 0.5))
            base.hold_heading(False)
            tasks = [
                ComTask(np.zeros(2), Gains(120.0, 22.0)),
                HandWorldTask(np.zeros(3), Gains(80.0, 20.0)),
                HeadingTask(np.zeros(1), Gains(180.0, 27.0)),
                PostureTask(NOMINAL_POSTURE, Gains(30.0, 11.0), self.dyn),
                base,
            ]
        else:
            tasks = [
                ComTask(np.zeros(2), Gains(100.0, 20.0)),
                HandGuideTask(np.array([0.45, -0.2, 0.75]), Gains(50.0, 14.0)),
                PostureTask(NOMINAL_POSTURE, Gains(20.0, 9.0), self.dyn),
            ][:levels]
        self.tasks = tasks
        self.ctrl = WholeBodyController(self.cons, tasks, np.full(12, 1e9), dt=1e-3, posture_mode=posture_mode)

    def set_state(self, q, qdot_act):
        """q (20,) and actuated velocities (12,); the full qdot follows from the constraints."""
        v = self.cons.velocity_from_actuated(qdot_act)
        self.update(q, v)
        return v

    def update(self, q, v):
        self.dyn.update(q, v)
        self.cons.update()


def random_standing_state(cm, rng, tilt=0.15):
    q = cm.neutral()
    q[0:2] += rng.normal(scale=0.5, size=2)
    axis = rng.normal(size=3)
    q[3:7] = pin.Quaternion(pin.exp3(tilt * axis / np.linalg.norm(axis))).coeffs()
    q[7:] += rng.uniform(-0.3, 0.3, size=cm.model.nq - 7)
    q[cm.q_index("thorax")] = q[cm.q_index("hip")]  # the wire
    return q, rng.normal(scale=0.3, size=12)


def bent_state(cm, rng):
    """q (20,) at home with every joint moved up to 0.2 rad (the wire kept), and actuated velocities (12,)."""
    q = cm.neutral()
    q[7:] += rng.uniform(-0.2, 0.2, size=cm.model.nq - 7)
    q[cm.q_index("thorax")] = q[cm.q_index("hip")]
    return q, rng.normal(scale=0.3, size=12)


def task_accelerations(stack, tau):
    """qddot (nv,) of the model under tau (12,), and each task's acceleration J qddot + Jdot qdot."""
    qddot = stack.cons.forward_dynamics(tau)
    out = []
    for task in stack.tasks:
        st = task.evaluate(stack.dyn)
        out.append(st.jacobian @ qddot + st.drift)
    return qddot, out


def posture_projector(stack, keep: int = 0) -> tuple[np.ndarray, int]:
    """Phi (9, 9) of the self-motion law, rebuilt in numpy from the levels above the posture: the projector
    onto directions of the posture level's metric that its damped inverse inverts exactly, given the rank
    of the last tick's Phi (keep: 0 for none; control_core.linalg.psd_pinv); and how many directions the
    level keeps but damps (those Phi must leave out)."""
    unbar, phi = stack.cons.unbar_c, stack.cons.phi
    k = next(i for i, task in enumerate(stack.tasks) if isinstance(task, PostureTask))
    null = np.eye(12)
    for task in stack.tasks[:k]:
        j = task.evaluate(stack.dyn).jacobian @ unbar @ null
        lam, _ = psd_pinv(j @ phi @ j.T, task.singular_threshold)
        null = null - phi @ j.T @ lam @ j
    j_star = stack.tasks[k].evaluate(stack.dyn).jacobian @ unbar
    jp = j_star @ null
    scale = float(np.sum(j_star * (j_star @ phi)))
    metric = jp @ phi @ jp.T
    threshold = stack.tasks[k].singular_threshold
    _, rank, proj = psd_pinv(metric, threshold, scale, with_projector=True, keep=keep)
    values = np.linalg.eigvalsh(metric)
    return proj, rank - int(np.sum(values >= threshold * values[-1]))
