// The prioritized level loop of control_core.controller, compiled (Eigen).
//
// Why compiled: each level is a dozen products of matrices of at most 12 x 12
// and one symmetric eigen-decomposition; through numpy every one of them is a
// call of a few microseconds, and the loop cost more than the rest of the tick
// (control_core.controller's docstring states the algebra; benchmarks/control_step.py
// measures it). Everything stays in fixed-capacity, stack-allocated Eigen
// matrices: no allocation in the arithmetic of the 1 kHz path.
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
//   ranks = h.solve(levels, a_ref (rows,), cols_out (n, 3), self_motion, projectors, level_cols_out)
//     levels: per level (dim, threshold, yields), in priority order, covering the stacked rows;
//     a_ref: the levels' references, stacked; self_motion: None, or (level, error (dim,), kp, kv, ke,
//     dt) for a level whose reference is the self-motion law (its Phi: control_core.linalg.psd_pinv's
//     projector with the last rank kept; Phi_dot from the last tick's Phi), written into that level's
//     rows of a_ref; projectors: None, or per level a (dim, dim) output for the projector it used (the
//     self-motion level's Phi; every other level's onto the directions it inverts exactly). cols_out:
//     the law's torque, the hold torque and the hold without the external force
//     (control_core.controller); level_cols_out: None, or (n, levels) for each level's share of the law's
//     torque beyond the hold (at most 8 levels; they sum to cols_out's first column minus its second:
//     the limits of control_core.limits scale them level by level); ranks: a tuple, one per level.
//
// One call for the whole loop: through one call per level and step, the calls' parsing cost more
// than their arithmetic.
// The Python interface is pybind11's (control_core/_binding.hpp): inputs arrive as Eigen references
// (copied once when not C-contiguous float64), outputs are writable C-contiguous float64 arrays (yields:
// False, True, or a (dim,) bool or float64 array of fractions in [0, 1]); a wrong shape is a
// control_core.errors.ShapeError and a value out of range a ConfigError, both naming the argument, raised
// before anything is computed.
// control_core.reference.Hierarchy is the same loop in numpy (DREAMER_KERNELS=numpy runs the
// controller on it).
//
// n_act is a run-time size, 1..16. For 12 (Dreamer's actuated joints) the torque space and each level's
// size are compile-time sizes (one instantiation per level size, 1..12); any other n_act runs one
// instantiation of dynamic sizes with fixed capacities (still no allocation). The fixed one is what the
// controller runs because it is faster: the dynamic one at n_act = 12 makes the control step 1-2 us
// slower (benchmarks/control_step.py, interleaved).

#include "_binding.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <utility>

