// Output files and temporary-file cleanup (see atomic_file.hpp).
#include "atomic_file.hpp"

#include "errors.hpp"

#include <fcntl.h>
#include <limits.h>
#include <pthread.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>

namespace magarray::tool {

// ---- the registry of temporary files ---------------------------------------------------

namespace {

constexpr int temp_slots = 32;
// Slot states: free, being filled (not yet visible to the handler), live.
enum : int { slot_free = 0, slot_filling = 1, slot_live = 2 };
std::array<std::atomic<int>, temp_slots> slot_state{};
char slot_path[temp_slots][PATH_MAX];
static_assert(std::atomic<int>::is_always_lock_free, "the signal handler reads the slot states");

constexpr int cleanup_signals[] = {SIGHUP, SIGINT, SIGQUIT, SIGTERM, SIGPIPE, SIGXFSZ};

sigset_t cleanup_set() {
  sigset_t s;
  sigemptyset(&s);
  for (int sig : cleanup_signals) sigaddset(&s, sig);
  return s;
}

/// Blocks the cleanup signals for a scope, so that a temporary file cannot exist unregistered
/// (mkstemp, then register) and a renamed one is not removed (rename, then unregister).
class SignalsBlocked {
 public:
  SignalsBlocked() {
    const sigset_t s = cleanup_set();
    ::pthread_sigmask(SIG_BLOCK, &s, &old_);
  }
  SignalsBlocked(const SignalsBlocked&) = delete;
  SignalsBlocked& operator=(const SignalsBlocked&) = delete;
  ~SignalsBlocked() { ::pthread_sigmask(SIG_SETMASK, &old_, nullptr); }

 private:
  sigset_t old_;
};

// Only async-signal-safe calls: unlink, rmdir, sigaction, raise. Files first, then the
// directories (make_temporary_directory), the last registered first, so that a directory
// made inside another goes before it; unlink fails on a directory and rmdir on a file,
// harmlessly.
void remove_temporaries_and_die(int sig) {
  const int saved = errno;
  for (int i = 0; i < temp_slots; ++i)
    if (slot_state[static_cast<std::size_t>(i)].load() == slot_live) ::unlink(slot_path[i]);
  for (int pass = 0; pass < 2; ++pass)  // a directory registered before its parent: once more
    for (int i = temp_slots - 1; i >= 0; --i)
      if (slot_state[static_cast<std::size_t>(i)].load() == slot_live) ::rmdir(slot_path[i]);
  struct sigaction dfl {};
  dfl.sa_handler = SIG_DFL;
  sigemptyset(&dfl.sa_mask);
  ::sigaction(sig, &dfl, nullptr);
  // Pending while the handler runs (the signal is blocked in it); delivered with the default
  // action when it returns, so the process dies of the signal it got.
  ::raise(sig);
  errno = saved;
}

}  // namespace

void install_signal_cleanup() {
  struct sigaction sa {};
  sa.sa_handler = remove_temporaries_and_die;
  sa.sa_mask = cleanup_set();
  sa.sa_flags = 0;
  for (int sig : cleanup_signals) {
    struct sigaction old {};
    if (::sigaction(sig, nullptr, &old) != 0) continue;
    if (old.sa_handler == SIG_IGN) continue;  // nohup, a background job: keep it ignored
    ::sigaction(sig, &sa, nullptr);
  }
}

int register_temporary(const std::string& path) {
  std::string abs = path;
  if (abs.empty() || abs[0] != '/') {
    char cwd[PATH_MAX];
    if (!::getcwd(cwd, sizeof cwd))
      throw SystemError(path + ": cannot register a temporary file: " + std::strerror(errno));
    abs = std::string(cwd) + "/" + abs;
  }
  if (abs.size() >= PATH_MAX)
    throw SystemError(path + ": cannot register a temporary file: the path is too long");
  for (int i = 0; i < temp_slots; ++i) {
    auto& state = slot_state[static_cast<std::size_t>(i)];
    int expected = slot_free;
    if (!state.compare_exchange_strong(expected, slot_filling)) continue;
    std::memcpy(slot_path[i], abs.c_str(), abs.size() + 1);
    state.store(slot_live);
    return i;
  }
  throw SystemError(path + ": cannot register a temporary file: " + std::to_string(temp_slots) +
                    " are registered already");
}

void unregister_temporary(int slot) noexcept {
  if (slot >= 0 && slot < temp_slots) slot_state[static_cast<std::size_t>(slot)].store(slot_free);
}

void TemporaryPath::release() noexcept {
  unregister_temporary(slot_);
  slot_ = -1;
}

void TemporaryPath::remove() noexcept {
  if (slot_ < 0) return;
  // First: a signal in between finds the file gone, not unregistered. A directory is
  // removed when empty.
  if (::unlink(path_.c_str()) != 0 && errno == EISDIR) ::rmdir(path_.c_str());
  release();
}

std::unique_ptr<TemporaryPath> make_temporary_directory(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) == 0) {
    if (!S_ISDIR(st.st_mode)) throw SystemError(path + ": not a directory");
    return nullptr;  // there already: not ours to remove
  }
  SignalsBlocked blocked;  // registered the moment it exists
  if (::mkdir(path.c_str(), 0777) != 0)
    throw SystemError(path + ": cannot create directory: " + std::strerror(errno));
  return std::make_unique<TemporaryPath>(path);
}

