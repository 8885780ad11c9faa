// The constrained actuated dynamics of one tick (control_core.constraints), compiled (Eigen).
//
// Why compiled: the reduction is a handful of products of matrices of at most 19 x 19 and one 12 x 12
// Cholesky inverse; through numpy each is a call of a few microseconds, about a tenth of the tick
// (benchmarks/control_step.py). The algebra is control_core.constraints' docstring; the tests check it
// against the paper's projections (tests/test_controller_exact.py).
//
//   r = Reduction(nv, n)
//   r.views: {name: read-only numpy view} of the outputs, in one block of doubles the object owns
//   r.update(mass (nv, nv), bias (nv,), unbar (nv, n), free (n,)): M_r, phi*, G^T (b + g), w
//   r.set_external(force (nv,)): a known external generalized force this tick
//   r.normal_forces(normal_rows (3, nv), normal_act (3, n), torques (n, k), out (3, k)): the wheel normal
//     forces the model predicts under k torque vectors
//   h = HandResidual(n, dt, weight, max_force): the operator's force at the hand from the reduced dynamics'
//     residual (control_core.hand_force), kept across ticks
//   h.update(reduction, jacobian (3, nv), qdot (n,), tau (n,), out (3,)); h.reset()
//
// The Python interface is pybind11's (control_core/_binding.hpp): inputs arrive as Eigen references, a
// wrong shape is a control_core.errors.ShapeError and a value out of range a ConfigError, both naming the
// argument. control_core.reference.Reduction and HandResidual are the same in numpy (DREAMER_KERNELS=numpy).
// n (the actuated coordinates) is a run-time size up to 16: every product here is of dynamic size
// already, on fixed-capacity temporaries.
//
// free: 1.0 where the actuated coordinate moves, 0.0 where it is braked (its row and column of phi*
// are zero). A reduced mass that is not positive definite (or not finite) gives NaN in phi*, which the
// controller's guard turns into holding the last torque.

#include "_binding.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

namespace {

namespace py = pybind11;
using control_core::In;
using control_core::Matrix;
using control_core::Vector;
using control_core::Index;
using control_core::raise;
using control_core::RowMap;
using control_core::RowMapMut;
using control_core::shaped;
using control_core::VecIn;
using control_core::RowMatrix;
using control_core::check_actuated;
using control_core::kMaxN;
using Small = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxN, kMaxN>;
using SmallVector = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxN, 1>;

class Reduction {
 public:
  Reduction(int nv, int n) : nv(nv), n(n) {
    check_actuated("n", n);
    if (nv < n) raise("ConfigError", "nv", nv, "at least n (" + std::to_string(n) + ")");
    mass_unbar = block.add("mass_unbar", nv, n);  // A G
    reduced_mass = block.add("reduced_mass", n, n);  // M_r = G^T A G
    phi = block.add("phi", n, n);  // M_r^-1 on the free block
    reduced_bias = block.add("reduced_bias", n, 1);  // G^T (b + g)
    bias_acceleration = block.add("bias_acceleration", n, 1);  // w = phi* G^T (b + g)
    external_acceleration = block.add("external_acceleration", n, 1);  // phi* G^T f
    bias_columns = block.add("bias_columns", n, 3);  // w - phi* G^T f twice, then w
    bias = external = Eigen::VectorXd::Zero(nv);
    unbar = RowMatrix::Zero(nv, n);
  }

  void update(const Matrix& mass_arg, const Vector& bias_arg, const Matrix& unbar_arg, const Vector& free_arg) {
    const In& mass_in = shaped(*mass_arg, "mass", nv, nv);
    bias = shaped(*bias_arg, "bias", nv, 1);
    unbar = shaped(*unbar_arg, "unbar", nv, n);
    const VecIn& free = shaped(*free_arg, "free", n, 1);
    auto mass_unbar_out = view(mass_unbar, nv, n);
    auto reduced = view(reduced_mass, n, n);
    auto phi_out = view(phi, n, n);
    mass_unbar_out.noalias() = mass_in * unbar;
    reduced.noalias() = unbar.transpose() * mass_unbar_out;
    // The free block of M_r: SPD there (the braked coordinates' rows and columns are zero).
    int moving[kMaxN];
    int k = 0;
    for (int i = 0; i < n; ++i) {
      if (free[i] != 0.0) moving[k++] = i;
    }
    Small free_block(k, k);
    for (int i = 0; i < k; ++i) {
      for (int j = 0; j < k; ++j) free_block(i, j) = reduced(moving[i], moving[j]);
    }
    Eigen::LLT<Small> llt(free_block);
    phi_out.setZero();
    if (llt.info() != Eigen::Success || !free_block.allFinite()) {
      phi_out.setConstant(std::numeric_limits<double>::quiet_NaN());
    } else {
      const Small inverse = llt.solve(Small::Identity(k, k));
      for (int i = 0; i < k; ++i) {
        for (int j = 0; j < k; ++j) phi_out(moving[i], moving[j]) = 0.5 * (inverse(i, j) + inverse(j, i));
      }
    }
    auto reduced_bias_out = view(reduced_bias, n, 1);
    auto bias_acceleration_out = view(bias_acceleration, n, 1);
    reduced_bias_out.noalias() = unbar.transpose() * bias;
    bias_acceleration_out.noalias() = phi_out * reduced_bias_out;
    view(external_acceleration, n, 1).setZero();
    view(bias_columns, n, 3) = bias_acceleration_out.replicate(1, 3);
    has_external = false;
  }

