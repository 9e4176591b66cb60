// Three compiled parts of fjrc's 1 kHz loop.
//
// FlexibleJointStep: one control period of the flexible-joint plant of equations (1)-(2), RK4
// sub-steps on Pinocchio's ABA, as src/fjrc_sim/plant.py writes them (FlexibleJointPlant.derivative):
//
//   q' = v,  v' = aba(q, v, h),  theta'' = (tau - D theta' - h - tau_f(theta')) / J,  h = K (theta - q),
//
// with the motor-side friction tau_f(w) = (Fc + (Fs - Fc) exp(-(w / ws)^2)) tanh(w / w_eps) + Fv w
// (src/fjrc_sim/friction.py) only once set_friction gave one; without it the motor equation has no
// tau_f term at all, the same operations as a plant without friction.
//
// DesiredTorque: h_d = RNEA(q_d, q_d', q_d'') and its exact h_d', h_d'' along a reference, by the
// recursion of src/fjrc_controller/control/desired_torque.py (DesiredTorqueModel.evaluate_batch, whose
// docstring derives it), for a batch of samples: 4-7 us a sample here, against 45-85 us in
// batches and 0.2 ms alone for the numpy form (about 60 numpy calls per batch).
//
// CtHinfLaw: the paper's computed torque + nonlinear H-infinity law, one tick, as
// src/fjrc_controller/control/laws.py writes it (CtHinfLaw.update, whose module docstring gives it), with
// the clamped link-error integral it keeps between ticks.
//
// Pinocchio is used header-only: the model is rebuilt here from the arrays Python reads off
// its pinocchio.Model (fjrc_sim.robot.model_arrays), so nothing links libpinocchio. ABA runs in
// Pinocchio's WORLD convention: about 35 % faster here than the LOCAL one pinocchio.aba uses,
// equal to it to about 2e-13 relative (rounding only; tests/test_kernel.py).
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>

namespace nb = nanobind;

namespace {

// The joints the URDF loads as (revolute about x, y, z or an unaligned axis): a model over
// these alone instantiates the algorithms for 4 joint types instead of Pinocchio's 25, which
// compiles several times faster and dispatches each joint through a smaller variant.
template <typename Scalar_, int Options_>
struct RevoluteJointsTpl {
  typedef Scalar_ Scalar;
  static constexpr int Options = Options_;
  typedef pinocchio::JointModelRevoluteTpl<Scalar, Options, 0> JointModelRX;
  typedef pinocchio::JointModelRevoluteTpl<Scalar, Options, 1> JointModelRY;
  typedef pinocchio::JointModelRevoluteTpl<Scalar, Options, 2> JointModelRZ;
  typedef pinocchio::JointModelRevoluteUnalignedTpl<Scalar, Options> JointModelRevoluteUnaligned;
  // Model and Data look mimic joints up by type, so the variants must hold one (never used)
  typedef pinocchio::JointModelMimicTpl<Scalar, Options, RevoluteJointsTpl> JointModelMimic;
  typedef boost::variant<JointModelRX, JointModelRY, JointModelRZ, JointModelRevoluteUnaligned,
                         boost::recursive_wrapper<JointModelMimic>>
      JointModelVariant;
  typedef pinocchio::JointDataRevoluteTpl<Scalar, Options, 0> JointDataRX;
  typedef pinocchio::JointDataRevoluteTpl<Scalar, Options, 1> JointDataRY;
  typedef pinocchio::JointDataRevoluteTpl<Scalar, Options, 2> JointDataRZ;
  typedef pinocchio::JointDataRevoluteUnalignedTpl<Scalar, Options> JointDataRevoluteUnaligned;
  typedef pinocchio::JointDataMimicTpl<Scalar, Options, RevoluteJointsTpl> JointDataMimic;
  typedef boost::variant<JointDataRX, JointDataRY, JointDataRZ, JointDataRevoluteUnaligned,
                         boost::recursive_wrapper<JointDataMimic>>
      JointDataVariant;
};
typedef pinocchio::ModelTpl<double, 0, RevoluteJointsTpl> Model;
typedef pinocchio::DataTpl<double, 0, RevoluteJointsTpl> Data;
typedef RevoluteJointsTpl<double, 0> Joints;

constexpr pinocchio::Convention kConvention = pinocchio::Convention::WORLD;

using Eigen::Map;
using Eigen::VectorXd;

template <typename... Constraints>
using Input = nb::ndarray<const double, nb::device::cpu, nb::c_contig, Constraints...>;

Model::JointModel joint_model(const std::string &type, const double *axis) {
  if (type == "JointModelRX") return Joints::JointModelRX();
  if (type == "JointModelRY") return Joints::JointModelRY();
  if (type == "JointModelRZ") return Joints::JointModelRZ();
  if (type == "JointModelRevoluteUnaligned")
    return Joints::JointModelRevoluteUnaligned(axis[0], axis[1], axis[2]);
  throw std::invalid_argument("joint type " + type +
                              " is not supported (JointModelRX, RY, RZ, RevoluteUnaligned)");
}

void check_vector(const char *name, size_t size, size_t expected, int64_t stride) {
  if (size != expected)
    throw std::invalid_argument(std::string(name) + " must have " + std::to_string(expected) +
                                " entries, got " + std::to_string(size));
  if (stride != 1 && size > 1)
    throw std::invalid_argument(std::string(name) + " must be contiguous");
}

// The per-joint arrays Python reads off its pinocchio.Model (fjrc_sim.robot.model_arrays).
struct ModelArrays {
  const std::vector<std::string> &joint_types;
  const std::vector<int> &parents;
  Input<nb::shape<-1, 4, 4>> placements;
  Input<nb::shape<-1, 3>> axes;
  Input<nb::ndim<1>> masses_kg;
  Input<nb::shape<-1, 3>> levers_m;
  Input<nb::shape<-1, 3, 3>> rotational_inertias_kg_m2;
  Input<nb::shape<6>> gravity_m_s2;
};

Model build_model(const ModelArrays &a) {
  const size_t n = a.joint_types.size();
  if (a.parents.size() != n || a.placements.shape(0) != n || a.axes.shape(0) != n ||
      a.masses_kg.shape(0) != n || a.levers_m.shape(0) != n || a.rotational_inertias_kg_m2.shape(0) != n)
    throw std::invalid_argument("every per-joint array must have one row per joint (" +
                                std::to_string(n) + ")");
  Model model;
  for (size_t i = 0; i < n; ++i) {
    if (a.parents[i] < 0 || static_cast<size_t>(a.parents[i]) > i)
      throw std::invalid_argument("joint " + std::to_string(i + 1) + ": parent " +
                                  std::to_string(a.parents[i]) + " is not an earlier joint");
    const double *t = a.placements.data() + 16 * i;
    Eigen::Matrix3d rotation;
    rotation << t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10];
    const Eigen::Vector3d translation(t[3], t[7], t[11]);
    const auto id = model.addJoint(a.parents[i], joint_model(a.joint_types[i], a.axes.data() + 3 * i),
                                   pinocchio::SE3(rotation, translation), "joint_" + std::to_string(i + 1));
    const double *c = a.levers_m.data() + 3 * i;
    const double *r = a.rotational_inertias_kg_m2.data() + 9 * i;
    Eigen::Matrix3d inertia;
    inertia << r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8];
    // assigned, not appendBodyToJoint: adding to the zero inertia would round the lever
    model.inertias[id] = pinocchio::Inertia(a.masses_kg(i), Eigen::Vector3d(c[0], c[1], c[2]), inertia);
  }
  if (static_cast<size_t>(model.nq) != n || static_cast<size_t>(model.nv) != n)
    throw std::invalid_argument("the model must have one coordinate per joint");
  const double *g = a.gravity_m_s2.data();
  model.gravity = pinocchio::Motion(Eigen::Vector3d(g[0], g[1], g[2]), Eigen::Vector3d(g[3], g[4], g[5]));
  return model;
}

