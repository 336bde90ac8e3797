// Tests of the 9-parameter ellipsoid model, its inverse, Calibration and the symmetric root.
#include <magarray/ellipsoid.hpp>
#include <magarray/factorization.hpp>

#include "test_util.hpp"

#include <limits>

namespace magarray {
namespace {

using test::Scalars;
using test::Tol;

template <class S>
class EllipsoidTest : public ::testing::Test {};
TYPED_TEST_SUITE(EllipsoidTest, Scalars);

TYPED_TEST(EllipsoidTest, RoundTripRandomSpd) {
  using S = TypeParam;
  sim::NormalSampler rng(42);
  for (int trial = 0; trial < 500; ++trial) {
    const Eigen::Matrix3d Rd = test::random_spd(rng, 100.0, 0.5 + rng.uniform());
    const double F = 0.5 + rng.uniform();
    // The centre lies up to 4 ellipsoid radii from the origin ((bᵀRb)^½ ≤ 4F),
    // beyond the paper's ~3.4: x9 = bᵀAb − F²/r11 cancels by about bᵀRb/F², so
    // this bound is what keeps float at 1e-4 (the estimators centre their data).
    const Eigen::Vector3d bd =
        4.0 * rng.uniform() * F * *symmetric_root_inverse(Rd) * test::random_unit(rng);
    const Matrix3<S> R = Rd.cast<S>();
    const Vector3<S> b = bd.cast<S>();
    const Vector9<S> x = ellipsoid_parameters(R, b, static_cast<S>(F));
    const auto e = ellipsoid_from_parameters(x, static_cast<S>(F));
    ASSERT_TRUE(e.has_value()) << "trial " << trial;
    EXPECT_LE(test::rel_err(e->R, R), Tol<S>::rel) << "trial " << trial;
    EXPECT_LE(test::rel_err(e->b, b), Tol<S>::rel) << "trial " << trial;
  }
}

TYPED_TEST(EllipsoidTest, NoiseFreePointsSatisfyLinearModel) {
  using S = TypeParam;
  sim::NormalSampler rng(7);
  for (int trial = 0; trial < 50; ++trial) {
    const Eigen::Matrix3d R = test::random_spd(rng, 100.0);
    const Eigen::Vector3d b(rng(), rng(), rng());
    const double F = 1.0;
    // Points on the ellipsoid: m = b + F C u with C = R^{-1/2}, so (m-b)ᵀR(m-b) = F².
    const Eigen::Matrix3d C = *symmetric_root_inverse(R);
    const Vector9<S> x = ellipsoid_parameters<S>(R.cast<S>(), b.cast<S>(), S(1));
    for (int k = 0; k < 20; ++k) {
      const Vector3<S> m = (b + F * C * test::random_unit(rng)).cast<S>();
      const RowVector9<S> h = regressor(m);
      const S y = target(m);
      const S scale = std::max(std::abs(y), (h.cwiseProduct(x.transpose())).cwiseAbs().sum());
      EXPECT_LE(std::abs(h.dot(x.transpose()) - y), Tol<S>::rel * scale);
    }
  }
}

TYPED_TEST(EllipsoidTest, SymmetricRootIsSymmetricAndSquaresToR) {
  using S = TypeParam;
  sim::NormalSampler rng(3);
  for (int trial = 0; trial < 200; ++trial) {
    const Matrix3<S> R = test::random_spd(rng, 100.0).cast<S>();
    const auto Cinv = symmetric_root(R);
    ASSERT_TRUE(Cinv.has_value());
    EXPECT_EQ((*Cinv - Cinv->transpose()).cwiseAbs().maxCoeff(), S(0));
    EXPECT_LE(test::rel_err(Matrix3<S>(Cinv->transpose() * *Cinv), R), Tol<S>::rel);
    const auto C = symmetric_root_inverse(R);
    ASSERT_TRUE(C.has_value());
    EXPECT_LE(test::rel_err(Matrix3<S>((*C * C->transpose()).inverse()), R), 10 * Tol<S>::rel);
  }
}

TYPED_TEST(EllipsoidTest, CalibrationMapsEllipsoidToSphereOfRadiusF) {
  using S = TypeParam;
  sim::NormalSampler rng(11);
  const Eigen::Matrix3d R = test::random_spd(rng, 50.0, 2.0);
  const Eigen::Vector3d b(rng(), rng(), rng());
  const double F = 491.682;
  // In raw units R ~ 1/F² scale would be realistic; here R is dimensionless and F sets |m|.
  const auto cal = Calibration<S>::from_ellipsoid(R.cast<S>(), b.cast<S>(), static_cast<S>(F));
  ASSERT_TRUE(cal.has_value());
  const Eigen::Matrix3d C = *symmetric_root_inverse(R);
  for (int k = 0; k < 100; ++k) {
    const Eigen::Vector3d raw = b + F * C * test::random_unit(rng);
    const Vector3<S> m = cal->apply(raw.cast<S>());
    EXPECT_NEAR(static_cast<double>(m.norm()) / F, 1.0, 10 * Tol<S>::rel);
  }
  // Round trip through x keeps the calibration.
  const auto cal2 = Calibration<S>::from_parameters(cal->parameters(), cal->field_norm);
  ASSERT_TRUE(cal2.has_value());
  EXPECT_LE(test::rel_err(cal2->R, cal->R), Tol<S>::rel);
  EXPECT_LE(test::rel_err(cal2->Cinv, cal->Cinv), Tol<S>::rel);
}

TYPED_TEST(EllipsoidTest, FieldNormRescalingKeepsTheMap) {
  using S = TypeParam;
  sim::NormalSampler rng(5);
  const auto cal = Calibration<S>::from_ellipsoid(test::random_spd(rng, 10.0).cast<S>(),
                                                  Vector3<S>(S(0.1), S(-0.2), S(0.3)), S(2));
  ASSERT_TRUE(cal.has_value());
  Calibration<S> u{};
  ASSERT_EQ(cal->with_unit_determinant(u), Status::ok);
  EXPECT_NEAR(static_cast<double>(u.Cinv.determinant()), 1.0, 10 * Tol<S>::rel);
  const Vector3<S> raw(S(1), S(2), S(-1));
  // Same direction, magnitude scaled by F'/F.
  EXPECT_LE(
      test::rel_err(Vector3<S>(u.apply(raw) * (cal->field_norm / u.field_norm)), cal->apply(raw)),
      10 * Tol<S>::rel);
  // x(R, b, F) is invariant to the trade between R and F².
  EXPECT_LE(test::rel_err(u.parameters(), cal->parameters()), 100 * Tol<S>::rel);
}

TYPED_TEST(EllipsoidTest, RefusesNonPositiveDefiniteR) {
  using S = TypeParam;
  Matrix3<S> R = Matrix3<S>::Identity();
  R(2, 2) = S(-0.5);
  EXPECT_FALSE(symmetric_root(R).has_value());
  EXPECT_FALSE(Calibration<S>::from_ellipsoid(R, Vector3<S>::Zero(), S(1)).has_value());
  R(2, 2) = S(0);  // semi-definite
  EXPECT_FALSE(symmetric_root(R).has_value());
  Matrix3<S> asym = Matrix3<S>::Identity();
  asym(0, 1) = S(0.5);
  EXPECT_FALSE(symmetric_root(asym).has_value());
  Matrix3<S> nan = Matrix3<S>::Identity();
  nan(1, 1) = std::numeric_limits<S>::quiet_NaN();
  EXPECT_FALSE(symmetric_root(nan).has_value());
}

TYPED_TEST(EllipsoidTest, RefusesParametersOfNoEllipsoid) {
  using S = TypeParam;
  const Vector9<S> good =
      ellipsoid_parameters<S>(Matrix3<S>::Identity(), Vector3<S>(S(0.1), S(0), S(0)), S(1));
  Ellipsoid<S> e{Matrix3<S>::Identity(), Vector3<S>::Constant(S(7))};
  const Ellipsoid<S> before = e;
  // A hyperboloid: A22 < 0.
  Vector9<S> x = good;
  x(0) = S(-1);
  EXPECT_EQ(ellipsoid_from_parameters(x, S(1), e), Status::not_positive_definite);
  // Imaginary ellipsoid: r11 <= 0.
  x = good;
  x(8) = S(10);
  EXPECT_EQ(ellipsoid_from_parameters(x, S(1), e), Status::not_positive_definite);
  // Non-finite parameters.
  x = good;
  x(3) = std::numeric_limits<S>::infinity();
  EXPECT_EQ(ellipsoid_from_parameters(x, S(1), e), Status::non_finite_sample);
  // The output is left untouched by each refusal.
  EXPECT_EQ(e.b, before.b);
  EXPECT_EQ(e.R, before.R);
}

TYPED_TEST(EllipsoidTest, RefusesBadFieldNorm) {
  using S = TypeParam;
  const Vector9<S> x = ellipsoid_parameters<S>(Matrix3<S>::Identity(), Vector3<S>::Zero(), S(1));
  Ellipsoid<S> e;
  for (S F :
       {S(0), S(-1), std::numeric_limits<S>::quiet_NaN(), std::numeric_limits<S>::infinity()}) {
    EXPECT_EQ(ellipsoid_from_parameters(x, F, e), Status::invalid_field_norm);
    EXPECT_FALSE(Calibration<S>::from_parameters(x, F).has_value());
    EXPECT_FALSE(Calibration<S>::from_ellipsoid(Matrix3<S>::Identity(), Vector3<S>::Zero(), F));
  }
}

TYPED_TEST(EllipsoidTest, PolarRotationIsClosestRotation) {
  using S = TypeParam;
  sim::NormalSampler rng(9);
  const Eigen::Matrix3d Q = test::random_rotation(rng);
  const Eigen::Matrix3d P = test::random_spd(rng, 5.0);
  const Matrix3<S> got = polar_rotation<S>((Q * P).cast<S>());
  EXPECT_LE(test::rel_err(got, Q.cast<S>()), 10 * Tol<S>::rel);
  EXPECT_NEAR(static_cast<double>(got.determinant()), 1.0, 10 * Tol<S>::rel);
}

}  // namespace
}  // namespace magarray
