// The prioritized level loop of control_core.controller, compiled (Eigen).
//
// Why compiled: each level is a dozen products of matrices of at most 12 x 12
// and one symmetric eigen-decomposition; through numpy every one of them is a
// call of a few microseconds, and the loop cost more than the rest of the tick
// (control_core.controller's docstring states the algebra; benchmarks/control_step.py
// measures it). Everything stays in fixed-capacity, stack-allocated Eigen
// matrices: no allocation on the 1 kHz path.
//
// The Python side keeps what is not arithmetic: the tasks and their references run between
// the two calls of a level. The posture's self-motion law is here (one implementation, which
// control_core.posture.self_motion_acceleration calls too).
//
//   h = Hierarchy(n_act, rank_rtol)
//   h.start(jacobians, drifts, unbar (nv, n), v (nv,), phi (n, n), bias_columns (n, 3), xdot_out (rows,))
//     jacobians: per level J_k (dim_k, nv), drifts: per level Jdot_k v (dim_k,); the levels' rows are
//     stacked (rows in all), J* = J G, their rates J v written to xdot_out, and the three torque
//     columns' biases J* c - Jdot v formed (c: control_core.constraints' bias_columns)
//   per level:  rank = h.project(dim, threshold, projector_out or None)
//               (or, for the posture: rank = h.project_self_motion(dim, threshold, error, xdot, kp, kv, ke,
//               dt, a_out), whose reference is the self-motion law, Phi_dot from the last tick's Phi)
//               h.apply(a_ref (dim,), yields, last)
//   h.columns(out (n, 3))
//
// Arrays are C-contiguous float64 (yields: False, True, or a (dim,) bool array);
// anything else is refused with a TypeError naming the argument.

#include "_buffer.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <string_view>

