"""The generated MJCF is fresh, every scene loads, and bad parameters are refused by name."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

import models
from models.build import generated_files
from models.errors import ParameterError, UnknownSceneError
from models.joints import ACTUATED_JOINTS, N_ACTUATED
from models.mjcf_builder import folded_wheel_inertia, roller_layouts
from models.parameters import DEFAULT_PARAMETERS, load_parameters
from models.paths import MJCF_DIR


def test_committed_mjcf_matches_the_parameters():
    for name, text in generated_files().items():
        path = MJCF_DIR / name
        assert path.exists() and path.read_text() == text, f"{name} is stale: run `python -m models.build`"


@pytest.mark.parametrize("name", models.SCENE_NAMES)
def test_every_scene_loads_with_the_robot_on_the_ground(name):
    model = mujoco.MjModel.from_xml_path(str(models.scene_path(name)))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for _ in range(200):
        mujoco.mj_step(model, data)
    assert model.nu == N_ACTUATED == 12
    assert tuple(model.actuator(i).name for i in range(model.nu)) == ACTUATED_JOINTS
    assert data.qpos[2] == pytest.approx(load_parameters().base.wheel_radius, abs=2e-3)
    for sensor in ("imu_quat", "imu_gyro", "imu_accel"):
        assert model.sensor(sensor).id >= 0


def test_scene_names_and_unknown_scene():
    assert set(models.SCENE_NAMES) == {"flat", "slope8", "slope12"}
    with pytest.raises(UnknownSceneError, match=r"slope9.*flat, slope8, slope12"):
        models.scene_path("slope9")


@pytest.mark.parametrize("name,degrees", [("slope8", 8.0), ("slope12", 12.0)])
def test_ramp_geometry(name, degrees):
    terrain = models.terrain(name)
    assert terrain.ramp_length >= 1.5
    assert terrain.ramp_start_x == pytest.approx(1.0 + load_parameters().base.wheel_center_radius)
    mid = (terrain.ramp_start_x + terrain.ramp_end_x) / 2
    assert terrain.normal(mid) @ np.array([0, 0, 1]) == pytest.approx(math.cos(math.radians(degrees)))
    assert terrain.height(terrain.ramp_end_x + 1.0) == pytest.approx(
        terrain.ramp_length * math.sin(math.radians(degrees))
    )
    # The simulated ground is where the profile says: drop a probe ray on it.
    model = mujoco.MjModel.from_xml_path(str(models.scene_path(name)))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for x in np.linspace(0.0, terrain.ramp_end_x + 2.0, 40):
        geom = np.array([-1], dtype=np.int32)
        dist = mujoco.mj_ray(model, data, np.array([x, 1.0, 5.0]), np.array([0, 0, -1.0]), None, 1, -1, geom)
        assert 5.0 - dist == pytest.approx(terrain.height(x), abs=1e-6)


@pytest.mark.parametrize("name", ["flat", "slope8", "slope12"])
def test_terrain_height_normal_and_arc_length_follow_the_profile(name):
    """height is np.interp over the polyline to the bit, normal is each facet's, and arc_length is the
    polyline's length (against a 1e-5 m sampling), at random points, on the knots and beside them."""
    terrain = models.terrain(name)
    xs, zs = terrain.profile[:, 0], terrain.profile[:, 1]
    rng = np.random.default_rng(2)
    points = np.r_[rng.uniform(xs[0] - 1, xs[-1] + 1, 2000), xs, np.nextafter(xs, -np.inf), np.nextafter(xs, np.inf)]
    for x in points.tolist():
        assert terrain.height(x) == np.interp(x, xs, zs, left=0.0, right=zs[-1])
        k = min(max(np.searchsorted(xs, x) - 1, 0), len(xs) - 2)
        facet = np.array([-(zs[k + 1] - zs[k]), 0.0, xs[k + 1] - xs[k]])
        inside = xs[0] <= x <= xs[-1]
        expected = facet / np.linalg.norm(facet) if inside else np.array([0.0, 0.0, 1.0])
        assert np.allclose(terrain.normal(x), expected, rtol=0, atol=1e-15)
    x0, x1 = xs[0] - 0.3, xs[-1] + 0.2
    fine = np.linspace(x0, x1, round((x1 - x0) / 1e-5) + 1)
    sampled = np.hypot(np.diff(fine), np.diff([terrain.height(x) for x in fine.tolist()])).sum()
    assert terrain.arc_length(x0, x1) == pytest.approx(sampled, abs=1e-7)  # sampling cuts the kinks
    assert terrain.arc_length(x1, x0) == 0.0
    a, b, c = np.sort(rng.uniform(x0, x1, 3)).tolist()
    assert terrain.arc_length(a, c) == pytest.approx(terrain.arc_length(a, b) + terrain.arc_length(b, c), abs=1e-12)


