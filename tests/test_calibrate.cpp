// Tests of the batch entry point calibrate(): equal to a hand-written loop over each estimator,
// the same from an iterator range and a pull source, refusals with their reason, invalid
// options, the quality pass and no heap use.
#include "heap_counter.hpp"  // first: it routes Eigen's allocation check

#include <magarray/calibrate.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dataset.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <cmath>
#include <cstddef>
#include <iterator>
#include <limits>
#include <vector>

namespace magarray {
namespace {

using test::Scalars;
using test::Tol;

template <class S>
class CalibrateTest : public ::testing::Test {};
TYPED_TEST_SUITE(CalibrateTest, Scalars);

template <class S>
using Samples = std::vector<Vector3<S>>;

constexpr Method kMethods[] = {Method::least_squares, Method::akf, Method::consistent};

template <class S>
Samples<S> paper_sensor1(std::uint64_t M, std::uint64_t seed = 1) {
  return test::paper_run<S>(seed, M, test::Source::sensor1).samples;
}

template <class S>
Samples<S> sphere(std::uint64_t M, std::uint64_t seed) {
  Samples<S> out;
  for (const auto& m : sim::generate<double, 1>(sim::full_sphere_params(M, seed)).sensor(0))
    out.push_back(m.template cast<S>());
  return out;
}

template <class S>
CalibrateOptions<S> options(Method method, S F) {
  CalibrateOptions<S> o;
  o.method = method;
  o.field_norm = F;
  return o;
}

template <class S>
void expect_same_calibration(const Calibration<S>& a, const Calibration<S>& b) {
  EXPECT_EQ(a.R, b.R);
  EXPECT_EQ(a.b, b.b);
  EXPECT_EQ(a.Cinv, b.Cinv);
  EXPECT_EQ(a.field_norm, b.field_norm);
}

/// The estimator run by hand with the documented options of each method: the CLI's
/// defaults (20 samples at least; the AKF in the frame of the samples' two-pass mean and RMS
/// spread); F unknown: the RMS spread as F, then det C̄⁻¹ = 1.
template <class S>
struct HandLoop {
  Status status = Status::invalid_argument;
  Calibration<S> cal{};
  Matrix9<S> covariance_R = Matrix9<S>::Zero();
  std::uint64_t count = 0;
};

template <class S>
HandLoop<S> hand_loop(Method method, S F_given, const Samples<S>& samples) {
  Vector3<S> mean = Vector3<S>::Zero();
  for (const auto& m : samples) mean += m;
  mean /= static_cast<S>(samples.size());
  S s2 = S(0);
  for (const auto& m : samples) s2 += (m - mean).squaredNorm();
  const S spread = std::sqrt(s2 / static_cast<S>(samples.size()));
  const S F = F_given > S(0) ? F_given : spread;
  HandLoop<S> out;
  const auto run = [&](auto& est, auto& summary) {
    for (const auto& m : samples) (void)est.add(m);
    out.status = est.solve(summary);
    out.cal = summary.calibration;
    out.covariance_R = summary.covariance_R;
    out.count = summary.count;
  };
  if (method == Method::akf) {
    typename AdaptiveKalmanFilter<S>::Options o;
    o.field_norm = F;
    o.min_samples = 20;
    o.centre = mean;
    o.scale = spread;
    AdaptiveKalmanFilter<S> akf(o);
    typename AdaptiveKalmanFilter<S>::Summary s;
    run(akf, s);
  } else {
    typename ConsistentEstimator<S>::Options o;
    if (method == Method::least_squares) o = ConsistentEstimator<S>::Options::least_squares(F);
    o.field_norm = F;
    o.min_samples = 20;
    ConsistentEstimator<S> est(o);
    typename ConsistentEstimator<S>::Summary s;
    run(est, s);
  }
  if (out.status == Status::ok && !(F_given > S(0))) {
    out.cal = out.cal.with_unit_determinant();
    const S k = out.cal.field_norm / F;
    out.covariance_R *= k * k * k * k;
  }
  return out;
}

TYPED_TEST(CalibrateTest, EqualsAHandWrittenLoopOverEachEstimator) {
  using S = TypeParam;
  const S F = S(491.682);
  const auto samples = paper_sensor1<S>(3000);
  for (const Method method : kMethods)
    for (const S given : {F, S(0)}) {
      SCOPED_TRACE(std::string(to_string(method)) + (given > S(0) ? ", F given" : ", F unknown"));
      CalibrateSummary<S> s;
      ASSERT_EQ(calibrate(options(method, given), samples.begin(), samples.end(), &s), Status::ok);
      const HandLoop<S> h = hand_loop(method, given, samples);
      ASSERT_EQ(h.status, Status::ok);
      expect_same_calibration(s.calibration, h.cal);
      EXPECT_EQ(s.covariance_R, h.covariance_R);
      EXPECT_EQ(s.count, h.count);
      EXPECT_EQ(s.samples, samples.size());
      EXPECT_EQ(s.status, Status::ok);
      EXPECT_EQ(s.method, method);
      if (given > S(0)) {
        EXPECT_EQ(s.fit_field_norm, F);
        EXPECT_EQ(s.calibration.field_norm, F);
      } else {
        EXPECT_NEAR(static_cast<double>(s.calibration.Cinv.determinant()), 1.0, 10 * Tol<S>::rel);
      }
      // σ² is the consistent estimator's alone.
      EXPECT_EQ(s.noise_variance.has_value(), method == Method::consistent);
      if (method == Method::consistent) {
        EXPECT_NEAR(std::sqrt(static_cast<double>(*s.noise_variance)), 1.0, 0.1);
      }
      // The quality pass ran, over every sample.
      ASSERT_TRUE(s.assessed);
      EXPECT_EQ(s.quality.count, samples.size());
    }
}

TYPED_TEST(CalibrateTest, TheAkfInItsOwnFrameEqualsTheLibraryDefaultLoop) {
  // With akf_frame_from_data off and F given, one pass feeds the filter with its own options.
  using S = TypeParam;
  const S F = S(491.682);
  const auto samples = paper_sensor1<S>(300);
  CalibrateOptions<S> o = options(Method::akf, F);
  o.akf_frame_from_data = false;
  o.akf.lambda_recursion = LambdaRecursion::paper_eq21;
  EXPECT_EQ(o.passes(), 2);
  CalibrateSummary<S> s;
  ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
  typename AdaptiveKalmanFilter<S>::Options a;
  a.field_norm = F;
  a.lambda_recursion = LambdaRecursion::paper_eq21;
  AdaptiveKalmanFilter<S> akf(a);
  ASSERT_EQ(test::feed(akf, samples), Status::ok);
  const auto cal = akf.calibration();
  ASSERT_TRUE(cal);
  expect_same_calibration(s.calibration, *cal);
  EXPECT_EQ(s.lambda, akf.lambda());
}

TYPED_TEST(CalibrateTest, IteratorRangeAndPullSourceGiveIdenticalResults) {
  using S = TypeParam;
  const auto samples = sphere<S>(2000, 4);
  for (const Method method : kMethods)
    for (const S given : {S(491.682), S(0)}) {
      SCOPED_TRACE(to_string(method));
      const CalibrateOptions<S> o = options(method, given);
      CalibrateSummary<S> a, b;
      ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &a), Status::ok);
      std::size_t k = 0;
      int rewinds = 0;
      auto source = rewindable_source(
          [&](Vector3<S>& m) {
            if (k == samples.size()) return false;
            m = samples[k++];
            return true;
          },
          [&] {
            k = 0;
            ++rewinds;
          });
      ASSERT_EQ(calibrate(o, source, &b), Status::ok);
      EXPECT_EQ(rewinds, o.passes() - 1);  // between passes, never after the last
      expect_same_calibration(a.calibration, b.calibration);
      EXPECT_EQ(a.covariance_b, b.covariance_b);
      EXPECT_EQ(a.covariance_R, b.covariance_R);
      EXPECT_EQ(a.excitation.spread, b.excitation.spread);
      EXPECT_EQ(a.count, b.count);
      EXPECT_EQ(a.quality.magnitude_rel_std, b.quality.magnitude_rel_std);
      EXPECT_EQ(a.quality.fit_condition, b.quality.fit_condition);
      EXPECT_EQ(a.quality.residual_sigma, b.quality.residual_sigma);
      EXPECT_EQ(a.quality.coverage.visited_bins(), b.quality.coverage.visited_bins());
    }
}

