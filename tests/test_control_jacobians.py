"""Finite-difference checks of every task Jacobian and drift, and of J_c."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from control_core.constraints import ConstrainedDynamics
from control_core.dynamics import RobotDynamics
from control_core.errors import ControlError
from control_core.tasks import (
    NOMINAL_POSTURE,
    BaseTask,
    ComTask,
    Gains,
    HandGuideTask,
    HandWorldTask,
    HeadingTask,
    PostureTask,
    TaskState,
)

EPS = 1e-6


def random_state(cm, rng):
    q = cm.neutral()
    q[0:3] += rng.normal(scale=0.3, size=3)
    axis = rng.normal(size=3)
    quat = pin.Quaternion(pin.exp3(0.3 * axis / np.linalg.norm(axis)))
    q[3:7] = quat.coeffs()
    q[7:] += rng.uniform(-0.5, 0.5, size=cm.model.nq - 7)
    return q, rng.normal(size=cm.model.nv)


@pytest.fixture(scope="module")
def dyn(controller_model):
    return RobotDynamics(controller_model)


def make_tasks(dyn):
    g = Gains(1.0, 1.0)
    return [
        ComTask(np.zeros(2), g),
        HandWorldTask(np.zeros(3), g),
        HandGuideTask(np.zeros(3), g),
        PostureTask(NOMINAL_POSTURE, g, dyn),
        BaseTask(np.zeros(3), g),
        HeadingTask(np.zeros(1), g),
    ]


def evaluate_at(dyn, task, q, v):
    dyn.update(q, v)
    return task.evaluate(dyn)


TASK_IDS = ["com", "hand_world", "hand_guide", "posture", "base", "heading"]


@pytest.mark.parametrize("index", range(len(TASK_IDS)), ids=TASK_IDS)
def test_task_jacobian_and_drift_by_finite_differences(dyn, index):
    task = make_tasks(dyn)[index]
    model = dyn.model
    rng = np.random.default_rng(10 + index)
    for _ in range(5):
        q, v = random_state(dyn.cm, rng)
        state = evaluate_at(dyn, task, q, v)
        fd = np.zeros_like(state.jacobian)
        for k in range(model.nv):
            dq = np.zeros(model.nv)
            dq[k] = EPS
            plus = evaluate_at(dyn, task, pin.integrate(model, q, dq), v).x
            minus = evaluate_at(dyn, task, pin.integrate(model, q, -dq), v).x
            fd[:, k] = (plus - minus) / (2 * EPS)
        assert np.allclose(state.jacobian, fd, atol=1e-7), np.abs(state.jacobian - fd).max()
        # Drift: d/dt (J v) along q(t) = integrate(q, v t), zero joint acceleration.
        jv_plus = evaluate_at(dyn, task, pin.integrate(model, q, v * EPS), v).jacobian @ v
        jv_minus = evaluate_at(dyn, task, pin.integrate(model, q, -v * EPS), v).jacobian @ v
        assert np.allclose(state.drift, (jv_plus - jv_minus) / (2 * EPS), atol=1e-6)


def constraint_at(dyn, q, v):
    cons = ConstrainedDynamics(dyn)
    dyn.update(q, v)
    cons.update()
    return cons


def test_contact_rows_are_the_material_contact_point_velocity(dyn):
    """Rolling rows: u . (velocity of the wheel point now at the contact); normal rows: n . centre velocity."""
    model, data = dyn.model, dyn.model.createData()
    rng = np.random.default_rng(20)
    for _ in range(5):
        q, v = random_state(dyn.cm, rng)
        cons = constraint_at(dyn, q, v)
        jc = cons.jacobian.copy()
        assert np.allclose(jc[0, [dyn.cm.hip_v, dyn.cm.thorax_v]], [1.0, -1.0]) and np.count_nonzero(jc[0]) == 2
        pin.framesForwardKinematics(model, data, q)
        for i, wheel in enumerate(dyn.cm.wheels):
            placement = data.oMi[wheel.joint_id]
            n = cons.normal
            local_point = placement.actInv(placement.translation - wheel.radius * n)
            u = np.cross(n, placement.rotation @ wheel.axle)
            u /= np.linalg.norm(u)
            fd_point, fd_centre = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            for k in range(model.nv):
                dq = np.zeros(model.nv)
                dq[k] = EPS
                points = []
                for sign in (1, -1):
                    pin.framesForwardKinematics(model, data, pin.integrate(model, q, sign * dq))
                    points.append(
                        (data.oMi[wheel.joint_id].act(local_point), data.oMi[wheel.joint_id].translation.copy())
                    )
                fd_point[:, k] = (points[0][0] - points[1][0]) / (2 * EPS)
                fd_centre[:, k] = (points[0][1] - points[1][1]) / (2 * EPS)
            pin.framesForwardKinematics(model, data, q)
            assert np.allclose(jc[1 + 2 * i], u @ fd_point, atol=1e-7)
            assert np.allclose(jc[2 + 2 * i], n @ fd_centre, atol=1e-7)


def world_contact_rows(dyn, q):
    """The wheel rows of J_c from Pinocchio's world-axes frame Jacobians at q (independent of the constant rows)."""
    model, data = dyn.model, dyn.model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    n = data.oMf[model.getFrameId("root")].rotation[:, 2]
    rows = []
    for wheel in dyn.cm.wheels:
        frame = model.getFrameId(wheel.name)
        jac = pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
        u = np.cross(n, data.oMf[frame].rotation @ wheel.axle)
        u /= np.linalg.norm(u)
        rows += [u @ jac[:3] - np.cross(u, -wheel.radius * n) @ jac[3:], n @ jac[:3]]
    return np.array(rows)


