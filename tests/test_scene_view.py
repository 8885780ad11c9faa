"""SceneView on a real local viser server (no browser): grouping, world poses after update, visibility, removal."""

from __future__ import annotations

import socket

import mujoco
import numpy as np
import pytest
import viser

import models
from workstation.scene_view import SceneView, mat_to_wxyz


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def slope_mj() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(models.scene_path("slope8")))


@pytest.fixture
def view(server, slope_mj, request):
    v = SceneView(server.scene, slope_mj, f"/test_{request.node.name}")
    yield v
    v.remove()


def _rgba(m: mujoco.MjModel, g: int) -> tuple[float, ...]:
    """MuJoCo's colour rule, written out independently: material rgba unless the geom rgba is set."""
    rgba = m.geom_rgba[g]
    if m.geom_matid[g] >= 0 and np.allclose(rgba, [0.5, 0.5, 0.5, 1.0]):
        rgba = m.mat_rgba[m.geom_matid[g]]
    return tuple(np.round(rgba, 6))


def _moving_groups(m: mujoco.MjModel) -> dict[tuple, list[int]]:
    groups: dict[tuple, list[int]] = {}
    for g in range(m.ngeom):
        if m.body_weldid[m.geom_bodyid[g]] == 0 or m.geom_group[g] >= 3:
            continue
        groups.setdefault((int(m.geom_type[g]), tuple(np.round(m.geom_size[g], 9)), _rgba(m, g)), []).append(g)
    return groups


def _moved_qpos(m: mujoco.MjModel) -> np.ndarray:
    """Base at x=0.5 turned 0.3 rad about z, the hip bent, a wheel turned (which moves its 12 rollers)."""
    qpos = m.qpos0.copy()
    free = int(m.jnt_qposadr[0])
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    qpos[free : free + 3] = [0.5, 0.0, 0.1]
    qpos[free + 3 : free + 7] = [np.cos(0.15), 0.0, 0.0, np.sin(0.15)]
    qpos[m.joint("hip").qposadr[0]] = 0.5
    qpos[m.joint("wheel_1").qposadr[0]] = 1.0
    return qpos


def test_one_batched_handle_per_identical_moving_geom_set(view, slope_mj):
    groups = _moving_groups(slope_mj)
    assert len(view.batched_handles) == len(groups)
    assert sorted(sorted(ids.tolist()) for ids in view.batched_geom_ids) == sorted(groups.values())
    sizes = sorted(len(ids) for ids in view.batched_geom_ids)
    assert sizes[-1] == 36  # all rollers in one handle

    k = next(k for k, ids in enumerate(view.batched_geom_ids) if len(ids) == 36)
    rollers, g = view.batched_handles[k], int(view.batched_geom_ids[k][0])
    assert slope_mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    assert rollers.lod == "off"
    assert rollers.batched_positions.shape == (36, 3)
    # The roller material's orange, not the geom's default grey.
    np.testing.assert_array_equal(
        rollers.batched_colors, (slope_mj.mat_rgba[slope_mj.geom_matid[g], :3] * 255).astype(np.uint8)
    )
    # Capsule mesh along local z: radius size[0], half-length size[1] (the hemispheres add the radius).
    r, half = slope_mj.geom_size[g, :2]
    np.testing.assert_allclose(rollers.vertices.min(axis=0), [-r, -r, -(half + r)], atol=1e-6)
    np.testing.assert_allclose(rollers.vertices.max(axis=0), [r, r, half + r], atol=1e-6)


def test_box_and_cylinder_meshes_have_mujoco_extents(view, slope_mj):
    checked = set()
    for handle, ids in zip(view.batched_handles, view.batched_geom_ids, strict=True):
        g = int(ids[0])
        size = slope_mj.geom_size[g]
        if slope_mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            expected = size
        elif slope_mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            expected = [size[0], size[0], size[1]]
        else:
            continue
        np.testing.assert_allclose(handle.vertices.max(axis=0), expected, rtol=1e-5)
        np.testing.assert_allclose(handle.vertices.min(axis=0), -np.asarray(expected), rtol=1e-5)
        checked.add(int(slope_mj.geom_type[g]))
    assert checked == {mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER}


def test_static_geoms_drawn_once_at_their_world_pose(view, slope_mj):
    static = [g for g in range(slope_mj.ngeom) if slope_mj.body_weldid[slope_mj.geom_bodyid[g]] == 0]
    assert len(view.static_handles) == len(static) == 19  # floor, 17 ramps, platform
    data = mujoco.MjData(slope_mj)
    mujoco.mj_kinematics(slope_mj, data)
    for handle, g in zip(view.static_handles, static, strict=True):
        np.testing.assert_allclose(handle.position, data.geom_xpos[g], atol=1e-9)
        if slope_mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            np.testing.assert_allclose(handle.dimensions, 2 * slope_mj.geom_size[g], rtol=1e-6)


