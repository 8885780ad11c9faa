"""Limits: inequalities on the tick's torque, behind one small contract (Limit).

The law's torque is affine in the task references: between the hold torque (every task acceleration at
zero) and the full one. A Limit gives the largest weight in [0, 1] of the references that keeps its
inequality, from the constrained model of the tick and the controller's three torque columns; the
controller takes the smallest over its limits and blends. A new limit is one module here and one entry in
the list ControlCore gives its controller.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from control_core.constraints import ConstrainedDynamics


class Limit(ABC):
    """An inequality the controller keeps by scaling the task references."""

    @abstractmethod
    def scale(self, cons: ConstrainedDynamics, cols: np.ndarray) -> float:
        """The largest weight in [0, 1] of the references this limit admits. cols (12, 3) N m: the law's
        torque, the hold torque and the hold torque without the known external force."""

    @abstractmethod
    def reset(self) -> None:
        """Forget what the last tick left (the law was switched off)."""