namespace {

namespace py = pybind11;
using control_core::In;
using control_core::Matrix;
using control_core::VecIn;
using control_core::Vector;
using control_core::Index;
using control_core::raise;
using control_core::RowMapMut;
using control_core::shaped;

constexpr int kDreamerN = 12;  // Dreamer's actuated joints: the torque space of the fixed-size instantiation
using control_core::check_actuated;
using control_core::kMaxN;  // the largest torque space (and level) of the dynamic-size one
constexpr int kMaxRows = 32;
constexpr int kMaxVelocities = 32;  // nv
constexpr int kMaxLevelCols = 8;    // levels whose shares of the torque solve() gives apart (level_cols_out)

// A size's compile-time capacity: the size itself, or `max` for a dynamic one.
constexpr int cap(int size, int max) { return size == Eigen::Dynamic ? max : size; }

template <int MaxRows, int MaxCols>
using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor, MaxRows, MaxCols>;
// Eigen's default storage order for R x C, with capacity MaxR x MaxC.
template <int R, int C, int MaxR = R, int MaxC = C>
using Small = Eigen::Matrix<double, R, C, (R == 1 && C != 1) ? Eigen::RowMajor : Eigen::ColMajor, MaxR, MaxC>;

// The posture's self-motion law (control_core.posture states it and its Lyapunov property):
// v = (ke Phi X - kp xdot + Phi_dot X) / kv with X = -kp e - kv xdot.
template <typename P, typename D>
void self_motion_law(const P& phi, const D& phi_dot, const double* error, const double* xdot, double kp, double kv,
                     double ke, double* out) {
  const int dim = static_cast<int>(phi.rows());
  using Vec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxN, 1>;
  const Eigen::Map<const Eigen::VectorXd> e(error, dim), rate(xdot, dim);
  const Vec x = -kp * e - kv * rate;
  Eigen::Map<Eigen::VectorXd>(out, dim) = (ke * (phi * x) - kp * rate + phi_dot * x) / kv;
}

// One level of solve(), checked before the loop runs.
struct Level {
  int dim;
  double threshold;
  // Per row, how much it yields, y in [0, 1]: its columns 0 and 1 take (1 - y) of their own value and y of column
  // 2's (the hold without the external force); 1 is a yielding row, 0 a strict one.
  double yields[kMaxN];
};

// The self-motion law's inputs (the error of its level, its gains and the period).
struct SelfMotion {
  const double* error;
  double kp, kv, ke, dt;
};

using Stack = Mat<kMaxRows, kMaxVelocities>;

// The level loop on checked arguments, for some torque space size.
class Loop {
 public:
  virtual ~Loop() = default;
  // jac (rows, nv) and drift (rows,): the levels' stacked J and Jdot v; v (nv,), unbar (nv, n), phi (n, n),
  // columns (n, 3); the rates J v into xdot (rows,).
  virtual void start(const Stack& jac, const Eigen::Matrix<double, kMaxRows, 1>& drift, int rows, const In& unbar,
                     const VecIn& v, const In& phi, const In& columns, double* xdot) = 0;
  // The levels in priority order (rows in all: start()'s), a_ref (rows,), per level a projector output or
  // nullptr, the self-motion level (-1: none); cols_out (n, 3), the levels' shares (n, count) into
  // level_cols_out unless null, and the ranks.
  virtual void solve(const Level* levels, int count, double* a_ref, int sm_level, const SelfMotion& sm,
                     double* const* projectors, double* cols_out, double* level_cols_out, int* ranks) = 0;
  virtual void forget() = 0;
};

// The loop for N actuated joints: N fixed (Dreamer's 12), or Eigen::Dynamic up to kMaxN. A level's size
// is a template argument too where N is fixed (Dim 1..N; solve() dispatches on it), so that its products
// are fixed-size lazy products, unrolled: as products of dynamic size, or of fixed sizes over 8, Eigen
// runs them through its blocked GEMM, whose packing costs more than the arithmetic at these sizes.
template <int N>
class LoopOf final : public Loop {
  static constexpr int MaxN = cap(N, kMaxN);
  template <int Cols, int MaxCols = Cols>
  using Stacked = Eigen::Matrix<double, Eigen::Dynamic, Cols, Eigen::RowMajor, kMaxRows, MaxCols>;
  using Square = Eigen::Matrix<double, N, N, Eigen::RowMajor, MaxN, MaxN>;

 public:
  LoopOf(int n, double rank_rtol, double phi_enter) : n_(n), rank_rtol_(rank_rtol), phi_enter_(phi_enter) {
    cols_.setZero(n, 3);
  }

  void start(const Stack& jac, const Eigen::Matrix<double, kMaxRows, 1>& drift, int rows, const In& unbar,
             const VecIn& v, const In& phi, const In& columns, double* xdot) override {
    xdot_.head(rows).noalias() = jac.topRows(rows) * v;
    Eigen::Map<Eigen::VectorXd>(xdot, rows) = xdot_.head(rows);
    j_.noalias() = jac.topRows(rows) * unbar;
    phi_ = phi;
    biases_.noalias() = j_ * columns;
    biases_.colwise() -= drift.head(rows);
    j_phi_.noalias() = j_ * phi_;
    // trace(J*_k phi* J*_k^T) per row: the size of each level before projection (tells round-off from room).
    sizes_.head(rows) = j_phi_.cwiseProduct(j_).rowwise().sum();
  }

  void solve(const Level* levels, int count, double* a_ref, int sm_level, const SelfMotion& sm,
             double* const* projectors, double* cols_out, double* level_cols_out, int* ranks) override {
    cols_.setZero(n_, 3);
    shares_ = level_cols_out != nullptr ? count : 0;
    if (shares_ > 0) level_cols_.setZero(n_, shares_);
    row_ = 0;
    has_null_ = false;
    for (int k = 0; k < count; ++k) {
      const Level& level = levels[k];
      const bool last = k == count - 1;  // the last level's null space: unused
      const SelfMotion* law = k == sm_level ? &sm : nullptr;
      if constexpr (N == Eigen::Dynamic) {
        ranks[k] = run_level<Eigen::Dynamic>(level, k, a_ref + row_, last, law, projectors[k]);
      } else {
        static constexpr auto kLevels = level_functions(std::make_integer_sequence<int, N>());  // run_level<1..N>
        ranks[k] = (this->*kLevels[level.dim - 1])(level, k, a_ref + row_, last, law, projectors[k]);
      }
    }
    RowMapMut(cols_out, n_, 3) = cols_;
    if (shares_ > 0) RowMapMut(level_cols_out, n_, shares_) = level_cols_;
  }

