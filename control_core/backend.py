"""What crosses the bus, and the boundary the loop reaches the robot through.

A Backend has two methods: `read()` returns the latest BusFeedback and
`write(command)` sends one DriveCommand; for a simulated robot, write is the
SYNC that advances the physics by one period. The MuJoCo backend without CAN
(hw_bridge.direct) and the CAN master (hw_bridge) both implement it, so the
control core never knows which one it drives. Only bus-level quantities pass:
never simulator ground truth.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from models.joints import N_ACTUATED


@dataclass(frozen=True)
class BusFeedback:
    """One cycle of feedback, SI units, actuated order (wheel_1..3, waist, hip, arm_j0..6).

    time_s: s, the bus clock; position: (12,) rad (encoders); velocity: (12,) rad/s;
    torque: (12,) N m (drive-reported); enabled: (12,) bool (Operation enabled);
    fault: (12,) bool; imu_quat: (4,) (w, x, y, z) base orientation in the world;
    imu_gyro: (3,) rad/s in the IMU frame; imu_accel: (3,) m/s^2 in the IMU frame.
    """

    time_s: float
    position: np.ndarray
    velocity: np.ndarray
    torque: np.ndarray
    enabled: np.ndarray
    fault: np.ndarray
    imu_quat: np.ndarray
    imu_gyro: np.ndarray
    imu_accel: np.ndarray

    def __post_init__(self) -> None:
        # The control core's compiled kernels read float64 arrays: a backend's lists or float32
        # arrays are converted once here rather than refused inside the tick.
        for name in ("position", "velocity", "torque", "imu_quat", "imu_gyro", "imu_accel"):
            value = getattr(self, name)
            if not (isinstance(value, np.ndarray) and value.dtype == np.float64):
                object.__setattr__(self, name, np.asarray(value, dtype=float))


@dataclass(frozen=True)
class DriveCommand:
    """One cycle of commands: torque (12,) N m and enable (12,) bool, actuated order."""

    torque: np.ndarray
    enable: np.ndarray

    @classmethod
    def disabled(cls) -> DriveCommand:
        """Every drive disabled at zero torque: the brakes and dynamic braking hold the robot."""
        return cls(np.zeros(N_ACTUATED), np.zeros(N_ACTUATED, bool))


class Backend(ABC):
    """The robot as the control loop sees it."""

    @abstractmethod
    def read(self) -> BusFeedback:
        """The latest complete feedback."""

    @abstractmethod
    def write(self, command: DriveCommand) -> None:
        """Send the cycle's commands (and, for a simulator, advance it one period)."""
