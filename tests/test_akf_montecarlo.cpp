// Monte Carlo acceptance of the adaptive Kalman filter on the paper's scenario (seeds 1..K; label
// long).
#include <magarray/akf.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <array>
#include <cstdio>
#include <vector>

namespace magarray {
namespace {

using test::Scalars;
using test::Source;

// --- No divergence: 1000 seeds x {sensor #1, array} x M in {300, 3000}, float and double ---
template <class S>
class AkfMonteCarlo : public ::testing::Test {};
TYPED_TEST_SUITE(AkfMonteCarlo, Scalars);

TYPED_TEST(AkfMonteCarlo, NoDivergenceOver1000Seeds) {
  using S = TypeParam;
  constexpr std::uint64_t seeds = 1000;
  for (std::uint64_t M : {300u, 3000u}) {
    std::array<double, 2> max_eR{}, max_eb{};
    std::array<int, 2> failed{};
    for (std::uint64_t seed = 1; seed <= seeds; ++seed) {
      sim::ScenarioParams p;
      p.seed = seed;
      p.samples = M;
      const auto truth = sim::Scenario<double, 32>(p).truth();
      std::array<AdaptiveKalmanFilter<S>, 2> f{
          AdaptiveKalmanFilter<S>(test::akf_options<S>(p.field_norm)),
          AdaptiveKalmanFilter<S>(test::akf_options<S>(p.field_norm))};
      sim::Scenario<S, 32> sc(p);
      sim::Epoch<S, 32> e;
      bool ok = true;
      while (sc.next(e)) {
        ok = ok && f[0].update(Vector3<S>(e.readings.col(0))) == Status::ok;
        ok = ok && f[1].update(*unified_average(e.readings)) == Status::ok;
      }
      for (int i = 0; i < 2; ++i) {
        const auto cal = f[i].calibration();
        if (!ok || !cal) {
          ++failed[i];
          ADD_FAILURE() << "no calibration: seed " << seed << " M " << M << " source " << i;
          continue;
        }
        const Calibration<double> c = cal->template cast<double>();
        const double eR = error_R(c.R, i == 0 ? truth.R_sensor(0) : truth.R_bar);
        const double eb = error_b(c.b, i == 0 ? truth.b_sensor(0) : truth.b_bar, p.field_norm);
        max_eR[i] = std::max(max_eR[i], eR);
        max_eb[i] = std::max(max_eb[i], eb);
        if (!(eR < 0.5 && eb < 0.2)) {
          ++failed[i];
          ADD_FAILURE() << "diverged: seed " << seed << " M " << M << " source " << i << " e_R "
                        << eR << " e_b " << eb;
        }
      }
    }
    std::printf(
        "[%s M=%llu, %llu seeds] sensor #1: max e_R %.4f, max e_b %.4f, failed %d | array: "
        "max e_R %.4f, max e_b %.5f, failed %d\n",
        std::is_same_v<S, float> ? "float" : "double", static_cast<unsigned long long>(M),
        static_cast<unsigned long long>(seeds), max_eR[0], max_eb[0], failed[0], max_eR[1],
        max_eb[1], failed[1]);
    EXPECT_EQ(failed[0] + failed[1], 0);
  }
}

// --- Accuracy, magnitude, float vs double, delta method: 200 seeds, M = 3000 ---------------
struct SeedResult {
  test::Errors sensor_d, array_d, sensor_f, array_f;
  double mag_ratio_array;  ///< std of |m| with the estimate / with the truth, array
  double mag_ratio_sensor;
  double e_b2_array, tr_cov_b_array;  ///< |b̂ − b|², tr Cov(b̂) (raw units²)
  double e_R2_array, tr_cov_R_array;  ///< e_R², tr Cov(vec R̂)
};

class AkfPaperScenario : public ::testing::Test {
 protected:
  static constexpr std::uint64_t seeds = 200;
  static std::vector<SeedResult>& results() {
    static std::vector<SeedResult> r = compute();
    return r;
  }