class FlexibleJointStep {
 public:
  FlexibleJointStep(const std::vector<std::string> &joint_types, const std::vector<int> &parents,
                    Input<nb::shape<-1, 4, 4>> placements, Input<nb::shape<-1, 3>> axes,
                    Input<nb::ndim<1>> masses_kg, Input<nb::shape<-1, 3>> levers_m,
                    Input<nb::shape<-1, 3, 3>> rotational_inertias_kg_m2,
                    Input<nb::shape<6>> gravity_m_s2, Input<nb::ndim<1>> stiffness_nm_per_rad,
                    Input<nb::ndim<1>> motor_damping_nm_s_per_rad,
                    Input<nb::ndim<1>> inverse_inertia_per_kg_m2)
      : n_(joint_types.size()),
        model_(build_model({joint_types, parents, placements, axes, masses_kg, levers_m,
                            rotational_inertias_kg_m2, gravity_m_s2})) {
    const size_t n = n_;
    if (stiffness_nm_per_rad.shape(0) != n || motor_damping_nm_s_per_rad.shape(0) != n ||
        inverse_inertia_per_kg_m2.shape(0) != n)
      throw std::invalid_argument("every per-joint array must have one row per joint (" +
                                  std::to_string(n) + ")");
    data_ = Data(model_);
    k_ = Map<const VectorXd>(stiffness_nm_per_rad.data(), n);
    d_ = Map<const VectorXd>(motor_damping_nm_s_per_rad.data(), n);
    j_inv_ = Map<const VectorXd>(inverse_inertia_per_kg_m2.data(), n);
    h_.resize(n);
    start_.resize(4 * n);
    point_.resize(4 * n);
    slope_.resize(4 * n);
    sum_.resize(4 * n);
  }

  size_t joints() const { return n_; }

