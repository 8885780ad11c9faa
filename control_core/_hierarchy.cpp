// The prioritized level loop of control_core.controller, compiled (Eigen).
//
// Why compiled: each level is a dozen products of matrices of at most 12 x 12
// and one symmetric eigen-decomposition; through numpy every one of them is a
// call of a few microseconds, and the loop cost more than the rest of the tick
// (control_core.controller's docstring states the algebra; benchmarks/control_step.py
// measures it). Everything stays in fixed-capacity, stack-allocated Eigen
// matrices: no allocation on the 1 kHz path.
//
// The Python side keeps what is not arithmetic: the tasks and their references, which depend on
// each level's coordinate and rate only, run between the two calls of a tick. The posture's
// self-motion law, which needs its level's projector, is here (one implementation, which
// control_core.posture.self_motion_acceleration calls too).
//
//   h = Hierarchy(n_act, rank_rtol, phi_enter)
//   h.start(jacobians, drifts, unbar (nv, n), v (nv,), phi (n, n), bias_columns (n, 3), xdot_out (rows,))
//     jacobians: per level J_k (dim_k, nv), drifts: per level Jdot_k v (dim_k,); the levels' rows are
//     stacked (rows in all), J* = J G, their rates J v written to xdot_out, and the three torque
//     columns' biases J* c - Jdot v formed (c: control_core.constraints' bias_columns)
//   ranks = h.solve(levels, a_ref (rows,), cols_out (n, 3), self_motion, projectors)
//     levels: per level (dim, threshold, yields), in priority order, covering the stacked rows;
//     a_ref: the levels' references, stacked; self_motion: None, or (level, error (dim,), kp, kv, ke,
//     dt) for a level whose reference is the self-motion law (its Phi: control_core.linalg.psd_pinv's
//     projector with the last rank kept; Phi_dot from the last tick's Phi), written into that level's
//     rows of a_ref; projectors: None, or per level a (dim, dim) output for the projector it used (the
//     self-motion level's Phi; every other level's onto the directions it inverts exactly). cols_out:
//     the law's torque, the hold torque and the hold without the external force
//     (control_core.controller); ranks: a tuple, one per level.
//
// One call for the whole loop: through one call per level and step, the calls' parsing cost more
// than their arithmetic.
// Arrays are C-contiguous float64 (yields: False, True, or a (dim,) bool array);
// anything else is refused with a TypeError naming the argument, before anything is computed.

#include "_buffer.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <string>
#include <string_view>
#include <utility>

