// Monte Carlo acceptance of the consistent estimator on the paper's scenario (seeds 1..K):
// σ estimate, accuracy at M = 3000, consistency in M against the LS floor, covariances; and
// per-axis noise on a sphere-like sensor against the per-axis bound.
#include <magarray/akf.hpp>
#include <magarray/array_model.hpp>
#include <magarray/consistent.hpp>
#include <magarray/crlb.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dataset.hpp>
#include <magarray/sim/random.hpp>

#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

namespace magarray {
namespace {

constexpr double kF = 491.682;

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/// The sphere-like sensor of the per-axis and full-noise cases, in full-sphere motion.
sim::ScenarioParams sphere_like(std::uint64_t M, int seed) {
  sim::ScenarioParams p = sim::full_sphere_params(M, static_cast<std::uint64_t>(seed));
  p.C = (Eigen::Matrix3d() << 1.0, 0.02, -0.01, 0.02, 0.95, 0.03, -0.01, 0.03, 1.05).finished();
  return p;
}

/// The unit field directions of a data set, for the bounds.
std::vector<Eigen::Vector3d> directions(const sim::Dataset<double, 1>& d) {
  std::vector<Eigen::Vector3d> u;
  for (const auto& f : d.field_body) u.push_back(f.normalized());
  return u;
}

/// Every sample into a ConsistentEstimator<double> with options o at F = kF, then solve.
Status solve_stream(ConsistentEstimator<double>::Options o,
                    const std::vector<Eigen::Vector3d>& samples,
                    ConsistentEstimator<double>::Summary& s) {
  o.field_norm = kF;
  ConsistentEstimator<double> est(o);
  for (const auto& m : samples) EXPECT_EQ(est.add(m), Status::ok);
  return est.solve(s);
}

/// One fit of a stream with estimator ConsistentEstimator<S, T>; errors against (R, b).
struct Fit {
  Status status = Status::ok;
  double e_R = 0, e_b = 0, sigma = 0;
  Eigen::Vector3d b_err = Eigen::Vector3d::Zero();  // b̂ − b, raw units
  Eigen::Matrix<double, 9, 1> R_err = Eigen::Matrix<double, 9, 1>::Zero();
  double var_b = 0, var_R = 0;  // predicted tr Cov(b̂), tr Cov(vec R̂)
};

template <class S, class T = S>
Fit fit(const std::vector<Eigen::Vector3d>& data, const Eigen::Matrix3d& R,
        const Eigen::Vector3d& b, std::optional<double> noise_variance = std::nullopt) {
  typename ConsistentEstimator<S, T>::Options o;
  o.field_norm = static_cast<S>(kF);
  if (noise_variance) o.noise_variance = static_cast<S>(*noise_variance);
  ConsistentEstimator<S, T> est(o);
  for (const auto& m : data) EXPECT_EQ(est.add(m.cast<S>()), Status::ok);
  typename ConsistentEstimator<S, T>::Summary sol;
  Fit f;
  f.status = est.solve(sol);
  if (f.status != Status::ok) return f;
  const Eigen::Matrix3d Rh = sol.calibration.R.template cast<double>();
  const Eigen::Vector3d bh = sol.calibration.b.template cast<double>();
  f.e_R = error_R(Rh, R);
  f.e_b = error_b(bh, b, kF);
  f.sigma = std::sqrt(static_cast<double>(sol.noise_variance));
  f.b_err = bh - b;
  const Eigen::Matrix3d dR = Rh - R;
  f.R_err = Eigen::Map<const Eigen::Matrix<double, 9, 1>>(dR.data());
  f.var_b = static_cast<double>(sol.covariance_b.trace());
  f.var_R = static_cast<double>(sol.covariance_R.trace());
  return f;
}

sim::ScenarioParams paper(std::uint64_t M, std::uint64_t seed) {
  sim::ScenarioParams p;
  p.samples = M;
  p.seed = seed;
  return p;
}

TEST(ConsistentMonteCarlo, NoiseEstimateWithinTenPercentM3000) {
  // Median over seeds 1..50 of σ̂: sensor #1 (column 0 of the 32-sensor run, σ = 1 mG) and
  // the 32-sensor average (σ/√32). float works for sensor #1; for the average a float solve
  // cannot resolve σ²/s² ≈ 2ε, so float samples take the double solve there.
  std::vector<double> s1, s1f, avg, avgfd;
  for (std::uint64_t seed = 1; seed <= 50; ++seed) {
    const auto d = sim::generate<double, 32>(paper(3000, seed));
    const auto x1 = d.sensor(0), xa = d.average();
    const Fit a = fit<double>(x1, d.truth.R_sensor(0), d.truth.b_sensor(0));
    const Fit af = fit<float>(x1, d.truth.R_sensor(0), d.truth.b_sensor(0));
    const Fit b = fit<double>(xa, d.truth.R_bar, d.truth.b_bar);
    const Fit bf = fit<float, double>(xa, d.truth.R_bar, d.truth.b_bar);
    ASSERT_EQ(a.status, Status::ok);
    ASSERT_EQ(af.status, Status::ok);
    ASSERT_EQ(b.status, Status::ok);
    ASSERT_EQ(bf.status, Status::ok);
    s1.push_back(a.sigma);
    s1f.push_back(af.sigma);
    avg.push_back(b.sigma);
    avgfd.push_back(bf.sigma);
  }
  const double sa = 1.0 / std::sqrt(32.0);
  std::printf(
      "median sigma: sensor #1 %.4f (float %.4f) of 1; average %.4f (float/double %.4f) of %.4f\n",
      median(s1), median(s1f), median(avg), median(avgfd), sa);
  EXPECT_NEAR(median(s1), 1.0, 0.1);
  EXPECT_NEAR(median(s1f), 1.0, 0.1);
  EXPECT_NEAR(median(avg), sa, 0.1 * sa);
  EXPECT_NEAR(median(avgfd), sa, 0.1 * sa);
}

TEST(ConsistentMonteCarlo, AccuracyM3000TwoHundredSeeds) {
  // Median e_R over seeds 1..200: sensor #1 ≤ 0.012, 32-sensor average ≤ 0.0015.
  // The first-order covariances are checked against the spread of the same runs.
  std::vector<double> eR1, eR1f, eRa, eRafd, eb1, eba;
  double sq_b = 0, pred_b = 0, sq_R = 0, pred_R = 0;
  for (std::uint64_t seed = 1; seed <= 200; ++seed) {
    const auto d = sim::generate<double, 32>(paper(3000, seed));
    const auto x1 = d.sensor(0), xa = d.average();
    const Fit a = fit<double>(x1, d.truth.R_sensor(0), d.truth.b_sensor(0));
    const Fit af = fit<float>(x1, d.truth.R_sensor(0), d.truth.b_sensor(0));
    const Fit b = fit<double>(xa, d.truth.R_bar, d.truth.b_bar);
    const Fit bf = fit<float, double>(xa, d.truth.R_bar, d.truth.b_bar);
    ASSERT_EQ(a.status, Status::ok) << "seed " << seed;
    ASSERT_EQ(af.status, Status::ok) << "seed " << seed;
    ASSERT_EQ(b.status, Status::ok) << "seed " << seed;
    ASSERT_EQ(bf.status, Status::ok) << "seed " << seed;
    eR1.push_back(a.e_R);
    eR1f.push_back(af.e_R);
    eRa.push_back(b.e_R);
    eRafd.push_back(bf.e_R);
    eb1.push_back(a.e_b);
    eba.push_back(b.e_b);
    sq_b += a.b_err.squaredNorm();
    pred_b += a.var_b;
    sq_R += a.R_err.squaredNorm();
    pred_R += a.var_R;
  }
  const double rms_b = std::sqrt(sq_b / 200), rms_R = std::sqrt(sq_R / 200);
  const double cov_b = std::sqrt(pred_b / 200), cov_R = std::sqrt(pred_R / 200);
  std::printf("median e_R: sensor #1 %.5f (float %.5f), average %.5f (float/double %.5f)\n",
              median(eR1), median(eR1f), median(eRa), median(eRafd));
  std::printf("median e_b: sensor #1 %.5f, average %.5f\n", median(eb1), median(eba));
  std::printf("sensor #1 RMS |b err| %.4f mG vs predicted %.4f; RMS e_R %.5f vs predicted %.5f\n",
              rms_b, cov_b, rms_R, cov_R);
  EXPECT_LE(median(eR1), 0.012);
  EXPECT_LE(median(eR1f), 0.012);
  EXPECT_LE(median(eRa), 0.0015);
  EXPECT_LE(median(eRafd), 0.0015);
  // First-order covariance: within a factor 1.5 of the Monte Carlo spread (homoscedastic
  // approximation of the algebraic residual; see ConsistentSolution).
  EXPECT_GT(cov_b / rms_b, 1 / 1.5);
  EXPECT_LT(cov_b / rms_b, 1.5);
  EXPECT_GT(cov_R / rms_R, 1 / 1.5);
  EXPECT_LT(cov_R / rms_R, 1.5);
}

TEST(ConsistentMonteCarlo, ErrorFallsWithMWhileLeastSquaresHasAFloor) {
  // Sensor #1, double, seeds 1..50, M = 3000 and 30000 (the same trajectory sampled 10x
  // denser). The consistent estimator keeps improving; plain LS of eq. (16) (σ² = 0, the
  // baseline with the AKF's bias) stays on its σ²-bias floor, and so does the paper's AKF
  // (eqs. 20-24) run on the same samples.
  std::vector<double> c3, c30, l3, l30, a3, a30;
  for (std::uint64_t seed = 1; seed <= 50; ++seed) {
    for (std::uint64_t M : {3000u, 30000u}) {
      const auto d = sim::generate<double, 32>(paper(M, seed));
      const auto x1 = d.sensor(0);
      const Fit c = fit<double>(x1, d.truth.R_sensor(0), d.truth.b_sensor(0));
      const Fit l = fit<double>(x1, d.truth.R_sensor(0), d.truth.b_sensor(0), 0.0);
      ASSERT_EQ(c.status, Status::ok);
      ASSERT_EQ(l.status, Status::ok);
      (M == 3000 ? c3 : c30).push_back(c.e_R);
      (M == 3000 ? l3 : l30).push_back(l.e_R);
      AdaptiveKalmanFilter<double>::Options ao;
      ao.field_norm = kF;
      AdaptiveKalmanFilter<double> akf(ao);
      for (const auto& m : x1) ASSERT_EQ(akf.update(m), Status::ok);
      const auto cal = akf.calibration();
      ASSERT_TRUE(cal.has_value());
      (M == 3000 ? a3 : a30).push_back(error_R(cal->R, d.truth.R_sensor(0)));
    }
  }
  std::printf("median e_R AKF: M=3000 %.5f, M=30000 %.5f\n", median(a3), median(a30));
  EXPECT_LE(median(c30), median(a30) / 5);  // at most 1/5 of the AKF's on the same data
  EXPECT_LT(median(a30), 2 * median(a3));   // the AKF's floor: changes by less than 2x ...
  EXPECT_GT(median(a30), median(a3) / 2);   // ... in either direction
  std::printf("median e_R consistent: M=3000 %.5f, M=30000 %.5f; LS: M=3000 %.5f, M=30000 %.5f\n",
              median(c3), median(c30), median(l3), median(l30));
  EXPECT_LE(median(c30), median(c3) / 2);   // consistency: at least 2x lower with 10x the data
  EXPECT_LE(median(c30), median(l30) / 5);  // at most 1/5 of the biased baseline
  EXPECT_LT(median(l30), 2 * median(l3));   // the LS floor: changes by less than 2x ...
  EXPECT_GT(median(l30), median(l3) / 2);   // ... in either direction
}

// Per-axis noise (docs/design.md §4.5): a sphere-like sensor, full-sphere motion, the σ of
// the cases of the noise study (fractions of F). The per-axis consistent estimator, its
// ratios from the second differences, against the per-axis bound, against the same
// estimator given the true σ, and against plain LS; its σ̂ within 15% (median).
TEST(ConsistentMonteCarlo, PerAxisNoiseAgainstThePerAxisBound) {
  constexpr int kSeeds = 100;
  const std::vector<Eigen::Vector3d> cases = {{1.0, 1.0, 1.0}, {0.5, 0.5, 1.0}, {0.5, 0.5, 2.0},
                                              {2.0, 0.5, 0.5}, {0.5, 0.5, 1.5}, {1.5, 0.5, 0.5}};
  for (const std::uint64_t M : {std::uint64_t{3000}, std::uint64_t{20000}}) {
    for (const Eigen::Vector3d& percent : cases) {
      const Eigen::Vector3d sigma = percent * (kF / 100.0);
      double e2 = 0, bound2 = 0;
      std::vector<double> e_est, e_given, e_ls, sigma_error[3];
      int failures = 0;
      for (int seed = 1; seed <= kSeeds; ++seed) {
        sim::ScenarioParams p = sphere_like(M, seed);
        p.noise_std_axes = sigma;
        const auto d = sim::generate<double, 1>(p);
        const auto bound = crlb_per_axis(d.truth.C_sensor(0), kF, sigma, directions(d));
        ASSERT_TRUE(bound.has_value());
        const Eigen::Matrix3d R = d.truth.R_sensor(0);
        const Eigen::Vector3d b = d.truth.b_sensor(0);
        const auto samples = d.sensor(0);
        auto run = [&](const ConsistentEstimator<double>::Options& o,
                       ConsistentEstimator<double>::Summary& s) {
          return solve_stream(o, samples, s);
        };
        ConsistentEstimator<double>::Options o;
        o.noise_model = NoiseModel::per_axis;
        ConsistentEstimator<double>::Summary est, given, ls;
        if (run(o, est) != Status::ok) {
          ++failures;
          continue;
        }
        o.noise_variance_axes = sigma.cwiseAbs2();
        ASSERT_EQ(run(o, given), Status::ok);
        ASSERT_EQ(run(ConsistentEstimator<double>::Options::least_squares(kF), ls), Status::ok);
        const double e = calibration_error(est.calibration, R, b).e_R;
        e2 += e * e;
        bound2 += bound->rms_R() * bound->rms_R();
        e_est.push_back(e);
        e_given.push_back(calibration_error(given.calibration, R, b).e_R);
        e_ls.push_back(calibration_error(ls.calibration, R, b).e_R);
        for (int a = 0; a < 3; ++a)
          sigma_error[a].push_back(std::abs(std::sqrt(est.noise_variance_axes(a)) / sigma(a) - 1));
      }
      const double ratio = std::sqrt(e2 / bound2);
      const double m_est = median(e_est), m_given = median(e_given), m_ls = median(e_ls);
      std::printf(
          "M %llu, sigma %.1f%% %.1f%% %.1f%% of F: RMS e_R / per-axis CRLB %.4f; median "
          "e_R %.6f, given the true sigma %.6f (ratio %.4f), LS %.6f; sigma error "
          "(median) %.4f %.4f %.4f\n",
          static_cast<unsigned long long>(M), percent(0), percent(1), percent(2), ratio, m_est,
          m_given, m_est / m_given, m_ls, median(sigma_error[0]), median(sigma_error[1]),
          median(sigma_error[2]));
      EXPECT_EQ(failures, 0);
      EXPECT_LE(ratio, 1.2);
      EXPECT_LE(m_est, 1.15 * m_given);
      EXPECT_LE(m_est, m_ls);
      for (int a = 0; a < 3; ++a) EXPECT_LE(median(sigma_error[a]), 0.15) << "axis " << a;
    }
  }
}

// The unified average of an array whose sensors, each with per-axis noise σ = (0.5, 0.5, 2)%
// of F in its own frame, are mounted at other than 90°: the average's Σ is full in the board
// frame (average_noise_covariance). Three boards of four sensors: mixed mountings, all on
// one 45° bracket (yz correlation 0.88), and four symmetric 45° tilts (whose off-diagonals
// nearly cancel). The full model with Σ estimated is compared with the same estimator given
// the true Σ, the per-axis (diagonal) model, plain LS and the bound for the full Σ.
TEST(ConsistentMonteCarlo, FullNoiseOfAnArrayAgainstTheBound) {
  constexpr int kSeeds = 100;
  const auto rot = [](double x, double y, double z) {
    const double d = M_PI / 180;
    return Eigen::Matrix3d(Eigen::AngleAxisd(z * d, Eigen::Vector3d::UnitZ()) *
                           Eigen::AngleAxisd(y * d, Eigen::Vector3d::UnitY()) *
                           Eigen::AngleAxisd(x * d, Eigen::Vector3d::UnitX()));
  };
  using Mountings = SensorArray<double, 4>::Mountings;
  const std::vector<std::pair<const char*, Mountings>> boards = {
      {"mixed", {Eigen::Matrix3d::Identity(), rot(45, 0, 0), rot(0, 45, 0), rot(30, 0, 60)}},
      {"one 45-degree bracket", {rot(45, 0, 0), rot(45, 0, 0), rot(45, 0, 0), rot(45, 0, 0)}},
      {"symmetric tilts", {rot(45, 0, 0), rot(0, 45, 0), rot(-45, 0, 0), rot(0, -45, 0)}}};
  const Eigen::Vector3d sigma = Eigen::Vector3d(0.5, 0.5, 2.0) * (kF / 100.0);
  for (const std::uint64_t M : {std::uint64_t{3000}, std::uint64_t{20000}}) {
    for (const auto& [name, mounting] : boards) {
      SensorArray<double, 4> array(mounting);
      const Eigen::Matrix3d truth_cov =
          array.average_noise_covariance(sigma.cwiseAbs2().asDiagonal());
      double e2 = 0, g2 = 0, bound2 = 0;
      std::vector<double> e_est, e_given, e_diag, e_ls, cov_error;
      int failures = 0;
      for (int seed = 1; seed <= kSeeds; ++seed) {
        sim::ScenarioParams p = sphere_like(M, seed);
        p.noise_std = 0.0;  // the sensors' own noise is drawn below
        const auto d = sim::generate<double, 1>(p);
        // Sensor i reads the board's ellipsoid turned into its frame, plus its own noise.
        sim::NormalSampler rng(1000 + static_cast<std::uint64_t>(seed));
        std::vector<Eigen::Vector3d> avg;
        for (const auto& r : d.sensor(0)) {
          Eigen::Matrix<double, 3, 4> readings;
          for (int i = 0; i < 4; ++i) {
            Eigen::Vector3d eta;
            for (int a = 0; a < 3; ++a) eta(a) = rng() * sigma(a);
            readings.col(i) = mounting[static_cast<std::size_t>(i)] * r + eta;
          }
          Eigen::Vector3d m;
          ASSERT_EQ(array.average(readings, std::bitset<4>().set(), m), Status::ok);
          avg.push_back(m);
        }
        const auto bound = crlb(d.truth.C_sensor(0), kF, truth_cov, directions(d));
        ASSERT_TRUE(bound.has_value());
        const Eigen::Matrix3d R = d.truth.R_sensor(0);
        const Eigen::Vector3d b = d.truth.b_sensor(0);
        auto run = [&](const ConsistentEstimator<double>::Options& o,
                       ConsistentEstimator<double>::Summary& s) { return solve_stream(o, avg, s); };
        ConsistentEstimator<double>::Options o;
        o.noise_model = NoiseModel::full;
        ConsistentEstimator<double>::Summary est, given, diag, ls;
        if (run(o, est) != Status::ok) {
          ++failures;
          continue;
        }
        o.noise_covariance = truth_cov;
        ASSERT_EQ(run(o, given), Status::ok);
        ConsistentEstimator<double>::Options od;
        od.noise_model = NoiseModel::per_axis;
        ASSERT_EQ(run(od, diag), Status::ok);
        ASSERT_EQ(run(ConsistentEstimator<double>::Options::least_squares(kF), ls), Status::ok);
        const double e = calibration_error(est.calibration, R, b).e_R;
        const double eg = calibration_error(given.calibration, R, b).e_R;
        e2 += e * e;
        g2 += eg * eg;
        bound2 += bound->rms_R() * bound->rms_R();
        e_est.push_back(e);
        e_given.push_back(eg);
        e_diag.push_back(calibration_error(diag.calibration, R, b).e_R);
        e_ls.push_back(calibration_error(ls.calibration, R, b).e_R);
        cov_error.push_back((est.noise_covariance - truth_cov).norm() / truth_cov.norm());
      }
      const double ratio = std::sqrt(e2 / bound2), ratio_given = std::sqrt(g2 / bound2);
      const double m_est = median(e_est), m_given = median(e_given), m_diag = median(e_diag),
                   m_ls = median(e_ls);
      std::printf(
          "M %llu, %s (yz correlation %.2f): RMS e_R / CRLB %.4f (given the true Sigma %.4f); "
          "median e_R %.6f, given %.6f (ratio %.4f), diagonal model %.6f, LS %.6f; Sigma "
          "error (median, Frobenius) %.4f\n",
          static_cast<unsigned long long>(M), name,
          truth_cov(1, 2) / std::sqrt(truth_cov(1, 1) * truth_cov(2, 2)), ratio, ratio_given, m_est,
          m_given, m_est / m_given, m_diag, m_ls, median(cov_error));
      EXPECT_EQ(failures, 0);
      // Estimating Σ costs at most 2% against knowing it; the gap to the bound (the ML's) is
      // the adjusted least squares' own, largest on the bracket.
      EXPECT_LE(ratio, 1.02 * ratio_given) << name;
      EXPECT_LE(ratio, 1.2) << name;
      EXPECT_LE(m_est, 1.15 * m_given) << name;
      EXPECT_LE(m_est, m_ls) << name;
      EXPECT_LE(median(cov_error), 0.15) << name;
      // The diagonal model's bias shows once it outgrows the spread: at M = 20,000 on the
      // correlated boards. Below that the two are alike.
      EXPECT_LE(m_est, 1.02 * m_diag) << name;
      if (M == 20000 && std::string(name) != "symmetric tilts") {
        EXPECT_LT(m_est, 0.9 * m_diag) << name;
      }
    }
  }
}

}  // namespace
}  // namespace magarray
