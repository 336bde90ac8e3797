// Output files written whole or not at all: a temporary file beside the target, then rename.
#pragma once

#include <cstdio>
#include <string>
#include <string_view>

namespace magarray::tool {

/// A file that appears at `path` only on commit(). Until then the data go to a
/// temporary file in the same directory (so rename is atomic); if the object is
/// destroyed without commit (an error, an exception) the temporary is removed
/// and a previous file at `path` is untouched.
class AtomicFile {
 public:
  explicit AtomicFile(std::string path);
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;
  ~AtomicFile();

  void write(std::string_view s);
  std::FILE* stream() { return f_; }
  /// Flushes, syncs and renames over `path`. Throws SystemError on failure.
  void commit();
  const std::string& path() const { return path_; }
  const std::string& temp_path() const { return temp_; }

 private:
  std::string path_, temp_;
  std::FILE* f_ = nullptr;
  bool committed_ = false;
};

/// Writes `content` to `path` atomically.
void write_file_atomic(const std::string& path, std::string_view content);

}  // namespace magarray::tool
