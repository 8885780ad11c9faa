"""The compiled kernels written in numpy (and Pinocchio's Python bindings): the same classes and functions,
the same arguments, outputs and errors, for prototyping a new task and for finding where the compiled
code diverges, without C++.

control_core.kernels picks which one the control core builds (DREAMER_KERNELS=numpy: these); the kernel
tests compare the compiled ones against these. Each follows its .cpp's algebra line by line:
- Hierarchy, self_motion: control_core/_hierarchy.cpp (the level loop, control_core.controller);
- Reduction, HandResidual: control_core/_constraints.cpp (control_core.constraints, control_core.hand_force);
- Workspace: control_core/_dynamics.cpp (control_core.dynamics, the tasks' kinematics).
A closed loop on these runs about 3.5 times slower (0.6 ms a tick against 0.17 ms, the simulation
included): for prototypes and checks, not for the 1 kHz loop of a real robot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from control_core._dynamics import (
    FREE_FLYER,
    REVOLUTE,
    RX,
    RY,
    RZ,
    TASK_BASE,
    TASK_COM,
    TASK_HAND_GUIDE,
    TASK_HAND_WORLD,
    TASK_HEADING,
)
from control_core.errors import ConfigError, ShapeError
from control_core.linalg import psd_pinv, spd_inverse, spd_solve

MAX_N = 16  # the largest torque space, as compiled
MAX_ROWS = 32  # stacked task rows
MAX_VELOCITIES = 32  # nv
MAX_LEVEL_COLS = 8  # levels whose shares of the torque solve() gives apart (level_cols_out)


def _shape_text(shape: tuple[int, ...]) -> str:
    return "(" + ", ".join("any" if s < 0 else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _input(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """value as a float64 array of `shape` (-1: any; a column (n, 1) reads as (n,)), or a ShapeError naming it."""
    a = np.asarray(value, dtype=float)
    if len(shape) == 1 and a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim != len(shape) or any(s >= 0 and d != s for d, s in zip(a.shape, shape, strict=True)):
        raise ShapeError(name, _shape_text(a.shape), f"a float64 array of shape {_shape_text(shape)}")
    return a


def _output(name: str, out: object, shape: tuple[int, ...]) -> np.ndarray:
    """out if it is a writable C-contiguous float64 array of `shape`, else a ShapeError naming it."""
    ok = (
        isinstance(out, np.ndarray)
        and out.dtype == np.float64
        and out.flags.writeable
        and out.flags.c_contiguous
        and (out.shape == shape or (len(shape) == 1 and out.shape == (*shape, 1)))
    )
    if not ok:
        got = f"array of shape {out.shape}" if isinstance(out, np.ndarray) else type(out).__name__
        raise ShapeError(name, got, f"a writable C-contiguous float64 array of shape {_shape_text(shape)}")
    return out.reshape(shape)


class _Views:
    """Named output arrays written in place, handed out as read-only views (the compiled kernels' `views`)."""

    def __init__(self, **shapes: tuple[int, ...]) -> None:
        self._out = {name: np.zeros(shape) for name, shape in shapes.items()}

    @property
    def views(self) -> dict[str, np.ndarray]:
        """{name: read-only view of that output}: they show the last call's values."""
        views = {}
        for name, array in self._out.items():
            view = array.view()
            view.flags.writeable = False
            views[name] = view
        return views


def self_motion_law(
    phi: np.ndarray, phi_dot: np.ndarray, error: np.ndarray, xdot: np.ndarray, kp: float, kv: float, ke: float
) -> np.ndarray:
    """v = (ke Phi X - kp xdot + Phi_dot X) / kv with X = -kp e - kv xdot (control_core.posture)."""
    x = -kp * error - kv * xdot
    return (ke * (phi @ x) - kp * xdot + phi_dot @ x) / kv


def self_motion(
    phi: np.ndarray,
    phi_dot: np.ndarray,
    error: np.ndarray,
    xdot: np.ndarray,
    kp: float,
    kv: float,
    ke: float,
    out: np.ndarray,
) -> None:
    """The posture's self-motion law for a given Phi and Phi_dot, into out (dim,)."""
    phi = np.asarray(phi, dtype=float)
    dim = phi.shape[0] if phi.ndim == 2 else 0
    if phi.ndim != 2 or not 1 <= dim <= MAX_N or phi.shape[1] != dim:
        raise ShapeError("phi", _shape_text(phi.shape), f"a square matrix of at most {MAX_N} rows")
    phi_dot = _input("phi_dot", phi_dot, (dim, dim))
    error, xdot = _input("error", error, (dim,)), _input("xdot", xdot, (dim,))
    target = _output("out", out, (dim,))
    if not kv > 0.0:
        raise ConfigError("kv", kv, "> 0")
    target[:] = self_motion_law(phi, phi_dot, error, xdot, kp, kv, ke)


class Hierarchy:
    """The prioritized level loop (control_core/_hierarchy.cpp states the interface and the algebra)."""

    def __init__(self, n_act: int, rank_rtol: float, phi_enter: float) -> None:
        if not 1 <= n_act <= MAX_N:
            raise ConfigError("n_act", n_act, f"1..{MAX_N}")
        if not 0.0 <= rank_rtol < 1.0:
            raise ConfigError("rank_rtol", rank_rtol, "a number in [0, 1)")
        if not 1.0 <= phi_enter < 1e3:
            raise ConfigError("phi_enter", phi_enter, "a number in [1, 1000)")
        self.n, self.rank_rtol, self.phi_enter = n_act, rank_rtol, phi_enter
        self._rows = 0
        self._prev: tuple[np.ndarray, int] | None = None  # the self-motion level's last Phi and its rank
        self.metrics: list[np.ndarray] = []  # the last solve()'s metric per level, J*_{k|prec} phi* J*_{k|prec}^T

    def start(
        self,
        jacobians: Sequence[np.ndarray],
        drifts: Sequence[np.ndarray],
        unbar: np.ndarray,
        v: np.ndarray,
        phi: np.ndarray,
        bias_columns: np.ndarray,
        xdot_out: np.ndarray,
    ) -> None:
        """A new tick's stacked levels: J* = J G, their rates J v (into xdot_out) and the columns' biases."""
        n = self.n
        unbar = _input("unbar", unbar, (-1, n))
        nv = len(unbar)
        if not n <= nv <= MAX_VELOCITIES:
            raise ConfigError("unbar rows", nv, f"nv in [{n}, {MAX_VELOCITIES}]")
        v, phi = _input("v", v, (nv,)), _input("phi", phi, (n, n))
        columns = _input("bias_columns", bias_columns, (n, 3))
        if len(jacobians) != len(drifts):
            raise ConfigError("drifts", f"{len(drifts)} arrays", f"one per jacobian ({len(jacobians)})")
        jacs, rates = [], []
        for k, (jac, drift) in enumerate(zip(jacobians, drifts, strict=True)):
            jacs.append(_input(f"jacobians[{k}]", jac, (-1, nv)))
            rates.append(_input(f"drifts[{k}]", drift, (len(jacs[-1]),)))
        if not jacs:
            raise ConfigError("jacobians", "none", "at least one level")
        jac = np.concatenate(jacs)
        if len(jac) > MAX_ROWS:
            raise ConfigError("jacobians rows", len(jac), f"at most {MAX_ROWS} in all")
        self._xdot = jac @ v
        _output("xdot_out", xdot_out, (len(jac),))[:] = self._xdot
        self._rows = len(jac)
        self._j = jac @ unbar
        self._phi = phi
        self._biases = self._j @ columns - np.concatenate(rates)[:, None]
        self._j_phi = self._j @ phi
        self._sizes = (self._j_phi * self._j).sum(axis=1)

    def solve(
        self,
        levels: Sequence[tuple],
        a_ref: np.ndarray,
        cols_out: np.ndarray,
        self_motion: tuple | None,
        projectors: Sequence[np.ndarray] | None,
        level_cols_out: np.ndarray | None = None,
    ) -> tuple[int, ...]:
        """The level loop: the three torque columns into cols_out (n, 3), each level's share of the law's torque
        beyond the hold into level_cols_out (n, levels) if given, the ranks returned."""
        if self._rows == 0:
            raise RuntimeError("solve() before start(): no levels are stacked")
        if not 1 <= len(levels) <= MAX_ROWS:
            raise ConfigError("levels", len(levels), f"1..{MAX_ROWS} levels")
        n, checked, row = self.n, [], 0
        for k, level in enumerate(levels):
            if not (isinstance(level, tuple) and len(level) == 3):
                raise ShapeError(f"levels[{k}]", repr(level), "a (dim, threshold, yields) tuple")
            dim, threshold, yields = level
            if not 1 <= dim <= n or row + dim > self._rows:
                raise ConfigError(f"levels[{k}] dim", dim, f"1..{n} rows at row {row} of the {self._rows} stacked rows")
            if isinstance(yields, bool):
                fractions = np.full(dim, float(yields))
            elif isinstance(yields, np.ndarray) and yields.dtype in (bool, np.float64) and yields.shape == (dim,):
                fractions = yields.astype(float)
                outside = ~((fractions >= 0.0) & (fractions <= 1.0))  # NaN too
                if outside.any():
                    i = int(outside.argmax())
                    raise ConfigError(f"levels[{k}] yields[{i}]", float(fractions[i]), "a fraction in [0, 1]")
            else:
                raise ShapeError(
                    f"levels[{k}] yields", repr(yields), f"False, True or a ({dim},) bool or float64 array"
                )
            checked.append((dim, float(threshold), fractions))
            row += dim
        if row != self._rows:
            raise ConfigError("levels", f"{row} rows", f"the {self._rows} stacked rows")
        a = _output("a_ref", a_ref, (row,))
        cols = _output("cols_out", cols_out, (n, 3))
        sm_level = -1
        if self_motion is not None:
            sm_level, error, kp, kv, ke, dt = self_motion
            if not 0 <= sm_level < len(levels):
                raise ConfigError("self_motion level", sm_level, f"0..{len(levels) - 1}")
            if not (kv > 0.0 and dt > 0.0):
                raise ConfigError("self_motion kv, dt", (kv, dt), "both > 0")
            error = _input("self_motion error", error, (checked[sm_level][0],))
        if projectors is not None:
            if len(projectors) != len(levels):
                raise ConfigError("projectors", len(projectors), f"one per level ({len(levels)})")
            projectors = [
                _output(f"projectors[{k}]", p, (d, d))
                for k, (p, (d, _, _)) in enumerate(zip(projectors, checked, strict=True))
            ]
        shares = None
        if level_cols_out is not None:
            if len(levels) > MAX_LEVEL_COLS:
                raise ConfigError("level_cols_out", len(levels), f"at most {MAX_LEVEL_COLS} levels")
            shares = _output("level_cols_out", level_cols_out, (n, len(levels)))
            level_total = np.zeros((n, len(levels)))
        j, phi, j_phi = self._j, self._phi, self._j_phi
        total = np.zeros((n, 3))
        null = None
        ranks, row, self.metrics = [], 0, []
        for k, (dim, threshold, fractions) in enumerate(checked):
            rows = slice(row, row + dim)
            j_prec = j[rows] if null is None else j[rows] @ null
            phi_jt = phi @ j_prec.T
            metric = j_prec @ phi_jt
            self.metrics.append(metric)
            scale = self._sizes[rows].sum()
            if np.isfinite(metric).all():
                keep = None if k != sm_level else (self._prev[1] if self._prev is not None else 0)
                lam, rank, proj = psd_pinv(
                    metric, threshold, scale, True, keep, rank_rtol=self.rank_rtol, phi_enter=self.phi_enter
                )
            else:  # NaN out: the controller's guard holds the last torque
                lam, rank, proj = np.full((dim, dim), np.nan), 0, np.full((dim, dim), np.nan)
            if k == sm_level:
                exact = round(np.trace(proj)) if np.isfinite(proj).all() else 0
                phi_dot = np.zeros((dim, dim))
                if self._prev is not None and self._prev[1] == exact and self._prev[0].shape == proj.shape:
                    phi_dot = (proj - self._prev[0]) / dt
                self._prev = (proj, exact)
                a[rows] = self_motion_law(proj, phi_dot, error, self._xdot[rows], kp, kv, ke)
            if projectors is not None:
                projectors[k][:] = proj
            rhs = self._biases[rows] - j_phi[rows] @ total
            whole, part = fractions == 1.0, (fractions > 0.0) & (fractions < 1.0)
            rhs[whole, 0] = rhs[whole, 2]
            rhs[whole, 1] = rhs[whole, 2]
            y = fractions[part, None]
            rhs[part, :2] += y * (rhs[part, 2:] - rhs[part, :2])
            rhs[:, 0] += a[rows]
            total += j_prec.T @ (lam @ rhs)
            if shares is not None:  # a strict row cancels what the higher levels' references do to it
                level_rhs = -j_phi[rows] @ level_total
                level_rhs[whole] = 0.0
                level_rhs[part] *= 1.0 - y
                level_rhs[:, k] += a[rows]
                level_total += j_prec.T @ (lam @ level_rhs)
            if k < len(checked) - 1:
                jbar_j = phi_jt @ lam @ j_prec
                null = np.eye(n) - jbar_j if null is None else null - jbar_j
            ranks.append(rank)
            row += dim
        cols[:] = total
        if shares is not None:
            shares[:] = level_total
        return tuple(ranks)

    def forget(self) -> None:
        """No last projector (the next self-motion level starts with Phi_dot = 0)."""
        self._prev = None


class Reduction(_Views):
    """The constrained actuated dynamics of one tick (control_core/_constraints.cpp states the algebra)."""

    def __init__(self, nv: int, n: int) -> None:
        if not 1 <= n <= MAX_N:
            raise ConfigError("n", n, f"1..{MAX_N}")
        if nv < n:
            raise ConfigError("nv", nv, f"at least n ({n})")
        super().__init__(
            mass_unbar=(nv, n),
            reduced_mass=(n, n),
            phi=(n, n),
            reduced_bias=(n,),
            bias_acceleration=(n,),
            external_acceleration=(n,),
            bias_columns=(n, 3),
        )
        self.nv, self.n = nv, n
        self.bias, self.external, self.unbar = np.zeros(nv), None, np.zeros((nv, n))

    def update(self, mass: np.ndarray, bias: np.ndarray, unbar: np.ndarray, free: np.ndarray) -> None:
        """M_r, phi*, G^T (b + g) and w at mass (nv, nv), bias (nv,), unbar (nv, n), free (n,)."""
        nv, n, out = self.nv, self.n, self._out
        mass = _input("mass", mass, (nv, nv))
        self.bias = _input("bias", bias, (nv,)).copy()
        self.unbar = _input("unbar", unbar, (nv, n)).copy()
        moving = np.flatnonzero(_input("free", free, (n,)) != 0.0)
        out["mass_unbar"][:] = mass @ self.unbar
        out["reduced_mass"][:] = self.unbar.T @ out["mass_unbar"]
        block = out["reduced_mass"][np.ix_(moving, moving)]
        phi = out["phi"]
        phi[:] = 0.0
        if np.isfinite(block).all():
            phi[np.ix_(moving, moving)] = spd_inverse(block)  # NaN where M_r is not positive definite
        else:
            phi[:] = np.nan
        out["reduced_bias"][:] = self.unbar.T @ self.bias
        out["bias_acceleration"][:] = phi @ out["reduced_bias"]
        out["external_acceleration"][:] = 0.0
        out["bias_columns"][:] = out["bias_acceleration"][:, None]
        self.external = None

    def set_external(self, force: np.ndarray) -> None:
        """A known external generalized force (nv,) this tick: its acceleration and the bias columns."""
        out = self._out
        self.external = _input("force", force, (self.nv,)).copy()
        out["external_acceleration"][:] = out["phi"] @ (self.unbar.T @ self.external)
        out["bias_columns"][:, :2] = (out["bias_acceleration"] - out["external_acceleration"])[:, None]

    def normal_forces(
        self, normal_rows: np.ndarray, normal_act: np.ndarray, torques: np.ndarray, out: np.ndarray
    ) -> None:
        """The wheel loads (3, k) under torques (n, k) into out: f = base - k tau."""
        r = _input("normal_rows", normal_rows, (3, self.nv))
        act = _input("normal_act", normal_act, (3, self.n))
        tau = np.asarray(torques, dtype=float)
        tau = _input("torques", tau, (self.n,) if tau.ndim == 1 else (self.n, -1))
        forces = _output("out", out, (3,) if tau.ndim == 1 else (3, tau.shape[1]))
        lag = r @ self._out["mass_unbar"]
        base = r @ self.bias - lag @ self._out["bias_columns"][:, 0]
        if self.external is not None:
            base -= r @ self.external
        gain = act - lag @ self._out["phi"]
        forces[:] = -gain @ tau + (base if tau.ndim == 1 else base[:, None])


class HandResidual:
    """The operator's force at the hand from the reduced dynamics' residual (control_core/_constraints.cpp)."""

    def __init__(self, n: int, dt: float, weight: float, max_force: float) -> None:
        if not 1 <= n <= MAX_N:
            raise ConfigError("n", n, f"1..{MAX_N}")
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ConfigError("dt", dt, "a finite period > 0 s")
        if not 0.0 < weight <= 1.0:
            raise ConfigError("weight", weight, "a number in (0, 1]")
        if not (max_force > 0.0 and math.isfinite(max_force)):
            raise ConfigError("max_force", max_force, "a finite force > 0 N")
        self.n, self.dt, self.weight, self.max_force = n, dt, weight, max_force
        self.reset()

    def update(
        self, reduction: Reduction, jacobian: np.ndarray, qdot: np.ndarray, tau: np.ndarray, out: np.ndarray
    ) -> None:
        """The estimate after the period that ended now, into out (3,)."""
        if not isinstance(reduction, Reduction):
            raise ShapeError("reduction", type(reduction).__name__, "a control_core.reference.Reduction")
        n = self.n
        if reduction.n != n:
            raise ConfigError("reduction n", reduction.n, f"this observer's n ({n})")
        jacobian = _input("jacobian", jacobian, (3, reduction.nv))
        qdot, tau = _input("qdot", qdot, (n,)), _input("tau", tau, (n,))
        target = _output("out", out, (3,))
        views = reduction._out
        if self._previous is not None:
            mass, bias, qdot_before, jstar = self._previous
            residual = mass @ ((qdot - qdot_before) / self.dt) + (bias - tau)
            j_phi = jstar @ views["phi"]
            metric = j_phi @ jstar.T
            raw = spd_solve(metric, j_phi @ residual)  # NaN unless positive definite: the estimate is kept
            if np.isfinite(raw).all():
                filtered = self.force + self.weight * (raw - self.force)
                self.force = np.minimum(np.maximum(filtered, -self.max_force), self.max_force)
        jstar = jacobian @ reduction.unbar
        self._previous = (views["reduced_mass"].copy(), views["reduced_bias"].copy(), qdot.copy(), jstar)
        target[:] = self.force

    def reset(self) -> None:
        """Forget the estimate and the last period."""
        self.force = np.zeros(3)
        self._previous: tuple | None = None


_JOINT_MODELS = {FREE_FLYER: pin.JointModelFreeFlyer, RX: pin.JointModelRX, RY: pin.JointModelRY, RZ: pin.JointModelRZ}
_BASE_FRAME, _HAND_FRAME, _SUPPORT_FRAME = 0, 1, 2


def _placement(r: np.ndarray) -> pin.SE3:
    return pin.SE3(r[:9].reshape(3, 3).copy(), r[9:12].copy())


class Workspace(_Views):
    """The per-tick model terms and the tasks' kinematics on Pinocchio's Python bindings
    (control_core/_dynamics.cpp states the rows it reads and the outputs)."""

    def __init__(self, joints: np.ndarray, frames: np.ndarray, gravity: np.ndarray, armature: np.ndarray) -> None:
        joints, frames = _input("joints", joints, (-1, 30)), _input("frames", frames, (-1, 13))
        gravity = _input("gravity", gravity, (3,))
        self.model = model = pin.Model()
        for i, row in enumerate(joints):
            kind, parent = float(row[0]), float(row[1])
            if not (0 <= parent <= model.njoints - 1 and parent == math.floor(parent)):
                raise ConfigError(f"joint row {i} parent", parent, f"a joint before it (0..{model.njoints - 1})")
            if kind == REVOLUTE:
                joint = pin.JointModelRevoluteUnaligned(row[14:17].copy())
            elif kind in _JOINT_MODELS:
                joint = _JOINT_MODELS[int(kind)]()
            else:
                raise ConfigError(f"joint row {i} kind", kind, "0..4 (free flyer, RX, RY, RZ, revolute)")
            index = model.addJoint(int(parent), joint, _placement(row[2:14]), f"joint_{i + 1}")
            inertia = pin.Inertia(row[17], row[18:21].copy(), row[21:30].reshape(3, 3).copy())
            model.appendBodyToJoint(index, inertia, pin.SE3.Identity())
        model.armature = _input("armature", armature, (model.nv,)).copy()
        model.gravity = pin.Motion(gravity.copy(), np.zeros(3))
        if len(frames) < 3:
            raise ConfigError("frames", len(frames), "3 rows or more: the base, hand and support centre")
        self._frames = []
        for k, row in enumerate(frames):
            if not (0 <= row[0] <= model.njoints - 1 and row[0] == math.floor(row[0])):
                raise ConfigError(f"frame row {k} parent joint", float(row[0]), f"a joint (0..{model.njoints - 1})")
            frame = pin.Frame(f"frame_{k}", int(row[0]), _placement(row[1:13]), pin.FrameType.OP_FRAME)
            self._frames.append(model.addFrame(frame, False))
        self.data = model.createData()
        nv = model.nv
        shapes = {
            "mass": (nv, nv),
            "bias": (nv,),
            "com": (3,),
            "com_velocity": (3,),
            "com_drift": (3,),
            "com_jacobian": (3, nv),
            "base_motion": (9,),
            "heading": (7,),
        }
        for k in range(len(self._frames)):
            shapes |= {f"position{k}": (3,), f"rotation{k}": (3, 3), f"jacobian{k}": (6, nv)}
            shapes |= {f"velocity{k}": (6,), f"drift{k}": (6,)}
        super().__init__(**shapes)
        self.v = np.zeros(nv)

    def update(self, q: np.ndarray, v: np.ndarray) -> None:
        """Every term of the tick at q (nq,), v (nv,)."""
        model, data, out = self.model, self.data, self._out
        q, self.v = _input("q", q, (model.nq,)), _input("v", v, (model.nv,)).copy()
        pin.computeAllTerms(model, data, q, self.v)
        pin.forwardKinematics(model, data, q, self.v, np.zeros(model.nv))
        pin.updateFramePlacements(model, data)
        pin.centerOfMass(model, data, pin.KinematicLevel.ACCELERATION, False)
        out["mass"][:] = np.triu(data.M) + np.triu(data.M, 1).T
        out["bias"][:] = data.nle
        out["com_velocity"][:] = data.vcom[0]
        out["com_drift"][:] = data.acom[0]
        out["com_jacobian"][:] = data.Jcom
        self._write_positions()
        lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        for k, frame in enumerate(self._frames):
            out[f"jacobian{k}"][:] = pin.getFrameJacobian(model, data, frame, lwa)
            out[f"velocity{k}"][:] = pin.getFrameVelocity(model, data, frame, lwa).vector
            out[f"drift{k}"][:] = pin.getFrameClassicalAcceleration(model, data, frame, lwa).vector
        self._write_base_motion()

    def update_positions(self, q: np.ndarray) -> None:
        """Placements, the COM and the base's rotation and position alone at q (nq,)."""
        q = _input("q", q, (self.model.nq,))
        pin.centerOfMass(self.model, self.data, q, False)
        pin.updateFramePlacements(self.model, self.data)
        self._write_positions()

    def task(self, kind: int, out: np.ndarray) -> None:
        """A task's J (dim, nv), x (dim,) and Jdot v (dim,), one after the other into out (dim (nv + 2),)."""
        tasks = {
            TASK_COM: (2, self._com_task),
            TASK_HAND_GUIDE: (3, self._hand_guide_task),
            TASK_HAND_WORLD: (3, self._hand_world_task),
            TASK_BASE: (3, self._base_task),
            TASK_HEADING: (1, self._heading_task),
        }
        if kind not in tasks:
            raise ConfigError("task kind", kind, f"{min(tasks)}..{max(tasks)}")
        dim, task = tasks[kind]
        nv = self.model.nv
        target = _output("out", out, (dim * (nv + 2),))
        jac, x, drift = task()
        target[: dim * nv] = jac.ravel()
        target[dim * nv : dim * (nv + 1)] = x
        target[dim * (nv + 1) :] = drift

    def _write_positions(self) -> None:
        out, data = self._out, self.data
        for k, frame in enumerate(self._frames):
            out[f"position{k}"][:] = data.oMf[frame].translation
            out[f"rotation{k}"][:] = data.oMf[frame].rotation
        out["com"][:] = data.com[0]

    def _write_base_motion(self) -> None:
        """The base's motion in world axes (v, w, w x v) and the heading's terms (_dynamics.cpp states them)."""
        r, v, out = self._out["rotation0"], self.v, self._out
        linear, angular = r @ v[:3], r @ v[3:6]
        out["base_motion"][:] = [*linear, *angular, *np.cross(angular, linear)]
        a, b, c = r[:, 0]
        da, db, dc = np.cross(angular, r[:, 0])  # w x r0
        rho2 = a * a + b * b
        k = 2 * (a * da + b * db) / rho2
        gx, gy = -c * a / rho2, -c * b / rho2
        gx_dot = -(dc * a + c * da) / rho2 - gx * k
        gy_dot = -(dc * b + c * db) / rho2 - gy * k
        rho = math.sqrt(rho2)
        wx, wy, wz = angular
        g = np.array([gx, gy, 1.0])
        out["heading"][:] = [a / rho, b / rho, gx * wx + gy * wy + wz, gx_dot * wx + gy_dot * wy, *(g @ r)]

    def _base_terms(self, point: np.ndarray) -> tuple:
        """R, the base's velocity, angular velocity and drift, and the point relative to the base origin."""
        out = self._out
        motion = out["base_motion"]
        return out["rotation0"], motion[:3], motion[3:6], motion[6:], point - out["position0"]

    def _com_task(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The COM relative to the support centre in the heading frame (control_core.tasks.ComTask)."""
        out, nv = self._out, self.model.nv
        support = out[f"position{_SUPPORT_FRAME}"]
        r, bv, om, bd, rel = self._base_terms(support)
        u = np.cross(om, rel)
        d = (out["com"] - support)[:2]
        dd = (out["com_velocity"] - bv - u)[:2]
        dr = (out["com_drift"] - bd - np.cross(om, u))[:2]
        h0, h1, psi_dot, psi_ddot, *g = out["heading"]
        g = np.array(g)
        turn = np.array([[h0, h1], [-h1, h0]])  # world x, y into the heading frame
        x, y, acc = turn @ d, turn @ dd, turn @ dr
        jac = np.zeros((2, nv))
        jac[:] = turn @ out["com_jacobian"][:2]
        s = rel[2] * r[1] - rel[1] * r[2]  # (r x R)'s rows 0 and 1, per column
        t = rel[0] * r[2] - rel[2] * r[0]
        jac[:, :3] -= turn @ r[:2]
        jac[0, 3:6] -= h0 * s + h1 * t - x[1] * g
        jac[1, 3:6] -= h0 * t - h1 * s + x[0] * g
        drift = acc + np.array(
            [
                2 * psi_dot * y[1] + psi_ddot * x[1] - psi_dot**2 * x[0],
                -2 * psi_dot * y[0] - psi_ddot * x[0] - psi_dot**2 * x[1],
            ]
        )
        return jac, x, drift

    def _hand_guide_task(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The hand relative to the base origin in base axes (control_core.tasks.HandGuideTask)."""
        out, nv = self._out, self.model.nv
        r, bv, om, bd, rel = self._base_terms(out[f"position{_HAND_FRAME}"])
        hv, ha = out[f"velocity{_HAND_FRAME}"][:3], out[f"drift{_HAND_FRAME}"][:3]
        # The base's angular drift is zero: xddot = R^T (rddot - w x (2 r_dot - w x r)).
        e = 2 * (hv - bv) - np.cross(om, rel)
        f = ha - bd - np.cross(om, e)
        jac = np.zeros((3, nv))
        jac[:, 6:] = r.T @ out[f"jacobian{_HAND_FRAME}"][:3, 6:]
        return jac, r.T @ rel, r.T @ f

    def _hand_world_task(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The hand's world position (control_core.tasks.HandWorldTask)."""
        out = self._out
        return out[f"jacobian{_HAND_FRAME}"][:3], out[f"position{_HAND_FRAME}"], out[f"drift{_HAND_FRAME}"][:3]

    def _heading_task(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """psi, J_psi (on the free flyer's angular columns) and psi_ddot."""
        h = self._out["heading"]
        jac = np.zeros((1, self.model.nv))
        jac[0, 3:6] = h[4:7]
        return jac, np.array([math.atan2(h[1], h[0])]), h[3:4]

    def _base_task(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The base origin's world x, y and the heading (control_core.tasks.BaseTask)."""
        out, nv = self._out, self.model.nv
        r, bd = out["rotation0"], out["base_motion"][6:]
        heading = self._heading_task()
        jac = np.zeros((3, nv))
        jac[:2, :3] = r[:2]
        jac[2] = heading[0][0]
        return jac, np.concatenate([out["position0"][:2], heading[1]]), np.concatenate([bd[:2], heading[2]])
