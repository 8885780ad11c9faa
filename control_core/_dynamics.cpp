// The per-tick model terms of control_core.dynamics and the tasks' kinematics, compiled (Pinocchio's
// C++ API, header-only).
//
// Why compiled: a tick asks Pinocchio for a dozen quantities (A, b + g, the COM and its Jacobian, frame
// placements, Jacobians, velocities and drifts), and the tasks turn them into coordinates, Jacobians and
// drifts with a few hundred multiplications. Through the Python bindings each quantity is a call of a
// few microseconds and each task a hundred Python float operations: together more than a third of the
// tick (benchmarks/control_step.py). Here one call computes them all into one block of doubles that
// the object owns and Python reads through read-only numpy views (`views`, whose base is the object).
// The Python interface is pybind11's (control_core/_binding.hpp): inputs arrive as Eigen references, a
// wrong shape is a control_core.errors.ShapeError and a value out of range a ConfigError, both naming the
// argument. control_core.reference.Workspace is the same on Pinocchio's Python bindings and numpy
// (DREAMER_KERNELS=numpy). The sizes (nq, nv, the joints and frames) are the model's, at run time.
//
// The model is rebuilt from the Python model's joints and inertias (control_core.dynamics builds the
// rows; tests/test_dynamics_kernel.py checks every output against Pinocchio's Python bindings), so no
// C++ object crosses the boundary and nothing links against Pinocchio's libraries.
//
//   ws = Workspace(joints (nj, 30), frames (nf, 13), gravity (3,), armature (nv,))
//   ws.views: {name: read-only numpy view} of the outputs
//   ws.update(q (nq,), v (nv,)); ws.update_positions(q)
//   ws.task(kind, out (dim (nv + 2),)): a task's J (dim, nv, row-major), then x (dim,), then Jdot v (dim,)
//     (TASK_* below; three C-contiguous parts, so that the level loop reads J as it is)
//
// joints: one row per joint after the universe, in Pinocchio's order: kind (FREE_FLYER, RX, RY, RZ or
// REVOLUTE with the axis), parent, placement R (9, row-major) and t (3), axis (3), mass, lever (3),
// inertia about the COM (9, row-major). frames: parent joint, R (9), t (3); the first three are the
// base (the free flyer's origin), the hand and the support centre, which the tasks read.
// Frame quantities are LOCAL_WORLD_ALIGNED (origin at the point, axes of the world).

#include "_binding.hpp"

#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/compute-all-terms.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/spatial.hpp>

#include <cmath>
#include <memory>
#include <string>
#include <vector>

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
namespace pin = pinocchio;

enum JointKind { kFreeFlyer = 0, kRX = 1, kRY = 2, kRZ = 3, kRevolute = 4 };
enum TaskKind { kCom = 0, kHandGuide = 1, kHandWorld = 2, kBase = 3, kHeading = 4 };
constexpr int kJointColumns = 30;
constexpr int kFrameColumns = 13;
constexpr int kBaseFrame = 0, kHandFrame = 1, kSupportFrame = 2;

struct Impl {
  pin::Model model;
  std::unique_ptr<pin::Data> data;
  std::vector<pin::FrameIndex> frames;
  control_core::Block block;
  Eigen::VectorXd q, v, zero;
  pin::Data::Matrix6x jac6;
  // Offsets into the block.
  Index mass, bias, com, com_velocity, com_drift, com_jacobian, base, heading;
  std::vector<Index> position, rotation, jacobian, velocity, drift;

  Index add(const std::string& name, Index rows, Index cols) { return block.add(name, rows, cols); }
  double* at(Index offset) { return block.at(offset); }
};

pin::SE3 placement_of(const double* r) {
  Eigen::Matrix3d rot = RowMap(r, 3, 3);
  return pin::SE3(rot, Eigen::Vector3d(r[9], r[10], r[11]));
}

