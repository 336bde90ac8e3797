// Tests of the Ceres maximum-likelihood solvers: single sensor (recovery, starts, gauge, refusals)
// and joint array (common frame, gauge, reweighting, refusals).
#include <magarray/ceres/ml.hpp>
#include <magarray/ceres/ml_array.hpp>
#include <magarray/consistent.hpp>
#include <magarray/crlb.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dataset.hpp>

#include "test_util.hpp"

#include <Eigen/Geometry>

#include <algorithm>

#include <cmath>
#include <limits>
#include <vector>

namespace magarray {
namespace {

constexpr double kF = 491.682;

sim::Dataset<double, 1> sphere_data(std::uint64_t M, std::uint64_t seed, double noise = 1.0) {
  sim::ScenarioParams p = sim::full_sphere_params(M, seed);
  p.noise_std = noise;
  return sim::generate<double, 1>(p);
}

std::vector<Eigen::Vector3d> unit_directions(const std::vector<Eigen::Vector3d>& field_body) {
  std::vector<Eigen::Vector3d> u;
  for (const auto& f : field_body) u.push_back(f.normalized());
  return u;
}

MLOptions options() {
  MLOptions o;
  o.field_norm = kF;
  return o;
}

// Analytic Jacobians of a residual against central differences, in the ambient coordinates
// Ceres asks the cost function for (it applies the sphere's tangent map itself).
// ceres::GradientChecker is not used: its results hold Eigen matrices allocated inside
// libceres, which an ASan build of this test would free with Eigen's other allocator.
template <int P>
void check_jacobians(const ceres::SizedCostFunction<3, P, 3>& f, std::vector<double> theta,
                     Eigen::Vector3d u) {
  double* params[2] = {theta.data(), u.data()};
  Eigen::Matrix<double, 3, P, Eigen::RowMajor> Jt;
  Eigen::Matrix<double, 3, 3, Eigen::RowMajor> Ju;
  double* jac[2] = {Jt.data(), Ju.data()};
  Eigen::Vector3d r0;
  ASSERT_TRUE(f.Evaluate(params, r0.data(), jac));
  const auto numeric = [&](double* x) {
    const double h = 1e-6 * std::max(1.0, std::abs(*x));
    const double x0 = *x;
    Eigen::Vector3d rp, rm;
    *x = x0 + h;
    EXPECT_TRUE(f.Evaluate(params, rp.data(), nullptr));
    *x = x0 - h;
    EXPECT_TRUE(f.Evaluate(params, rm.data(), nullptr));
    *x = x0;
    return Eigen::Vector3d((rp - rm) / (2 * h));
  };
  const double scale = Jt.cwiseAbs().maxCoeff();
  for (int j = 0; j < P; ++j)
    EXPECT_LT((numeric(&theta[static_cast<std::size_t>(j)]) - Jt.col(j)).norm(), 1e-7 * scale)
        << "θ " << j;
  for (int j = 0; j < 3; ++j)
    EXPECT_LT((numeric(&u(j)) - Ju.col(j)).norm(), 1e-7 * scale) << "u " << j;
}

TEST(ML, ResidualJacobiansMatchFiniteDifferences) {
  sim::NormalSampler rng(13);
  const Eigen::Vector3d w(0.7, 1.3, 0.4);  // per-axis weights
  const Eigen::Matrix3d W = w.asDiagonal();
  for (int trial = 0; trial < 20; ++trial) {
    const Eigen::Vector3d m(300 * rng(), 300 * rng(), 300 * rng());
    const Eigen::Vector3d u = test::random_unit(rng);
    std::vector<double> sym(9), full(12);
    for (double& t : sym) t = rng();
    for (double& t : full) t = rng();
    const detail::SymmetricSensorResidual rs(m, kF, w.data());
    const detail::FullSensorResidual rf(m, kF, w.data());
    check_jacobians<9>(rs, sym, u);
    check_jacobians<12>(rf, full, u);
    // Residual values: W (m̃ − F (C u + β)).
    double r[3];
    const double* ps[2] = {sym.data(), u.data()};
    ASSERT_TRUE(rs.Evaluate(ps, r, nullptr));
    const Eigen::Vector3d beta_s(sym[6], sym[7], sym[8]);
    EXPECT_LT((Eigen::Map<Eigen::Vector3d>(r) -
               W * (m - kF * (detail::symmetric_from_theta(sym.data()) * u + beta_s)))
                  .norm(),
              1e-9);
    const double* pf[2] = {full.data(), u.data()};
    ASSERT_TRUE(rf.Evaluate(pf, r, nullptr));
    const Eigen::Vector3d beta_f(full[9], full[10], full[11]);
    EXPECT_LT((Eigen::Map<Eigen::Vector3d>(r) -
               W * (m - kF * (Eigen::Map<const Eigen::Matrix3d>(full.data()) * u + beta_f)))
                  .norm(),
              1e-9);
  }
}

TEST(ML, NoiseFreeDataGiveTheTruth) {
  const auto d = sphere_data(200, 4, 0.0);
  const MLResult r = ml_calibrate(d.sensor(0), options());
  ASSERT_TRUE(r.ok()) << to_string(r.status) << ": " << r.report.message;
  EXPECT_EQ(r.report.termination, ceres::CONVERGENCE);
  const auto e = calibration_error(*r.calibration, d.truth.R_sensor(0), d.truth.b_sensor(0));
  EXPECT_LT(e.e_R, 1e-9);
  EXPECT_LT(e.e_b, 1e-11);
  EXPECT_LT(r.report.final_cost, 1e-12);
  EXPECT_LT(r.noise_std, 1e-6);
  ASSERT_TRUE(r.covariance.has_value());
  EXPECT_LT(r.covariance->rms_R(), 1e-9);
}

TEST(ML, EveryStartReachesTheSameOptimum) {
  const auto d = sphere_data(500, 3);
  const auto m = d.sensor(0);
  MLOptions o = options();
  const MLResult ref = ml_calibrate(m, o);
  ASSERT_TRUE(ref.ok());
  // Bad given start: a sphere of the wrong radius, 300 mG away from the centre.
  const auto bad = Calibration<double>::from_ellipsoid(
      Eigen::Matrix3d::Identity() * 0.3, d.truth.b_sensor(0) + Eigen::Vector3d(200, -150, 150), kF);
  ASSERT_TRUE(bad.has_value());
  std::vector<MLResult> runs;
  o.start = MLStart::sphere_fit;
  runs.push_back(ml_calibrate(m, o));
  o.start = MLStart::data_mean;
  runs.push_back(ml_calibrate(m, o));
  runs.push_back(ml_calibrate(m, options(), bad));
  // A start in another gauge and field norm (Q Cinv, 2F) is the same ellipsoid.
  sim::NormalSampler rng(9);
  Calibration<double> rotated = ref.calibration->with_field_norm(2 * kF).value();
  rotated.Cinv = test::random_rotation(rng) * rotated.Cinv;
  runs.push_back(ml_calibrate(m, options(), rotated));
  for (std::size_t i = 0; i < runs.size(); ++i) {
    const MLResult& r = runs[i];
    ASSERT_TRUE(r.ok()) << "run " << i << ": " << to_string(r.status) << " " << r.report.message;
    EXPECT_LT((r.calibration->R - ref.calibration->R).norm(), 1e-8) << "run " << i;
    EXPECT_LT((r.calibration->b - ref.calibration->b).norm(), 1e-6) << "run " << i;
    EXPECT_NEAR(r.report.final_cost, ref.report.final_cost, 1e-8 * ref.report.final_cost);
  }
  // The optimum is where the data say: within 4 bounds of the truth.
  const auto bound = crlb(d.truth.C_sensor(0), kF, 1.0, unit_directions(d.field_body));
  ASSERT_TRUE(bound.has_value());
  const auto e = calibration_error(*ref.calibration, d.truth.R_sensor(0), d.truth.b_sensor(0));
  EXPECT_LT(e.e_R, 4 * bound->rms_R());
  EXPECT_LT(e.e_b, 4 * bound->rms_b());
}

TEST(ML, WeakPaperExcitationConvergesFromBuiltInStarts) {
  sim::ScenarioParams p;  // ±20° tilt: the paper's hard case
  p.samples = 1000;
  p.seed = 2;
  const auto d = sim::generate<double, 1>(p);
  const auto bound = crlb(d.truth.C_sensor(0), kF, 1.0, unit_directions(d.field_body));
  ASSERT_TRUE(bound.has_value());
  for (MLStart s : {MLStart::ellipsoid_fit, MLStart::sphere_fit}) {
    MLOptions o = options();
    o.start = s;
    const MLResult r = ml_calibrate(d.sensor(0), o);
    ASSERT_TRUE(r.ok()) << to_string(r.status) << ": " << r.report.message;
    const auto e = calibration_error(*r.calibration, d.truth.R_sensor(0), d.truth.b_sensor(0));
    EXPECT_LT(e.e_R, 4 * bound->rms_R());
    EXPECT_LT(e.e_b, 4 * bound->rms_b());
  }
}

TEST(ML, ResultIsInTheSymmetricGaugeAndConsistent) {
  const auto d = sphere_data(1000, 6);
  const auto m = d.sensor(0);
  const MLResult r = ml_calibrate(m, options());
  ASSERT_TRUE(r.ok());
  const Calibration<double>& c = *r.calibration;
  EXPECT_EQ(c.field_norm, kF);
  EXPECT_LT((c.Cinv - *symmetric_root(c.R)).norm(), 1e-12);
  EXPECT_LT((r.C * c.Cinv - Eigen::Matrix3d::Identity()).norm(), 1e-12);
  EXPECT_LT((r.C - r.C.transpose()).norm(), 1e-14);
  // Calibrated samples point along the estimated directions, |m| ≈ F within the noise.
  ASSERT_EQ(r.directions.size(), m.size());
  double worst = 0;
  for (std::size_t k = 0; k < m.size(); ++k) {
    EXPECT_NEAR(r.directions[k].norm(), 1.0, 1e-12);
    worst = std::max(worst, (c.apply(m[k]) / kF - r.directions[k]).norm());
  }
  EXPECT_LT(worst, 6.0 / kF);  // 6σ (per-axis σ = 1 mG, |C⁻¹| ≈ 1.4)
  // σ̂ from M − 9 degrees of freedom: within 6% (≈ 3 standard errors at M = 1000).
  EXPECT_NEAR(r.noise_std, 1.0, 0.06);
  // The covariance at the solution agrees with the bound at the truth.
  const auto bound = crlb(d.truth.C_sensor(0), kF, 1.0, unit_directions(d.field_body));
  ASSERT_TRUE(bound && r.covariance);
  EXPECT_NEAR(r.covariance->rms_R(), bound->rms_R(), 0.1 * bound->rms_R());
  EXPECT_NEAR(r.covariance->rms_b(), bound->rms_b(), 0.1 * bound->rms_b());
  EXPECT_LT((r.covariance->covariance - r.covariance->covariance.transpose()).norm(),
            1e-12 * r.covariance->covariance.norm());
}

TEST(ML, KnownNoiseAndFieldNorm) {
  const auto d = sphere_data(400, 8);
  MLOptions o = options();
  o.noise_std = 2.0;
  const MLResult r2 = ml_calibrate(d.sensor(0), o);
  o.noise_std = 1.0;
  const MLResult r1 = ml_calibrate(d.sensor(0), o);
  ASSERT_TRUE(r1.ok() && r2.ok());
  EXPECT_EQ(r1.noise_std, 1.0);
  EXPECT_NEAR(r2.covariance->rms_R(), 2 * r1.covariance->rms_R(), 1e-9 * r1.covariance->rms_R());
  // R and F² trade freely: twice the field norm gives 4 R, the same b.
  o.field_norm = 2 * kF;
  const MLResult rF = ml_calibrate(d.sensor(0), o);
  ASSERT_TRUE(rF.ok());
  EXPECT_LT((rF.calibration->R - 4 * r1.calibration->R).norm(), 1e-8);
  EXPECT_LT((rF.calibration->b - r1.calibration->b).norm(), 1e-6);
}

// Per-axis noise (σx = 4σy = 4σz): σ̂ per axis from the noise along the normals, the
// solve weighed by it, and the covariance the per-axis bound at the solution.
TEST(ML, PerAxisNoiseIsEstimatedAndWeighed) {
  sim::ScenarioParams p = sim::full_sphere_params(3000, 21);
  const Eigen::Vector3d sigma(4.0, 1.0, 1.0);
  p.noise_std_axes = sigma;
  const auto d = sim::generate<double, 1>(p);
  MLOptions o = options();
  o.noise_model = NoiseModel::per_axis;
  const MLResult r = ml_calibrate(d.sensor(0), o);
  ASSERT_TRUE(r.ok()) << to_string(r.status) << ": " << r.report.message;
  EXPECT_GE(r.noise_iterations, 1);
  EXPECT_LE(r.noise_iterations, o.max_noise_iterations);
  // About 3 standard errors of each σ̂ at this ratio and M (test_ml_mc: median relative
  // errors 1.5% on x, 4.2% on y and z over 100 seeds, so standard errors 2.2% and 6.2%).
  const Eigen::Vector3d tol(0.07, 0.19, 0.19);
  for (int a = 0; a < 3; ++a)
    EXPECT_NEAR(r.noise_std_axes(a), sigma(a), tol(a) * sigma(a)) << "axis " << a;
  EXPECT_NEAR(r.noise_std, std::sqrt(r.noise_std_axes.squaredNorm() / 3), 1e-12);
  const auto bound = crlb_per_axis(d.truth.C_sensor(0), kF, sigma, unit_directions(d.field_body));
  ASSERT_TRUE(bound && r.covariance);
  EXPECT_NEAR(r.covariance->rms_R(), bound->rms_R(), 0.1 * bound->rms_R());
  EXPECT_NEAR(r.covariance->rms_b(), bound->rms_b(), 0.1 * bound->rms_b());
  // σ given: one weighted solve, the same weights as σ̂ up to its error.
  o.noise_std_axes = sigma;
  const MLResult k = ml_calibrate(d.sensor(0), o);
  ASSERT_TRUE(k.ok());
  EXPECT_EQ(k.noise_iterations, 0);
  EXPECT_EQ(k.noise_std_axes, sigma);
  EXPECT_LT((k.calibration->R - r.calibration->R).norm(), 0.5 * bound->rms_R());
  // The isotropic model on the same data: σ̂ the RMS over the axes, every axis the same.
  const MLResult iso = ml_calibrate(d.sensor(0), options());
  ASSERT_TRUE(iso.ok());
  EXPECT_EQ(iso.noise_iterations, 0);
  EXPECT_EQ(iso.noise_std_axes, Eigen::Vector3d::Constant(iso.noise_std));
}

// On isotropic noise the per-axis model finds three equal σ and the isotropic solution.
TEST(ML, PerAxisNoiseOnIsotropicDataIsTheIsotropicSolve) {
  const auto d = sphere_data(3000, 22);
  MLOptions o = options();
  o.noise_model = NoiseModel::per_axis;
  const MLResult r = ml_calibrate(d.sensor(0), o);
  const MLResult iso = ml_calibrate(d.sensor(0), options());
  ASSERT_TRUE(r.ok() && iso.ok());
  // About 3 standard errors (test_ml_mc, isotropic case: 3%).
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(r.noise_std_axes(a), 1.0, 0.09) << "axis " << a;
  const auto bound = crlb(d.truth.C_sensor(0), kF, 1.0, unit_directions(d.field_body));
  ASSERT_TRUE(bound);
  EXPECT_LT((r.calibration->R - iso.calibration->R).norm(), 0.2 * bound->rms_R());
}

TEST(ML, PerAxisNoiseRefusals) {
  const auto d = sphere_data(200, 23);
  const auto refused = [&](const MLOptions& o, Status s) {
    const MLResult r = ml_calibrate(d.sensor(0), o);
    EXPECT_EQ(r.status, s) << to_string(r.status);
    EXPECT_FALSE(r.calibration.has_value());
    EXPECT_EQ(r.report.iterations, 0);
  };
  MLOptions o = options();
  o.noise_model = NoiseModel::per_axis;
  o.noise_std = 1.0;  // the isotropic model's σ
  refused(o, Status::invalid_argument);
  o = options();
  o.noise_std_axes = Eigen::Vector3d(1, 1, 1);  // the per-axis model's σ
  refused(o, Status::invalid_argument);
  o.noise_model = NoiseModel::per_axis;
  o.noise_std_axes = Eigen::Vector3d(1, 0, 1);
  refused(o, Status::invalid_argument);
  o.noise_std_axes = Eigen::Vector3d(1, std::numeric_limits<double>::quiet_NaN(), 1);
  refused(o, Status::invalid_argument);
  o.noise_std_axes.reset();
  o.max_noise_iterations = 0;
  refused(o, Status::invalid_argument);
  o = options();
  o.noise_model = NoiseModel::full;  // the consistent estimator's alone
  refused(o, Status::invalid_argument);
  o.noise_model = static_cast<NoiseModel>(7);
  refused(o, Status::invalid_argument);
}

// Directions that never bring the normals near the z axis: three variances are not
// identified, and the per-axis model says so.
TEST(ML, PerAxisNoiseNeedsNormalsAlongEveryAxis) {
  sim::ScenarioParams p;  // the paper's motion (tilt, one yaw turn), sensor a sphere
  p.C = Eigen::Matrix3d::Identity();
  p.inclination_deg = 0.0;  // a horizontal field: the normals stay within 10° of the xy plane
  p.tilt_amplitude_deg = 10.0;
  p.samples = 2000;
  const auto d = sim::generate<double, 1>(p);
  MLOptions o = options();
  o.noise_model = NoiseModel::per_axis;
  const MLResult r = ml_calibrate(d.sensor(0), o);
  EXPECT_EQ(r.status, Status::weak_excitation) << to_string(r.status);
  EXPECT_FALSE(r.calibration.has_value());
  // The ellipsoid itself is determined: the isotropic model solves it.
  const MLResult iso = ml_calibrate(d.sensor(0), options());
  EXPECT_TRUE(iso.ok()) << to_string(iso.status);
}

TEST(ML, SchurSolversAgreeAndFloatInputIsAccepted) {
  const auto d = sphere_data(300, 10);
  const MLResult dense = ml_calibrate(d.sensor(0), options());
  ASSERT_TRUE(dense.ok());
  for (auto t : {ceres::SPARSE_SCHUR, ceres::ITERATIVE_SCHUR}) {
    MLOptions o = options();
    o.solver.linear_solver = t;
    const MLResult r = ml_calibrate(d.sensor(0), o);
    ASSERT_TRUE(r.ok()) << ceres::LinearSolverTypeToString(t);
    EXPECT_LT((r.calibration->R - dense.calibration->R).norm(), 1e-8);
  }
  std::vector<Eigen::Vector3f> mf;
  for (const auto& v : d.sensor(0)) mf.push_back(v.cast<float>());
  const MLResult rf = ml_calibrate(mf, options());
  ASSERT_TRUE(rf.ok());
  EXPECT_LT((rf.calibration->R - dense.calibration->R).norm(), 1e-4);  // float rounding of the data
}

TEST(ML, RefusesBadInputBeforeSolving) {
  const auto d = sphere_data(100, 1);
  auto m = d.sensor(0);
  const auto refused = [](const MLResult& r, Status s) {
    EXPECT_EQ(r.status, s) << to_string(r.status);
    EXPECT_FALSE(r.calibration.has_value());
    EXPECT_FALSE(r.covariance.has_value());
    EXPECT_EQ(r.report.iterations, 0);
  };
  auto bad = m;
  bad[17](2) = std::numeric_limits<double>::quiet_NaN();
  refused(ml_calibrate(bad, options()), Status::non_finite_sample);
  bad[17](2) = std::numeric_limits<double>::infinity();
  refused(ml_calibrate(bad, options()), Status::non_finite_sample);
  MLOptions o = options();
  o.field_norm = 0;
  refused(ml_calibrate(m, o), Status::invalid_field_norm);
  o.field_norm = std::numeric_limits<double>::quiet_NaN();
  refused(ml_calibrate(m, o), Status::invalid_field_norm);
  refused(ml_calibrate(std::vector<Eigen::Vector3d>(m.begin(), m.begin() + 9), options()),
          Status::too_few_samples);
  o = options();
  o.noise_std = -1.0;
  refused(ml_calibrate(m, o), Status::invalid_argument);
  o = options();
  o.solver.linear_solver = ceres::DENSE_QR;  // not a Schur solver: cost would grow as M³
  refused(ml_calibrate(m, o), Status::invalid_argument);
  Calibration<double> not_spd{-Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero(),
                              Eigen::Matrix3d::Identity(), kF};
  refused(ml_calibrate(m, options(), not_spd), Status::invalid_argument);
  refused(ml_calibrate(std::vector<Eigen::Vector3d>(50, Eigen::Vector3d(1, 2, 3)), options()),
          Status::weak_excitation);
}

TEST(ML, NonConvergenceIsReportedNotReturned) {
  const auto d = sphere_data(500, 2);
  MLOptions o = options();
  o.solver.max_iterations = 2;
  const auto far = Calibration<double>::from_ellipsoid(Eigen::Matrix3d::Identity() * 0.2,
                                                       Eigen::Vector3d(900, -900, 900), kF);
  const MLResult r = ml_calibrate(d.sensor(0), o, far);
  EXPECT_EQ(r.status, Status::not_converged);
  EXPECT_FALSE(r.ok());
  EXPECT_FALSE(r.calibration.has_value());
  EXPECT_FALSE(r.covariance.has_value());
  EXPECT_EQ(r.report.termination, ceres::NO_CONVERGENCE);
  EXPECT_EQ(r.report.iterations, 2);
  EXPECT_LE(r.report.final_cost, r.report.initial_cost);
  // The same start with the default iteration budget converges.
  const MLResult ok = ml_calibrate(d.sensor(0), options(), far);
  EXPECT_TRUE(ok.ok()) << to_string(ok.status) << ": " << ok.report.message;
}

TEST(ML, StartFitsAreCloseOnWellExcitedData) {
  const auto d = sphere_data(1000, 12);
  const auto m = d.sensor(0);
  for (MLStart s : {MLStart::ellipsoid_fit, MLStart::sphere_fit, MLStart::data_mean}) {
    const auto c = ml_start(m, kF, s);
    ASSERT_TRUE(c.has_value());
    // The sphere and mean starts ignore the soft iron: only the centre is close.
    EXPECT_LT((c->b - d.truth.b_sensor(0)).norm(), s == MLStart::ellipsoid_fit ? 1.0 : 0.5 * kF);
  }
  EXPECT_FALSE(
      ml_start(std::vector<Eigen::Vector3d>(m.begin(), m.begin() + 5), kF, MLStart::ellipsoid_fit));
  EXPECT_FALSE(ml_start(m, -1.0, MLStart::sphere_fit));
}

TEST(ML, EllipsoidStartIsTheLibraryLeastSquaresFit) {
  const auto d = sphere_data(500, 14);
  const auto m = d.sensor(0);
  const auto start = ml_start(m, kF, MLStart::ellipsoid_fit);
  ConsistentEstimator<double> ls(ConsistentEstimator<double>::Options::least_squares(kF));
  for (const auto& v : m) ASSERT_EQ(ls.add(v), Status::ok);
  const auto fit = ls.calibration();
  ASSERT_TRUE(start && fit);
  EXPECT_EQ(start->R, fit->R);
  EXPECT_EQ(start->b, fit->b);
  // Samples on a flat ring determine no ellipsoid: the start falls back to the sphere fit.
  std::vector<Eigen::Vector3d> ring;
  for (int k = 0; k < 60; ++k)
    ring.emplace_back(300 + kF * std::cos(0.1 * k), -200 + kF * std::sin(0.1 * k), 150);
  const auto flat = ml_start(ring, kF, MLStart::ellipsoid_fit);
  const auto sphere = ml_start(ring, kF, MLStart::sphere_fit);
  ASSERT_TRUE(flat && sphere);
  EXPECT_EQ(flat->R, sphere->R);
  EXPECT_EQ(flat->b, sphere->b);
}

// --- Joint array solver --------------------------------------------------------

constexpr int kN = 4;
using Readings = Eigen::Matrix<double, 3, kN>;

// Four sensors soldered at 0°, 90°, 180°, 270° about z (nominal mountings T_i), each off
// by a random 0.5° and with its own soft iron, bias and noise σ_i; full-sphere motion.
struct ArrayData {
  std::vector<Readings> readings;
  std::vector<Eigen::Matrix3d> C;  // effective C_i (true mounting included)
  std::vector<Eigen::Vector3d> b;
  std::vector<Eigen::Matrix3d> T;
  std::vector<Eigen::Vector3d> u;
  Eigen::Matrix3d C_bar;
  Eigen::Vector3d b_bar;
};

ArrayData make_data(int M, std::uint64_t seed, const std::vector<double>& sigma) {
  sim::NormalSampler rng(seed);
  ArrayData d;
  const Eigen::Matrix3d C0 = sim::ScenarioParams().C;
  d.C_bar.setZero();
  d.b_bar.setZero();
  for (int i = 0; i < kN; ++i) {
    const Eigen::Matrix3d Ti = sim::rot_z(90.0 * sim::deg * i).transpose();
    const Eigen::Matrix3d off =
        Eigen::AngleAxisd(0.5 * sim::deg * rng(), test::random_unit(rng)).toRotationMatrix();
    Eigen::Matrix3d Ci = C0;
    for (int e = 0; e < 9; ++e) Ci(e / 3, e % 3) += 0.02 * rng();
    d.T.push_back(Ti);
    d.C.push_back(Ci * off * Ti);
    d.b.emplace_back(490 * rng(), 490 * rng(), 490 * rng());
    d.C_bar += Ti.transpose() * d.C.back() / kN;
    d.b_bar += Ti.transpose() * d.b.back() / kN;
  }
  sim::Scenario<double, 1> motion(sim::full_sphere_params(static_cast<std::uint64_t>(M)));
  for (int k = 0; k < M; ++k) {
    const Eigen::Vector3d u = motion.field_body(static_cast<std::uint64_t>(k)).normalized();
    Readings r;
    for (int i = 0; i < kN; ++i)
      r.col(i) = d.C[static_cast<std::size_t>(i)] * kF * u + d.b[static_cast<std::size_t>(i)] +
                 sigma[static_cast<std::size_t>(i)] * Eigen::Vector3d(rng(), rng(), rng());
    d.readings.push_back(r);
    d.u.push_back(u);
  }
  return d;
}

MLArrayOptions array_options(const ArrayData& d) {
  MLArrayOptions o;
  o.field_norm = kF;
  o.nominal_mounting = d.T;
  return o;
}

// Aligned angle error (rad) of polar(Ĉ₀⁻¹Ĉ_i): Q̂ = polar(C₀⁻¹Ĉ₀), truth Q̂ᵀ polar(C₀⁻¹C_i) Q̂.
double relative_angle_error(const MLArrayResult& r, const std::vector<Eigen::Matrix3d>& C,
                            std::size_t i) {
  const Eigen::Matrix3d Qh = polar_rotation(Eigen::Matrix3d(C[0].inverse() * r.C[0]));
  const Eigen::Matrix3d P = polar_rotation(Eigen::Matrix3d(C[0].inverse() * C[i]));
  return Eigen::AngleAxisd((Qh.transpose() * P * Qh).transpose() * r.relative_rotation[i]).angle();
}

TEST(MLArray, RecoversEverySensorInOneCommonFrame) {
  const std::vector<double> sigma(kN, 1.0);
  const ArrayData d = make_data(600, 1, sigma);
  const MLArrayResult r = ml_calibrate_array(d.readings, array_options(d));
  ASSERT_TRUE(r.ok()) << to_string(r.status) << ": " << r.report.message;
  ASSERT_EQ(r.sensors.size(), static_cast<std::size_t>(kN));
  const auto bound = joint_crlb(d.C, sigma, kF, d.u, d.T);
  ASSERT_TRUE(bound && r.covariance);

  // Output gauge: C̄ = (1/N) Σ T_iᵀ Ĉ_i symmetric, the unified Cinv its inverse and the
  // symmetric root of R̄.
  Eigen::Matrix3d C_bar = Eigen::Matrix3d::Zero();
  for (int i = 0; i < kN; ++i)
    C_bar += d.T[static_cast<std::size_t>(i)].transpose() * r.C[static_cast<std::size_t>(i)] / kN;
  EXPECT_LT((C_bar - C_bar.transpose()).norm(), 1e-12);
  EXPECT_LT((r.unified->Cinv * C_bar - Eigen::Matrix3d::Identity()).norm(), 1e-10);
  EXPECT_LT((r.unified->Cinv - *symmetric_root(r.unified->R)).norm(), 1e-10);

  for (std::size_t i = 0; i < static_cast<std::size_t>(kN); ++i) {
    const Calibration<double>& c = r.sensors[i];
    EXPECT_LT((c.Cinv * r.C[i] - Eigen::Matrix3d::Identity()).norm(), 1e-10);
    const Eigen::Matrix3d R_true = (d.C[i] * d.C[i].transpose()).inverse();
    const auto e = calibration_error(c, R_true, d.b[i]);
    EXPECT_LT(e.e_R, 4 * bound->sensors[i].rms_R()) << "sensor " << i;
    EXPECT_LT(e.e_b, 4 * bound->sensors[i].rms_b()) << "sensor " << i;
    // The covariance at the estimate agrees with the bound at the truth.
    EXPECT_NEAR(r.covariance->sensors[i].rms_R(), bound->sensors[i].rms_R(),
                0.15 * bound->sensors[i].rms_R());
    // Every sensor's calibrated reading is the field in the common frame: F û_k.
    double worst = 0;
    for (std::size_t k = 0; k < d.readings.size(); ++k)
      worst = std::max(
          worst, (c.apply(d.readings[k].col(static_cast<int>(i))) / kF - r.directions[k]).norm());
    EXPECT_LT(worst, 7.0 / kF) << "sensor " << i;
  }
  double s2 = 0;
  for (std::size_t i = 1; i < static_cast<std::size_t>(kN); ++i)
    s2 += std::pow(relative_angle_error(r, d.C, i), 2);
  EXPECT_LT(std::sqrt(s2 / (kN - 1)), 4 * bound->rms_relative_angle());
  EXPECT_NEAR(r.covariance->rms_relative_angle(), bound->rms_relative_angle(),
              0.15 * bound->rms_relative_angle());
  // The rotation between sensors includes the 90° nominal mounting.
  EXPECT_NEAR(Eigen::AngleAxisd(r.relative_rotation[2]).angle(), 180 * sim::deg, 2 * sim::deg);
  const auto eu = calibration_error(
      *r.unified, Eigen::Matrix3d((d.C_bar * d.C_bar.transpose()).inverse()), d.b_bar);
  EXPECT_LT(eu.e_R, 4 * bound->unified.rms_R());
  EXPECT_LT(eu.e_b, 4 * bound->unified.rms_b());
  EXPECT_NEAR(r.noise_std[0], 1.0, 0.05);
}

TEST(MLArray, EstimatesPerSensorNoiseByReweighting) {
  const std::vector<double> sigma = {0.5, 1.0, 2.0, 4.0};
  const ArrayData d = make_data(1000, 2, sigma);
  MLArrayOptions o = array_options(d);
  o.estimate_sensor_noise = true;
  const MLArrayResult r = ml_calibrate_array(d.readings, o);
  ASSERT_TRUE(r.ok()) << to_string(r.status) << ": " << r.report.message;
  EXPECT_GE(r.solves, 2);
  EXPECT_LE(r.solves, 1 + o.reweight_passes);
  for (std::size_t i = 0; i < sigma.size(); ++i)
    EXPECT_NEAR(r.noise_std[i], sigma[i], 0.08 * sigma[i])
        << "sensor " << i;  // ≈ 3.5 standard errors
  // Known σ_i: the same weights, returned as given.
  MLArrayOptions k = array_options(d);
  k.noise_std = sigma;
  const MLArrayResult rk = ml_calibrate_array(d.readings, k);
  ASSERT_TRUE(rk.ok());
  EXPECT_EQ(rk.noise_std, sigma);
  EXPECT_EQ(rk.solves, 1);
  for (std::size_t i = 0; i < sigma.size(); ++i)
    EXPECT_LT((rk.sensors[i].R - r.sensors[i].R).norm(), 0.1 * r.covariance->sensors[i].rms_R());
}

TEST(MLArray, OneSensorIsTheSingleSensorSolve) {
  const auto ds = sim::generate<double, 1>(sim::full_sphere_params(300, 5));
  MLArrayOptions o;
  o.field_norm = kF;
  const MLArrayResult r = ml_calibrate_array(ds.readings, o);
  MLOptions so;
  so.field_norm = kF;
  const MLResult s = ml_calibrate(ds.sensor(0), so);
  ASSERT_TRUE(r.ok() && s.ok());
  EXPECT_LT((r.sensors[0].R - s.calibration->R).norm(), 1e-9);
  EXPECT_LT((r.unified->R - s.calibration->R).norm(), 1e-9);
  EXPECT_LT((r.sensors[0].b - s.calibration->b).norm(), 1e-7);
  EXPECT_NEAR(r.noise_std[0], s.noise_std, 1e-9);
  EXPECT_LT((r.covariance->unified.covariance - s.covariance->covariance).norm(),
            1e-6 * s.covariance->covariance.norm());
}

// Ceres orders the parameter blocks of a group by address; the solve keeps them in sensor
// order whatever the heap looks like, so a repeated solve gives the same bits.
TEST(MLArray, RepeatedSolveIsBitIdentical) {
  const ArrayData d = make_data(200, 5, {1.0, 1.5, 0.7, 1.2});
  const MLArrayResult a = ml_calibrate_array(d.readings, array_options(d));
  ASSERT_TRUE(a.ok());
  std::vector<std::vector<double>> clutter;  // blocks of θ's sizes, freed in varying orders
  for (int pass = 0; pass < 8; ++pass) {
    for (int k = 0; k < 16; ++k) clutter.emplace_back(k % 4 ? 12 : 9, 1.0);
    for (std::size_t k = 0; k < clutter.size(); ++k)
      if ((k * 7 + static_cast<std::size_t>(pass)) % 3 == 0) clutter[k] = {};
    const MLArrayResult b = ml_calibrate_array(d.readings, array_options(d));
    ASSERT_TRUE(b.ok());
    for (std::size_t i = 0; i < static_cast<std::size_t>(kN); ++i) {
      EXPECT_EQ(a.sensors[i].R, b.sensors[i].R) << "pass " << pass << ", sensor " << i;
      EXPECT_EQ(a.sensors[i].b, b.sensors[i].b) << "pass " << pass << ", sensor " << i;
    }
    EXPECT_EQ(a.report.final_cost, b.report.final_cost) << "pass " << pass;
  }
}

TEST(MLArray, RefusesBadInputBeforeSolving) {
  const ArrayData d = make_data(50, 3, std::vector<double>(kN, 1.0));
  const auto refused = [](const MLArrayResult& r, Status s) {
    EXPECT_EQ(r.status, s) << to_string(r.status);
    EXPECT_TRUE(r.sensors.empty());
    EXPECT_FALSE(r.unified.has_value());
    EXPECT_EQ(r.solves, 0);
  };
  auto bad = d.readings;
  bad[7](1, 2) = std::numeric_limits<double>::quiet_NaN();
  refused(ml_calibrate_array(bad, array_options(d)), Status::non_finite_sample);
  MLArrayOptions o = array_options(d);
  o.field_norm = -1;
  refused(ml_calibrate_array(d.readings, o), Status::invalid_field_norm);
  o = array_options(d);
  o.nominal_mounting.pop_back();
  refused(ml_calibrate_array(d.readings, o), Status::size_mismatch);
  o = array_options(d);
  o.noise_std = {1.0, 1.0};
  refused(ml_calibrate_array(d.readings, o), Status::size_mismatch);
  o.noise_std = {1.0, 1.0, 0.0, 1.0};
  refused(ml_calibrate_array(d.readings, o), Status::invalid_argument);
  o = array_options(d);
  o.solver.linear_solver = ceres::SPARSE_NORMAL_CHOLESKY;
  refused(ml_calibrate_array(d.readings, o), Status::invalid_argument);
  refused(ml_calibrate_array(std::vector<Readings>(d.readings.begin(), d.readings.begin() + 9),
                             array_options(d)),
          Status::too_few_samples);
  std::vector<Eigen::Matrix3Xd> ragged;
  for (const auto& r : d.readings) ragged.emplace_back(r);
  ragged[4] = Eigen::Matrix3Xd::Zero(3, 3);
  refused(ml_calibrate_array(ragged, array_options(d)), Status::size_mismatch);
}

TEST(MLArray, NonConvergenceIsReportedNotReturned) {
  const ArrayData d = make_data(300, 4, std::vector<double>(kN, 1.0));
  MLArrayOptions o = array_options(d);
  o.solver.max_iterations = 1;
  const auto far = Calibration<double>::from_ellipsoid(Eigen::Matrix3d::Identity() * 0.2,
                                                       Eigen::Vector3d(900, -900, 900), kF);
  const MLArrayResult r = ml_calibrate_array(d.readings, o, far);
  EXPECT_EQ(r.status, Status::not_converged);
  EXPECT_TRUE(r.sensors.empty());
  EXPECT_FALSE(r.unified.has_value());
  EXPECT_EQ(r.report.termination, ceres::NO_CONVERGENCE);
}

}  // namespace
}  // namespace magarray