// ---- output targets ------------------------------------------------------------------

namespace {

std::string dir_of(const std::string& p) {
  const auto slash = p.find_last_of('/');
  if (slash == std::string::npos) return ".";
  return slash == 0 ? "/" : p.substr(0, slash);
}

/// The file a chain of symlinks ends at, when that file does not exist (a dangling link):
/// the file is created there, as a shell redirection would.
std::string follow_dangling(const std::string& path) {
  std::string p = path;
  for (int hops = 0; hops < 40; ++hops) {
    struct stat ls {};
    if (::lstat(p.c_str(), &ls) != 0 || !S_ISLNK(ls.st_mode)) return p;
    char buf[PATH_MAX];
    const ssize_t n = ::readlink(p.c_str(), buf, sizeof buf - 1);
    if (n < 0) throw SystemError(path + ": " + std::strerror(errno));
    const std::string to(buf, static_cast<std::size_t>(n));
    p = !to.empty() && to[0] == '/' ? to : dir_of(p) + "/" + to;
  }
  throw SystemError(path + ": too many levels of symbolic links");
}

std::string mode_text(mode_t m) {
  char buf[8];
  std::snprintf(buf, sizeof buf, "%04o", static_cast<unsigned>(m & 07777));
  return buf;
}

/// A file's identity for check_outputs: st_dev/st_ino of what exists, else the name it will
/// be created under.
struct Identity {
  bool exists = false;
  bool regular = false;  // a regular file (or, for an output, a directory: report's)
  dev_t dev = 0;
  ino_t ino = 0;
  std::string name;
};

Identity identity_of(const std::string& path, int std_fd) {
  const bool output = std_fd == STDOUT_FILENO;
  Identity id;
  struct stat st {};
  const bool ok = path == "-" ? ::fstat(std_fd, &st) == 0 : ::stat(path.c_str(), &st) == 0;
  if (ok) {
    id.exists = true;
    id.regular = S_ISREG(st.st_mode) || (output && S_ISDIR(st.st_mode));
    id.dev = st.st_dev;
    id.ino = st.st_ino;
    return id;
  }
  if (path == "-") return id;
  std::error_code ec;
  const std::filesystem::path p = std::filesystem::weakly_canonical(follow_dangling(path), ec);
  id.name = ec ? path : p.string();
  return id;
}

bool same_file(const Identity& a, const Identity& b) {
  if (a.exists != b.exists) return false;
  if (a.exists) return a.regular && b.regular && a.dev == b.dev && a.ino == b.ino;
  return !a.name.empty() && a.name == b.name;
}

std::string shown(const std::string& path, bool output) {
  if (path != "-") return path;
  return output ? "standard output" : "standard input";
}

}  // namespace