// The model from the joint and frame rows (the file's header states them); a ConfigError naming the
// row for one Pinocchio cannot take.
void build_model(Impl& w, const In& joints, const In& frames, const VecIn& gravity, const VecIn& armature) {
  pin::Model& m = w.model;
  // A parent index names a joint already added: a whole number in 0..njoints - 1.
  const auto is_joint = [&m](double x) {
    return x >= 0 && x <= static_cast<double>(m.njoints - 1) && x == std::floor(x);
  };
  for (Index i = 0; i < joints.rows(); ++i) {
    const double* row = joints.data() + i * joints.outerStride();
    const int kind = static_cast<int>(row[0]);
    const double parent = row[1];
    const std::string where = "joint row " + std::to_string(i);
    if (!is_joint(parent)) {
      raise("ConfigError", where + " parent", parent, "a joint before it (0.." + std::to_string(m.njoints - 1) + ")");
    }
    const pin::SE3 placement = placement_of(row + 2);
    const std::string name = "joint_" + std::to_string(i + 1);
    const auto p = static_cast<pin::JointIndex>(parent);
    pin::JointIndex id;
    switch (kind) {
      case kFreeFlyer: id = m.addJoint(p, pin::JointModelFreeFlyer(), placement, name); break;
      case kRX: id = m.addJoint(p, pin::JointModelRX(), placement, name); break;
      case kRY: id = m.addJoint(p, pin::JointModelRY(), placement, name); break;
      case kRZ: id = m.addJoint(p, pin::JointModelRZ(), placement, name); break;
      case kRevolute:
        id = m.addJoint(p, pin::JointModelRevoluteUnaligned(Eigen::Vector3d(row[14], row[15], row[16])), placement,
                        name);
        break;
      default:
        raise("ConfigError", where + " kind", row[0], "0..4 (free flyer, RX, RY, RZ, revolute)");
    }
    Eigen::Matrix3d inertia = RowMap(row + 21, 3, 3);
    m.appendBodyToJoint(id,
                        pin::Inertia(row[17], Eigen::Vector3d(row[18], row[19], row[20]), pin::Symmetric3(inertia)));
  }
  shaped(armature, "armature", m.nv, 1);
  m.armature = armature;
  m.gravity = pin::Motion(Eigen::Vector3d(gravity[0], gravity[1], gravity[2]), Eigen::Vector3d::Zero());
  if (frames.rows() < 3) {
    raise("ConfigError", "frames", frames.rows(), "3 rows or more: the base, hand and support centre");
  }
  for (Index k = 0; k < frames.rows(); ++k) {
    const double* row = frames.data() + k * frames.outerStride();
    if (!is_joint(row[0])) {
      raise("ConfigError", "frame row " + std::to_string(k) + " parent joint", row[0],
            "a joint (0.." + std::to_string(m.njoints - 1) + ")");
    }
    const auto parent = static_cast<pin::JointIndex>(row[0]);
    w.frames.push_back(m.addFrame(
        pin::Frame("frame_" + std::to_string(k), parent, placement_of(row + 1), pin::OP_FRAME), false));
  }
}

void build_layout(Impl& w) {
  const int nv = w.model.nv;
  w.mass = w.add("mass", nv, nv);
  w.bias = w.add("bias", nv, 1);
  w.com = w.add("com", 3, 1);
  w.com_velocity = w.add("com_velocity", 3, 1);
  w.com_drift = w.add("com_drift", 3, 1);
  w.com_jacobian = w.add("com_jacobian", 3, nv);
  // The base's motion, world axes: its origin's velocity, its angular velocity and the drift w x v (3
  // each); its rotation and position are the tracked frame kBaseFrame's.
  w.base = w.add("base_motion", 9, 1);
  // The heading: h (2), psi_dot, psi_ddot at zero joint acceleration, J_psi's angular columns (3).
  w.heading = w.add("heading", 7, 1);
  for (size_t k = 0; k < w.frames.size(); ++k) {
    const std::string s = std::to_string(k);
    w.position.push_back(w.add("position" + s, 3, 1));
    w.rotation.push_back(w.add("rotation" + s, 3, 3));
    w.jacobian.push_back(w.add("jacobian" + s, 6, nv));
    w.velocity.push_back(w.add("velocity" + s, 6, 1));
    w.drift.push_back(w.add("drift" + s, 6, 1));
  }
}

