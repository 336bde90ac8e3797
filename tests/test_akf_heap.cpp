// Proves that the filter's hot paths never touch the heap: Eigen's runtime no-malloc check plus a
// global operator new counter.
//
// Eigen's check is an eigen_assert, compiled out with NDEBUG (Release), so eigen_assert is
// routed to a counter here, before Eigen is included. operator new is replaced for the whole
// program, which is why this test shares an executable only with test_conformance.cpp.
#include "heap_counter.hpp"  // first: before Eigen

#include <magarray/akf.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <Eigen/Dense>

#include <vector>

namespace magarray {
namespace {

using test::Scalars;
using test::Source;

// The harness itself: both counters see a deliberate allocation.
TEST(AkfHeap, CountersCatchAllocations) {
  heap_test::NoHeapWindow w;
  Eigen::MatrixXd m(12, 12);  // Eigen's aligned_malloc, then operator new below
  m.setZero();
  auto* v = new std::vector<int>(100);
  w.stop();
  delete v;
  EXPECT_GE(w.eigen_mallocs(), 1);
  EXPECT_GE(w.allocations(), 2);
}

template <class S>
class AkfHeapTest : public ::testing::Test {};
TYPED_TEST_SUITE(AkfHeapTest, Scalars);

TYPED_TEST(AkfHeapTest, HotPathsDoNotAllocate) {
  using S = TypeParam;
  using F = AdaptiveKalmanFilter<S>;
  const auto run = test::paper_run<S>(1, 3000, Source::array);
  auto paper = test::akf_options<S>(run.F);
  paper.lambda_recursion = LambdaRecursion::paper_eq21;
  paper.forgetting = S(0.999);
  auto forgetful = test::akf_options<S>(run.F);  // the information form, weighted sums
  forgetful.forgetting = S(0.999);
  const Vector3<S> bad(std::numeric_limits<S>::quiet_NaN(), S(0), S(0));
  for (const auto& o : {test::akf_options<S>(run.F), paper, forgetful}) {
    F f(o);
    F g(o);
    std::uint8_t blob[F::state_bytes];
    int failures = 0, calibrations = 0;
    double sink = 0;  // keeps the work observable
    heap_test::NoHeapWindow w;
    for (const auto& m : run.samples) {
      if (f.update(m) != Status::ok) ++failures;
      if (f.update(bad) != Status::non_finite_sample) ++failures;
      const auto cal = f.calibration();
      if (cal) {
        ++calibrations;
        sink += static_cast<double>(cal->apply(m).norm());
      }
    }
    sink += static_cast<double>(f.x().norm() + f.P().norm() + f.lambda() + f.normalized_P().norm());
    const auto Cb = f.bias_covariance();
    const auto CR = f.R_covariance();
    if (Cb && CR) sink += static_cast<double>(Cb->trace() + CR->trace());
    if (f.save(blob, sizeof blob) != Status::ok) ++failures;
    if (g.restore(blob, sizeof blob) != Status::ok) ++failures;
    f.reset();
    w.stop();
    EXPECT_EQ(w.allocations(), 0);
    EXPECT_EQ(w.eigen_mallocs(), 0) << heap_test::last_eigen_assert;
    EXPECT_EQ(failures, 0);
    // Both paths of calibration() ran: empty while the yaw has turned too little to
    // determine the ellipsoid (weak_excitation, about the first quarter of the run).
    EXPECT_GT(calibrations, 2000);
    EXPECT_LT(calibrations, 3000);
    EXPECT_TRUE(Cb && CR);
    EXPECT_TRUE(std::isfinite(sink));
    ASSERT_TRUE(g.calibration().has_value());
  }
}

}  // namespace
}  // namespace magarray
