"""The wheel odometry: exact for rolling wheels, and a slipping wheel left out of the base's velocity."""

from __future__ import annotations

import numpy as np
import pytest

from control_core.backend import BusFeedback
from control_core.constraints import ConstrainedDynamics
from control_core.dynamics import RobotDynamics
from control_core.errors import ConfigError
from control_core.estimator import StateEstimator
from control_core.odometry import SLIP_RESIDUAL, WheelOdometry


@pytest.fixture(scope="module")
def twist_to_wheels(controller_model):
    return np.linalg.inv(ConstrainedDynamics(RobotDynamics(controller_model)).wheels_to_planar_twist)


def test_the_matrix_is_the_constraints_inverse(controller_model, twist_to_wheels):
    """Wheel speeds of a planar twist, put through UNbar_c, give that twist back (and no vertical motion)."""
    cons = ConstrainedDynamics(RobotDynamics(controller_model))
    twist = np.array([0.3, -0.2, 0.7])
    qdot = np.zeros(12)
    qdot[0:3] = twist_to_wheels @ twist
    v = cons.velocity_from_actuated(qdot)
    assert np.allclose(v[[0, 1, 5]], twist, atol=1e-12)
    assert np.allclose(v[2:5], 0.0, atol=1e-12)


def test_rolling_wheels_are_taken_as_they_are(twist_to_wheels):
    odometry = WheelOdometry(twist_to_wheels)
    rng = np.random.default_rng(1)
    for _ in range(20):
        twist = rng.normal(scale=(0.5, 0.5, 1.0))
        wheels = twist_to_wheels @ twist
        assert np.allclose(odometry.wheel_speeds(wheels, twist[2]), wheels, atol=1e-12)
        assert odometry.slipping is None
        assert np.allclose(odometry.velocity, twist[:2], atol=1e-12)


@pytest.mark.parametrize("wheel", [0, 1, 2])
def test_a_spinning_wheel_is_left_out(twist_to_wheels, wheel):
    odometry = WheelOdometry(twist_to_wheels)
    twist = np.array([0.5, 0.05, 0.1])
    rolling = twist_to_wheels @ twist
    odometry.wheel_speeds(rolling, twist[2])  # the base's motion so far
    spinning = rolling.copy()
    spinning[wheel] += 30.0  # lifted, spun up by its drive to several times its neighbours
    speeds = odometry.wheel_speeds(spinning, twist[2])
    assert odometry.slipping == wheel
    assert np.allclose(speeds, rolling, atol=1e-12)
    assert np.allclose(odometry.velocity, twist[:2], atol=1e-12)
    # Taken as rolling (the least-squares fit), the spin would have read as a fast base.
    fit = np.linalg.lstsq(twist_to_wheels[:, :2], spinning - twist_to_wheels[:, 2] * twist[2], rcond=None)[0]
    assert np.linalg.norm(fit - twist[:2]) > 1.0


def test_small_disagreement_is_fitted_not_rejected(twist_to_wheels):
    odometry = WheelOdometry(twist_to_wheels)
    twist = np.array([0.3, 0.0, 0.0])
    noisy = twist_to_wheels @ twist + np.array([0.5 * SLIP_RESIDUAL, 0.0, 0.0])
    odometry.wheel_speeds(noisy, 0.0)
    assert odometry.slipping is None


def test_bad_configuration_is_refused(twist_to_wheels):
    with pytest.raises(ConfigError, match="twist_to_wheels"):
        WheelOdometry(np.eye(2))
    with pytest.raises(ConfigError, match=r"residual_threshold = -1.0: expected a wheel speed > 0 rad/s"):
        WheelOdometry(twist_to_wheels, residual_threshold=-1.0)


def _feedback(qdot: np.ndarray, yaw_rate: float, quat: np.ndarray | None = None) -> BusFeedback:
    n = len(qdot)
    return BusFeedback(
        time_s=0.0,
        position=np.zeros(n),
        velocity=qdot,
        torque=np.zeros(n),
        enabled=np.ones(n, bool),
        fault=np.zeros(n, bool),
        imu_quat=np.array([1.0, 0.0, 0.0, 0.0]) if quat is None else quat,
        imu_gyro=np.array([0.0, 0.0, yaw_rate]),
        imu_accel=np.zeros(3),
    )


def test_the_estimator_drives_the_base_with_the_rolling_wheels_only(controller_model, twist_to_wheels):
    """A spinning wheel in the encoders: the estimated base velocity, the tick's wheel speeds (qdot_act, which the
    hand-force observer reads) and the odometry follow the other two wheels and the gyro."""
    cons = ConstrainedDynamics(RobotDynamics(controller_model))
    estimator = StateEstimator(cons, 1e-3, np.zeros(3))
    twist = np.array([0.4, 0.0, 0.2])
    qdot = np.zeros(12)
    qdot[0:3] = twist_to_wheels @ twist
    qdot[5] = 0.3  # an arm joint moving: passed through as measured
    estimator.update(_feedback(qdot, twist[2]))
    spinning = qdot.copy()
    spinning[1] += 30.0
    state = estimator.update(_feedback(spinning, twist[2]))
    assert estimator.wheels.slipping == 1
    assert np.allclose(state.v[[0, 1, 5]], twist, atol=1e-12)
    assert np.allclose(estimator.qdot_act, qdot, atol=1e-12)
    assert np.allclose(estimator.position, 2e-3 * np.array([0.4, 0.0, 0.0]), atol=1e-12)
    # Braked wheels are constraints: nothing of the wheels is estimated, and the odometry forgets.
    cons.set_wheels_locked(True)
    state = estimator.update(_feedback(spinning, 0.0))
    assert estimator.wheels.slipping is None and estimator.wheels.velocity == (0.0, 0.0)
    assert np.array_equal(estimator.qdot_act, spinning) and np.allclose(state.v[0:3], 0.0)


def test_the_odometry_follows_the_origin_when_the_base_pitches_on_its_contacts(controller_model):
    """Where the slope changes the base pitches about its contacts, the wheels still. The contact level does not
    move, the base origin `contact_depth` above it does: the odometry must follow it (the contact model alone
    left the base 1.4 cm behind over the ramp's 8 degree foot)."""
    cons = ConstrainedDynamics(RobotDynamics(controller_model))
    depth = cons.contact_depth
    assert depth == pytest.approx(controller_model.wheels[0].radius)  # the origin sits in the axle plane
    start = np.array([0.3, -0.2, 0.1])
    estimator = StateEstimator(cons, 1e-3, start)
    still = np.zeros(12)

    def normal(pitch: float) -> np.ndarray:  # the base z-axis, rotated about y by `pitch`
        return np.array([np.sin(pitch), 0.0, np.cos(pitch)])

    first, last = np.radians(2.0), -np.radians(8.0)  # already pitched at the start; then up the ramp
    for k, pitch in enumerate(np.linspace(first, last, 50)):
        state = estimator.update(_feedback(still, 0.0, np.array([np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0])))
        if k == 0:
            assert np.allclose(state.q[0:3], start, atol=1e-12)  # the start position is the origin's
        # the tick's model puts the origin at the tick's tilt
        assert np.allclose(state.q[0:3], estimator.position, atol=1e-12)
    assert np.allclose(estimator.position, start + depth * (normal(last) - normal(first)), atol=1e-12)
    assert abs(estimator.position[0] - start[0]) > 0.01  # the 1.7 cm that matter
