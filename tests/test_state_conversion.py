"""MuJoCo <-> Pinocchio state conversion, frames and wheel geometry agree between engines."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import models
from models.state_conversion import StateMap


@pytest.fixture(scope="module")
def roller_mj():
    return mujoco.MjModel.from_xml_path(str(models.robot_path("rollers")))


def random_mj_state(model, rng):
    data = mujoco.MjData(model)
    data.qpos[:] = rng.uniform(-1, 1, model.nq)
    data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
    data.qvel[:] = rng.normal(size=model.nv)
    return data


def test_round_trip_keeps_every_value_and_leaves_rollers_alone(roller_mj, controller_model):
    smap = StateMap(roller_mj, controller_model.model)
    rng = np.random.default_rng(1)
    for _ in range(10):
        data = random_mj_state(roller_mj, rng)
        q, v = smap.q_to_pin(data.qpos), smap.v_to_pin(data.qpos, data.qvel)
        assert np.allclose(q[3:7], [*data.qpos[4:7], data.qpos[3]])  # (x, y, z, w)
        qpos, qvel = rng.normal(size=roller_mj.nq), rng.normal(size=roller_mj.nv)
        before_q, before_v = qpos.copy(), qvel.copy()
        smap.q_to_mj(q, qpos)
        smap.v_to_mj(q, v, qvel)
        shared_q = np.r_[np.arange(7), smap.mj_hinge_q]
        shared_v = np.r_[np.arange(6), smap.mj_hinge_v]
        assert np.allclose(qpos[shared_q], data.qpos[shared_q], atol=1e-15)
        assert np.allclose(qvel[shared_v], data.qvel[shared_v], atol=1e-14)
        rollers_q = np.setdiff1d(np.arange(roller_mj.nq), shared_q)
        rollers_v = np.setdiff1d(np.arange(roller_mj.nv), shared_v)
        assert len(rollers_q) == 36 and np.array_equal(qpos[rollers_q], before_q[rollers_q])
        assert np.array_equal(qvel[rollers_v], before_v[rollers_v])


def test_velocity_frames_match_by_finite_differences(rigid_mj, rigid_map, controller_model):
    """Integrate MuJoCo's qpos by its qvel; Pinocchio's v must be the same motion."""
    pm = controller_model.model
    rng = np.random.default_rng(2)
    dt = 1e-7
    for _ in range(10):
        data = random_mj_state(rigid_mj, rng)
        q0 = rigid_map.q_to_pin(data.qpos)
        qpos1 = data.qpos.copy()
        mujoco.mj_integratePos(rigid_mj, qpos1, data.qvel, dt)
        v_fd = pin.difference(pm, q0, rigid_map.q_to_pin(qpos1)) / dt
        assert np.allclose(v_fd, rigid_map.v_to_pin(data.qpos, data.qvel), rtol=1e-5, atol=1e-5)


def test_hand_imu_and_wheel_frames_agree(rigid_mj, rigid_map, controller_model):
    cm = controller_model
    pd = cm.model.createData()
    rng = np.random.default_rng(4)
    for _ in range(10):
        data = random_mj_state(rigid_mj, rng)
        mujoco.mj_kinematics(rigid_mj, data)
        q = rigid_map.q_to_pin(data.qpos)
        pin.framesForwardKinematics(cm.model, pd, q)
        for site, frame in (("hand", cm.hand_frame), ("imu", cm.imu_frame)):
            assert np.allclose(pd.oMf[frame].translation, data.site_xpos[rigid_mj.site(site).id], atol=1e-12)
        assert np.allclose(pd.oMf[cm.imu_frame].rotation, data.site_xmat[rigid_mj.site("imu").id].reshape(3, 3))
        for wheel in cm.wheels:
            placement = pd.oMi[wheel.joint_id]
            body = rigid_mj.body(f"{wheel.name}_link").id
            assert np.allclose(placement.act(wheel.center), data.xpos[body], atol=1e-12)
            axle = placement.rotation @ wheel.axle
            assert np.allclose(axle, data.xmat[body].reshape(3, 3)[:, 2], atol=1e-12)
            # The axle is radial in the base frame, as the parameters say.
            base_rot = data.xmat[rigid_mj.body("base").id].reshape(3, 3)
            radial = base_rot.T @ (data.xpos[body] - data.xpos[rigid_mj.body("base").id])
            assert np.allclose(base_rot.T @ axle, radial / np.linalg.norm(radial), atol=1e-12)
        assert wheel.radius == pytest.approx(0.10)


def test_controller_model_indices(controller_model):
    cm = controller_model
    assert (cm.model.nq, cm.model.nv) == (20, 19)
    assert cm.actuated_joints[:5] == ("wheel_1", "wheel_2", "wheel_3", "waist", "hip")
    assert list(cm.actuated_v) == [6, 7, 8, 9, 10, *range(12, 19)]
    assert (cm.hip_v, cm.thorax_v) == (10, 11)
    assert list(cm.torque_limits) == [30, 30, 30, 25, 200, 40, 40, 20, 20, 4, 8, 8]
