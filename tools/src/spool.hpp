// Records of doubles kept in an unnamed temporary file, so that a command can read its input
// several times in constant memory, whatever the input is (a file, a pipe, standard input).
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace magarray::tool {

/// Fixed-size records of `width` doubles, written once and then read front to back as often
/// as needed. The file lives in $TMPDIR (default /tmp) and has no name (O_TMPFILE, or
/// unlinked at once), so it disappears with the process however the process ends. Memory
/// is one 1 MiB buffer. A write or read failure (a full disk) throws SystemError.
class Spool {
 public:
  explicit Spool(std::size_t width);
  Spool(const Spool&) = delete;
  Spool& operator=(const Spool&) = delete;
  ~Spool();

  std::size_t width() const { return width_; }
  std::uint64_t size() const { return records_; }  ///< records appended
  /// Appends one record (width() doubles). Only before the first rewind().
  void append(const double* record);
  /// Starts reading at the first record (the first call ends writing).
  void rewind();
  /// The next record, or nullptr after the last. Valid until the next call.
  const double* next();

 private:
  void flush();
  [[noreturn]] void fail(const char* what) const;

  std::size_t width_;
  int fd_ = -1;
  std::string dir_;
  std::vector<double> buf_;
  std::size_t used_ = 0;  // doubles in buf_ (writing: to flush; reading: loaded)
  std::size_t pos_ = 0;   // reading: next double in buf_
  std::uint64_t records_ = 0, read_ = 0;
  bool reading_ = false;
};

}  // namespace magarray::tool