  // Motor-side friction per joint (n,) each, link-side units (Nm, rad/s, Nm s/rad), and the smooth
  // sign's width w_eps (rad/s); all zero turns it off. Values are checked by fjrc_sim.friction.
  void set_friction(Input<nb::ndim<1>> coulomb_nm, Input<nb::ndim<1>> static_nm,
                    Input<nb::ndim<1>> stribeck_velocity_rad_s, Input<nb::ndim<1>> viscous_nm_s_per_rad,
                    double sign_velocity_rad_s) {
    check_vector("coulomb_nm", coulomb_nm.shape(0), n_, coulomb_nm.stride(0));
    check_vector("static_nm", static_nm.shape(0), n_, static_nm.stride(0));
    check_vector("stribeck_velocity_rad_s", stribeck_velocity_rad_s.shape(0), n_,
                 stribeck_velocity_rad_s.stride(0));
    check_vector("viscous_nm_s_per_rad", viscous_nm_s_per_rad.shape(0), n_, viscous_nm_s_per_rad.stride(0));
    if (!(sign_velocity_rad_s > 0.0) || !std::isfinite(sign_velocity_rad_s))
      throw std::invalid_argument("sign_velocity_rad_s must be finite and > 0, got " +
                                  std::to_string(sign_velocity_rad_s));
    const long n = static_cast<long>(n_);
    const Map<const VectorXd> ws(stribeck_velocity_rad_s.data(), n);
    if (!(ws.array() > 0.0).all())
      throw std::invalid_argument("stribeck_velocity_rad_s must be > 0");
    coulomb_ = Map<const VectorXd>(coulomb_nm.data(), n);
    static_ = Map<const VectorXd>(static_nm.data(), n);
    stribeck_ = ws;
    viscous_ = Map<const VectorXd>(viscous_nm_s_per_rad.data(), n);
    sign_velocity_ = sign_velocity_rad_s;
    friction_torque_.resize(n);
    friction_ = (coulomb_.array() != 0.0).any() || (static_.array() != 0.0).any() ||
                (viscous_.array() != 0.0).any();
  }

  bool has_friction() const { return friction_; }

  // x = [q, v, theta, theta'] (4n,) advanced in place by duration_s, substeps RK4 steps,
  // motor torque tau (n,, Nm) held. Neither array is copied: both must be float64, contiguous.
  void advance(nb::ndarray<double, nb::ndim<1>, nb::device::cpu> x,
               nb::ndarray<const double, nb::ndim<1>, nb::device::cpu> tau, double duration_s,
               int substeps) {
    check_vector("x", x.shape(0), 4 * n_, x.stride(0));
    check_vector("tau", tau.shape(0), n_, tau.stride(0));
    if (!(duration_s > 0.0) || !std::isfinite(duration_s))
      throw std::invalid_argument("duration_s must be finite and > 0, got " + std::to_string(duration_s));
    if (substeps < 1)
      throw std::invalid_argument("substeps must be >= 1, got " + std::to_string(substeps));
    Map<VectorXd> state(x.data(), 4 * n_);
    const Map<const VectorXd> torque(tau.data(), n_);
    const double step_s = duration_s / substeps;
    for (int i = 0; i < substeps; ++i) {
      start_ = state;
      derivative(start_, torque);  // k1
      sum_ = slope_;
      point_ = start_ + (0.5 * step_s) * slope_;
      derivative(point_, torque);  // k2
      sum_ += 2.0 * slope_;
      point_ = start_ + (0.5 * step_s) * slope_;
      derivative(point_, torque);  // k3
      sum_ += 2.0 * slope_;
      point_ = start_ + step_s * slope_;
      derivative(point_, torque);  // k4
      sum_ += slope_;
      state = start_ + (step_s / 6.0) * sum_;
    }
  }

  // Link acceleration of the rebuilt model, M^-1 (tau - C v - G), as advance computes it: checks
  // the model against pinocchio.aba.
  VectorXd aba(const Eigen::Ref<const VectorXd> &q, const Eigen::Ref<const VectorXd> &v,
               const Eigen::Ref<const VectorXd> &tau) {
    const long n = static_cast<long>(n_);
    if (q.size() != n || v.size() != n || tau.size() != n)
      throw std::invalid_argument("q, v and tau must have " + std::to_string(n) + " entries");
    return pinocchio::aba(model_, data_, q, v, tau, kConvention);
  }

 private:
  // slope_ = d/dt [q, v, theta, theta'] at x
  void derivative(const VectorXd &x, const Map<const VectorXd> &tau) {
    const long n = static_cast<long>(n_);
    const auto q = x.segment(0, n);
    const auto v = x.segment(n, n);
    const auto theta_dot = x.segment(3 * n, n);
    h_ = k_.cwiseProduct(x.segment(2 * n, n) - q);
    slope_.segment(0, n) = v;
    slope_.segment(n, n) = pinocchio::aba(model_, data_, q, v, h_, kConvention);
    slope_.segment(2 * n, n) = theta_dot;
    if (!friction_) {
      slope_.segment(3 * n, n) = j_inv_.cwiseProduct(tau - d_.cwiseProduct(theta_dot) - h_);
      return;
    }
    for (long i = 0; i < n; ++i) {  // as fjrc_sim.friction.FrictionModel.torque writes it
      const double w = theta_dot(i), r = w / stribeck_(i);
      friction_torque_(i) = (coulomb_(i) + (static_(i) - coulomb_(i)) * std::exp(-(r * r))) *
                                std::tanh(w / sign_velocity_) +
                            viscous_(i) * w;
    }
    slope_.segment(3 * n, n) =
        j_inv_.cwiseProduct(tau - d_.cwiseProduct(theta_dot) - h_ - friction_torque_);
  }