 private:
  static std::vector<SeedResult> compute() {
    std::vector<SeedResult> out;
    for (std::uint64_t seed = 1; seed <= seeds; ++seed) {
      SeedResult r{};
      for (Source src : {Source::sensor1, Source::array}) {
        const auto rd = test::paper_run<double>(seed, 3000, src);
        const auto rf = test::paper_run<float>(seed, 3000, src);
        AdaptiveKalmanFilter<double> fd(test::akf_options<double>(rd.F));
        AdaptiveKalmanFilter<float> ff(test::akf_options<float>(rf.F));
        EXPECT_EQ(test::feed(fd, rd.samples), Status::ok);
        EXPECT_EQ(test::feed(ff, rf.samples), Status::ok);
        const auto cd = fd.calibration();
        const auto cf = ff.calibration();
        if (!cd || !cf) {
          ADD_FAILURE() << "no calibration, seed " << seed;
          continue;
        }
        const auto truth = Calibration<double>::from_ellipsoid(rd.R, rd.b, rd.F);
        const double ratio = test::magnitude_std(*cd, rd) / test::magnitude_std(*truth, rd);
        if (src == Source::sensor1) {
          r.sensor_d = test::errors(*cd, rd);
          r.sensor_f = test::errors(*cf, rf);
          r.mag_ratio_sensor = ratio;
        } else {
          r.array_d = test::errors(*cd, rd);
          r.array_f = test::errors(*cf, rf);
          r.mag_ratio_array = ratio;
          const auto Cb = fd.bias_covariance();
          const auto CR = fd.R_covariance();
          EXPECT_TRUE(Cb && CR);
          r.e_b2_array = (cd->b - rd.b).squaredNorm();
          r.tr_cov_b_array = Cb ? Cb->trace() : 0.0;
          r.e_R2_array = r.array_d.e_R * r.array_d.e_R;
          r.tr_cov_R_array = CR ? CR->trace() : 0.0;
        }
      }
      out.push_back(r);
    }
    return out;
  }
};

template <class Get>
double median_of(const std::vector<SeedResult>& rs, Get get) {
  std::vector<double> v;
  for (const auto& r : rs) v.push_back(get(r));
  return test::median(v);
}

TEST_F(AkfPaperScenario, AccuracyMedians) {
  const auto& rs = results();
  const double array_eR = median_of(rs, [](const SeedResult& r) { return r.array_d.e_R; });
  const double array_eb = median_of(rs, [](const SeedResult& r) { return r.array_d.e_b; });
  const double sensor_eR = median_of(rs, [](const SeedResult& r) { return r.sensor_d.e_R; });
  const double sensor_eb = median_of(rs, [](const SeedResult& r) { return r.sensor_d.e_b; });
  std::printf(
      "[double M=3000, %llu seeds] median e_R: array %.5f, sensor #1 %.5f; median e_b: array "
      "%.6f, sensor #1 %.5f (paper Table I: 0.354 / 7.8578, 0.0748 / 0.4385)\n",
      static_cast<unsigned long long>(seeds), array_eR, sensor_eR, array_eb, sensor_eb);
  EXPECT_LE(array_eR, 0.004);
  EXPECT_LE(array_eb, 0.001);
  EXPECT_LE(sensor_eR, 0.09);
}

TEST_F(AkfPaperScenario, MagnitudeStdWithinTenPercentOfTruth) {
  const auto& rs = results();
  double lo = 1e9, hi = 0;
  for (const auto& r : rs) {
    lo = std::min(lo, r.mag_ratio_array);
    hi = std::max(hi, r.mag_ratio_array);
    EXPECT_NEAR(r.mag_ratio_array, 1.0, 0.10);
  }
  std::printf(
      "[double M=3000] array magnitude std / true-calibration std: median %.4f, range [%.4f, "
      "%.4f]; sensor #1 median %.4f\n",
      median_of(rs, [](const SeedResult& r) { return r.mag_ratio_array; }), lo, hi,
      median_of(rs, [](const SeedResult& r) { return r.mag_ratio_sensor; }));
}

TEST_F(AkfPaperScenario, FloatMatchesDouble) {
  const auto& rs = results();
  const double d_array =
      median_of(rs, [](const SeedResult& r) { return std::abs(r.array_f.e_R - r.array_d.e_R); });
  const double d_sensor =
      median_of(rs, [](const SeedResult& r) { return std::abs(r.sensor_f.e_R - r.sensor_d.e_R); });
  std::printf("[M=3000] median |e_R(float) - e_R(double)|: array %.2e, sensor #1 %.2e\n", d_array,
              d_sensor);
  EXPECT_LE(d_array, 1e-3);
  EXPECT_LE(d_sensor, 1e-3);
}

// The delta-method covariance describes the array's scatter. Measured ≈ 1.8: the rest is the
// σ²-bias of the algebraic fit (docs/design.md §4.2), which no covariance of x̂ contains.
TEST_F(AkfPaperScenario, DeltaMethodCovarianceMatchesScatter) {
  const auto& rs = results();
  double eb2 = 0, cb = 0, eR2 = 0, cR = 0;
  for (const auto& r : rs) {
    eb2 += r.e_b2_array;
    cb += r.tr_cov_b_array;
    eR2 += r.e_R2_array;
    cR += r.tr_cov_R_array;
  }
  std::printf(
      "[array, M=3000] mean |b̂-b|² / mean tr Cov(b̂) = %.3f; mean e_R² / mean tr Cov(vec R̂) = %.3f\n",
      eb2 / cb, eR2 / cR);
  EXPECT_GT(eb2 / cb, 0.5);
  EXPECT_LT(eb2 / cb, 3.0);
  EXPECT_GT(eR2 / cR, 0.5);
  EXPECT_LT(eR2 / cR, 3.0);
}

// --- Why the numerics: a literal transcription of eqs. (20-24) on the same seeds ---------------
/// Eqs. (20-24) as printed, in raw or preconditioned coordinates, conventional P update (24).
template <class S>
struct LiteralAkf {
  Vector9<S> x = Vector9<S>::Zero();
  Matrix9<S> P;
  S lambda = S(0);
  std::uint64_t k = 0;
  bool precondition;
  S F;
  Vector3<S> c = Vector3<S>::Zero();
  S s = S(1);
  bool nonpositive_innovation_variance = false;