def test_update_sets_world_poses_of_every_instance(view, slope_mj):
    qpos = _moved_qpos(slope_mj)
    before = [h.batched_positions.copy() for h in view.batched_handles]
    view.update(qpos)

    data = mujoco.MjData(slope_mj)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(slope_mj, data)
    n = 0
    for handle, ids in zip(view.batched_handles, view.batched_geom_ids, strict=True):
        assert handle.batched_positions.shape == (len(ids), 3)
        np.testing.assert_allclose(handle.batched_positions, data.geom_xpos[ids], atol=1e-5)
        for wxyz, g in zip(handle.batched_wxyzs, ids, strict=True):
            expected = np.zeros(4)
            mujoco.mju_mat2Quat(expected, data.geom_xmat[g])
            assert abs(float(np.dot(wxyz, expected))) == pytest.approx(1.0, abs=1e-5)
            n += 1
    assert n == sum(len(ids) for ids in view.batched_geom_ids) >= 60
    # The base moved by 0.5 m in x: every instance moved.
    for old, handle in zip(before, view.batched_handles, strict=True):
        assert np.all(np.linalg.norm(handle.batched_positions - old, axis=1) > 0.1)


def test_mat_to_wxyz_matches_mujoco_including_half_turns():
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(200, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[:3] = [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # rotations by pi: w = 0
    quats[3] = [1e-9, 1, 1e-9, 0]
    mats = np.zeros((len(quats), 9))
    for q, mat in zip(quats, mats, strict=True):
        mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
    got = mat_to_wxyz(mats)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(got * quats, axis=1)), 1.0, atol=1e-9)
    assert np.all(got[:, 0] >= 0)


def test_update_rejects_wrong_qpos_length(view, slope_mj):
    with pytest.raises(ValueError, match="qpos"):
        view.update(np.zeros(slope_mj.nq - 1))


def test_visible_toggles_every_handle(view):
    handles = [*view.static_handles, *view.batched_handles]
    assert view.visible and all(h.visible for h in handles)
    view.visible = False
    assert not view.visible and not any(h.visible for h in handles)
    view.visible = True
    assert all(h.visible for h in handles)


def test_ghost_has_no_static_geoms_and_is_translucent(server, slope_mj):
    ghost = SceneView(server.scene, slope_mj, "/ghost_test", opacity=0.35, include_static=False)
    try:
        assert ghost.static_handles == ()
        assert len(ghost.batched_handles) == len(_moving_groups(slope_mj))
        assert all(h.opacity == pytest.approx(0.35) for h in ghost.batched_handles)
    finally:
        ghost.remove()


def test_remove_removes_every_handle(server, slope_mj):
    v = SceneView(server.scene, slope_mj, "/remove_test")
    handles = [*v.static_handles, *v.batched_handles]
    v.remove()
    assert v.batched_handles == () and v.static_handles == ()
    for h in handles:
        with pytest.raises(RuntimeError, match="removed"):
            h.visible = True
    v.update(slope_mj.qpos0)  # a late update from the sim thread is harmless
    v.remove()  # idempotent
    # The prefix is free again: a new view of the same name builds and updates.
    again = SceneView(server.scene, slope_mj, "/remove_test")
    again.update(_moved_qpos(slope_mj))
    again.remove()


_SMALL_MJCF = """
<mujoco>
  <asset>
    <material name="red" rgba="1 0 0 1"/>
    <mesh name="tet" vertex="0 0 0  0.1 0 0  0 0.1 0  0 0 0.1"/>
  </asset>
  <worldbody>
    <body name="b" pos="0 0 0.3">
      <freejoint/>
      <geom type="box" size="0.1 0.05 0.02" pos="0.2 0 0"/>
      <geom type="box" size="0.1 0.05 0.02" pos="-0.2 0 0"/>
      <geom type="box" size="0.1 0.05 0.02" pos="0 0.2 0" material="red"/>
      <geom type="ellipsoid" size="0.03 0.02 0.01" pos="0 0 0.1"/>
      <geom type="mesh" mesh="tet" pos="0 0 -0.1"/>
      <geom type="sphere" size="0.5" group="3"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_colour_splits_groups_and_hidden_groups_are_skipped(server):
    m = mujoco.MjModel.from_xml_string(_SMALL_MJCF)
    v = SceneView(server.scene, m, "/small_test")
    try:
        # Grey boxes (2), the red box, the ellipsoid, the mesh; the group-3 sphere is not drawn.
        assert sorted(ids.tolist() for ids in v.batched_geom_ids) == [[0, 1], [2], [3], [4]]
        qpos = m.qpos0.copy()
        qpos[:7] = [0.1, -0.2, 0.5, np.cos(0.4), np.sin(0.4), 0.0, 0.0]
        v.update(qpos)
        data = mujoco.MjData(m)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(m, data)
        for handle, ids in zip(v.batched_handles, v.batched_geom_ids, strict=True):
            np.testing.assert_allclose(handle.batched_positions, data.geom_xpos[ids], atol=1e-6)
            np.testing.assert_allclose(
                np.abs(np.sum(handle.batched_wxyzs * mat_to_wxyz(data.geom_xmat[ids]), 1)), 1, atol=1e-6
            )
        red = v.batched_handles[[ids.tolist() for ids in v.batched_geom_ids].index([2])]
        np.testing.assert_array_equal(red.batched_colors, [255, 0, 0])
    finally:
        v.remove()