  void forget() override { prev_rank_ = -1; }

 private:
  // One level of Dim rows at row_, and its rank: the damped pseudo-inverse of its metric
  // (control_core.linalg.psd_pinv's rule; NaN throughout for a non-finite metric), the self-motion law
  // on its projector if sm is set (written into a_ref), the projector into proj_out unless null, its
  // torque on the three columns (and on the levels' shares, if asked: level k adds its reference there,
  // and a strict row cancels what the higher levels' references do to it, as in the law's column), and the
  // null space for the levels below it unless last.
  template <int Dim>
  int run_level(const Level& level, int k, double* a_ref, bool last, const SelfMotion* sm, double* proj_out) {
    constexpr int MaxDim = cap(Dim, MaxN);
    const int dim = level.dim;
    using Dd = Small<Dim, Dim, MaxDim, MaxDim>;
    Small<Dim, N, MaxDim, MaxN> j_prec;
    if (has_null_) {
      j_prec = j_.template middleRows<Dim>(row_, dim).lazyProduct(null_);
    } else {
      j_prec = j_.template middleRows<Dim>(row_, dim);
    }
    Small<N, Dim, MaxN, MaxDim> phi_jt;
    phi_jt = phi_.lazyProduct(j_prec.transpose());
    Dd metric;
    metric = j_prec.lazyProduct(phi_jt);
    const double scale = sizes_.template segment<Dim>(row_, dim).sum();

    Dd lam, proj;
    int rank = 0, exact = 0, entered = 0;  // directions kept; inverted exactly (undamped); at phi_enter t s_max
    // One solver of dynamic size for every level: a fixed-size one per size takes minutes to compile.
    const Mat<MaxN, MaxN> dynamic_metric = metric;
    Eigen::SelfAdjointEigenSolver<Mat<MaxN, MaxN>> eig(dynamic_metric);  // reads the lower triangle
    if (eig.info() != Eigen::Success) {  // a non-finite metric: NaN out, the controller's guard holds
      lam.setConstant(dim, dim, std::numeric_limits<double>::quiet_NaN());
      proj.setConstant(dim, dim, std::numeric_limits<double>::quiet_NaN());
    } else {
      const auto& values = eig.eigenvalues();  // ascending
      const Dd vecs = eig.eigenvectors();
      const double s_max = std::max(values(dim - 1), 1e-300);
      const double cut = rank_rtol_ * std::max(s_max, scale);
      // s / (s^2 + lam^2) with lam^2 = (t s_max)^2 - s^2 below t s_max: s / max(s^2, (t s_max)^2).
      const double floor = std::max((level.threshold * s_max) * (level.threshold * s_max), 1e-300);
      Small<Dim, 1, MaxDim, 1> s_inv;
      s_inv.resize(dim);
      for (int i = 0; i < dim; ++i) {
        const double x = values(i);
        s_inv(i) = x > cut ? x / std::max(x * x, floor) : 0.0;
        rank += x > cut;
        exact += x > cut && x * x >= floor;
        entered += x > cut && x * x >= phi_enter_ * phi_enter_ * floor;
      }
      lam = (vecs * s_inv.asDiagonal()).lazyProduct(vecs.transpose());
      // The projector spans directions inverted exactly (the last ones, ascending order): the damped ones
      // deliver only (x / t s_max)^2 of what is asked there, so the self-motion law, whose Lyapunov property
      // needs xddot = Phi v, leaves them out of Phi. Its Phi keeps the last tick's rank while those directions
      // stay exact and grows only at phi_enter t s_max: an eigenvalue at the threshold does not switch Phi
      // (and V) tick by tick (psd_pinv's keep).
      if (sm != nullptr) exact = std::max(entered, std::min(std::max(prev_rank_, 0), exact));
      if (sm != nullptr || proj_out != nullptr) {
        proj.noalias() = vecs.rightCols(exact) * vecs.rightCols(exact).transpose();
      }
    }
    if (sm != nullptr) {  // Phi_dot by a backward difference; across a change of Phi's rank Phi jumps: no rate
      Dd proj_dot = Dd::Zero(dim, dim);
      if (prev_rank_ == exact && prev_proj_.rows() == dim) proj_dot.noalias() = (proj - prev_proj_) / sm->dt;
      prev_proj_ = proj;
      prev_rank_ = exact;
      self_motion_law(proj, proj_dot, sm->error, xdot_.data() + row_, sm->kp, sm->kv, sm->ke, a_ref);
    }
    if (proj_out != nullptr) RowMapMut(proj_out, dim, dim) = proj;

    Small<Dim, 3, MaxDim, 3> rhs;
    rhs = -j_phi_.template middleRows<Dim>(row_, dim).lazyProduct(cols_);  // minus what the higher levels do
    rhs += biases_.template middleRows<Dim>(row_, dim);
    for (int i = 0; i < dim; ++i) {
      const double y = level.yields[i];
      if (y == 1.0) {
        rhs(i, 0) = rhs(i, 1) = rhs(i, 2);
      } else if (y > 0.0) {
        rhs(i, 0) += y * (rhs(i, 2) - rhs(i, 0));
        rhs(i, 1) += y * (rhs(i, 2) - rhs(i, 1));
      }
      rhs(i, 0) += a_ref[i];
    }
    Small<Dim, 3, MaxDim, 3> force;
    force = lam.lazyProduct(rhs);
    cols_ += j_prec.transpose().lazyProduct(force);  // J*_{k|prec}^T Lambda*_{k|prec} rhs
    if (shares_ > 0) {
      Small<Dim, Eigen::Dynamic, MaxDim, kMaxLevelCols> share_rhs;
      share_rhs = -j_phi_.template middleRows<Dim>(row_, dim).lazyProduct(level_cols_);
      for (int i = 0; i < dim; ++i) {  // what a row cancels of the higher shares: 1 - y of it
        const double y = level.yields[i];
        if (y == 1.0) {
          share_rhs.row(i).setZero();
        } else if (y > 0.0) {
          share_rhs.row(i) *= 1.0 - y;
        }
        share_rhs(i, k) += a_ref[i];
      }
      Small<Dim, Eigen::Dynamic, MaxDim, kMaxLevelCols> share_force;
      share_force = lam.lazyProduct(share_rhs);
      level_cols_ += j_prec.transpose().lazyProduct(share_force);
    }
    if (!last) {  // N*_prec -= Jbar* J*_{k|prec}, Jbar* = phi* J^T Lambda*
      Small<N, Dim, MaxN, MaxDim> jbar;
      jbar = phi_jt.lazyProduct(lam);
      if (!has_null_) null_.setIdentity(n_, n_);
      null_ -= jbar.lazyProduct(j_prec);
      has_null_ = true;
    }
    row_ += dim;
    return rank;
  }

