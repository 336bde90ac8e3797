// The promises every streaming estimator makes (docs/design.md §8), checked for each one.
//
// A new estimator joins by one line in `Cases` below (and a case of its own when its options
// need more than F and the sensor range, or its sample is not one raw 3-vector). This
// executable replaces the global operator new (to count allocations), so heap_counter.hpp
// comes first.
#include "heap_counter.hpp"  // first: before Eigen

#include <magarray/akf.hpp>
#include <magarray/array_health.hpp>
#include <magarray/consistent.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <Eigen/Eigenvalues>

#include <cstring>
#include <limits>
#include <type_traits>
#include <vector>

namespace magarray {
namespace {

using test::Source;

template <class S>
using OtherScalar = std::conditional_t<std::is_same_v<S, float>, double, float>;

/// An estimator in the other scalar type: a blob of it is another format.
template <class E>
struct Rebound;
template <class S>
struct Rebound<AdaptiveKalmanFilter<S>> {
  using type = AdaptiveKalmanFilter<OtherScalar<S>>;
};
template <class S>
struct Rebound<ConsistentEstimator<S>> {
  using type = ConsistentEstimator<OtherScalar<S>>;
};
template <class S, int N>
struct Rebound<SensorBank<S, N>> {
  using type = SensorBank<OtherScalar<S>, N>;
};

/// How the suite builds and feeds an estimator: options for field norm F and sensor range,
/// and the estimator's sample for one raw 3-vector of the scenario (here the vector itself).
/// `Other` is the same case in the other scalar type.
template <class E>
struct EstimatorCase {
  using Estimator = E;
  using Scalar = typename E::Scalar;
  using Other = EstimatorCase<typename Rebound<E>::type>;
  static typename E::Options options(double F, double sensor_range = 0) {
    typename E::Options o;
    o.field_norm = static_cast<Scalar>(F);
    o.sensor_range = static_cast<Scalar>(sensor_range);
    return o;
  }
  static Vector3<Scalar> sample(const Vector3<Scalar>& m) { return m; }
};

/// An array bank: every sensor reads the raw 3-vector, sensor i with a hard-iron offset of
/// i·(0.25, −0.25, 0.125) raw units, so that the sensors differ (sensor 0 reads the vector
/// itself: the saturation tests put it at the rail; the others stay within 1 unit of it).
template <class E>
struct BankCase : EstimatorCase<E> {
  using Scalar = typename E::Scalar;
  using Other = BankCase<typename Rebound<E>::type>;
  static typename E::Readings sample(const Vector3<Scalar>& m) {
    typename E::Readings r;
    const Vector3<Scalar> step(Scalar(0.25), Scalar(-0.25), Scalar(0.125));
    for (Eigen::Index i = 0; i < r.cols(); ++i) r.col(i) = m + static_cast<Scalar>(i) * step;
    return r;
  }
};

/// The AKF in its U-D form (AkfForm::ud, the form of eq. 21 and of forgetting): the same
/// contract as the default information form.
template <class E>
struct UdCase : EstimatorCase<E> {
  using Scalar = typename E::Scalar;
  using Other = UdCase<typename Rebound<E>::type>;
  static typename E::Options options(double F, double sensor_range = 0) {
    typename E::Options o = EstimatorCase<E>::options(F, sensor_range);
    o.form = AkfForm::ud;
    return o;
  }
};

/// The consistent estimator with another noise model: per_axis (ratios from the second
/// differences, which are state too: saved, restored, untouched by a refusal) or full (its
/// shape from the second differences' outer products).
template <class E, NoiseModel model>
struct NoiseModelCase : EstimatorCase<E> {
  using Scalar = typename E::Scalar;
  using Other = NoiseModelCase<typename Rebound<E>::type, model>;
  static typename E::Options options(double F, double sensor_range = 0) {
    typename E::Options o = EstimatorCase<E>::options(F, sensor_range);
    o.noise_model = model;
    return o;
  }
};
template <class E>
using PerAxisCase = NoiseModelCase<E, NoiseModel::per_axis>;
template <class E>
using FullCase = NoiseModelCase<E, NoiseModel::full>;

using Cases = ::testing::Types<
    EstimatorCase<AdaptiveKalmanFilter<float>>, EstimatorCase<AdaptiveKalmanFilter<double>>,
    UdCase<AdaptiveKalmanFilter<float>>, UdCase<AdaptiveKalmanFilter<double>>,
    EstimatorCase<ConsistentEstimator<float>>, EstimatorCase<ConsistentEstimator<double>>,
    PerAxisCase<ConsistentEstimator<float>>, PerAxisCase<ConsistentEstimator<double>>,
    FullCase<ConsistentEstimator<float>>, FullCase<ConsistentEstimator<double>>,
    BankCase<SensorBank<float, 3>>, BankCase<SensorBank<double, 4>>>;

template <class C>
class Conformance : public ::testing::Test {};
TYPED_TEST_SUITE(Conformance, Cases);

/// Feeds every sample as the case makes it; the first refusal, or ok.
template <class C, class S>
Status feed(typename C::Estimator& e, const std::vector<Vector3<S>>& samples) {
  for (const auto& m : samples) {
    const Status s = e.add(C::sample(m));
    if (s != Status::ok) return s;
  }
  return Status::ok;
}

/// Smallest principal spread of the samples over F, computed directly in double.
template <class S>
double least_spread(const std::vector<Vector3<S>>& samples, double F) {
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& m : samples) mean += m.template cast<double>();
  mean /= static_cast<double>(samples.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& m : samples) {
    const Eigen::Vector3d d = m.template cast<double>() - mean;
    cov += d * d.transpose();
  }
  cov /= static_cast<double>(samples.size());
  return std::sqrt(Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(cov).eigenvalues()(0)) / F;
}

// Invalid options are recorded at construction; add() and solve() then refuse with them.
TYPED_TEST(Conformance, InvalidOptionsRefuseEverything) {
  using E = typename TypeParam::Estimator;
  using S = typename TypeParam::Scalar;
  for (double F : {0.0, -1.0, std::numeric_limits<double>::quiet_NaN()}) {
    const auto o = TypeParam::options(F);
    EXPECT_EQ(o.validate(), Status::invalid_field_norm) << F;
    E e(o);
    EXPECT_EQ(e.options_status(), Status::invalid_field_norm);
    EXPECT_EQ(e.add(TypeParam::sample(Vector3<S>(S(1), S(2), S(3)))), Status::invalid_field_norm);
    EXPECT_EQ(e.count(), 0u);
    typename E::Summary summary;
    EXPECT_EQ(e.solve(summary), Status::invalid_field_norm);
    EXPECT_EQ(summary.status, Status::invalid_field_norm);
    EXPECT_FALSE(e.calibration().has_value());
  }
  auto o = TypeParam::options(491.7, -1.0);
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  o = TypeParam::options(491.7, std::numeric_limits<double>::infinity());
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  o = TypeParam::options(491.7);
  o.excitation.min_least_spread = S(-0.1);
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  EXPECT_EQ(TypeParam::options(491.7).validate(), Status::ok);
}

// A refused sample leaves the state bit-identical (the saved blob is the same bytes) and
// is counted under its reason; count() counts accepted samples only.
TYPED_TEST(Conformance, RefusedSamplesLeaveTheStateBitIdenticalAndAreCounted) {
  using E = typename TypeParam::Estimator;
  using S = typename TypeParam::Scalar;
  const auto run = test::paper_run<S>(3, 1000, Source::sensor1);
  const double range = 1200;  // mG; the run stays within about ±1000 mG
  E e(TypeParam::options(run.F, range)), clean(TypeParam::options(run.F, range));
  const S inf = std::numeric_limits<S>::infinity(), nan = std::numeric_limits<S>::quiet_NaN();
  std::uint64_t non_finite = 0, saturated = 0;
  for (std::size_t k = 0; k < run.samples.size(); ++k) {
    ASSERT_EQ(clean.add(TypeParam::sample(run.samples[k])), Status::ok);
    ASSERT_EQ(e.add(TypeParam::sample(run.samples[k])), Status::ok);
    if (k % 97 == 0) {  // from the first sample on: a refused first sample changes nothing
      const auto blob = test::state_blob(e);
      Vector3<S> bad = run.samples[k];
      bad(static_cast<Eigen::Index>(k % 3)) = k % 2 ? nan : -inf;
      EXPECT_EQ(e.add(TypeParam::sample(bad)), Status::non_finite_sample) << k;
      ++non_finite;
      bad = run.samples[k];
      bad(static_cast<Eigen::Index>(k % 3)) = (k % 2 ? S(-1) : S(1)) * static_cast<S>(range);
      // At the rail: saturated.
      EXPECT_EQ(e.add(TypeParam::sample(bad)), Status::out_of_range) << k;
      ++saturated;
      bad(static_cast<Eigen::Index>(k % 3)) *= S(0.999);  // just inside the range: fine
      EXPECT_EQ(test::state_blob(e), blob) << k;
      EXPECT_EQ(e.count(), k + 1);
    }
  }
  EXPECT_EQ(e.rejections().non_finite, non_finite);
  EXPECT_EQ(e.rejections().out_of_range, saturated);
  EXPECT_EQ(e.rejections().outlier, 0u);
  EXPECT_EQ(e.rejections().total(), non_finite + saturated);
  EXPECT_EQ(e.count(), run.samples.size());
  EXPECT_EQ(test::state_blob(e), test::state_blob(clean));
  typename E::Summary a, b;
  ASSERT_EQ(e.solve(a), Status::ok);
  ASSERT_EQ(clean.solve(b), Status::ok);
  EXPECT_EQ(a.rejections.total(), non_finite + saturated);
  EXPECT_EQ(a.count, run.samples.size());
  EXPECT_EQ(std::memcmp(a.calibration.R.data(), b.calibration.R.data(), 9 * sizeof(S)), 0);
  EXPECT_EQ(std::memcmp(a.calibration.b.data(), b.calibration.b.data(), 3 * sizeof(S)), 0);
  // A sample just inside the range is accepted.
  Vector3<S> inside = run.samples[0];
  inside(0) = S(0.999) * static_cast<S>(range);
  EXPECT_NE(e.add(TypeParam::sample(inside)), Status::out_of_range);
  e.reset();
  EXPECT_EQ(e.rejections().total(), 0u);
  EXPECT_EQ(e.count(), 0u);
}

// The paper's ±20° tilt passes; a flat rotation and a small cap are refused with
// weak_excitation, in solve() and its summary, and calibration() is empty. The motion
// figure is the samples' own principal spread.
TYPED_TEST(Conformance, WeakMotionIsRefusedThePaperScenarioIsNot) {
  using E = typename TypeParam::Estimator;
  using S = typename TypeParam::Scalar;
  const double tol = std::is_same_v<S, float> ? 1e-3 : 1e-9;
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    const auto paper = test::motion_run<S>(20, 1, seed);
    E e(TypeParam::options(paper.F));
    ASSERT_EQ(feed<TypeParam>(e, paper.samples), Status::ok);
    typename E::Summary summary;
    EXPECT_EQ(e.solve(summary), Status::ok) << seed;
    EXPECT_EQ(summary.status, Status::ok);
    EXPECT_TRUE(e.calibration().has_value());
    // s₃/F of the paper's motion, measured on this scenario: 0.132.
    EXPECT_NEAR(static_cast<double>(summary.excitation.least_spread()), 0.132, 0.01);
    EXPECT_NEAR(static_cast<double>(summary.excitation.least_spread()),
                least_spread(paper.samples, paper.F), tol);
    EXPECT_EQ(summary.excitation.samples, 3000u);
  }
  struct Case {
    const char* name;
    double tilt, yaw;
  };
  for (const Case& c : {Case{"flat on a table", 0, 1}, Case{"+-2 deg tilt", 2, 1},
                        Case{"small cap: +-20 deg tilt, 18 deg of yaw", 20, 0.05}}) {
    const auto run = test::motion_run<S>(c.tilt, c.yaw);
    E e(TypeParam::options(run.F));
    ASSERT_EQ(feed<TypeParam>(e, run.samples), Status::ok);
    typename E::Summary summary;
    EXPECT_EQ(e.solve(summary), Status::weak_excitation) << c.name;
    EXPECT_EQ(summary.status, Status::weak_excitation) << c.name;
    EXPECT_FALSE(e.calibration().has_value()) << c.name;
    EXPECT_LT(static_cast<double>(summary.excitation.least_spread()), 0.05) << c.name;
    EXPECT_LT(static_cast<double>(summary.excitation.completeness()), 0.1) << c.name;
  }
  // The check can be switched off: the flat rotation then gets past it.
  const auto flat = test::motion_run<S>(0, 1);
  auto o = TypeParam::options(flat.F);
  o.excitation.min_least_spread = S(0);
  E e(o);
  ASSERT_EQ(feed<TypeParam>(e, flat.samples), Status::ok);
  typename E::Summary summary;
  EXPECT_NE(e.solve(summary), Status::weak_excitation);
}

