"""Terrain scenes: a floor, and optionally a ramp up to a raised platform.

MuJoCo planes are infinite, so a ramp is built from boxes: the floor plane,
a tilted box whose top face starts at floor level, and a platform box whose top
meets the ramp's upper edge. The robot starts at the origin facing +x, with its
front wheel `approach` metres before the foot of the ramp.
"""

from __future__ import annotations

import bisect
import itertools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from models.mjcf_builder import _sub, fmt


@dataclass(frozen=True)
class Terrain:
    """A scene's ground, uniform in y. slope: rad (0 for flat); lengths in m.

    The ramp's foot and crest are rounded with radius `edge_radius`, as a chain
    of 1-degree facets: a sharp crest would need an infinite pitch acceleration
    of the base to keep the front wheel down, so every robot would hop over it.
    """

    name: str
    slope: float = 0.0
    ramp_start_x: float = 1.24  # where the floor and the ramp plane meet (front wheel 1 m before it)
    ramp_length: float = 2.0  # along the slope, between the two plane intersections
    platform_length: float = 3.0
    width: float = 4.0
    edge_radius: float = 1.0

    @property
    def has_ramp(self) -> bool:
        """The scene has a ramp and a platform (slope > 0)."""
        return self.slope > 0

    @property
    def ramp_end_x(self) -> float:
        """x of the crest, where the ramp plane meets the platform plane."""
        return self.ramp_start_x + self.ramp_length * math.cos(self.slope)

    @property
    def platform_height(self) -> float:
        """m, the platform's top above the floor."""
        return self.ramp_length * math.sin(self.slope)

    @cached_property
    def profile(self) -> np.ndarray:
        """Ground polyline (k, 2) of (x, z) points from the foot's start to the platform's end."""
        if not self.has_ramp:
            return np.array([[-20.0, 0.0], [20.0, 0.0]])
        theta = self.slope
        tangent = self.edge_radius * math.tan(theta / 2)
        n = max(1, math.ceil(math.degrees(theta)))
        up = np.array([math.cos(theta), math.sin(theta)])
        foot = np.array([self.ramp_start_x, 0.0])
        crest = np.array([self.ramp_end_x, self.platform_height])
        points = [np.array([foot[0] - tangent, 0.0])]
        # Foot: a concave arc centred above the floor; crest: a convex arc centred below.
        centre = foot + np.array([-tangent, self.edge_radius])
        points += [
            centre + self.edge_radius * np.array([math.sin(a), -math.cos(a)]) for a in np.linspace(0, theta, n + 1)[1:]
        ]
        centre = crest - tangent * up + self.edge_radius * np.array([math.sin(theta), -math.cos(theta)])
        points += [
            centre + self.edge_radius * np.array([-math.sin(a), math.cos(a)]) for a in np.linspace(theta, 0, n + 1)
        ]
        points.append(crest + np.array([self.platform_length, 0.0]))
        return np.array(points)

    @cached_property
    def _knots(self) -> tuple[list[float], list[float], list[float]]:
        """The profile's x, z and arc length from its first point, as floats: height() and normal() run
        every control tick in the scenarios, where bisect on lists costs a fraction of numpy's calls."""
        xs, zs = self.profile[:, 0].tolist(), self.profile[:, 1].tolist()
        arc = [0.0]
        for k in range(len(xs) - 1):
            arc.append(arc[-1] + math.hypot(xs[k + 1] - xs[k], zs[k + 1] - zs[k]))
        return xs, zs, arc

    def height(self, x: float) -> float:
        """Ground height (m) at world x (np.interp's arithmetic over the profile, to the bit)."""
        xs, zs, _ = self._knots
        if not xs[0] <= x < xs[-1]:
            return zs[-1] if x >= xs[-1] else (0.0 if x < xs[0] else math.nan)
        j = bisect.bisect_right(xs, x) - 1
        if xs[j] == x:
            return zs[j]
        return (zs[j + 1] - zs[j]) / (xs[j + 1] - xs[j]) * (x - xs[j]) + zs[j]

    def normal(self, x: float) -> np.ndarray:
        """Upward unit ground normal (3,) at world x."""
        xs, zs, _ = self._knots
        if not xs[0] <= x <= xs[-1]:
            return np.array([0.0, 0.0, 1.0])
        k = min(max(bisect.bisect_left(xs, x) - 1, 0), len(xs) - 2)
        dx, dz = xs[k + 1] - xs[k], zs[k + 1] - zs[k]
        length = math.hypot(dx, dz)
        return np.array([-dz / length, 0.0, dx / length])

    def arc_length(self, x0: float, x1: float) -> float:
        """Length (m) of the ground from world x0 to x1 (0 if x1 <= x0): exact, the ground is the profile's
        polyline (flat beyond its ends)."""
        return max(0.0, self._arc_at(x1) - self._arc_at(x0))

    def _arc_at(self, x: float) -> float:
        xs, _, arc = self._knots
        if x <= xs[0]:
            return x - xs[0]
        if x >= xs[-1]:
            return arc[-1] + x - xs[-1]
        j = bisect.bisect_right(xs, x) - 1
        return arc[j] + (arc[j + 1] - arc[j]) * (x - xs[j]) / (xs[j + 1] - xs[j])

    def base_pose(self, x: float, wheel_radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Base position (3,) m and orientation (w, x, y, z) standing at world x, facing +x.

        The base origin lies in the wheel-axle plane, one wheel radius along the
        ground normal above the ground (the base is aligned with the normal).
        """
        n = self.normal(x)
        pitch = math.atan2(-n[0], n[2])  # a ramp rising toward +x turns the base about -y
        position = np.array([x, 0.0, self.height(x)]) + wheel_radius * n
        return position, np.array([math.cos(pitch / 2), 0.0, -math.sin(pitch / 2), 0.0])


TERRAINS = {
    "flat": Terrain("flat"),
    "slope8": Terrain("slope8", slope=math.radians(8.0)),
    "slope12": Terrain("slope12", slope=math.radians(12.0)),
}


def build_scene(robot_file: str, terrain: Terrain, friction: float) -> ET.Element:
    """A <mujoco> scene that includes `robot_file` (a path relative to the scene)."""
    root = ET.Element("mujoco", model=f"dreamer_{terrain.name}")
    root.append(ET.Comment(" GENERATED by `python -m models.build`; do not edit. "))
    _sub(root, "include", file=robot_file)
    _sub(root, "statistic", center="1.2 0 0.6", extent="2.5")
    visual = _sub(root, "visual")
    _sub(visual, "headlight", diffuse="0.6 0.6 0.6", ambient="0.3 0.3 0.3", specular="0 0 0")
    _sub(visual, "global", azimuth="135", elevation="-20", offwidth="1280", offheight="720")
    asset = _sub(root, "asset")
    _sub(asset, "texture", type="skybox", builtin="gradient", rgb1="0.55 0.7 0.85", rgb2="0.1 0.12 0.15",
         width="256", height="256")  # fmt: skip
    _sub(asset, "texture", name="grid", type="2d", builtin="checker", rgb1="0.32 0.34 0.36", rgb2="0.26 0.28 0.3",
         width="256", height="256", mark="edge", markrgb="0.45 0.47 0.5")  # fmt: skip
    _sub(asset, "material", name="floor", texture="grid", texrepeat="1 1", texuniform="true", reflectance="0.05")
    _sub(asset, "material", name="ramp", rgba="0.55 0.5 0.42 1")
    world = _sub(root, "worldbody")
    _sub(world, "light", pos="0 0 4", dir="0 0.2 -1", directional="true", diffuse="0.5 0.5 0.5")
    # Terrain only collides with the robot's rollers and chassis (contype 0).
    ground = {"contype": "0", "conaffinity": "1", "condim": "3", "friction": fmt(friction, 0.005, 0.0001)}
    _sub(world, "geom", name="floor", type="plane", size="20 20 0.05", material="floor", **ground)
    if terrain.has_ramp:
        _add_ramp(world, terrain, ground)
    return root


def _add_ramp(world: ET.Element, terrain: Terrain, ground: dict[str, str]) -> None:
    """One box under each profile segment; the last (the platform) reaches down to the floor."""
    points = terrain.profile
    t = 0.1  # slab thickness under the ramp's facets
    for k, (a, b) in enumerate(itertools.pairwise(points)):
        last = k == len(points) - 2
        dx, dz = b - a
        length = math.hypot(dx, dz)
        angle = math.atan2(dz, dx)
        thickness = b[1] if last else t
        normal = np.array([-dz, dx]) / length
        centre = (a + b) / 2 - normal * thickness / 2
        # A rotation about -y by `angle` tilts +x upward.
        quat = (math.cos(angle / 2), 0.0, -math.sin(angle / 2), 0.0)
        _sub(world, "geom", name="platform" if last else f"ramp_{k}", type="box",
             size=fmt(length / 2, terrain.width / 2, thickness / 2), pos=fmt(centre[0], 0, centre[1]),
             quat=fmt(*quat), material="ramp", **ground)  # fmt: skip