namespace {

// The torque space is Dreamer's 12 actuated joints, fixed at compile time, and each level's size a
// template argument (solve() dispatches on it), so that a level's products are fixed-size lazy
// products, unrolled: as products of dynamic size, or of fixed sizes over 8, Eigen runs them through
// its blocked GEMM, whose packing cost more than the arithmetic at these sizes (under callgrind, its
// kernel was the tick's largest compiled function).
constexpr int kN = 12;
constexpr int kMaxRows = 32;
constexpr int kMaxVelocities = 32;  // nv

template <int MaxRows, int MaxCols>
using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor, MaxRows, MaxCols>;
template <int Cols>
using Stacked = Eigen::Matrix<double, Eigen::Dynamic, Cols, Eigen::RowMajor, kMaxRows, Cols>;  // rows: the levels'
using Square = Eigen::Matrix<double, kN, kN, Eigen::RowMajor>;
using control_core::Buffer;
using control_core::RowMap;
using control_core::RowMapMut;

struct HierarchyObject {
  PyObject_HEAD
  double rank_rtol;  // eigenvalues below this fraction of the largest are zero (control_core.linalg.RANK_RTOL)
  double phi_enter;  // a direction enters Phi at phi_enter t s_max (control_core.linalg.PHI_ENTER)
  int rows, row;     // stacked task rows, and the first row of the current level
  bool has_null;     // false above the first level: N*_prec = I
  Stacked<kN> j, j_phi;
  Stacked<3> biases;
  Eigen::Matrix<double, kMaxRows, 1> sizes, xdot;  // per stacked row: its size (start()) and its rate J v
  Square phi, null;
  Eigen::Matrix<double, kN, 3, Eigen::RowMajor> cols;
  // The self-motion level's projector of the last tick and its rank (-1: none), for Phi_dot.
  Mat<kN, kN> prev_proj;
  int prev_rank;
};

int hierarchy_init(HierarchyObject* self, PyObject* args, PyObject* kwargs) {
  static const char* names[] = {"n_act", "rank_rtol", "phi_enter", nullptr};
  int n;
  double rtol, enter;
  if (!PyArg_ParseTupleAndKeywords(args, kwargs, "idd", const_cast<char**>(names), &n, &rtol, &enter)) return -1;
  if (n != kN) {
    PyErr_Format(PyExc_ValueError, "n_act %d: must be %d (the kernel is compiled for Dreamer's actuated joints)", n,
                 kN);
    return -1;
  }
  if (!(rtol >= 0.0 && rtol < 1.0)) {
    PyErr_Format(PyExc_ValueError, "rank_rtol %s: must be in [0, 1)", control_core::number(rtol).c_str());
    return -1;
  }
  if (!(enter >= 1.0 && enter < 1e3)) {
    PyErr_Format(PyExc_ValueError, "phi_enter %s: must be in [1, 1000)", control_core::number(enter).c_str());
    return -1;
  }
  new (&self->j) decltype(self->j)();  // the Eigen members of a C-allocated object: constructed in place
  new (&self->j_phi) decltype(self->j_phi)();
  new (&self->biases) decltype(self->biases)();
  new (&self->sizes) decltype(self->sizes)();
  new (&self->xdot) decltype(self->xdot)();
  new (&self->phi) decltype(self->phi)();
  new (&self->null) decltype(self->null)();
  new (&self->cols) decltype(self->cols)();
  new (&self->prev_proj) decltype(self->prev_proj)();
  self->prev_rank = -1;
  self->rank_rtol = rtol;
  self->phi_enter = enter;
  self->rows = self->row = 0;
  self->has_null = false;
  self->cols.setZero();
  return 0;
}

// Stacks the levels' rows: J* = J G, their rates J v and the three columns' biases J* c - Jdot v.
PyObject* hierarchy_start(HierarchyObject* self, PyObject* args) {
  PyObject *jacs_obj, *drifts_obj, *g_obj, *v_obj, *phi_obj, *c_obj, *xdot_obj;
  if (!PyArg_ParseTuple(args, "OOOOOOO", &jacs_obj, &drifts_obj, &g_obj, &v_obj, &phi_obj, &c_obj, &xdot_obj)) {
    return nullptr;
  }
  const int n = kN;
  Buffer gb, vb, pb, cb, xb;
  if (!gb.get(g_obj, "unbar", -1, n, false)) return nullptr;
  const Py_ssize_t nv = gb.rows();
  if (nv < n || nv > kMaxVelocities) {
    PyErr_Format(PyExc_ValueError, "unbar: %zd rows, must be in [%d, %d]", nv, n, kMaxVelocities);
    return nullptr;
  }
  if (!vb.get(v_obj, "v", nv, 1, false) || !pb.get(phi_obj, "phi", n, n, false) ||
      !cb.get(c_obj, "bias_columns", n, 3, false)) {
    return nullptr;
  }
  PyObject* jacs = PySequence_Fast(jacs_obj, "jacobians: a sequence of (dim, nv) arrays is required");
  if (jacs == nullptr) return nullptr;
  PyObject* drifts = PySequence_Fast(drifts_obj, "drifts: a sequence of (dim,) arrays is required");
  if (drifts == nullptr) {
    Py_DECREF(jacs);
    return nullptr;
  }
  const Py_ssize_t levels = PySequence_Fast_GET_SIZE(jacs);
  bool ok = levels == PySequence_Fast_GET_SIZE(drifts);
  if (!ok) {
    PyErr_Format(PyExc_ValueError, "%zd jacobians and %zd drifts: one of each per level", levels,
                 PySequence_Fast_GET_SIZE(drifts));
  }
  Mat<kMaxRows, kMaxVelocities> stacked(kMaxRows, nv);
  Eigen::Matrix<double, kMaxRows, 1> drift;
  Py_ssize_t rows = 0;
  for (Py_ssize_t k = 0; ok && k < levels; ++k) {
    Buffer jb, db;
    const std::string jname = "jacobians[" + std::to_string(k) + "]", dname = "drifts[" + std::to_string(k) + "]";
    ok = jb.get(PySequence_Fast_GET_ITEM(jacs, k), jname.c_str(), -1, nv, false);
    if (ok && (jb.rows() < 1 || rows + jb.rows() > kMaxRows)) {
      PyErr_Format(PyExc_ValueError, "%s: %zd rows after %zd: at most %d rows in all", jname.c_str(), jb.rows(), rows,
                   kMaxRows);
      ok = false;
    }
    ok = ok && db.get(PySequence_Fast_GET_ITEM(drifts, k), dname.c_str(), jb.rows(), 1, false);
    if (ok) {
      stacked.middleRows(rows, jb.rows()) = RowMap(jb.data(), jb.rows(), nv);
      drift.segment(rows, jb.rows()) = Eigen::Map<const Eigen::VectorXd>(db.data(), jb.rows());
      rows += jb.rows();
    }
  }
  Py_DECREF(jacs);
  Py_DECREF(drifts);
  if (!ok) return nullptr;
  if (rows < 1) {
    PyErr_SetString(PyExc_ValueError, "jacobians: at least one level");
    return nullptr;
  }
  if (!xb.get(xdot_obj, "xdot_out", rows, 1, true)) return nullptr;
  const Eigen::Map<const Eigen::VectorXd> v(vb.data(), nv);
  self->xdot.head(rows).noalias() = stacked.topRows(rows) * v;
  Eigen::Map<Eigen::VectorXd>(xb.data(), rows) = self->xdot.head(rows);
  self->rows = static_cast<int>(rows);
  self->j.noalias() = stacked.topRows(rows) * RowMap(gb.data(), nv, n);
  self->phi = RowMap(pb.data(), n, n);
  self->biases.noalias() = self->j * RowMap(cb.data(), n, 3);
  self->biases.colwise() -= drift.head(rows);
  self->j_phi.noalias() = self->j * self->phi;
  // trace(J*_k phi* J*_k^T) per row: the size of each level before projection (tells round-off from room).
  self->sizes.head(rows) = self->j_phi.cwiseProduct(self->j).rowwise().sum();
  Py_RETURN_NONE;
}

// The posture's self-motion law (control_core.posture states it and its Lyapunov property):
// v = (ke Phi X - kp xdot + Phi_dot X) / kv with X = -kp e - kv xdot.
template <typename P, typename D>
void self_motion_law(const P& phi, const D& phi_dot, const double* error, const double* xdot, double kp, double kv,
                     double ke, double* out) {
  const int dim = static_cast<int>(phi.rows());
  using Vec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kN, 1>;
  const Eigen::Map<const Eigen::VectorXd> e(error, dim), rate(xdot, dim);
  const Vec x = -kp * e - kv * rate;
  Eigen::Map<Eigen::VectorXd>(out, dim) = (ke * (phi * x) - kp * rate + phi_dot * x) / kv;
}

PyObject* hierarchy_forget(HierarchyObject* self, PyObject*) {
  self->prev_rank = -1;
  Py_RETURN_NONE;
}

// posture.self_motion_acceleration: the same law for a given Phi and Phi_dot.
PyObject* self_motion(PyObject*, PyObject* args) {
  PyObject *p_obj, *d_obj, *e_obj, *x_obj, *o_obj;
  double kp, kv, ke;
  if (!PyArg_ParseTuple(args, "OOOOdddO", &p_obj, &d_obj, &e_obj, &x_obj, &kp, &kv, &ke, &o_obj)) return nullptr;
  Buffer phi, phi_dot, error, xdot, out;
  if (!phi.get(p_obj, "phi", -1, -1, false)) return nullptr;
  const Py_ssize_t dim = phi.rows();
  if (dim < 1 || dim > kN || phi.cols() != dim) {
    PyErr_Format(PyExc_ValueError, "phi: (%zd, %zd), a square matrix of at most %d rows", dim, phi.cols(),
                 kN);
    return nullptr;
  }
  if (!phi_dot.get(d_obj, "phi_dot", dim, dim, false) || !error.get(e_obj, "error", dim, 1, false) ||
      !xdot.get(x_obj, "xdot", dim, 1, false) || !out.get(o_obj, "out", dim, 1, true)) {
    return nullptr;
  }
  if (!(kv > 0.0)) {
    PyErr_Format(PyExc_ValueError, "kv %s: must be > 0", control_core::number(kv).c_str());
    return nullptr;
  }
  self_motion_law(RowMap(phi.data(), dim, dim), RowMap(phi_dot.data(), dim, dim), error.data(), xdot.data(), kp, kv,
                  ke, out.data());
  Py_RETURN_NONE;
}

// One level of solve(), checked before the loop runs.
struct Level {
  int dim;
  double threshold;
  bool yields[kN];  // per row: its columns 0 and 1 take column 2's value (the hold without the external force)
};

// The self-motion law's inputs (the error of its level, its gains and the period).
struct SelfMotion {
  const double* error;
  double kp, kv, ke, dt;
};

// yields: False, True or a (dim,) bool array, into out (dim); false with a TypeError naming the level.
bool parse_yields(PyObject* obj, int dim, Py_ssize_t level, bool* out) {
  if (obj == Py_True || obj == Py_False) {
    std::fill(out, out + dim, obj == Py_True);
    return true;
  }
  Py_buffer view;
  const bool ok = PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0;
  const bool fits = ok && view.itemsize == 1 && view.format != nullptr && std::string_view(view.format) == "?" &&
                    view.len == dim;
  if (fits) std::copy_n(static_cast<const bool*>(view.buf), dim, out);
  if (ok) PyBuffer_Release(&view);
  if (!fits) {
    PyErr_Clear();
    PyErr_Format(PyExc_TypeError, "levels[%zd] yields: False, True or a (%d,) bool array", level, dim);
  }
  return fits;
}

// One level of Dim rows at self->row, and its rank: the damped pseudo-inverse of its metric
// (control_core.linalg.psd_pinv's rule; NaN throughout for a non-finite metric), the self-motion law
// on its projector if sm is set (written into a_ref), the projector into proj_out unless null, its
// torque on the three columns, and the null space for the levels below it unless last.
template <int Dim>
int run_level(HierarchyObject* self, double threshold, double* a_ref, const bool* yields, bool last,
              const SelfMotion* sm, double* proj_out) {
  using Dd = Eigen::Matrix<double, Dim, Dim>;
  Eigen::Matrix<double, Dim, kN> j_prec;
  if (self->has_null) {
    j_prec = self->j.template middleRows<Dim>(self->row).lazyProduct(self->null);
  } else {
    j_prec = self->j.template middleRows<Dim>(self->row);
  }
  Eigen::Matrix<double, kN, Dim> phi_jt;
  phi_jt = self->phi.lazyProduct(j_prec.transpose());
  Dd metric;
  metric = j_prec.lazyProduct(phi_jt);
  const double scale = self->sizes.template segment<Dim>(self->row).sum();

  Dd lam, proj;
  int rank = 0, exact = 0, entered = 0;  // directions kept; inverted exactly (undamped); at phi_enter t s_max
  // One solver of dynamic size for every level: a fixed-size one per size took minutes to compile.
  const Mat<kN, kN> dynamic_metric = metric;
  Eigen::SelfAdjointEigenSolver<Mat<kN, kN>> eig(dynamic_metric);  // reads the lower triangle
  if (eig.info() != Eigen::Success) {  // a non-finite metric: NaN out, the controller's guard holds
    lam.setConstant(std::numeric_limits<double>::quiet_NaN());
    proj.setConstant(std::numeric_limits<double>::quiet_NaN());
  } else {
    const auto& values = eig.eigenvalues();  // ascending
    const Dd vecs = eig.eigenvectors();
    const double s_max = std::max(values(Dim - 1), 1e-300);
    const double cut = self->rank_rtol * std::max(s_max, scale);
    // s / (s^2 + lam^2) with lam^2 = (t s_max)^2 - s^2 below t s_max: s / max(s^2, (t s_max)^2).
    const double floor = std::max((threshold * s_max) * (threshold * s_max), 1e-300);
    Eigen::Matrix<double, Dim, 1> s_inv;
    for (int i = 0; i < Dim; ++i) {
      const double x = values(i);
      s_inv(i) = x > cut ? x / std::max(x * x, floor) : 0.0;
      rank += x > cut;
      exact += x > cut && x * x >= floor;
      entered += x > cut && x * x >= self->phi_enter * self->phi_enter * floor;
    }
    lam = (vecs * s_inv.asDiagonal()).lazyProduct(vecs.transpose());
    // The projector spans directions inverted exactly (the last ones, ascending order): the damped ones
    // deliver only (x / t s_max)^2 of what is asked there, so the self-motion law, whose Lyapunov property
    // needs xddot = Phi v, leaves them out of Phi. Its Phi keeps the last tick's rank while those directions
    // stay exact and grows only at phi_enter t s_max: an eigenvalue at the threshold does not switch Phi
    // (and V) tick by tick (psd_pinv's keep).
    if (sm != nullptr) exact = std::max(entered, std::min(std::max(self->prev_rank, 0), exact));
    if (sm != nullptr || proj_out != nullptr) {
      proj.noalias() = vecs.rightCols(exact) * vecs.rightCols(exact).transpose();
    }
  }
  if (sm != nullptr) {  // Phi_dot by a backward difference; across a change of Phi's rank Phi jumps: no rate
    Dd proj_dot = Dd::Zero();
    if (self->prev_rank == exact && self->prev_proj.rows() == Dim) proj_dot.noalias() = (proj - self->prev_proj) / sm->dt;
    self->prev_proj = proj;
    self->prev_rank = exact;
    self_motion_law(proj, proj_dot, sm->error, self->xdot.data() + self->row, sm->kp, sm->kv, sm->ke, a_ref);
  }
  if (proj_out != nullptr) RowMapMut(proj_out, Dim, Dim) = proj;

  Eigen::Matrix<double, Dim, 3> rhs;
  rhs = -self->j_phi.template middleRows<Dim>(self->row).lazyProduct(self->cols);  // minus what the higher levels do
  rhs += self->biases.template middleRows<Dim>(self->row);
  for (int i = 0; i < Dim; ++i) {
    if (yields[i]) rhs(i, 0) = rhs(i, 1) = rhs(i, 2);
    rhs(i, 0) += a_ref[i];
  }
  Eigen::Matrix<double, Dim, 3> force;
  force = lam.lazyProduct(rhs);
  self->cols += j_prec.transpose().lazyProduct(force);  // J*_{k|prec}^T Lambda*_{k|prec} rhs
  if (!last) {  // N*_prec -= Jbar* J*_{k|prec}, Jbar* = phi* J^T Lambda*
    Eigen::Matrix<double, kN, Dim> jbar;
    jbar = phi_jt.lazyProduct(lam);
    if (!self->has_null) self->null.setIdentity();
    self->null -= jbar.lazyProduct(j_prec);
    self->has_null = true;
  }
  self->row += Dim;
  return rank;
}

using LevelFunction = int (*)(HierarchyObject*, double, double*, const bool*, bool, const SelfMotion*, double*);

template <int... D>
constexpr std::array<LevelFunction, sizeof...(D)> level_functions(std::integer_sequence<int, D...>) {
  return {&run_level<D + 1>...};
}

// run_level<dim> for dim = 1..kN.
constexpr auto kLevelFunctions = level_functions(std::make_integer_sequence<int, kN>());

PyObject* hierarchy_solve(HierarchyObject* self, PyObject* args) {
  PyObject *levels_obj, *a_obj, *cols_obj, *sm_obj, *proj_obj;
  if (!PyArg_ParseTuple(args, "OOOOO", &levels_obj, &a_obj, &cols_obj, &sm_obj, &proj_obj)) return nullptr;
  if (self->rows == 0) {
    PyErr_SetString(PyExc_RuntimeError, "solve() before start(): no levels are stacked");
    return nullptr;
  }
  PyObject* seq = PySequence_Fast(levels_obj, "levels: a sequence of (dim, threshold, yields) is required");
  if (seq == nullptr) return nullptr;
  const Py_ssize_t count = PySequence_Fast_GET_SIZE(seq);
  Level levels[kMaxRows];
  int rows = 0;
  bool ok = count >= 1 && count <= kMaxRows;
  if (!ok) PyErr_Format(PyExc_ValueError, "levels: %zd, must be in [1, %d]", count, kMaxRows);
  for (Py_ssize_t k = 0; ok && k < count; ++k) {
    PyObject* yields;
    Level& level = levels[k];
    ok = PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, k), "idO", &level.dim, &level.threshold, &yields) != 0;
    if (ok && (level.dim < 1 || level.dim > kN || rows + level.dim > self->rows)) {
      PyErr_Format(PyExc_ValueError, "levels[%zd]: %d rows at row %d: the stacked rows are %d (at most %d per level)",
                   k, level.dim, rows, self->rows, kN);
      ok = false;
    }
    ok = ok && parse_yields(yields, level.dim, k, level.yields);
    if (ok) rows += level.dim;
  }
  Py_DECREF(seq);
  if (!ok) return nullptr;
  if (rows != self->rows) {
    PyErr_Format(PyExc_ValueError, "levels: %d rows, the stacked rows are %d", rows, self->rows);
    return nullptr;
  }
  Buffer a, cols_out, error;
  if (!a.get(a_obj, "a_ref", rows, 1, true) || !cols_out.get(cols_obj, "cols_out", kN, 3, true)) return nullptr;
  int sm_level = -1;
  SelfMotion sm{nullptr, 0.0, 0.0, 0.0, 0.0};
  if (sm_obj != Py_None) {
    PyObject* e_obj;
    if (!PyArg_ParseTuple(sm_obj, "iOdddd", &sm_level, &e_obj, &sm.kp, &sm.kv, &sm.ke, &sm.dt)) return nullptr;
    if (sm_level < 0 || sm_level >= count) {
      PyErr_Format(PyExc_ValueError, "self_motion level %d: must be in [0, %zd)", sm_level, count);
      return nullptr;
    }
    if (!(sm.kv > 0.0 && sm.dt > 0.0)) {
      PyErr_Format(PyExc_ValueError, "self_motion kv %s, dt %s: both must be > 0", control_core::number(sm.kv).c_str(),
                   control_core::number(sm.dt).c_str());
      return nullptr;
    }
    if (!error.get(e_obj, "self_motion error", levels[sm_level].dim, 1, false)) return nullptr;
    sm.error = error.data();
  }
  Buffer projs[kMaxRows];
  if (proj_obj != Py_None) {
    PyObject* pseq = PySequence_Fast(proj_obj, "projectors: a sequence of (dim, dim) arrays is required");
    if (pseq == nullptr) return nullptr;
    ok = PySequence_Fast_GET_SIZE(pseq) == count;
    if (!ok) PyErr_Format(PyExc_ValueError, "projectors: %zd, one per level (%zd)", PySequence_Fast_GET_SIZE(pseq), count);
    for (Py_ssize_t k = 0; ok && k < count; ++k) {
      const std::string name = "projectors[" + std::to_string(k) + "]";
      ok = projs[k].get(PySequence_Fast_GET_ITEM(pseq, k), name.c_str(), levels[k].dim, levels[k].dim, true);
    }
    Py_DECREF(pseq);
    if (!ok) return nullptr;
  }

  PyObject* ranks = PyTuple_New(count);
  if (ranks == nullptr) return nullptr;
  self->cols.setZero();
  self->row = 0;
  self->has_null = false;
  for (int k = 0; k < count; ++k) {
    const Level& level = levels[k];
    const int rank = kLevelFunctions[level.dim - 1](self, level.threshold, a.data() + self->row, level.yields,
                                                    k == count - 1,  // the last level's null space: unused
                                                    k == sm_level ? &sm : nullptr, projs[k].data());
    PyTuple_SET_ITEM(ranks, k, PyLong_FromLong(rank));
  }
  RowMapMut(cols_out.data(), kN, 3) = self->cols;
  return ranks;
}

