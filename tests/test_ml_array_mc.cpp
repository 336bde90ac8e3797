// Monte Carlo: joint array ML on the paper's scenario (32 sensors, M = 3000, seeds 1..5).
#include <magarray/ceres/ml.hpp>
#include <magarray/ceres/ml_array.hpp>
#include <magarray/crlb.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dataset.hpp>

#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include <cmath>
#include <cstdio>
#include <vector>

namespace magarray {
namespace {

TEST(MLArrayMonteCarlo, PaperScenarioRelativeRotationsAndUnifiedCalibration) {
  constexpr int kSeeds = 5;
  constexpr int kN = 32;
  constexpr double kDeg = 180.0 / 3.14159265358979323846;
  double angle2 = 0, bound2 = 0, joint_R2 = 0, avg_R2 = 0, joint_b2 = 0, avg_b2 = 0;
  int angles = 0;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    sim::ScenarioParams p;
    p.samples = 3000;
    p.seed = static_cast<std::uint64_t>(seed);
    const auto d = sim::generate<double, kN>(p);
    MLArrayOptions o;
    o.field_norm = p.field_norm;
    const MLArrayResult r = ml_calibrate_array(d.readings, o);
    ASSERT_TRUE(r.ok()) << "seed " << seed << ": " << to_string(r.status) << " "
                        << r.report.message;
    MLOptions so;
    so.field_norm = p.field_norm;
    so.compute_covariance = false;
    const MLResult avg = ml_calibrate(d.average(), so);
    ASSERT_TRUE(avg.ok()) << "seed " << seed;

    // Gauge alignment: Q̂ = polar(C₀⁻¹Ĉ₀); truth of sensor i: Q̂ᵀ polar(C₀⁻¹C_i) Q̂.
    const Eigen::Matrix3d C0_inv = d.truth.C_sensor(0).inverse();
    const Eigen::Matrix3d Qh = polar_rotation(Eigen::Matrix3d(C0_inv * r.C[0]));
    for (int i = 1; i < kN; ++i) {
      const Eigen::Matrix3d P = polar_rotation(Eigen::Matrix3d(C0_inv * d.truth.C_sensor(i)));
      const double a = Eigen::AngleAxisd((Qh.transpose() * P * Qh).transpose() *
                                         r.relative_rotation[static_cast<std::size_t>(i)])
                           .angle();
      angle2 += a * a;
      ++angles;
    }
    std::vector<Eigen::Matrix3d> C;
    for (int i = 0; i < kN; ++i) C.push_back(d.truth.C_sensor(i));
    std::vector<Eigen::Vector3d> u;
    for (const auto& f : d.field_body) u.push_back(f.normalized());
    const auto bound = joint_crlb(C, std::vector<double>(kN, p.noise_std), p.field_norm, u);
    ASSERT_TRUE(bound.has_value());
    bound2 += std::pow(bound->rms_relative_angle(), 2);

    const auto ej = calibration_error(*r.unified, d.truth.R_bar, d.truth.b_bar);
    const auto ea = calibration_error(*avg.calibration, d.truth.R_bar, d.truth.b_bar);
    joint_R2 += ej.e_R * ej.e_R;
    avg_R2 += ea.e_R * ea.e_R;
    joint_b2 += ej.e_b * ej.e_b;
    avg_b2 += ea.e_b * ea.e_b;
  }
  const double rms_angle = std::sqrt(angle2 / angles) * kDeg;
  const double rms_bound = std::sqrt(bound2 / kSeeds) * kDeg;
  const double ratio_R = std::sqrt(joint_R2 / avg_R2);
  std::printf("relative rotations: RMS angle error %.5f deg over %d (CRLB %.5f deg)\n", rms_angle,
              angles, rms_bound);
  std::printf(
      "unified: joint RMS e_R %.6f, ML on the average %.6f (ratio %.4f); e_b %.7f vs %.7f (ratio %.4f)\n",
      std::sqrt(joint_R2 / kSeeds), std::sqrt(avg_R2 / kSeeds), ratio_R,
      std::sqrt(joint_b2 / kSeeds), std::sqrt(avg_b2 / kSeeds), std::sqrt(joint_b2 / avg_b2));
  EXPECT_LE(rms_angle, 0.02);
  EXPECT_LE(ratio_R, 1.05);
}

}  // namespace
}  // namespace magarray
