// Tests of the batch entry point calibrate(): equal to a hand-written loop over each estimator,
// the same from an iterator range and a pull source, refusals with their reason, invalid
// options, the quality pass, no heap use; and the real-world input it must survive: glitch
// rows (the robust pass), readings pinned at a converter limit, motion in any sample order.
#include "heap_counter.hpp"  // first: it routes Eigen's allocation check

#include <magarray/calibrate.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dataset.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <iterator>
#include <limits>
#include <string>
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
    if ((out.status = out.cal.with_unit_determinant(out.cal)) != Status::ok) return out;
    // R' = k² R, so Cov(vec R') = k⁴ Cov(vec R), computed as the library does it: (k²)².
    // The same rounding, so that the two agree exactly in float as in double.
    const S k2 = (out.cal.field_norm / F) * (out.cal.field_norm / F);
    out.covariance_R *= k2 * k2;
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

TYPED_TEST(CalibrateTest, NoiseModelsReachTheEstimatorAndTheSummary) {
  // The batch call with each noise model equals the estimator fed by hand (the robust pass
  // keeps every clean sample), and reports the Σ the estimator used.
  using S = TypeParam;
  const S F = S(491.682);
  sim::ScenarioParams p = sim::full_sphere_params(3000, 3);
  p.noise_std_axes = Eigen::Vector3d(2.5, 2.5, 10.0);
  const Eigen::Matrix3d Q =
      Eigen::AngleAxisd(M_PI / 4, Eigen::Vector3d::UnitX()).toRotationMatrix();
  Samples<S> samples;  // seen through Rx(45°): Σ has a yz correlation
  for (const auto& m : sim::generate<double, 1>(p).sensor(0))
    samples.push_back((Q * m).template cast<S>());
  for (const NoiseModel model : {NoiseModel::isotropic, NoiseModel::per_axis, NoiseModel::full}) {
    SCOPED_TRACE(static_cast<int>(model));
    CalibrateOptions<S> o = options(Method::consistent, F);
    o.noise_model = model;
    o.robust = false;  // its screen is isotropic: it could drop a sample of the 2% axis's tail
    CalibrateSummary<S> s;
    ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
    ConsistentEstimator<S> e(o.consistent_options(F));
    for (const auto& m : samples) ASSERT_EQ(e.add(m), Status::ok);
    typename ConsistentEstimator<S>::Summary h;
    ASSERT_EQ(e.solve(h), Status::ok);
    expect_same_calibration(s.calibration, h.calibration);
    ASSERT_TRUE(s.noise_covariance && s.noise_variance_axes);
    EXPECT_EQ(*s.noise_covariance, h.noise_covariance);
    EXPECT_EQ(*s.noise_variance_axes, h.noise_variance_axes);
    const bool off_diagonal = (*s.noise_covariance)(1, 2) != S(0);
    EXPECT_EQ(off_diagonal, model == NoiseModel::full);
  }
  // A Σ is the consistent estimator's alone.
  CalibrateOptions<S> ls = options(Method::least_squares, F);
  ls.noise_covariance = Matrix3<S>::Identity();
  EXPECT_EQ(ls.validate(), Status::invalid_argument);
  CalibrateOptions<S> full = options(Method::consistent, F);
  full.noise_model = NoiseModel::full;
  full.noise_covariance = Matrix3<S>::Identity();
  EXPECT_EQ(full.validate(), Status::ok);
  full.noise_covariance->operator()(0, 0) = S(-1);
  EXPECT_EQ(full.validate(), Status::invalid_argument);
}

