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
//   residual_force(...): the operator's force from the reduced dynamics' residual (control_core.hand_force)
//
// free: 1.0 where the actuated coordinate moves, 0.0 where it is braked (its row and column of phi*
// are zero). A reduced mass that is not positive definite (or not finite) gives NaN in phi*, which the
// controller's guard turns into holding the last torque.

#include "_buffer.hpp"

#include <Eigen/Dense>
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
  if (self->impl != nullptr) {
    PyErr_SetString(PyExc_RuntimeError, "Reduction is initialised once");
    return -1;
  }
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

// F (3,) from r = M_r (qdot - qdot_before) / dt + G^T (b + g) - tau through the dynamically consistent
// inverse of a point's J* (3, n): F = (J* phi* J*^T)^-1 J* phi* r (control_core.hand_force). False, with
// out left as it was, when the point's metric is singular or anything is not finite.
PyObject* residual_force(PyObject*, PyObject* args) {
  PyObject *m_obj, *b_obj, *j_obj, *p_obj, *q_obj, *qb_obj, *t_obj, *o_obj;
  double dt;
  if (!PyArg_ParseTuple(args, "OOOOOOdOO", &m_obj, &b_obj, &j_obj, &p_obj, &q_obj, &qb_obj, &dt, &t_obj, &o_obj)) {
    return nullptr;
  }
  Buffer mass, bias, jac, phi, qdot, before, tau, out;
  if (!bias.get(b_obj, "bias", -1, 1, false)) return nullptr;
  const Py_ssize_t n = bias.rows();
  if (n < 1 || n > kMaxN) {
    PyErr_Format(PyExc_ValueError, "bias: %zd entries, must be in [1, %d]", n, kMaxN);
    return nullptr;
  }
  if (!mass.get(m_obj, "mass", n, n, false) || !jac.get(j_obj, "jacobian", 3, n, false) ||
      !phi.get(p_obj, "phi", n, n, false) || !qdot.get(q_obj, "qdot", n, 1, false) ||
      !before.get(qb_obj, "qdot_before", n, 1, false) || !tau.get(t_obj, "tau", n, 1, false) ||
      !out.get(o_obj, "out", 3, 1, true)) {
    return nullptr;
  }
  if (!(dt > 0.0)) {
    PyErr_Format(PyExc_ValueError, "dt %s: must be > 0 s", control_core::number(dt).c_str());
    return nullptr;
  }
  using Vec = Eigen::Map<const Eigen::VectorXd>;
  Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxN, 1> residual(n);
  residual.noalias() = RowMap(mass.data(), n, n) * ((Vec(qdot.data(), n) - Vec(before.data(), n)) / dt);
  residual += Vec(bias.data(), n) - Vec(tau.data(), n);
  const RowMap j(jac.data(), 3, n);
  Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor, 3, kMaxN> j_phi(3, n);
  j_phi.noalias() = j * RowMap(phi.data(), n, n);
  const Eigen::Matrix3d metric = j_phi * j.transpose();
  const Eigen::LLT<Eigen::Matrix3d> llt(metric);
  const Eigen::Vector3d force = llt.solve(j_phi * residual);
  if (llt.info() != Eigen::Success || !force.allFinite()) Py_RETURN_FALSE;
  Eigen::Map<Eigen::Vector3d>(out.data()) = force;
  Py_RETURN_TRUE;
}

PyMethodDef reduction_methods[] = {
    {"update", reinterpret_cast<PyCFunction>(reduction_update), METH_VARARGS,
     "update(mass (nv, nv), bias (nv,), unbar (nv, n), free (n,)): M_r, phi*, G^T (b + g), w"},
    {"set_external", reinterpret_cast<PyCFunction>(reduction_set_external), METH_VARARGS,
     "set_external(force (nv,)): its acceleration phi* G^T f and the bias columns"},
    {"normal_forces", reinterpret_cast<PyCFunction>(reduction_normal_forces), METH_VARARGS,
     "normal_forces(normal_rows (3, nv), normal_act (3, n), torques (n, k), out (3, k)): wheel loads, N"},
    {nullptr, nullptr, 0, nullptr}};

PyTypeObject ReductionType = {PyVarObject_HEAD_INIT(nullptr, 0)};

PyMethodDef module_methods[] = {
    {"residual_force", residual_force, METH_VARARGS,
     "residual_force(mass, bias, jacobian (3, n), phi, qdot, qdot_before, dt, tau, out (3,)) -> bool"},
    {nullptr, nullptr, 0, nullptr}};

PyModuleDef module_def = {PyModuleDef_HEAD_INIT, "_constraints",
                          "The constrained actuated dynamics of one tick, compiled.", -1, module_methods};

}  // namespace

PyMODINIT_FUNC PyInit__constraints() {
  ReductionType.tp_name = "control_core._constraints.Reduction";
  ReductionType.tp_basicsize = sizeof(ReductionObject);
  ReductionType.tp_flags = Py_TPFLAGS_DEFAULT;
  ReductionType.tp_doc = "Reduction(nv, n): the constrained actuated dynamics (control_core.constraints)";
  ReductionType.tp_new = PyType_GenericNew;
  ReductionType.tp_init = reinterpret_cast<initproc>(reduction_init);
  ReductionType.tp_dealloc = reinterpret_cast<destructor>(control_core::dealloc<ReductionObject>);
  ReductionType.tp_methods = reduction_methods;
  ReductionType.tp_getset = control_core::block_getset<ReductionObject>;
  ReductionType.tp_as_buffer = &control_core::block_buffer<ReductionObject>;
  return control_core::module_with_type(&module_def, &ReductionType, "Reduction");
}