  size_t n_;
  Model model_;
  Data data_;
  VectorXd k_, d_, j_inv_;
  VectorXd h_, start_, point_, slope_, sum_;
  bool friction_ = false;
  VectorXd coulomb_, static_, stribeck_, viscous_, friction_torque_;
  double sign_velocity_ = 1.0;
};


typedef Eigen::Matrix<double, 6, 1> Vector6;
typedef Eigen::Matrix<double, 6, 6> Matrix6;

// Spatial vectors in Pinocchio's order: motion (linear v, angular w), force (force f, moment n).
// a x b of two motions: (w_a x v_b + v_a x w_b, w_a x w_b)
Vector6 motion_cross(const Vector6 &a, const Vector6 &b) {
  Vector6 r;
  r.head<3>() = a.tail<3>().cross(b.head<3>()) + a.head<3>().cross(b.tail<3>());
  r.tail<3>() = a.tail<3>().cross(b.tail<3>());
  return r;
}

// m x* f of a motion and a force: (w x f, w x n + v x f)
Vector6 force_cross(const Vector6 &m, const Vector6 &f) {
  Vector6 r;
  r.head<3>() = m.tail<3>().cross(f.head<3>());
  r.tail<3>() = m.tail<3>().cross(f.tail<3>()) + m.head<3>().cross(f.head<3>());
  return r;
}

Eigen::Matrix3d skew(const Eigen::Vector3d &p) {
  Eigen::Matrix3d x;
  x << 0.0, -p(2), p(1), p(2), 0.0, -p(0), -p(1), p(0), 0.0;
  return x;
}

// the matrix of (m x): [[w]x, [v]x; 0, [w]x]
Matrix6 motion_cross_matrix(const Vector6 &m) {
  Matrix6 x = Matrix6::Zero();
  x.topLeftCorner<3, 3>() = skew(m.tail<3>());
  x.topRightCorner<3, 3>() = skew(m.head<3>());
  x.bottomRightCorner<3, 3>() = skew(m.tail<3>());
  return x;
}

class DesiredTorque {
 public:
  DesiredTorque(const std::vector<std::string> &joint_types, const std::vector<int> &parents,
                Input<nb::shape<-1, 4, 4>> placements, Input<nb::shape<-1, 3>> axes,
                Input<nb::ndim<1>> masses_kg, Input<nb::shape<-1, 3>> levers_m,
                Input<nb::shape<-1, 3, 3>> rotational_inertias_kg_m2, Input<nb::shape<6>> gravity_m_s2)
      : n_(joint_types.size()),
        model_(build_model({joint_types, parents, placements, axes, masses_kg, levers_m,
                            rotational_inertias_kg_m2, gravity_m_s2})),
        data_(model_) {
    for (size_t i = 0; i < n_; ++i)
      if (parents[i] != static_cast<int>(i))
        throw std::invalid_argument("DesiredTorque needs a serial chain: joint " + std::to_string(i + 1) +
                                    "'s parent must be joint " + std::to_string(i));
    gravity_acceleration_ = -model_.gravity.toVector();  // a_0 = -g
    axis_.resize(4 * n_);
    velocity_.resize(n_);
    acceleration_.resize(n_);
    jerk_.resize(n_);
    snap_.resize(n_);
  }

  size_t joints() const { return n_; }

  // h_d, h_d', h_d'' (samples, 3, n) at samples of q_d to its 4th derivative (each (samples, n))
  nb::ndarray<nb::numpy, double, nb::ndim<3>> evaluate_batch(Input<nb::ndim<2>> q, Input<nb::ndim<2>> qd,
                                                              Input<nb::ndim<2>> qdd, Input<nb::ndim<2>> q3,
                                                              Input<nb::ndim<2>> q4) {
    const size_t samples = q.shape(0);
    for (const auto *x : {&q, &qd, &qdd, &q3, &q4})
      if (x->shape(0) != samples || x->shape(1) != n_)
        throw std::invalid_argument("q, qd, qdd, q3 and q4 must all be (samples, " + std::to_string(n_) +
                                    ")");
    double *out = new double[samples * 3 * n_];
    nb::capsule owner(out, [](void *p) noexcept { delete[] static_cast<double *>(p); });
    for (size_t t = 0; t < samples; ++t)
      evaluate(q.data() + t * n_, qd.data() + t * n_, qdd.data() + t * n_, q3.data() + t * n_,
               q4.data() + t * n_, out + t * 3 * n_);
    return nb::ndarray<nb::numpy, double, nb::ndim<3>>(out, {samples, 3, n_}, owner);
  }

