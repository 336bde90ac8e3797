// Output files written whole or not at all, written through when they are not regular
// files, never one of the inputs; temporary files removed on SIGINT, SIGTERM and the like.
#pragma once

#include <sys/types.h>

#include <cstdio>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace magarray::tool {

/// True for the output name "-": standard output.
inline bool is_standard_output(const std::string& path) { return path == "-"; }

/// How an output path is written (resolve_output()).
struct OutputTarget {
  enum Kind {
    standard_output,  ///< "-", or the very file standard output already writes to
    create,           ///< nothing there yet: a temporary file beside `file`, then rename
    replace,          ///< a regular file: a temporary beside `file`, then rename (mode kept)
    through,          ///< a character device or a FIFO: opened and written as it is
  };
  Kind kind = create;
  /// The file written or replaced, symlinks resolved (create, replace); the path as given
  /// (through); empty (standard_output).
  std::string file;
  mode_t mode = 0;  ///< permission bits of the file replaced
  uid_t uid = 0;
  gid_t gid = 0;
};

/// What writing `path` means. Throws SystemError (exit code 1) for what cannot or must not
/// be written: a directory, a block device, a socket, a read-only file (no write permission
/// for the caller, or none at all, so root does not override a 0444 file either), a
/// directory the temporary file cannot be created in.
OutputTarget resolve_output(const std::string& path);

/// Checks, before a command reads or writes anything, that its outputs can be written and
/// that none of them is one of its inputs. Refuses (InputError, exit code 2) an output that
/// is the same file as an input (compared by st_dev/st_ino, symlinks followed, so a link or
/// a hard link is caught; "-" is standard input for an input and standard output for an
/// output), two outputs that are the same file, and two outputs to standard output.
/// `directories` are outputs that are directories (report's), created if need be: checked
/// against the inputs only. Then the refusals of resolve_output() (SystemError) for each of
/// `outputs`, but for those in one of `directories` that does not exist yet. Empty names
/// are ignored.
void check_outputs(const std::vector<std::string>& inputs, const std::vector<std::string>& outputs,
                   const std::vector<std::string>& directories = {});

/// A file that appears at `path` only on commit(). Until then the data go to a temporary
/// file `<file>.tmp.XXXXXX` beside the file replaced (the target of a symlink), so rename is
/// atomic; it keeps the mode of the file it replaces. If the object is destroyed without
/// commit (an error, an exception) the temporary is removed and a previous file at `path`
/// is untouched; on a fatal signal the handler of install_signal_cleanup() removes it.
/// "-" and the file standard output writes to go to standard output, a character device or
/// FIFO is written through (no temporary file): those are written as the data come.
class AtomicFile {
 public:
  explicit AtomicFile(std::string path);
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;
  ~AtomicFile();

  /// Throws SystemError when the write fails.
  void write(std::string_view s);
  /// Writes out everything (flush, fsync, close) without renaming yet, so that a write error
  /// is known before another output is committed. Throws SystemError on failure; a write
  /// error on a device, a FIFO or standard output is one.
  void close();
  /// close(), then renames the temporary over the target. Throws SystemError on failure.
  void commit();
  const std::string& path() const { return path_; }
  /// The temporary file, empty when the output is written through.
  const std::string& temp_path() const { return temp_; }

 private:
  std::string path_, name_;  // as given; as messages name it
  OutputTarget target_;
  std::string temp_;
  std::FILE* f_ = nullptr;
  int slot_ = -1;
  bool committed_ = false;
};

/// Writes `content` to `path` as AtomicFile does.
void write_file_atomic(const std::string& path, std::string_view content);

// ---- temporary files removed on a fatal signal ---------------------------------------

/// Installs the handler that removes every registered temporary file on SIGHUP, SIGINT,
/// SIGQUIT, SIGTERM, SIGPIPE and SIGXFSZ and then dies of the signal with its default
/// action (so the exit status still says "killed by SIGINT"). A signal ignored when the
/// program starts (nohup, a background job) stays ignored; an ignored SIGPIPE or SIGXFSZ
/// turns into a write error (exit code 1). Call once, first thing in main. SIGKILL cannot
/// be caught: it may leave a temporary file behind.
void install_signal_cleanup();

/// Registers a temporary file this process created, to be removed on a fatal signal.
/// Returns its slot for unregister_temporary(). A relative path is made absolute (the
/// handler must not depend on the working directory). Throws SystemError when all slots
/// (32) are taken or the path is longer than PATH_MAX.
int register_temporary(const std::string& path);
/// Forgets a slot (a negative slot is ignored). Does not remove the file.
void unregister_temporary(int slot) noexcept;

/// A registered temporary file (or directory, removed when empty): removed on a fatal
/// signal and when the object is destroyed, unless released (after the file was renamed
/// into place or is to be kept).
class TemporaryPath {
 public:
  explicit TemporaryPath(std::string path) : path_(std::move(path)) {
    slot_ = register_temporary(path_);
  }
  TemporaryPath(const TemporaryPath&) = delete;
  TemporaryPath& operator=(const TemporaryPath&) = delete;
  ~TemporaryPath() { remove(); }
  const std::string& path() const { return path_; }
  /// Keeps the file: no longer removed on a signal or by the destructor.
  void release() noexcept;
  /// Removes the file now (if not released) and unregisters it.
  void remove() noexcept;

 private:
  std::string path_;
  int slot_ = -1;
};

/// Makes the directory `path` for outputs when it does not exist, and returns it as a
/// TemporaryPath: removed again (when empty) on a fatal signal and when destroyed, unless
/// released, so that a failed run leaves none behind. nullptr when it existed already (it is
/// never removed then). SystemError when it cannot be made or is something else.
std::unique_ptr<TemporaryPath> make_temporary_directory(const std::string& path);

/// Flushes standard output and closes it. Returns the reason when anything written to it
/// was lost (a full disk, a closed pipe with SIGPIPE ignored), for main's last word; nullopt
/// when all is well.
std::optional<std::string> close_standard_output();

}  // namespace magarray::tool
