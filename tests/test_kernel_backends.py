"""The closed loop on the compiled kernels and on their numpy reference (control_core.kernels): the same to
round-off over a second of control, the whole law on and the hand pushed halfway."""

from __future__ import annotations

import numpy as np
import pytest

from control_core.core import ControlCore
from control_core.errors import ConfigError
from control_core.intent import IntentBox
from control_core.kernels import selected
from hw_bridge.direct import DirectBackend
from hw_bridge.sim_world import SimWorld

TICKS = 1000  # 1 s at 1 kHz


def closed_loop(cm) -> tuple[np.ndarray, np.ndarray]:
    """Torques (TICKS, 12) and the simulator's qpos (TICKS, nq) of a second on the flat, pushed at the hand."""
    world = SimWorld("flat")
    backend = DirectBackend(world)
    box = IntentBox()
    box.update(upper_body_enabled=True, base_enabled=True)
    core = ControlCore(cm, 1e-3, box, world.data.qpos[0:3].copy())
    torques, qpos = [], []
    for k in range(TICKS):
        if k == TICKS // 2:
            world.apply_hand_force(np.array([20.0, 0.0, 0.0]))
        command, _ = core.tick(backend.read())
        backend.write(command)
        torques.append(command.torque.copy())
        qpos.append(world.data.qpos.copy())
    return np.array(torques), np.array(qpos)


def test_the_numpy_reference_runs_the_same_closed_loop(controller_model, monkeypatch):
    monkeypatch.setenv("DREAMER_KERNELS", "compiled")
    tau, qpos = closed_loop(controller_model)
    monkeypatch.setenv("DREAMER_KERNELS", "numpy")
    ref_tau, ref_qpos = closed_loop(controller_model)
    assert np.abs(tau).max() > 1.0  # the law acted
    np.testing.assert_allclose(ref_tau, tau, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref_qpos, qpos, rtol=0, atol=1e-9)


def test_an_unknown_backend_is_refused(monkeypatch):
    monkeypatch.setenv("DREAMER_KERNELS", "fortran")
    with pytest.raises(ConfigError, match="DREAMER_KERNELS = 'fortran': expected compiled or numpy"):
        selected()