  void set_external(const Vector& force) {
    external = shaped(*force, "force", nv, 1);
    has_external = true;
    auto external_acceleration_out = view(external_acceleration, n, 1);
    SmallVector reduced_external(n);  // G^T f, on the stack like every temporary here
    reduced_external.noalias() = unbar.transpose() * external;
    external_acceleration_out.noalias() = view(phi, n, n) * reduced_external;
    auto columns = view(bias_columns, n, 3);
    columns.col(0) = view(bias_acceleration, n, 1) - external_acceleration_out;
    columns.col(1) = columns.col(0);
  }

  // f = base - k tau with base = R (b + g) - R A G (w - phi* G^T f) - R f and k = R_act - R A G phi*,
  // R the normal rows of (J_c J_c^T)^-1 J_c: control_core.constraints.ConstrainedDynamics.normal_forces.
  void normal_forces(const Matrix& normal_rows, const Matrix& normal_act_arg, const Matrix& torques_arg,
                     const py::handle& out_obj) {
    const In& r = shaped(*normal_rows, "normal_rows", 3, nv);
    const In& normal_act = shaped(*normal_act_arg, "normal_act", 3, n);
    const In& torques = shaped(*torques_arg, "torques", n, -1);
    auto forces = control_core::output(out_obj, "out", 3, torques.cols());
    Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor, 3, kMaxN> lag(3, n);
    lag.noalias() = r * view(mass_unbar, nv, n);
    Eigen::Vector3d base = r * bias;
    base.noalias() -= lag * view(bias_columns, n, 3).col(0);
    if (has_external) base.noalias() -= r * external;
    Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor, 3, kMaxN> gain(3, n);
    gain = normal_act;
    gain.noalias() -= lag * view(phi, n, n);
    forces.noalias() = -gain * torques;
    forces.colwise() += base;
  }

  RowMapMut view(Index offset, Index rows, Index cols) { return block.view(offset, rows, cols); }
  RowMap view(Index offset, Index rows, Index cols) const { return block.view(offset, rows, cols); }

  const int nv, n;
  control_core::Block block;
  Index mass_unbar, reduced_mass, phi, reduced_bias, bias_acceleration, external_acceleration, bias_columns;
  Eigen::VectorXd bias, external;  // b + g and the external force of this tick (nv,)
  bool has_external = false;
  RowMatrix unbar;  // G (nv, n) of this tick
};

// The operator's force at the hand (control_core.hand_force). Each update reads the residual of the
// period that just ended, r = M_r (qdot - qdot_before) / dt + G^T (b + g) - tau, with the terms of the tick
// that began it (M_r, G^T (b + g), the hand's J* = J G), as a force at the point through this tick's phi*:
// F = (J* phi* J*^T)^-1 J* phi* r; low-passes it (weight a tick) and clips it at +-max_force per axis, then
// keeps this tick's terms for the next. A singular hand metric or anything not finite keeps the last
// estimate. Compiled whole: through numpy, its copies, product and filter cost about 6 % of the control step.
using PointRows = Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor, 3, kMaxN>;

class HandResidual {
 public:
  HandResidual(int n, double dt, double weight, double max_force)
      : n(n), dt(dt), weight(weight), max_force(max_force) {
    check_actuated("n", n);
    if (!(dt > 0.0 && std::isfinite(dt))) raise("ConfigError", "dt", dt, "a finite period > 0 s");
    if (!(weight > 0.0 && weight <= 1.0)) raise("ConfigError", "weight", weight, "a number in (0, 1]");
    if (!(max_force > 0.0 && std::isfinite(max_force))) {
      raise("ConfigError", "max_force", max_force, "a finite force > 0 N");
    }
    mass = Small::Zero(n, n);
    bias = qdot_before = SmallVector::Zero(n);
    jstar = PointRows::Zero(3, n);
  }