TYPED_TEST(CalibrateTest, TheAkfInItsOwnFrameEqualsTheLibraryDefaultLoop) {
  // With akf_frame_from_data off and F given, one pass feeds the filter with its own options.
  using S = TypeParam;
  const S F = S(491.682);
  const auto samples = paper_sensor1<S>(300);
  CalibrateOptions<S> o = options(Method::akf, F);
  o.akf_frame_from_data = false;
  o.akf.lambda_recursion = LambdaRecursion::paper_eq21;
  EXPECT_EQ(o.passes(), 3);  // the pinned scan, the fit, the assessment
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
  o.robust = false;
  o.detect_pinned = false;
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
  // The robust cut: finite, and no closer than 3 σ̂ (it would trim the noise itself).
  o = {};
  o.robust_threshold = S(2.9);
  EXPECT_EQ(refused(o), Status::invalid_argument);
  o.robust_threshold = nan;
  EXPECT_EQ(refused(o), Status::invalid_argument);
  o.robust_threshold = std::numeric_limits<S>::infinity();
  EXPECT_EQ(refused(o), Status::invalid_argument);
  o.robust_threshold = S(3);
  EXPECT_EQ(o.validate(), Status::ok);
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

TYPED_TEST(CalibrateTest, TheMagnitudeRmsErrorIsTheRmsOfTheResidualAboutF) {
  using S = TypeParam;
  const S F = S(491.682);
  const auto samples = sphere<S>(3000, 4);
  CalibrateSummary<S> s;
  ASSERT_EQ(calibrate(options(Method::consistent, F), samples.begin(), samples.end(), &s),
            Status::ok);
  // By hand, in double: √((1/n) Σ (|m| − F)²), for the fit's F and for an F 2% off, where the
  // offset of the magnitude adds to its spread (the figure is about F, not about mean |m|).
  for (const S k : {S(1), S(1.02)}) {
    Calibration<S> cal = s.calibration;
    cal.field_norm *= k;
    double sum = 0;
    for (const auto& m : samples) {
      const double r =
          static_cast<double>(cal.apply(m).norm()) - static_cast<double>(cal.field_norm);
      sum += r * r;
    }
    const double rms = std::sqrt(sum / static_cast<double>(samples.size()));
    const CalibrationQuality<S> q = calibration_quality(cal, samples.begin(), samples.end());
    EXPECT_NEAR(static_cast<double>(q.magnitude_rms_error), rms, 10 * Tol<S>::loose * rms) << k;
    if (k == S(1)) {
      EXPECT_EQ(q.magnitude_rms_error, s.quality.magnitude_rms_error);
      // The fit's F is the magnitude's mean within the noise: the figure is its spread.
      EXPECT_LT(q.magnitude_rms_error, S(1.01) * q.magnitude_rel_std * q.magnitude_mean);
    } else {
      EXPECT_GT(q.magnitude_rms_error, S(0.019) * F);  // the 2% offset
    }
  }
  const Samples<S> none;
  EXPECT_EQ(calibration_quality(s.calibration, none.begin(), none.end()).magnitude_rms_error, S(0));
}

TYPED_TEST(CalibrateTest, NoHeapInAnyPass) {
  using S = TypeParam;
  auto samples = paper_sensor1<S>(1000);
  samples[500] = S(10) * samples[500];  // the robust cut applies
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
    if (method != Method::akf) {
      EXPECT_EQ(s.robust_outliers, 1u) << to_string(method);
    }
  }
}

// --- Real-world input: glitch rows, converter limits, sample order -------------------------

enum class Motion { paper, sphere };
constexpr Motion kMotions[] = {Motion::paper, Motion::sphere};
constexpr Method kFits[] = {Method::least_squares, Method::consistent};  // the robust pass's

const char* to_string(Motion m) { return m == Motion::paper ? "paper's motion" : "full sphere"; }

/// 3000 samples of sensor #1 (σ = 1 mG, F = 491.682 mG) moving as the paper's scenario or over
/// the full sphere.
template <class S>
Samples<S> clean_log(Motion motion, std::uint64_t seed = 1) {
  return motion == Motion::paper ? paper_sensor1<S>(3000, seed) : sphere<S>(3000, seed);
}

/// What a glitch row reads: int16 saturation on every axis, or ten times the reading.
enum class Glitch { int16_saturation, ten_times };
constexpr Glitch kGlitches[] = {Glitch::int16_saturation, Glitch::ten_times};
const char* to_string(Glitch g) {
  return g == Glitch::int16_saturation ? "-32768 on every axis" : "10 times the reading";
}
template <class S>
Vector3<S> glitch(Glitch g, const Vector3<S>& m) {
  return g == Glitch::int16_saturation ? Vector3<S>::Constant(S(-32768)) : Vector3<S>(S(10) * m);
}