// Placements of the tracked frames, the COM, and the base's rotation and position.
void write_positions(Impl& w) {
  pin::Data& d = *w.data;
  for (size_t k = 0; k < w.frames.size(); ++k) {
    const pin::SE3& placement = d.oMf[w.frames[k]];
    Eigen::Map<Eigen::Vector3d>(w.at(w.position[k])) = placement.translation();
    RowMapMut(w.at(w.rotation[k]), 3, 3) = placement.rotation();
  }
  Eigen::Map<Eigen::Vector3d>(w.at(w.com)) = d.com[0];
}

// The base's motion (Pinocchio's free-flyer velocity is the twist in base axes; with no parent joint its
// spatial acceleration at zero qddot is zero, so its drift is the classical term w x v alone) and the
// heading psi = atan2(R10, R00) with its rate terms: with the base x-axis r0 = (a, b, c) and
// r0_dot = w x r0, psi_dot = g . w, g = (-c a, -c b, rho^2) / rho^2, rho^2 = a^2 + b^2; the drift is
// psi_ddot = g_dot . w at zero joint acceleration, and J_psi = g^T R on the free flyer's angular columns.
void write_base_motion(Impl& w) {
  const double* r = w.at(w.rotation[kBaseFrame]);
  double* out = w.at(w.base);
  const double* v = w.v.data();
  for (int i = 0; i < 3; ++i) {
    out[i] = r[3 * i] * v[0] + r[3 * i + 1] * v[1] + r[3 * i + 2] * v[2];
    out[3 + i] = r[3 * i] * v[3] + r[3 * i + 1] * v[4] + r[3 * i + 2] * v[5];
  }
  const double vx = out[0], vy = out[1], vz = out[2], wx = out[3], wy = out[4], wz = out[5];
  out[6] = wy * vz - wz * vy;
  out[7] = wz * vx - wx * vz;
  out[8] = wx * vy - wy * vx;
  const double a = r[0], r01 = r[1], r02 = r[2], b = r[3], r11 = r[4], r12 = r[5], c = r[6], r21 = r[7],
               r22 = r[8];
  const double da = wy * c - wz * b, db = wz * a - wx * c, dc = wx * b - wy * a;  // w x r0
  const double rho2 = a * a + b * b;
  const double k = 2 * (a * da + b * db) / rho2;  // rho2_dot / rho2
  const double gx = -c * a / rho2, gy = -c * b / rho2;
  const double gx_dot = -(dc * a + c * da) / rho2 - gx * k;
  const double gy_dot = -(dc * b + c * db) / rho2 - gy * k;
  const double rho = std::sqrt(rho2);
  double* h = w.at(w.heading);
  h[0] = a / rho;
  h[1] = b / rho;
  h[2] = gx * wx + gy * wy + wz;
  h[3] = gx_dot * wx + gy_dot * wy;
  h[4] = gx * a + gy * b + c;
  h[5] = gx * r01 + gy * r11 + r21;
  h[6] = gx * r02 + gy * r12 + r22;
}

void update_all(Impl& w) {
  const pin::Model& m = w.model;
  pin::Data& d = *w.data;
  const int nv = m.nv;
  // One pass for A, b + g, the joint Jacobians, the COM and its Jacobian; a second-order pass at zero
  // acceleration for the drifts.
  pin::computeAllTerms(m, d, w.q, w.v);
  pin::forwardKinematics(m, d, w.q, w.v, w.zero);
  pin::updateFramePlacements(m, d);
  pin::centerOfMass(m, d, pin::ACCELERATION, false);
  d.M.triangularView<Eigen::StrictlyLower>() = d.M.transpose().triangularView<Eigen::StrictlyLower>();
  RowMapMut(w.at(w.mass), nv, nv) = d.M;
  Eigen::Map<Eigen::VectorXd>(w.at(w.bias), nv) = d.nle;
  Eigen::Map<Eigen::Vector3d>(w.at(w.com_velocity)) = d.vcom[0];
  Eigen::Map<Eigen::Vector3d>(w.at(w.com_drift)) = d.acom[0];
  RowMapMut(w.at(w.com_jacobian), 3, nv) = d.Jcom;
  write_positions(w);
  for (size_t k = 0; k < w.frames.size(); ++k) {
    w.jac6.setZero();
    pin::getFrameJacobian(m, d, w.frames[k], pin::LOCAL_WORLD_ALIGNED, w.jac6);
    RowMapMut(w.at(w.jacobian[k]), 6, nv) = w.jac6;
    const pin::Motion vel = pin::getFrameVelocity(m, d, w.frames[k], pin::LOCAL_WORLD_ALIGNED);
    const pin::Motion acc = pin::getFrameClassicalAcceleration(m, d, w.frames[k], pin::LOCAL_WORLD_ALIGNED);
    Eigen::Map<pin::Motion::Vector6>(w.at(w.velocity[k])) = vel.toVector();
    Eigen::Map<pin::Motion::Vector6>(w.at(w.drift[k])) = acc.toVector();
  }
  write_base_motion(w);
}