  using LevelFunction = int (LoopOf::*)(const Level&, int, double*, bool, const SelfMotion*, double*);
  template <int... D>
  static constexpr std::array<LevelFunction, sizeof...(D)> level_functions(std::integer_sequence<int, D...>) {
    return {&LoopOf::run_level<D + 1>...};
  }

  int n_;
  double rank_rtol_;  // eigenvalues below this fraction of the largest are zero (control_core.linalg.RANK_RTOL)
  double phi_enter_;  // a direction enters Phi at phi_enter t s_max (control_core.linalg.PHI_ENTER)
  int row_ = 0;  // the first row of the current level
  bool has_null_ = false;   // false above the first level: N*_prec = I
  Stacked<N, MaxN> j_, j_phi_;
  Stacked<3> biases_;
  Eigen::Matrix<double, kMaxRows, 1> sizes_, xdot_;  // per stacked row: its size (start()) and its rate J v
  Square phi_, null_;
  Eigen::Matrix<double, N, 3, Eigen::RowMajor, MaxN, 3> cols_;
  Eigen::Matrix<double, N, Eigen::Dynamic, Eigen::RowMajor, MaxN, kMaxLevelCols> level_cols_;  // the shares
  int shares_ = 0;  // levels whose shares this solve() gives (0: none asked)
  // The self-motion level's projector of the last tick and its rank (-1: none), for Phi_dot.
  Mat<MaxN, MaxN> prev_proj_;
  int prev_rank_ = -1;
};

// What Python constructs: the argument checks, and the loop for its torque space size.
class Hierarchy {
 public:
  Hierarchy(int n_act, double rank_rtol, double phi_enter) : n_(n_act) {
    check_actuated("n_act", n_act);
    if (!(rank_rtol >= 0.0 && rank_rtol < 1.0)) raise("ConfigError", "rank_rtol", rank_rtol, "a number in [0, 1)");
    if (!(phi_enter >= 1.0 && phi_enter < 1e3)) raise("ConfigError", "phi_enter", phi_enter, "a number in [1, 1000)");
    if (n_act == kDreamerN) {
      loop_ = std::make_unique<LoopOf<kDreamerN>>(n_act, rank_rtol, phi_enter);
    } else {
      loop_ = std::make_unique<LoopOf<Eigen::Dynamic>>(n_act, rank_rtol, phi_enter);
    }
  }

