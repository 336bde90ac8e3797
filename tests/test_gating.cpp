// Sample gates (saturation, innovation outliers), refusal counts and the weak-excitation refusal.
#include <magarray/akf.hpp>
#include <magarray/consistent.hpp>
#include <magarray/excitation.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <cstdio>
#include <cstring>
#include <limits>
#include <vector>

namespace magarray {
namespace {

using test::Source;

template <class S>
class GatingTest : public ::testing::Test {};
TYPED_TEST_SUITE(GatingTest, test::Scalars);

using test::Filter;
using test::same_estimate;

template <class S>
typename ConsistentEstimator<S>::Options consistent_options(double F) {
  typename ConsistentEstimator<S>::Options o;
  o.field_norm = static_cast<S>(F);
  return o;
}

// The promises both estimators share (saturation refused and counted, state untouched by
// a refusal, weak motion refused) are checked in test_conformance.cpp.

// One spike of 100x the field does not move the AKF estimate at all (both recursions),
// and the filter ends bit-identical to one that never saw the spikes. The excursion gate
// refuses it: on the paper's slow yaw, some directions of x̂ are still uncertain and a far
// sample's predicted innovation variance h P hᵀ is too large for the χ² gate.
TYPED_TEST(GatingTest, SpikesFailTheInnovationGate) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(4, 3000, Source::array);
  for (LambdaRecursion mode : {LambdaRecursion::noise_variance, LambdaRecursion::paper_eq21}) {
    auto o = test::akf_options<S>(run.F);
    o.lambda_recursion = mode;
    Filter<S> f(o), clean(o);
    int spikes = 0;
    for (std::size_t k = 0; k < run.samples.size(); ++k) {
      ASSERT_EQ(clean.update(run.samples[k]), Status::ok) << k;
      ASSERT_EQ(f.update(run.samples[k]), Status::ok) << k;
      if (k >= 200 && k % 250 == 0) {
        const Vector3<S> spike = S(100) * run.samples[k];  // 100x the field, same direction
        EXPECT_EQ(f.update(spike), Status::outlier) << k;
        EXPECT_TRUE(same_estimate(f, clean)) << k;
        ++spikes;
      }
    }
    EXPECT_EQ(f.rejections().outlier, static_cast<std::uint64_t>(spikes));
    EXPECT_EQ(f.rejections().consecutive_outliers, 0u);
    EXPECT_EQ(test::state_blob(f), test::state_blob(clean));
    // Without the gates the same spikes wreck the estimate (the gates are what protect it).
    o.outlier_gate = S(0);
    o.max_excursion = S(0);
    Filter<S> open(o);
    for (std::size_t k = 0; k < run.samples.size(); ++k) {
      ASSERT_EQ(open.update(run.samples[k]), Status::ok);
      if (k >= 200 && k % 250 == 0) (void)open.update(S(100) * run.samples[k]);
    }
    const auto gated = f.calibration();
    ASSERT_TRUE(gated.has_value());
    EXPECT_LT(error_R(Eigen::Matrix3d(gated->R.template cast<double>()), run.R), 0.01);
    const auto ungated = open.calibration();
    if (ungated) {
      EXPECT_GT(error_R(Eigen::Matrix3d(ungated->R.template cast<double>()), run.R), 0.1);
    }
  }
}

// Once x̂ is well determined (full-sphere motion) the χ² gate refuses a reading 10% off
// the field magnitude (about 50σ of the innovation), which the excursion gate lets by.
TYPED_TEST(GatingTest, ChiSquareGateRefusesModerateOutliers) {
  using S = TypeParam;
  const auto run = test::scenario_run<S>(sim::full_sphere_params(3000, 3), Source::sensor1);
  Filter<S> f(test::akf_options<S>(run.F)), clean(test::akf_options<S>(run.F));
  int bad = 0;
  for (std::size_t k = 0; k < run.samples.size(); ++k) {
    ASSERT_EQ(clean.update(run.samples[k]), Status::ok) << k;
    ASSERT_EQ(f.update(run.samples[k]), Status::ok) << k;
    if (k >= 1000 && k % 100 == 0) {
      const auto cal = f.calibration();
      ASSERT_TRUE(cal.has_value());
      // 10% more field along the calibrated direction of this sample, mapped back to raw.
      const Vector3<S> z = cal->apply(run.samples[k]);
      const Matrix3<S> C = cal->Cinv.inverse();
      const Vector3<S> off = C * (S(1.1) * z) + cal->b;
      EXPECT_EQ(f.update(off), Status::outlier) << k;
      EXPECT_TRUE(same_estimate(f, clean)) << k;
      ++bad;
    }
  }
  EXPECT_EQ(f.rejections().outlier, static_cast<std::uint64_t>(bad));
  EXPECT_EQ(test::state_blob(f), test::state_blob(clean));
}

// A spike before the gate has its degrees of freedom is not judged (Λ is not known yet).
TYPED_TEST(GatingTest, GateWaitsForLambdaDegreesOfFreedom) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(5, 100, Source::array);
  auto o = test::akf_options<S>(run.F);
  o.outlier_gate_dof = S(1e9);  // never reached
  o.max_excursion = S(0);       // off
  Filter<S> f(o);
  for (std::size_t k = 0; k < 60; ++k) ASSERT_EQ(f.update(run.samples[k]), Status::ok);
  EXPECT_EQ(f.update(S(100) * run.samples[60]), Status::ok);
  EXPECT_EQ(f.rejections().outlier, 0u);
}