// The tasks' kinematics (control_core.tasks states each one's algebra): J (dim, nv) row-major, x, drift.
void com_task(Impl& w, double* jac, double* x, double* drift) {
  const int nv = w.model.nv;
  const double *r = w.at(w.rotation[kBaseFrame]), *p = w.at(w.position[kBaseFrame]);
  const double *bv = w.at(w.base), *om = bv + 3, *bd = bv + 6;
  const double wx = om[0], wy = om[1], wz = om[2];
  const double* s = w.at(w.position[kSupportFrame]);
  const double rx = s[0] - p[0], ry = s[1] - p[1], rz = s[2] - p[2];
  const double ux = wy * rz - wz * ry, uy = wz * rx - wx * rz, uz = wx * ry - wy * rx;  // w x r
  const double *c = w.at(w.com), *cv = w.at(w.com_velocity), *ca = w.at(w.com_drift);
  const double d0 = c[0] - s[0], d1 = c[1] - s[1];
  const double dd0 = cv[0] - bv[0] - ux, dd1 = cv[1] - bv[1] - uy;
  const double dr0 = ca[0] - bd[0] - (wy * uz - wz * uy);
  const double dr1 = ca[1] - bd[1] - (wz * ux - wx * uz);
  const double* h = w.at(w.heading);
  const double h0 = h[0], h1 = h[1], psi_dot = h[2], psi_ddot = h[3], g3 = h[4], g4 = h[5], g5 = h[6];
  const double x0 = h0 * d0 + h1 * d1, x1 = h0 * d1 - h1 * d0;
  const double y0 = h0 * dd0 + h1 * dd1, y1 = h0 * dd1 - h1 * dd0;
  const double a0 = h0 * dr0 + h1 * dr1, a1 = h0 * dr1 - h1 * dr0;
  const double r00 = r[0], r01 = r[1], r02 = r[2], r10 = r[3], r11 = r[4], r12 = r[5], r20 = r[6], r21 = r[7],
               r22 = r[8];
  const double s3 = rz * r10 - ry * r20, s4 = rz * r11 - ry * r21, s5 = rz * r12 - ry * r22;
  const double t3 = rx * r20 - rz * r00, t4 = rx * r21 - rz * r01, t5 = rx * r22 - rz * r02;
  const double* jc = w.at(w.com_jacobian);
  double *row0 = jac, *row1 = jac + nv;
  x[0] = x0;
  x[1] = x1;
  for (int j = 0; j < nv; ++j) {
    row0[j] = h0 * jc[j] + h1 * jc[nv + j];
    row1[j] = -h1 * jc[j] + h0 * jc[nv + j];
  }
  const double sub0[6] = {h0 * r00 + h1 * r10,      h0 * r01 + h1 * r11,      h0 * r02 + h1 * r12,
                          h0 * s3 + h1 * t3 - x1 * g3, h0 * s4 + h1 * t4 - x1 * g4, h0 * s5 + h1 * t5 - x1 * g5};
  const double sub1[6] = {h0 * r10 - h1 * r00,      h0 * r11 - h1 * r01,      h0 * r12 - h1 * r02,
                          h0 * t3 - h1 * s3 + x0 * g3, h0 * t4 - h1 * s4 + x0 * g4, h0 * t5 - h1 * s5 + x0 * g5};
  for (int j = 0; j < 6; ++j) {
    row0[j] -= sub0[j];
    row1[j] -= sub1[j];
  }
  drift[0] = a0 + 2 * psi_dot * y1 + psi_ddot * x1 - psi_dot * psi_dot * x0;
  drift[1] = a1 - 2 * psi_dot * y0 - psi_ddot * x0 - psi_dot * psi_dot * x1;
}

