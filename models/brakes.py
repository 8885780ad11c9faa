"""What a disabled drive does, switchable per joint at run time in MuJoCo.

On the real robot a disabled torso or wheel drive holds on its spring-applied
brake, and a disabled arm drive shorts its phases (dynamic braking), so the
arm hangs limp but damped. Here:
- a brake is a joint-lock equality (generated inactive, one per braked joint),
  engaged at the joint's current position by writing its polycoef and
  activating it in `data.eq_active`;
- dynamic braking is viscous joint damping, switched in `model.dof_damping`
  (MuJoCo's implicit integrators keep it stable).
`model.dof_damping` belongs to the model, so one DriveBrakes owns one model.
"""

from __future__ import annotations

import mujoco

from models.errors import ModelError
from models.joints import ACTUATED_JOINTS, ARM_JOINTS
from models.parameters import DEFAULT_PARAMETERS, Parameters, load_parameters


class DriveBrakes:
    """Per-drive enable state of a MuJoCo model of Dreamer; all drives start enabled."""

    def __init__(self, model: mujoco.MjModel, parameters: Parameters | None = None) -> None:
        p = parameters or load_parameters(DEFAULT_PARAMETERS)
        self._model = model
        self._damping = p.drives.arm_dynamic_braking_damping
        self._locks: dict[str, tuple[int, int]] = {}  # joint -> (equality id, qpos address)
        self._dampers: dict[str, tuple[int, float]] = {}  # joint -> (dof address, damping when enabled)
        for joint in p.drives.braked_joints:
            eq = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, f"brake_{joint}")
            if eq < 0:
                raise ModelError(f"model has no brake equality for joint {joint!r}")
            self._locks[joint] = (eq, int(model.jnt_qposadr[model.joint(joint).id]))
        for joint in ARM_JOINTS:
            dof = int(model.jnt_dofadr[model.joint(joint).id])
            self._dampers[joint] = (dof, float(model.dof_damping[dof]))
        self._enabled = dict.fromkeys(ACTUATED_JOINTS, True)

    def enabled(self, joint: str) -> bool:
        """Whether the drive of `joint` is enabled (KeyError for a joint with no drive)."""
        return self._enabled[joint]

    def set_enabled(self, data: mujoco.MjData, joint: str, enabled: bool) -> None:
        """Enable a drive (brake released) or disable it (brake on at the current angle)."""
        if joint not in self._enabled:
            raise ModelError(f"joint {joint!r} has no drive: expected one of {', '.join(ACTUATED_JOINTS)}")
        if joint in self._locks:
            eq, qadr = self._locks[joint]
            if not enabled and self._enabled[joint]:
                # The lock holds q - qpos0 = polycoef[0].
                self._model.eq_data[eq, 0] = data.qpos[qadr] - self._model.qpos0[qadr]
            data.eq_active[eq] = not enabled
        if joint in self._dampers:
            dof, nominal = self._dampers[joint]
            self._model.dof_damping[dof] = nominal if enabled else nominal + self._damping
        self._enabled[joint] = enabled

    def hold_here(self, data: mujoco.MjData) -> None:
        """The engaged brakes hold their joints where `data` has them now (after its state was set from outside:
        a lock engaged before that would pull its joint back to the old angle)."""
        for joint, (eq, qadr) in self._locks.items():
            if not self._enabled[joint]:
                self._model.eq_data[eq, 0] = data.qpos[qadr] - self._model.qpos0[qadr]

    def set_all(self, data: mujoco.MjData, enabled: bool, joints: tuple[str, ...] = ACTUATED_JOINTS) -> None:
        """Enable or disable every drive of `joints` (all of them by default), as set_enabled does."""
        for joint in joints:
            self.set_enabled(data, joint, enabled)
