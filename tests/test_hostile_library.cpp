// Refusals of hostile or degenerate arguments: a Status, never an assert or a silent NaN.
#include <magarray/array_model.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/sim/scenario.hpp>

#include "test_util.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

namespace magarray {
namespace {

using test::Scalars;
using test::Tol;

template <class S>
using Lim = std::numeric_limits<S>;

/// max^p and min^p of S: values just past or within what a calibration can hold, alike for
/// float and double.
template <class S>
S max_pow(double p) {
  return static_cast<S>(std::pow(static_cast<double>(Lim<S>::max()), p));
}
template <class S>
S min_pow(double p) {
  return static_cast<S>(std::pow(static_cast<double>(Lim<S>::min()), p));
}

/// A value no refusal may overwrite.
template <class S>
Vector3<S> sentinel3() {
  return Vector3<S>::Constant(S(-7.25));
}
template <class S>
Matrix3<S> sentinel33() {
  return Matrix3<S>::Constant(S(-7.25));
}
template <class S>
Calibration<S> sentinel_calibration() {
  return Calibration<S>{sentinel33<S>(), sentinel3<S>(), sentinel33<S>(), S(-7.25)};
}

template <class S>
void expect_same(const Calibration<S>& a, const Calibration<S>& b) {
  EXPECT_EQ(a.R, b.R);
  EXPECT_EQ(a.b, b.b);
  EXPECT_EQ(a.Cinv, b.Cinv);
  EXPECT_EQ(a.field_norm, b.field_norm);
}

// --- SensorArray::average: finite readings whose sum overflows.

template <class S>
class HostileArray : public ::testing::Test {};
TYPED_TEST_SUITE(HostileArray, Scalars);

TYPED_TEST(HostileArray, AverageWhoseSumOverflowsIsRefused) {
  using S = TypeParam;
  using Array = SensorArray<S, 32>;
  Array arr;
  // Every reading finite (max/2; 1e308 in double is the same case), their sum is not.
  const typename Array::Readings huge = Array::Readings::Constant(Lim<S>::max() / S(2));
  Vector3<S> out = sentinel3<S>();
  EXPECT_EQ(arr.average(huge, typename Array::Mask().set(), out), Status::out_of_range);
  EXPECT_EQ(out, sentinel3<S>());
  EXPECT_FALSE(arr.average(huge).has_value());
  EXPECT_EQ(arr.epochs_refused(), 2u);
  EXPECT_EQ(arr.epochs_accepted(), 0u);
  // Opposite signs: the sum is Inf − Inf = NaN, refused the same way.
  typename Array::Readings mixed = huge;
  mixed.rightCols(16) *= S(-1);
  EXPECT_EQ(arr.average(mixed, typename Array::Mask().set(), out), Status::out_of_range);
  EXPECT_EQ(out, sentinel3<S>());
  if constexpr (std::is_same_v<S, double>) {
    EXPECT_EQ(arr.average(Array::Readings::Constant(1e308), typename Array::Mask().set(), out),
              Status::out_of_range);
    EXPECT_EQ(out, sentinel3<S>());
  }
}

TYPED_TEST(HostileArray, LargeButRepresentableSumStillAverages) {
  using S = TypeParam;
  using Array = SensorArray<S, 32>;
  Array arr;
  // 2^(max_exponent − 8): 32 of them sum to 2^(max_exponent − 3) < max, exactly.
  const S big = std::ldexp(S(1), Lim<S>::max_exponent - 8);
  Vector3<S> out = sentinel3<S>();
  ASSERT_EQ(arr.average(Array::Readings::Constant(big), typename Array::Mask().set(), out),
            Status::ok);
  EXPECT_EQ(out, Vector3<S>::Constant(big));
  EXPECT_EQ(arr.epochs_accepted(), 1u);
  EXPECT_EQ(arr.epochs_refused(), 0u);
}

TYPED_TEST(HostileArray, RotationThatOverflowsOneReadingIsRefused) {
  using S = TypeParam;
  // One sensor rotated 45° about z: x' = (x + y)/√2 overflows for x = y = 0.9 max.
  typename SensorArray<S, 1>::Mountings mount;
  mount[0] = sim::rot_z(0.25 * 3.14159265358979323846).template cast<S>();
  SensorArray<S, 1> arr(mount);
  ASSERT_EQ(arr.validate(), Status::ok);
  Eigen::Matrix<S, 3, 1> r(S(0.9) * Lim<S>::max(), S(0.9) * Lim<S>::max(), S(0));
  Vector3<S> out = sentinel3<S>();
  EXPECT_EQ(arr.average(r, typename SensorArray<S, 1>::Mask().set(), out), Status::out_of_range);
  EXPECT_EQ(out, sentinel3<S>());
  // At 0.5 max the rotated reading, 0.71 max, is a number: averaged.
  r << S(0.5) * Lim<S>::max(), S(0.5) * Lim<S>::max(), S(0);
  ASSERT_EQ(arr.average(r, typename SensorArray<S, 1>::Mask().set(), out), Status::ok);
  EXPECT_TRUE(out.allFinite());
  EXPECT_LE(test::rel_err(out, Vector3<S>(mount[0].transpose() * r)), Tol<S>::rel);
}

// --- SensorArray: unusable mountings.

TYPED_TEST(HostileArray, NonFiniteMountingIsRefused) {
  using S = TypeParam;
  using Array = SensorArray<S, 4>;
  using Mask = typename Array::Mask;
  const typename Array::Readings r = Array::Readings::Ones();
  typename Array::Models models;
  for (S bad : {Lim<S>::quiet_NaN(), Lim<S>::infinity(), -Lim<S>::infinity()}) {
    typename Array::Mountings mount;
    mount.fill(Matrix3<S>::Identity());
    mount[2](1, 0) = bad;
    Array arr(mount);
    EXPECT_EQ(arr.validate(), Status::invalid_argument);
    Vector3<S> out = sentinel3<S>();
    EXPECT_EQ(arr.average(r, Mask().set(), out), Status::invalid_argument);
    EXPECT_EQ(out, sentinel3<S>());
    EXPECT_FALSE(arr.average(r).has_value());
    EXPECT_EQ(arr.epochs_refused(), 2u);
    EXPECT_EQ(arr.epochs_accepted(), 0u);
    Matrix3<S> C = sentinel33<S>();
    Vector3<S> b = sentinel3<S>();
    EXPECT_EQ(arr.unified_C(models, C), Status::invalid_argument);
    EXPECT_EQ(arr.unified_b(models, b), Status::invalid_argument);
    EXPECT_EQ(C, sentinel33<S>());
    EXPECT_EQ(b, sentinel3<S>());
    // The mounting is part of the array, in the set or not: leaving its sensor out of the
    // set does not make the array usable.
    Array outside(mount, Mask("1011"));
    EXPECT_EQ(outside.validate(), Status::invalid_argument);
    EXPECT_EQ(outside.average(r, Mask().set(), out), Status::invalid_argument);
    EXPECT_EQ(out, sentinel3<S>());
  }
}

TYPED_TEST(HostileArray, MountingThatIsNotARotationIsRefused) {
  using S = TypeParam;
  using Array = SensorArray<S, 2>;
  Matrix3<S> shear = Matrix3<S>::Identity();
  shear(0, 1) = S(0.01);
  const Matrix3<S> cases[] = {
      Matrix3<S>::Identity() * S(2),               // a scale
      shear,                                       // a shear
      Vector3<S>(S(1), S(1), S(-1)).asDiagonal(),  // a reflection, orthonormal
      -Matrix3<S>::Identity(),                     // a point reflection
      Matrix3<S>::Zero(),                          // nothing
      Matrix3<S>::Constant(Lim<S>::max() / S(2)),  // MᵀM overflows
      Matrix3<S>::Identity() * (S(1) + S(0.01)),   // 1% off
  };
  const typename Array::Readings r = Array::Readings::Ones();
  for (const Matrix3<S>& M : cases) {
    typename Array::Mountings mount{Matrix3<S>::Identity(), M};
    Array arr(mount);
    EXPECT_EQ(arr.validate(), Status::invalid_argument) << M;
    Vector3<S> out = sentinel3<S>();
    EXPECT_EQ(arr.average(r, typename Array::Mask().set(), out), Status::invalid_argument) << M;
    EXPECT_EQ(out, sentinel3<S>());
    EXPECT_EQ(arr.epochs_refused(), 1u);
  }
}

TYPED_TEST(HostileArray, RotationsWithinTheToleranceAreUsed) {
  using S = TypeParam;
  using Array = SensorArray<S, 3>;
  sim::NormalSampler rng(17);
  typename Array::Mountings mount;
  mount[0] = test::random_rotation(rng).cast<S>();
  mount[1] = test::random_rotation(rng).cast<S>();
  // A rotation written with four decimals: MᵀM − I of order 1e-4, inside the tolerance.
  mount[2] = (test::random_rotation(rng) * 1e4).array().round().matrix().cast<S>() / S(1e4);
  Array arr(mount);
  ASSERT_EQ(arr.validate(), Status::ok);
  const Vector3<S> field(S(0.3), S(-0.2), S(0.45));
  typename Array::Readings r;
  for (std::size_t i = 0; i < 3; ++i) r.col(static_cast<int>(i)) = mount[i] * field;
  Vector3<S> out = sentinel3<S>();
  ASSERT_EQ(arr.average(r, typename Array::Mask().set(), out), Status::ok);
  // Up to the rounding of mount[2] (its transpose is its inverse to about 1e-4).
  EXPECT_LE(test::rel_err(out, field), 1e-3);
}

// --- SensorArray::unified_C / unified_b.

template <class S, int N>
typename SensorArray<S, N>::Models models_of(sim::NormalSampler& rng) {
  typename SensorArray<S, N>::Models m;
  for (auto& s : m) {
    for (int k = 0; k < 9; ++k)
      s.C(k / 3, k % 3) = static_cast<S>((k % 4 == 0 ? 1.0 : 0.0) + 0.1 * rng());
    s.b = Vector3<S>(static_cast<S>(rng()), static_cast<S>(rng()), static_cast<S>(rng()));
  }
  return m;
}

TYPED_TEST(HostileArray, UnifiedTruthOfAnEmptySetIsRefused) {
  using S = TypeParam;
  using Array = SensorArray<S, 4>;
  using Mask = typename Array::Mask;
  sim::NormalSampler rng(3);
  const auto models = models_of<S, 4>(rng);
  typename Array::Mountings mount;
  mount.fill(Matrix3<S>::Identity());
  const Array arr(mount, Mask());
  EXPECT_EQ(arr.validate(), Status::empty_epoch);
  Matrix3<S> C = sentinel33<S>();
  Vector3<S> b = sentinel3<S>();
  EXPECT_EQ(arr.unified_C(models, C), Status::empty_epoch);
  EXPECT_EQ(arr.unified_b(models, b), Status::empty_epoch);
  EXPECT_EQ(C, sentinel33<S>());
  EXPECT_EQ(b, sentinel3<S>());
  EXPECT_FALSE(arr.unified_C(models).has_value());
  EXPECT_FALSE(arr.unified_b(models).has_value());
  Array copy = arr;
  Vector3<S> out = sentinel3<S>();
  EXPECT_EQ(copy.average(Array::Readings::Ones(), Mask().set(), out), Status::empty_epoch);
  EXPECT_EQ(out, sentinel3<S>());
}

TYPED_TEST(HostileArray, UnifiedTruthOfASetIsItsMean) {
  using S = TypeParam;
  using Array = SensorArray<S, 4>;
  using Mask = typename Array::Mask;
  sim::NormalSampler rng(3);
  auto models = models_of<S, 4>(rng);
  typename Array::Mountings mount;
  mount.fill(Matrix3<S>::Identity());
  const Array arr(mount, Mask("0101"));  // sensors 0 and 2
  ASSERT_EQ(arr.validate(), Status::ok);
  // A non-finite model outside the set is not used.
  models[1].C(0, 0) = Lim<S>::quiet_NaN();
  models[3].b(2) = Lim<S>::infinity();
  Matrix3<S> C = sentinel33<S>();
  Vector3<S> b = sentinel3<S>();
  ASSERT_EQ(arr.unified_C(models, C), Status::ok);
  ASSERT_EQ(arr.unified_b(models, b), Status::ok);
  EXPECT_LE(test::rel_err(C, Matrix3<S>((models[0].C + models[2].C) / S(2))), Tol<S>::rel);
  EXPECT_LE(test::rel_err(b, Vector3<S>((models[0].b + models[2].b) / S(2))), Tol<S>::rel);
  EXPECT_EQ(*arr.unified_C(models), C);
  EXPECT_EQ(*arr.unified_b(models), b);
}

TYPED_TEST(HostileArray, UnifiedTruthOfBadModelsIsRefused) {
  using S = TypeParam;
  using Array = SensorArray<S, 4>;
  sim::NormalSampler rng(5);
  const Array arr;
  Matrix3<S> C = sentinel33<S>();
  Vector3<S> b = sentinel3<S>();
  // A non-finite model of the set.
  auto models = models_of<S, 4>(rng);
  models[2].C(1, 1) = Lim<S>::quiet_NaN();
  models[3].b(0) = -Lim<S>::infinity();
  EXPECT_EQ(arr.unified_C(models, C), Status::invalid_argument);
  EXPECT_EQ(arr.unified_b(models, b), Status::invalid_argument);
  models = models_of<S, 4>(rng);
  models[1].mounting(0, 2) = Lim<S>::infinity();
  EXPECT_EQ(arr.unified_C(models, C), Status::invalid_argument);
  // Finite models whose mean overflows.
  models = models_of<S, 4>(rng);
  for (auto& m : models) {
    m.C = Matrix3<S>::Identity() * (Lim<S>::max() / S(2));
    m.b = Vector3<S>::Constant(Lim<S>::max() / S(2));
  }
  EXPECT_EQ(arr.unified_C(models, C), Status::out_of_range);
  EXPECT_EQ(arr.unified_b(models, b), Status::out_of_range);
  EXPECT_EQ(C, sentinel33<S>());
  EXPECT_EQ(b, sentinel3<S>());
}

// --- Calibration: with_field_norm, with_unit_determinant, from_ellipsoid.

template <class S>
class HostileCalibration : public ::testing::Test {};
TYPED_TEST_SUITE(HostileCalibration, Scalars);

template <class S>
Calibration<S> some_calibration() {
  sim::NormalSampler rng(5);
  const auto cal = Calibration<S>::from_ellipsoid(test::random_spd(rng, 10.0).cast<S>(),
                                                  Vector3<S>(S(0.1), S(-0.2), S(0.3)), S(2));
  EXPECT_TRUE(cal.has_value());
  return *cal;
}

TYPED_TEST(HostileCalibration, WithFieldNormRefusesAFieldNormThatIsNotPositiveAndFinite) {
  using S = TypeParam;
  const Calibration<S> cal = some_calibration<S>();
  const Calibration<S> before = cal;
  for (S F : {S(0), S(-0.0), S(-1), Lim<S>::quiet_NaN(), Lim<S>::infinity(), -Lim<S>::infinity()}) {
    Calibration<S> out = sentinel_calibration<S>();
    EXPECT_EQ(cal.with_field_norm(F, out), Status::invalid_field_norm) << F;
    expect_same(out, sentinel_calibration<S>());
    EXPECT_FALSE(cal.with_field_norm(F).has_value()) << F;
  }
  expect_same(cal, before);
  // A hand-made calibration whose own F is unusable cannot be rescaled either.
  Calibration<S> zero = cal;
  zero.field_norm = S(0);
  Calibration<S> out = sentinel_calibration<S>();
  EXPECT_EQ(zero.with_field_norm(S(1), out), Status::invalid_field_norm);
  expect_same(out, sentinel_calibration<S>());
}

TYPED_TEST(HostileCalibration, WithFieldNormRefusesAResultThatIsNotANumber) {
  using S = TypeParam;
  const Calibration<S> cal = some_calibration<S>();
  Calibration<S> out = sentinel_calibration<S>();
  // C̄⁻¹ F'/F and its determinant overflow.
  EXPECT_EQ(cal.with_field_norm(Lim<S>::max() / S(2), out), Status::out_of_range);
  // F' positive and finite, but det C̄⁻¹' underflows to zero.
  EXPECT_EQ(cal.with_field_norm(Lim<S>::denorm_min(), out), Status::out_of_range);
  expect_same(out, sentinel_calibration<S>());
}

TYPED_TEST(HostileCalibration, WithFieldNormRescales) {
  using S = TypeParam;
  const Calibration<S> cal = some_calibration<S>();
  Calibration<S> out = sentinel_calibration<S>();
  ASSERT_EQ(cal.with_field_norm(S(3), out), Status::ok);
  EXPECT_EQ(out.field_norm, S(3));
  EXPECT_LE(test::rel_err(out.R, Matrix3<S>(cal.R * S(2.25))), Tol<S>::rel);
  EXPECT_LE(test::rel_err(out.Cinv, Matrix3<S>(cal.Cinv * S(1.5))), Tol<S>::rel);
  EXPECT_EQ(out.b, cal.b);
  const auto opt = cal.with_field_norm(S(3));
  ASSERT_TRUE(opt.has_value());
  expect_same(*opt, out);
  // In place, and far but representable: F' = 1e6 F in float, 1e100 F in double.
  const S far = std::is_same_v<S, float> ? S(1e6) : S(1e100);
  Calibration<S> same = cal;
  ASSERT_EQ(same.with_field_norm(cal.field_norm * far, same), Status::ok);
  EXPECT_LE(test::rel_err(same.Cinv, Matrix3<S>(cal.Cinv * far)), Tol<S>::rel);
}

TYPED_TEST(HostileCalibration, WithUnitDeterminantRefusesAnUnusableCalibration) {
  using S = TypeParam;
  const Calibration<S> good = some_calibration<S>();
  Calibration<S> bad = good;
  bad.Cinv = Vector3<S>(S(1), S(1), S(-1)).asDiagonal();  // det C̄⁻¹ < 0: hand-made
  Calibration<S> out = sentinel_calibration<S>();
  EXPECT_EQ(bad.with_unit_determinant(out), Status::not_positive_definite);
  bad.Cinv.setZero();
  EXPECT_EQ(bad.with_unit_determinant(out), Status::not_positive_definite);
  bad.Cinv = good.Cinv;
  bad.Cinv(1, 1) = Lim<S>::quiet_NaN();
  EXPECT_EQ(bad.with_unit_determinant(out), Status::not_positive_definite);
  bad = good;
  bad.field_norm = S(-1);
  EXPECT_EQ(bad.with_unit_determinant(out), Status::invalid_field_norm);
  bad.field_norm = Lim<S>::quiet_NaN();
  EXPECT_EQ(bad.with_unit_determinant(out), Status::invalid_field_norm);
  EXPECT_FALSE(bad.with_unit_determinant().has_value());
  expect_same(out, sentinel_calibration<S>());
  // The valid neighbour: det C̄⁻¹' = 1, F' = F / ∛det C̄⁻¹.
  ASSERT_EQ(good.with_unit_determinant(out), Status::ok);
  EXPECT_NEAR(static_cast<double>(out.Cinv.determinant()), 1.0, 10 * Tol<S>::rel);
  EXPECT_NEAR(static_cast<double>(out.field_norm),
              static_cast<double>(good.field_norm) /
                  std::cbrt(static_cast<double>(good.Cinv.determinant())),
              10 * Tol<S>::rel * static_cast<double>(out.field_norm));
}

TYPED_TEST(HostileCalibration, WithUnitDeterminantDoesNotOverflow) {
  using S = TypeParam;
  // Hand-made calibrations whose det C̄⁻¹ = c^1.5 is not a number of S (1e300·I in double
  // overflows, its inverse underflows). Unscaled, ∛det was Inf (F' = 0) or 0 (F' = Inf).
  for (const S c : {max_pow<S>(0.7), min_pow<S>(0.7)}) {
    const Calibration<S> cal{Matrix3<S>::Identity() * c, Vector3<S>::Zero(),
                             Matrix3<S>::Identity() * std::sqrt(c), S(1)};
    Calibration<S> out = sentinel_calibration<S>();
    ASSERT_EQ(cal.with_unit_determinant(out), Status::ok) << c;
    EXPECT_GT(out.field_norm, S(0));
    EXPECT_NEAR(static_cast<double>(out.field_norm) * std::sqrt(static_cast<double>(c)), 1.0,
                10 * Tol<S>::rel);
    EXPECT_LE(test::rel_err(out.Cinv, Matrix3<S>::Identity()), 10 * Tol<S>::rel);
    EXPECT_LE(test::rel_err(out.R, Matrix3<S>::Identity()), 10 * Tol<S>::rel);
  }
  if constexpr (std::is_same_v<S, double>) {
    const Calibration<S> cal{Matrix3<S>::Identity() * 1e300, Vector3<S>::Zero(),
                             Matrix3<S>::Identity() * 1e150, 1.0};
    const auto out = cal.with_unit_determinant();
    ASSERT_TRUE(out.has_value());
    EXPECT_NEAR(out->field_norm * 1e150, 1.0, 1e-12);
  }
}

TYPED_TEST(HostileCalibration, FromEllipsoidRefusesWhatSCannotHold) {
  using S = TypeParam;
  const Vector3<S> zero = Vector3<S>::Zero();
  Calibration<S> out = sentinel_calibration<S>();
  // det C̄⁻¹ = c^1.5 overflows (in double, 1e300·I is one of these).
  EXPECT_EQ(
      Calibration<S>::from_ellipsoid(Matrix3<S>::Identity() * max_pow<S>(0.7), zero, S(1), out),
      Status::out_of_range);
  if constexpr (std::is_same_v<S, double>) {
    EXPECT_EQ(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity() * 1e300, zero, 1.0, out),
              Status::out_of_range);
  }
  // Entries past max/2: R + Rᵀ would overflow (1e308·I in double).
  EXPECT_EQ(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity() * (S(0.9) * Lim<S>::max()), zero,
                                           S(1), out),
            Status::out_of_range);
  // det C̄⁻¹ below the smallest normal.
  EXPECT_EQ(
      Calibration<S>::from_ellipsoid(Matrix3<S>::Identity() * min_pow<S>(0.7), zero, S(1), out),
      Status::out_of_range);
  // det C̄⁻¹ fine, F·C̄⁻¹ overflows.
  EXPECT_EQ(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity() * max_pow<S>(0.6), zero,
                                           max_pow<S>(0.75), out),
            Status::out_of_range);
  // F² overflows (x9 = −F²/r11), and bᵀAb does.
  const S root_max = std::sqrt(Lim<S>::max());
  EXPECT_EQ(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity(), zero, S(2) * root_max, out),
            Status::out_of_range);
  EXPECT_EQ(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity(),
                                           Vector3<S>::Constant(S(2) * root_max), S(1), out),
            Status::out_of_range);
  expect_same(out, sentinel_calibration<S>());
  EXPECT_FALSE(
      Calibration<S>::from_ellipsoid(Matrix3<S>::Identity() * max_pow<S>(0.7), zero, S(1)));
  // The other refusals keep their reasons.
  Matrix3<S> nan = Matrix3<S>::Identity();
  nan(0, 1) = nan(1, 0) = Lim<S>::quiet_NaN();
  EXPECT_EQ(Calibration<S>::from_ellipsoid(nan, zero, S(1), out), Status::non_finite_sample);
  EXPECT_EQ(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity(),
                                           Vector3<S>::Constant(Lim<S>::infinity()), S(1), out),
            Status::non_finite_sample);
  EXPECT_EQ(Calibration<S>::from_ellipsoid(-Matrix3<S>::Identity(), zero, S(1), out),
            Status::not_positive_definite);
  EXPECT_EQ(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity(), zero, S(0), out),
            Status::invalid_field_norm);
  expect_same(out, sentinel_calibration<S>());
}