void hand_guide_task(Impl& w, double* jac, double* x, double* drift) {
  const int nv = w.model.nv;
  const double *r = w.at(w.rotation[kBaseFrame]), *p = w.at(w.position[kBaseFrame]);
  const double *bv = w.at(w.base), *om = bv + 3, *bd = bv + 6;
  const double wx = om[0], wy = om[1], wz = om[2];
  const double *hp = w.at(w.position[kHandFrame]), *hv = w.at(w.velocity[kHandFrame]),
               *ha = w.at(w.drift[kHandFrame]);
  const double rx = hp[0] - p[0], ry = hp[1] - p[1], rz = hp[2] - p[2];
  // The base's angular drift is zero: xddot = R^T (rddot - w x (2 r_dot - w x r)).
  const double ex = 2 * (hv[0] - bv[0]) - (wy * rz - wz * ry);
  const double ey = 2 * (hv[1] - bv[1]) - (wz * rx - wx * rz);
  const double ez = 2 * (hv[2] - bv[2]) - (wx * ry - wy * rx);
  const double fx = ha[0] - bd[0] - (wy * ez - wz * ey);
  const double fy = ha[1] - bd[1] - (wz * ex - wx * ez);
  const double fz = ha[2] - bd[2] - (wx * ey - wy * ex);
  const double* jh = w.at(w.jacobian[kHandFrame]);
  for (int i = 0; i < 3; ++i) {  // row i of R^T: column i of R
    double* row = jac + i * nv;
    const double c0 = r[i], c1 = r[3 + i], c2 = r[6 + i];
    x[i] = c0 * rx + c1 * ry + c2 * rz;
    // x depends on the joints only, so the free-flyer columns vanish; the joint columns of J_base are
    // zero, which leaves R^T J_hand there.
    for (int j = 0; j < 6; ++j) row[j] = 0.0;
    for (int j = 6; j < nv; ++j) row[j] = c0 * jh[j] + c1 * jh[nv + j] + c2 * jh[2 * nv + j];
    drift[i] = c0 * fx + c1 * fy + c2 * fz;
  }
}

void hand_world_task(Impl& w, double* jac, double* x, double* drift) {
  const int nv = w.model.nv;
  std::copy_n(w.at(w.jacobian[kHandFrame]), 3 * nv, jac);  // the linear rows
  std::copy_n(w.at(w.position[kHandFrame]), 3, x);
  std::copy_n(w.at(w.drift[kHandFrame]), 3, drift);
}

// The heading row: psi, J_psi (on the free flyer's angular columns) and psi_ddot.
void heading_task(Impl& w, double* jac, double* x, double* drift) {
  const int nv = w.model.nv;
  const double* h = w.at(w.heading);
  x[0] = std::atan2(h[1], h[0]);
  std::fill_n(jac, nv, 0.0);
  std::copy_n(h + 4, 3, jac + 3);  // columns 3..5 of J
  drift[0] = h[3];
}

void base_task(Impl& w, double* jac, double* x, double* drift) {
  const int nv = w.model.nv;
  const double *r = w.at(w.rotation[kBaseFrame]), *p = w.at(w.position[kBaseFrame]), *bd = w.at(w.base) + 6;
  for (int i = 0; i < 2; ++i) {  // the origin's world x, y velocity is R v_local
    double* row = jac + i * nv;
    x[i] = p[i];
    std::fill_n(row, nv, 0.0);
    std::copy_n(r + 3 * i, 3, row);
    drift[i] = bd[i];
  }
  heading_task(w, jac + 2 * nv, x + 2, drift + 2);
}