std::string trace(Motion motion, Method method, double F) {
  return std::string(to_string(motion)) + ", " + to_string(method) +
         (F > 0 ? ", F given" : ", F unknown");
}

/// Every entry of b and R within one standard error of the clean run's (its Cov(b̂), Cov(vec R̂)).
template <class S>
void expect_within_standard_error(const CalibrateSummary<S>& got,
                                  const CalibrateSummary<S>& clean) {
  for (int i = 0; i < 3; ++i)
    EXPECT_LE(std::abs(static_cast<double>(got.calibration.b(i) - clean.calibration.b(i))),
              std::sqrt(static_cast<double>(clean.covariance_b(i, i))))
        << "b(" << i << ")";
  for (int k = 0; k < 9; ++k)  // vec R, column-major
    EXPECT_LE(std::abs(static_cast<double>(got.calibration.R(k % 3, k / 3) -
                                           clean.calibration.R(k % 3, k / 3))),
              std::sqrt(static_cast<double>(clean.covariance_R(k, k))))
        << "vec R (" << k << ")";
}

/// Bit for bit for the batch fits; the AKF runs in the frame of the samples' mean and
/// spread, which the pinned samples' presence changes by rounding.
template <class S>
void expect_same_or_rounding(Method method, const Calibration<S>& a, const Calibration<S>& b) {
  if (method != Method::akf) return expect_same_calibration(a, b);
  EXPECT_LT(test::rel_err(a.R, b.R), Tol<S>::loose);
  EXPECT_LT(test::rel_err(a.b, b.b), Tol<S>::loose);
}

/// The samples without those at the given positions (ascending).
template <class S>
Samples<S> without(const Samples<S>& all, const std::vector<std::size_t>& rows) {
  Samples<S> out;
  std::size_t r = 0;
  for (std::size_t k = 0; k < all.size(); ++k) {
    if (r < rows.size() && rows[r] == k) {
      ++r;
      continue;
    }
    out.push_back(all[k]);
  }
  return out;
}

TYPED_TEST(CalibrateTest, TheRobustPassLeavesACleanLogBitForBit) {
  // On clean data no normalized residual reaches 6 σ̂ (2·10⁻⁹ a sample), so the fit pass feeds
  // the estimator the same samples in the same order, and F unknown, the provisional F is the
  // spread of the same samples: the sums, hence every figure, are the same bits as without the
  // pass. (Equality, not nearness: nothing about the pass may move a clean result.)
  using S = TypeParam;
  const S F = S(491.682);
  for (const Motion motion : kMotions) {
    const auto samples = clean_log<S>(motion);
    for (const Method method : kFits)
      for (const S given : {F, S(0)}) {
        SCOPED_TRACE(trace(motion, method, static_cast<double>(given)));
        CalibrateOptions<S> o = options(method, given);
        CalibrateSummary<S> with, plain;
        ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &with), Status::ok);
        o.robust = false;
        ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &plain), Status::ok);
        EXPECT_TRUE(with.robust);
        EXPECT_FALSE(plain.robust);
        EXPECT_EQ(with.robust_outliers, 0u);
        EXPECT_EQ(with.pinned, 0u);
        EXPECT_FALSE(with.limits.any());
        // σ̂ of the screening fit: the simulated σ = 1 mG.
        EXPECT_NEAR(static_cast<double>(with.robust_sigma), 1.0, 0.1);
        expect_same_calibration(with.calibration, plain.calibration);
        EXPECT_EQ(with.covariance_b, plain.covariance_b);
        EXPECT_EQ(with.covariance_R, plain.covariance_R);
        EXPECT_EQ(with.noise_variance, plain.noise_variance);
        EXPECT_EQ(with.fit_field_norm, plain.fit_field_norm);
        EXPECT_EQ(with.count, samples.size());
        EXPECT_EQ(with.quality.magnitude_rel_std, plain.quality.magnitude_rel_std);
        EXPECT_EQ(with.quality.count, plain.quality.count);
      }
  }
}

