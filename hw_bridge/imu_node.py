"""The simulated IMU node: orientation, angular rate and acceleration as three synchronous TPDOs.

Values in bus units (hw_bridge/PROTOCOL.md): quaternion w, x, y, z in 1/16384,
angular rate in 1e-3 rad/s, acceleration in 1e-2 m/s^2, both in the IMU frame.
"""

from __future__ import annotations

import numpy as np

from hw_bridge.can_bus import BusLink
from hw_bridge.pdo import (
    IMU_EDS,
    IMU_LSB,
    IMU_TX_OBJECTS,
    encode_i16,
)
from hw_bridge.sim_node import SimulatedNode

_FIELDS = tuple(IMU_TX_OBJECTS)  # (index, subindex) of every field, in IMU_LSB order


class SimulatedImu(SimulatedNode):
    """The IMU node `node_id` on `link`: three synchronous TPDOs (quaternion, angular rate, acceleration)."""

    def __init__(self, node_id: int, link: BusLink) -> None:
        tx = ((0x1800, 0x1A00), (0x1801, 0x1A01), (0x1802, 0x1A02))
        super().__init__(node_id, IMU_EDS, link, tx, IMU_TX_OBJECTS)

    def publish(self, quat: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Send a reading: quat (4,) (w, x, y, z), gyro (3,) rad/s and accel (3,) m/s^2 in the IMU frame."""
        units = encode_i16(np.concatenate((quat, gyro, accel)), IMU_LSB).tolist()
        self.values.update(zip(_FIELDS, units, strict=True))
        self.send_tpdos()