OutputTarget resolve_output(const std::string& path) {
  OutputTarget t;
  if (is_standard_output(path)) {
    t.kind = OutputTarget::standard_output;
    return t;
  }
  if (path.empty()) throw InputError("an output file name is empty");
  struct stat st {};
  if (::stat(path.c_str(), &st) == 0) {
    if (S_ISDIR(st.st_mode)) throw SystemError(path + ": is a directory");
    if (S_ISBLK(st.st_mode))
      throw SystemError(path + ": is a block device; magarray does not write to one");
    if (S_ISSOCK(st.st_mode)) throw SystemError(path + ": is a socket");
    if (S_ISCHR(st.st_mode) || S_ISFIFO(st.st_mode)) {
      // /dev/null, a terminal, a pipe: written through, never replaced by a file.
      t.kind = OutputTarget::through;
      t.file = path;
      return t;
    }
    if (!S_ISREG(st.st_mode)) throw SystemError(path + ": is not a regular file");
    struct stat out {};
    if (::fstat(STDOUT_FILENO, &out) == 0 && S_ISREG(out.st_mode) && out.st_dev == st.st_dev &&
        out.st_ino == st.st_ino) {
      // The file standard output writes to (-o /dev/stdout >> file): appended through it,
      // not replaced under the shell's descriptor.
      t.kind = OutputTarget::standard_output;
      return t;
    }
    char* real = ::realpath(path.c_str(), nullptr);
    if (!real) throw SystemError(path + ": " + std::strerror(errno));
    t.file = real;
    std::free(real);
    t.kind = OutputTarget::replace;
    t.mode = st.st_mode & 0777;
    t.uid = st.st_uid;
    t.gid = st.st_gid;
    // Like cp, a file the caller may not write is not replaced; a file nobody may write
    // (0444) is refused for root too, for whom cp would write it.
    if (::access(t.file.c_str(), W_OK) != 0) {
      if (errno == EROFS) throw SystemError(path + ": " + std::strerror(errno));
      throw SystemError(path + ": is read-only (mode " + mode_text(st.st_mode) +
                        "); not replaced (remove it or change its mode first)");
    }
    if ((st.st_mode & 0222) == 0)
      throw SystemError(path + ": is read-only (mode " + mode_text(st.st_mode) +
                        "); not replaced (remove it or change its mode first)");
  } else if (errno == ENOENT) {
    t.kind = OutputTarget::create;
    t.file = follow_dangling(path);
  } else {
    throw SystemError(path + ": " + std::strerror(errno));
  }
  const std::string dir = dir_of(t.file);
  if (::access(dir.c_str(), W_OK | X_OK) != 0)
    throw SystemError(path + ": cannot create a file in " + dir + ": " + std::strerror(errno));
  return t;
}

void check_outputs(const std::vector<std::string>& inputs, const std::vector<std::string>& outputs,
                   const std::vector<std::string>& directories) {
  std::vector<std::pair<std::string, Identity>> in, out;
  for (const auto& p : inputs)
    if (!p.empty()) in.emplace_back(p, identity_of(p, STDIN_FILENO));
  for (const auto* list : {&outputs, &directories})
    for (const auto& p : *list)
      if (!p.empty()) out.emplace_back(p, identity_of(p, STDOUT_FILENO));
  for (const auto& [o, oid] : out)
    for (const auto& [i, iid] : in)
      if (iid.exists && same_file(oid, iid))
        throw InputError(shown(o, true) + ": the output is the input " + shown(i, false) +
                         " (the same file); write it elsewhere");
  for (std::size_t a = 0; a < outputs.size(); ++a)
    for (std::size_t b = a + 1; b < outputs.size(); ++b) {
      if (outputs[a].empty() || outputs[b].empty()) continue;
      if (is_standard_output(outputs[a]) && is_standard_output(outputs[b]))
        throw InputError("two outputs to standard output ('-'): give one of them a file name");
      if (same_file(identity_of(outputs[a], STDOUT_FILENO), identity_of(outputs[b], STDOUT_FILENO)))
        throw InputError(shown(outputs[b], true) + ": the same file as the output " +
                         shown(outputs[a], true) + "; give two different files");
    }
  for (const auto& p : outputs) {
    if (p.empty()) continue;
    // A file in one of the directories the command is to create has nothing to check yet.
    bool in_new_directory = false;
    for (const auto& d : directories)
      in_new_directory = in_new_directory || (d == dir_of(p) && ::access(d.c_str(), F_OK) != 0);
    if (!in_new_directory) resolve_output(p);
  }
}

// ---- AtomicFile ----------------------------------------------------------------------