constexpr int kTaskDims[] = {2, 3, 3, 3, 1};

class Workspace {
 public:
  Workspace(const Matrix& joints, const Matrix& frames, const Vector& gravity, const Vector& armature) {
    shaped(*joints, "joints", -1, kJointColumns);
    shaped(*frames, "frames", -1, kFrameColumns);
    shaped(*gravity, "gravity", 3, 1);
    try {
      build_model(w, *joints, *frames, *gravity, *armature);
      w.data = std::make_unique<pin::Data>(w.model);
    } catch (const py::error_already_set&) {
      throw;  // our own ConfigError, raised above
    } catch (const std::exception& e) {
      raise("ConfigError", "Workspace model", std::string(e.what()), "a model Pinocchio accepts");
    }
    w.q = pin::neutral(w.model);
    w.v = w.zero = Eigen::VectorXd::Zero(w.model.nv);
    w.jac6 = pin::Data::Matrix6x::Zero(6, w.model.nv);
    build_layout(w);
  }

  void update(const Vector& q, const Vector& v) {
    w.q = shaped(*q, "q", w.model.nq, 1);
    w.v = shaped(*v, "v", w.model.nv, 1);
    update_all(w);
  }

  void update_positions(const Vector& q) {
    w.q = shaped(*q, "q", w.model.nq, 1);
    pin::centerOfMass(w.model, *w.data, w.q, false);  // the forward kinematics, then the COM
    pin::updateFramePlacements(w.model, *w.data);
    write_positions(w);
  }

  void task(int kind, const py::handle& out_obj) {
    if (kind < kCom || kind > kHeading) {
      raise("ConfigError", "task kind", kind, std::to_string(kCom) + ".." + std::to_string(kHeading));
    }
    const int dim = kTaskDims[kind], nv = w.model.nv;
    auto out = control_core::output(out_obj, "out", dim * (nv + 2), 1);
    double *jac = out.data(), *x = jac + dim * nv, *drift = x + dim;
    switch (kind) {
      case kCom: com_task(w, jac, x, drift); break;
      case kHandGuide: hand_guide_task(w, jac, x, drift); break;
      case kHandWorld: hand_world_task(w, jac, x, drift); break;
      case kBase: base_task(w, jac, x, drift); break;
      default: heading_task(w, jac, x, drift); break;
    }
  }

  Impl w;
  control_core::Block& block = w.block;
};

}  // namespace

PYBIND11_MODULE(_dynamics, m) {
  m.doc() = "The per-tick model terms and the tasks' kinematics, compiled.";
  py::class_<Workspace> workspace(
      m, "Workspace",
      "Workspace(joints, frames, gravity, armature): Pinocchio's per-tick terms (control_core.dynamics)");
  workspace
      .def(py::init<const Matrix&, const Matrix&, const Vector&, const Vector&>(), py::arg("joints"), py::arg("frames"),
           py::arg("gravity"), py::arg("armature"))
      .def("update", &Workspace::update, py::arg("q"), py::arg("v"), "update(q (nq,), v (nv,)): every term of the tick")
      .def("update_positions", &Workspace::update_positions, py::arg("q"),
           "update_positions(q (nq,)): placements, the COM and the base's rotation and position alone")
      .def("task", &Workspace::task, py::arg("kind"), py::arg("out"),
           "task(kind, out (dim (nv + 2),)): a task's J (dim, nv), x (dim,) and Jdot v (dim,) (kinds: TASK_COM, ...)");
  control_core::bind_views<Workspace>(workspace);
  const std::pair<const char*, int> constants[] = {
      {"FREE_FLYER", kFreeFlyer},      {"RX", kRX},
      {"RY", kRY},                     {"RZ", kRZ},
      {"REVOLUTE", kRevolute},         {"TASK_COM", kCom},
      {"TASK_HAND_GUIDE", kHandGuide}, {"TASK_HAND_WORLD", kHandWorld},
      {"TASK_BASE", kBase},            {"TASK_HEADING", kHeading}};
  for (const auto& [name, value] : constants) m.attr(name) = value;
}