  LiteralAkf(bool pre, S field_norm)
      : P(Matrix9<S>::Identity() * S(1e4)), precondition(pre), F(field_norm) {}
  void update(const Vector3<S>& raw) {
    if (k == 0 && precondition) {
      c = raw;
      s = F;
      x << 1, 1, 0, 0, 0, 0, 0, 0, -1;
    }
    ++k;
    const Vector3<S> m = (raw - c) / s;
    const RowVector9<S> h = regressor(m);
    const S e = target(m) - h.dot(x.transpose());    // (20)
    lambda += (e * e - lambda) / static_cast<S>(k);  // (21)
    const S innov = (h * P * h.transpose())(0, 0) + lambda;
    if (!(innov > S(0))) nonpositive_innovation_variance = true;
    const Vector9<S> K = P * h.transpose() / innov;  // (22)
    x += K * e;                                      // (23)
    P = P - K * innov * K.transpose();               // (24)
  }
  bool psd() const {
    Eigen::SelfAdjointEigenSolver<Matrix9<S>> es(S(0.5) * (P + P.transpose()));
    return es.eigenvalues()(0) >= S(0);
  }
  std::optional<Calibration<S>> calibration() const {
    Ellipsoid<S> el;
    if (ellipsoid_from_parameters(x, F / s, el) != Status::ok) return std::nullopt;
    return Calibration<S>::from_ellipsoid(el.R, Vector3<S>(c + s * el.b), F);
  }
};

TEST(AkfNumerics, LiteralTranscriptionFailsWhereTheFilterDoesNot) {
  constexpr std::uint64_t seeds = 100;
  int raw_failures = 0, float_not_psd = 0, ours_failures = 0, ours_not_pd = 0;
  for (std::uint64_t seed = 1; seed <= seeds; ++seed) {
    const auto rd = test::paper_run<double>(seed, 3000, Source::sensor1);
    const auto rf = test::paper_run<float>(seed, 3000, Source::sensor1);
    LiteralAkf<double> raw(false, rd.F);  // x̂₀ = 0, P₀ = 1e4 I, raw coordinates
    LiteralAkf<float> pre(true,
                          static_cast<float>(rf.F));  // preconditioned, but P by eq. (24), in float
    AdaptiveKalmanFilter<float> ours(test::akf_options<float>(rf.F));
    for (std::size_t k = 0; k < rd.samples.size(); ++k) {
      raw.update(rd.samples[k]);
      pre.update(rf.samples[k]);
      ASSERT_EQ(ours.update(rf.samples[k]), Status::ok);
    }
    const auto c_raw = raw.calibration();
    if (!c_raw || test::errors(*c_raw, rd).e_R > 10) ++raw_failures;
    if (!pre.psd() || pre.nonpositive_innovation_variance) ++float_not_psd;
    const auto c = ours.calibration();
    if (!c || test::errors(*c, rf).e_R > 0.5) ++ours_failures;
    if (Eigen::LLT<Matrix9<float>>(ours.normalized_P()).info() != Eigen::Success) ++ours_not_pd;
  }
  std::printf(
      "[sensor #1, M=3000, %llu seeds] literal eqs. (20-24), raw coordinates (double): %d "
      "runs invalid or e_R > 10; preconditioned with eq. (24) in float: P indefinite in %d; "
      "this filter (float): %d failures, P not positive definite in %d\n",
      static_cast<unsigned long long>(seeds), raw_failures, float_not_psd, ours_failures,
      ours_not_pd);
  EXPECT_GE(raw_failures, 1);  // the claim the numerics answer to
  EXPECT_GE(float_not_psd, 1);
  EXPECT_EQ(ours_failures, 0);
  EXPECT_EQ(ours_not_pd, 0);
}

}  // namespace
}  // namespace magarray