AtomicFile::AtomicFile(std::string path)
    : path_(std::move(path)),
      name_(is_standard_output(path_) ? "standard output" : path_),
      target_(resolve_output(path_)) {
  if (target_.kind == OutputTarget::standard_output) {
    f_ = stdout;
    return;
  }
  if (target_.kind == OutputTarget::through) {
    const int fd = ::open(path_.c_str(), O_WRONLY | O_NOCTTY | O_CLOEXEC);
    if (fd < 0) throw SystemError(name_ + ": cannot open: " + std::strerror(errno));
    f_ = ::fdopen(fd, "wb");
    if (!f_) {
      ::close(fd);
      throw SystemError(name_ + ": cannot open: " + std::strerror(errno));
    }
    return;
  }
  std::string tmpl = target_.file + ".tmp.XXXXXX";
  std::vector<char> buf(tmpl.begin(), tmpl.end());
  buf.push_back('\0');
  int fd = -1;
  {
    SignalsBlocked blocked;
    fd = ::mkstemp(buf.data());
    if (fd < 0)
      throw SystemError(name_ + ": cannot create a temporary file: " + std::strerror(errno));
    temp_ = buf.data();
    try {
      slot_ = register_temporary(temp_);
    } catch (...) {
      ::close(fd);
      ::unlink(temp_.c_str());
      throw;
    }
  }
  mode_t mode = target_.mode;
  if (target_.kind == OutputTarget::create) {
    // mkstemp creates 0600; a new output file gets the usual 0666 & ~umask.
    const mode_t mask = ::umask(0);
    ::umask(mask);
    mode = static_cast<mode_t>(0666 & ~mask);
  } else if (target_.uid != ::geteuid() || target_.gid != ::getegid()) {
    // Replacing another user's file (as root): it keeps its owner where the system allows.
    if (::fchown(fd, target_.uid, target_.gid) != 0) {}
  }
  ::fchmod(fd, mode);
  f_ = ::fdopen(fd, "wb");
  if (!f_) {
    ::close(fd);
    throw SystemError(name_ + ": cannot open a temporary file: " + std::strerror(errno));
  }
}

AtomicFile::~AtomicFile() {
  if (f_ && f_ != stdout) std::fclose(f_);
  if (!committed_ && !temp_.empty()) ::unlink(temp_.c_str());
  unregister_temporary(slot_);
}

void AtomicFile::write(std::string_view s) {
  if (s.empty()) return;
  if (!f_) throw SystemError(name_ + ": written after it was closed");
  if (std::fwrite(s.data(), 1, s.size(), f_) != s.size())
    throw SystemError(name_ + ": write failed: " + std::strerror(errno));
}

void AtomicFile::close() {
  if (!f_) return;
  if (f_ == stdout) {
    if (std::fflush(stdout) != 0 || std::ferror(stdout))
      throw SystemError(name_ + ": write failed: " + std::strerror(errno));
    f_ = nullptr;
    return;
  }
  // fsync only a file about to be renamed into place: pipes and devices refuse it.
  if (std::fflush(f_) != 0 || std::ferror(f_) || (!temp_.empty() && ::fsync(::fileno(f_)) != 0))
    throw SystemError(name_ + ": write failed: " + std::strerror(errno));
  const int rc = std::fclose(f_);
  f_ = nullptr;
  if (rc != 0) throw SystemError(name_ + ": write failed: " + std::strerror(errno));
}

void AtomicFile::commit() {
  close();
  if (temp_.empty()) {
    committed_ = true;
    return;
  }
  SignalsBlocked blocked;
  if (std::rename(temp_.c_str(), target_.file.c_str()) != 0)
    throw SystemError(name_ + ": cannot replace the file: " + std::strerror(errno));
  committed_ = true;
  unregister_temporary(slot_);
  slot_ = -1;
}

void write_file_atomic(const std::string& path, std::string_view content) {
  AtomicFile f(path);
  f.write(content);
  f.commit();
}

std::optional<std::string> close_standard_output() {
  errno = 0;
  const bool flush_failed = std::fflush(stdout) != 0;
  const int e = errno;
  if (flush_failed || std::ferror(stdout))
    return std::string("standard output: write failed") +
           (e != 0 ? std::string(": ") + std::strerror(e) : std::string());
  // A closed descriptor (nothing written to it) is not an error; a failing close is.
  if (::close(STDOUT_FILENO) != 0 && errno != EBADF)
    return std::string("standard output: write failed: ") + std::strerror(errno);
  return std::nullopt;
}

}  // namespace magarray::tool
