"""The MuJoCo model behaves like the robot: holonomic base, ramp climb, wire, brakes."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import models
from models.brakes import DriveBrakes
from models.drive_check import drive_over, load
from models.joint_servo import BaseTwist, JointServo
from models.joints import ACTUATED_JOINTS, WHEEL_JOINTS
from models.mjcf_builder import rolling_radius_ripple
from models.parameters import load_parameters

PARAMS = load_parameters()
RADIUS = PARAMS.base.wheel_radius


def run(model, data, servo, seconds):
    for _ in range(round(seconds / model.opt.timestep)):
        servo.apply(data)
        mujoco.mj_step(model, data)


def base_twist(model, data) -> np.ndarray:
    """Ground-truth (vx, vy, yaw rate) in the base frame."""
    rot = data.xmat[model.body("base").id].reshape(3, 3)
    return np.r_[(rot.T @ data.qvel[0:3])[:2], data.qvel[5]]


@pytest.mark.parametrize(
    "twist", [BaseTwist(vx=0.3), BaseTwist(vy=0.3), BaseTwist(yaw_rate=0.6)], ids=["forward", "sideways", "yaw"]
)
def test_holonomic_base_tracks_commanded_velocity_within_2_percent(twist):
    model, data = load("flat")
    servo = JointServo(model, data, RADIUS)
    servo.twist = twist
    run(model, data, servo, 2.0)  # slew up and settle
    samples = []
    for _ in range(1500):
        servo.apply(data)
        mujoco.mj_step(model, data)
        samples.append(base_twist(model, data))
    # Compare as speeds of the wheels' circle (yaw rate times its radius): m/s throughout.
    scale = np.array([1.0, 1.0, PARAMS.base.wheel_center_radius])
    measured = np.mean(samples, axis=0) * scale
    commanded = np.array([twist.vx, twist.vy, twist.yaw_rate]) * scale
    speed = np.max(np.abs(commanded))
    assert np.all(np.abs(measured - commanded) <= 0.02 * speed), (measured, commanded)


def test_rollers_roll_without_judder():
    assert rolling_radius_ripple(PARAMS) <= 1.0e-3
    model, data = load("flat")
    servo = JointServo(model, data, RADIUS)
    servo.twist = BaseTwist(vx=0.3)
    run(model, data, servo, 1.5)
    heights = []
    for _ in range(2000):  # 0.6 m: several roller pitches of every wheel
        servo.apply(data)
        mujoco.mj_step(model, data)
        heights.append(data.qpos[2])
    assert np.ptp(heights) <= 1.5e-3


def test_base_climbs_slope8_onto_the_platform_with_wheels_down():
    result = drive_over("slope8", speed=0.35)
    terrain = models.terrain("slope8")
    assert result.end_x_m >= terrain.ramp_end_x + 0.5, "did not reach the platform"
    assert result.end_z_m == pytest.approx(terrain.platform_height + RADIUS, abs=0.01)
    assert np.all(result.max_wheel_airtime_s <= 0.050), result.max_wheel_airtime_s
    assert not result.tipped


@pytest.mark.parametrize("hip,waist", [(0.93, 2.09), (-0.2, -2.09), (0.93, -2.09)])
def test_wire_keeps_thorax_on_hip_at_torso_extremes(hip, waist):
    model, data = load("flat")
    servo = JointServo(model, data, RADIUS)
    servo.hold[0:2] = [waist, hip]
    q_hip = model.jnt_qposadr[model.joint("hip").id]
    q_thorax = model.jnt_qposadr[model.joint("thorax").id]
    worst = 0.0
    for _ in range(3000):
        servo.apply(data)
        mujoco.mj_step(model, data)
        worst = max(worst, abs(data.qpos[q_thorax] - data.qpos[q_hip]))
    assert abs(data.qpos[q_hip] - hip) < 0.1, "the torso did not reach the extreme"
    assert worst < 1e-3


@pytest.mark.parametrize("scene,x", [("flat", 0.0), ("slope8", 2.2)], ids=["flat", "ramp"])
def test_disabled_drives_hold_on_brakes_and_the_arm_hangs(scene, x):
    model, data = load(scene)
    position, quat = models.terrain(scene).base_pose(x, RADIUS)
    data.qpos[0:3], data.qpos[3:7] = position, quat
    mujoco.mj_forward(model, data)
    brakes = DriveBrakes(model)
    brakes.set_all(data, enabled=False)
    data.ctrl[:] = 0.0
    for _ in range(1000):  # settle onto the ground; the arm swings down
        mujoco.mj_step(model, data)
    settled = data.qpos.copy()
    for _ in range(4000):
        mujoco.mj_step(model, data)
    joints = {j: model.jnt_qposadr[model.joint(j).id] for j in ACTUATED_JOINTS}
    assert np.linalg.norm(data.qpos[0:3] - settled[0:3]) < 1e-3, "the base moved on its brakes"
    for j in ("wheel_1", "wheel_2", "wheel_3", "waist", "hip"):
        assert abs(data.qpos[joints[j]] - settled[joints[j]]) < 1e-3, j
    elbow = joints["arm_j3"]
    assert data.qpos[elbow] < 0.5, "the elbow should have dropped from 90 degrees: the arm is limp"
    z_axis = data.xmat[model.body("base").id].reshape(3, 3)[:, 2]
    assert z_axis @ models.terrain(scene).normal(x) > np.cos(np.radians(2)), "the robot tipped"


def test_brakes_release_when_enabled():
    model, data = load("flat")
    brakes = DriveBrakes(model)
    brakes.set_all(data, enabled=False)
    brakes.set_enabled(data, "wheel_1", True)
    wheel = model.jnt_qposadr[model.joint("wheel_1").id]
    start = data.qpos[wheel]
    data.ctrl[model.actuator("wheel_1").id] = 2.0
    for _ in range(300):
        mujoco.mj_step(model, data)
    # Two braked wheels leave the base one planar degree of freedom, which wheel 1 drives.
    assert abs(data.qpos[wheel] - start) > 0.05
    assert brakes.enabled("wheel_1") and not brakes.enabled("wheel_2")
    dof = model.jnt_dofadr[model.joint("arm_j0").id]
    assert model.dof_damping[dof] == pytest.approx(PARAMS.drives.arm_dynamic_braking_damping)
    brakes.set_all(data, enabled=True)
    assert model.dof_damping[dof] == 0.0


def test_wheel_slip_is_the_contact_point_velocity_along_the_rolling_direction():
    """A base translating at v with wheel i spinning at w_i: slip_i = u_i . v + w_i u_i . (a_i x -r n)."""
    from hw_bridge.sim_world import SimWorld
    from models.state_conversion import actuated_addresses

    world = SimWorld("slope8")
    m, d = world.model, world.data
    rng = np.random.default_rng(3)
    dofs = actuated_addresses(m).qvel[:3]
    for _ in range(3):
        d.qvel[:] = 0.0
        v, spin = rng.normal(size=3), rng.normal(size=3)
        d.qvel[0:3], d.qvel[dofs] = v, spin
        mujoco.mj_forward(m, d)
        n = d.xmat[m.body("base").id].reshape(3, 3)[:, 2]
        expected = []
        for i, w in enumerate(WHEEL_JOINTS):
            axle = d.xmat[m.body(f"{w}_link").id].reshape(3, 3)[:, 2]
            u = np.cross(n, axle) / np.linalg.norm(np.cross(n, axle))
            expected.append(u @ v + spin[i] * (u @ np.cross(axle, -RADIUS * n)))
        assert np.allclose(world.wheel_slip(), expected, atol=1e-9)


def test_wheel_normal_forces_are_mujocos_contact_forces_summed_per_wheel():
    """The readout (the normal rows of efc_force) against mj_contactForce, contact by contact, while the base
    drives on the ramp under random wheel torques; off the ground every wheel reads 0.0 N (floats)."""
    from hw_bridge.sim_world import SimWorld
    from models.drive_check import wheel_index_of_geoms

    world = SimWorld("slope8")
    world.place_base(1.0)
    world.set_enabled(np.ones(12, bool))
    m, d = world.model, world.data
    wheel_of = wheel_index_of_geoms(m)
    rng = np.random.default_rng(5)
    frame, seen = np.zeros(6), 0
    for _ in range(200):
        world.step(np.r_[rng.normal(scale=5.0, size=3), np.zeros(9)])
        mujoco.mj_step2(m, d)  # the readout belongs to the contacts just solved (SimWorld.step)
        expected = np.zeros(3)
        for i in range(d.ncon):
            wheel = max(wheel_of[d.contact[i].geom1], wheel_of[d.contact[i].geom2])
            if wheel >= 0:
                mujoco.mj_contactForce(m, d, i, frame)
                expected[wheel] += frame[0]
                seen += 1
        assert np.allclose(world._contact_normal_forces(), expected, rtol=1e-12, atol=1e-9)
        mujoco.mj_step1(m, d)
    assert seen > 200
    d.qpos[2] += 0.5
    mujoco.mj_forward(m, d)
    airborne = world._contact_normal_forces()
    assert airborne.dtype == np.float64 and np.array_equal(airborne, np.zeros(3))


def test_a_restored_state_stays_where_another_world_left_it():
    """A link switch carries the robot to a new world (SimWorld.restore): its brakes, engaged at power-up, hold the
    restored wheel angles, not the scene's start ones."""
    from hw_bridge.sim_world import SimWorld

    moved = SimWorld("flat")
    moved.set_enabled(np.ones(12, bool))
    torque = np.zeros(12)
    torque[0:3] = [3.0, -1.5, -1.5]  # the wheels roll the base away
    for _ in range(400):
        moved.step(torque)
    moved.set_enabled(np.zeros(12, bool))
    for _ in range(300):
        moved.step(np.zeros(12))  # on its brakes: at rest
    here = moved.truth()
    assert np.linalg.norm(here.qpos[0:2]) > 0.02, "the base moved"
    fresh = SimWorld("flat")  # powers up disabled, its brakes at the scene's start
    fresh.restore(here)
    for _ in range(300):
        fresh.step(np.zeros(12))
    assert np.linalg.norm(fresh.truth().qpos[0:2] - here.qpos[0:2]) < 1e-3
