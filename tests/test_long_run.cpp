// Long runs: 10⁸ float AKF updates and 10⁸ float consistent adds on a slowly turning full sphere,
// against double.
//
// Each sample is generated once (in double, then rounded to float) and fed to the float
// estimator and, as the identical float value, to a double one: the double run is the
// reference for what float arithmetic alone costs on the same stream.
#include <magarray/akf.hpp>
#include <magarray/consistent.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/scenario.hpp>

#include <gtest/gtest.h>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>

namespace magarray {
namespace {

constexpr std::uint64_t kSamples = 100000000;

/// The full-sphere scenario turning slowly: per run, pitch 5000√2 ≈ 7071 cycles, roll
/// 5000√5 ≈ 11180 cycles, yaw 1000√3 ≈ 1732 turns. Incommensurate, so the path never retraces
/// itself; each 10⁵ samples hold about as many turns as the 3000-sample full_sphere_params run,
/// which covers the sphere, so the run covers it ~10³ times. The attitude turns by at most
/// (7071 + 11180 + 1732)·2π/10⁸ ≈ 1.3e-3 rad (0.07°) per sample, about 3.6°/s at 50 Hz.
sim::ScenarioParams slow_sphere() {
  auto p = sim::full_sphere_params(kSamples, 1);
  p.sphere_pitch_cycles = 5000 * std::sqrt(2.0);
  p.sphere_roll_cycles = 5000 * std::sqrt(5.0);
  p.yaw_turns = 1000 * std::sqrt(3.0);
  return p;
}

/// 288 equal-area direction bins: 12 bands of equal height in z (equal area, Archimedes)
/// times 24 sectors in azimuth.
int direction_bin(const Eigen::Vector3d& m) {
  const Eigen::Vector3d u = m.normalized();
  const int band = std::min(11, static_cast<int>((u.z() + 1.0) * 6.0));
  const double az = std::atan2(u.y(), u.x()) + 3.14159265358979323846;
  const int sector = std::min(23, static_cast<int>(az * (24.0 / (2 * 3.14159265358979323846))));
  return band * 24 + sector;
}

/// Smallest eigenvalue (double) of the correlation matrix D P D, D = diag(P)^(−1/2), of a
/// symmetric P with a positive diagonal. PSD is invariant under this congruence, and D P D
/// has a unit diagonal, so its eigenvalues lie in [0, 9] for any PSD P whatever the very
/// different scales of the raw coordinates (x₁..x₉ span raw⁰..raw²).
template <class S>
double min_correlation_eigenvalue(const Matrix9<S>& P) {
  const Matrix9<double> Pd = P.template cast<double>();
  const Vector9<double> d = Pd.diagonal().cwiseSqrt().cwiseInverse();
  const Matrix9<double> rho = d.asDiagonal() * Pd * d.asDiagonal();
  return Eigen::SelfAdjointEigenSolver<Matrix9<double>>(rho, Eigen::EigenvaluesOnly)
      .eigenvalues()(0);
}

/// Tolerance on λ_min(D P D): P in S may miss positive semi-definiteness by its rounding only.
/// If each entry of D P D (|ρ_ij| ≤ 1) is off by at most ε_S, about one rounding at the scale
/// √(P_ii P_jj), Weyl's inequality moves the eigenvalues by at most ‖E‖₂ ≤ ‖E‖_F ≤ 9 ε_S.
/// (Measured on this stream in float: worst −1.3 ε, near k = 10³ while the prior still
/// dominates; positive after that.) A P that turned indefinite numerically, as the covariance
/// form of eq. (24) does in float, has λ_min(D P D) of −1e-3 to −1, while the double run's
/// λ_min(D P D) is ≈ 2e-3 from 10⁶ samples on: a real loss of definiteness shows far beyond
/// the tolerance.
template <class S>
constexpr double psd_tolerance() {
  return 9.0 * static_cast<double>(std::numeric_limits<S>::epsilon());
}

template <class S>
bool calibration_finite(const Calibration<S>& c) {
  return detail::all_finite(c.R) && detail::all_finite(c.b) && detail::all_finite(c.Cinv);
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

bool is_decade(std::uint64_t k) {
  for (std::uint64_t d = 10000; d <= kSamples; d *= 10)
    if (k == d) return true;
  return false;
}

struct Errors {
  double e_R, e_b;
};
template <class S>
Errors errors(const Calibration<S>& c, const Eigen::Matrix3d& R, const Eigen::Vector3d& b,
              double F) {
  const Calibration<double> d = c.template cast<double>();
  return {error_R(d.R, R), error_b(d.b, b, F)};
}

/// The first sample count at which float was no longer within 2x of double (a diagnostic:
/// the test asserts the bound at the end of the run only, as the issue states it).
struct FirstBeyondTwice {
  std::uint64_t at = 0;
  void see(const Errors& f, const Errors& d, std::uint64_t k) {
    if (at == 0 && (f.e_R > 2 * d.e_R || f.e_b > 2 * d.e_b)) at = k;
  }
};

/// Worst λ_min(D P D) seen over the run, and where.
struct Worst {
  double value = std::numeric_limits<double>::infinity();
  std::uint64_t at = 0;
  void see(double v, std::uint64_t k) {
    if (v < value) value = v, at = k;
  }
};

/// Checks P (finite, exactly symmetric, positive diagonal, PSD to rounding), x and the
/// calibration of one filter; adds P's λ_min(D P D) to `worst`.
template <class S>
void check_filter(const AdaptiveKalmanFilter<S>& f, std::uint64_t k, Worst& worst) {
  const Matrix9<S> P = f.P();
  ASSERT_TRUE(detail::all_finite(P)) << "k = " << k;
  ASSERT_TRUE(P == P.transpose()) << "P not symmetric at k = " << k;
  ASSERT_GT(P.diagonal().minCoeff(), S(0)) << "k = " << k;
  const double lmin = min_correlation_eigenvalue(P);
  worst.see(lmin, k);
  ASSERT_GE(lmin, -psd_tolerance<S>()) << "P indefinite at k = " << k;
  ASSERT_TRUE(detail::all_finite(f.x())) << "k = " << k;
  ASSERT_TRUE(std::isfinite(f.lambda())) << "k = " << k;
  // calibration() is empty while x̂ is no real ellipsoid: early on, while the slow motion has
  // swept only part of the sphere. From 10⁵ samples (one sweep of it) on it must exist.
  const auto cal = f.calibration();
  if (k >= 100000) {
    ASSERT_TRUE(cal.has_value()) << "k = " << k;
  }
  if (cal) {
    ASSERT_TRUE(calibration_finite(*cal)) << "k = " << k;
  }
}

TEST(LongRun, AkfFloatStaysPositiveSemiDefiniteAndWithinTwiceDouble) {
  const auto t0 = std::chrono::steady_clock::now();
  const auto p = slow_sphere();
  sim::Scenario<double, 1> sc(p);
  const auto truth = sc.truth();
  const Eigen::Matrix3d R = truth.R_sensor(0);
  const Eigen::Vector3d b = truth.b_sensor(0);
  AdaptiveKalmanFilter<float>::Options of;
  of.field_norm = static_cast<float>(p.field_norm);
  AdaptiveKalmanFilter<double>::Options od;
  od.field_norm = p.field_norm;
  AdaptiveKalmanFilter<float> ff(of);
  AdaptiveKalmanFilter<double> fd(od);

  Worst worst_f, worst_d;
  FirstBeyondTwice beyond;
  std::array<bool, 288> seen{};
  int min_window_coverage = 288;
  std::uint64_t checks = 0;
  sim::Epoch<double, 1> e;
  for (std::uint64_t k = 1; k <= kSamples; ++k) {
    ASSERT_TRUE(sc.next(e));
    const Eigen::Vector3f mf = e.readings.col(0).cast<float>();
    // update() commits only finite states, so ok at every step means no NaN/Inf in x̂, P, Λ.
    ASSERT_EQ(ff.update(mf), Status::ok) << "float, k = " << k;
    ASSERT_EQ(fd.update(mf.cast<double>()), Status::ok) << "double, k = " << k;
    if ((k & 15u) == 0) seen[static_cast<std::size_t>(direction_bin(e.field_body))] = true;
    if (k % 1000000 == 0) {  // every 10⁶-sample window visits every bin
      min_window_coverage = std::min(min_window_coverage,
                                     static_cast<int>(std::count(seen.begin(), seen.end(), true)));
      seen.fill(false);
    }
    // Every sample at the start (where the prior dominates and P is least well conditioned),
    // every 10³ up to 10⁵, then every 10⁵.
    const bool check = k <= 1000 || (k <= 100000 && k % 1000 == 0) || k % 100000 == 0;
    if (check) {
      ++checks;
      check_filter(ff, k, worst_f);
      check_filter(fd, k, worst_d);
      if (::testing::Test::HasFatalFailure()) return;
      if (k >= 100000)
        beyond.see(errors(*ff.calibration(), R, b, p.field_norm),
                   errors(*fd.calibration(), R, b, p.field_norm), k);
    }
    if (is_decade(k)) {
      const Errors ef = errors(*ff.calibration(), R, b, p.field_norm);
      const Errors ed = errors(*fd.calibration(), R, b, p.field_norm);
      std::printf(
          "k = %.0e: e_R float %.4g double %.4g, e_b float %.4g double %.4g, "
          "|R_f - R_d| %.3g, Lambda float/double %.4g  (%.0f s)\n",
          static_cast<double>(k), ef.e_R, ed.e_R, ef.e_b, ed.e_b,
          error_R(Eigen::Matrix3d(ff.calibration()->R.cast<double>()), fd.calibration()->R),
          static_cast<double>(ff.lambda()) / fd.lambda(), seconds_since(t0));
      std::fflush(stdout);
    }
  }
  EXPECT_EQ(ff.count(), kSamples);
  const Errors ef = errors(*ff.calibration(), R, b, p.field_norm);
  const Errors ed = errors(*fd.calibration(), R, b, p.field_norm);
  std::printf(
      "AKF 10^8: %llu checks; worst lambda_min(D P D) float %.3g (%.2f eps, k = %llu), "
      "double %.3g (k = %llu); tolerance float %.3g; min direction coverage per 10^6 "
      "samples %d/288; float first beyond 2x double at k = %llu (0: never); %.0f s\n",
      static_cast<unsigned long long>(checks), worst_f.value,
      worst_f.value / std::numeric_limits<float>::epsilon(),
      static_cast<unsigned long long>(worst_f.at), worst_d.value,
      static_cast<unsigned long long>(worst_d.at), psd_tolerance<float>(), min_window_coverage,
      static_cast<unsigned long long>(beyond.at), seconds_since(t0));
  EXPECT_EQ(min_window_coverage, 288);
  // The bound, as is: float within 2x of double on the same samples.
  EXPECT_LE(ef.e_R, 2 * ed.e_R);
  EXPECT_LE(ef.e_b, 2 * ed.e_b);
}

TEST(LongRun, ConsistentFloatWithinTwiceDouble) {
  const auto t0 = std::chrono::steady_clock::now();
  const auto p = slow_sphere();
  sim::Scenario<double, 1> sc(p);
  const auto truth = sc.truth();
  const Eigen::Matrix3d R = truth.R_sensor(0);
  const Eigen::Vector3d b = truth.b_sensor(0);
  ConsistentEstimator<float>::Options of;
  of.field_norm = static_cast<float>(p.field_norm);
  ConsistentEstimator<double>::Options od;
  od.field_norm = p.field_norm;
  ConsistentEstimator<float> ef(of);
  ConsistentEstimator<double> ed(od);
  FirstBeyondTwice beyond;
  sim::Epoch<double, 1> e;
  for (std::uint64_t k = 1; k <= kSamples; ++k) {
    ASSERT_TRUE(sc.next(e));
    const Eigen::Vector3f mf = e.readings.col(0).cast<float>();
    ASSERT_EQ(ef.add(mf), Status::ok) << "float, k = " << k;
    ASSERT_EQ(ed.add(mf.cast<double>()), Status::ok) << "double, k = " << k;
    if (k % 1000000 != 0) continue;
    // Every 10⁶ samples: finite sums, and both fits with their errors.
    const auto m = ef.moments();
    ASSERT_EQ(m.count, k);
    ASSERT_TRUE(m.sums.allFinite() && detail::all_finite(m.centre) && std::isfinite(m.scale))
        << "k = " << k;
    typename ConsistentEstimator<float>::Summary sf;
    typename ConsistentEstimator<double>::Summary sd;
    ASSERT_EQ(ef.solve(sf), Status::ok) << "k = " << k;
    ASSERT_EQ(ed.solve(sd), Status::ok) << "k = " << k;
    ASSERT_TRUE(calibration_finite(sf.calibration)) << "k = " << k;
    const Errors xf = errors(sf.calibration, R, b, p.field_norm);
    const Errors xd = errors(sd.calibration, R, b, p.field_norm);
    beyond.see(xf, xd, k);
    if (is_decade(k)) {
      std::printf(
          "k = %.0e: e_R float %.4g double %.4g, e_b float %.4g double %.4g, "
          "sigma^2 float %.5f double %.5f  (%.0f s)\n",
          static_cast<double>(k), xf.e_R, xd.e_R, xf.e_b, xd.e_b,
          static_cast<double>(sf.noise_variance), sd.noise_variance, seconds_since(t0));
      std::fflush(stdout);
    }
    if (k == kSamples) {
      std::printf("consistent 10^8: float first beyond 2x double at k = %llu (0: never); %.0f s\n",
                  static_cast<unsigned long long>(beyond.at), seconds_since(t0));
      // The bound, as is: float within 2x of double on the same samples.
      EXPECT_LE(xf.e_R, 2 * xd.e_R);
      EXPECT_LE(xf.e_b, 2 * xd.e_b);
    }
  }
  EXPECT_EQ(ef.count(), kSamples);
}

}  // namespace
}  // namespace magarray
