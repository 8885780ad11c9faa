"""A simulated operator who grips Dreamer's hand and leads it along a path.

The grip is a spring-damper between a moving grip point and the hand site,
its force capped (a person lets go of nothing, but pulls no harder than that).
The grip point follows the terrain: it keeps its height above the ground under
it, so leading the hand "up the ramp" climbs with the ramp. This lives in the
simulated world: it reads ground truth (the hand site) like a person's arm would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from models.terrain import Terrain


@dataclass(frozen=True)
class Grip:
    """Grip spring (N/m), damping (N s/m) and force cap (N)."""

    stiffness: float = 600.0
    damping: float = 60.0
    max_force: float = 60.0

    def force(self, grip: np.ndarray, grip_velocity: np.ndarray, hand: np.ndarray, hand_velocity: np.ndarray):
        """World force (3,) N on the hand."""
        f = self.stiffness * (grip - hand) + self.damping * (grip_velocity - hand_velocity)
        norm = float(np.linalg.norm(f))
        return f if norm <= self.max_force else f * (self.max_force / norm)


class GuidePath:
    """A grip point moving at a set speed (m/s, along the ground), along world x or `angle` rad off it.

    It keeps its height over the ground under the robot, `lead` metres behind
    the grip (the hand's reach ahead of the base): an operator walking beside
    the robot holds the hand at the same height above the floor the robot is
    on, and does not lift it before the robot reaches the ramp.
    """

    def __init__(
        self, terrain: Terrain, start: np.ndarray, speed: float, lead: float = 0.0, angle: float = 0.0
    ) -> None:
        self.terrain = terrain
        self.start = np.array(start, dtype=float)
        self.lead = lead
        self.clearance = self.start[2] - terrain.height(self.start[0] - lead)
        self.speed = speed
        self.x, self.y = float(self.start[0]), float(self.start[1])
        self._cos, self._sin = math.cos(angle), math.sin(angle)
        self.direction = 0  # +1 forward, -1 back, 0 still

    def step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt; the grip point (3,) m and its velocity (3,) m/s."""
        before = self.point()
        # speed is along the ground: the horizontal step is v dt cos(slope), cos(slope) = n_z (the terrain
        # slopes along x only)
        ground = self.direction * self.speed * dt * self.terrain.normal(self.x - self.lead)[2]
        self.x += ground * self._cos
        self.y += ground * self._sin
        after = self.point()
        return after, (after - before) / dt

    def point(self) -> np.ndarray:
        """The grip point (3,) m, world: at x, y, `clearance` above the ground `lead` behind it."""
        return np.array([self.x, self.y, self.terrain.height(self.x - self.lead) + self.clearance])
