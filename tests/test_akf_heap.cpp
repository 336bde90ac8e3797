// Proves that the filter's hot paths never touch the heap: Eigen's runtime no-malloc check plus a global operator new counter.
//
// Eigen's check is an eigen_assert, compiled out with NDEBUG (Release), so eigen_assert is
// routed to a counter here, before Eigen is included. operator new is replaced for the whole
// program, which is why this test is an executable of its own.
#define EIGEN_RUNTIME_NO_MALLOC

#include <atomic>
#include <cstddef>
#include <cstdlib>
#include <new>

namespace heap_test {
std::atomic<long> eigen_assert_failures{0};
std::atomic<long> allocations{0};
std::atomic<bool> counting{false};
const char* last_eigen_assert = "";
inline void eigen_assert_failed(const char* what) {
  ++eigen_assert_failures;
  last_eigen_assert = what;
}
}  // namespace heap_test

#define eigen_assert(x)                                      \
  do {                                                       \
    if (!static_cast<bool>(x)) heap_test::eigen_assert_failed(#x); \
  } while (false)

#include <magarray/akf.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <Eigen/Dense>

#include <vector>

// --- Global allocation functions that count while heap_test::counting is set ---------
namespace {
void* counted_alloc(std::size_t n, std::size_t align) {
  if (heap_test::counting.load()) ++heap_test::allocations;
  if (n == 0) n = 1;
  void* p = nullptr;
  if (align <= alignof(std::max_align_t)) {
    p = std::malloc(n);
  } else {
    n = (n + align - 1) / align * align;
    p = std::aligned_alloc(align, n);
  }
  return p;
}
}  // namespace

// The replacements pair malloc with free by construction; GCC cannot see that.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif
void* operator new(std::size_t n) {
  if (void* p = counted_alloc(n, 0)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n) {
  if (void* p = counted_alloc(n, 0)) return p;
  throw std::bad_alloc();
}
void* operator new(std::size_t n, std::align_val_t a) {
  if (void* p = counted_alloc(n, static_cast<std::size_t>(a))) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n, std::align_val_t a) {
  if (void* p = counted_alloc(n, static_cast<std::size_t>(a))) return p;
  throw std::bad_alloc();
}
void* operator new(std::size_t n, const std::nothrow_t&) noexcept { return counted_alloc(n, 0); }
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept { return counted_alloc(n, 0); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }

namespace magarray {
namespace {

using test::Scalars;
using test::Source;

/// Counts heap use between construction and stop(): operator new calls and Eigen mallocs.
class NoHeapWindow {
 public:
  NoHeapWindow() {
    heap_test::allocations = 0;
    heap_test::eigen_assert_failures = 0;
    Eigen::internal::set_is_malloc_allowed(false);
    heap_test::counting = true;
  }
  ~NoHeapWindow() { stop(); }
  void stop() {
    heap_test::counting = false;
    Eigen::internal::set_is_malloc_allowed(true);
  }
  long allocations() const { return heap_test::allocations.load(); }
  long eigen_mallocs() const { return heap_test::eigen_assert_failures.load(); }
};

// The harness itself: both counters see a deliberate allocation.
TEST(AkfHeap, CountersCatchAllocations) {
  NoHeapWindow w;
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
  const Vector3<S> bad(std::numeric_limits<S>::quiet_NaN(), S(0), S(0));
  for (const auto& o : {test::akf_options<S>(run.F), paper}) {
    F f(o);
    F g(o);
    std::uint8_t blob[F::state_bytes];
    int failures = 0, calibrations = 0;
    double sink = 0;  // keeps the work observable
    NoHeapWindow w;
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