TYPED_TEST(CalibrateTest, OneGlitchRowNoLongerTurnsAGoodLogIntoARefusal) {
  using S = TypeParam;
  const S F = S(491.682);
  for (const Motion motion : kMotions) {
    const auto clean = clean_log<S>(motion);
    for (const Glitch g : kGlitches)
      for (const std::size_t row : {std::size_t(0), std::size_t(1500)}) {
        auto samples = clean;
        samples[row] = glitch(g, samples[row]);
        const auto kept = without(clean, {row});
        for (const Method method : kFits)
          for (const S given : {F, S(0)}) {
            SCOPED_TRACE(trace(motion, method, static_cast<double>(given)) + ", " + to_string(g) +
                         " at row " + std::to_string(row));
            CalibrateOptions<S> o = options(method, given);
            CalibrateSummary<S> ref, s;
            ASSERT_EQ(calibrate(o, clean.begin(), clean.end(), &ref), Status::ok);
            if (row == 1500) {  // without the pass: a good log refused, or its b far off
              o.robust = false;
              if (calibrate(o, samples.begin(), samples.end(), &s) == Status::ok) {
                EXPECT_GT((s.calibration.b - ref.calibration.b).norm(),
                          S(10) * std::sqrt(ref.covariance_b.trace()));
              }
              o.robust = true;
            }
            ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
            EXPECT_EQ(s.samples, samples.size());
            EXPECT_EQ(s.robust_outliers, 1u);
            EXPECT_EQ(s.pinned, 0u);  // a float log: no converter limit, a far outlier
            EXPECT_EQ(s.rejections.total(), 0u);
            EXPECT_EQ(s.count, samples.size() - 1);
            EXPECT_EQ(s.rejected(), 1u);
            expect_within_standard_error(s, ref);
            // The figures are those of the samples used: the glitch is not among them.
            ASSERT_TRUE(s.assessed);
            const auto q = calibration_quality(s.calibration, kept.begin(), kept.end());
            EXPECT_EQ(s.quality.count, kept.size());
            EXPECT_EQ(s.quality.magnitude_rel_std, q.magnitude_rel_std);
            EXPECT_EQ(s.quality.fit_condition, q.fit_condition);
            EXPECT_EQ(s.quality.residual_sigma, q.residual_sigma);
            EXPECT_LT(s.quality.magnitude_rel_std, S(1.1) * ref.quality.magnitude_rel_std);
          }
      }
  }
}

TYPED_TEST(CalibrateTest, OnePercentOfGlitchRowsIsCountedByReasonAndLeftOut) {
  using S = TypeParam;
  const S F = S(491.682);
  for (const Motion motion : kMotions) {
    const auto clean = clean_log<S>(motion);
    std::vector<std::size_t> rows;
    sim::NormalSampler rng(17);
    for (std::size_t k = 0; k < clean.size(); ++k)
      if (rng.uniform() < 0.01) rows.push_back(k);
    ASSERT_GE(rows.size(), 20u);
    for (const Glitch g : kGlitches) {
      auto samples = clean;
      for (const std::size_t k : rows) samples[k] = glitch(g, samples[k]);
      for (const Method method : kFits)
        for (const S given : {F, S(0)}) {
          SCOPED_TRACE(trace(motion, method, static_cast<double>(given)) + ", " + to_string(g));
          CalibrateOptions<S> o = options(method, given);
          CalibrateSummary<S> ref, s;
          ASSERT_EQ(calibrate(o, clean.begin(), clean.end(), &ref), Status::ok);
          ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
          // The same −32768 on every glitch row is each axis's minimum, repeated: a converter
          // limit by the repeat rule. Ten times the reading is no limit: the robust pass.
          const bool limit = g == Glitch::int16_saturation;
          EXPECT_EQ(s.pinned, limit ? rows.size() : 0u);
          EXPECT_EQ(s.robust_outliers, limit ? 0u : rows.size());
          EXPECT_EQ(s.count, samples.size() - rows.size());
          EXPECT_EQ(s.samples, s.count + s.rejected());
          if (limit)
            for (std::size_t a = 0; a < 3; ++a) {
              EXPECT_TRUE(s.limits.low[a]);
              EXPECT_EQ(s.limits.low_value(static_cast<int>(a)), S(-32768));
              EXPECT_FALSE(s.limits.high[a]);
            }
          expect_within_standard_error(s, ref);
          EXPECT_EQ(s.quality.count, s.count);
          // Without the limits the robust pass takes them.
          o.detect_pinned = false;
          CalibrateSummary<S> r;
          ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &r), Status::ok);
          EXPECT_EQ(r.pinned, 0u);
          EXPECT_EQ(r.robust_outliers, rows.size());
          expect_within_standard_error(r, ref);
        }
    }
  }
}