TYPED_TEST(GatingTest, InvalidGateOptionsAreRefused) {
  using S = TypeParam;
  auto o = test::akf_options<S>(491.682);
  o.sensor_range = S(-1);
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  o = test::akf_options<S>(491.682);
  o.outlier_gate = std::numeric_limits<S>::quiet_NaN();
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  o = test::akf_options<S>(491.682);
  o.excitation.min_least_spread = S(-0.1);
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  auto co = consistent_options<S>(491.682);
  co.sensor_range = std::numeric_limits<S>::infinity();
  ConsistentEstimator<S> c(co);
  const auto run = test::paper_run<S>(1, 100, Source::array);
  for (const auto& m : run.samples) (void)c.add(m);
  typename ConsistentEstimator<S>::Summary sol;
  EXPECT_EQ(c.solve(sol), Status::invalid_argument);
}

// Inputs found by fuzzing: each used to leave an accepted state that restore() refused.
TYPED_TEST(GatingTest, ExtremeInputsNeverLeaveAnUnrestorableState) {
  using S = TypeParam;
  // Options whose P̃₀ = P₀/Λ₀ overflows are refused up front.
  auto o = test::akf_options<S>(1.0);
  o.initial_lambda = std::numeric_limits<S>::min();
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  // A sample so far out that ‖P̃hᵀ‖² overflows in the U-D form: refused there; the
  // information form's sums hold it (its accumulator widens its frame). Either way the
  // filter stays restorable.
  const S far = std::is_same_v<S, float> ? S(2e8) : S(1e78);
  for (AkfForm form : {AkfForm::ud, AkfForm::information})
    for (S excursion : {S(8), S(0)}) {
      o = test::akf_options<S>(1000.0);
      o.max_excursion = excursion;
      o.form = form;
      Filter<S> f(o), g(o);
      ASSERT_EQ(f.update(Vector3<S>(0, 0, 0)), Status::ok);
      const Status st = f.update(Vector3<S>(0, far, 0));
      const bool refused = st == Status::outlier || st == Status::out_of_range;
      EXPECT_TRUE(refused ||
                  (form == AkfForm::information && excursion == S(0) && st == Status::ok))
          << to_string(st);
      EXPECT_EQ(g.restore(test::state_blob(f).data(), Filter<S>::state_bytes), Status::ok);
    }
  // Strong forgetting drives 1/p̃₀ to 0: still a state restore() accepts.
  o = test::akf_options<S>(491.682);
  o.forgetting = S(0.3);
  Filter<S> f(o), g(o);
  const auto run = test::paper_run<S>(2, 2000, Source::array);
  for (const auto& m : run.samples) (void)f.update(m);
  EXPECT_EQ(g.restore(test::state_blob(f).data(), Filter<S>::state_bytes), Status::ok);
  // Consistent estimator: a frame refit that would overflow the sums keeps the old frame.
  const S big = std::is_same_v<S, float> ? S(1e12) : S(1e145);
  ConsistentEstimator<S> c(consistent_options<S>(1.0));
  for (int k = 0; k < 40; ++k) (void)c.add(Vector3<S>(S(k % 7 - 3), S(k % 5 - 2), big));
  EXPECT_TRUE(c.moments().sums.allFinite());
}

