"""The operator's pull on the hand, estimated (control_core.hand_force) and put into the tick's model.

Only while the whole-body law drives a free base in guide mode: only there does the operator hold the hand,
and in goal mode the estimate would be the model's errors read as a hand force, which disturbs the COM task.
The intent's hand_force_feedforward switches it; a switch changes the model, so the core blends the torque
over (the update says when).
"""

from __future__ import annotations

import numpy as np

from control_core.constraints import ConstrainedDynamics
from control_core.hand_force import HandForceObserver
from control_core.tuning import HandForceSettings


class ForceFeedforward:
    """The estimated pull F (3,) N, world axes, as J_hand^T F in the tick's constrained model."""

    def __init__(self, cons: ConstrainedDynamics, dt: float, settings: HandForceSettings, on: bool) -> None:
        self.cons = cons
        self.observer = HandForceObserver(cons, dt, settings.cutoff_hz)
        self.on = on

    def update(self, on: bool, observing: bool, qdot_act: np.ndarray, tau_applied: np.ndarray) -> bool:
        """One tick, after the constraints' update. on: the intent's switch; observing: the law drives a free
        base in guide mode; qdot_act (12,) rad/s, tau_applied (12,) N m: the last period's. True when the
        switch changed (the model changes: blend the torque over)."""
        switched = on is not self.on
        self.on = on
        if not (on and observing):
            self.observer.reset()
            return switched
        force = self.observer.update(qdot_act, tau_applied)
        dyn = self.cons.dyn
        self.cons.set_external(force.dot(dyn.frame_jacobian(dyn.cm.hand_frame)[:3]))  # J_hand^T F
        return switched
