"""The prioritized, dynamically consistent whole-body compliant controller (docs/design.md section 3: eqs. 17, 48-53).

For levels k = 1..K in priority order, with J*_k = J_k UNbar_c and the
torque-space metric phi*:
  J*_{k|prec} = J*_k N*_prec,  Lambda*_{k|prec} = (J*_{k|prec} phi* J*_{k|prec}^T)^+,
  F_k = Lambda*_{k|prec} (a_k^ref + c_k - J*_k phi* tau_prec),  tau_k = J*_{k|prec}^T F_k,
  N*_prec <- N*_prec - Jbar*_{k|prec} J*_{k|prec},  Jbar* = phi* J*_{k|prec}^T Lambda*_{k|prec},
with c_k = J_k A^-1 p - Jdot_k qdot = J*_k w - Jdot_k qdot the exact task bias
under the constraints (w = phi* G^T (b + g), control_core.constraints), so that
xddot_k = J*_k phi* tau - c_k; a known external force (the operator's pull,
control_core.hand_force) adds its acceleration to the model: c_k loses
J*_k phi* G^T f. Lambda* uses the damped, rank-revealing
inverse of control_core.linalg at every level: the posture level is
rank-deficient by construction (9 coordinates, 7 free directions after COM and
hand), and any level can near a singularity.
The posture level may use the self-motion law (control_core.posture).
The level loop's arithmetic is compiled (control_core/_hierarchy.cpp, on Eigen, with
control_core.linalg.psd_pinv's inverse): through numpy its products of small
matrices are more than half of the tick (control_core.reference.Hierarchy is that numpy loop,
control_core.kernels selects it). The tasks' references stay here: each needs its
level's coordinate and rate alone, so all run between the kernel's two calls of a tick
(start: the stacked rows and their rates; solve: every level). The posture's self-motion
law needs its level's projector and runs in the kernel (control_core.posture calls the
same compiled law).

Limits (control_core.limits): the torque is the hold torque (every task acceleration at zero) plus each
level's share, its reference carried through the levels below it (the kernel gives the shares apart); a
limit (the support guard: every wheel pressed on the ground) lowers the levels' weights, the lowest levels
first, and the controller blends tau = hold + sum_k w_k share_k.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from control_core.constraints import ConstrainedDynamics
from control_core.errors import ConfigError
from control_core.kernels import kernels
from control_core.limits import Limit
from control_core.linalg import PHI_ENTER, RANK_RTOL, all_finite
from control_core.posture import PostureGains, PostureMode
from control_core.tasks import PostureTask, Task, TaskState


class LevelReport(NamedTuple):
    """One priority level at one tick: task error (dim,), a_ref (dim,), rank of its level."""

    name: str
    error: np.ndarray
    reference: np.ndarray
    rank: int


class ControlOutput(NamedTuple):
    """Torques (12,) N m in actuated order, after saturation at the drives' limits.

    tau_unsaturated: (12,) N m, what the law asked for; saturated: (12,) bool.
    levels: per priority level, its report. valid: False if the law produced
    a non-finite value and the previous torque was held instead.
    """

    tau: np.ndarray
    tau_unsaturated: np.ndarray
    saturated: np.ndarray
    levels: tuple[LevelReport, ...]
    valid: bool
    support_scale: float = 1.0  # 0..1, the top level's weight the limits let through (control_core.limits)


class WholeBodyController:
    """COM > hand > posture (or any task list), torque-level, dynamically consistent."""

    def __init__(
        self,
        constraints: ConstrainedDynamics,
        tasks: Sequence[Task],
        torque_limits: np.ndarray,
        dt: float,
        posture_mode: PostureMode = PostureMode.SELF_MOTION,
        posture_ke: float = 20.0,
        limits: Sequence[Limit] = (),
    ) -> None:
        if not tasks:
            raise ConfigError("tasks", list(tasks), "at least one task")
        if not (dt > 0 and np.isfinite(dt)):
            raise ConfigError("dt", dt, "a finite period > 0 s")
        self.cons = constraints
        self.tasks = list(tasks)
        self.torque_limits = np.asarray(torque_limits, dtype=float)
        self._lower_limits = -self.torque_limits
        self.dt = dt
        self.posture_mode = posture_mode
        self.posture_ke = posture_ke
        self.limits = list(limits)
        PostureGains(1.0, 1.0, posture_ke)  # validate ke once, here
        self._posture_gains: tuple = (None, None)  # ((task gains, ke), PostureGains) last used
        self.support_scale = 1.0  # the top level's weight the limits let through at the last tick
        self._last_tau = np.zeros(len(self.torque_limits))
        self._hierarchy = kernels().Hierarchy(constraints.n_act, RANK_RTOL, PHI_ENTER)

    def reset(self) -> None:
        """Forget the time history (Phi_dot), the held torque and the limits' last weight and state, e.g. after
        re-enabling."""
        self._hierarchy.forget()
        self._last_tau[:] = 0.0
        for limit in self.limits:
            limit.reset()
        self.support_scale = 1.0

    def compute(self) -> ControlOutput:
        """Torques for the current (already updated) dynamics and constraints.

        Three torque columns are carried through the levels in one (12, 3) array: the law's
        torque, the hold torque (the same with every reference zero) and the hold torque the law
        would give without the known external force. A yielding level cancels only that last part
        of the higher levels' effect on it (so gravity and the other biases are compensated once),
        not the part their references add, nor the external force's effect, its own or through the
        higher levels' compensation of it: the higher tasks, and an operator's pull, may move it,
        in the hold torque too. (The hold as the law with zero references lets the pull through as
        well: a hold that resisted it would stall the robot at the ramp's foot whenever the support
        guard scales the references away.)
        """
        cons, dyn = self.cons, self.cons.dyn
        phi = cons.phi
        tasks = self.tasks
        states: list[TaskState] = [task.evaluate(dyn) for task in tasks]
        # The kernel stacks every level's rows: J* = J G, the rates J v, and the columns'
        # biases, c_k with the external force twice and without it (rows, 3).
        rows = sum(task.dim for task in tasks)
        xdot_all, a_all = np.empty(rows), np.empty(rows)
        hierarchy = self._hierarchy
        hierarchy.start(
            [state.jacobian for state in states],
            [state.drift for state in states],
            cons.unbar_c,
            dyn.v,
            phi,
            cons.bias_columns,
            xdot_all,
        )
        # A level's reference needs its coordinate and rate alone, so every one is known before the
        # loop; the self-motion law needs its level's projector and runs in it.
        levels, errors, self_motion, row = [], [], None, 0
        for k, (task, state) in enumerate(zip(tasks, states, strict=True)):
            end = row + task.dim
            errors.append(state.x - task.goal)
            if self.posture_mode is PostureMode.SELF_MOTION and isinstance(task, PostureTask):
                gains = self._self_motion_gains(task)
                self_motion = (k, errors[-1], gains.kp, gains.kv, gains.ke, self.dt)
            else:
                a_all[row:end] = task.reference(state, xdot_all[row:end])  # for the posture: the naive law (eq. 29)
            levels.append((task.dim, task.singular_threshold, task.yields))
            row = end
        cols = np.empty((cons.n_act, 3))  # new each tick: tau and the reports outlive it
        shares = np.empty((cons.n_act, len(tasks))) if self.limits else None  # each level's share, for the limits
        ranks = hierarchy.solve(levels, a_all, cols, self_motion, None, shares)
        reports, row = [], 0
        for task, error, rank in zip(tasks, errors, ranks, strict=True):
            reports.append(LevelReport(task.name, error, a_all[row : row + task.dim], rank))
            row += task.dim
        tau, hold = cols[:, 0], cols[:, 1]
        scale = 1.0
        if self.limits:
            # tau = hold + sum_k w_k share_k: every limit lowers the levels' weights, the top level's last
            # (control_core.limits).
            weights = [1.0] * len(tasks)
            for limit in self.limits:
                limit.weigh(cons, cols, shares, weights)
            scale = weights[0]
            lowest = min(weights)
            # Every weight 1, the common tick: the law's torque as the levels gave it.
            if lowest == max(weights) < 1.0:  # one weight for every level: the plain blend
                tau = hold + scale * (tau - hold)
            elif lowest < 1.0:
                tau = hold + shares @ np.array(weights)
        self.support_scale = scale
        return self._limit(tau, tuple(reports), scale)

    def normal_forces(self, tau: np.ndarray) -> np.ndarray:
        """Wheel normal forces (3,) N that the constrained model predicts under torques tau (12,)."""
        return self.cons.normal_forces(tau)

    def _self_motion_gains(self, task: Task) -> PostureGains:
        """The self-motion law's gains (built and validated when the task's gains change, not every tick)."""
        key = (task.gains, self.posture_ke)
        if self._posture_gains[0] != key:
            self._posture_gains = (key, PostureGains(task.gains.kp, max(task.gains.kv, 1e-3), self.posture_ke))
        return self._posture_gains[1]

    def held(self, tau_unsaturated: np.ndarray | None = None, levels: tuple[LevelReport, ...] = ()) -> ControlOutput:
        """The last valid torque, flagged invalid: for a tick whose inputs (or law) could not be used."""
        held = self._last_tau.copy()
        unsaturated = held if tau_unsaturated is None else tau_unsaturated
        return ControlOutput(
            held, unsaturated, np.abs(held) >= self.torque_limits, levels, valid=False, support_scale=0.0
        )

    def _limit(self, tau: np.ndarray, reports: tuple[LevelReport, ...], scale: float) -> ControlOutput:
        if not all_finite(tau):  # a NaN or an infinity anywhere
            return self.held(tau, reports)
        clipped = np.minimum(np.maximum(tau, self._lower_limits), self.torque_limits)
        self._last_tau = clipped
        return ControlOutput(clipped, tau, clipped != tau, reports, valid=True, support_scale=scale)