 private:
  // The recursion of DesiredTorqueModel.evaluate_batch for one sample; out: h, h', h'' (3, n)
  void evaluate(const double *q, const double *qd, const double *qdd, const double *q3, const double *q4,
                double *out) {
    const long n = static_cast<long>(n_);
    pinocchio::computeJointJacobians(model_, data_, Map<const VectorXd>(q, n));
    Vector6 velocity = Vector6::Zero(), acceleration = Vector6::Zero(), jerk = Vector6::Zero(),
            snap = Vector6::Zero();
    for (size_t b = 0; b < n_; ++b) {  // outwards: S_b and its derivatives, the body's motion
      Vector6 &s0 = axis_[4 * b], &s1 = axis_[4 * b + 1], &s2 = axis_[4 * b + 2], &s3 = axis_[4 * b + 3];
      s0 = data_.J.col(b);
      velocity += s0 * qd[b];
      s1 = motion_cross(velocity, s0);
      acceleration += s0 * qdd[b] + s1 * qd[b];
      s2 = motion_cross(acceleration, s0) + motion_cross(velocity, s1);
      jerk += s0 * q3[b] + 2.0 * s1 * qdd[b] + s2 * qd[b];
      s3 = motion_cross(jerk, s0) + 2.0 * motion_cross(acceleration, s1) + motion_cross(velocity, s2);
      snap += s0 * q4[b] + 3.0 * s1 * q3[b] + 3.0 * s2 * qdd[b] + s3 * qd[b];
      velocity_[b] = velocity;
      acceleration_[b] = acceleration;
      jerk_[b] = jerk;
      snap_[b] = snap;
    }
    Vector6 subtree[3] = {Vector6::Zero(), Vector6::Zero(), Vector6::Zero()};
    for (long b = n - 1; b >= 0; --b) {  // inwards: each body's force and its derivatives, summed
      const Vector6 &v = velocity_[b], &a = acceleration_[b], &j = jerk_[b], &s = snap_[b];
      // I' = v x* I - I (v x), I'' = a x* I - I (a x) + v x* I' - I' (v x); x* = -(x)^T
      const Matrix6 inertia = data_.oMi[b + 1].act(model_.inertias[b + 1]).matrix();
      const Matrix6 cross_v = motion_cross_matrix(v), cross_a = motion_cross_matrix(a);
      const Matrix6 inertia_1 = -cross_v.transpose() * inertia - inertia * cross_v;
      const Matrix6 inertia_2 = -cross_a.transpose() * inertia - inertia * cross_a -
                                cross_v.transpose() * inertia_1 - inertia_1 * cross_v;
      const Vector6 a_g = a + gravity_acceleration_;
      const Vector6 momentum = inertia * v;  // p = I v and its derivatives
      const Vector6 momentum_1 = inertia_1 * v + inertia * a;
      const Vector6 momentum_2 = inertia_2 * v + 2.0 * (inertia_1 * a) + inertia * j;
      subtree[0] += inertia * a_g + force_cross(v, momentum);
      subtree[1] += inertia_1 * a_g + inertia * j + force_cross(a, momentum) + force_cross(v, momentum_1);
      subtree[2] += inertia_2 * a_g + 2.0 * (inertia_1 * j) + inertia * s + force_cross(j, momentum) +
                    2.0 * force_cross(a, momentum_1) + force_cross(v, momentum_2);
      const Vector6 &s0 = axis_[4 * b], &s1 = axis_[4 * b + 1], &s2 = axis_[4 * b + 2];
      out[b] = s0.dot(subtree[0]);
      out[n + b] = s1.dot(subtree[0]) + s0.dot(subtree[1]);
      out[2 * n + b] = s2.dot(subtree[0]) + 2.0 * s1.dot(subtree[1]) + s0.dot(subtree[2]);
    }
  }

  size_t n_;
  Model model_;
  Data data_;
  Vector6 gravity_acceleration_;
  std::vector<Vector6, Eigen::aligned_allocator<Vector6>> axis_, velocity_, acceleration_, jerk_, snap_;
};

// sum_p c[piece, p] x^p (c: (pieces, degree + 1, n)) and its first derivatives.size(0) - 1
// derivatives in x, the m-th times scale^m, into out (derivatives, n): the controller's one-instant
// reference sample (Taylor coefficients, x the time into the piece) and h_d table read (x the
// position in the interval, scale its inverse width), each one call instead of ~10 numpy ones
void polynomial_derivatives(Input<nb::ndim<3>> coefficients, size_t piece, double x, double scale,
                            nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu> out) {
  const size_t terms = coefficients.shape(1), n = coefficients.shape(2), orders = out.shape(0);
  if (piece >= coefficients.shape(0))
    throw std::invalid_argument("piece " + std::to_string(piece) + " of " +
                                std::to_string(coefficients.shape(0)));
  if (out.shape(1) != n || orders > terms)
    throw std::invalid_argument("out must be (at most " + std::to_string(terms) + ", " + std::to_string(n) + ")");
  const double *c = coefficients.data() + piece * terms * n;
  double *o = out.data();
  std::vector<double> falling(terms);  // p! / (p - m)!, the weight of c_p in the m-th derivative
  double factor = 1.0;                  // scale^m
  for (size_t m = 0; m < orders; ++m, factor *= scale) {
    for (size_t p = m; p < terms; ++p) {
      falling[p] = 1.0;
      for (size_t k = 0; k < m; ++k) falling[p] *= static_cast<double>(p - k);
    }
    for (size_t j = 0; j < n; ++j) {
      // Horner on d^m/dx^m: sum_{p >= m} p! / (p - m)! c_p x^(p - m)
      double value = 0.0;
      for (size_t p = terms; p-- > m;) value = value * x + falling[p] * c[p * n + j];
      o[m * n + j] = value * factor;
    }
  }
}