// save() then restore() into an estimator built with other options gives the same
// estimator: the same blob, and the same results after more samples. A damaged or
// truncated blob, or one of the other scalar type, is refused and changes nothing.
TYPED_TEST(Conformance, SaveRestoreRoundTrip) {
  using E = typename TypeParam::Estimator;
  using S = typename TypeParam::Scalar;
  const auto run = test::paper_run<S>(5, 2000, Source::array);
  E a(TypeParam::options(run.F));
  for (std::size_t k = 0; k < 1003; ++k)
    ASSERT_EQ(a.add(TypeParam::sample(run.samples[k])), Status::ok);
  std::vector<std::uint8_t> blob(E::state_bytes + 7);
  EXPECT_EQ(a.save(blob.data(), E::state_bytes - 1), Status::size_mismatch);
  ASSERT_EQ(a.save(blob.data(), blob.size()), Status::ok);
  E b(TypeParam::options(2 * run.F, 5000));
  const auto before = test::state_blob(b);
  ASSERT_EQ(b.restore(blob.data(), E::state_bytes), Status::ok);
  EXPECT_EQ(test::state_blob(b), test::state_blob(a));
  EXPECT_EQ(b.count(), a.count());
  EXPECT_EQ(static_cast<double>(b.options().field_norm),
            static_cast<double>(a.options().field_norm));
  for (std::size_t k = 1003; k < run.samples.size(); ++k) {
    ASSERT_EQ(a.add(TypeParam::sample(run.samples[k])), Status::ok);
    ASSERT_EQ(b.add(TypeParam::sample(run.samples[k])), Status::ok);
  }
  EXPECT_EQ(test::state_blob(b), test::state_blob(a));
  const auto ca = a.calibration(), cb = b.calibration();
  ASSERT_TRUE(ca && cb);
  EXPECT_EQ(std::memcmp(ca->R.data(), cb->R.data(), 9 * sizeof(S)), 0);
  EXPECT_EQ(std::memcmp(ca->b.data(), cb->b.data(), 3 * sizeof(S)), 0);

  // Damage: every truncation length class and a flipped bit anywhere is refused.
  E c(TypeParam::options(2 * run.F, 5000));
  const auto untouched = test::state_blob(c);
  EXPECT_EQ(before, untouched);
  const auto good = test::state_blob(a);
  for (std::size_t n :
       {std::size_t{0}, std::size_t{4}, std::size_t{12}, good.size() / 2, good.size() - 1})
    EXPECT_EQ(c.restore(good.data(), n), Status::corrupt_state) << n;
  EXPECT_EQ(c.restore(nullptr, good.size()), Status::corrupt_state);
  for (std::size_t i = 0; i < good.size(); i += 13) {
    auto bad = good;
    bad[i] ^= 0x10;
    const Status st = c.restore(bad.data(), bad.size());
    EXPECT_TRUE(st == Status::corrupt_state || st == Status::version_mismatch) << i;
  }
  EXPECT_EQ(test::state_blob(c), untouched);
  // A blob of the other scalar type is another format.
  using Other = typename TypeParam::Other;
  using OtherS = typename Other::Scalar;
  typename Other::Estimator other(Other::options(run.F));
  for (std::size_t k = 0; k < 100; ++k)
    ASSERT_EQ(other.add(Other::sample(run.samples[k].template cast<OtherS>())), Status::ok);
  const auto foreign = test::state_blob(other);
  std::vector<std::uint8_t> padded(std::max(foreign.size(), good.size()));
  std::memcpy(padded.data(), foreign.data(), foreign.size());
  EXPECT_EQ(c.restore(padded.data(), padded.size()), Status::version_mismatch);
  EXPECT_EQ(test::state_blob(c), untouched);
}