  // Stacks the levels' rows: J* = J G, their rates J v and the three columns' biases J* c - Jdot v.
  void start(const py::sequence& jacobians, const py::sequence& drifts, const Matrix& unbar, const Vector& v,
             const Matrix& phi, const Matrix& bias_columns, const py::handle& xdot_out) {
    const int n = n_;
    const Index nv = unbar->rows();
    shaped(*unbar, "unbar", -1, n);
    if (nv < n || nv > kMaxVelocities) {
      raise("ConfigError", "unbar rows", nv,
            "nv in [" + std::to_string(n) + ", " + std::to_string(kMaxVelocities) + "]");
    }
    shaped(*v, "v", nv, 1);
    shaped(*phi, "phi", n, n);
    shaped(*bias_columns, "bias_columns", n, 3);
    const size_t levels = py::len(jacobians);
    if (levels != py::len(drifts)) {
      raise("ConfigError", "drifts", std::to_string(py::len(drifts)) + " arrays",
            "one per jacobian (" + std::to_string(levels) + ")");
    }
    Stack stacked(kMaxRows, nv);
    Eigen::Matrix<double, kMaxRows, 1> drift_rows;
    Index rows = 0;
    for (size_t k = 0; k < levels; ++k) {
      const Index index = static_cast<Index>(k);
      control_core::Input<In> jac(py::object(jacobians[k]), {"jacobians", index}, -1, nv);
      const Index dim = (*jac).rows();
      if (dim < 1 || rows + dim > kMaxRows) {
        raise("ConfigError", control_core::Name("jacobians", index).text() + " rows", dim,
              "1 or more, at most " + std::to_string(kMaxRows) + " in all (" + std::to_string(rows) + " before)");
      }
      control_core::Input<VecIn> drift(py::object(drifts[k]), {"drifts", index}, dim, 1);
      stacked.middleRows(rows, dim) = *jac;
      drift_rows.segment(rows, dim) = *drift;
      rows += dim;
    }
    if (rows < 1) raise("ConfigError", "jacobians", "none", "at least one level");
    auto xdot = control_core::output(xdot_out, "xdot_out", rows, 1);
    loop_->start(stacked, drift_rows, static_cast<int>(rows), *unbar, *v, *phi, *bias_columns, xdot.data());
    rows_ = static_cast<int>(rows);
  }

