"""The simulated robot: MuJoCo physics behaving as the drives and the IMU would.

Shared by every stand-in for the real robot (the direct backend now, the
CANopen stand-in drives later). A drive applies torque only while enabled, and
clips it at its own limit; a disabled drive's joint holds on its brake (torso,
wheels) or is damped by dynamic braking (arm), through models.brakes. The
bus-level readout (encoders, drive torques, IMU) is all a controller may see;
ground truth stays here, for logs and metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Protocol

import mujoco
import numpy as np

import models
from control_core.backend import BusFeedback
from control_core.linalg import cross3
from models.brakes import DriveBrakes
from models.drive_check import load, wheel_index_of_geoms
from models.joints import ACTUATED_JOINTS, N_ACTUATED, WHEEL_JOINTS
from models.parameters import load_parameters
from models.state_conversion import actuated_addresses


@dataclass(frozen=True)
class ImuNoise:
    """Standard deviations of white noise: quaternion components (-), gyro (rad/s), accel (m/s^2)."""

    quat: float = 0.0
    gyro: float = 0.0
    accel: float = 0.0


class WorldTruth(NamedTuple):
    """The simulation's ground truth at one instant (what no bus carries): time_s s; qpos (nq,) and qvel (nv,)
    MuJoCo's state; wheel_load (3,) N each wheel's normal force; hand_position (3,) m and hand_velocity (3,)
    m/s of the hand site, world axes; wheel_slip (3,) m/s along each wheel's rolling direction;
    biarticular_error rad, |q_thorax - q_hip|."""

    time_s: float
    qpos: np.ndarray
    qvel: np.ndarray
    wheel_load: np.ndarray
    hand_position: np.ndarray
    hand_velocity: np.ndarray
    wheel_slip: np.ndarray
    biarticular_error: float


class WorldView(Protocol):
    """What the workstation reads of a simulated world and does to it, in this process or another's: its
    scene's MuJoCo model and file, its truth, its hand, the force on the hand."""

    model: mujoco.MjModel
    scene_path: Path

    def truth(self) -> WorldTruth:
        """The ground truth now."""
        ...

    def hand(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand site's position (3,) m and velocity (3,) m/s now, world axes (the grip's every tick)."""
        ...

    def apply_hand_force(self, force: np.ndarray) -> None:
        """A world force (3,) N on the hand, held until changed."""
        ...


class SimWorld:
    """A scene with Dreamer in it, stepped one control period at a time."""

    def __init__(self, scene: str, period_s: float = 1e-3, imu_noise: ImuNoise | None = None, seed: int = 0) -> None:
        self.scene = scene
        self.scene_path = models.scene_path(scene)
        self.model, self.data = load(scene)
        substeps = period_s / self.model.opt.timestep
        if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise models.ModelError(
                f"control period {period_s} s: expected a multiple of the timestep {self.model.opt.timestep} s"
            )
        self.substeps = round(substeps)
        if self.model.opt.cone != mujoco.mjtCone.mjCONE_ELLIPTIC:  # _contact_normal_forces reads elliptic rows
            raise models.ModelError(f"friction cone {self.model.opt.cone}: the simulated robot needs elliptic cones")
        self.period_s = period_s
        params = load_parameters()
        self._wheel_radius = params.base.wheel_radius
        self.brakes = DriveBrakes(self.model, params)
        self._qadr, self._vadr, self._actuator = actuated_addresses(self.model)
        self.torque_limits = self.model.actuator_ctrlrange[self._actuator, 1].copy()
        self._enabled = np.ones(N_ACTUATED, bool)
        self.set_enabled(np.zeros(N_ACTUATED, bool))  # the robot powers up with every drive disabled
        self._sensor = {}
        for name in ("imu_quat", "imu_gyro", "imu_accel"):
            sensor = self.model.sensor(name).id
            start = self.model.sensor_adr[sensor]
            self._sensor[name] = slice(start, start + self.model.sensor_dim[sensor])
        self._noise = imu_noise or ImuNoise()
        self._rng = np.random.default_rng(seed)
        self._applied = np.zeros(N_ACTUATED)
        self._normal_forces = np.zeros(3)
        self.hand_site = self.model.site("hand").id
        self._base_body = self.model.body("base").id
        self._wheel_bodies = np.array([self.model.body(f"{w}_link").id for w in WHEEL_JOINTS])
        self._wheel_of_geom = wheel_index_of_geoms(self.model)
        self._wheel_velocity = np.zeros(6)  # mj_objectVelocity's output, reused
        self._hip_q = self.model.jnt_qposadr[self.model.joint("hip").id]
        self._thorax_q = self.model.jnt_qposadr[self.model.joint("thorax").id]
        mujoco.mj_forward(self.model, self.data)
        self._normal_forces = self._contact_normal_forces()

    # -- drives ----------------------------------------------------------------
    def set_enabled(self, enabled: np.ndarray) -> None:
        """Per-drive power stage on or off (12,) bool; off engages brakes / dynamic braking."""
        if np.array_equal(enabled, self._enabled):  # every tick, and almost always unchanged
            return
        for i, joint in enumerate(ACTUATED_JOINTS):
            if bool(enabled[i]) != self._enabled[i]:
                self.brakes.set_enabled(self.data, joint, bool(enabled[i]))
        self._enabled = np.array(enabled, dtype=bool)

    def step(self, torque: np.ndarray) -> None:
        """Apply torques (12,) N m for one control period (disabled drives apply none)."""
        applied = np.where(self._enabled, np.clip(torque, -self.torque_limits, self.torque_limits), 0.0)
        self._applied = applied
        self.data.ctrl[self._actuator] = applied
        # step2 then step1: after each step the kinematics and the position and
        # velocity sensors describe the new state, so the IMU and the encoders
        # are sampled at the same instant (the accelerometer is one step old).
        for _ in range(self.substeps):
            mujoco.mj_step2(self.model, self.data)
            # Contact forces belong to the contacts of the step just solved: read
            # them before step1 rebuilds the contact list for the new state.
            self._normal_forces = self._contact_normal_forces()
            mujoco.mj_step1(self.model, self.data)

    def feedback(self) -> BusFeedback:
        """What the drives and the IMU report now."""
        d, s = self.data, self._sensor
        quat = d.sensordata[s["imu_quat"]].copy()
        gyro = d.sensordata[s["imu_gyro"]].copy()
        accel = d.sensordata[s["imu_accel"]].copy()
        n = self._noise
        if n.quat or n.gyro or n.accel:
            quat += self._rng.normal(scale=n.quat, size=4)
            quat /= np.linalg.norm(quat)
            gyro += self._rng.normal(scale=n.gyro, size=3)
            accel += self._rng.normal(scale=n.accel, size=3)
        return BusFeedback(
            time_s=float(d.time),
            position=d.qpos[self._qadr].copy(),
            velocity=d.qvel[self._vadr].copy(),
            torque=self._applied.copy(),
            enabled=self._enabled.copy(),
            fault=np.zeros(N_ACTUATED, bool),
            imu_quat=quat,
            imu_gyro=gyro,
            imu_accel=accel,
        )

    # -- the world outside the robot (scenarios, tests) ---------------------------
    def place_base(self, x: float) -> None:
        """Put the robot at world x on the terrain, aligned with the ground, at rest."""
        position, quat = models.terrain(self.scene).base_pose(x, self._wheel_radius)
        self.data.qpos[0:3], self.data.qpos[3:7] = position, quat
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._normal_forces = self._contact_normal_forces()

    def truth(self) -> WorldTruth:
        """The ground truth now (copies)."""
        d = self.data
        return WorldTruth(
            float(d.time),
            d.qpos.copy(),
            d.qvel.copy(),
            self._normal_forces.copy(),
            self.hand_position(),
            self.hand_velocity(),
            self.wheel_slip(),
            self.biarticular_error(),
        )

    def hand(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand site's position (3,) m and velocity (3,) m/s, world axes (a fifth of truth()'s work)."""
        return self.hand_position(), self.hand_velocity()

    def restore(self, truth: WorldTruth) -> None:
        """Put the robot in the state `truth` describes (its time, qpos and qvel), as another world left it."""
        d = self.data
        if truth.qpos.shape != d.qpos.shape or truth.qvel.shape != d.qvel.shape:
            raise models.ModelError(
                f"state of {truth.qpos.size} positions and {truth.qvel.size} velocities: this scene has "
                f"{d.qpos.size} and {d.qvel.size}"
            )
        d.time, d.qpos[:], d.qvel[:] = truth.time_s, truth.qpos, truth.qvel
        self.brakes.hold_here(d)  # the brakes engaged at power-up hold the restored angles, not the scene's start
        mujoco.mj_forward(self.model, self.data)
        self._normal_forces = self._contact_normal_forces()

    def apply_hand_force(self, force: np.ndarray) -> None:
        """A world force (3,) N at the hand site, e.g. an operator's grip (held until changed)."""
        body = self.model.site_bodyid[self.hand_site]
        point = self.data.site_xpos[self.hand_site]
        torque = cross3(point - self.data.xipos[body], force)
        self.data.xfrc_applied[body, :3] = force
        self.data.xfrc_applied[body, 3:] = torque

    def hand_position(self) -> np.ndarray:
        """Ground-truth position (3,) of the hand site, world, m."""
        return self.data.site_xpos[self.hand_site].copy()

    def hand_velocity(self) -> np.ndarray:
        """Ground-truth linear velocity (3,) of the hand site, world axes, m/s."""
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self.hand_site, vel, 0)
        return vel[3:]

    def wheel_normal_forces(self) -> np.ndarray:
        """Ground-truth normal force (3,) N of each wheel over the last step: the sum over its rollers' contacts."""
        return self._normal_forces.copy()

    def _contact_normal_forces(self) -> np.ndarray:
        # With elliptic cones (the model's) a contact's first constraint row is its normal force:
        # what mj_contactForce returns first, read for all contacts at once.
        contacts = self.data.contact
        wheel = self._wheel_of_geom[contacts.geom].max(axis=1)  # (ncon,): -1 off the wheels
        on_wheel = wheel >= 0
        normal = self.data.efc_force[contacts.efc_address[on_wheel]]
        # (bincount of no contacts at all counts in integers)
        return np.bincount(wheel[on_wheel], weights=normal, minlength=3).astype(float, copy=False)

    def wheel_slip(self) -> np.ndarray:
        """Ground-truth slip velocity (3,) m/s of each wheel's contact point along its rolling direction."""
        # In floats: a metric of every tick, and numpy's calls on 3-vectors cost more than the arithmetic.
        xmat, vel, r = self.data.xmat, self._wheel_velocity, self._wheel_radius
        nx, ny, nz = xmat[self._base_body, 2::3].tolist()  # the base z-axis, the ground normal
        slip = np.empty(3)
        for i, body in enumerate(self._wheel_bodies.tolist()):
            ax, ay, az = xmat[body, 2::3].tolist()  # the wheel's spin axis
            mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, body, vel, 0)
            wx, wy, wz, vx, vy, vz = vel.tolist()  # angular, then linear at the wheel centre, world axes
            ux, uy, uz = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax  # rolling direction n x a
            # The contact point, -r n from the centre, moves at v - r (w x n).
            cx, cy, cz = vx - r * (wy * nz - wz * ny), vy - r * (wz * nx - wx * nz), vz - r * (wx * ny - wy * nx)
            slip[i] = (ux * cx + uy * cy + uz * cz) / math.sqrt(ux * ux + uy * uy + uz * uz)
        return slip

    def biarticular_error(self) -> float:
        """Ground-truth |q_thorax - q_hip| (rad)."""
        return abs(float(self.data.qpos[self._thorax_q] - self.data.qpos[self._hip_q]))
