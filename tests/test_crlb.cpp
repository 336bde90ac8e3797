// Tests of the Cramér-Rao bounds against a finite-difference Fisher information of the raw model.
#include <magarray/crlb.hpp>
#include <magarray/sim/dataset.hpp>

#include "test_util.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>

#include <cmath>
#include <functional>
#include <limits>
#include <vector>

namespace magarray {
namespace {

using test::Scalars;
using MatX = Eigen::MatrixXd;
using VecX = Eigen::VectorXd;

// Per-type agreement with the double reference, about 10x the largest error measured:
// float 2e-4 (single, paper band) and 1.4e-3 (joint, cancelling rank-2 Schur updates);
// double is limited by the central differences (2e-8 single, 2e-10 joint).
template <class S>
struct CrlbTol;
template <>
struct CrlbTol<float> {
  static constexpr double single = 2e-3, joint = 1e-2;
};
template <>
struct CrlbTol<double> {
  static constexpr double single = 2e-7, joint = 1e-8;
};

std::vector<Eigen::Vector3d> random_directions(sim::NormalSampler& rng, int M) {
  std::vector<Eigen::Vector3d> u;
  for (int k = 0; k < M; ++k) u.push_back(test::random_unit(rng));
  return u;
}

// The paper's body-frame field directions (±20° tilt, one yaw turn), M samples.
std::vector<Eigen::Vector3d> paper_directions(int M) {
  sim::ScenarioParams p;
  p.samples = static_cast<std::uint64_t>(M);
  sim::Scenario<double, 1> sc(p);
  std::vector<Eigen::Vector3d> u;
  for (int k = 0; k < M; ++k)
    u.push_back(sc.field_body(static_cast<std::uint64_t>(k)).normalized());
  return u;
}

// Reference polar factor M (MᵀM)^(-1/2), independent of the library's SVD.
Eigen::Matrix3d polar_ref(const Eigen::Matrix3d& M) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(M.transpose() * M);
  return M * es.operatorInverseSqrt();
}

Eigen::Vector3d rotation_log(const Eigen::Matrix3d& E) {
  const Eigen::AngleAxisd aa(E);
  return aa.angle() * aa.axis();
}

// Central-difference Jacobian of f: R^n -> R^m at x.
MatX numeric_jacobian(const std::function<VecX(const VecX&)>& f, const VecX& x, double h) {
  const VecX f0 = f(x);
  MatX J(f0.size(), x.size());
  for (int j = 0; j < x.size(); ++j) {
    VecX xp = x, xm = x;
    xp(j) += h;
    xm(j) -= h;
    J.col(j) = (f(xp) - f(xm)) / (2 * h);
  }
  return J;
}

// Pseudo-inverse of a symmetric PSD matrix that drops the `null` smallest eigenvalues
// (the gauge), after checking they are negligible.
MatX gauge_pinv(const MatX& A, int null) {
  Eigen::SelfAdjointEigenSolver<MatX> es(A);
  const VecX l = es.eigenvalues();
  EXPECT_LT(std::abs(l(null - 1)), 1e-7 * l(l.size() - 1)) << "gauge direction not null";
  EXPECT_GT(l(null), 1e-9 * l(l.size() - 1)) << "information singular beyond the gauge";
  VecX li = VecX::Zero(l.size());
  for (int i = null; i < l.size(); ++i) li(i) = 1.0 / l(i);
  return es.eigenvectors() * li.asDiagonal() * es.eigenvectors().transpose();
}

// Tangent-space point on the sphere: u(δ) = normalize(u + P δ).
Eigen::Vector3d sphere_plus(const Eigen::Vector3d& u, double d0, double d1) {
  const Eigen::Matrix<double, 3, 2> P = detail::tangent_basis<double>(u);
  return (u + P.col(0) * d0 + P.col(1) * d1).normalized();
}

// Reference single-sensor covariance of (vec R, b): numeric Jacobian of the whitened
// residuals W r (W = L⁻¹ for the noise covariance Σ = L Lᵀ) in the full, un-gauged
// parameters (vec C, b, 2 per direction), Fisher information JᵀJ, its pseudo-inverse over
// the 3 gauge directions, numeric delta method.
Eigen::Matrix<double, 12, 12> reference_single(const Eigen::Matrix3d& C, const Eigen::Vector3d& b,
                                               double F, const Eigen::Matrix3d& noise,
                                               const std::vector<Eigen::Vector3d>& u) {
  const Eigen::Matrix3d W =
      Eigen::Matrix3d(noise.llt().matrixL()).inverse();  // whitening: W Σ Wᵀ = I
  const int M = static_cast<int>(u.size());
  VecX x0 = VecX::Zero(12 + 2 * M);
  x0.head<9>() = Eigen::Map<const Eigen::Matrix<double, 9, 1>>(C.data());
  x0.segment<3>(9) = b;
  const auto residuals = [&](const VecX& x) {
    const Eigen::Matrix3d Cx = Eigen::Map<const Eigen::Matrix3d>(x.data());
    VecX r(3 * M);
    for (int k = 0; k < M; ++k) {
      const Eigen::Vector3d uk =
          sphere_plus(u[static_cast<std::size_t>(k)], x(12 + 2 * k), x(13 + 2 * k));
      r.segment<3>(3 * k) = -W * (Cx * F * uk + x.segment<3>(9));  // m̃ is a constant
    }
    return r;
  };
  const MatX J = numeric_jacobian(residuals, x0, 1e-6);
  const MatX cov = gauge_pinv(J.transpose() * J, 3);
  const auto outputs = [&](const VecX& x) {
    const Eigen::Matrix3d Cx = Eigen::Map<const Eigen::Matrix3d>(x.data());
    const Eigen::Matrix3d R = (Cx * Cx.transpose()).inverse();
    VecX o(12);
    o.head<9>() = Eigen::Map<const Eigen::Matrix<double, 9, 1>>(R.data());
    o.tail<3>() = x.segment<3>(9);
    return o;
  };
  const MatX D = numeric_jacobian(outputs, x0, 1e-6);
  return D * cov * D.transpose();
}
Eigen::Matrix<double, 12, 12> reference_single(const Eigen::Matrix3d& C, const Eigen::Vector3d& b,
                                               double F, double sigma,
                                               const std::vector<Eigen::Vector3d>& u) {
  return reference_single(C, b, F, (sigma * sigma * Eigen::Matrix3d::Identity()).eval(), u);
}

template <class S>
class CrlbTest : public ::testing::Test {};
TYPED_TEST_SUITE(CrlbTest, Scalars);

TYPED_TEST(CrlbTest, SingleSensorMatchesFiniteDifferences) {
  using S = TypeParam;
  sim::NormalSampler rng(11);
  const double F = 491.682, sigma = 1.3;
  const Eigen::Matrix3d C =
      (Eigen::Matrix3d() << 0.7, -0.8, 0.4, 1.1, 0.3, -0.1, -0.3, 0.6, 0.7).finished();
  const Eigen::Vector3d b(300, -200, 150);
  for (const auto& u : {random_directions(rng, 40), paper_directions(60)}) {
    const Eigen::Matrix<double, 12, 12> ref = reference_single(C, b, F, sigma, u);
    std::vector<Vector3<S>> us;
    for (const auto& d : u)
      us.push_back(Eigen::Vector3d(F * d).template cast<S>());  // any length: normalized
    const auto cov = crlb<S>(C.cast<S>(), static_cast<S>(F), static_cast<S>(sigma), us);
    ASSERT_TRUE(cov.has_value());
    const Eigen::Matrix<double, 12, 12> got = cov->covariance.template cast<double>();
    EXPECT_LE((got - ref).norm(), CrlbTol<S>::single * ref.norm()) << "\n" << got << "\n\n" << ref;
    EXPECT_LE((got - got.transpose()).norm(), 1e-12 * got.norm() + 1e-30);
    EXPECT_NEAR(static_cast<double>(cov->rms_R()), std::sqrt(ref.topLeftCorner<9, 9>().trace()),
                CrlbTol<S>::single * std::sqrt(ref.topLeftCorner<9, 9>().trace()));
    EXPECT_NEAR(static_cast<double>(cov->rms_b()),
                std::sqrt(ref.bottomRightCorner<3, 3>().trace()) / F,
                CrlbTol<S>::single * std::sqrt(ref.bottomRightCorner<3, 3>().trace()) / F);
  }
}

// Noise of any covariance: per-axis (diagonal) and full, against the reference with the
// whitened residuals; Σ = σ² I is the isotropic bound.
TYPED_TEST(CrlbTest, NoiseCovarianceMatchesFiniteDifferences) {
  using S = TypeParam;
  sim::NormalSampler rng(17);
  const double F = 491.682;
  const Eigen::Matrix3d C =
      (Eigen::Matrix3d() << 0.7, -0.8, 0.4, 1.1, 0.3, -0.1, -0.3, 0.6, 0.7).finished();
  const Eigen::Vector3d b(300, -200, 150);
  const Eigen::Vector3d sigma(2.0, 0.5, 0.8);
  const Eigen::Matrix3d L = test::random_spd(rng, 3.0);
  const Eigen::Matrix3d full = L * L.transpose();
  // (Not the paper's band here: with σx/σy = 4 its weakest direction is below what the
  // finite-difference reference resolves, 1e-9 of the largest eigenvalue.)
  for (const auto& u : {random_directions(rng, 40), random_directions(rng, 90)}) {
    std::vector<Vector3<S>> us;
    for (const auto& d : u) us.push_back(d.template cast<S>());
    const Eigen::Matrix3d diag = sigma.cwiseAbs2().asDiagonal();
    const auto per_axis =
        crlb_per_axis<S>(C.cast<S>(), static_cast<S>(F), sigma.template cast<S>(), us);
    const auto general = crlb<S>(C.cast<S>(), static_cast<S>(F), full.cast<S>(), us);
    ASSERT_TRUE(per_axis && general);
    const auto check = [&](const CalibrationCovariance<S>& got, const Eigen::Matrix3d& noise) {
      const Eigen::Matrix<double, 12, 12> ref = reference_single(C, b, F, noise, u);
      const Eigen::Matrix<double, 12, 12> g = got.covariance.template cast<double>();
      EXPECT_LE((g - ref).norm(), CrlbTol<S>::single * ref.norm()) << "\n" << g << "\n\n" << ref;
    };
    check(*per_axis, diag);
    check(*general, full);
    // σ² I: the isotropic bound.
    const auto iso = crlb<S>(C.cast<S>(), static_cast<S>(F), S(1.3), us);
    const auto iso_m =
        crlb<S>(C.cast<S>(), static_cast<S>(F), Matrix3<S>(S(1.69) * Matrix3<S>::Identity()), us);
    ASSERT_TRUE(iso && iso_m);
    EXPECT_LE(static_cast<double>((iso_m->covariance - iso->covariance).norm()),
              CrlbTol<S>::single * static_cast<double>(iso->covariance.norm()));
  }
}

TYPED_TEST(CrlbTest, NoiseCovarianceRefusesBadInput) {
  using S = TypeParam;
  sim::NormalSampler rng(3);
  std::vector<Vector3<S>> u;
  for (const auto& d : random_directions(rng, 50)) u.push_back(d.cast<S>());
  const Matrix3<S> C = Matrix3<S>::Identity();
  Matrix3<S> N = Matrix3<S>::Identity();
  EXPECT_TRUE(crlb<S>(C, S(1), N, u));
  N(0, 1) = S(0.5);  // not symmetric
  EXPECT_FALSE(crlb<S>(C, S(1), N, u));
  N(1, 0) = S(0.5);  // symmetric now
  EXPECT_TRUE(crlb<S>(C, S(1), N, u));
  N(0, 1) = N(1, 0) = S(2);  // symmetric, indefinite
  EXPECT_FALSE(crlb<S>(C, S(1), N, u));
  N = Matrix3<S>::Identity();
  N(2, 2) = std::numeric_limits<S>::quiet_NaN();
  EXPECT_FALSE(crlb<S>(C, S(1), N, u));
  EXPECT_FALSE(crlb<S>(C, S(1), Matrix3<S>(Matrix3<S>::Zero()), u));
  EXPECT_FALSE(crlb_per_axis<S>(C, S(1), Vector3<S>(S(1), S(0), S(1)), u));
  EXPECT_FALSE(crlb_per_axis<S>(C, S(1), Vector3<S>(S(1), S(-1), S(1)), u));
  EXPECT_FALSE(crlb_per_axis<S>(C, S(0), Vector3<S>(S(1), S(1), S(1)), u));
}

TYPED_TEST(CrlbTest, GaugeAndScaling) {
  using S = TypeParam;
  sim::NormalSampler rng(5);
  const Eigen::Matrix3d C = test::random_spd(rng, 4.0) * test::random_rotation(rng);
  const Eigen::Matrix3d Q = test::random_rotation(rng);
  const auto u = random_directions(rng, 200);
  std::vector<Vector3<S>> us, uq, u2;
  for (const auto& d : u) {
    us.push_back(d.cast<S>());
    uq.push_back((Q.transpose() * d).cast<S>());  // same readings: (C Q)(Qᵀ u) = C u
    u2.push_back(d.cast<S>());
    u2.push_back(d.cast<S>());
  }
  const auto a = crlb<S>(C.cast<S>(), S(2), S(0.01), us);
  const auto g = crlb<S>((C * Q).cast<S>(), S(2), S(0.01), uq);
  const auto s = crlb<S>(C.cast<S>(), S(2), S(0.03), us);
  const auto d = crlb<S>(C.cast<S>(), S(2), S(0.01), u2);
  ASSERT_TRUE(a && g && s && d);
  const double tol = CrlbTol<S>::single * static_cast<double>(a->covariance.norm());
  EXPECT_LE(static_cast<double>((g->covariance - a->covariance).norm()), tol);  // gauge free
  EXPECT_LE(static_cast<double>((s->covariance - S(9) * a->covariance).norm()), 9 * tol);  // ∝ σ²
  EXPECT_LE(static_cast<double>((S(2) * d->covariance - a->covariance).norm()), tol);  // ∝ 1/M
  const auto un = crlb_unified<S>(C.cast<S>(), S(2), S(0.04), 16, us);
  ASSERT_TRUE(un.has_value());
  EXPECT_LE(static_cast<double>((un->covariance - a->covariance).norm()), tol);  // σ/√N
}

TYPED_TEST(CrlbTest, RefusesBadInput) {
  using S = TypeParam;
  sim::NormalSampler rng(3);
  std::vector<Vector3<S>> u;
  for (const auto& d : random_directions(rng, 50)) u.push_back(d.cast<S>());
  const Matrix3<S> C = Matrix3<S>::Identity();
  EXPECT_FALSE(crlb<S>(C, S(0), S(1), u));
  EXPECT_FALSE(crlb<S>(C, S(1), S(0), u));
  EXPECT_FALSE(crlb<S>(C, S(1), std::numeric_limits<S>::quiet_NaN(), u));
  Matrix3<S> Cs = C;
  Cs(2, 2) = S(0);
  EXPECT_FALSE(crlb<S>(Cs, S(1), S(1), u));
  // Directions on one great circle do not determine the ellipsoid.
  std::vector<Vector3<S>> circle;
  for (int k = 0; k < 50; ++k)
    circle.emplace_back(static_cast<S>(std::cos(0.1 * k)), static_cast<S>(std::sin(0.1 * k)), S(0));
  EXPECT_FALSE(crlb<S>(C, S(1), S(1), circle));
  std::vector<Vector3<S>> few(u.begin(), u.begin() + 8);
  EXPECT_FALSE(crlb<S>(C, S(1), S(1), few));
  std::vector<Vector3<S>> bad = u;
  bad[3](1) = std::numeric_limits<S>::infinity();
  EXPECT_FALSE(crlb<S>(C, S(1), S(1), bad));
  EXPECT_FALSE(crlb_unified<S>(C, S(1), S(1), 0, u));
}

// Reference joint covariances (per sensor, unified, relative rotations) from the full,
// un-gauged numeric Fisher information of all residuals of all sensors.
struct JointReference {
  std::vector<Eigen::Matrix<double, 12, 12>> sensors;
  Eigen::Matrix<double, 12, 12> unified;
  std::vector<Eigen::Matrix3d> rot;
};

JointReference reference_joint(const std::vector<Eigen::Matrix3d>& C,
                               const std::vector<double>& sigma, double F,
                               const std::vector<Eigen::Vector3d>& u,
                               const std::vector<Eigen::Matrix3d>& T) {
  const int N = static_cast<int>(C.size()), M = static_cast<int>(u.size());
  const int np = 12 * N;
  VecX x0 = VecX::Zero(np + 2 * M);
  for (int i = 0; i < N; ++i) {
    x0.segment<9>(12 * i) =
        Eigen::Map<const Eigen::Matrix<double, 9, 1>>(C[static_cast<std::size_t>(i)].data());
    x0.segment<3>(12 * i + 9) = Eigen::Vector3d(10.0 * i, -5.0, 3.0);
  }
  const auto Ci = [](const VecX& x, int i) {
    return Eigen::Matrix3d(Eigen::Map<const Eigen::Matrix3d>(x.data() + 12 * i));
  };
  const auto residuals = [&](const VecX& x) {
    VecX r(3 * N * M);
    for (int k = 0; k < M; ++k) {
      const Eigen::Vector3d uk =
          sphere_plus(u[static_cast<std::size_t>(k)], x(np + 2 * k), x(np + 2 * k + 1));
      for (int i = 0; i < N; ++i)
        r.segment<3>(3 * (N * k + i)) =
            -(Ci(x, i) * F * uk + x.segment<3>(12 * i + 9)) / sigma[static_cast<std::size_t>(i)];
    }
    return r;
  };
  const MatX J = numeric_jacobian(residuals, x0, 1e-6);
  const MatX cov = gauge_pinv(J.transpose() * J, 3);
  const Eigen::Matrix3d C0_true = C[0];
  const auto outputs = [&](const VecX& x) {
    VecX o(12 * N + 12 + 3 * N);
    Eigen::Matrix3d Cbar = Eigen::Matrix3d::Zero();
    Eigen::Vector3d bbar = Eigen::Vector3d::Zero();
    const Eigen::Matrix3d Qhat = polar_ref(C0_true.inverse() * Ci(x, 0));
    for (int i = 0; i < N; ++i) {
      const std::size_t si = static_cast<std::size_t>(i);
      const Eigen::Matrix3d c = Ci(x, i);
      const Eigen::Matrix3d R = (c * c.transpose()).inverse();
      o.segment<9>(12 * i) = Eigen::Map<const Eigen::Matrix<double, 9, 1>>(R.data());
      o.segment<3>(12 * i + 9) = x.segment<3>(12 * i + 9);
      Cbar += T[si].transpose() * c / N;
      bbar += T[si].transpose() * x.segment<3>(12 * i + 9) / N;
      const Eigen::Matrix3d P_true = polar_ref(C0_true.inverse() * C[si]);
      const Eigen::Matrix3d P_hat = polar_ref(Ci(x, 0).inverse() * c);
      o.segment<3>(12 * N + 12 + 3 * i) =
          rotation_log((Qhat.transpose() * P_true * Qhat).transpose() * P_hat);
    }
    const Eigen::Matrix3d Rbar = (Cbar * Cbar.transpose()).inverse();
    o.segment<9>(12 * N) = Eigen::Map<const Eigen::Matrix<double, 9, 1>>(Rbar.data());
    o.segment<3>(12 * N + 9) = bbar;
    return o;
  };
  const MatX D = numeric_jacobian(outputs, x0, 1e-6);
  const MatX out = D * cov * D.transpose();
  JointReference ref;
  for (int i = 0; i < N; ++i) {
    ref.sensors.push_back(out.block<12, 12>(12 * i, 12 * i));
    ref.rot.push_back(out.block<3, 3>(12 * N + 12 + 3 * i, 12 * N + 12 + 3 * i));
  }
  ref.unified = out.block<12, 12>(12 * N, 12 * N);
  return ref;
}

TYPED_TEST(CrlbTest, JointArrayMatchesFiniteDifferences) {
  using S = TypeParam;
  sim::NormalSampler rng(21);
  const double F = 2.0;
  const Eigen::Matrix3d C_common = test::random_spd(rng, 3.0) * test::random_rotation(rng);
  std::vector<Eigen::Matrix3d> C, T;
  std::vector<double> sigma;
  for (int i = 0; i < 3; ++i) {
    // Sensors differ by a few degrees of mounting and a little soft iron.
    const Eigen::Matrix3d mount =
        Eigen::AngleAxisd(0.05 * (i + 1), test::random_unit(rng)).toRotationMatrix();
    Eigen::Matrix3d Ci = C_common * mount;
    for (int e = 0; e < 9; ++e) Ci(e / 3, e % 3) += 0.05 * rng();
    C.push_back(Ci);
    T.push_back(Eigen::AngleAxisd(0.3 * i, test::random_unit(rng)).toRotationMatrix());
    sigma.push_back(0.01 * (1.0 + 0.5 * i));
  }
  const auto u = random_directions(rng, 40);
  const JointReference ref = reference_joint(C, sigma, F, u, T);

  std::vector<Matrix3<S>> Cs, Ts;
  std::vector<S> ss;
  std::vector<Vector3<S>> us;
  for (std::size_t i = 0; i < C.size(); ++i) {
    Cs.push_back(C[i].cast<S>());
    Ts.push_back(T[i].cast<S>());
    ss.push_back(static_cast<S>(sigma[i]));
  }
  for (const auto& d : u) us.push_back(d.cast<S>());
  const auto jc = joint_crlb<S>(Cs, ss, static_cast<S>(F), us, Ts);
  ASSERT_TRUE(jc.has_value());
  const double tol = CrlbTol<S>::joint;
  for (std::size_t i = 0; i < C.size(); ++i) {
    const Eigen::Matrix<double, 12, 12> got = jc->sensors[i].covariance.template cast<double>();
    EXPECT_LE((got - ref.sensors[i]).norm(), tol * ref.sensors[i].norm()) << "sensor " << i;
    const Eigen::Matrix3d rot = jc->relative_rotation[i].template cast<double>();
    EXPECT_LE((rot - ref.rot[i]).norm(), tol * ref.rot[1].norm()) << "rotation " << i << "\n"
                                                                  << rot << "\n\n"
                                                                  << ref.rot[i];
  }
  const Eigen::Matrix<double, 12, 12> got_u = jc->unified.covariance.template cast<double>();
  EXPECT_LE((got_u - ref.unified).norm(), tol * ref.unified.norm());
  double mean_tr = 0;
  for (std::size_t i = 1; i < C.size(); ++i) mean_tr += ref.rot[i].trace() / 2.0;
  EXPECT_NEAR(static_cast<double>(jc->rms_relative_angle()), std::sqrt(mean_tr),
              tol * std::sqrt(mean_tr));
}

TYPED_TEST(CrlbTest, JointArrayReducesToSingleAndUnified) {
  using S = TypeParam;
  const Eigen::Matrix3d C =
      (Eigen::Matrix3d() << 0.7, -0.8, 0.4, 1.1, 0.3, -0.1, -0.3, 0.6, 0.7).finished();
  std::vector<Vector3<S>> u;
  for (const auto& d : paper_directions(300)) u.push_back(d.cast<S>());
  const S F = static_cast<S>(491.682), sigma = S(1);
  const auto single = crlb<S>(C.cast<S>(), F, sigma, u);
  const auto j1 = joint_crlb<S>({C.cast<S>()}, {sigma}, F, u);
  ASSERT_TRUE(single && j1);
  const double tol = CrlbTol<S>::single;
  EXPECT_LE(static_cast<double>((j1->sensors[0].covariance - single->covariance).norm()),
            tol * static_cast<double>(single->covariance.norm()));
  EXPECT_LE(static_cast<double>((j1->unified.covariance - single->covariance).norm()),
            tol * static_cast<double>(single->covariance.norm()));
  // Equal sensors and noises: the average is sufficient for (C̄, b̄) at the truth, so the
  // joint bound on the unified calibration equals the single-sensor bound with σ/√N.
  const int N = 4;
  const auto jn =
      joint_crlb<S>(std::vector<Matrix3<S>>(N, C.cast<S>()), std::vector<S>(N, sigma), F, u);
  const auto un = crlb_unified<S>(C.cast<S>(), F, sigma, N, u);
  ASSERT_TRUE(jn && un);
  EXPECT_LE(static_cast<double>((jn->unified.covariance - un->covariance).norm()),
            CrlbTol<S>::joint * static_cast<double>(un->covariance.norm()));
}

// C = G Q: the gauge fix of the bounds and of the joint ML solve.
TYPED_TEST(CrlbTest, GaugeFixSplitsCIntoSymmetricAndOrthogonal) {
  using S = TypeParam;
  sim::NormalSampler rng(21);
  const double tol = test::Tol<S>::rel;
  for (int trial = 0; trial < 20; ++trial) {
    const Matrix3<S> C = (test::random_rotation(rng) * test::random_spd(rng, 10.0)).cast<S>();
    const auto fix = detail::symmetric_gauge_fix(C);
    ASSERT_TRUE(fix.has_value());
    EXPECT_EQ(fix->G, fix->G.transpose());
    EXPECT_LE(test::rel_err(Matrix3<S>(fix->G * fix->G), Matrix3<S>(C * C.transpose())), tol);
    EXPECT_LE(test::rel_err(Matrix3<S>(fix->G_inv * fix->G), Matrix3<S>::Identity()), tol);
    EXPECT_LE(test::rel_err(Matrix3<S>(fix->Q * fix->Q.transpose()), Matrix3<S>::Identity()), tol);
    EXPECT_LE(test::rel_err(Matrix3<S>(fix->G * fix->Q), C), tol);
    // Moving to the gauge: C Qᵀ = G.
    EXPECT_LE(test::rel_err(Matrix3<S>(C * fix->Q.transpose()), fix->G), tol);
  }
  // A symmetric positive definite C is its own gauge.
  const Matrix3<S> G = test::random_spd(rng, 5.0).cast<S>();
  const auto same = detail::symmetric_gauge_fix(G);
  ASSERT_TRUE(same.has_value());
  EXPECT_LE(test::rel_err(same->Q, Matrix3<S>::Identity()), tol);
  Matrix3<S> singular = G;
  singular.col(2) = singular.col(0) + singular.col(1);
  EXPECT_FALSE(detail::symmetric_gauge_fix(singular));
  Matrix3<S> nan = G;
  nan(1, 2) = std::numeric_limits<S>::quiet_NaN();
  EXPECT_FALSE(detail::symmetric_gauge_fix(nan));
}

TYPED_TEST(CrlbTest, JointArrayRefusesBadInput) {
  using S = TypeParam;
  sim::NormalSampler rng(8);
  std::vector<Vector3<S>> u;
  for (const auto& d : random_directions(rng, 30)) u.push_back(d.cast<S>());
  const std::vector<Matrix3<S>> C(2, Matrix3<S>::Identity());
  EXPECT_TRUE(joint_crlb<S>(C, {S(1), S(1)}, S(1), u));
  EXPECT_FALSE(joint_crlb<S>(C, {S(1)}, S(1), u));
  EXPECT_FALSE(joint_crlb<S>(C, {S(1), S(-1)}, S(1), u));
  EXPECT_FALSE(joint_crlb<S>(C, {S(1), S(1)}, S(0), u));
  EXPECT_FALSE(joint_crlb<S>(C, {S(1), S(1)}, S(1), u, {Matrix3<S>::Identity()}));
  EXPECT_FALSE(joint_crlb<S>({Matrix3<S>::Identity(), Matrix3<S>::Zero()}, {S(1), S(1)}, S(1), u));
  EXPECT_FALSE(joint_crlb<S>(std::vector<Matrix3<S>>{}, std::vector<S>{}, S(1), u));
}

}  // namespace
}  // namespace magarray