namespace {

constexpr int kMaxActuated = 12;
constexpr int kMaxRows = 32;
constexpr int kMaxVelocities = 32;  // nv

template <int MaxRows, int MaxCols>
using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor, MaxRows, MaxCols>;
using control_core::Buffer;
using control_core::RowMap;
using control_core::RowMapMut;

struct HierarchyObject {
  PyObject_HEAD
  int n;             // actuated coordinates (the torque space)
  double rank_rtol;  // eigenvalues below this fraction of the largest are zero (control_core.linalg.RANK_RTOL)
  int rows, row;     // stacked task rows, and the first row of the current level
  bool has_null;     // false above the first level: N*_prec = I
  Mat<kMaxRows, kMaxActuated> j, j_phi;
  Mat<kMaxRows, 3> biases;
  Eigen::Matrix<double, kMaxRows, 1> sizes;
  Mat<kMaxActuated, kMaxActuated> phi, null;
  Mat<kMaxActuated, 3> cols;
  // The current level, between project() and apply().
  int dim;
  Mat<kMaxActuated, kMaxActuated> j_prec;  // (dim, n)
  Mat<kMaxActuated, kMaxActuated> phi_jt;  // (n, dim)
  Mat<kMaxActuated, kMaxActuated> lam;     // (dim, dim)
  // The self-motion level's projector of the last tick and its rank (-1: none), for Phi_dot.
  Mat<kMaxActuated, kMaxActuated> prev_proj;
  int prev_rank;
};

int hierarchy_init(HierarchyObject* self, PyObject* args, PyObject* kwargs) {
  static const char* names[] = {"n_act", "rank_rtol", nullptr};
  int n;
  double rtol;
  if (!PyArg_ParseTupleAndKeywords(args, kwargs, "id", const_cast<char**>(names), &n, &rtol)) return -1;
  if (n < 1 || n > kMaxActuated) {
    PyErr_Format(PyExc_ValueError, "n_act %d: must be in [1, %d]", n, kMaxActuated);
    return -1;
  }
  if (!(rtol >= 0.0 && rtol < 1.0)) {
    PyErr_Format(PyExc_ValueError, "rank_rtol %s: must be in [0, 1)", control_core::number(rtol).c_str());
    return -1;
  }
  new (&self->j) decltype(self->j)();  // the Eigen members of a C-allocated object: constructed in place
  new (&self->j_phi) decltype(self->j_phi)();
  new (&self->biases) decltype(self->biases)();
  new (&self->sizes) decltype(self->sizes)();
  new (&self->phi) decltype(self->phi)();
  new (&self->null) decltype(self->null)();
  new (&self->cols) decltype(self->cols)();
  new (&self->j_prec) decltype(self->j_prec)();
  new (&self->phi_jt) decltype(self->phi_jt)();
  new (&self->lam) decltype(self->lam)();
  new (&self->prev_proj) decltype(self->prev_proj)();
  self->prev_rank = -1;
  self->n = n;
  self->rank_rtol = rtol;
  self->rows = self->row = self->dim = 0;
  self->has_null = false;
  self->cols.setZero(n, 3);
  return 0;
}

// Stacks the levels' rows: J* = J G, their rates J v and the three columns' biases J* c - Jdot v.
PyObject* hierarchy_start(HierarchyObject* self, PyObject* args) {
  PyObject *jacs_obj, *drifts_obj, *g_obj, *v_obj, *phi_obj, *c_obj, *xdot_obj;
  if (!PyArg_ParseTuple(args, "OOOOOOO", &jacs_obj, &drifts_obj, &g_obj, &v_obj, &phi_obj, &c_obj, &xdot_obj)) {
    return nullptr;
  }
  const int n = self->n;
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
  Eigen::Map<Eigen::VectorXd>(xb.data(), rows).noalias() = stacked.topRows(rows) * v;
  self->rows = static_cast<int>(rows);
  self->j.noalias() = stacked.topRows(rows) * RowMap(gb.data(), nv, n);
  self->phi = RowMap(pb.data(), n, n);
  self->biases.noalias() = self->j * RowMap(cb.data(), n, 3);
  self->biases.colwise() -= drift.head(rows);
  self->j_phi.noalias() = self->j * self->phi;
  // trace(J*_k phi* J*_k^T) per row: the size of each level before projection (tells round-off from room).
  self->sizes.head(rows) = self->j_phi.cwiseProduct(self->j).rowwise().sum();
  self->cols.setZero(n, 3);
  self->row = 0;
  self->dim = 0;
  self->has_null = false;
  Py_RETURN_NONE;
}

bool check_level(HierarchyObject* self, int dim) {
  if (dim < 1 || dim > self->n || self->row + dim > self->rows) {
    PyErr_Format(PyExc_ValueError, "level of %d rows at row %d: the stacked rows are %d (at most %d per level)", dim,
                 self->row, self->rows, self->n);
    return false;
  }
  return true;
}

// Damped pseudo-inverse of the level's metric (control_core.linalg.psd_pinv's rule) and its rank; the
// orthogonal projector onto the kept range into proj unless null (NaN throughout for a non-finite metric).
int project_level(HierarchyObject* self, int dim, double threshold, Mat<kMaxActuated, kMaxActuated>* proj) {
  self->dim = dim;
  if (self->has_null) {
    self->j_prec.noalias() = self->j.middleRows(self->row, dim) * self->null;
  } else {
    self->j_prec = self->j.middleRows(self->row, dim);
  }
  self->phi_jt.noalias() = self->phi * self->j_prec.transpose();
  Mat<kMaxActuated, kMaxActuated> metric;
  metric.noalias() = self->j_prec * self->phi_jt;
  const double scale = self->sizes.segment(self->row, dim).sum();

  Eigen::SelfAdjointEigenSolver<Mat<kMaxActuated, kMaxActuated>> eig(metric);  // reads the lower triangle
  if (eig.info() != Eigen::Success) {  // a non-finite metric: NaN out, the controller's guard holds
    self->lam.setConstant(dim, dim, std::numeric_limits<double>::quiet_NaN());
    if (proj != nullptr) proj->setConstant(dim, dim, std::numeric_limits<double>::quiet_NaN());
    return 0;
  }
  const auto& values = eig.eigenvalues();  // ascending
  const auto& vecs = eig.eigenvectors();
  const double s_max = std::max(values(dim - 1), 1e-300);
  const double cut = self->rank_rtol * std::max(s_max, scale);
  // s / (s^2 + lam^2) with lam^2 = (t s_max)^2 - s^2 below t s_max: s / max(s^2, (t s_max)^2).
  const double floor = std::max((threshold * s_max) * (threshold * s_max), 1e-300);
  Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxActuated, 1> s_inv(dim);
  int rank = 0;
  for (int i = 0; i < dim; ++i) {
    const double x = values(i);
    s_inv(i) = x > cut ? x / std::max(x * x, floor) : 0.0;
    rank += x > cut;
  }
  self->lam.noalias() = vecs * s_inv.asDiagonal() * vecs.transpose();
  if (proj != nullptr) {  // kept directions are the last `rank` (ascending order)
    proj->noalias() = vecs.rightCols(rank) * vecs.rightCols(rank).transpose();
  }
  return rank;
}

PyObject* hierarchy_project(HierarchyObject* self, PyObject* args) {
  int dim;
  double threshold;
  PyObject* proj_obj;
  if (!PyArg_ParseTuple(args, "idO", &dim, &threshold, &proj_obj)) return nullptr;
  if (!check_level(self, dim)) return nullptr;
  Buffer out;
  const bool want_proj = proj_obj != Py_None;
  if (want_proj && !out.get(proj_obj, "projector_out", dim, dim, true)) return nullptr;
  Mat<kMaxActuated, kMaxActuated> proj;
  const int rank = project_level(self, dim, threshold, want_proj ? &proj : nullptr);
  if (want_proj) RowMapMut(out.data(), dim, dim) = proj;
  return PyLong_FromLong(rank);
}

// The posture's self-motion law (control_core.posture states it and its Lyapunov property):
// v = (ke Phi X - kp xdot + Phi_dot X) / kv with X = -kp e - kv xdot.
template <typename P, typename D>
void self_motion_law(const P& phi, const D& phi_dot, const double* error, const double* xdot, double kp, double kv,
                     double ke, double* out) {
  const int dim = static_cast<int>(phi.rows());
  using Vec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxActuated, 1>;
  const Eigen::Map<const Eigen::VectorXd> e(error, dim), rate(xdot, dim);
  const Vec x = -kp * e - kv * rate;
  Eigen::Map<Eigen::VectorXd>(out, dim) = (ke * (phi * x) - kp * rate + phi_dot * x) / kv;
}

// A level whose reference is the self-motion law: its projector Phi, Phi_dot by a backward difference
// over dt (across a rank change Phi jumps, and that jump is not a rate, so it is dropped), the law's v
// into a_out. The level stays open for apply(a_out, ...).
PyObject* hierarchy_project_self_motion(HierarchyObject* self, PyObject* args) {
  int dim;
  double threshold, kp, kv, ke, dt;
  PyObject *e_obj, *x_obj, *a_obj;
  if (!PyArg_ParseTuple(args, "idOOddddO", &dim, &threshold, &e_obj, &x_obj, &kp, &kv, &ke, &dt, &a_obj)) {
    return nullptr;
  }
  if (!check_level(self, dim)) return nullptr;
  if (!(kv > 0.0 && dt > 0.0)) {
    PyErr_Format(PyExc_ValueError, "kv %s, dt %s: both must be > 0", control_core::number(kv).c_str(),
                 control_core::number(dt).c_str());
    return nullptr;
  }
  Buffer error, xdot, out;
  if (!error.get(e_obj, "error", dim, 1, false) || !xdot.get(x_obj, "xdot", dim, 1, false) ||
      !out.get(a_obj, "a_out", dim, 1, true)) {
    return nullptr;
  }
  Mat<kMaxActuated, kMaxActuated> proj, proj_dot;
  const int rank = project_level(self, dim, threshold, &proj);
  if (self->prev_rank == rank && self->prev_proj.rows() == dim) {
    proj_dot.noalias() = (proj - self->prev_proj) / dt;
  } else {
    proj_dot.setZero(dim, dim);
  }
  self->prev_proj = proj;
  self->prev_rank = rank;
  self_motion_law(proj, proj_dot, error.data(), xdot.data(), kp, kv, ke, out.data());
  return PyLong_FromLong(rank);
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
  if (dim < 1 || dim > kMaxActuated || phi.cols() != dim) {
    PyErr_Format(PyExc_ValueError, "phi: (%zd, %zd), a square matrix of at most %d rows", dim, phi.cols(),
                 kMaxActuated);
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

// The level's torque on the three columns, and the null space for the levels below it.
PyObject* hierarchy_apply(HierarchyObject* self, PyObject* args) {
  PyObject *a_obj, *yields_obj;
  int last;
  if (!PyArg_ParseTuple(args, "OOp", &a_obj, &yields_obj, &last)) return nullptr;
  const int dim = self->dim;
  if (dim == 0) {
    PyErr_SetString(PyExc_RuntimeError, "apply() before project(): no level is open");
    return nullptr;
  }
  Buffer a;
  if (!a.get(a_obj, "a_ref", dim, 1, false)) return nullptr;
  // Which rows yield: their columns 0 and 1 take column 2's value (the hold without the external force).
  bool all_yield = false;
  const bool* row_yields = nullptr;
  Py_buffer ybuf;
  ybuf.obj = nullptr;
  if (yields_obj == Py_True) {
    all_yield = true;
  } else if (yields_obj != Py_False) {
    if (PyObject_GetBuffer(yields_obj, &ybuf, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0 || ybuf.itemsize != 1 ||
        ybuf.format == nullptr || std::string_view(ybuf.format) != "?" || ybuf.len != dim) {
      if (ybuf.obj != nullptr) PyBuffer_Release(&ybuf);
      PyErr_Clear();
      PyErr_Format(PyExc_TypeError, "yields: False, True or a (%d,) bool array", dim);
      return nullptr;
    }
    row_yields = static_cast<const bool*>(ybuf.buf);
  }
  Mat<kMaxActuated, 3> rhs;
  rhs.noalias() = -self->j_phi.middleRows(self->row, dim) * self->cols;  // minus what the higher levels do
  rhs += self->biases.middleRows(self->row, dim);
  for (int i = 0; i < dim; ++i) {
    if (all_yield || (row_yields != nullptr && row_yields[i])) rhs(i, 0) = rhs(i, 1) = rhs(i, 2);
    rhs(i, 0) += a.data()[i];
  }
  if (ybuf.obj != nullptr) PyBuffer_Release(&ybuf);
  Mat<kMaxActuated, 3> force;
  force.noalias() = self->lam * rhs;
  self->cols.noalias() += self->j_prec.transpose() * force;  // J*_{k|prec}^T Lambda*_{k|prec} rhs
  if (!last) {  // N*_prec -= Jbar* J*_{k|prec}, Jbar* = phi* J^T Lambda*
    Mat<kMaxActuated, kMaxActuated> jbar;
    jbar.noalias() = self->phi_jt * self->lam;
    if (!self->has_null) self->null.setIdentity(self->n, self->n);
    self->null.noalias() -= jbar * self->j_prec;
    self->has_null = true;
  }
  self->row += dim;
  self->dim = 0;
  Py_RETURN_NONE;
}

PyObject* hierarchy_columns(HierarchyObject* self, PyObject* args) {
  PyObject* out_obj;
  if (!PyArg_ParseTuple(args, "O", &out_obj)) return nullptr;
  Buffer out;
  if (!out.get(out_obj, "out", self->n, 3, true)) return nullptr;
  RowMapMut(out.data(), self->n, 3) = self->cols;
  Py_RETURN_NONE;
}

PyMethodDef hierarchy_methods[] = {
    {"start", reinterpret_cast<PyCFunction>(hierarchy_start), METH_VARARGS,
     "start(jacobians, drifts, unbar (nv, n), v (nv,), phi (n, n), bias_columns (n, 3), xdot_out (rows,)): "
     "a new tick's stacked levels"},
    {"project", reinterpret_cast<PyCFunction>(hierarchy_project), METH_VARARGS,
     "project(dim, threshold, projector_out (dim, dim) or None) -> rank of the next level"},
    {"project_self_motion", reinterpret_cast<PyCFunction>(hierarchy_project_self_motion), METH_VARARGS,
     "project_self_motion(dim, threshold, error, xdot, kp, kv, ke, dt, a_out (dim,)) -> rank: the posture "
     "level with the self-motion law as its reference"},
    {"forget", reinterpret_cast<PyCFunction>(hierarchy_forget), METH_NOARGS,
     "forget(): no last projector (the next self-motion level starts with Phi_dot = 0)"},
    {"apply", reinterpret_cast<PyCFunction>(hierarchy_apply), METH_VARARGS,
     "apply(a_ref (dim,), yields, last): the level's torque; its null space unless last"},
    {"columns", reinterpret_cast<PyCFunction>(hierarchy_columns), METH_VARARGS,
     "columns(out (n, 3)): the three torque columns so far"},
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
  HierarchyType.tp_name = "control_core._hierarchy.Hierarchy";
  HierarchyType.tp_basicsize = sizeof(HierarchyObject);
  HierarchyType.tp_flags = Py_TPFLAGS_DEFAULT;
  HierarchyType.tp_doc = "Hierarchy(n_act, rank_rtol): the prioritized level loop (control_core.controller)";
  HierarchyType.tp_new = PyType_GenericNew;
  HierarchyType.tp_init = reinterpret_cast<initproc>(hierarchy_init);
  HierarchyType.tp_methods = hierarchy_methods;
  return control_core::module_with_type(&module_def, &HierarchyType, "Hierarchy");
}
