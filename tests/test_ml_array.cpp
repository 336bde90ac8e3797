// Tests of the joint array maximum-likelihood solver (Ceres): gauge, common frame, reweighting, refusals.
#include <magarray/ceres/ml.hpp>
#include <magarray/ceres/ml_array.hpp>
#include <magarray/crlb.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dataset.hpp>

#include "test_util.hpp"

#include <Eigen/Geometry>

#include <cmath>
#include <limits>
#include <vector>

namespace magarray {
namespace {

constexpr double kF = 491.682;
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
    const Eigen::Matrix3d off = Eigen::AngleAxisd(0.5 * sim::deg * rng(), test::random_unit(rng)).toRotationMatrix();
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

MLArrayOptions options(const ArrayData& d) {
  MLArrayOptions o;
  o.field_norm = kF;
  o.nominal_mounting = d.T;
  return o;
}

// Aligned angle error (rad) of polar(Ĉ₀⁻¹Ĉ_i): Q̂ = polar(C₀⁻¹Ĉ₀), truth Q̂ᵀ polar(C₀⁻¹C_i) Q̂.
double relative_angle_error(const MLArrayResult& r, const std::vector<Eigen::Matrix3d>& C, std::size_t i) {
  const Eigen::Matrix3d Qh = polar_rotation(Eigen::Matrix3d(C[0].inverse() * r.C[0]));
  const Eigen::Matrix3d P = polar_rotation(Eigen::Matrix3d(C[0].inverse() * C[i]));
  return Eigen::AngleAxisd((Qh.transpose() * P * Qh).transpose() * r.relative_rotation[i]).angle();
}

TEST(MLArray, RecoversEverySensorInOneCommonFrame) {
  const std::vector<double> sigma(kN, 1.0);
  const ArrayData d = make_data(600, 1, sigma);
  const MLArrayResult r = ml_calibrate_array(d.readings, options(d));
  ASSERT_TRUE(r.ok()) << to_string(r.status) << ": " << r.report.message;
  ASSERT_EQ(r.sensors.size(), static_cast<std::size_t>(kN));
  const auto bound = joint_crlb(d.C, sigma, kF, d.u, d.T);
  ASSERT_TRUE(bound && r.covariance);

  // Output gauge: C̄ = (1/N) Σ T_iᵀ Ĉ_i symmetric, the unified Cinv its inverse and the
  // symmetric root of R̄.
  Eigen::Matrix3d C_bar = Eigen::Matrix3d::Zero();
  for (int i = 0; i < kN; ++i) C_bar += d.T[static_cast<std::size_t>(i)].transpose() * r.C[static_cast<std::size_t>(i)] / kN;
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
    EXPECT_NEAR(r.covariance->sensors[i].rms_R(), bound->sensors[i].rms_R(), 0.15 * bound->sensors[i].rms_R());
    // Every sensor's calibrated reading is the field in the common frame: F û_k.
    double worst = 0;
    for (std::size_t k = 0; k < d.readings.size(); ++k)
      worst = std::max(worst, (c.apply(d.readings[k].col(static_cast<int>(i))) / kF - r.directions[k]).norm());
    EXPECT_LT(worst, 7.0 / kF) << "sensor " << i;
  }
  double s2 = 0;
  for (std::size_t i = 1; i < static_cast<std::size_t>(kN); ++i) s2 += std::pow(relative_angle_error(r, d.C, i), 2);
  EXPECT_LT(std::sqrt(s2 / (kN - 1)), 4 * bound->rms_relative_angle());
  EXPECT_NEAR(r.covariance->rms_relative_angle(), bound->rms_relative_angle(), 0.15 * bound->rms_relative_angle());
  // The rotation between sensors includes the 90° nominal mounting.
  EXPECT_NEAR(Eigen::AngleAxisd(r.relative_rotation[2]).angle(), 180 * sim::deg, 2 * sim::deg);
  const auto eu = calibration_error(*r.unified, Eigen::Matrix3d((d.C_bar * d.C_bar.transpose()).inverse()), d.b_bar);
  EXPECT_LT(eu.e_R, 4 * bound->unified.rms_R());
  EXPECT_LT(eu.e_b, 4 * bound->unified.rms_b());
  EXPECT_NEAR(r.noise_std[0], 1.0, 0.05);
}

TEST(MLArray, EstimatesPerSensorNoiseByReweighting) {
  const std::vector<double> sigma = {0.5, 1.0, 2.0, 4.0};
  const ArrayData d = make_data(1000, 2, sigma);
  MLArrayOptions o = options(d);
  o.estimate_sensor_noise = true;
  const MLArrayResult r = ml_calibrate_array(d.readings, o);
  ASSERT_TRUE(r.ok()) << to_string(r.status) << ": " << r.report.message;
  EXPECT_GE(r.solves, 2);
  EXPECT_LE(r.solves, 1 + o.reweight_passes);
  for (std::size_t i = 0; i < sigma.size(); ++i)
    EXPECT_NEAR(r.noise_std[i], sigma[i], 0.08 * sigma[i]) << "sensor " << i;  // ≈ 3.5 standard errors
  // Known σ_i: the same weights, returned as given.
  MLArrayOptions k = options(d);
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
  EXPECT_LT((r.covariance->unified.covariance - s.covariance->covariance).norm(), 1e-6 * s.covariance->covariance.norm());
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
  refused(ml_calibrate_array(bad, options(d)), Status::non_finite_sample);
  MLArrayOptions o = options(d);
  o.field_norm = -1;
  refused(ml_calibrate_array(d.readings, o), Status::invalid_field_norm);
  o = options(d);
  o.nominal_mounting.pop_back();
  refused(ml_calibrate_array(d.readings, o), Status::size_mismatch);
  o = options(d);
  o.noise_std = {1.0, 1.0};
  refused(ml_calibrate_array(d.readings, o), Status::size_mismatch);
  o.noise_std = {1.0, 1.0, 0.0, 1.0};
  refused(ml_calibrate_array(d.readings, o), Status::invalid_argument);
  o = options(d);
  o.solver.linear_solver = ceres::SPARSE_NORMAL_CHOLESKY;
  refused(ml_calibrate_array(d.readings, o), Status::invalid_argument);
  refused(ml_calibrate_array(std::vector<Readings>(d.readings.begin(), d.readings.begin() + 9), options(d)),
          Status::too_few_samples);
  std::vector<Eigen::Matrix3Xd> ragged;
  for (const auto& r : d.readings) ragged.emplace_back(r);
  ragged[4] = Eigen::Matrix3Xd::Zero(3, 3);
  refused(ml_calibrate_array(ragged, options(d)), Status::size_mismatch);
}

TEST(MLArray, NonConvergenceIsReportedNotReturned) {
  const ArrayData d = make_data(300, 4, std::vector<double>(kN, 1.0));
  MLArrayOptions o = options(d);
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
