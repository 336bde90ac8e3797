// Axis maps (axes.hpp) and a calibration carried into another frame (Calibration::in_frame).
#include "test_util.hpp"

#include <magarray/axes.hpp>
#include <magarray/ellipsoid.hpp>

#include <gtest/gtest.h>

#include <array>
#include <vector>

namespace magarray::test {
namespace {

const Eigen::Vector3d right(1, 0, 0), forward(0, 1, 0), up(0, 0, 1);

/// Where each named convention's x, y, z point on the board (x right, y forward, z up), from
/// its definition: FRD's x is forward, its y right, its z down; and so on.
struct Named {
  AxisConvention c;
  Eigen::Vector3d x, y, z;
};
const Named named[] = {
    {AxisConvention::rfu, right, forward, up},  {AxisConvention::enu, right, forward, up},
    {AxisConvention::frd, forward, right, -up}, {AxisConvention::ned, forward, right, -up},
    {AxisConvention::flu, forward, -right, up},
};

TEST(AxisMap, NamedConventionsSendTheirAxesWhereTheirNamesSay) {
  for (const Named& n : named) {
    const Eigen::Matrix3d M = AxisMap::of(n.c).matrix<double>();
    EXPECT_EQ(M * Eigen::Vector3d::UnitX(), n.x) << name(n.c);
    EXPECT_EQ(M * Eigen::Vector3d::UnitY(), n.y) << name(n.c);
    EXPECT_EQ(M * Eigen::Vector3d::UnitZ(), n.z) << name(n.c);
    EXPECT_TRUE(AxisMap::of(n.c).is_rotation()) << name(n.c);
  }
  EXPECT_TRUE(AxisMap::of(AxisConvention::rfu).is_identity());
  EXPECT_FALSE(AxisMap::of(AxisConvention::frd).is_identity());
}

TEST(AxisMap, FromSourcesTakesEveryPermutationAndRefusesTheRest) {
  int maps = 0, rotations = 0;
  for (int a = -3; a <= 3; ++a)
    for (int b = -3; b <= 3; ++b)
      for (int c = -3; c <= 3; ++c) {
        const std::array<int, 3> s{{a, b, c}};
        AxisMap m = AxisMap::of(AxisConvention::flu);
        const AxisMap before = m;
        const bool permutation = a != 0 && b != 0 && c != 0 && std::abs(a) != std::abs(b) &&
                                 std::abs(a) != std::abs(c) && std::abs(b) != std::abs(c);
        const Status st = AxisMap::from_sources(s, m);
        if (!permutation) {
          EXPECT_EQ(st, Status::invalid_argument);
          EXPECT_EQ(m, before);  // untouched
          continue;
        }
        ASSERT_EQ(st, Status::ok);
        ++maps;
        for (std::size_t k = 0; k < 3; ++k) EXPECT_EQ(m.source(k), s[k]);
        const Eigen::Matrix3d M = m.matrix<double>();
        // Board axis k takes ±(log axis |s[k]|−1).
        for (int k = 0; k < 3; ++k) {
          Eigen::Vector3d v = Eigen::Vector3d::Zero();
          v(std::abs(s[static_cast<std::size_t>(k)]) - 1) = 1;
          EXPECT_EQ((M * v)(k), s[static_cast<std::size_t>(k)] < 0 ? -1 : 1);
        }
        EXPECT_EQ(m.determinant(), static_cast<int>(std::lround(M.determinant())));
        rotations += m.is_rotation() ? 1 : 0;
        EXPECT_EQ(m.inverse().matrix<double>(), M.transpose());
        EXPECT_TRUE(m.after(m.inverse()).is_identity());
        EXPECT_TRUE(m.inverse().after(m).is_identity());
      }
  EXPECT_EQ(maps, 48);       // 3! orders × 2³ signs
  EXPECT_EQ(rotations, 24);  // the cube's rotation group
}

TEST(AxisMap, AfterComposesAsTheMatricesMultiply) {
  const AxisMap frd = AxisMap::of(AxisConvention::frd);
  AxisMap odd;
  ASSERT_EQ(AxisMap::from_sources({{3, -1, -2}}, odd), Status::ok);
  EXPECT_EQ(frd.after(odd).matrix<double>(), frd.matrix<double>() * odd.matrix<double>());
  EXPECT_EQ(odd.after(frd).matrix<double>(), odd.matrix<double>() * frd.matrix<double>());
  // FLU to FRD through the board frame: x stays forward, y and z turn over.
  const AxisMap flu_to_frd = frd.inverse().after(AxisMap::of(AxisConvention::flu));
  EXPECT_EQ(flu_to_frd.matrix<double>(), Eigen::Vector3d(1, -1, -1).asDiagonal().toDenseMatrix());
}

template <class S>
class InFrame : public ::testing::Test {};
TYPED_TEST_SUITE(InFrame, Scalars);

/// A calibration with soft iron and a bias well off the axes.
template <class S>
Calibration<S> example(sim::NormalSampler& rng) {
  const Eigen::Matrix3d R = random_spd(rng, 1.6, 1.0);
  const Eigen::Vector3d b(37.0, -12.5, 80.25);
  return *Calibration<S>::from_ellipsoid(R.cast<S>(), b.cast<S>(), S(50));
}

/// Every signed permutation (48), then random rotations.
template <class S>
std::vector<Matrix3<S>> changes_of_axes(sim::NormalSampler& rng) {
  std::vector<Matrix3<S>> out;
  for (int a = -3; a <= 3; ++a)
    for (int b = -3; b <= 3; ++b)
      for (int c = -3; c <= 3; ++c) {
        AxisMap m;
        if (AxisMap::from_sources({{a, b, c}}, m) == Status::ok)
          out.push_back(m.template matrix<S>());
      }
  for (int k = 0; k < 12; ++k) out.push_back(random_rotation(rng).cast<S>());
  return out;
}

TYPED_TEST(InFrame, CommutesWithTheChangeOfAxes) {
  using S = TypeParam;
  sim::NormalSampler rng(7);
  const Calibration<S> cal = example<S>(rng);
  // The same calibration in another gauge: C̄⁻¹ turned by a rotation, not symmetric.
  Calibration<S> gauge = cal;
  gauge.Cinv = random_rotation(rng).cast<S>() * cal.Cinv;
  ASSERT_GT((gauge.Cinv - gauge.Cinv.transpose()).norm(), S(0.1));
  const std::vector<Matrix3<S>> changes = changes_of_axes<S>(rng);
  ASSERT_EQ(changes.size(), 60u);
  for (std::size_t trial = 0; trial < changes.size(); ++trial) {
    const Matrix3<S>& Q = changes[trial];
    const bool permutation = trial < 48;
    for (const Calibration<S>* c : {&cal, static_cast<const Calibration<S>*>(&gauge)}) {
      Calibration<S> out{};
      ASSERT_EQ(c->in_frame(Q, out), Status::ok) << trial;
      EXPECT_EQ(out.field_norm, c->field_norm);
      if (c == &cal) {
        // A symmetric root stays the symmetric root of R': exactly for a permutation.
        const S asym = (out.Cinv - out.Cinv.transpose()).cwiseAbs().maxCoeff();
        if (permutation)
          EXPECT_EQ(asym, S(0)) << trial;
        else
          EXPECT_LE(asym, Tol<S>::rel) << trial;
        EXPECT_LE((out.Cinv * out.Cinv - out.R).norm(), Tol<S>::rel * out.R.norm());
      }
      for (int k = 0; k < 10; ++k) {
        const Vector3<S> raw = (random_unit(rng) * 60.0 + Eigen::Vector3d(37, -12, 80)).cast<S>();
        const Vector3<S> want = Q * c->apply(raw);
        EXPECT_LE((out.apply(Q * raw) - want).norm(), Tol<S>::rel * S(50)) << trial;
      }
      // And back.
      const auto back = out.in_frame(Matrix3<S>(Q.transpose()));
      ASSERT_TRUE(back.has_value());
      EXPECT_LE((back->Cinv - c->Cinv).norm(), Tol<S>::rel);
      EXPECT_LE((back->b - c->b).norm(), Tol<S>::rel * c->b.norm());
    }
  }
}

TYPED_TEST(InFrame, RefusesWhatIsNotAChangeOfAxes) {
  using S = TypeParam;
  sim::NormalSampler rng(3);
  const Calibration<S> cal = example<S>(rng);
  const Calibration<S> sentinel =
      *Calibration<S>::from_ellipsoid(Matrix3<S>::Identity(), Vector3<S>::Constant(S(4)), S(2));
  Matrix3<S> scaled = Matrix3<S>::Identity() * S(1.001);
  Matrix3<S> sheared = Matrix3<S>::Identity();
  sheared(0, 1) = S(0.01);
  Matrix3<S> with_nan = Matrix3<S>::Identity();
  with_nan(2, 2) = std::numeric_limits<S>::quiet_NaN();
  for (const Matrix3<S>& Q : {scaled, sheared, with_nan, Matrix3<S>(Matrix3<S>::Zero())}) {
    Calibration<S> out = sentinel;
    EXPECT_EQ(cal.in_frame(Q, out), Status::invalid_argument);
    EXPECT_EQ(out.b, sentinel.b);  // untouched
    EXPECT_EQ(out.field_norm, sentinel.field_norm);
    EXPECT_FALSE(cal.in_frame(Q).has_value());
  }
  // A mirror image is orthogonal: it is a change of axes too (of a left-handed log).
  EXPECT_TRUE(cal.in_frame(Matrix3<S>(Vector3<S>(1, 1, -1).asDiagonal())).has_value());
}

}  // namespace
}  // namespace magarray::test