/// A single-pass input iterator over a vector (as from a stream).
template <class S>
class OnePass {
 public:
  using iterator_category = std::input_iterator_tag;
  using value_type = Vector3<S>;
  using difference_type = std::ptrdiff_t;
  using pointer = const Vector3<S>*;
  using reference = const Vector3<S>&;
  OnePass(const Samples<S>& v, std::size_t k) : v_(&v), k_(k) {}
  reference operator*() const { return (*v_)[k_]; }
  OnePass& operator++() {
    ++k_;
    return *this;
  }
  bool operator==(const OnePass& o) const { return k_ == o.k_; }
  bool operator!=(const OnePass& o) const { return k_ != o.k_; }

 private:
  const Samples<S>* v_;
  std::size_t k_;
};

TYPED_TEST(CalibrateTest, OnePassSourcesServeWhenOnePassSuffices) {
  using S = TypeParam;
  const auto samples = sphere<S>(1000, 2);
  CalibrateOptions<S> o = options(Method::consistent, S(491.682));
  o.assess = false;
  ASSERT_EQ(o.passes(), 1);
  CalibrateSummary<S> ref, a, b;
  ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &ref), Status::ok);
  EXPECT_FALSE(ref.assessed);
  ASSERT_EQ(calibrate(o, OnePass<S>(samples, 0), OnePass<S>(samples, samples.size()), &a),
            Status::ok);
  std::size_t k = 0;
  const auto next = [&](Vector3<S>& m) {
    if (k == samples.size()) return false;
    m = samples[k++];
    return true;
  };
  ASSERT_EQ(calibrate(o, next, &b), Status::ok);
  expect_same_calibration(a.calibration, ref.calibration);
  expect_same_calibration(b.calibration, ref.calibration);
  // More passes than the source can give: refused, not read half.
  o.assess = true;
  CalibrateSummary<S> c;
  k = 0;
  EXPECT_EQ(calibrate(o, next, &c), Status::invalid_argument);
  EXPECT_EQ(c.status, Status::invalid_argument);
  EXPECT_EQ(k, 0u);
  EXPECT_EQ(calibrate(o, OnePass<S>(samples, 0), OnePass<S>(samples, samples.size()), &c),
            Status::invalid_argument);
}