  py::tuple solve(const py::sequence& levels_obj, const py::handle& a_obj, const py::handle& cols_obj,
                  const py::handle& sm_obj, const py::handle& proj_obj, const py::handle& shares_obj) {
    if (rows_ == 0) {
      PyErr_SetString(PyExc_RuntimeError, "solve() before start(): no levels are stacked");
      throw py::error_already_set();
    }
    const size_t count = py::len(levels_obj);
    if (count < 1 || count > kMaxRows) {
      raise("ConfigError", "levels", count, "1.." + std::to_string(kMaxRows) + " levels");
    }
    Level levels[kMaxRows];
    int rows = 0;
    for (size_t k = 0; k < count; ++k) {
      const control_core::Name name("levels", static_cast<Index>(k));
      const py::object item = levels_obj[k];
      if (!py::isinstance<py::tuple>(item) || py::len(item) != 3) {
        raise("ShapeError", name.text(), py::repr(item).cast<std::string>(), "a (dim, threshold, yields) tuple");
      }
      const auto level = py::reinterpret_borrow<py::tuple>(item);
      Level& out = levels[k];
      try {
        out.dim = level[0].cast<int>();
        out.threshold = level[1].cast<double>();
      } catch (const py::cast_error&) {
        raise("ShapeError", name.text(), py::repr(item).cast<std::string>(), "an int dim and a float threshold");
      }
      if (out.dim < 1 || out.dim > n_ || rows + out.dim > rows_) {
        raise("ConfigError", name.text() + " dim", out.dim,
              "1.." + std::to_string(n_) + " rows at row " + std::to_string(rows) + " of the " +
                  std::to_string(rows_) + " stacked rows");
      }
      read_yields(level[2], out.dim, name, out.yields);
      rows += out.dim;
    }
    if (rows != rows_) {
      raise("ConfigError", "levels", std::to_string(rows) + " rows", "the " + std::to_string(rows_) + " stacked rows");
    }
    auto a_ref = control_core::output(a_obj, "a_ref", rows, 1);
    auto cols = control_core::output(cols_obj, "cols_out", n_, 3);
    int sm_level = -1;
    SelfMotion sm{nullptr, 0.0, 0.0, 0.0, 0.0};
    std::optional<control_core::Input<VecIn>> error;  // the self-motion level's error, read while solve() runs
    if (!sm_obj.is_none()) {
      if (!py::isinstance<py::tuple>(sm_obj) || py::len(sm_obj) != 6) {
        raise("ShapeError", "self_motion", py::repr(sm_obj).cast<std::string>(), "(level, error, kp, kv, ke, dt)");
      }
      const auto t = py::reinterpret_borrow<py::tuple>(sm_obj);
      try {
        sm_level = t[0].cast<int>();
        sm.kp = t[2].cast<double>();
        sm.kv = t[3].cast<double>();
        sm.ke = t[4].cast<double>();
        sm.dt = t[5].cast<double>();
      } catch (const py::cast_error&) {
        raise("ShapeError", "self_motion", py::repr(sm_obj).cast<std::string>(),
              "(int, array, float, float, float, float)");
      }
      if (sm_level < 0 || sm_level >= static_cast<int>(count)) {
        raise("ConfigError", "self_motion level", sm_level, "0.." + std::to_string(count - 1));
      }
      if (!(sm.kv > 0.0 && sm.dt > 0.0)) {
        raise("ConfigError", "self_motion kv, dt", py::make_tuple(sm.kv, sm.dt), "both > 0");
      }
      error.emplace(t[1], "self_motion error", levels[sm_level].dim, 1);
      sm.error = (**error).data();
    }
    double* projs[kMaxRows] = {};
    if (!proj_obj.is_none()) {
      const auto seq = py::reinterpret_borrow<py::sequence>(proj_obj);
      if (py::len(seq) != count) {
        raise("ConfigError", "projectors", py::len(seq), "one per level (" + std::to_string(count) + ")");
      }
      for (size_t k = 0; k < count; ++k) {
        projs[k] = control_core::output(py::object(seq[k]), {"projectors", static_cast<Index>(k)}, levels[k].dim,
                                        levels[k].dim)
                       .data();
      }
    }
    double* shares = nullptr;
    if (!shares_obj.is_none()) {
      if (count > kMaxLevelCols) {
        raise("ConfigError", "level_cols_out", count, "at most " + std::to_string(kMaxLevelCols) + " levels");
      }
      shares = control_core::output(shares_obj, "level_cols_out", n_, static_cast<Index>(count)).data();
    }
    int ranks[kMaxRows];
    loop_->solve(levels, static_cast<int>(count), a_ref.data(), sm_level, sm, projs, cols.data(), shares, ranks);
    py::tuple out(count);
    for (size_t k = 0; k < count; ++k) out[k] = py::int_(ranks[k]);
    return out;
  }

  void forget() { loop_->forget(); }

