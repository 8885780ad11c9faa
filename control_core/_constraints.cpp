// The constrained actuated dynamics of one tick (control_core.constraints), compiled (Eigen).
//
// Why compiled: the reduction is a handful of products of matrices of at most 19 x 19 and one 12 x 12
// Cholesky inverse; through numpy each is a call of a few microseconds, about a tenth of the tick
// (benchmarks/control_step.py). The algebra is control_core.constraints' docstring; the tests check it
// against the paper's projections (tests/test_controller_exact.py).
//
//   r = Reduction(nv, n)
//   r.layout: {name: (offset, rows, cols)} into the block of doubles the object exports read-only
//   r.update(mass (nv, nv), bias (nv,), unbar (nv, n), free (n,)): M_r, phi*, G^T (b + g), w
//   r.set_external(force (nv,)): a known external generalized force this tick
//   r.normal_forces(normal_rows (3, nv), normal_act (3, n), torques (n, k), out (3, k)): the wheel normal
//     forces the model predicts under k torque vectors
//   h = HandResidual(n, dt, weight, max_force): the operator's force at the hand from the reduced dynamics'
//     residual (control_core.hand_force), kept across ticks
//   h.update(reduction, jacobian (3, nv), qdot (n,), tau (n,), out (3,)); h.reset()
//
// free: 1.0 where the actuated coordinate moves, 0.0 where it is braked (its row and column of phi*
// are zero). A reduced mass that is not positive definite (or not finite) gives NaN in phi*, which the
// controller's guard turns into holding the last torque.

#include "_buffer.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <string>

namespace {

using control_core::Buffer;
using control_core::RowMap;
using control_core::RowMapMut;
using Matrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
constexpr int kMaxN = 16;  // the actuated coordinates: fixed-capacity temporaries, no allocation a tick
using Small = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxN, kMaxN>;

struct Impl {
  int nv, n;
  control_core::Block block;
  Py_ssize_t mass_unbar, reduced_mass, phi, reduced_bias, bias_acceleration, external_acceleration, bias_columns;
  Eigen::VectorXd bias, external;  // b + g and the external force of this tick (nv,)
  bool has_external = false;
  Matrix unbar;                    // G (nv, n) of this tick