def test_constraint_rows_are_constant_and_their_drift_is_zero(dyn):
    """In Pinocchio's base-axes velocity the contact rows do not depend on q, so Jdot_c qdot = 0."""
    model = dyn.model
    rng = np.random.default_rng(21)
    for _ in range(5):
        q, v = random_state(dyn.cm, rng)
        cons = constraint_at(dyn, q, v)
        assert np.allclose(cons.jacobian[1:7], world_contact_rows(dyn, q), atol=1e-12)
        plus = world_contact_rows(dyn, pin.integrate(model, q, v * EPS)) @ v
        minus = world_contact_rows(dyn, pin.integrate(model, q, -v * EPS)) @ v
        assert np.allclose(cons.drift, 0.0) and np.allclose((plus - minus) / (2 * EPS), 0.0, atol=1e-6)


@pytest.mark.parametrize("index", range(len(TASK_IDS)), ids=TASK_IDS)
def test_coordinate_is_the_evaluated_coordinate(dyn, index):
    task = make_tasks(dyn)[index]
    rng = np.random.default_rng(30 + index)
    for _ in range(5):
        q, v = random_state(dyn.cm, rng)
        x = evaluate_at(dyn, task, q, v).x
        assert np.allclose(task.coordinate(dyn), x, atol=1e-12)
        dyn.update(pin.neutral(dyn.model), np.zeros(dyn.nv))
        dyn.update_positions(q)  # the placements alone, as for ground-truth metrics
        assert np.allclose(task.coordinate(dyn), x, atol=1e-12)
        if index != 3:  # the posture's J and drift are constants; every other task needs the motion terms
            with pytest.raises(ControlError, match="update_positions"):
                task.evaluate(dyn)


def test_the_heading_is_held_the_short_way_round(dyn):
    """A heading just past +pi held at just below it: a small error, whichever task holds it."""
    g = Gains(10.0, 0.0)
    goal, psi = np.pi - 0.01, -np.pi + 0.01  # 0.02 rad apart across the wrap
    heading = HeadingTask(np.array([goal]), g)
    base = BaseTask(np.array([0.0, 0.0, goal]), Gains(0.0, 0.0), g)
    a = heading.reference(TaskState(np.array([psi]), np.zeros((1, dyn.nv)), np.zeros(1)), np.zeros(1))
    b = base.reference(TaskState(np.array([0.0, 0.0, psi]), np.zeros((3, dyn.nv)), np.zeros(3)), np.zeros(3))
    assert a[0] == pytest.approx(-10.0 * 0.02) and b[2] == pytest.approx(-10.0 * 0.02)