 private:
  // yields: False, True, a (dim,) bool array or a (dim,) float64 array of fractions in [0, 1], into out (dim);
  // else a ShapeError (a ConfigError for a fraction out of range) naming the level.
  static void read_yields(const py::handle& obj, int dim, const control_core::Name& level, double* out) {
    if (obj.ptr() == Py_True || obj.ptr() == Py_False) {
      std::fill(out, out + dim, obj.ptr() == Py_True ? 1.0 : 0.0);
      return;
    }
    if (py::isinstance<py::array_t<bool>>(obj)) {
      const auto a = py::reinterpret_borrow<py::array_t<bool>>(obj);
      if (a.ndim() == 1 && a.shape(0) == dim && (a.flags() & py::array::c_style)) {
        std::transform(a.data(), a.data() + dim, out, [](bool b) { return b ? 1.0 : 0.0; });
        return;
      }
    } else if (py::isinstance<py::array_t<double>>(obj)) {
      const auto a = py::reinterpret_borrow<py::array_t<double>>(obj);
      if (a.ndim() == 1 && a.shape(0) == dim && (a.flags() & py::array::c_style)) {
        for (int i = 0; i < dim; ++i) {
          const double y = a.data()[i];
          if (!(y >= 0.0 && y <= 1.0)) {
            raise("ConfigError", level.text() + " yields[" + std::to_string(i) + "]", y, "a fraction in [0, 1]");
          }
          out[i] = y;
        }
        return;
      }
    }
    raise("ShapeError", level.text() + " yields", py::repr(obj).cast<std::string>(),
          "False, True or a (" + std::to_string(dim) + ",) bool or float64 array");
  }

  int n_;
  int rows_ = 0;  // start()'s stacked rows (0: none yet)
  std::unique_ptr<Loop> loop_;
};

// posture.self_motion_acceleration: the same law for a given Phi and Phi_dot.
void self_motion(const Matrix& phi, const Matrix& phi_dot, const Vector& error, const Vector& xdot, double kp,
                 double kv, double ke, const py::handle& out_obj) {
  const Index dim = phi->rows();
  if (dim < 1 || dim > kMaxN || phi->cols() != dim) {
    raise("ShapeError", "phi", control_core::shape_text(dim, phi->cols()),
          "a square matrix of at most " + std::to_string(kMaxN) + " rows");
  }
  shaped(*phi_dot, "phi_dot", dim, dim);
  shaped(*error, "error", dim, 1);
  shaped(*xdot, "xdot", dim, 1);
  auto out = control_core::output(out_obj, "out", dim, 1);
  if (!(kv > 0.0)) raise("ConfigError", "kv", kv, "> 0");
  self_motion_law(*phi, *phi_dot, error->data(), xdot->data(), kp, kv, ke, out.data());
}

}  // namespace

PYBIND11_MODULE(_hierarchy, m) {
  m.doc() = "The controller's level loop, compiled.";
  py::class_<Hierarchy>(m, "Hierarchy",
                        "Hierarchy(n_act, rank_rtol, phi_enter): the prioritized level loop (control_core.controller)")
      .def(py::init<int, double, double>(), py::arg("n_act"), py::arg("rank_rtol"), py::arg("phi_enter"))
      .def("start", &Hierarchy::start, py::arg("jacobians"), py::arg("drifts"), py::arg("unbar"), py::arg("v"),
           py::arg("phi"), py::arg("bias_columns"), py::arg("xdot_out"),
           "start(jacobians, drifts, unbar (nv, n), v (nv,), phi (n, n), bias_columns (n, 3), xdot_out (rows,)): "
           "a new tick's stacked levels")
      .def("solve", &Hierarchy::solve, py::arg("levels"), py::arg("a_ref"), py::arg("cols_out"),
           py::arg("self_motion"), py::arg("projectors"), py::arg("level_cols_out") = py::none(),
           "solve(levels, a_ref (rows,), cols_out (n, 3), self_motion, projectors, level_cols_out=None) -> ranks: "
           "the level loop (levels: (dim, threshold, yields) each; self_motion: None or (level, error, kp, kv, ke, "
           "dt); level_cols_out: None or (n, levels), each level's share of the torque beyond the hold)")
      .def("forget", &Hierarchy::forget,
           "forget(): no last projector (the next self-motion level starts with Phi_dot = 0)");
  m.def("self_motion", &self_motion, py::arg("phi"), py::arg("phi_dot"), py::arg("error"), py::arg("xdot"),
        py::arg("kp"), py::arg("kv"), py::arg("ke"), py::arg("out"),
        "self_motion(phi, phi_dot, error, xdot, kp, kv, ke, out): the posture's self-motion law "
        "(control_core.posture)");
}
