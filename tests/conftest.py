"""Shared fixtures: the generated models, compiled once per session."""

from __future__ import annotations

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
