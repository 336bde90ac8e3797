// Heap-use counters for the allocation-free tests: Eigen's runtime no-malloc check routed to a
// counter, and global operator new/delete replacements that count while asked to.
//
// Include it first, before anything that includes Eigen (Eigen's check is an eigen_assert,
// compiled out with NDEBUG, so eigen_assert is redefined here), and in one translation unit
// of the executable only: it defines the program's operator new.
#pragma once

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

#define eigen_assert(x)                                            \
  do {                                                             \
    if (!static_cast<bool>(x)) heap_test::eigen_assert_failed(#x); \
  } while (false)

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

// --- The window the tests watch: Eigen is included only now, after its check is routed ---
#include <Eigen/Core>

namespace heap_test {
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
}  // namespace heap_test
