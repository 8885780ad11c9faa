"""Shared fixtures: the generated models, compiled once per session."""

from __future__ import annotations

import threading
import time

import mujoco
import pytest

import models
from models.controller_model import ControllerModel, build_controller_model
from models.state_conversion import StateMap


@pytest.fixture(scope="session")
def controller_model() -> ControllerModel:
    return build_controller_model()


@pytest.fixture(scope="session")
def rigid_mj() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(models.robot_path("rigid")))


@pytest.fixture(scope="session")
def rigid_map(rigid_mj, controller_model) -> StateMap:
    return StateMap(rigid_mj, controller_model.model)


@pytest.fixture
def no_leaks():
    """Fails the test if it leaves a thread running (a bus notifier, a heartbeat, a watchdog)."""
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        leaked = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not leaked:
            return
        time.sleep(0.02)
    pytest.fail(f"threads left running: {[t.name for t in leaked]}")
