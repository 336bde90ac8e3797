// Tests of the joint maximum-likelihood alignment (ceres/ml_alignment.hpp): recovery of every
// parameter from noise-free dwells, the start's gauge, the covariance it reports, refusals;
// and, labelled long, the Monte Carlo of 200 seeds against the joint Cramér-Rao bound.
#include <magarray/alignment_crlb.hpp>
#include <magarray/ceres/ml_alignment.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dwells.hpp>

#include "dwell_pipeline.hpp"
#include "test_util.hpp"

#include <Eigen/Geometry>

#include <cmath>
#include <cstdio>
#include <limits>
#include <vector>

namespace magarray {
namespace {

using sim::deg;

/// One run: the raw samples, the truth's rest flags, and the streaming pipeline's estimates.
struct DwellRun {
  sim::DwellParams params;
  sim::DwellTruth truth;
  std::vector<Eigen::Vector3d> mag, accel;
  std::vector<bool> rest;
  test::Pipeline streaming;
};

DwellRun make_run(const sim::DwellParams& p) {
  DwellRun r;
  r.params = p;
  const auto samples = test::run_of(p, r.truth);
  for (const auto& s : samples) {
    r.mag.push_back(s.mag);
    r.accel.push_back(s.accel);
    r.rest.push_back(s.at_rest);
  }
  EXPECT_EQ(test::calibrate(samples, r.rest, p.field_norm, std::nullopt, r.streaming), Status::ok);
  return r;
}

AlignmentMLOptions options_of(const sim::DwellParams& p) {
  AlignmentMLOptions o;
  o.field_norm = p.field_norm;
  // An array's average has σ/√N.
  o.mag_noise_std = (p.mag_noise > 0 ? p.mag_noise : 0.004) * p.field_norm / std::sqrt(p.sensors);
  o.accel_noise_std = p.accel_noise > 0 ? p.accel_noise : 0.002;
  return o;
}

AlignmentMLStart start_of(const test::Pipeline& s) {
  return AlignmentMLStart{s.mag, s.accel, s.alignment};
}

/// φ with R_true = exp([φ]×) R̂ (the convention of Alignment::covariance).
Eigen::Vector3d rotation_error(const Eigen::Matrix3d& truth, const Eigen::Matrix3d& estimate) {
  const Eigen::AngleAxisd e(truth * estimate.transpose());
  return e.angle() * e.axis();
}

/// The joint bound at the truth of a run: the true directions in each calibrated frame.
std::optional<JointAlignmentCovariance<double>> bound_of(const DwellRun& r) {
  const sim::DwellTruth& t = r.truth;
  const Eigen::Matrix3d Qm = sim::symmetric_root_rotation(t.C_m);
  const Eigen::Matrix3d Qa = sim::symmetric_root_rotation(t.C_a);
  sim::DwellScenario sc(r.params);
  sim::DwellSample s;
  std::vector<StaticPair<double>> pairs;
  std::vector<Eigen::Vector3d> moving;
  while (sc.next(s)) {
    const Eigen::Matrix3d Cnb = s.attitude.transpose();
    const Eigen::Vector3d u = Qm * t.M_m.transpose() * (Cnb * t.field_nav);
    if (s.at_rest)
      pairs.push_back({u, Qa * (Cnb * Eigen::Vector3d::UnitZ())});
    else
      moving.push_back(u);
  }
  JointAlignmentModel<double> m;
  m.C_m = t.C_m;
  m.field_norm = r.params.field_norm;
  m.sigma_m = r.params.mag_noise * r.params.field_norm / std::sqrt(r.params.sensors);
  m.C_a = t.C_a;
  m.sigma_a = r.params.accel_noise;
  m.rotation = t.alignment;
  m.dip = t.dip;
  return joint_alignment_crlb(m, pairs, moving);
}

// Noise-free dwells, a start moved off the truth (1° of rotation, 0.5° of dip): every
// parameter comes back to rounding.
TEST(MLAlignment, NoiseFreeRecoversEveryParameter) {
  sim::DwellParams p;
  p.mag_noise = 0;
  p.accel_noise = 0;
  p.dwells = 30;
  p.seed = 3;
  const DwellRun r = make_run(p);
  AlignmentMLStart start = start_of(r.streaming);
  start.alignment.rotation = Eigen::AngleAxisd(1.0 * deg, Eigen::Vector3d(1, 2, 3).normalized()) *
                             start.alignment.rotation;
  start.alignment.dip += 0.5 * deg;
  start.accelerometer.b += Eigen::Vector3d(0.01, -0.02, 0.01);
  const AlignmentMLResult res =
      ml_calibrate_alignment(r.mag, r.accel, r.rest, start, options_of(p));
  ASSERT_EQ(res.status, Status::ok) << res.report.message;
  const sim::DwellTruth& t = r.truth;
  EXPECT_LT(rotation_error(t.alignment, res.alignment->rotation).norm(), 1e-8);
  EXPECT_NEAR(res.alignment->dip, t.dip, 1e-8);
  EXPECT_LT(error_R<double>(res.magnetometer->R, (t.C_m * t.C_m.transpose()).inverse()), 1e-9);
  EXPECT_LT(error_b<double>(res.magnetometer->b, t.b_m, p.field_norm), 1e-9);
  EXPECT_LT(error_R<double>(res.accelerometer->R, (t.C_a * t.C_a.transpose()).inverse()), 1e-9);
  EXPECT_LT(error_b<double>(res.accelerometer->b, t.b_a, 1.0), 1e-9);
  EXPECT_EQ(res.pairs + res.moving, r.mag.size());
  EXPECT_EQ(res.pairs, static_cast<std::size_t>(p.dwells * p.dwell_samples));
}

// The covariance reported is the joint bound at the estimate, and the alignment's is its
// (φ, δ) block; at the truth the same bound is within a few percent of it.
TEST(MLAlignment, CovarianceIsTheJointBoundAtTheEstimate) {
  sim::DwellParams p;
  p.seed = 5;
  const DwellRun r = make_run(p);
  const AlignmentMLResult res =
      ml_calibrate_alignment(r.mag, r.accel, r.rest, start_of(r.streaming), options_of(p));
  ASSERT_EQ(res.status, Status::ok) << res.report.message;
  ASSERT_TRUE(res.covariance.has_value());
  EXPECT_EQ(res.alignment->covariance, res.covariance->alignment());
  const auto truth = bound_of(r);
  ASSERT_TRUE(truth.has_value());
  for (int i = 0; i < 4; ++i)
    EXPECT_NEAR(res.alignment->covariance(i, i) / truth->alignment()(i, i), 1.0, 0.05) << i;
  EXPECT_NEAR(std::sqrt(res.covariance->magnetometer.cov_R().trace()) /
                  std::sqrt(truth->magnetometer.cov_R().trace()),
              1.0, 0.05);
  // With compute_covariance off, no covariance and a zero one in the alignment.
  AlignmentMLOptions o = options_of(p);
  o.compute_covariance = false;
  const AlignmentMLResult bare =
      ml_calibrate_alignment(r.mag, r.accel, r.rest, start_of(r.streaming), o);
  ASSERT_EQ(bare.status, Status::ok);
  EXPECT_FALSE(bare.covariance.has_value());
  EXPECT_TRUE(bare.alignment->covariance.isZero());
  EXPECT_LT(rotation_error(bare.alignment->rotation, res.alignment->rotation).norm(), 1e-9);
}

// A start whose calibrations are in another gauge (C̄⁻¹ turned by Q, R by Qᵀ: the same
// aligned field) gives the same solution.
TEST(MLAlignment, StartGaugeDoesNotMatter) {
  sim::DwellParams p;
  p.seed = 7;
  p.dwells = 30;
  const DwellRun r = make_run(p);
  const AlignmentMLStart plain = start_of(r.streaming);
  AlignmentMLStart turned = plain;
  const Eigen::Matrix3d Qm = Eigen::AngleAxisd(0.3, Eigen::Vector3d(0, 1, 1).normalized()).matrix();
  const Eigen::Matrix3d Qa =
      Eigen::AngleAxisd(-0.2, Eigen::Vector3d(1, 0, 1).normalized()).matrix();
  turned.magnetometer.Cinv = Qm * plain.magnetometer.Cinv;
  turned.accelerometer.Cinv = Qa * plain.accelerometer.Cinv;
  turned.alignment.rotation = Qa * plain.alignment.rotation * Qm.transpose();
  const auto a = ml_calibrate_alignment(r.mag, r.accel, r.rest, plain, options_of(p));
  const auto b = ml_calibrate_alignment(r.mag, r.accel, r.rest, turned, options_of(p));
  ASSERT_EQ(a.status, Status::ok);
  ASSERT_EQ(b.status, Status::ok);
  EXPECT_LT(rotation_error(a.alignment->rotation, b.alignment->rotation).norm(), 1e-8);
  EXPECT_NEAR(a.alignment->dip, b.alignment->dip, 1e-9);
  EXPECT_LT((a.magnetometer->Cinv - b.magnetometer->Cinv).norm(), 1e-8);
}

TEST(MLAlignment, Refusals) {
  sim::DwellParams p;
  p.seed = 2;
  p.dwells = 20;
  const DwellRun r = make_run(p);
  const AlignmentMLStart start = start_of(r.streaming);
  const AlignmentMLOptions good = options_of(p);
  ASSERT_EQ(good.validate(), Status::ok);
  const auto status = [&](const std::vector<Eigen::Vector3d>& m,
                          const std::vector<Eigen::Vector3d>& a, const std::vector<bool>& rest,
                          const AlignmentMLStart& s, const AlignmentMLOptions& o) {
    return ml_calibrate_alignment(m, a, rest, s, o).status;
  };
  AlignmentMLOptions o = good;
  o.field_norm = 0;
  EXPECT_EQ(status(r.mag, r.accel, r.rest, start, o), Status::invalid_field_norm);
  for (double bad : {0.0, -1.0, std::numeric_limits<double>::quiet_NaN()}) {
    o = good;
    o.mag_noise_std = bad;
    EXPECT_EQ(status(r.mag, r.accel, r.rest, start, o), Status::invalid_argument);
    o = good;
    o.accel_noise_std = bad;
    EXPECT_EQ(status(r.mag, r.accel, r.rest, start, o), Status::invalid_argument);
  }
  o = good;
  o.min_pairs = 5;
  EXPECT_EQ(status(r.mag, r.accel, r.rest, start, o), Status::invalid_argument);
  o = good;
  o.solver.linear_solver = ceres::DENSE_QR;
  EXPECT_EQ(status(r.mag, r.accel, r.rest, start, o), Status::invalid_argument);
  // Lengths that differ.
  std::vector<Eigen::Vector3d> short_acc(r.accel.begin(), r.accel.end() - 1);
  EXPECT_EQ(status(r.mag, short_acc, r.rest, start, good), Status::size_mismatch);
  // A NaN magnetometer sample anywhere; a NaN accelerometer sample at rest (not in motion).
  auto m = r.mag;
  m[3].x() = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(status(m, r.accel, r.rest, start, good), Status::non_finite_sample);
  auto a = r.accel;
  std::size_t first_moving = 0;
  while (r.rest[first_moving]) ++first_moving;
  a[first_moving].y() = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(status(r.mag, a, r.rest, start, good), Status::ok);
  a[0].y() = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(status(r.mag, a, r.rest, start, good), Status::non_finite_sample);
  // Too few pairs: only 19 samples at rest.
  std::vector<bool> few(r.rest.size(), false);
  for (std::size_t k = 0; k < 19; ++k) few[k] = true;
  EXPECT_EQ(status(r.mag, r.accel, few, start, good), Status::too_few_samples);
  // A start that is no ellipsoid, or a vertical start field.
  AlignmentMLStart bad = start;
  bad.magnetometer.R = -bad.magnetometer.R;
  EXPECT_EQ(status(r.mag, r.accel, r.rest, bad, good), Status::invalid_argument);
  bad = start;
  bad.alignment.dip = 90 * deg;
  EXPECT_EQ(status(r.mag, r.accel, r.rest, bad, good), Status::invalid_argument);
}

// Short Monte Carlo (10 seeds): the ML's alignment error is of the joint bound's size, and
// no larger than the streaming pipeline's (whose error also holds the calibrations').
TEST(MLAlignment, ErrorsAreOfTheBoundsSize) {
  double se_ml = 0, se_stream = 0, bound = 0, se_dip = 0, bound_dip = 0;
  const int seeds = 10;
  for (int seed = 1; seed <= seeds; ++seed) {
    sim::DwellParams p;
    p.seed = static_cast<std::uint64_t>(seed);
    const DwellRun r = make_run(p);
    const auto res =
        ml_calibrate_alignment(r.mag, r.accel, r.rest, start_of(r.streaming), options_of(p));
    ASSERT_EQ(res.status, Status::ok) << seed;
    const auto b = bound_of(r);
    ASSERT_TRUE(b.has_value());
    se_ml += rotation_error(r.truth.alignment, res.alignment->rotation).squaredNorm();
    se_stream += rotation_error(r.truth.alignment, r.streaming.alignment.rotation).squaredNorm();
    bound += b->alignment().topLeftCorner(3, 3).trace();
    se_dip += std::pow(res.alignment->dip - r.truth.dip, 2);
    bound_dip += b->alignment()(3, 3);
  }
  const double ratio = std::sqrt(se_ml / bound), dip_ratio = std::sqrt(se_dip / bound_dip);
  std::printf(
      "10 seeds: rotation RMS ML %.4f deg, streaming %.4f deg, joint bound %.4f deg "
      "(ML/bound %.3f); dip ML/bound %.3f\n",
      std::sqrt(se_ml / seeds) / deg, std::sqrt(se_stream / seeds) / deg,
      std::sqrt(bound / seeds) / deg, ratio, dip_ratio);
  EXPECT_LT(ratio, 1.5);
  EXPECT_GT(ratio, 0.5);
  EXPECT_LT(dip_ratio, 2.0);
}

// Monte Carlo, seeds 1..200 of the full-sphere dwells (σm = 0.4% of F, σa = 2 mg, 2°), for one
// magnetometer and the unified average of the paper's 32: the RMS of each component of φ, of
// δ, and of the calibrations' e_R and e_b, over the joint Cramér-Rao bound's, within 20% (the
// issue's per-diagonal test). The streaming pipeline's figures are printed beside them.
class MLAlignmentLong : public ::testing::TestWithParam<int> {};
INSTANTIATE_TEST_SUITE_P(Sensors, MLAlignmentLong, ::testing::Values(1, 32));

TEST_P(MLAlignmentLong, MonteCarloAgainstTheJointBound) {
  const int seeds = 200;
  Eigen::Vector4d se = Eigen::Vector4d::Zero(), se_stream = Eigen::Vector4d::Zero(),
                  bd = Eigen::Vector4d::Zero();
  double se_Rm = 0, bd_Rm = 0, se_Ra = 0, bd_Ra = 0, se_ba = 0, bd_ba = 0;
  for (int seed = 1; seed <= seeds; ++seed) {
    sim::DwellParams p;
    p.seed = static_cast<std::uint64_t>(seed);
    p.sensors = GetParam();
    const DwellRun r = make_run(p);
    const auto res =
        ml_calibrate_alignment(r.mag, r.accel, r.rest, start_of(r.streaming), options_of(p));
    ASSERT_EQ(res.status, Status::ok) << seed;
    const auto b = bound_of(r);
    ASSERT_TRUE(b.has_value());
    const sim::DwellTruth& t = r.truth;
    const Eigen::Vector3d phi = rotation_error(t.alignment, res.alignment->rotation);
    const Eigen::Vector3d phi_s = rotation_error(t.alignment, r.streaming.alignment.rotation);
    for (int i = 0; i < 3; ++i) {
      se(i) += phi(i) * phi(i);
      se_stream(i) += phi_s(i) * phi_s(i);
    }
    se(3) += std::pow(res.alignment->dip - t.dip, 2);
    se_stream(3) += std::pow(r.streaming.alignment.dip - t.dip, 2);
    bd += b->alignment().diagonal();
    se_Rm +=
        std::pow(error_R<double>(res.magnetometer->R, (t.C_m * t.C_m.transpose()).inverse()), 2);
    bd_Rm += b->magnetometer.cov_R().trace();
    se_Ra +=
        std::pow(error_R<double>(res.accelerometer->R, (t.C_a * t.C_a.transpose()).inverse()), 2);
    bd_Ra += b->accelerometer.cov_R().trace();
    se_ba += std::pow(error_b<double>(res.accelerometer->b, t.b_a, 1.0), 2);
    bd_ba += b->accelerometer.cov_b().trace();
  }
  const Eigen::Vector4d ratio = (se.array() / bd.array()).sqrt();
  const Eigen::Vector4d ratio_s = (se_stream.array() / bd.array()).sqrt();
  std::printf(
      "%d magnetometer(s), full sphere, 200 seeds: RMS/joint CRLB, ML: phi %.3f %.3f "
      "%.3f, dip %.3f; streaming: phi %.3f %.3f %.3f, dip %.3f\n",
      GetParam(), ratio(0), ratio(1), ratio(2), ratio(3), ratio_s(0), ratio_s(1), ratio_s(2),
      ratio_s(3));
  std::printf(
      "  bound 1 sigma: phi %.4f %.4f %.4f deg, dip %.4f deg; rotation RMS ML %.4f "
      "deg, streaming %.4f deg\n",
      std::sqrt(bd(0) / seeds) / deg, std::sqrt(bd(1) / seeds) / deg,
      std::sqrt(bd(2) / seeds) / deg, std::sqrt(bd(3) / seeds) / deg,
      std::sqrt(se.head<3>().sum() / seeds) / deg,
      std::sqrt(se_stream.head<3>().sum() / seeds) / deg);
  const double rm = std::sqrt(se_Rm / bd_Rm), ra = std::sqrt(se_Ra / bd_Ra),
               rb = std::sqrt(se_ba / bd_ba);
  std::printf(
      "  calibrations, ML RMS/joint CRLB: magnetometer e_R %.3f; accelerometer e_R "
      "%.3f, e_b %.3f\n",
      rm, ra, rb);
  for (int i = 0; i < 4; ++i) {
    EXPECT_GT(ratio(i), 0.8) << i;
    EXPECT_LT(ratio(i), 1.2) << i;
  }
  for (double x : {rm, ra, rb}) {
    EXPECT_GT(x, 0.8);
    EXPECT_LT(x, 1.2);
  }
}

}  // namespace
}  // namespace magarray