/// The log in integer counts of the converter, at counts_per_mg.
template <class S>
Samples<S> in_counts(const Samples<S>& mg, double counts_per_mg) {
  Samples<S> out;
  for (const auto& m : mg)
    out.push_back(
        (m.template cast<double>() * counts_per_mg).array().round().matrix().template cast<S>());
  return out;
}

TYPED_TEST(CalibrateTest, Int16CountsAtTheirLimitsArePinnedAndLeftOut) {
  using S = TypeParam;
  const double k = 4000 / 491.682;  // counts per mG
  const S F = S(4000);
  for (const Motion motion : kMotions) {
    const auto clean = in_counts(clean_log<S>(motion), k);
    // Three rows saturated on every axis (too few for the repeat rule: the int16 rule), two
    // pinned at +32767 on y alone.
    auto samples = clean;
    const std::vector<std::size_t> rows = {10, 700, 1400, 2100, 2800};
    for (const std::size_t r : {rows[0], rows[2], rows[4]})
      samples[r] = Vector3<S>::Constant(S(-32768));
    for (const std::size_t r : {rows[1], rows[3]}) samples[r](1) = S(32767);
    const auto kept = without(clean, rows);
    for (const Method method : kMethods) {
      SCOPED_TRACE(std::string(to_string(motion)) + ", " + to_string(method));
      CalibrateOptions<S> o = options(method, F);
      o.robust = false;  // the limits alone
      CalibrateSummary<S> s, ref;
      ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
      EXPECT_EQ(s.pinned, rows.size());
      EXPECT_EQ(s.count, kept.size());
      for (std::size_t a = 0; a < 3; ++a) {
        const int i = static_cast<int>(a);
        EXPECT_TRUE(s.limits.low[a]);
        EXPECT_EQ(s.limits.low_value(i), S(-32768));
        EXPECT_EQ(s.limits.high[a], a == 1);
        if (a == 1) {
          EXPECT_EQ(s.limits.high_value(i), S(32767));
        }
      }
      // The fit saw exactly the other samples, in order: the log without those rows (the
      // AKF also runs in the frame of their mean and spread, equal to rounding).
      ASSERT_EQ(calibrate(o, kept.begin(), kept.end(), &ref), Status::ok);
      EXPECT_FALSE(ref.limits.any());
      expect_same_or_rounding(method, s.calibration, ref.calibration);
      // With the robust pass too the limits take them first.
      o.robust = true;
      ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
      EXPECT_EQ(s.pinned, rows.size());
      EXPECT_EQ(s.robust_outliers, 0u);
      // Not looked for, they reach the estimator, which the batch fits cannot survive.
      o.robust = false;
      o.detect_pinned = false;
      const Status st = calibrate(o, samples.begin(), samples.end(), &s);
      EXPECT_EQ(s.pinned, 0u);
      if (method != Method::akf) {
        EXPECT_NE(st, Status::ok);
      }
    }
  }
}

