// Shared helpers of magarray's libFuzzer targets: a checked invariant, a byte reader, in-memory
// files.
#pragma once

#include <sys/mman.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <limits>
#include <string>
#include <type_traits>
#include <typeinfo>

namespace magarray::fuzz {

/// A violated invariant is a finding: say which and where, then abort, so that
/// libFuzzer stops and writes the input that caused it (crash-<sha1>).
[[noreturn]] inline void finding(const char* what, const char* file, int line) {
  std::fprintf(stderr, "magarray fuzz finding: invariant '%s' violated at %s:%d\n", what, file,
               line);
  std::fflush(stderr);
  std::abort();
}

#define MAGARRAY_FUZZ_CHECK(cond)                                      \
  do {                                                                 \
    if (!(cond)) ::magarray::fuzz::finding(#cond, __FILE__, __LINE__); \
  } while (0)

/// Runs f. The code under test reports bad input by exceptions it handles itself (the
/// command-line program's InputError, caught by each harness); any exception that gets
/// out of f is a finding: the program would report bad input as a system failure.
template <class F>
void expect_only_input_errors(F&& f) {
  try {
    f();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "magarray fuzz finding: uncaught %s: %s\n", typeid(e).name(), e.what());
    std::fflush(stderr);
    std::abort();
  }
}

/// MAGARRAY_FUZZ_VERBOSE=1 makes the targets print one summary line per input (to check
/// that a seed reaches the states it was written for).
inline bool verbose() {
  static const bool v = [] {
    const char* e = std::getenv("MAGARRAY_FUZZ_VERBOSE");
    return e && *e && *e != '0';
  }();
  return v;
}

/// Reads the fuzz input front to back. Past the end every read yields zero bytes,
/// so any input, however short, decodes to something.
class Bytes {
 public:
  Bytes(const std::uint8_t* data, std::size_t size) : p_(data), n_(size) {}

  std::size_t left() const { return n_ - i_; }
  bool empty() const { return i_ >= n_; }

  std::uint8_t u8() { return i_ < n_ ? p_[i_++] : std::uint8_t{0}; }

  /// sizeof(T) bytes as T (native byte order), zero-filled past the end.
  template <class T>
  T raw() {
    static_assert(std::is_trivially_copyable_v<T>);
    unsigned char buf[sizeof(T)] = {};
    const std::size_t k = left() < sizeof(T) ? left() : sizeof(T);
    if (k) std::memcpy(buf, p_ + i_, k);
    i_ += k;
    T v;
    std::memcpy(&v, buf, sizeof(T));
    return v;
  }

  /// Up to n bytes, as a pointer into the input; `got` is how many there were.
  const std::uint8_t* take(std::size_t n, std::size_t& got) {
    got = left() < n ? left() : n;
    const std::uint8_t* q = p_ + i_;
    i_ += got;
    return q;
  }

 private:
  const std::uint8_t* p_;
  std::size_t n_;
  std::size_t i_ = 0;
};

/// An anonymous in-memory file (memfd) that code taking a path can open as
/// /proc/self/fd/N: the readers under test get real files and nothing touches the disk.
class MemFile {
 public:
  explicit MemFile(const char* name) : fd_(::memfd_create(name, 0)) {
    if (fd_ < 0) {
      std::perror("memfd_create");
      std::abort();
    }
    path_ = "/proc/self/fd/" + std::to_string(fd_);
  }
  MemFile(const MemFile&) = delete;
  MemFile& operator=(const MemFile&) = delete;
  ~MemFile() { ::close(fd_); }

  /// Replaces the file's content.
  void write(const void* data, std::size_t size) {
    if (::ftruncate(fd_, 0) != 0) std::abort();
    std::size_t done = 0;
    const auto* p = static_cast<const char*>(data);
    while (done < size) {
      const ssize_t w = ::pwrite(fd_, p + done, size - done, static_cast<off_t>(done));
      if (w <= 0) std::abort();
      done += static_cast<std::size_t>(w);
    }
  }
  const std::string& path() const { return path_; }

 private:
  int fd_;
  std::string path_;
};

/// max |v_i| of a vector-like, NaN treated as infinite.
template <class V>
double max_abs(const V& v) {
  double m = 0;
  for (int i = 0; i < v.size(); ++i) {
    const double a = std::fabs(static_cast<double>(v(i)));
    if (!(a <= m)) m = std::isnan(a) ? std::numeric_limits<double>::infinity() : a;
  }
  return m;
}

}  // namespace magarray::fuzz
