"""Building the controller stack at a state, for the control-core tests."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from control_core.constraints import ConstrainedDynamics
from control_core.controller import WholeBodyController
from control_core.dynamics import RobotDynamics
from control_core.posture import PostureMode
from control_core.tasks import NOMINAL_POSTURE, ComTask, Gains, HandGuideTask, PostureTask


class Stack:
    def __init__(self, cm, levels=3, posture_mode=PostureMode.SELF_MOTION):
        self.cm = cm
        self.dyn = RobotDynamics(cm)
        self.cons = ConstrainedDynamics(self.dyn)
        tasks = [
            ComTask(np.zeros(2), Gains(100.0, 20.0)),
            HandGuideTask(np.array([0.45, -0.2, 0.75]), Gains(50.0, 14.0)),
            PostureTask(NOMINAL_POSTURE, Gains(20.0, 9.0), self.dyn),
        ][:levels]
        self.tasks = tasks
        self.ctrl = WholeBodyController(
            self.cons, tasks, np.full(12, 1e9), dt=1e-3, posture_mode=posture_mode, min_normal_force=None
        )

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
