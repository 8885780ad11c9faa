"""Dreamer's models: the MuJoCo world and the controller's Pinocchio model, from one source."""

from __future__ import annotations

from pathlib import Path

from models.errors import ModelError, ParameterError, UnknownSceneError
from models.paths import MJCF_DIR, ROBOT_FILES, scene_file
from models.terrain import TERRAINS, Terrain

SCENE_NAMES: tuple[str, ...] = tuple(TERRAINS)


def scene_path(name: str) -> Path:
    """Path of the loadable MJCF of scene `name` (one of SCENE_NAMES)."""
    if name not in TERRAINS:
        raise UnknownSceneError(name, SCENE_NAMES)
    return MJCF_DIR / scene_file(name)


def robot_path(variant: str = "rollers") -> Path:
    """Path of the robot alone: "rollers" (simulation) or "rigid" (controller source)."""
    if variant not in ROBOT_FILES:
        raise ModelError(f"robot variant {variant!r}: expected one of {', '.join(ROBOT_FILES)}")
    return MJCF_DIR / ROBOT_FILES[variant]


def terrain(name: str) -> Terrain:
    """The Terrain of scene `name` (one of SCENE_NAMES; UnknownSceneError otherwise)."""
    if name not in TERRAINS:
        raise UnknownSceneError(name, SCENE_NAMES)
    return TERRAINS[name]


__all__ = [
    "SCENE_NAMES",
    "ModelError",
    "ParameterError",
    "Terrain",
    "UnknownSceneError",
    "robot_path",
    "scene_path",
    "terrain",
]