// add(), solve(), calibration(), save() and restore() never touch the heap.
TYPED_TEST(Conformance, NoHeapInAddSolveSaveRestore) {
  using E = typename TypeParam::Estimator;
  using S = typename TypeParam::Scalar;
  const auto run = test::paper_run<S>(1, 3000, Source::array);
  E e(TypeParam::options(run.F, 5000)), f(TypeParam::options(run.F));
  std::uint8_t blob[E::state_bytes];
  const auto bad = TypeParam::sample(Vector3<S>(std::numeric_limits<S>::quiet_NaN(), S(0), S(0)));
  int failures = 0, calibrations = 0;
  double sink = 0;  // keeps the work observable
  heap_test::NoHeapWindow w;
  for (std::size_t k = 0; k < run.samples.size(); ++k) {
    if (e.add(TypeParam::sample(run.samples[k])) != Status::ok) ++failures;
    if (e.add(bad) != Status::non_finite_sample) ++failures;
    if (k % 300 == 299) {
      typename E::Summary summary;
      if (e.solve(summary) == Status::ok) {
        ++calibrations;
        sink += static_cast<double>(summary.calibration.apply(run.samples[k]).norm());
      }
      if (const auto cal = e.calibration()) sink += static_cast<double>(cal->b.norm());
      if (e.save(blob, sizeof blob) != Status::ok) ++failures;
      if (f.restore(blob, sizeof blob) != Status::ok) ++failures;
    }
  }
  w.stop();
  EXPECT_EQ(w.allocations(), 0);
  EXPECT_EQ(w.eigen_mallocs(), 0) << heap_test::last_eigen_assert;
  EXPECT_EQ(failures, 0);
  EXPECT_GT(calibrations, 5);
  EXPECT_TRUE(std::isfinite(sink));
  EXPECT_EQ(test::state_blob(f), test::state_blob(e));
}

}  // namespace
}  // namespace magarray
