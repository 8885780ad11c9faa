"""Which kernels the control core builds: the compiled ones (control_core/_hierarchy.cpp, _constraints.cpp,
_dynamics.cpp), or their numpy reference (control_core.reference), chosen at run time.

The environment variable DREAMER_KERNELS, read each time a kernel object is built (RobotDynamics,
ConstrainedDynamics, WholeBodyController, HandForceObserver), selects them: `compiled` (the default) or
`numpy`, which runs the same algebra through numpy and Pinocchio's Python bindings: a new task can be
prototyped, and a divergence of the compiled code found, without C++. Both give the same closed loop to
round-off (tests/test_kernel_backends.py).
"""

from __future__ import annotations

import os
from typing import NamedTuple

from control_core import _constraints, _dynamics, _hierarchy
from control_core.errors import ConfigError

VARIABLE = "DREAMER_KERNELS"


class Kernels(NamedTuple):
    """One implementation of every kernel, under the compiled modules' names."""

    Hierarchy: type
    self_motion: object
    Reduction: type
    HandResidual: type
    Workspace: type


COMPILED = Kernels(
    _hierarchy.Hierarchy, _hierarchy.self_motion, _constraints.Reduction, _constraints.HandResidual, _dynamics.Workspace
)


def selected() -> str:
    """The kernels DREAMER_KERNELS selects: "compiled" (unset too) or "numpy" (anything else: ConfigError)."""
    name = os.environ.get(VARIABLE, "compiled")
    if name not in ("compiled", "numpy"):
        raise ConfigError(VARIABLE, name, "compiled or numpy")
    return name


def kernels() -> Kernels:
    """The kernels to build now (selected())."""
    if selected() == "compiled":
        return COMPILED
    from control_core import reference  # Pinocchio's Python passes: imported only when asked for

    return Kernels(
        reference.Hierarchy, reference.self_motion, reference.Reduction, reference.HandResidual, reference.Workspace
    )
