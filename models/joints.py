"""Dreamer's actuated joints: their names in the drives' order, and the groups of that order.

Every array of one value per drive (torques, encoders, enable flags, faults, the topology's
joints, the MJCF's motors) is in ACTUATED_JOINTS order: the three omni wheels, then the
upper body (waist, hip, the arm's seven joints). The thorax is not here: it has no drive,
the biarticular wire makes it follow the hip. The slices index such an array by group.
"""

from __future__ import annotations

import math

ACTUATED_JOINTS: tuple[str, ...] = (
    "wheel_1", "wheel_2", "wheel_3", "waist", "hip",
    "arm_j0", "arm_j1", "arm_j2", "arm_j3", "arm_j4", "arm_j5", "arm_j6",
)  # fmt: skip
N_ACTUATED = len(ACTUATED_JOINTS)

BASE = slice(0, 3)  # the base's drives: the three wheels
UPPER_BODY = slice(3, N_ACTUATED)  # waist, hip, arm
TORSO = slice(3, 5)  # waist, hip
ARM = slice(5, N_ACTUATED)  # arm_j0 .. arm_j6

WHEEL_JOINTS = ACTUATED_JOINTS[BASE]
UPPER_BODY_JOINTS = ACTUATED_JOINTS[UPPER_BODY]
ARM_JOINTS = ACTUATED_JOINTS[ARM]

# Posture of the "home" keyframe: upright, elbow at 90 degrees (forearm forward).
HOME_JOINTS = {"arm_j3": math.pi / 2}
