"""The simulated IMU node: orientation, angular rate and acceleration as three synchronous TPDOs.

Values in bus units (hw_bridge/PROTOCOL.md): quaternion w, x, y, z in 1/16384,
angular rate in 1e-3 rad/s, acceleration in 1e-2 m/s^2, both in the IMU frame.
"""

from __future__ import annotations

import numpy as np

from hw_bridge.can_bus import BusLink
from hw_bridge.pdo import (
    ACCEL_LSB,
    GYRO_LSB,
    IMU_ACCELERATION,
    IMU_ANGULAR_RATE,
    IMU_EDS,
    IMU_QUATERNION,
    IMU_TX_OBJECTS,
    QUAT_LSB,
    encode_i16,
)
from hw_bridge.sim_node import SimulatedNode

_FIELDS = tuple((o.index, o.subindex) for o in (*IMU_QUATERNION, *IMU_ANGULAR_RATE, *IMU_ACCELERATION))
# One LSB per field, in _FIELDS order, so that a reading is encoded in one vector operation.
_LSB = np.array([QUAT_LSB] * 4 + [GYRO_LSB] * 3 + [ACCEL_LSB] * 3)


class SimulatedImu(SimulatedNode):
    def __init__(self, node_id: int, link: BusLink) -> None:
        tx = ((0x1800, 0x1A00), (0x1801, 0x1A01), (0x1802, 0x1A02))
        super().__init__(node_id, IMU_EDS, link, tx, IMU_TX_OBJECTS)

    def publish(self, quat: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Send a reading: quat (4,) (w, x, y, z), gyro (3,) rad/s and accel (3,) m/s^2 in the IMU frame."""
        units = encode_i16(np.concatenate((quat, gyro, accel)), _LSB).tolist()
        self.values.update(zip(_FIELDS, units, strict=True))
        self.send_tpdos()
