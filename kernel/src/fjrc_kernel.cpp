// One control period of the flexible-joint plant of equations (1)-(2) as one call: RK4 sub-steps
// on Pinocchio's ABA, as src/fjrc_sim/plant.py writes them (FlexibleJointPlant.derivative):
//
//   q' = v,  v' = aba(q, v, h),  theta'' = (tau - D theta' - h) / J,  h = K (theta - q).
//
// Pinocchio is used header-only: the model is rebuilt here from the arrays Python reads off
// its pinocchio.Model (fjrc_sim.plant.compiled_step), so nothing links libpinocchio. ABA runs in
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

class FlexibleJointStep {
 public:
  FlexibleJointStep(const std::vector<std::string> &joint_types, const std::vector<int> &parents,
                    Input<nb::shape<-1, 4, 4>> placements, Input<nb::shape<-1, 3>> axes,
                    Input<nb::ndim<1>> masses_kg, Input<nb::shape<-1, 3>> levers_m,
                    Input<nb::shape<-1, 3, 3>> rotational_inertias_kg_m2,
                    Input<nb::shape<6>> gravity_m_s2, Input<nb::ndim<1>> stiffness_nm_per_rad,
                    Input<nb::ndim<1>> motor_damping_nm_s_per_rad,
                    Input<nb::ndim<1>> inverse_inertia_per_kg_m2)
      : n_(joint_types.size()) {
    const size_t n = n_;
    if (parents.size() != n || placements.shape(0) != n || axes.shape(0) != n ||
        masses_kg.shape(0) != n || levers_m.shape(0) != n || rotational_inertias_kg_m2.shape(0) != n ||
        stiffness_nm_per_rad.shape(0) != n || motor_damping_nm_s_per_rad.shape(0) != n ||
        inverse_inertia_per_kg_m2.shape(0) != n)
      throw std::invalid_argument("every per-joint array must have one row per joint (" +
                                  std::to_string(n) + ")");
    for (size_t i = 0; i < n; ++i) {
      if (parents[i] < 0 || static_cast<size_t>(parents[i]) > i)
        throw std::invalid_argument("joint " + std::to_string(i + 1) + ": parent " +
                                    std::to_string(parents[i]) + " is not an earlier joint");
      const double *t = placements.data() + 16 * i;
      Eigen::Matrix3d rotation;
      rotation << t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10];
      const Eigen::Vector3d translation(t[3], t[7], t[11]);
      const auto id = model_.addJoint(parents[i], joint_model(joint_types[i], axes.data() + 3 * i),
                                      pinocchio::SE3(rotation, translation),
                                      "joint_" + std::to_string(i + 1));
      const double *c = levers_m.data() + 3 * i;
      const double *r = rotational_inertias_kg_m2.data() + 9 * i;
      Eigen::Matrix3d inertia;
      inertia << r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8];
      // assigned, not appendBodyToJoint: adding to the zero inertia would round the lever
      model_.inertias[id] = pinocchio::Inertia(masses_kg(i), Eigen::Vector3d(c[0], c[1], c[2]), inertia);
    }
    if (static_cast<size_t>(model_.nq) != n || static_cast<size_t>(model_.nv) != n)
      throw std::invalid_argument("the model must have one coordinate per joint");
    const double *g = gravity_m_s2.data();
    model_.gravity = pinocchio::Motion(Eigen::Vector3d(g[0], g[1], g[2]), Eigen::Vector3d(g[3], g[4], g[5]));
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
    slope_.segment(3 * n, n) = j_inv_.cwiseProduct(tau - d_.cwiseProduct(theta_dot) - h_);
  }

  size_t n_;
  Model model_;
  Data data_;
  VectorXd k_, d_, j_inv_;
  VectorXd h_, start_, point_, slope_, sum_;
};

}  // namespace

NB_MODULE(fjrc_kernel, m) {
  m.doc() = "The flexible-joint plant's RK4 period as one compiled call (fjrc_sim.plant)";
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
      .def("aba", &FlexibleJointStep::aba, nb::arg("q"), nb::arg("v"), nb::arg("tau"));
}