TYPED_TEST(CalibrateTest, RefusedSamplesAreCountedByReasonAndLeftOutOfEveryPass) {
  using S = TypeParam;
  const S F = S(491.682);
  auto samples = sphere<S>(2000, 7);
  CalibrateOptions<S> o = options(Method::consistent, F);
  CalibrateSummary<S> clean;
  ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &clean), Status::ok);
  o.sensor_range = S(1e4);
  const S nan = std::numeric_limits<S>::quiet_NaN();
  samples.insert(samples.begin() + 10, Vector3<S>(nan, S(0), S(0)));
  samples.insert(samples.begin() + 500, Vector3<S>(S(0), S(2e4), S(0)));  // saturated
  samples.push_back(Vector3<S>(S(0), S(0), std::numeric_limits<S>::infinity()));
  for (const S given : {F, S(0)}) {
    o.field_norm = given;
    CalibrateSummary<S> s;
    ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
    EXPECT_EQ(s.samples, 2003u);
    EXPECT_EQ(s.count, 2000u);
    EXPECT_EQ(s.rejections.non_finite, 2u);
    EXPECT_EQ(s.rejections.out_of_range, 1u);
    EXPECT_EQ(s.quality.count, 2000u);
    if (given > S(0)) expect_same_calibration(s.calibration, clean.calibration);
  }
}

TYPED_TEST(CalibrateTest, TooFewSamplesAndWeakMotionAreRefusedWithTheirReason) {
  using S = TypeParam;
  const S F = S(491.682);
  for (const Method method : kMethods) {
    SCOPED_TRACE(to_string(method));
    const auto all = paper_sensor1<S>(300);
    const Samples<S> few(all.begin(), all.begin() + 19);  // the default needs 20
    CalibrateSummary<S> s;
    EXPECT_EQ(calibrate(options(method, F), few.begin(), few.end(), &s), Status::too_few_samples);
    EXPECT_EQ(s.status, Status::too_few_samples);
    EXPECT_EQ(s.count, 19u);
    EXPECT_FALSE(s.assessed);

    // Yaw only (the board never tilts): the samples lie on a circle.
    sim::ScenarioParams p;
    p.tilt_amplitude_deg = 0;
    Samples<S> flat;
    for (const auto& m : sim::generate<double, 1>(p).sensor(0))
      flat.push_back(m.template cast<S>());
    for (const S given : {F, S(0)}) {
      EXPECT_EQ(calibrate(options(method, given), flat.begin(), flat.end(), &s),
                Status::weak_excitation);
      EXPECT_LT(s.excitation.least_spread(), S(0.05));
      EXPECT_EQ(s.count, flat.size());
      EXPECT_FALSE(s.assessed);
    }
  }
}

