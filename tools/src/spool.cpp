// The temporary record file (see spool.hpp).
#include "spool.hpp"

#include "errors.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdlib>
#include <cstring>

namespace magarray::tool {

namespace {

constexpr std::size_t buffer_bytes = std::size_t{1} << 20;

}  // namespace

Spool::Spool(std::size_t width) : width_(std::max<std::size_t>(width, 1)) {
  const char* t = std::getenv("TMPDIR");
  dir_ = t && *t ? t : "/tmp";
#ifdef O_TMPFILE
  fd_ = ::open(dir_.c_str(), O_TMPFILE | O_RDWR | O_CLOEXEC, 0600);
#endif
  if (fd_ < 0) {  // a file system without O_TMPFILE: a named file, unlinked at once
    std::string tmpl = dir_ + "/magarray-spool.XXXXXX";
    std::vector<char> name(tmpl.begin(), tmpl.end());
    name.push_back('\0');
    fd_ = ::mkstemp(name.data());
    if (fd_ >= 0) ::unlink(name.data());
  }
  if (fd_ < 0) fail("cannot create a temporary file");
  // Whole records per buffer, so that next() never straddles two reads.
  const std::size_t per = std::max<std::size_t>(1, buffer_bytes / sizeof(double) / width_);
  buf_.resize(per * width_);
}

Spool::~Spool() {
  if (fd_ >= 0) ::close(fd_);
}

void Spool::fail(const char* what) const {
  throw SystemError(std::string(what) + " in " + dir_ +
                    " (set TMPDIR to another directory): " + std::strerror(errno));
}

void Spool::flush() {
  const char* p = reinterpret_cast<const char*>(buf_.data());
  std::size_t left = used_ * sizeof(double);
  while (left > 0) {
    const ssize_t n = ::write(fd_, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) fail("cannot spool the input to a temporary file");
    p += n;
    left -= static_cast<std::size_t>(n);
  }
  used_ = 0;
}

void Spool::append(const double* record) {
  if (used_ + width_ > buf_.size()) flush();
  std::copy(record, record + width_, buf_.data() + used_);
  used_ += width_;
  ++records_;
}

void Spool::rewind() {
  if (!reading_) {
    flush();
    reading_ = true;
  }
  if (::lseek(fd_, 0, SEEK_SET) != 0) fail("cannot read back the temporary file");
  used_ = pos_ = 0;
  read_ = 0;
}

const double* Spool::next() {
  if (read_ == records_) return nullptr;
  if (pos_ == used_) {
    const std::uint64_t left = (records_ - read_) * width_;
    const std::size_t want = static_cast<std::size_t>(std::min<std::uint64_t>(buf_.size(), left));
    char* p = reinterpret_cast<char*>(buf_.data());
    std::size_t got = 0;
    while (got < want * sizeof(double)) {
      const ssize_t n = ::read(fd_, p + got, want * sizeof(double) - got);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) fail("cannot read back the temporary file");
      got += static_cast<std::size_t>(n);
    }
    used_ = want;
    pos_ = 0;
  }
  const double* r = buf_.data() + pos_;
  pos_ += width_;
  ++read_;
  return r;
}

}  // namespace magarray::tool