TYPED_TEST(CalibrateTest, AClippedAxisIsPinnedByTheRepeatRule) {
  // A float log whose x saturates below its largest reading: every sample beyond reads the
  // same value, which is then the axis's maximum, held many times over the next value's once.
  using S = TypeParam;
  const S F = S(491.682);
  for (const Motion motion : kMotions) {
    auto samples = clean_log<S>(motion);
    S lo = samples[0](0), hi = samples[0](0);
    for (const auto& m : samples) {
      lo = std::min(lo, m(0));
      hi = std::max(hi, m(0));
    }
    const S clip = hi - S(0.05) * (hi - lo);
    std::vector<std::size_t> rows;
    for (std::size_t k = 0; k < samples.size(); ++k)
      if (samples[k](0) > clip) {
        samples[k](0) = clip;
        rows.push_back(k);
      }
    ASSERT_GE(rows.size(), 8u);
    for (const Method method : kMethods) {
      SCOPED_TRACE(std::string(to_string(motion)) + ", " + to_string(method));
      CalibrateOptions<S> o = options(method, F);
      CalibrateSummary<S> s, ref;
      ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
      EXPECT_EQ(s.pinned, rows.size());
      EXPECT_TRUE(s.limits.high[0]);
      EXPECT_EQ(s.limits.high_value(0), clip);
      EXPECT_FALSE(s.limits.low[0] || s.limits.low[1] || s.limits.low[2] || s.limits.high[1] ||
                   s.limits.high[2]);
      const auto kept = without(samples, rows);
      ASSERT_EQ(calibrate(o, kept.begin(), kept.end(), &ref), Status::ok);
      expect_same_or_rounding(method, s.calibration, ref.calibration);
      // The repeat rule off: the clipped samples stay (the int16 rule cannot see them).
      o.pinned_min_repeats = 0;
      ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
      EXPECT_EQ(s.pinned, 0u);
    }
  }
}

TYPED_TEST(CalibrateTest, CleanLogsHoldNoConverterLimit) {
  // Float logs repeat no value; integer logs repeat many, but never 5 times the next value's
  // count on an extreme. Both rules stay off them, so nothing clean is refused as pinned.
  using S = TypeParam;
  CalibrateOptions<S> o;
  o.robust = false;  // the limits alone
  for (const Motion motion : kMotions)
    for (const std::uint64_t seed : {1, 2, 3}) {
      const auto mg = clean_log<S>(motion, seed);
      for (const double F_counts : {0.0, 100.0, 1000.0, 10000.0}) {
        SCOPED_TRACE(std::string(to_string(motion)) + ", seed " + std::to_string(seed) +
                     (F_counts > 0 ? ", F = " + std::to_string(F_counts) + " counts" : ", mG"));
        const auto samples = F_counts > 0 ? in_counts(mg, F_counts / 491.682) : mg;
        CalibrateSummary<S> s;
        ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
        EXPECT_FALSE(s.limits.any());
        EXPECT_EQ(s.pinned, 0u);
        EXPECT_EQ(s.count, samples.size());
      }
    }
}

TYPED_TEST(CalibrateTest, EveryRefusalIsCountedOnceByItsReason) {
  using S = TypeParam;
  const S F = S(491.682);
  const auto clean = clean_log<S>(Motion::sphere);
  auto samples = clean;
  const S nan = std::numeric_limits<S>::quiet_NaN();
  samples[100] = Vector3<S>(nan, S(0), S(0));
  samples[200](2) = std::numeric_limits<S>::infinity();
  samples[300] = Vector3<S>(S(0), S(2e5), S(0));  // beyond the sensor range
  std::vector<std::size_t> sentinel;              // a driver's overflow value, ten times
  for (std::size_t k = 1000; k < 1100; k += 10) {
    samples[k] = Vector3<S>::Constant(S(-4096));
    sentinel.push_back(k);
  }
  samples[2000] = S(10) * samples[2000];  // a far glitch
  std::vector<std::size_t> rows = {100, 200, 300};
  rows.insert(rows.end(), sentinel.begin(), sentinel.end());
  rows.push_back(2000);
  const auto kept = without(clean, rows);
  for (const Method method : kFits)
    for (const S given : {F, S(0)}) {
      SCOPED_TRACE(trace(Motion::sphere, method, static_cast<double>(given)));
      CalibrateOptions<S> o = options(method, given);
      o.sensor_range = S(1e5);
      CalibrateSummary<S> s;
      ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok);
      EXPECT_EQ(s.samples, samples.size());
      EXPECT_EQ(s.rejections.non_finite, 2u);
      EXPECT_EQ(s.rejections.out_of_range, 1u);
      EXPECT_EQ(s.rejections.outlier, 0u);
      EXPECT_EQ(s.pinned, sentinel.size());
      EXPECT_EQ(s.robust_outliers, 1u);
      EXPECT_EQ(s.count, kept.size());
      EXPECT_EQ(s.rejected(), rows.size());
      EXPECT_EQ(s.samples, s.count + s.rejected());
      // The figures over the samples used, exactly.
      const auto q = calibration_quality(s.calibration, kept.begin(), kept.end());
      EXPECT_EQ(s.quality.count, kept.size());
      EXPECT_EQ(s.quality.magnitude_rel_std, q.magnitude_rel_std);
      EXPECT_EQ(s.quality.magnitude_mean, q.magnitude_mean);
      EXPECT_EQ(s.quality.coverage.visited_bins(), q.coverage.visited_bins());
    }
}