TEST(Calibrate, TheLimitsOnTheSecondPassSayWhichRefused) {
  // ±5° of tilt of the 32-sensor array: with the excitation threshold off, the fit exists
  // but is ill-conditioned.
  sim::ScenarioParams p;
  p.tilt_amplitude_deg = 5;
  const auto avg = sim::generate<double, 32>(p).average();
  CalibrateOptions<double> o = options(Method::least_squares, 491.682);
  CalibrateSummary<double> s;
  EXPECT_EQ(calibrate(o, avg.begin(), avg.end(), &s), Status::weak_excitation);
  EXPECT_FALSE(s.assessed);  // the estimator's own threshold refused it first
  o.excitation.min_least_spread = 0;
  EXPECT_EQ(calibrate(o, avg.begin(), avg.end(), &s), Status::weak_excitation);
  ASSERT_TRUE(s.assessed);
  EXPECT_GT(s.quality.fit_condition, o.max_fit_condition);
  EXPECT_LE(s.quality.magnitude_rel_std, o.max_magnitude_spread);
  o.max_fit_condition = 0;  // off
  EXPECT_EQ(calibrate(o, avg.begin(), avg.end(), &s), Status::ok);
}

TYPED_TEST(CalibrateTest, SamplesOnNoEllipsoidAreRefusedOnTheirMagnitudeSpread) {
  // Every direction, at radii spread evenly over F/2..3F/2 (as far from one ellipsoid as a
  // ball of noise about a board at rest): the fit exists and is well conditioned, but its
  // calibrated magnitude spreads by more than a quarter.
  using S = TypeParam;
  const S F = S(491.682);
  sim::NormalSampler rng(5);
  Samples<S> shell;
  for (int k = 0; k < 2000; ++k) {
    const Eigen::Vector3d u = test::random_unit(rng);
    shell.push_back(
        (Eigen::Vector3d(100, -200, 50) + (0.5 + rng.uniform()) * 491.682 * u).cast<S>());
  }
  CalibrateOptions<S> o = options(Method::least_squares, F);
  CalibrateSummary<S> s;
  EXPECT_EQ(calibrate(o, shell.begin(), shell.end(), &s), Status::weak_excitation);
  ASSERT_TRUE(s.assessed);
  EXPECT_GT(s.quality.magnitude_rel_std, o.max_magnitude_spread);
  EXPECT_LE(s.quality.fit_condition, o.max_fit_condition);
  EXPECT_GT(s.excitation.least_spread(), S(0.3));
  o.max_magnitude_spread = 0;  // off
  EXPECT_EQ(calibrate(o, shell.begin(), shell.end(), &s), Status::ok);
}

