// Tests of the array model: unified average, nominal mountings, calibration-set refusals.
#include <magarray/array_model.hpp>
#include <magarray/sim/scenario.hpp>

#include "test_util.hpp"

#include <limits>

namespace magarray {
namespace {

using test::Scalars;
using test::Tol;

template <class S>
class ArrayModelTest : public ::testing::Test {};
TYPED_TEST_SUITE(ArrayModelTest, Scalars);

TYPED_TEST(ArrayModelTest, UnifiedAverageIsTheMean) {
  using S = TypeParam;
  Eigen::Matrix<S, 3, 4> r;
  r << 1, 2, 3, 4, 5, 6, 7, 8, -1, -2, -3, -6;
  const auto avg = unified_average(r);
  ASSERT_TRUE(avg.has_value());
  EXPECT_EQ(*avg, Vector3<S>(S(2.5), S(6.5), S(-3)));
}

TYPED_TEST(ArrayModelTest, UnifiedAverageRefusesNonFinite) {
  using S = TypeParam;
  Eigen::Matrix<S, 3, 4> r = Eigen::Matrix<S, 3, 4>::Ones();
  r(1, 2) = std::numeric_limits<S>::quiet_NaN();
  EXPECT_FALSE(unified_average(r).has_value());
  r(1, 2) = -std::numeric_limits<S>::infinity();
  EXPECT_FALSE(unified_average(r).has_value());
}

TYPED_TEST(ArrayModelTest, NominalMountingIsUndoneBeforeAveraging) {
  using S = TypeParam;
  // Sensor 1 is soldered rotated 90° about z. Without undoing it, the x readings
  // of the two sensors would cancel in the mean.
  typename SensorArray<S, 2>::Mountings mount;
  mount[0] = Matrix3<S>::Identity();
  mount[1] = sim::rot_z(0.5 * 3.14159265358979323846).transpose().cast<S>();
  SensorArray<S, 2> arr(mount);
  const Vector3<S> field(S(1), S(0), S(0.5));
  Eigen::Matrix<S, 3, 2> r;
  r.col(0) = mount[0] * field;
  r.col(1) = mount[1] * field;
  const auto avg = arr.average(r);
  ASSERT_TRUE(avg.has_value());
  EXPECT_LE(test::rel_err(*avg, field), Tol<S>::rel);
  const auto naive = unified_average(r);
  EXPECT_GT(test::rel_err(*naive, field), 0.3);
}

TYPED_TEST(ArrayModelTest, AverageNoiseCovarianceFollowsTheMountings) {
  // Each sensor's noise diag(vx, vy, vz) in its own frame; the board frame sees Cᵀ Σ C.
  using S = TypeParam;
  const Vector3<S> v(1, 2, 5);
  const Matrix3<S> D = v.asDiagonal();
  const Matrix3<S> I = Matrix3<S>::Identity();
  Matrix3<S> Rz90;  // x → y
  Rz90 << 0, -1, 0, 1, 0, 0, 0, 0, 1;
  const S c = std::sqrt(S(0.5));
  Matrix3<S> Rx45;  // mixes y and z
  Rx45 << 1, 0, 0, 0, c, -c, 0, c, c;
  // Identity mountings: the average of N has Σ/N.
  const std::array<Matrix3<S>, 2> same = {I, I};
  EXPECT_LE(
      test::rel_err(average_noise_covariance(same.begin(), same.end(), D), Matrix3<S>(D / S(2))),
      Tol<S>::rel);
  // 90° about z swaps x and y; still diagonal.
  const std::array<Matrix3<S>, 1> turned = {Rz90};
  const Matrix3<S> t = average_noise_covariance(turned.begin(), turned.end(), D);
  EXPECT_LE(test::rel_err(t, Matrix3<S>(Vector3<S>(2, 1, 5).asDiagonal())), Tol<S>::rel);
  // 45° about x: yy = zz = (vy + vz)/2, yz = (vz − vy)/2.
  const std::array<Matrix3<S>, 1> tilted = {Rx45};
  Matrix3<S> expect;
  expect << 1, 0, 0, 0, S(3.5), S(1.5), 0, S(1.5), S(3.5);
  EXPECT_LE(test::rel_err(average_noise_covariance(tilted.begin(), tilted.end(), D), expect),
            Tol<S>::rel);
  EXPECT_TRUE(mounting_keeps_axes(I));
  EXPECT_TRUE(mounting_keeps_axes(Rz90));
  EXPECT_TRUE(mounting_keeps_axes(Matrix3<S>(Vector3<S>(1, -1, -1).asDiagonal())));
  EXPECT_FALSE(mounting_keeps_axes(Rx45));
  // The array's own: over its calibration set only (sensor 2, tilted, left out).
  SensorArray<S, 3> array({I, Rz90, Rx45}, std::bitset<3>("011"));
  const Matrix3<S> two = array.average_noise_covariance(D);
  EXPECT_LE(test::rel_err(two, Matrix3<S>((D + t) / S(4))), Tol<S>::rel);
  const std::array<Matrix3<S>, 0> none{};
  EXPECT_EQ(average_noise_covariance(none.begin(), none.end(), D), Matrix3<S>::Zero());
}

TYPED_TEST(ArrayModelTest, RefusesEpochThatLacksASensorOfTheSet) {
  using S = TypeParam;
  SensorArray<S, 4> arr;
  using Mask = typename SensorArray<S, 4>::Mask;
  Eigen::Matrix<S, 3, 4> r = Eigen::Matrix<S, 3, 4>::Ones();
  Vector3<S> out = Vector3<S>::Constant(S(42));
  EXPECT_EQ(arr.average(r, Mask("1011"), out), Status::missing_sensor);
  EXPECT_EQ(out, Vector3<S>::Constant(S(42)));  // untouched
  EXPECT_EQ(arr.average(r, Mask("0000"), out), Status::empty_epoch);
  EXPECT_EQ(arr.epochs_refused(), 2u);
  EXPECT_EQ(arr.epochs_accepted(), 0u);
  // Drop sensor 2 for good: a new calibration set; that epoch is now accepted,
  // and the reading of the excluded sensor is not used even when it is garbage.
  ASSERT_EQ(arr.set_calibration_set(Mask("1011")), Status::ok);
  EXPECT_EQ(arr.epochs_refused(), 0u);
  r(0, 2) = std::numeric_limits<S>::quiet_NaN();
  ASSERT_EQ(arr.average(r, Mask("1011"), out), Status::ok);
  EXPECT_EQ(out, Vector3<S>::Ones());
  EXPECT_EQ(arr.epochs_accepted(), 1u);
  // A NaN inside the set is refused.
  r(1, 3) = std::numeric_limits<S>::quiet_NaN();
  EXPECT_EQ(arr.average(r, Mask("1111"), out), Status::non_finite_sample);
  EXPECT_FALSE(arr.average(r).has_value());
  // An empty calibration set is refused and the old one kept.
  EXPECT_EQ(arr.set_calibration_set(Mask("0000")), Status::empty_epoch);
  EXPECT_EQ(arr.set_size(), 3u);
}

TYPED_TEST(ArrayModelTest, SensorModelMeasures) {
  using S = TypeParam;
  SensorModel<S> s;
  s.C = Matrix3<S>::Identity() * S(2);
  s.b = Vector3<S>(S(1), S(2), S(3));
  s.sigma = S(0.5);
  const Vector3<S> f(S(1), S(0), S(0));
  EXPECT_EQ(s.measure(f), Vector3<S>(S(3), S(2), S(3)));
  EXPECT_EQ(s.measure(f, Vector3<S>(S(2), S(0), S(0))), Vector3<S>(S(4), S(2), S(3)));
}

}  // namespace
}  // namespace magarray
