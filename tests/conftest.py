"""Shared fixtures: the generated models, compiled once per session; the tests' own CAN channel folder."""

from __future__ import annotations

import os
import shutil
import tempfile
import threading
import time

import mujoco
import pytest

import models
from hw_bridge.unix_can import SOCKET_DIR_ENV
from models.controller_model import ControllerModel, build_controller_model
from models.state_conversion import StateMap


@pytest.fixture(scope="session", autouse=True)
def private_can_channels():
    """The tests' dreamer_unix channels in a folder of their own: a `workstation serve --link sim` running on the
    same machine is never joined (nor disturbed) by a test, and a test's stand-in never by it. The stand-in
    processes the tests start inherit the variable."""
    folder = tempfile.mkdtemp(prefix="dcan-tests")
    before = os.environ.get(SOCKET_DIR_ENV)
    os.environ[SOCKET_DIR_ENV] = folder
    yield folder
    if before is None:
        del os.environ[SOCKET_DIR_ENV]
    else:
        os.environ[SOCKET_DIR_ENV] = before
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def can_folder(monkeypatch):
    """A dreamer_unix channel folder of one test's own (short: a Unix socket's path has at most 107 bytes); the
    processes the test starts inherit it."""
    folder = tempfile.mkdtemp(prefix="dcan")
    monkeypatch.setenv(SOCKET_DIR_ENV, folder)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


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
