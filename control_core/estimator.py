"""State estimation from bus data only (docs/design.md section 3).

- base orientation: the IMU quaternion (the IMU is mounted on the chassis,
  aligned with the base frame);
- actuated joints: the drives' encoders and velocities; thorax = hip (the wire);
- the rest of qdot (base twist, thorax rate): qdot = UNbar_c qdot_act, which
  is the velocity consistent with every constraint (eq. 15);
- base yaw rate: the IMU gyro (its z, the base normal). qdot = UNbar_c qdot_act
  takes the yaw rate from the wheels, assuming none slips; a wheel that
  unloads spins freely, and its spin then reads as a yaw rate of the whole
  base (at the ramp's foot, a rate of the wrong sign and many times the base's
  own), which the heading terms of the COM task and the base damping
  answer with wheel torques that spin that wheel further. The gyro does not
  depend on the contacts. With it the wheels over-determine the base's planar
  velocity, and a slipping wheel is left out of it (control_core.odometry): the
  wheel speeds the rest of the tick sees (qdot_act) are the ones of that motion.
  (Roll and pitch rates stay zero, as the contact model has them: fed back,
  the gyro's pitch rate drove the hip against the base's rocking on its
  contacts until it tipped, filtered or not.)
- base position: odometry. The wheels measure the motion of the contact level:
  the base velocity of the contact model is, in truth, the velocity of the point
  `contact_depth` below the base origin along the base's z-axis (the base pitches
  about its contacts where the slope changes: at the ramp's foot the base origin,
  one wheel radius above the ground, moves 1.4 cm less than that point over the
  8 degrees, and slope-goal's hand, a world goal, missed it by as much). So that
  point is integrated, and the origin is put `contact_depth` above it along the
  IMU's z-axis: drift-free, where integrating the gyro's roll and pitch rates
  would turn any bias of theirs into a drift.
The estimator fills the shared RobotDynamics and ConstrainedDynamics for the
tick, so the controller reuses everything it computed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from control_core.backend import BusFeedback
from control_core.constraints import ConstrainedDynamics
from control_core.dynamics import RobotDynamics
from control_core.odometry import WheelOdometry
from models.joints import BASE


class EstimatedState(NamedTuple):
    """q (20,) and v (19,) of the controller model (Pinocchio conventions)."""

    q: np.ndarray
    v: np.ndarray


class StateEstimator:
    """The controller model's state each tick from the bus feedback alone: IMU attitude and yaw rate, encoders, the
    constraint-consistent velocity and the odometry the module describes.

    constraints: the tick's ConstrainedDynamics (and its RobotDynamics), which update() fills; dt: the tick period, s;
    start_position: the base origin (3,) at the first update, world, m.
    """

    def __init__(self, constraints: ConstrainedDynamics, dt: float, start_position: np.ndarray) -> None:
        self.cons = constraints
        self.dyn: RobotDynamics = constraints.dyn
        cm = self.dyn.cm
        self.dt = dt
        self._q_act = np.array([cm.q_index(j) for j in cm.actuated_joints])
        self._q_hip, self._q_thorax = cm.q_index("hip"), cm.q_index("thorax")
        self._start = np.array(start_position, dtype=float)  # the base origin at the first update, world, m
        self._depth = constraints.contact_depth
        # Under the origin, at the contact level, world, m (3 floats), and the base z-axis of the last
        # update (the IMU's).
        self._contact_point: tuple[float, float, float] | None = None
        self._normal = (0.0, 0.0, 1.0)
        self._q = cm.neutral()
        self.wheels = WheelOdometry(np.linalg.inv(constraints.wheels_to_planar_twist))
        # The actuated velocities (12,) rad/s of the last update: the encoders', the wheels' made
        # consistent with the base motion estimated from them and the gyro.
        self.qdot_act = np.zeros(len(cm.actuated_joints))

    def update(self, fb: BusFeedback) -> EstimatedState:
        """The state of this feedback, q (20,) a copy and v (19,); fills the shared RobotDynamics and
        ConstrainedDynamics at it and advances the odometry by one dt."""
        q = self._q
        # The base's pose in floats: at three and four entries numpy's calls cost more than the arithmetic.
        w, x, y, z = fb.imu_quat.tolist()
        nx, ny, nz = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)  # the base z-axis
        depth = self._depth
        if self._contact_point is None:  # the start position is the origin's
            sx, sy, sz = self._start.tolist()
            self._contact_point = (sx - depth * nx, sy - depth * ny, sz - depth * nz)
        self._normal = (nx, ny, nz)
        cx, cy, cz = self._contact_point
        q[0:3] = (cx + depth * nx, cy + depth * ny, cz + depth * nz)
        q[3:7] = (x, y, z, w)
        q[self._q_act] = fb.position
        q[self._q_thorax] = q[self._q_hip]
        yaw_rate = float(fb.imu_gyro[2])  # about the base normal (the IMU is aligned with the base)
        qdot = fb.velocity.copy()
        if self.cons.wheels_locked:
            self.wheels.reset()
        else:
            qdot[BASE] = self.wheels.wheel_speeds(qdot[BASE], yaw_rate)
        self.qdot_act = qdot
        v = self.cons.velocity_from_actuated(qdot)
        v[5] = yaw_rate
        self.dyn.update(q, v)
        self.cons.update()
        vx, vy, vz = self.dyn.base_velocity().tolist()
        dt = self.dt
        self._contact_point = (cx + dt * vx, cy + dt * vy, cz + dt * vz)
        return EstimatedState(q=q.copy(), v=v)

    @property
    def position(self) -> np.ndarray:
        """The odometry of the base origin (3,), world, m: the contact point integrated through the last
        update, the origin `contact_depth` above it at the last update's tilt (the start before any)."""
        if self._contact_point is None:
            return self._start.copy()
        return np.array(self._contact_point) + self._depth * np.array(self._normal)