def test_rollers_fold_into_the_wheel_exactly():
    p = load_parameters()
    mass, com, inertia = folded_wheel_inertia(p)
    assert mass == pytest.approx(p.base.wheel_mass)
    assert np.allclose(com, 0.0, atol=1e-12)  # a symmetric double row
    assert len(roller_layouts(p)) == 12
    # Axisymmetric about the axle (z): the 6-fold rows make the planar part isotropic.
    assert inertia[0, 0] == pytest.approx(inertia[1, 1], rel=1e-12)


def write_variant(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_PARAMETERS.read_text()
    assert old in text
    path = tmp_path / "p.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    "old,new,key",
    [
        ("wheel_radius = 0.10", "wheel_radius = -0.10", "base.wheel_radius"),
        ("wheel_count = 3", "wheel_count = 4", "base.wheel_count"),
        ("mass = 4.411", "mass = 0.0", "torso.waist.mass"),
        ("axis = [0, 0, 1], lower = -2.0944", "axis = [0, 0, 2], lower = -2.0944", "torso.waist.axis"),
        ("lower = -2.0944, upper = 2.0944", "lower = 2.0944, upper = -2.0944", "torso.waist.lower/upper"),
        (
            "inertia = [0.026360, 0.0134266, 0.0229879",
            "inertia = [0.026360, 0.0134266, 0.0829879",
            "torso.waist.inertia",
        ),
        ("timestep = 0.001", "timestep = 0.01", "contact.solref"),
        ('cone = "elliptic"', 'cone = "round"', "simulation.cone"),
        ("radius = 0.02 ", "radius = 0.2 ", "rollers.radius"),
        ("wheel_count = 3", 'wheel_count = "three"', "base.wheel_count"),
        ("center_z = 0.03", 'center_z = "low"', "chassis.center_z"),
        ("lower = -2.0944, upper = 2.0944", "lower = [-2.0944], upper = 2.0944", "torso.waist.lower"),
        ('braked_joints = ["wheel_1"', 'braked_joints = ["wheel_9"', "drives.braked_joints"),
        ("per_row = 6", "per_row = 6.5", "rollers.per_row"),
        ("noslip_iterations = 5", "noslip_iterations = -1", "simulation.noslip_iterations"),
    ],
)
def test_bad_parameters_name_the_value_and_range(tmp_path, old, new, key):
    with pytest.raises(ParameterError) as info:
        load_parameters(write_variant(tmp_path, old, new))
    assert info.value.key == key
    assert "expected" in str(info.value)


def test_a_section_that_is_not_a_table_is_named(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("sites = 5\n" + DEFAULT_PARAMETERS.read_text().replace("[sites]", "[unused]", 1))
    with pytest.raises(ParameterError) as info:
        load_parameters(path)
    assert info.value.key == "sites" and "expected a table" in str(info.value)


def test_unreadable_parameters_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[base\nwheel_count = ")
    with pytest.raises(ParameterError, match="readable TOML"):
        load_parameters(bad)
    bad.write_bytes("# Küche\n".encode("latin-1"))  # TOML is UTF-8
    with pytest.raises(ParameterError, match=r"bad\.toml.*readable TOML"):
        load_parameters(bad)


def test_inertia_gaps_are_filled_and_labelled():
    p = load_parameters()
    filled = {link.name for link in p.arm + p.head if link.inertia_filled}
    assert filled == {"arm_j5", "arm_j6", "neck_pan"}
    text = (MJCF_DIR / "dreamer.xml").read_text()
    assert "ASSUMPTION" in text
