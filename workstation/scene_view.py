"""A MuJoCo model drawn into a viser scene and posed from a qpos vector.

`SceneView` turns the geoms of an `mujoco.MjModel` into viser scene nodes once, then re-poses them from a qpos
vector on every `update()`. It is what the workstation uses to show the simulated robot on its terrain, and, as a
second translucent instance without the terrain, the ground-truth "ghost".

Why this design: a viser update costs one websocket message per changed property, so the number of handles that move
is what an update costs, not the number of geoms. Geoms welded to the world (the floor, the ramps) are drawn once as
plain meshes and never touched again. The moving geoms are grouped by identical (type, size, colour), and each group
is ONE batched-mesh handle whose instances are the group's geoms, so e.g. all 36 roller capsules cost one handle. The
instance poses are WORLD poses read from `data.geom_xpos` / `data.geom_xmat` after `mujoco.mj_kinematics`, so no
per-body frame hierarchy is needed: every batched handle sits at the identity root frame named `prefix`, and an
update is one kinematics pass, one vectorised matrix-to-quaternion conversion and two property assignments
(`batched_positions`, `batched_wxyzs`) per group. Level of detail is off: the meshes are small and LOD would
only re-simplify them client-side.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh
import viser

__all__ = ["SceneView", "mat_to_wxyz"]

_CAPSULE_COUNT = (8, 16)  # trimesh capsule (latitude, longitude) sections
_CYLINDER_SECTIONS = 16
_SPHERE_SUBDIVISIONS = 2
_DEFAULT_PLANE_EXTENT = 20.0  # metres, for a MuJoCo plane of size 0 (infinite)
_PLANE_GREY = (0.6, 0.6, 0.6)  # a textured floor: viser cannot show the texture, so draw it plain grey
_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)
_DEFAULT_GEOMGROUP = tuple(bool(v) for v in mujoco.MjvOption().geomgroup)  # what MuJoCo's viewer shows
_SUPPORTED_TYPES = frozenset(
    int(t)
    for t in (
        mujoco.mjtGeom.mjGEOM_PLANE,
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_BOX,
        mujoco.mjtGeom.mjGEOM_MESH,
    )
)


def mat_to_wxyz(mats: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices of shape (N, 3, 3) or (N, 9) row-major.

    Vectorised Shepperd method: of the four equivalent formulas, each row uses the one whose pivot (4 q_k^2) is
    largest, so the result is accurate for every rotation, including those near 180 degrees.
    """
    r = np.asarray(mats, dtype=np.float64).reshape(-1, 3, 3)
    r00, r01, r02 = r[:, 0, 0], r[:, 0, 1], r[:, 0, 2]
    r10, r11, r12 = r[:, 1, 0], r[:, 1, 1], r[:, 1, 2]
    r20, r21, r22 = r[:, 2, 0], r[:, 2, 1], r[:, 2, 2]
    # Row k of candidate k is 4 q_k q; the [k, k] entries are the pivots 4 q_k^2.
    candidates = np.stack(
        [
            np.stack([1.0 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01], axis=-1),
            np.stack([r21 - r12, 1.0 + r00 - r11 - r22, r01 + r10, r02 + r20], axis=-1),
            np.stack([r02 - r20, r01 + r10, 1.0 - r00 + r11 - r22, r12 + r21], axis=-1),
            np.stack([r10 - r01, r02 + r20, r12 + r21, 1.0 - r00 - r11 + r22], axis=-1),
        ],
        axis=1,
    )
    pivot = np.argmax(np.diagonal(candidates, axis1=1, axis2=2), axis=1)
    q = candidates[np.arange(len(r)), pivot]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0.0, -1.0, 1.0)
    return q


def _geom_rgba(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """The colour MuJoCo renders a geom with: its material's rgba, unless the geom's own rgba is not the default."""
    rgba = np.asarray(model.geom_rgba[geom], dtype=np.float32)
    mat = int(model.geom_matid[geom])
    if mat >= 0 and np.array_equal(rgba, _DEFAULT_GEOM_RGBA):
        return np.asarray(model.mat_rgba[mat], dtype=np.float32)
    return rgba


def _material_textured(model: mujoco.MjModel, geom: int) -> bool:
    mat = int(model.geom_matid[geom])
    return mat >= 0 and bool(np.any(np.asarray(model.mat_texid[mat]) >= 0))


def _geom_mesh(model: mujoco.MjModel, geom: int) -> trimesh.Trimesh:
    """A mesh of the geom in its own frame (MuJoCo's conventions: capsules and cylinders along local z)."""
    gtype = int(model.geom_type[geom])
    size = np.asarray(model.geom_size[geom], dtype=np.float64)
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        return trimesh.creation.box(extents=2.0 * size)
    if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=_CAPSULE_COUNT)
    if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=_CYLINDER_SECTIONS)
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=_SPHERE_SUBDIVISIONS, radius=size[0])
    if gtype == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        sphere = trimesh.creation.icosphere(subdivisions=_SPHERE_SUBDIVISIONS, radius=1.0)
        return trimesh.Trimesh(vertices=sphere.vertices * size, faces=sphere.faces, process=False)
    if gtype == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = int(model.geom_dataid[geom])
        v0, nv = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        f0, nf = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
        # Compiled mesh vertices are already expressed in the geom frame.
        return trimesh.Trimesh(
            vertices=np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float64),
            faces=np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.int64),
            process=False,
        )
    raise ValueError(f"geom {geom}: no mesh for geom type {gtype}")


