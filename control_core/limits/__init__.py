"""Limits: inequalities on the tick's torque, behind one small contract (Limit).

The law's torque is the hold torque (every task acceleration at zero) plus each level's share, its reference
carried through the levels below it: tau = hold + sum_k w_k share_k, and with every weight w_k at 1 the law's
full torque. A Limit lowers the weights to what keeps its inequality, from the top level down (a level's
weight is cut only where the levels above it, at theirs, leave the inequality no room): the priorities above
the level it cuts stay exact, as an inequality solved inside the strict hierarchy. Each level's share is in
the null space of the strict levels above it, so scaling a level's share scales only its own acceleration
and the lower levels'. The controller passes the weights through its limits in order, and blends. A new
limit is one module here and one entry in the list ControlCore gives its controller.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from control_core.constraints import ConstrainedDynamics


class Limit(ABC):
    """An inequality the controller keeps by scaling the levels' references."""

    @abstractmethod
    def weigh(self, cons: ConstrainedDynamics, cols: np.ndarray, shares: np.ndarray, weights: list[float]) -> None:
        """Lower, in place, the levels' weights (each in [0, 1], priority order) to what this limit admits.
        cols (12, 3) N m: the law's torque, the hold torque and the hold torque without the known external
        force; shares (12, levels) N m: each level's share of the law's torque beyond the hold."""

    @abstractmethod
    def reset(self) -> None:
        """Forget what the last tick left (the law was switched off)."""
