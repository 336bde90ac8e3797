// Tests of the error metrics and the running statistics.
#include <magarray/metrics.hpp>

#include "test_util.hpp"

#include <vector>

namespace magarray {
namespace {

using test::Scalars;

template <class S>
class MetricsTest : public ::testing::Test {};
TYPED_TEST_SUITE(MetricsTest, Scalars);

TYPED_TEST(MetricsTest, ErrorsAreFrobeniusAndNormalizedBias) {
  using S = TypeParam;
  Matrix3<S> R = Matrix3<S>::Identity();
  Matrix3<S> Rh = R;
  Rh(0, 1) = Rh(1, 0) = S(0.3);
  Rh(2, 2) = S(1.4);
  EXPECT_NEAR(static_cast<double>(error_R(Rh, R)), std::sqrt(0.09 * 2 + 0.16), 1e-6);
  EXPECT_NEAR(
      static_cast<double>(error_b<S>(Vector3<S>(S(3), S(4), S(0)), Vector3<S>::Zero(), S(10))), 0.5,
      1e-6);
}

TYPED_TEST(MetricsTest, RunningStatsMatchesTwoPass) {
  using S = TypeParam;
  sim::NormalSampler rng(1);
  std::vector<double> v;
  RunningStats<S> st;
  for (int i = 0; i < 10000; ++i) {
    v.push_back(1000.0 + rng());
    st.add(static_cast<S>(v.back()));
  }
  double mean = 0, var = 0;
  for (double x : v) mean += x;
  mean /= static_cast<double>(v.size());
  for (double x : v) var += (x - mean) * (x - mean);
  var /= static_cast<double>(v.size());
  EXPECT_EQ(st.count(), 10000u);
  EXPECT_NEAR(static_cast<double>(st.mean()), mean, 1e-3);
  EXPECT_NEAR(static_cast<double>(st.std()), std::sqrt(var), 1e-3);
}

TYPED_TEST(MetricsTest, TrueCalibrationGivesUnitMagnitude) {
  using S = TypeParam;
  const auto cal = Calibration<S>::from_ellipsoid(Matrix3<S>::Identity() * S(4),
                                                  Vector3<S>(S(1), S(1), S(1)), S(2));
  ASSERT_TRUE(cal.has_value());
  std::vector<Vector3<S>> raw = {Vector3<S>(S(2), S(1), S(1)), Vector3<S>(S(1), S(0), S(1))};
  const auto st = magnitude_statistics(*cal, raw);
  EXPECT_NEAR(static_cast<double>(st.mean()), 1.0, 1e-6);
  EXPECT_NEAR(static_cast<double>(st.std()), 0.0, 1e-6);
}

}  // namespace
}  // namespace magarray