TYPED_TEST(HostileCalibration, FromEllipsoidKeepsLargeAndSmallButRepresentableR) {
  using S = TypeParam;
  const Vector3<S> zero = Vector3<S>::Zero();
  for (const S c : {max_pow<S>(0.6), min_pow<S>(0.6)}) {
    Calibration<S> out = sentinel_calibration<S>();
    ASSERT_EQ(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity() * c, zero, S(1), out),
              Status::ok)
        << c;
    EXPECT_LE(test::rel_err(out.Cinv, Matrix3<S>(Matrix3<S>::Identity() * std::sqrt(c))),
              Tol<S>::rel);
    // And its unit-determinant form: C̄⁻¹' = I, F' = 1/√c.
    Calibration<S> unit = sentinel_calibration<S>();
    ASSERT_EQ(out.with_unit_determinant(unit), Status::ok) << c;
    EXPECT_LE(test::rel_err(unit.Cinv, Matrix3<S>::Identity()), 10 * Tol<S>::rel);
    EXPECT_NEAR(static_cast<double>(unit.field_norm) * std::sqrt(static_cast<double>(c)), 1.0,
                10 * Tol<S>::rel);
  }
  const S root_max = std::sqrt(Lim<S>::max());
  EXPECT_TRUE(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity(), zero, root_max / S(4)));
  EXPECT_TRUE(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity(),
                                             Vector3<S>::Constant(root_max / S(4)), S(1)));
  EXPECT_TRUE(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity() * max_pow<S>(0.6), zero,
                                             max_pow<S>(0.6)));
}