  Py_ssize_t add(const std::string& name, Py_ssize_t rows, Py_ssize_t cols) { return block.add(name, rows, cols); }
  RowMapMut view(Py_ssize_t offset, Py_ssize_t rows, Py_ssize_t cols) { return block.view(offset, rows, cols); }
};

struct ReductionObject {
  PyObject_HEAD
  Impl* impl;
};

int reduction_init(ReductionObject* self, PyObject* args, PyObject* kwargs) {
  static const char* names[] = {"nv", "n", nullptr};
  int nv, n;
  if (!PyArg_ParseTupleAndKeywords(args, kwargs, "ii", const_cast<char**>(names), &nv, &n)) return -1;
  if (nv < 1 || n < 1 || n > nv || n > kMaxN) {
    PyErr_Format(PyExc_ValueError, "nv %d, n %d: need 1 <= n <= nv and n <= %d", nv, n, kMaxN);
    return -1;
  }
  if (!control_core::first_init(self)) return -1;
  auto w = std::make_unique<Impl>();
  w->nv = nv;
  w->n = n;
  w->mass_unbar = w->add("mass_unbar", nv, n);  // A G
  w->reduced_mass = w->add("reduced_mass", n, n);  // M_r = G^T A G
  w->phi = w->add("phi", n, n);  // M_r^-1 on the free block
  w->reduced_bias = w->add("reduced_bias", n, 1);  // G^T (b + g)
  w->bias_acceleration = w->add("bias_acceleration", n, 1);  // w = phi* G^T (b + g)
  w->external_acceleration = w->add("external_acceleration", n, 1);  // phi* G^T f
  w->bias_columns = w->add("bias_columns", n, 3);  // w - phi* G^T f twice, then w
  w->bias = w->external = Eigen::VectorXd::Zero(nv);
  w->unbar = Matrix::Zero(nv, n);
  self->impl = w.release();
  return 0;
}

PyObject* reduction_update(ReductionObject* self, PyObject* args) {
  PyObject *m_obj, *b_obj, *g_obj, *f_obj;
  if (!PyArg_ParseTuple(args, "OOOO", &m_obj, &b_obj, &g_obj, &f_obj)) return nullptr;
  Impl* w = control_core::impl_of(self);
  if (w == nullptr) return nullptr;
  const int nv = w->nv, n = w->n;
  Buffer mass, bias, unbar, free;
  if (!mass.get(m_obj, "mass", nv, nv, false) || !bias.get(b_obj, "bias", nv, 1, false) ||
      !unbar.get(g_obj, "unbar", nv, n, false) || !free.get(f_obj, "free", n, 1, false)) {
    return nullptr;
  }
  w->unbar = RowMap(unbar.data(), nv, n);
  w->bias = Eigen::Map<const Eigen::VectorXd>(bias.data(), nv);
  auto mass_unbar = w->view(w->mass_unbar, nv, n);
  auto reduced = w->view(w->reduced_mass, n, n);
  auto phi = w->view(w->phi, n, n);
  mass_unbar.noalias() = RowMap(mass.data(), nv, nv) * w->unbar;
  reduced.noalias() = w->unbar.transpose() * mass_unbar;
  // The free block of M_r: SPD there (the braked coordinates' rows and columns are zero).
  int moving[kMaxN];
  int k = 0;
  for (int i = 0; i < n; ++i) {
    if (free.data()[i] != 0.0) moving[k++] = i;
  }
  Small block(k, k);
  for (int i = 0; i < k; ++i) {
    for (int j = 0; j < k; ++j) block(i, j) = reduced(moving[i], moving[j]);
  }
  Eigen::LLT<Small> llt(block);
  phi.setZero();
  if (llt.info() != Eigen::Success || !block.allFinite()) {
    phi.setConstant(std::numeric_limits<double>::quiet_NaN());
  } else {
    const Small inverse = llt.solve(Small::Identity(k, k));
    for (int i = 0; i < k; ++i) {
      for (int j = 0; j < k; ++j) phi(moving[i], moving[j]) = 0.5 * (inverse(i, j) + inverse(j, i));
    }
  }
  auto reduced_bias = w->view(w->reduced_bias, n, 1);
  auto bias_acceleration = w->view(w->bias_acceleration, n, 1);
  reduced_bias.noalias() = w->unbar.transpose() * w->bias;
  bias_acceleration.noalias() = phi * reduced_bias;
  w->view(w->external_acceleration, n, 1).setZero();
  w->view(w->bias_columns, n, 3) = bias_acceleration.replicate(1, 3);
  w->has_external = false;
  Py_RETURN_NONE;
}

PyObject* reduction_set_external(ReductionObject* self, PyObject* args) {
  PyObject* f_obj;
  if (!PyArg_ParseTuple(args, "O", &f_obj)) return nullptr;
  Impl* w = control_core::impl_of(self);
  if (w == nullptr) return nullptr;
  const int nv = w->nv, n = w->n;
  Buffer force;
  if (!force.get(f_obj, "force", nv, 1, false)) return nullptr;
  w->external = Eigen::Map<const Eigen::VectorXd>(force.data(), nv);
  w->has_external = true;
  auto external_acceleration = w->view(w->external_acceleration, n, 1);
  external_acceleration.noalias() = w->view(w->phi, n, n) * (w->unbar.transpose() * w->external);
  auto columns = w->view(w->bias_columns, n, 3);
  columns.leftCols(2) = (w->view(w->bias_acceleration, n, 1) - external_acceleration).replicate(1, 2);
  Py_RETURN_NONE;
}

// f = base - k tau with base = R (b + g) - R A G (w - phi* G^T f) - R f and k = R_act - R A G phi*,
// R the normal rows of (J_c J_c^T)^-1 J_c: control_core.constraints.ConstrainedDynamics.normal_forces.
PyObject* reduction_normal_forces(ReductionObject* self, PyObject* args) {
  PyObject *r_obj, *a_obj, *t_obj, *o_obj;
  if (!PyArg_ParseTuple(args, "OOOO", &r_obj, &a_obj, &t_obj, &o_obj)) return nullptr;
  Impl* w = control_core::impl_of(self);
  if (w == nullptr) return nullptr;
  const int nv = w->nv, n = w->n;
  Buffer rows, act, tau, out;
  if (!rows.get(r_obj, "normal_rows", 3, nv, false) || !act.get(a_obj, "normal_act", 3, n, false) ||
      !tau.get(t_obj, "torques", n, -1, false) || !out.get(o_obj, "out", 3, tau.cols(), true)) {
    return nullptr;
  }
  const RowMap r(rows.data(), 3, nv);
  Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor, 3, kMaxN> lag(3, n);
  lag.noalias() = r * w->view(w->mass_unbar, nv, n);
  Eigen::Vector3d base = r * w->bias;
  base.noalias() -= lag * w->view(w->bias_columns, n, 3).col(0);
  if (w->has_external) base.noalias() -= r * w->external;
  Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor, 3, kMaxN> gain(3, n);
  gain = RowMap(act.data(), 3, n);
  gain.noalias() -= lag * w->view(w->phi, n, n);
  auto forces = RowMapMut(out.data(), 3, tau.cols());
  forces.noalias() = -gain * RowMap(tau.data(), n, tau.cols());
  forces.colwise() += base;
  Py_RETURN_NONE;
}

// The operator's force at the hand (control_core.hand_force). Each update reads the residual of the
// period that just ended, r = M_r (qdot - qdot_before) / dt + G^T (b + g) - tau, with the terms of the tick
// that began it (M_r, G^T (b + g), the hand's J* = J G), as a force at the point through this tick's phi*:
// F = (J* phi* J*^T)^-1 J* phi* r; low-passes it (weight a tick) and clips it at +-max_force per axis, then
// keeps this tick's terms for the next. A singular hand metric or anything not finite keeps the last
// estimate. Compiled whole: through numpy, its copies, product and filter cost about 6 % of the control step.
using SmallVector = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxN, 1>;
using PointRows = Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor, 3, kMaxN>;

struct HandImpl {
  int n;
  double dt, weight, max_force;
  bool has_previous = false;
  Small mass;  // M_r of the last update
  SmallVector bias, qdot;  // G^T (b + g) and qdot_act of the last update
  PointRows jstar;  // the hand's J* of the last update
  Eigen::Vector3d force = Eigen::Vector3d::Zero();
};

struct HandObject {
  PyObject_HEAD
  HandImpl* impl;
};

PyTypeObject ReductionType = {PyVarObject_HEAD_INIT(nullptr, 0)};
PyTypeObject HandType = {PyVarObject_HEAD_INIT(nullptr, 0)};

int hand_init(HandObject* self, PyObject* args, PyObject* kwargs) {
  static const char* names[] = {"n", "dt", "weight", "max_force", nullptr};
  int n;
  double dt, weight, max_force;
  if (!PyArg_ParseTupleAndKeywords(args, kwargs, "iddd", const_cast<char**>(names), &n, &dt, &weight, &max_force)) {
    return -1;
  }
  if (n < 1 || n > kMaxN) {
    PyErr_Format(PyExc_ValueError, "n %d: must be in [1, %d]", n, kMaxN);
    return -1;
  }
  const char* bad = !(dt > 0.0 && std::isfinite(dt))                     ? "dt"
                    : !(weight > 0.0 && weight <= 1.0)                     ? "weight"
                    : !(max_force > 0.0 && std::isfinite(max_force))       ? "max_force"
                                                                           : nullptr;
  if (bad != nullptr) {
    PyErr_Format(PyExc_ValueError, "dt %s, weight %s, max_force %s: %s is out of range (dt > 0 s, weight in (0, 1], "
                 "max_force > 0 N, all finite)", control_core::number(dt).c_str(), control_core::number(weight).c_str(),
                 control_core::number(max_force).c_str(), bad);
    return -1;
  }
  if (!control_core::first_init(self)) return -1;
  auto h = std::make_unique<HandImpl>();
  h->n = n;
  h->dt = dt;
  h->weight = weight;
  h->max_force = max_force;
  h->mass = Small::Zero(n, n);
  h->bias = h->qdot = SmallVector::Zero(n);
  h->jstar = PointRows::Zero(3, n);
  self->impl = h.release();
  return 0;
}

PyObject* hand_update(HandObject* self, PyObject* args) {
  PyObject *r_obj, *j_obj, *q_obj, *t_obj, *o_obj;
  if (!PyArg_ParseTuple(args, "O!OOOO", &ReductionType, &r_obj, &j_obj, &q_obj, &t_obj, &o_obj)) return nullptr;
  HandImpl* h = control_core::impl_of(self);
  Impl* w = h == nullptr ? nullptr : control_core::impl_of(reinterpret_cast<ReductionObject*>(r_obj));
  if (w == nullptr) return nullptr;
  const int n = h->n;
  if (w->n != n) {
    PyErr_Format(PyExc_ValueError, "reduction: %d actuated coordinates, this observer has %d", w->n, n);
    return nullptr;
  }
  Buffer jac, qdot, tau, out;
  if (!jac.get(j_obj, "jacobian", 3, w->nv, false) || !qdot.get(q_obj, "qdot", n, 1, false) ||
      !tau.get(t_obj, "tau", n, 1, false) || !out.get(o_obj, "out", 3, 1, true)) {
    return nullptr;
  }
  using Vec = Eigen::Map<const Eigen::VectorXd>;
  if (h->has_previous) {
    SmallVector residual(n);
    residual.noalias() = h->mass * ((Vec(qdot.data(), n) - h->qdot) / h->dt);
    residual += h->bias - Vec(tau.data(), n);
    PointRows j_phi(3, n);
    j_phi.noalias() = h->jstar * w->view(w->phi, n, n);
    const Eigen::Matrix3d metric = j_phi * h->jstar.transpose();
    const Eigen::LLT<Eigen::Matrix3d> llt(metric);
    const Eigen::Vector3d raw = llt.solve(j_phi * residual);
    if (llt.info() == Eigen::Success && raw.allFinite()) {
      for (int i = 0; i < 3; ++i) {
        const double f = h->force[i] + h->weight * (raw[i] - h->force[i]);
        h->force[i] = std::min(std::max(f, -h->max_force), h->max_force);
      }
    }
  }
  h->jstar.noalias() = RowMap(jac.data(), 3, w->nv) * w->unbar;
  h->mass = w->view(w->reduced_mass, n, n);
  h->bias = w->view(w->reduced_bias, n, 1);
  h->qdot = Vec(qdot.data(), n);
  h->has_previous = true;
  Eigen::Map<Eigen::Vector3d>(out.data()) = h->force;
  Py_RETURN_NONE;
}

PyObject* hand_reset(HandObject* self, PyObject*) {
  HandImpl* h = control_core::impl_of(self);
  if (h == nullptr) return nullptr;
  h->force.setZero();
  h->has_previous = false;
  Py_RETURN_NONE;
}

PyMethodDef hand_methods[] = {
    {"update", reinterpret_cast<PyCFunction>(hand_update), METH_VARARGS,
     "update(reduction, jacobian (3, nv), qdot (n,), tau (n,), out (3,)): the estimate after the period that "
     "ended now (qdot the actuated velocities now, tau what the drives applied over it), into out"},
    {"reset", reinterpret_cast<PyCFunction>(hand_reset), METH_NOARGS, "forget the estimate and the last period"},
    {nullptr, nullptr, 0, nullptr}};

PyMethodDef reduction_methods[] = {
    {"update", reinterpret_cast<PyCFunction>(reduction_update), METH_VARARGS,
     "update(mass (nv, nv), bias (nv,), unbar (nv, n), free (n,)): M_r, phi*, G^T (b + g), w"},
    {"set_external", reinterpret_cast<PyCFunction>(reduction_set_external), METH_VARARGS,
     "set_external(force (nv,)): its acceleration phi* G^T f and the bias columns"},
    {"normal_forces", reinterpret_cast<PyCFunction>(reduction_normal_forces), METH_VARARGS,
     "normal_forces(normal_rows (3, nv), normal_act (3, n), torques (n, k), out (3, k)): wheel loads, N"},
    {nullptr, nullptr, 0, nullptr}};

PyModuleDef module_def = {PyModuleDef_HEAD_INIT, "_constraints",
                          "The constrained actuated dynamics of one tick, compiled.", -1, nullptr};

}  // namespace

PyMODINIT_FUNC PyInit__constraints() {
  control_core::define_type(&ReductionType, "control_core._constraints.Reduction",
                            "Reduction(nv, n): the constrained actuated dynamics (control_core.constraints)",
                            reduction_init, reduction_methods);
  control_core::export_block<ReductionObject>(&ReductionType);
  control_core::define_type(
      &HandType, "control_core._constraints.HandResidual",
      "HandResidual(n, dt, weight, max_force): the operator's force at the hand (control_core.hand_force)", hand_init,
      hand_methods);
  PyObject* m = control_core::module_with_type(&module_def, &ReductionType, "Reduction");
  if (m != nullptr && control_core::add_type(m, &HandType, "HandResidual") < 0) Py_CLEAR(m);
  return m;
}
