// Live line streams (see stream.hpp).
#include "stream.hpp"

#include "csv.hpp"
#include "errors.hpp"

#include <fcntl.h>
#include <poll.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

namespace magarray::tool {

namespace {

struct Speed {
  std::uint32_t baud;
  speed_t code;
};

constexpr Speed speeds[] = {
    {1200, B1200},       {2400, B2400},       {4800, B4800},       {9600, B9600},
    {19200, B19200},     {38400, B38400},     {57600, B57600},     {115200, B115200},
    {230400, B230400},   {460800, B460800},   {500000, B500000},   {576000, B576000},
    {921600, B921600},   {1000000, B1000000}, {1152000, B1152000}, {1500000, B1500000},
    {2000000, B2000000}, {2500000, B2500000}, {3000000, B3000000}, {3500000, B3500000},
    {4000000, B4000000},
};

const Speed* find_speed(std::uint32_t baud) {
  for (const Speed& s : speeds)
    if (s.baud == baud) return &s;
  return nullptr;
}

}  // namespace

bool known_baud(std::uint32_t baud) { return find_speed(baud) != nullptr; }

LineStream::LineStream(const std::string& source, std::uint32_t baud,
                       const volatile std::sig_atomic_t* interrupted)
    : name_(display_name(source)), buf_(std::size_t{1} << 16) {
  if (source == "-") {
    struct stat st {};
    if (::fstat(STDIN_FILENO, &st) == 0 && S_ISDIR(st.st_mode))
      throw InputError(name_ + ": is a directory (expected a stream of lines)");
    fd_ = STDIN_FILENO;
    return;
  }
  struct stat st {};
  if (::stat(source.c_str(), &st) != 0)
    throw InputError(name_ + ": cannot open for reading: " + std::strerror(errno));
  if (S_ISDIR(st.st_mode))
    throw InputError(name_ + ": is a directory (expected a stream of lines)");
  // A FIFO's open waits for a writer; a device's could wait for a carrier (no O_NONBLOCK).
  const int flags = O_RDONLY | O_CLOEXEC | O_NOCTTY | (S_ISCHR(st.st_mode) ? O_NONBLOCK : 0);
  while ((fd_ = ::open(source.c_str(), flags)) < 0) {
    if (errno != EINTR)
      throw InputError(name_ + ": cannot open for reading: " + std::strerror(errno));
    if (interrupted && *interrupted) return;
  }
  own_ = true;
  if (!S_ISCHR(st.st_mode) || ::isatty(fd_) != 1) return;
  const Speed* speed = find_speed(baud);
  if (!speed) throw InputError("--baud: " + std::to_string(baud) + " is not a serial speed");
  if (::tcgetattr(fd_, &saved_) != 0)
    throw InputError(name_ + ": cannot read the terminal's settings: " + std::strerror(errno));
  struct termios raw = saved_;
  ::cfmakeraw(&raw);
  raw.c_cflag |= CLOCAL | CREAD;  // no modem control: a board's USB serial has no carrier
  raw.c_cflag &= ~static_cast<tcflag_t>(CRTSCTS | CSTOPB | PARENB);
  raw.c_iflag &= ~static_cast<tcflag_t>(IXON | IXOFF | IXANY);
  raw.c_cc[VMIN] = 1;
  raw.c_cc[VTIME] = 0;
  if (::cfsetispeed(&raw, speed->code) != 0 || ::cfsetospeed(&raw, speed->code) != 0 ||
      ::tcsetattr(fd_, TCSAFLUSH, &raw) != 0)
    throw InputError(name_ + ": cannot set the serial port to " + std::to_string(baud) +
                     " baud, raw: " + std::strerror(errno));
  // TCSAFLUSH drops the bytes from before the run (likely half a line) as the port turns raw,
  // not after: what comes once it is raw is kept.
  serial_ = true;
}

LineStream::~LineStream() {
  if (serial_) ::tcsetattr(fd_, TCSANOW, &saved_);
  if (own_ && fd_ >= 0) ::close(fd_);
}

LineStream::Result LineStream::take_line(std::string& line, bool at_end) {
  // A line past the limit is handed out cut (overlong); the rest of it is dropped.
  const auto hand_out = [&] {
    const bool over = partial_.size() > max_line_bytes;
    if (over) partial_.resize(max_line_bytes);
    line.swap(partial_);
    partial_.clear();
    ++lines_;
    return over ? Result::overlong : Result::line;
  };
  while (pos_ < len_) {
    const char* begin = buf_.data() + pos_;
    if (skip_lf_) {
      skip_lf_ = false;
      if (*begin == '\n') {
        ++pos_;
        continue;
      }
    }
    const char* end = std::find_if(begin, static_cast<const char*>(buf_.data() + len_),
                                   [](char c) { return c == '\n' || c == '\r'; });
    const std::size_t take = static_cast<std::size_t>(end - begin);
    if (!dropping_) partial_.append(begin, std::min(take, max_line_bytes + 1 - partial_.size()));
    pos_ += take;
    if (pos_ < len_) {  // the line's end
      skip_lf_ = *end == '\r';
      ++pos_;
      if (dropping_) {  // the end of an overlong line already handed out
        dropping_ = false;
        continue;
      }
      return hand_out();
    }
    if (!dropping_ && partial_.size() > max_line_bytes) {
      dropping_ = true;
      return hand_out();
    }
  }
  if (at_end && !partial_.empty() && !dropping_) return hand_out();  // a last line, no ending
  return Result::timeout;                                            // nothing complete
}

LineStream::Result LineStream::next(std::string& line,
                                    std::chrono::steady_clock::time_point deadline) {
  while (true) {
    if (const Result r = take_line(line, eof_); r != Result::timeout) return r;
    if (eof_) return Result::end;
    const auto left = deadline - std::chrono::steady_clock::now();
    const auto ms = std::chrono::ceil<std::chrono::milliseconds>(left).count();
    struct pollfd p {};
    p.fd = fd_;
    p.events = POLLIN;
    const int r = ::poll(&p, 1, static_cast<int>(std::clamp<long long>(ms, 0, 60000)));
    if (r < 0) {
      if (errno == EINTR) return Result::interrupted;
      throw SystemError(name_ + ": poll failed: " + std::strerror(errno));
    }
    if (r == 0) return Result::timeout;
    const ssize_t n = ::read(fd_, buf_.data(), buf_.size());
    if (n > 0) {
      pos_ = 0;
      len_ = static_cast<std::size_t>(n);
      continue;
    }
    if (n == 0) {
      eof_ = true;
      if (serial_) ended_ = "the serial device hung up";
      continue;
    }
    if (errno == EAGAIN || errno == EWOULDBLOCK) continue;
    if (errno == EINTR) return Result::interrupted;
    if (serial_ && (errno == EIO || errno == ENXIO || errno == ENODEV)) {
      ended_ = std::string("the serial device went away (") + std::strerror(errno) + ")";
      eof_ = true;
      continue;
    }
    throw SystemError(name_ + ": read error after line " + std::to_string(lines_) + ": " +
                      std::strerror(errno));
  }
}

}  // namespace magarray::tool
