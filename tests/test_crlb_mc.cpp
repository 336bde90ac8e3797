// Monte Carlo: the Cramér-Rao covariance against the covariance of the ML estimate (M = 1000,
// seeds 1..1000).
#include <magarray/ceres/ml.hpp>
#include <magarray/crlb.hpp>
#include <magarray/sim/dataset.hpp>

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <cmath>
#include <cstdio>
#include <vector>

namespace magarray {
namespace {

using Vec9 = Eigen::Matrix<double, 9, 1>;
using Mat9 = Eigen::Matrix<double, 9, 9>;

// The 9 free numbers of (R, b): R00, R11, R22, R01, R02, R12, b (raw units).
Vec9 free_parameters(const Eigen::Matrix3d& R, const Eigen::Vector3d& b) {
  Vec9 v;
  v << R(0, 0), R(1, 1), R(2, 2), R(0, 1), R(0, 2), R(1, 2), b;
  return v;
}
// The same selection from a covariance of [vec R (column-major); b].
Mat9 free_covariance(const Eigen::Matrix<double, 12, 12>& c) {
  const int idx[9] = {0, 4, 8, 3, 6, 7, 9, 10, 11};  // vec index of (r, c) is 3c + r
  Mat9 out;
  for (int i = 0; i < 9; ++i)
    for (int j = 0; j < 9; ++j) out(i, j) = c(idx[i], idx[j]);
  return out;
}

struct Study {
  std::vector<Vec9> errors;
  Mat9 bound_sum = Mat9::Zero();
  double mahalanobis = 0;  // Σ eᵀ Σ⁻¹ e with each seed's own bound Σ
  int failures = 0;

  void add(const MLResult& r, const Eigen::Matrix3d& R, const Eigen::Vector3d& b,
           const CalibrationCovariance<double>& bound) {
    if (!r.ok()) {
      ++failures;
      return;
    }
    const Vec9 e = free_parameters(r.calibration->R, r.calibration->b) - free_parameters(R, b);
    const Mat9 S = free_covariance(bound.covariance);
    errors.push_back(e);
    bound_sum += S;
    mahalanobis += e.dot(S.llt().solve(e));
  }

  // Per diagonal entry: Monte Carlo variance (about the Monte Carlo mean) over the mean bound.
  void check(const char* what) const {
    const double K = static_cast<double>(errors.size());
    Vec9 mean = Vec9::Zero();
    for (const auto& e : errors) mean += e / K;
    Mat9 cov = Mat9::Zero();
    for (const auto& e : errors) cov += (e - mean) * (e - mean).transpose() / (K - 1);
    const Mat9 bound = bound_sum / K;
    static const char* names[9] = {"R00", "R11", "R22", "R01", "R02", "R12", "bx", "by", "bz"};
    // Information only (not asserted): the whole-matrix view. The per-seed Mahalanobis sum is
    // χ²(9K) if the errors are Gaussian with exactly the bound's covariance; the generalized
    // eigenvalues of (MC covariance, bound) show which directions differ.
    const Eigen::GeneralizedSelfAdjointEigenSolver<Mat9> ge(cov, bound);
    std::printf(
        "%s (%d runs): Mahalanobis sum %.1f for %d degrees of freedom; "
        "MC/CRLB generalized eigenvalues %.3f .. %.3f\n",
        what, static_cast<int>(K), mahalanobis, static_cast<int>(9 * K),
        ge.eigenvalues().minCoeff(), ge.eigenvalues().maxCoeff());
    for (int i = 0; i < 9; ++i) {
      const double ratio = cov(i, i) / bound(i, i);
      const double bias = mean(i) / std::sqrt(bound(i, i));
      std::printf("  %s: MC var %.4e, CRLB %.4e, ratio %.4f, bias %+.3f sigma\n", names[i],
                  cov(i, i), bound(i, i), ratio, bias);
      EXPECT_NEAR(ratio, 1.0, 0.2) << what << " " << names[i];
    }
  }
};

TEST(CrlbMonteCarlo, BoundMatchesMlCovarianceAtM1000) {
  constexpr int kSeeds = 1000;
  constexpr int kN = 32;
  Study sensor, array;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    sim::ScenarioParams p;
    p.samples = 1000;
    p.seed = static_cast<std::uint64_t>(seed);
    const auto d = sim::generate<double, kN>(p);
    std::vector<Eigen::Vector3d> u;
    for (const auto& f : d.field_body) u.push_back(f.normalized());
    MLOptions o;
    o.field_norm = p.field_norm;
    o.compute_covariance = false;
    const auto b1 = crlb(d.truth.C_sensor(0), p.field_norm, p.noise_std, u);
    const auto ba = crlb_unified(d.truth.C_bar, p.field_norm, p.noise_std, kN, u);
    ASSERT_TRUE(b1 && ba);
    sensor.add(ml_calibrate(d.sensor(0), o), d.truth.R_sensor(0), d.truth.b_sensor(0), *b1);
    array.add(ml_calibrate(d.average(), o), d.truth.R_bar, d.truth.b_bar, *ba);
  }
  EXPECT_EQ(sensor.failures, 0);
  EXPECT_EQ(array.failures, 0);
  sensor.check("sensor #1");
  array.check("32-sensor average");
}

}  // namespace
}  // namespace magarray
