// A live stream of text lines: standard input, a file, a FIFO or a serial device, read as the
// data come, with a timeout so that a caller can redraw while the source is silent.
#pragma once

#include <termios.h>

#include <chrono>
#include <csignal>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace magarray::tool {

/// Serial speeds `--baud` accepts (termios has a constant for each).
bool known_baud(std::uint32_t baud);

/// Reads lines from "-" (standard input, left as it is) or a path. A character device that
/// is a terminal (a serial port such as /dev/ttyACM0) is set raw, 8N1, no flow control, at
/// `baud`, and its settings are restored when the stream is closed; a regular file, a FIFO or
/// any other character device is read as it is. A line ends at LF, CR or CRLF (MotionCal's
/// sketches end theirs with CR, Serial.println with CRLF); a line longer than
/// max_line_bytes is cut there and the rest of it, up to its end, dropped (Result::overlong).
class LineStream {
 public:
  enum class Result {
    line,         ///< a line is in the argument (without its ending)
    overlong,     ///< a line longer than max_line_bytes: its first max_line_bytes in the argument
    timeout,      ///< nothing complete before the deadline
    interrupted,  ///< a signal arrived while waiting (the caller checks its flag)
    end,          ///< end of the stream (a hung-up terminal too: ended() says why)
  };

  /// Opens the source. Throws InputError when it cannot be opened, is a directory, or is
  /// a terminal whose settings cannot be changed; `interrupted` is polled while opening a FIFO
  /// waits for its writer (the open then gives up: is_open() false).
  LineStream(const std::string& source, std::uint32_t baud,
             const volatile std::sig_atomic_t* interrupted);
  LineStream(const LineStream&) = delete;
  LineStream& operator=(const LineStream&) = delete;
  ~LineStream();

  bool is_open() const { return fd_ >= 0; }
  /// True for a terminal set raw.
  bool serial() const { return serial_; }
  /// The next line, waiting until `deadline` at most. A read error throws SystemError, but
  /// for a terminal, where it (EIO: the device went away) ends the stream.
  Result next(std::string& line, std::chrono::steady_clock::time_point deadline);
  /// 1-based number of the line last returned.
  std::size_t line_number() const { return lines_; }
  /// Why the stream ended, when not at a plain end of file ("the device hung up ...").
  const std::string& ended() const { return ended_; }

 private:
  // A complete line from buf_: line, overlong, or timeout when there is none yet.
  Result take_line(std::string& line, bool at_end);
  std::string name_;
  int fd_ = -1;
  bool own_ = false;
  bool serial_ = false;
  struct termios saved_ {};
  std::vector<char> buf_;
  std::size_t pos_ = 0, len_ = 0;
  std::string partial_;
  bool skip_lf_ = false;   // the last line ended at CR: an LF next is its CRLF
  bool dropping_ = false;  // the rest of an overlong line is being dropped
  bool eof_ = false;
  std::size_t lines_ = 0;
  std::string ended_;
};

}  // namespace magarray::tool