TYPED_TEST(CalibrateTest, TheAkfGatesGlitchesItselfAndIsAssessedOnWhatItAccepted) {
  // The robust pass does not apply to the filter: its innovation gate refuses the glitch
  // (Rejections::outlier), and the assessment replays the filter to leave it out.
  using S = TypeParam;
  const S F = S(491.682);
  for (const Motion motion : kMotions) {
    auto samples = clean_log<S>(motion);
    samples[1500] = glitch(Glitch::ten_times, samples[1500]);
    const auto kept = without(samples, {1500});
    const CalibrateOptions<S> o = options(Method::akf, F);
    EXPECT_FALSE(o.uses_robust_pass());
    EXPECT_EQ(o.passes(), 4);  // mean and pinned scan, spread (the filter's frame), fit, assess
    CalibrateSummary<S> s;
    ASSERT_EQ(calibrate(o, samples.begin(), samples.end(), &s), Status::ok) << to_string(motion);
    EXPECT_FALSE(s.robust);
    EXPECT_EQ(s.robust_outliers, 0u);
    EXPECT_EQ(s.rejections.outlier, 1u);
    EXPECT_EQ(s.count, kept.size());
    EXPECT_EQ(s.quality.count, kept.size());
    const auto q = calibration_quality(s.calibration, kept.begin(), kept.end());
    EXPECT_EQ(s.quality.magnitude_rel_std, q.magnitude_rel_std);
  }
}

TEST(Calibrate, PassesCountTheRobustPassAndThePinnedScan) {
  CalibrateOptions<double> o;  // consistent, F unknown
  EXPECT_EQ(o.passes(), 7);    // mean + limits, spread, 3 robust, fit, assess
  o.field_norm = 491.682;
  EXPECT_EQ(o.passes(), 7);  // the robust pass needs the spread anyway
  o.robust = false;
  EXPECT_EQ(o.passes(), 3);  // limits, fit, assess
  o.detect_pinned = false;
  EXPECT_EQ(o.passes(), 2);
  o.method = Method::least_squares;
  o.robust = true;
  EXPECT_EQ(o.passes(), 7);  // the limits ride on the mean pass: none fewer without them
  o.method = Method::akf;    // ignores the robust pass
  o.akf_frame_from_data = false;
  EXPECT_FALSE(o.uses_robust_pass());
  EXPECT_EQ(o.passes(), 2);
}

/// n samples of the field at directions u drawn uniformly on the sphere, through sensor #1's
/// truth (C_1, b_1), with per-axis noise σ = 1% of F, in the order drawn.
template <class S>
Samples<S> random_orientations(std::size_t n, double F, std::uint64_t seed,
                               std::vector<Eigen::Vector3d>* directions = nullptr) {
  sim::ScenarioParams p;
  const auto truth = sim::Scenario<double, 1>(p).truth();
  const Eigen::Matrix3d C = truth.C_sensor(0);
  const Eigen::Vector3d b = truth.b_sensor(0);
  sim::NormalSampler rng(seed);
  Samples<S> out;
  for (std::size_t k = 0; k < n; ++k) {
    const Eigen::Vector3d u = test::random_unit(rng);
    if (directions) directions->push_back(u);
    const Eigen::Vector3d eta(rng(), rng(), rng());
    out.push_back((C * (F * u) + b + 0.01 * F * eta).cast<S>());
  }
  return out;
}

