// Monte Carlo: ML on the paper's scenario (M = 3000, seeds 1..300) against the Cramér-Rao bound.
#include <magarray/ceres/ml.hpp>
#include <magarray/crlb.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dataset.hpp>

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdio>
#include <vector>

namespace magarray {
namespace {

// Sums of squared errors and of bound traces over the seeds: RMS = √(sum / K).
struct Tally {
  double e_R2 = 0, e_b2 = 0, crlb_R2 = 0, crlb_b2 = 0;
  int runs = 0, failures = 0;
  void add(const MLResult& r, const Matrix3<double>& R, const Vector3<double>& b,
           const CalibrationCovariance<double>& bound) {
    if (!r.ok()) {
      ++failures;
      return;
    }
    const auto e = calibration_error(*r.calibration, R, b);
    e_R2 += e.e_R * e.e_R;
    e_b2 += e.e_b * e.e_b;
    crlb_R2 += bound.rms_R() * bound.rms_R();
    crlb_b2 += bound.rms_b() * bound.rms_b();
    ++runs;
  }
  double ratio_R() const { return std::sqrt(e_R2 / crlb_R2); }
  double ratio_b() const { return std::sqrt(e_b2 / crlb_b2); }
  void print(const char* what) const {
    std::printf(
        "%s: %d runs, RMS e_R %.6f (CRLB %.6f, ratio %.4f), RMS e_b %.7f (CRLB %.7f, ratio %.4f)\n",
        what, runs, std::sqrt(e_R2 / runs), std::sqrt(crlb_R2 / runs), ratio_R(),
        std::sqrt(e_b2 / runs), std::sqrt(crlb_b2 / runs), ratio_b());
  }
};

TEST(MLMonteCarlo, PaperScenarioSensorAndArrayAtTheBound) {
  constexpr int kSeeds = 300;
  constexpr int kN = 32;
  Tally sensor, array;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    sim::ScenarioParams p;  // the paper's defaults: F = 491.682 mG, σ = 1 mG, ±20° tilt
    p.samples = 3000;
    p.seed = static_cast<std::uint64_t>(seed);
    const auto d = sim::generate<double, kN>(p);
    std::vector<Eigen::Vector3d> u;
    for (const auto& f : d.field_body) u.push_back(f.normalized());
    MLOptions o;
    o.field_norm = p.field_norm;
    o.compute_covariance = false;
    // Sensor #1 (column 0); its truth includes its mounting rotation (docs/design.md §5).
    const auto b1 = crlb(d.truth.C_sensor(0), p.field_norm, p.noise_std, u);
    ASSERT_TRUE(b1.has_value());
    sensor.add(ml_calibrate(d.sensor(0), o), d.truth.R_sensor(0), d.truth.b_sensor(0), *b1);
    // The unified average of the 32 sensors: one sensor with noise σ/√32.
    const auto ba = crlb_unified(d.truth.C_bar, p.field_norm, p.noise_std, kN, u);
    ASSERT_TRUE(ba.has_value());
    array.add(ml_calibrate(d.average(), o), d.truth.R_bar, d.truth.b_bar, *ba);
  }
  sensor.print("sensor #1");
  array.print("32-sensor average");
  EXPECT_EQ(sensor.failures, 0);
  EXPECT_EQ(array.failures, 0);
  EXPECT_LE(sensor.ratio_R(), 1.15);
  EXPECT_LE(sensor.ratio_b(), 1.15);
  EXPECT_LE(array.ratio_R(), 1.15);
  EXPECT_LE(array.ratio_b(), 1.15);
}

// Per-axis noise (docs/design.md §4.3-4.4): a sphere-like sensor, full-sphere motion, the
// σ of the cases of the noise study (fractions of F). The per-axis ML at the per-axis bound,
// its σ̂ within 15% (median).
TEST(MLMonteCarlo, PerAxisNoiseAtThePerAxisBound) {
  constexpr int kSeeds = 100;
  const double F = 491.682;
  const std::vector<Eigen::Vector3d> cases = {{1.0, 1.0, 1.0}, {0.5, 0.5, 1.0}, {0.5, 0.5, 2.0},
                                              {2.0, 0.5, 0.5}, {0.5, 0.5, 1.5}, {1.5, 0.5, 0.5}};
  for (const Eigen::Vector3d& percent : cases) {
    const Eigen::Vector3d sigma = percent * (F / 100.0);
    Tally per_axis, isotropic;
    std::vector<double> sigma_error[3];
    for (int seed = 1; seed <= kSeeds; ++seed) {
      sim::ScenarioParams p = sim::full_sphere_params(3000, static_cast<std::uint64_t>(seed));
      p.C = (Eigen::Matrix3d() << 1.0, 0.02, -0.01, 0.02, 0.95, 0.03, -0.01, 0.03, 1.05).finished();
      p.noise_std_axes = sigma;
      const auto d = sim::generate<double, 1>(p);
      std::vector<Eigen::Vector3d> u;
      for (const auto& f : d.field_body) u.push_back(f.normalized());
      const auto bound = crlb_per_axis(d.truth.C_sensor(0), F, sigma, u);
      ASSERT_TRUE(bound.has_value());
      MLOptions o;
      o.field_norm = F;
      o.compute_covariance = false;
      isotropic.add(ml_calibrate(d.sensor(0), o), d.truth.R_sensor(0), d.truth.b_sensor(0), *bound);
      o.noise_model = NoiseModel::per_axis;
      const MLResult r = ml_calibrate(d.sensor(0), o);
      per_axis.add(r, d.truth.R_sensor(0), d.truth.b_sensor(0), *bound);
      if (r.ok())
        for (int a = 0; a < 3; ++a)
          sigma_error[a].push_back(std::abs(r.noise_std_axes(a) / sigma(a) - 1.0));
    }
    std::printf("sigma %.1f%% %.1f%% %.1f%% of F:\n", percent(0), percent(1), percent(2));
    isotropic.print("  isotropic ML");
    per_axis.print("  per-axis ML ");
    EXPECT_EQ(per_axis.failures, 0);
    EXPECT_LE(per_axis.ratio_R(), 1.1);
    EXPECT_LE(per_axis.ratio_b(), 1.1);
    // The bound is a bound: an efficient estimator sits at it, not far below.
    EXPECT_GE(per_axis.ratio_R(), 0.9);
    for (int a = 0; a < 3; ++a) {
      auto& e = sigma_error[a];
      std::nth_element(e.begin(), e.begin() + static_cast<std::ptrdiff_t>(e.size() / 2), e.end());
      const double median = e[e.size() / 2];
      std::printf("  sigma axis %d: median |relative error| %.4f\n", a, median);
      EXPECT_LE(median, 0.15) << "axis " << a;
    }
  }
}

}  // namespace
}  // namespace magarray