PyMethodDef hierarchy_methods[] = {
    {"start", reinterpret_cast<PyCFunction>(hierarchy_start), METH_VARARGS,
     "start(jacobians, drifts, unbar (nv, n), v (nv,), phi (n, n), bias_columns (n, 3), xdot_out (rows,)): "
     "a new tick's stacked levels"},
    {"solve", reinterpret_cast<PyCFunction>(hierarchy_solve), METH_VARARGS,
     "solve(levels, a_ref (rows,), cols_out (n, 3), self_motion, projectors) -> ranks: the level loop "
     "(levels: (dim, threshold, yields) each; self_motion: None or (level, error, kp, kv, ke, dt))"},
    {"forget", reinterpret_cast<PyCFunction>(hierarchy_forget), METH_NOARGS,
     "forget(): no last projector (the next self-motion level starts with Phi_dot = 0)"},
    {nullptr, nullptr, 0, nullptr}};

PyTypeObject HierarchyType = {PyVarObject_HEAD_INIT(nullptr, 0)};

PyMethodDef module_methods[] = {
    {"self_motion", self_motion, METH_VARARGS,
     "self_motion(phi, phi_dot, error, xdot, kp, kv, ke, out): the posture's self-motion law (control_core.posture)"},
    {nullptr, nullptr, 0, nullptr}};

PyModuleDef module_def = {PyModuleDef_HEAD_INIT, "_hierarchy", "The controller's level loop, compiled.", -1,
                          module_methods};

}  // namespace

PyMODINIT_FUNC PyInit__hierarchy() {
  control_core::define_type(&HierarchyType, "control_core._hierarchy.Hierarchy",
                            "Hierarchy(n_act, rank_rtol): the prioritized level loop (control_core.controller)",
                            hierarchy_init, hierarchy_methods);
  return control_core::module_with_type(&module_def, &HierarchyType, "Hierarchy");
}