// The rows CtHinfLaw.update writes, in this order (fjrc_controller.control.laws.CT_HINF_SIGNALS, then tau)
constexpr int kCtHinfRows = 12;

class CtHinfLaw {
 public:
  // robust_bandwidth (n,) > 0 selects the scheduled robust term -W N^ s; empty, the certificate's
  // -(R^T R)^-1 N^^-1 P s with p_matrix and negative_rtr_inverse = -(R^T R)^-1 (n, n)
  CtHinfLaw(const std::vector<std::string> &joint_types, const std::vector<int> &parents,
            Input<nb::shape<-1, 4, 4>> placements, Input<nb::shape<-1, 3>> axes, Input<nb::ndim<1>> masses_kg,
            Input<nb::shape<-1, 3>> levers_m, Input<nb::shape<-1, 3, 3>> rotational_inertias_kg_m2,
            Input<nb::shape<6>> gravity_m_s2, Input<nb::ndim<1>> reflected_inertia_kg_m2,
            Input<nb::ndim<1>> motor_damping_nm_s_per_rad, Input<nb::ndim<1>> stiffness_nm_per_rad,
            Input<nb::ndim<1>> lambda1_per_s, Input<nb::ndim<1>> lambda2_per_s2,
            Input<nb::ndim<1>> elastic_kp_per_s, Input<nb::ndim<1>> elastic_kd_per_s,
            Input<nb::ndim<1>> integral_limit_rad_s, Input<nb::ndim<1>> robust_bandwidth_rad_per_s,
            Input<nb::ndim<2>> p_matrix, Input<nb::ndim<2>> negative_rtr_inverse)
      : n_(joint_types.size()),
        model_(build_model({joint_types, parents, placements, axes, masses_kg, levers_m,
                            rotational_inertias_kg_m2, gravity_m_s2})),
        data_(model_) {
    const long n = static_cast<long>(n_);
    auto vector = [&](const char *name, const Input<nb::ndim<1>> &x) {
      check_vector(name, x.shape(0), n_, x.stride(0));
      return VectorXd(Map<const VectorXd>(x.data(), n));
    };
    j_ = vector("reflected_inertia_kg_m2", reflected_inertia_kg_m2);
    d_ = vector("motor_damping_nm_s_per_rad", motor_damping_nm_s_per_rad);
    k_ = vector("stiffness_nm_per_rad", stiffness_nm_per_rad);
    l1_ = vector("lambda1_per_s", lambda1_per_s);
    l2_ = vector("lambda2_per_s2", lambda2_per_s2);
    kp_ = vector("elastic_kp_per_s", elastic_kp_per_s);
    kd_ = vector("elastic_kd_per_s", elastic_kd_per_s);
    limit_ = vector("integral_limit_rad_s", integral_limit_rad_s);
    scheduled_ = robust_bandwidth_rad_per_s.shape(0) != 0;
    if (scheduled_) {
      bandwidth_ = vector("robust_bandwidth_rad_per_s", robust_bandwidth_rad_per_s);
    } else {
      for (const auto *m : {&p_matrix, &negative_rtr_inverse})
        if (m->shape(0) != n_ || m->shape(1) != n_)
          throw std::invalid_argument("P and -(R^T R)^-1 must be " + std::to_string(n_) + "x" +
                                      std::to_string(n_) + " without a scheduled bandwidth");
      p_ = Eigen::Map<const Eigen::Matrix<double, -1, -1, Eigen::RowMajor>>(p_matrix.data(), n, n);
      negative_rtr_inverse_ =
          Eigen::Map<const Eigen::Matrix<double, -1, -1, Eigen::RowMajor>>(negative_rtr_inverse.data(), n, n);
    }
    // the (J^/K^) and (D^/K^) factors as laws.py divides them, once
    j_over_k_ = j_.cwiseQuotient(k_);
    d_over_k_ = d_.cwiseQuotient(k_);
    integral_ = VectorXd::Zero(n);
    lu_ = Eigen::PartialPivLU<Eigen::MatrixXd>(n);
  }

  size_t joints() const { return n_; }

  void reset() { integral_.setZero(); }