TYPED_TEST(CalibrateTest, MotionIsJudgedWhateverTheOrderOfTheSamples) {
  // The excitation check uses the samples' covariance, which no ordering changes: 20,000
  // samples at random orientations calibrate as they come and re-ordered along a sweep, and
  // so does a continuous motion; a board that never moved stays refused.
  using S = TypeParam;
  const double F = 491.682;
  const std::size_t n = 20000;
  std::vector<Eigen::Vector3d> u;
  const auto drawn = random_orientations<S>(n, F, 23, &u);
  // The sweep: 20 bands of latitude, each by longitude, alternately east and west.
  std::vector<std::size_t> order(n);
  for (std::size_t k = 0; k < n; ++k) order[k] = k;
  const auto band = [&](std::size_t k) { return static_cast<int>(std::floor((u[k](2) + 1) * 10)); };
  const auto lon = [&](std::size_t k) { return std::atan2(u[k](1), u[k](0)); };
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    if (band(a) != band(b)) return band(a) < band(b);
    return band(a) % 2 == 0 ? lon(a) < lon(b) : lon(a) > lon(b);
  });
  Samples<S> swept;
  for (const std::size_t k : order) swept.push_back(drawn[k]);
  sim::ScenarioParams cp = sim::full_sphere_params(n, 5);
  cp.noise_std = 0.01 * F;
  Samples<S> continuous;
  for (const auto& m : sim::generate<double, 1>(cp).sensor(0))
    continuous.push_back(m.template cast<S>());
  // Never moved: one orientation, the noise alone.
  Samples<S> still;
  {
    sim::ScenarioParams p;
    const auto truth = sim::Scenario<double, 1>(p).truth();
    sim::NormalSampler rng(29);
    const Eigen::Vector3d m0 =
        truth.C_sensor(0) * (F * Eigen::Vector3d(0.6, 0, 0.8)) + truth.b_sensor(0);
    for (std::size_t k = 0; k < n; ++k)
      still.push_back((m0 + 0.01 * F * Eigen::Vector3d(rng(), rng(), rng())).cast<S>());
  }
  for (const Method method : kMethods)
    for (const S given : {S(F), S(0)}) {
      SCOPED_TRACE(std::string(to_string(method)) + (given > S(0) ? ", F given" : ", F unknown"));
      const CalibrateOptions<S> o = options(method, given);
      CalibrateSummary<S> a, b, c, d;
      EXPECT_EQ(calibrate(o, drawn.begin(), drawn.end(), &a), Status::ok);
      EXPECT_EQ(calibrate(o, swept.begin(), swept.end(), &b), Status::ok);
      EXPECT_EQ(calibrate(o, continuous.begin(), continuous.end(), &c), Status::ok);
      const Status st = calibrate(o, still.begin(), still.end(), &d);
      EXPECT_FALSE(d.assessed);
      if (given > S(0)) {  // the spread is the noise's: a sliver of F
        EXPECT_EQ(st, Status::weak_excitation);
        EXPECT_LT(d.excitation.least_spread(), o.excitation.min_least_spread);
      } else {  // the provisional F is that spread itself; no ellipsoid fits a ball of noise
        EXPECT_EQ(st, Status::not_positive_definite);
      }
      // The same samples in another order: the batch fits sum the same monomials, equal to
      // rounding, far within their standard error.
      if (method != Method::akf && a.status == Status::ok && b.status == Status::ok) {
        for (int i = 0; i < 3; ++i)
          EXPECT_LE(std::abs(static_cast<double>(a.calibration.b(i) - b.calibration.b(i))),
                    0.01 * std::sqrt(static_cast<double>(a.covariance_b(i, i))));
        EXPECT_EQ(a.count, b.count);
        EXPECT_NEAR(static_cast<double>(a.excitation.least_spread()),
                    static_cast<double>(b.excitation.least_spread()),
                    Tol<S>::loose * static_cast<double>(a.excitation.least_spread()));
      }
    }
}

}  // namespace
}  // namespace magarray