@dataclass(frozen=True)
class _Group:
    """Geoms drawn by one batched handle, and their slice of the concatenated moving-geom arrays."""

    handle: viser.BatchedMeshHandle
    geom_ids: np.ndarray
    start: int
    stop: int


class SceneView:
    """The geoms of a MuJoCo model, drawn under `prefix` in a viser scene and posed by `update(qpos)`.

    Static geoms (those of bodies welded to the world) are drawn once, only if `include_static`; a plane becomes a
    grey grid of the plane's extent (20 x 20 m if it is infinite). Moving geoms are drawn as one batched-mesh handle
    per set of identical (type, size, rgba) geoms, posed in world coordinates. Geoms hidden by MuJoCo's default
    visual options (groups 3 to 5) or fully transparent are not drawn. The view keeps its own `mujoco.MjData`, so
    several views of one model are independent. `prefix` must be a scene-node name no other view uses; the view
    owns the identity frame of that name and everything under it.

    Not thread-safe by itself: the caller serialises calls (and wraps `update()` in `server.atomic()` so that a
    client never sees half an update).
    """

    def __init__(
        self,
        scene: viser.SceneApi,
        model: mujoco.MjModel,
        prefix: str,
        *,
        opacity: float = 1.0,
        include_static: bool = True,
    ) -> None:
        """Draw `model` at its `qpos0` under the scene node `prefix` ("/sim", "/ghost", ...).

        `opacity` (0 to 1] multiplies every geom's alpha; translucent views cast no shadows.
        """
        prefix = "/" + prefix.strip("/")
        if prefix == "/":
            raise ValueError("prefix must name a scene node, e.g. '/sim'")
        if not 0.0 < opacity <= 1.0:
            raise ValueError(f"opacity {opacity} outside (0, 1]")
        self._scene = scene
        self._model = model
        self._data = mujoco.MjData(model)
        self._prefix = prefix
        self._opacity = float(opacity)
        self._visible = True
        self._removed = False
        mujoco.mj_kinematics(model, self._data)

        self._root = scene.add_frame(prefix, show_axes=False)
        drawn = [g for g in range(model.ngeom) if self._drawable(g)]
        welded = model.body_weldid[model.geom_bodyid] == 0
        static = [g for g in drawn if welded[g]]
        moving = [g for g in drawn if not welded[g]]

        self._static_handles: list[viser.SceneNodeHandle] = []
        if include_static:
            for g in static:
                self._static_handles.append(self._add_static(g))

        # Group identical moving geoms; the key rounds sizes and colours so that float noise cannot split a set.
        sets: dict[tuple, list[int]] = {}
        for g in moving:
            key = (
                int(model.geom_type[g]),
                int(model.geom_dataid[g]) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH else -1,
                tuple(np.round(model.geom_size[g], 9).tolist()),
                tuple(np.round(_geom_rgba(model, g), 6).tolist()),
            )
            sets.setdefault(key, []).append(g)

        self._order = np.asarray([g for ids in sets.values() for g in ids], dtype=np.intp)
        positions, wxyzs = self._world_poses()
        self._groups: list[_Group] = []
        start = 0
        for n, ids in enumerate(sets.values()):
            stop = start + len(ids)
            handle = self._add_batch(f"{prefix}/moving/{n}", ids, positions[start:stop], wxyzs[start:stop])
            self._groups.append(_Group(handle, np.asarray(ids, dtype=np.intp), start, stop))
            start = stop

    # -- construction ---------------------------------------------------------------------------------------------

    def _drawable(self, g: int) -> bool:
        model = self._model
        gtype = int(model.geom_type[g])
        group = int(model.geom_group[g])
        if not 0 <= group < mujoco.mjNGROUP or not _DEFAULT_GEOMGROUP[group]:
            return False
        if _geom_rgba(model, g)[3] <= 0.0:
            return False
        if gtype not in _SUPPORTED_TYPES:
            warnings.warn(f"SceneView: geom {g} ({model.geom(g).name!r}) of type {gtype} is not drawn", stacklevel=3)
            return False
        return True

    def _color_and_opacity(self, g: int) -> tuple[tuple[float, float, float], float | None]:
        rgba = _geom_rgba(self._model, g)
        alpha = float(rgba[3]) * self._opacity
        return (float(rgba[0]), float(rgba[1]), float(rgba[2])), (alpha if alpha < 1.0 else None)

    def _add_static(self, g: int) -> viser.SceneNodeHandle:
        model, data = self._model, self._data
        name = model.geom(g).name or "geom"
        node = f"{self._prefix}/static/{g}_{name}"
        position = np.asarray(data.geom_xpos[g], dtype=np.float64)
        wxyz = mat_to_wxyz(data.geom_xmat[g])[0]
        color, opacity = self._color_and_opacity(g)
        gtype = int(model.geom_type[g])
        if gtype == mujoco.mjtGeom.mjGEOM_PLANE:
            size = model.geom_size[g]
            width = 2.0 * float(size[0]) if size[0] > 0 else _DEFAULT_PLANE_EXTENT
            height = 2.0 * float(size[1]) if size[1] > 0 else _DEFAULT_PLANE_EXTENT
            if _material_textured(model, g):
                color = _PLANE_GREY
            return self._scene.add_grid(
                node,
                width=width,
                height=height,
                plane="xy",
                cell_size=0.5,
                section_size=1.0,
                cell_color=(170, 170, 170),
                section_color=(110, 110, 110),
                plane_color=color,
                plane_opacity=1.0 if opacity is None else opacity,
                wxyz=wxyz,
                position=position,
            )
        if gtype == mujoco.mjtGeom.mjGEOM_BOX:
            return self._scene.add_box(
                node,
                color=color,
                dimensions=2.0 * np.asarray(model.geom_size[g], dtype=np.float64),
                opacity=opacity,
                cast_shadow=opacity is None,
                wxyz=wxyz,
                position=position,
            )
        mesh = _geom_mesh(model, g)
        return self._scene.add_mesh_simple(
            node,
            vertices=mesh.vertices,
            faces=mesh.faces,
            color=color,
            opacity=opacity,
            cast_shadow=opacity is None,
            wxyz=wxyz,
            position=position,
        )

    def _add_batch(
        self, node: str, ids: list[int], positions: np.ndarray, wxyzs: np.ndarray
    ) -> viser.BatchedMeshHandle:
        g = ids[0]
        mesh = _geom_mesh(self._model, g)
        color, opacity = self._color_and_opacity(g)
        return self._scene.add_batched_meshes_simple(
            node,
            vertices=mesh.vertices,
            faces=mesh.faces,
            batched_wxyzs=wxyzs,
            batched_positions=positions,
            batched_colors=np.asarray(color, dtype=np.float32),
            lod="off",
            opacity=opacity,
            flat_shading=int(self._model.geom_type[g]) == mujoco.mjtGeom.mjGEOM_BOX,
            cast_shadow=opacity is None,
        )

    def _world_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions (M, 3) and wxyz quaternions (M, 4) of the moving geoms, in group order."""
        return self._data.geom_xpos[self._order], mat_to_wxyz(self._data.geom_xmat[self._order])

    # -- public API -----------------------------------------------------------------------------------------------

    @property
    def prefix(self) -> str:
        """Name of the identity frame all of this view's scene nodes hang from."""
        return self._prefix

    @property
    def batched_handles(self) -> tuple[viser.BatchedMeshHandle, ...]:
        """One batched-mesh handle per set of identical moving geoms."""
        return tuple(group.handle for group in self._groups)

    @property
    def batched_geom_ids(self) -> tuple[np.ndarray, ...]:
        """For each of `batched_handles`, the geom ids of its instances, in instance order."""
        return tuple(group.geom_ids.copy() for group in self._groups)

    @property
    def static_handles(self) -> tuple[viser.SceneNodeHandle, ...]:
        """Handles of the static geoms (empty when built with include_static=False)."""
        return tuple(self._static_handles)

    def update(self, qpos: np.ndarray) -> None:
        """Pose every moving geom from `qpos` (shape (model.nq,)). Does nothing after `remove()`."""
        if self._removed:
            return
        qpos = np.asarray(qpos, dtype=np.float64)
        if qpos.shape != (self._model.nq,):
            raise ValueError(f"qpos of shape {qpos.shape}, expected ({self._model.nq},)")
        self._data.qpos[:] = qpos
        mujoco.mj_kinematics(self._model, self._data)
        positions, wxyzs = self._world_poses()
        positions = positions.astype(np.float32)
        wxyzs = wxyzs.astype(np.float32)
        for group in self._groups:
            group.handle.batched_positions = positions[group.start : group.stop]
            group.handle.batched_wxyzs = wxyzs[group.start : group.stop]

    @property
    def visible(self) -> bool:
        """Whether this view is shown; assigning shows or hides all of its handles."""
        return self._visible

    @visible.setter
    def visible(self, visible: bool) -> None:
        visible = bool(visible)
        self._visible = visible
        if self._removed:
            return
        for handle in self._static_handles:
            handle.visible = visible
        for group in self._groups:
            group.handle.visible = visible

    def remove(self) -> None:
        """Remove all of this view's scene nodes, its root frame included. Idempotent."""
        if self._removed:
            return
        self._removed = True
        self._root.remove()  # removes every descendant node and handle with it
        self._static_handles.clear()
        self._groups.clear()