TYPED_TEST(HostileCalibration, EllipsoidFromParametersRefusesAnOverflowingR) {
  using S = TypeParam;
  const Vector9<S> x = ellipsoid_parameters<S>(Matrix3<S>::Identity(), Vector3<S>::Zero(), S(1));
  const Ellipsoid<S> before{sentinel33<S>(), sentinel3<S>()};
  Ellipsoid<S> e = before;
  // r11 = F²/d: F² overflows, or r11 falls below the smallest normal.
  EXPECT_EQ(ellipsoid_from_parameters(x, S(2) * std::sqrt(Lim<S>::max()), e), Status::out_of_range);
  EXPECT_EQ(ellipsoid_from_parameters(x, std::sqrt(Lim<S>::min()) / S(4), e), Status::out_of_range);
  EXPECT_EQ(e.R, before.R);
  EXPECT_EQ(e.b, before.b);
  // Neighbours: r11 = √max and r11 = 16 min are numbers.
  ASSERT_EQ(ellipsoid_from_parameters(x, max_pow<S>(0.25), e), Status::ok);
  EXPECT_TRUE(e.R.allFinite());
  EXPECT_GT(e.R(0, 0), S(0));
  ASSERT_EQ(ellipsoid_from_parameters(x, std::sqrt(Lim<S>::min()) * S(4), e), Status::ok);
  EXPECT_GE(e.R(0, 0), Lim<S>::min());
}

}  // namespace
}  // namespace magarray