  void update(const Reduction& w, const Matrix& jacobian_arg, const Vector& qdot_arg, const Vector& tau_arg,
              const py::handle& out_obj) {
    if (w.n != n) raise("ConfigError", "reduction n", w.n, "this observer's n (" + std::to_string(n) + ")");
    const In& jacobian = shaped(*jacobian_arg, "jacobian", 3, w.nv);
    const VecIn& qdot = shaped(*qdot_arg, "qdot", n, 1);
    const VecIn& tau = shaped(*tau_arg, "tau", n, 1);
    auto out = control_core::output(out_obj, "out", 3, 1);
    if (has_previous) {
      SmallVector rate_change(n);
      rate_change = (qdot - qdot_before) / dt;
      SmallVector residual(n);
      residual.noalias() = mass * rate_change;
      residual += bias - tau;
      PointRows j_phi(3, n);
      j_phi.noalias() = jstar * w.view(w.phi, n, n);
      const Eigen::Matrix3d metric = j_phi * jstar.transpose();
      const Eigen::LLT<Eigen::Matrix3d> llt(metric);
      const Eigen::Vector3d raw = llt.solve(j_phi * residual);
      if (llt.info() == Eigen::Success && raw.allFinite()) {
        for (int i = 0; i < 3; ++i) {
          const double f = force[i] + weight * (raw[i] - force[i]);
          force[i] = std::min(std::max(f, -max_force), max_force);
        }
      }
    }
    jstar.noalias() = jacobian * w.unbar;
    mass = w.view(w.reduced_mass, n, n);
    bias = w.view(w.reduced_bias, n, 1);
    qdot_before = qdot;
    has_previous = true;
    Eigen::Map<Eigen::Vector3d>(out.data()) = force;
  }

  void reset() {
    force.setZero();
    has_previous = false;
  }

 private:
  const int n;
  const double dt, weight, max_force;
  bool has_previous = false;
  Small mass;  // M_r of the last update
  SmallVector bias, qdot_before;  // G^T (b + g) and qdot_act of the last update
  PointRows jstar;  // the hand's J* of the last update
  Eigen::Vector3d force = Eigen::Vector3d::Zero();
};

}  // namespace

PYBIND11_MODULE(_constraints, m) {
  m.doc() = "The constrained actuated dynamics of one tick, compiled.";
  py::class_<Reduction> reduction(m, "Reduction",
                                  "Reduction(nv, n): the constrained actuated dynamics (control_core.constraints)");
  reduction.def(py::init<int, int>(), py::arg("nv"), py::arg("n"))
      .def("update", &Reduction::update, py::arg("mass"), py::arg("bias"), py::arg("unbar"), py::arg("free"),
           "update(mass (nv, nv), bias (nv,), unbar (nv, n), free (n,)): M_r, phi*, G^T (b + g), w")
      .def("set_external", &Reduction::set_external, py::arg("force"),
           "set_external(force (nv,)): its acceleration phi* G^T f and the bias columns")
      .def("normal_forces", &Reduction::normal_forces, py::arg("normal_rows"), py::arg("normal_act"),
           py::arg("torques"), py::arg("out"),
           "normal_forces(normal_rows (3, nv), normal_act (3, n), torques (n, k), out (3, k)): wheel loads, N");
  control_core::bind_views<Reduction>(reduction);
  py::class_<HandResidual>(
      m, "HandResidual",
      "HandResidual(n, dt, weight, max_force): the operator's force at the hand (control_core.hand_force)")
      .def(py::init<int, double, double, double>(), py::arg("n"), py::arg("dt"), py::arg("weight"),
           py::arg("max_force"))
      .def("update", &HandResidual::update, py::arg("reduction"), py::arg("jacobian"), py::arg("qdot"),
           py::arg("tau"), py::arg("out"),
           "update(reduction, jacobian (3, nv), qdot (n,), tau (n,), out (3,)): the estimate after the period "
           "that ended now (qdot the actuated velocities now, tau what the drives applied over it), into out")
      .def("reset", &HandResidual::reset, "forget the estimate and the last period");
}