// The least-spread axis says which rotation is missing: for a flat rotation the samples
// lie in the plane C̄ (board xy) + b̄, whose normal is C̄⁻ᵀ z in the raw frame. The AKF
// and the consistent estimator agree on the figure.
TYPED_TEST(GatingTest, LeastSpreadAxisNamesTheMissingRotation) {
  using S = TypeParam;
  const double tol = std::is_same_v<S, float> ? 1e-3 : 1e-9;
  const auto run = test::motion_run<S>(0, 1);
  Filter<S> f(test::akf_options<S>(run.F));
  ConsistentEstimator<S> c(consistent_options<S>(run.F));
  ASSERT_EQ(test::feed(f, run.samples), Status::ok);
  ASSERT_EQ(test::feed(c, run.samples), Status::ok);
  const Excitation<S> ea = f.excitation(), ec = c.excitation();
  EXPECT_NEAR(static_cast<double>(ec.least_spread()), static_cast<double>(ea.least_spread()), tol);
  sim::ScenarioParams p;
  p.seed = 1;
  p.samples = 3000;
  p.tilt_amplitude_deg = 0;
  const Eigen::Matrix3d C = sim::Scenario<double, 32>(p).truth().C_bar;
  const Eigen::Vector3d n = (C.inverse().transpose() * Eigen::Vector3d::UnitZ()).normalized();
  EXPECT_GT(std::abs(n.dot(ea.least_axis.template cast<double>())), 0.999);
  EXPECT_GT(std::abs(n.dot(ec.least_axis.template cast<double>())), 0.999);
}

// A full-sphere rotation is close to a uniformly covered sphere.
TYPED_TEST(GatingTest, FullSphereExcitationAndCoverage) {
  using S = TypeParam;
  const auto run = test::scenario_run<S>(sim::full_sphere_params(3000, 2), Source::array);
  Filter<S> f(test::akf_options<S>(run.F));
  ASSERT_EQ(test::feed(f, run.samples), Status::ok);
  const Excitation<S> e = f.excitation();
  EXPECT_GT(static_cast<double>(e.least_spread()), 0.4);
  EXPECT_GT(static_cast<double>(e.completeness()), 0.7);
  const auto cal = f.calibration();
  ASSERT_TRUE(cal.has_value());
  DirectionCoverage full, paper;
  for (const auto& m : run.samples) EXPECT_TRUE(full.add(Vector3<S>(cal->apply(m))));
  const auto p = test::paper_run<S>(1, 3000, Source::array);
  for (const auto& m : p.samples) paper.add(Vector3<S>(cal->apply(m)));
  std::printf("coverage of 288 bins: full sphere (3000 samples) %.3f, paper (3000) %.3f\n",
              full.share(), paper.share());
  EXPECT_GT(full.share(), 0.8);
  EXPECT_LT(paper.share(), 0.6 * full.share());
  EXPECT_GT(paper.visited_bins(), 0);
}

TEST(DirectionCoverage, BinsAreEqualAreaAndInvalidVectorsAreIgnored) {
  DirectionCoverage c;
  EXPECT_FALSE(c.add(Eigen::Vector3d(Eigen::Vector3d::Zero())));
  EXPECT_FALSE(c.add(Eigen::Vector3d(std::numeric_limits<double>::quiet_NaN(), 0, 1)));
  EXPECT_EQ(c.visited_bins(), 0);
  // Poles and the −180° seam land in the first and last band/sector, never outside.
  EXPECT_EQ(DirectionCoverage::bin(Eigen::Vector3d(0, 0, -1)) / DirectionCoverage::sectors, 0);
  EXPECT_EQ(DirectionCoverage::bin(Eigen::Vector3d(0, 0, 1)) / DirectionCoverage::sectors,
            DirectionCoverage::bands - 1);
  EXPECT_EQ(DirectionCoverage::bin(Eigen::Vector3d(-1, 0, 0)) % DirectionCoverage::sectors,
            DirectionCoverage::sectors - 1);
  // Uniform directions fill every bin about equally (equal areas).
  sim::NormalSampler rng(7);
  std::vector<int> hits(DirectionCoverage::bins, 0);
  const int n = 288000;
  for (int k = 0; k < n; ++k) {
    const Eigen::Vector3d d(rng(), rng(), rng());
    const int b = DirectionCoverage::bin(d);
    ASSERT_GE(b, 0);
    ++hits[static_cast<std::size_t>(b)];
    c.add(d);
  }
  EXPECT_DOUBLE_EQ(c.share(), 1.0);
  for (int h : hits) EXPECT_NEAR(h, n / DirectionCoverage::bins, 5 * std::sqrt(1000.0));
}

}  // namespace
}  // namespace magarray
