"""The compiled model terms (control_core/_dynamics.cpp) against Pinocchio's Python bindings.

The kernel rebuilds the model from the Python model's joints and inertias; these tests
pin that copy to the original: every term RobotDynamics exposes equals what Pinocchio's
own passes give on the controller model at random states, and the views are read-only;
the numpy reference (control_core.reference.Workspace) gives the same terms and task kinematics.
The tasks' kinematics are checked by finite differences in test_control_jacobians.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from control_core import _dynamics, reference
from control_core.dynamics import RobotDynamics, _joint_rows
from control_core.errors import ConfigError, ControlError, ShapeError

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def random_state(model, rng):
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    return q, rng.normal(size=model.nv)


def pinocchio_terms(model, q, v):
    data = model.createData()
    pin.computeAllTerms(model, data, q, v)
    pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
    pin.updateFramePlacements(model, data)
    pin.centerOfMass(model, data, pin.KinematicLevel.ACCELERATION, False)
    return data


def test_every_term_equals_pinocchio(controller_model):
    cm, model = controller_model, controller_model.model
    dyn = RobotDynamics(cm)
    rng = np.random.default_rng(3)
    frames = (model.getFrameId("root"), cm.hand_frame, cm.support_frame, cm.imu_frame)
    for _ in range(10):
        q, v = random_state(model, rng)
        dyn.update(q, v)
        d = pinocchio_terms(model, q, v)
        assert np.allclose(dyn.mass, d.M, rtol=0, atol=1e-12) and np.array_equal(dyn.mass, dyn.mass.T)
        assert np.allclose(dyn.bias, d.nle, rtol=0, atol=1e-12)
        for ours, theirs in (
            (dyn.com(), d.com[0]),
            (dyn.com_velocity(), d.vcom[0]),
            (dyn.com_drift(), d.acom[0]),
            (dyn.com_jacobian(), d.Jcom),
        ):
            assert np.allclose(ours, theirs, rtol=0, atol=1e-12)
        for f in frames:
            velocity = pin.getFrameVelocity(model, d, f, LWA)
            drift = pin.getFrameClassicalAcceleration(model, d, f, LWA)
            assert np.allclose(dyn.frame_position(f), d.oMf[f].translation, rtol=0, atol=1e-12)
            assert np.allclose(dyn.frame_jacobian(f), pin.getFrameJacobian(model, d, f, LWA), rtol=0, atol=1e-12)
            assert np.allclose(np.concatenate(dyn.frame_velocity(f)), velocity.vector, rtol=0, atol=1e-12)
            assert np.allclose(np.concatenate(dyn.frame_drift(f)), drift.vector, rtol=0, atol=1e-12)
        root = d.oMf[frames[0]]
        assert np.allclose(dyn.base_rotation(), root.rotation, rtol=0, atol=1e-12)
        assert np.allclose(dyn.base_velocity(), root.rotation @ v[:3], rtol=0, atol=1e-12)


TASKS = {
    _dynamics.TASK_COM: 2,
    _dynamics.TASK_HAND_GUIDE: 3,
    _dynamics.TASK_HAND_WORLD: 3,
    _dynamics.TASK_BASE: 3,
    _dynamics.TASK_HEADING: 1,
}


def test_the_reference_gives_the_same_terms_and_tasks(controller_model, monkeypatch):
    compiled = RobotDynamics(controller_model)
    monkeypatch.setenv("DREAMER_KERNELS", "numpy")
    ref = RobotDynamics(controller_model)
    assert isinstance(ref._ws, reference.Workspace)
    rng = np.random.default_rng(5)
    nv = controller_model.model.nv
    for _ in range(5):
        q, v = random_state(controller_model.model, rng)
        compiled.update(q, v)
        ref.update(q, v)
        ours, theirs = compiled._ws.views, ref._ws.views
        assert ours.keys() == theirs.keys()
        for name, value in ours.items():
            np.testing.assert_allclose(value, theirs[name], rtol=0, atol=1e-11, err_msg=name)
        for kind, dim in TASKS.items():
            out, ref_out = np.empty(dim * (nv + 2)), np.empty(dim * (nv + 2))
            compiled._ws.task(kind, out)
            ref._ws.task(kind, ref_out)
            np.testing.assert_allclose(out, ref_out, rtol=0, atol=1e-11, err_msg=f"task {kind}")


def test_positions_alone_equal_pinocchio(controller_model):
    cm, model = controller_model, controller_model.model
    dyn = RobotDynamics(cm)
    q, _ = random_state(model, np.random.default_rng(4))
    dyn.update_positions(q)
    d = model.createData()
    pin.centerOfMass(model, d, q, False)
    pin.updateFramePlacements(model, d)
    assert np.allclose(dyn.com(), d.com[0], rtol=0, atol=1e-12)
    assert np.allclose(dyn.frame_position(cm.hand_frame), d.oMf[cm.hand_frame].translation, rtol=0, atol=1e-12)
    for stale in (lambda: dyn.frame_jacobian(cm.hand_frame), dyn.base_velocity):
        with pytest.raises(ControlError, match="update_positions"):
            stale()


def test_the_views_are_read_only(controller_model):
    dyn = RobotDynamics(controller_model)
    with pytest.raises(ValueError, match="read-only"):
        dyn.mass[0, 0] = 1.0


@pytest.mark.parametrize("kind", [_dynamics.Workspace, reference.Workspace], ids=["compiled", "numpy"])
def test_bad_arguments_are_refused_by_name(controller_model, kind):
    cm, model = controller_model, controller_model.model
    dyn = RobotDynamics(cm)
    with pytest.raises(ShapeError, match="q: a float64 array of shape"):
        dyn.update(np.zeros(model.nq - 1), np.zeros(model.nv))
    with pytest.raises(ShapeError, match="v: a float64 array of shape"):
        dyn.update(cm.neutral(), np.zeros(model.nv + 1))
    with pytest.raises(ControlError, match="not tracked"):
        dyn.frame_position(model.getFrameId("palm"))
    rows = _joint_rows(model)
    frames = np.zeros((3, 13))
    frames[:, 1::4] = 1.0  # identity rotations
    gravity, armature = np.array([0.0, 0.0, -9.81]), np.zeros(model.nv)
    bad_kind = rows.copy()
    bad_kind[3, 0] = 7
    with pytest.raises(ConfigError, match=r"joint row 3 kind = 7\.0"):
        kind(bad_kind, frames, gravity, armature)
    bad_parent = rows.copy()
    bad_parent[2, 1] = 5  # a joint after it
    with pytest.raises(ConfigError, match=r"joint row 2 parent = 5.0: expected a joint before it \(0..2\)"):
        kind(bad_parent, frames, gravity, armature)
    with pytest.raises(ShapeError, match="armature"):
        kind(rows, frames, gravity, np.zeros(3))
    with pytest.raises(ConfigError, match="frames = 2: expected 3 rows or more"):
        kind(rows, frames[:2], gravity, armature)
    ws = kind(rows, frames, gravity, armature)
    with pytest.raises(ConfigError, match="task kind = 9"):
        ws.task(9, np.zeros(model.nv + 2))
    with pytest.raises(ShapeError, match=r"out: a writable C-contiguous float64 array of shape \(42,\)"):
        ws.task(_dynamics.TASK_COM, np.zeros(3 * (model.nv + 2)))