  // out (12, n): e, e', Int(e), a_r, v_r, s, e_r, e_r', h_d, tau_ct, tau_ro, tau (tau = tau_ct + tau_ro)
  void update(Input<nb::ndim<1>> q, Input<nb::ndim<1>> v, Input<nb::ndim<1>> theta,
              Input<nb::ndim<1>> theta_dot, Input<nb::ndim<1>> ref_q, Input<nb::ndim<1>> ref_qd,
              Input<nb::ndim<1>> ref_qdd, Input<nb::ndim<1>> h_d, Input<nb::ndim<1>> h_d_dot,
              Input<nb::ndim<1>> h_d_ddot, double dt,
              nb::ndarray<double, nb::shape<kCtHinfRows, -1>, nb::c_contig, nb::device::cpu> out) {
    const long n = static_cast<long>(n_);
    const char *names[] = {"q", "v", "theta", "theta_dot", "ref_q", "ref_qd", "ref_qdd", "h_d", "h_d_dot",
                           "h_d_ddot"};
    const Input<nb::ndim<1>> *inputs[] = {&q, &v, &theta, &theta_dot, &ref_q, &ref_qd, &ref_qdd, &h_d,
                                          &h_d_dot, &h_d_ddot};
    for (int i = 0; i < 10; ++i) check_vector(names[i], inputs[i]->shape(0), n_, inputs[i]->stride(0));
    if (out.shape(1) != n_)
      throw std::invalid_argument("out must be (" + std::to_string(kCtHinfRows) + ", " + std::to_string(n_) + ")");
    auto in = [n](const Input<nb::ndim<1>> &x) { return Map<const VectorXd>(x.data(), n); };
    const auto q_ = in(q), v_ = in(v), theta_ = in(theta), theta_dot_ = in(theta_dot);
    const auto ref_q_ = in(ref_q), ref_qd_ = in(ref_qd), ref_qdd_ = in(ref_qdd);
    const auto h_ = in(h_d), h_dot_ = in(h_d_dot), h_ddot_ = in(h_d_ddot);
    auto row = [&](int r) { return Map<VectorXd>(out.data() + r * n, n); };
    auto e = row(0), e_dot = row(1), int_e = row(2), a_r = row(3), v_r = row(4), s = row(5);
    auto e_r = row(6), e_r_dot = row(7), h_out = row(8), tau_ct = row(9), tau_ro = row(10), tau = row(11);
    e = ref_q_ - q_;
    e_dot = ref_qd_ - v_;
    integral_ = (integral_ + e * dt).cwiseMax(-limit_).cwiseMin(limit_);
    int_e = integral_;
    v_r = ref_qd_ + l1_.cwiseProduct(e) + l2_.cwiseProduct(int_e);
    a_r = ref_qdd_ + l1_.cwiseProduct(e_dot) + l2_.cwiseProduct(e);
    s = v_ - v_r;
    e_r = h_ - k_.cwiseProduct(theta_ - q_);
    e_r_dot = h_dot_ - k_.cwiseProduct(theta_dot_ - v_);
    h_out = h_;
    pinocchio::crba(model_, data_, q_, kConvention);
    data_.M.triangularView<Eigen::StrictlyLower>() = data_.M.transpose().triangularView<Eigen::StrictlyLower>();
    data_.M.diagonal() += j_;  // N^ = M^ + J^
    const Eigen::MatrixXd &inertia = data_.M;
    const Eigen::MatrixXd &coriolis = pinocchio::computeCoriolisMatrix(model_, data_, q_, v_);
    const VectorXd &gravity = pinocchio::computeGeneralizedGravity(model_, data_, q_);
    tau_ct = inertia * a_r + coriolis * v_r + d_.cwiseProduct(v_r) + gravity +
             j_over_k_.cwiseProduct(h_ddot_ + kd_.cwiseProduct(e_r_dot)) +
             d_over_k_.cwiseProduct(h_dot_ + kp_.cwiseProduct(e_r));
    if (scheduled_) {
      tau_ro = -bandwidth_.cwiseProduct(inertia * s);
    } else {
      lu_.compute(inertia);
      tau_ro = negative_rtr_inverse_ * lu_.solve(p_ * s);
    }
    tau = tau_ct + tau_ro;
  }

 private:
  size_t n_;
  Model model_;
  Data data_;
  VectorXd j_, d_, k_, l1_, l2_, kp_, kd_, limit_, bandwidth_, j_over_k_, d_over_k_, integral_;
  Eigen::MatrixXd p_, negative_rtr_inverse_;
  bool scheduled_ = false;
  Eigen::PartialPivLU<Eigen::MatrixXd> lu_;
};

}  // namespace

