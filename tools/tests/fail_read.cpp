// An LD_PRELOAD shim for the hostile-input tests: read(2) of the file whose path ends with
// $MAGARRAY_FAIL_READ_SUFFIX fails with EIO once $MAGARRAY_FAIL_READ_AFTER bytes of it have
// been read, as a disk with a bad sector would. Every other read is passed on.
#include <dlfcn.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>

namespace {

unsigned long long bytes_so_far = 0;

bool is_target(int fd) {
  const char* suffix = std::getenv("MAGARRAY_FAIL_READ_SUFFIX");
  if (suffix == nullptr || *suffix == '\0') return false;
  char link[64], path[4096];
  std::snprintf(link, sizeof link, "/proc/self/fd/%d", fd);
  const ssize_t n = ::readlink(link, path, sizeof path - 1);
  if (n <= 0) return false;
  path[n] = '\0';
  const std::size_t ls = std::strlen(suffix), lp = static_cast<std::size_t>(n);
  return lp >= ls && std::strcmp(path + lp - ls, suffix) == 0;
}

}  // namespace

extern "C" ssize_t read(int fd, void* buf, size_t count) {
  using Read = ssize_t (*)(int, void*, size_t);
  static Read real_read = reinterpret_cast<Read>(::dlsym(RTLD_NEXT, "read"));
  if (!is_target(fd)) return real_read(fd, buf, count);
  const char* after = std::getenv("MAGARRAY_FAIL_READ_AFTER");
  const unsigned long long limit = after ? std::strtoull(after, nullptr, 10) : 0;
  if (bytes_so_far >= limit) {
    errno = EIO;
    return -1;
  }
  if (count > limit - bytes_so_far) count = static_cast<size_t>(limit - bytes_so_far);
  const ssize_t got = real_read(fd, buf, count);
  if (got > 0) bytes_so_far += static_cast<unsigned long long>(got);
  return got;
}
