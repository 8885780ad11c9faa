"""A joint-level servo for exercising the simulation model without the whole-body controller.

It reads MuJoCo ground truth, so it belongs to tests, benchmarks and model
checks only, never to the product's control path. It holds the upper body by
joint PD and drives the base at a commanded planar twist: each wheel's spin
rate comes from its rolling constraint, tracked by a PI loop on its torque.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from models.joints import BASE, N_ACTUATED, UPPER_BODY, WHEEL_JOINTS
from models.state_conversion import actuated_addresses

# Joint PD gains for waist, hip, arm_j0..6 (N m/rad; damping = ratio * kp, s).
UPPER_KP = np.array([300.0, 2000.0, 200.0, 200.0, 100.0, 100.0, 20.0, 20.0, 20.0])
DAMPING_RATIO = 0.05
WHEEL_KP, WHEEL_KI = 4.0, 40.0  # N m s/rad, N m/rad
# The commanded twist slews at this rate (m/s^2, rad/s^2): a step in speed
# tips a tall robot onto its rear wheels.
MAX_ACCEL = 0.5


@dataclass(frozen=True)
class BaseTwist:
    """Commanded base velocity in the base frame: vx, vy (m/s) and yaw rate (rad/s)."""

    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0


class JointServo:
    """PD hold of the upper body at `hold` (9,) rad, PI wheel-rate tracking of a BaseTwist."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, wheel_radius: float) -> None:
        self._model = model
        self._qadr, self._vadr, self._actuator = actuated_addresses(model)
        self._wheel_body = [model.body(f"{w}_link").id for w in WHEEL_JOINTS]
        self._base = model.body("base").id
        self._limit = model.actuator_ctrlrange[self._actuator, 1]
        self.radius = wheel_radius
        self.hold = data.qpos[self._qadr[UPPER_BODY]].copy()
        self.twist = BaseTwist()
        self._slewed = np.zeros(3)  # vx, vy, yaw rate actually commanded now
        self._integral = np.zeros(3)

    def wheel_rates(self, data: mujoco.MjData, twist: np.ndarray) -> np.ndarray:
        """Spin rates (3,) rad/s that realise twist (vx, vy, yaw rate) without slip in each rolling direction.

        The contact point of wheel i (centre - R n) moves with the base at
        v + w x r_i; spinning at s_i adds R s_i u_i, with u_i = n x axle_i.
        """
        rot = data.xmat[self._base].reshape(3, 3)
        normal = rot[:, 2]
        v = rot[:, :2] @ twist[:2]
        w = twist[2] * normal
        axles = data.xmat[self._wheel_body].reshape(3, 3, 3)[:, :, 2]
        lever = data.xpos[self._wheel_body] - self.radius * normal - data.xpos[self._base]
        v_point = v + np.cross(w, lever)
        u = np.cross(normal, axles)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        return -np.einsum("ij,ij->i", u, v_point) / self.radius

    def torques(self, data: mujoco.MjData) -> np.ndarray:
        """Actuator torques (12,) N m in ACTUATED_JOINTS order, clipped at the drives' limits."""
        q, qd = data.qpos[self._qadr], data.qvel[self._vadr]
        tau = np.empty(N_ACTUATED)
        tau[UPPER_BODY] = UPPER_KP * (self.hold - q[UPPER_BODY]) - DAMPING_RATIO * UPPER_KP * qd[UPPER_BODY]
        dt = self._model.opt.timestep
        target = np.array([self.twist.vx, self.twist.vy, self.twist.yaw_rate])
        self._slewed += np.clip(target - self._slewed, -MAX_ACCEL * dt, MAX_ACCEL * dt)
        error = self.wheel_rates(data, self._slewed) - qd[BASE]
        self._integral += error * dt
        tau[BASE] = WHEEL_KP * error + WHEEL_KI * self._integral
        return np.minimum(np.maximum(tau, -self._limit), self._limit)

    def apply(self, data: mujoco.MjData) -> None:
        """Write this step's torques (torques()) to the actuators' controls."""
        data.ctrl[self._actuator] = self.torques(data)