NB_MODULE(fjrc_kernel, m) {
  m.doc() =
      "The flexible-joint plant's RK4 period (fjrc_sim.plant), h_d with its exact time derivatives "
      "(fjrc_controller.control.desired_torque) and the ct_hinf law's tick (fjrc_controller.control.laws), compiled";
  nb::class_<FlexibleJointStep>(m, "FlexibleJointStep")
      .def(nb::init<const std::vector<std::string> &, const std::vector<int> &, Input<nb::shape<-1, 4, 4>>,
                    Input<nb::shape<-1, 3>>, Input<nb::ndim<1>>, Input<nb::shape<-1, 3>>,
                    Input<nb::shape<-1, 3, 3>>, Input<nb::shape<6>>, Input<nb::ndim<1>>, Input<nb::ndim<1>>,
                    Input<nb::ndim<1>>>(),
           nb::arg("joint_types"), nb::arg("parents"), nb::arg("placements"), nb::arg("axes"),
           nb::arg("masses_kg"), nb::arg("levers_m"), nb::arg("rotational_inertias_kg_m2"),
           nb::arg("gravity_m_s2"), nb::arg("stiffness_nm_per_rad"), nb::arg("motor_damping_nm_s_per_rad"),
           nb::arg("inverse_inertia_per_kg_m2"))
      .def_prop_ro("joints", &FlexibleJointStep::joints)
      .def("advance", &FlexibleJointStep::advance, nb::arg("x").noconvert(), nb::arg("tau").noconvert(),
           nb::arg("duration_s"), nb::arg("substeps"),
           "Advance x = [q, v, theta, theta'] in place by duration_s with substeps RK4 steps, tau held.")
      .def("set_friction", &FlexibleJointStep::set_friction, nb::arg("coulomb_nm"), nb::arg("static_nm"),
           nb::arg("stribeck_velocity_rad_s"), nb::arg("viscous_nm_s_per_rad"),
           nb::arg("sign_velocity_rad_s"),
           "Motor-side friction (Fc + (Fs - Fc) exp(-(w / ws)^2)) tanh(w / w_eps) + Fv w per joint, "
           "w = theta' (fjrc_sim.friction); all zero turns it off.")
      .def_prop_ro("has_friction", &FlexibleJointStep::has_friction)
      .def("aba", &FlexibleJointStep::aba, nb::arg("q"), nb::arg("v"), nb::arg("tau"));
  nb::class_<DesiredTorque>(m, "DesiredTorque")
      .def(nb::init<const std::vector<std::string> &, const std::vector<int> &, Input<nb::shape<-1, 4, 4>>,
                    Input<nb::shape<-1, 3>>, Input<nb::ndim<1>>, Input<nb::shape<-1, 3>>,
                    Input<nb::shape<-1, 3, 3>>, Input<nb::shape<6>>>(),
           nb::arg("joint_types"), nb::arg("parents"), nb::arg("placements"), nb::arg("axes"),
           nb::arg("masses_kg"), nb::arg("levers_m"), nb::arg("rotational_inertias_kg_m2"),
           nb::arg("gravity_m_s2"))
      .def_prop_ro("joints", &DesiredTorque::joints)
      .def("evaluate_batch", &DesiredTorque::evaluate_batch, nb::arg("q"), nb::arg("qd"), nb::arg("qdd"),
           nb::arg("q3"), nb::arg("q4"),
           "h_d, h_d', h_d'' as a (samples, 3, joints) array at samples of q_d to its 4th derivative "
           "(each (samples, joints), rad and rad/s^k).");
  m.def("polynomial_derivatives", &polynomial_derivatives, nb::arg("coefficients"), nb::arg("piece"),
        nb::arg("x"), nb::arg("scale"), nb::arg("out").noconvert(),
        "out[m] = scale^m d^m/dx^m sum_p coefficients[piece, p] x^p for m < len(out).");
  nb::class_<CtHinfLaw>(m, "CtHinfLaw")
      .def(nb::init<const std::vector<std::string> &, const std::vector<int> &, Input<nb::shape<-1, 4, 4>>,
                    Input<nb::shape<-1, 3>>, Input<nb::ndim<1>>, Input<nb::shape<-1, 3>>,
                    Input<nb::shape<-1, 3, 3>>, Input<nb::shape<6>>, Input<nb::ndim<1>>, Input<nb::ndim<1>>,
                    Input<nb::ndim<1>>, Input<nb::ndim<1>>, Input<nb::ndim<1>>, Input<nb::ndim<1>>,
                    Input<nb::ndim<1>>, Input<nb::ndim<1>>, Input<nb::ndim<1>>, Input<nb::ndim<2>>,
                    Input<nb::ndim<2>>>(),
           nb::arg("joint_types"), nb::arg("parents"), nb::arg("placements"), nb::arg("axes"),
           nb::arg("masses_kg"), nb::arg("levers_m"), nb::arg("rotational_inertias_kg_m2"),
           nb::arg("gravity_m_s2"), nb::arg("reflected_inertia_kg_m2"), nb::arg("motor_damping_nm_s_per_rad"),
           nb::arg("stiffness_nm_per_rad"), nb::arg("lambda1_per_s"), nb::arg("lambda2_per_s2"),
           nb::arg("elastic_kp_per_s"), nb::arg("elastic_kd_per_s"), nb::arg("integral_limit_rad_s"),
           nb::arg("robust_bandwidth_rad_per_s"), nb::arg("p_matrix"), nb::arg("negative_rtr_inverse"))
      .def_prop_ro("joints", &CtHinfLaw::joints)
      .def("reset", &CtHinfLaw::reset, "Zero the link-error integral.")
      .def("update", &CtHinfLaw::update, nb::arg("q"), nb::arg("v"), nb::arg("theta"), nb::arg("theta_dot"),
           nb::arg("ref_q"), nb::arg("ref_qd"), nb::arg("ref_qdd"), nb::arg("h_d"), nb::arg("h_d_dot"),
           nb::arg("h_d_ddot"), nb::arg("dt"), nb::arg("out").noconvert(),
           "One tick into out (12, joints): e, e', Int(e), a_r, v_r, s, e_r, e_r', h_d, tau_ct, tau_ro, tau.");
}