TYPED_TEST(CalibrateTest, InvalidOptionsAreRefused) {
  using S = TypeParam;
  const auto samples = sphere<S>(200, 1);
  const S nan = std::numeric_limits<S>::quiet_NaN();
  const auto refused = [&](const CalibrateOptions<S>& o) {
    CalibrateSummary<S> s;
    s.count = 99;
    const Status st = calibrate(o, samples.begin(), samples.end(), &s);
    EXPECT_EQ(s.status, st);
    EXPECT_EQ(s.count, 0u);  // nothing read
    return st;
  };
  CalibrateOptions<S> o;
  EXPECT_EQ(o.validate(), Status::ok);
  o.field_norm = S(-1);
  EXPECT_EQ(refused(o), Status::invalid_field_norm);
  o.field_norm = nan;
  EXPECT_EQ(refused(o), Status::invalid_field_norm);
  o = {};
  o.noise_variance = S(-1);
  EXPECT_EQ(refused(o), Status::invalid_argument);
  o = {};
  o.sensor_range = nan;
  EXPECT_EQ(refused(o), Status::invalid_argument);
  o = {};
  o.min_samples = 0;
  EXPECT_EQ(refused(o), Status::invalid_argument);
  o = {};
  o.excitation.min_least_spread = S(-0.1);
  EXPECT_EQ(refused(o), Status::invalid_argument);
  o = {};
  o.max_fit_condition = S(-1);
  EXPECT_EQ(refused(o), Status::invalid_argument);
  o = {};
  o.max_magnitude_spread = std::numeric_limits<S>::infinity();
  EXPECT_EQ(refused(o), Status::invalid_argument);
  o = {};
  o.method = static_cast<Method>(7);
  EXPECT_EQ(refused(o), Status::invalid_argument);
  // The AKF's own options are checked too, and only for the AKF.
  o = {};
  o.akf.initial_variance = S(0);
  EXPECT_EQ(o.validate(), Status::ok);
  o.method = Method::akf;
  EXPECT_EQ(refused(o), Status::invalid_argument);
  // A summary is required.
  EXPECT_EQ(calibrate(CalibrateOptions<S>{}, samples.begin(), samples.end(), nullptr),
            Status::invalid_argument);
}

TYPED_TEST(CalibrateTest, QualityFiguresOfTheSecondPass) {
  using S = TypeParam;
  const S F = S(491.682);
  const auto samples = sphere<S>(3000, 3);
  CalibrateSummary<S> s;
  ASSERT_EQ(calibrate(options(Method::consistent, F), samples.begin(), samples.end(), &s),
            Status::ok);
  const CalibrationQuality<S> q =
      calibration_quality(s.calibration, samples.begin(), samples.end());
  EXPECT_EQ(q.magnitude_rel_std, s.quality.magnitude_rel_std);
  EXPECT_EQ(q.fit_condition, s.quality.fit_condition);
  // By hand: the |m| spread and the coverage.
  RunningStats<double> mag;
  DirectionCoverage cov;
  for (const auto& m : samples) {
    const Vector3<S> c = s.calibration.apply(m);
    mag.add(static_cast<double>(c.norm()));
    cov.add(c);
  }
  EXPECT_NEAR(static_cast<double>(q.magnitude_rel_std), mag.std() / mag.mean(),
              10 * Tol<S>::loose * mag.std() / mag.mean());
  EXPECT_NEAR(static_cast<double>(q.magnitude_mean), static_cast<double>(F),
              0.01 * static_cast<double>(F));
  EXPECT_EQ(q.coverage.visited_bins(), cov.visited_bins());
  EXPECT_GT(q.coverage.share(), 0.75);
  // A uniformly covered sphere: condition about 37; σ = 1 mG from the magnitude spread.
  EXPECT_GT(q.fit_condition, S(30));
  EXPECT_LT(q.fit_condition, S(50));
  EXPECT_NEAR(static_cast<double>(q.residual_sigma), 1.0, 0.1);
  // Without samples there is no condition.
  const Samples<S> none;
  EXPECT_TRUE(
      std::isinf(calibration_quality(s.calibration, none.begin(), none.end()).fit_condition));

  // The statistics of the first passes.
  const SampleStatistics<S> st = sample_statistics(samples.begin(), samples.end());
  EXPECT_EQ(st.count, samples.size());
  EXPECT_NEAR(static_cast<double>(st.spread * st.spread),
              static_cast<double>(st.covariance.trace()),
              Tol<S>::loose * static_cast<double>(st.spread * st.spread));
  EXPECT_GT(st.excitation(F).least_spread(), S(0.3));
}

TYPED_TEST(CalibrateTest, NoHeapInAnyPass) {
  using S = TypeParam;
  const auto samples = paper_sensor1<S>(1000);
  for (const Method method : kMethods) {
    CalibrateSummary<S> s;
    const CalibrateOptions<S> o = options(method, S(0));  // every pass
    Status st;
    {
      heap_test::NoHeapWindow w;
      st = calibrate(o, samples.begin(), samples.end(), &s);
      w.stop();
      EXPECT_EQ(w.allocations(), 0) << to_string(method);
      EXPECT_EQ(w.eigen_mallocs(), 0) << to_string(method) << ": " << heap_test::last_eigen_assert;
    }
    EXPECT_EQ(st, Status::ok) << to_string(method);
  }
}

}  // namespace
}  // namespace magarray
