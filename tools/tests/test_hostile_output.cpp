// Outputs `magarray` must never clobber or leave behind: special files, links, inputs, signals.
// Every case asserts the exit code (or the signal), the first line of the message, and that
// no file changed and no temporary file was left.
#include "cli_util.hpp"
#include "export.hpp"
#include "json_io.hpp"

#include <magarray/sim/scenario.hpp>

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/stat.h>
#include <sys/sysmacros.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <charconv>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <sstream>
#include <thread>

extern char** environ;

namespace magarray::tool::test {
namespace {

constexpr const char* sentinel = "a previous file: must survive\n";

/// A single-sensor full-sphere log, in-process.
std::string sphere_log(std::size_t samples, std::uint64_t seed) {
  sim::Scenario<double, 1> sc(sim::full_sphere_params(samples, seed));
  std::string s = "t,mx,my,mz\n";
  sim::Epoch<double, 1> e;
  while (sc.next(e))
    s += num(e.t) + "," + num(e.readings(0, 0)) + "," + num(e.readings(1, 0)) + "," +
         num(e.readings(2, 0)) + "\n";
  return s;
}

/// A calibration file around (b, Cinv, F), R = Cinvᵀ Cinv, unit mG.
std::string calibration_json(const Eigen::Vector3d& b, const Eigen::Matrix3d& Cinv, double F,
                             const std::string& method = "ls", const std::string& unit = "mG") {
  CalibrationFile c;
  c.method = method;
  c.unit = unit;
  c.field_norm_source = "given";
  c.cal.b = b;
  c.cal.Cinv = Cinv;
  c.cal.R = Cinv.transpose() * Cinv;
  c.cal.field_norm = F;
  c.input["file"] = "log.csv";
  return pretty_json(to_json(c));
}

std::string plain_calibration() {
  Eigen::Matrix3d C;
  C << 1.02, 0.01, -0.02, 0.01, 0.97, 0.015, -0.02, 0.015, 1.01;
  return calibration_json(Eigen::Vector3d(120.5, -80.25, 33.0), C, 490.0);
}

struct Outcome {
  bool exited = false;
  int code = -1;    ///< exit code when exited
  int signal = 0;   ///< the signal that killed it otherwise
  std::string out;  ///< stdout, when it went to a capture file
  std::string err;
};

/// A running `magarray`: stdin /dev/null, stdout on `stdout_fd` (or a capture file when it is
/// negative), stderr captured, and every signal at its default action, which a shell would
/// not give a background job (it ignores SIGINT there). With `keep_ignored`, the caller's
/// ignored signals stay ignored in the child.
class Child {
 public:
  Child(const fs::path& scratch, const std::vector<std::string>& args, int stdout_fd = -1,
        bool keep_ignored = false) {
    static int counter = 0;
    const std::string base = (scratch / (".run" + std::to_string(counter++))).string();
    out_ = base + ".out";
    err_ = base + ".err";
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
    if (stdout_fd >= 0)
      posix_spawn_file_actions_adddup2(&fa, stdout_fd, 1);
    else
      posix_spawn_file_actions_addopen(&fa, 1, out_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_addopen(&fa, 2, err_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawnattr_t attr;
    posix_spawnattr_init(&attr);
    sigset_t none, dfl;
    sigemptyset(&none);
    sigemptyset(&dfl);
    for (int sig : {SIGHUP, SIGINT, SIGQUIT, SIGTERM, SIGPIPE, SIGXFSZ}) sigaddset(&dfl, sig);
    posix_spawnattr_setsigmask(&attr, &none);
    short flags = POSIX_SPAWN_SETSIGMASK;
    if (!keep_ignored) {
      posix_spawnattr_setsigdefault(&attr, &dfl);
      flags |= POSIX_SPAWN_SETSIGDEF;
    }
    posix_spawnattr_setflags(&attr, flags);
    std::vector<std::string> argv_s{MAGARRAY_CLI_PATH};
    argv_s.insert(argv_s.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (auto& a : argv_s) argv.push_back(a.data());
    argv.push_back(nullptr);
    const int rc = ::posix_spawn(&pid_, MAGARRAY_CLI_PATH, &fa, &attr, argv.data(), environ);
    posix_spawn_file_actions_destroy(&fa);
    posix_spawnattr_destroy(&attr);
    if (rc != 0) pid_ = -1;
  }
  Child(const Child&) = delete;
  Child& operator=(const Child&) = delete;
  ~Child() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      int st = 0;
      ::waitpid(pid_, &st, 0);
    }
    std::error_code ec;
    fs::remove(out_, ec);
    fs::remove(err_, ec);
  }
  pid_t pid() const { return pid_; }
  bool running() const { return pid_ > 0; }
  /// Waits for the end; a child still running after `guard` (a hang, never expected) is
  /// killed and reported as killed by SIGKILL.
  Outcome wait(std::chrono::seconds guard = std::chrono::seconds(120)) {
    Outcome r;
    if (pid_ <= 0) return r;
    int st = 0;
    const auto until = std::chrono::steady_clock::now() + guard;
    while (::waitpid(pid_, &st, WNOHANG) == 0) {
      if (std::chrono::steady_clock::now() > until) {
        ::kill(pid_, SIGKILL);
        ::waitpid(pid_, &st, 0);
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    pid_ = -1;
    r.exited = WIFEXITED(st);
    r.code = r.exited ? WEXITSTATUS(st) : -1;
    r.signal = WIFSIGNALED(st) ? WTERMSIG(st) : 0;
    r.out = read_text(out_);
    r.err = read_text(err_);
    return r;
  }

 private:
  pid_t pid_ = -1;
  std::string out_, err_;
};

Outcome run(const fs::path& scratch, const std::vector<std::string>& args, int stdout_fd = -1,
            bool keep_ignored = false) {
  Child c(scratch, args, stdout_fd, keep_ignored);
  return c.wait();
}

bool is_char_device(const fs::path& p, dev_t rdev) {
  struct stat st {};
  return ::lstat(p.c_str(), &st) == 0 && S_ISCHR(st.st_mode) && st.st_rdev == rdev;
}

mode_t mode_of(const fs::path& p) {
  struct stat st {};
  return ::stat(p.c_str(), &st) == 0 ? (st.st_mode & 07777) : 0;
}

class HostileOutput : public ::testing::Test {
 protected:
  TempDir dir;
  void SetUp() override {
    write_text(log(), sphere_log(600, 5));
    write_text(calibration(), plain_calibration());
  }
  fs::path log() const { return dir / "log.csv"; }
  fs::path calibration() const { return dir / "calib.json"; }
  /// The files of the scratch folder other than the runs' captures: type, mode, size and a
  /// hash of the contents (or a link's target).
  std::map<std::string, std::string> snapshot() const {
    std::map<std::string, std::string> m;
    for (const auto& e : fs::recursive_directory_iterator(dir.path())) {
      const std::string name = e.path().filename().string();
      if (name.rfind(".run", 0) == 0) continue;
      struct stat st {};
      ::lstat(e.path().c_str(), &st);
      std::string what = std::to_string(st.st_mode) + ":";
      if (S_ISREG(st.st_mode)) {
        const std::string text = read_text(e.path());
        what += std::to_string(text.size()) + ":" + std::to_string(std::hash<std::string>()(text));
      }
      if (S_ISLNK(st.st_mode)) what += fs::read_symlink(e.path()).string();
      m[e.path().string()] = what;
    }
    return m;
  }
  /// A copy of the system's /dev/null or /dev/full (its major/minor numbers) in the scratch
  /// folder; false when this user may not make device nodes.
  bool device_copy(const char* system_node, const fs::path& at, dev_t& rdev) {
    struct stat st {};
    if (::stat(system_node, &st) != 0 || !S_ISCHR(st.st_mode)) return false;
    rdev = st.st_rdev;
    return ::mknod(at.c_str(), S_IFCHR | 0666, rdev) == 0;
  }
  /// Every command that writes one file, with that file at `out`.
  std::vector<std::vector<std::string>> one_file_commands(const std::string& out) {
    return {
        {"calibrate", log().string(), "--method", "ls", "-q", "-o", out},
        {"apply", log().string(), "-c", calibration().string(), "-o", out},
        {"simulate", "--sensors", "2", "--samples", "40", "-o", out},
        {"simulate", "--sensors", "2", "--samples", "40", "-o", (dir / "sim.csv").string(),
         "--truth", out},
        {"export", "-c", calibration().string(), "--format", "px4", "-o", out},
    };
  }
};

std::string joined(const std::vector<std::string>& args) {
  std::string s;
  for (const auto& a : args) s += (s.empty() ? "" : " ") + a;
  return s;
}

// ---- -o on what is not a plain new file ------------------------------------------

TEST_F(HostileOutput, DevNullCopyIsWrittenThroughNotReplaced) {
  dev_t rdev{};
  const fs::path node = dir / "null";
  if (!device_copy("/dev/null", node, rdev)) SKIP_UNLESS_CI("mknod needs root");
  for (const auto& args : one_file_commands(node.string())) {
    const Outcome r = run(dir.path(), args);
    EXPECT_TRUE(r.exited && r.code == 0) << joined(args) << ": " << r.code << " " << r.err;
    EXPECT_TRUE(is_char_device(node, rdev)) << joined(args) << " replaced the device node";
    EXPECT_TRUE(dir.temporaries().empty()) << joined(args);
  }
}

TEST_F(HostileOutput, DevFullCopyIsAWriteErrorWithExitCode1) {
  dev_t rdev{};
  const fs::path node = dir / "full";
  if (!device_copy("/dev/full", node, rdev)) SKIP_UNLESS_CI("mknod needs root");
  for (const auto& args : one_file_commands(node.string())) {
    fs::remove(dir / "sim.csv");
    const Outcome r = run(dir.path(), args);
    EXPECT_TRUE(r.exited && r.code == 1) << joined(args) << ": " << r.code << " " << r.err;
    EXPECT_EQ(first_line(r.err),
              "magarray: failure: " + node.string() + ": write failed: No space left on device")
        << joined(args);
    EXPECT_TRUE(is_char_device(node, rdev)) << joined(args) << " replaced the device node";
    EXPECT_TRUE(dir.temporaries().empty()) << joined(args);
    // simulate's log and truth: both or neither.
    EXPECT_FALSE(fs::exists(dir / "sim.csv")) << joined(args);
  }
}

TEST_F(HostileOutput, FifoIsWrittenThroughNotReplaced) {
  const fs::path fifo = dir / "fifo";
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0) << std::strerror(errno);
  const Outcome expected =
      run(dir.path(), {"export", "-c", calibration().string(), "--format", "ardupilot"});
  ASSERT_EQ(expected.code, 0) << expected.err;
  // A reader is there first (the output fits the pipe's buffer, read once the run is over).
  const int fd = ::open(fifo.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC);
  ASSERT_GE(fd, 0);
  const Outcome r = run(dir.path(), {"export", "-c", calibration().string(), "--format",
                                     "ardupilot", "-o", fifo.string()});
  std::string got;
  char buf[4096];
  for (ssize_t n; (n = ::read(fd, buf, sizeof buf)) > 0;) got.append(buf, std::size_t(n));
  ::close(fd);
  EXPECT_TRUE(r.exited && r.code == 0) << r.err;
  EXPECT_EQ(got, expected.out);
  struct stat st {};
  ASSERT_EQ(::lstat(fifo.c_str(), &st), 0);
  EXPECT_TRUE(S_ISFIFO(st.st_mode)) << "the FIFO was replaced";
  EXPECT_TRUE(dir.temporaries().empty());
}

TEST_F(HostileOutput, SymlinkTargetIsReplacedAndTheLinkKept) {
  fs::create_directory(dir / "real");
  const fs::path real = dir / "real" / "calib.json";
  write_text(real, sentinel);
  ::chmod(real.c_str(), 0640);
  const fs::path link = dir / "link.json";
  fs::create_symlink("real/calib.json", link);
  // A dangling link: the file is created where it points.
  const fs::path dangling = dir / "dangling.json";
  fs::create_symlink("real/new.json", dangling);
  for (const fs::path& out : {link, dangling}) {
    const Outcome r =
        run(dir.path(), {"calibrate", log().string(), "--method", "ls", "-q", "-o", out.string()});
    ASSERT_TRUE(r.exited && r.code == 0) << r.err;
    EXPECT_TRUE(fs::is_symlink(out)) << out << " is no longer a link";
  }
  EXPECT_EQ(fs::read_symlink(link), "real/calib.json");
  EXPECT_EQ(fs::read_symlink(dangling), "real/new.json");
  EXPECT_EQ(read_calibration(real.string()).method, "ls");
  EXPECT_EQ(read_calibration((dir / "real" / "new.json").string()).method, "ls");
  EXPECT_EQ(mode_of(real), 0640u) << "the replaced file lost its mode";
  EXPECT_TRUE(dir.temporaries().empty());
}

TEST_F(HostileOutput, ReplacedFileKeepsItsMode) {
  const fs::path out = dir / "out.csv";
  write_text(out, sentinel);
  ::chmod(out.c_str(), 0600);
  const Outcome r =
      run(dir.path(), {"apply", log().string(), "-c", calibration().string(), "-o", out.string()});
  ASSERT_TRUE(r.exited && r.code == 0) << r.err;
  EXPECT_EQ(first_line(read_text(out)), "t,mx,my,mz,cal_x,cal_y,cal_z");
  EXPECT_EQ(mode_of(out), 0600u);
  EXPECT_TRUE(dir.temporaries().empty());
}

TEST_F(HostileOutput, ReadOnlyFileIsRefusedAndKept) {
  const fs::path out = dir / "readonly.json";
  write_text(out, sentinel);
  ::chmod(out.c_str(), 0444);
  for (const auto& args : one_file_commands(out.string())) {
    fs::remove(dir / "sim.csv");
    const auto before = snapshot();
    const Outcome r = run(dir.path(), args);
    EXPECT_TRUE(r.exited && r.code == 1) << joined(args) << ": " << r.code << " " << r.err;
    EXPECT_EQ(first_line(r.err), "magarray: failure: " + out.string() +
                                     ": is read-only (mode 0444); not replaced (remove it or "
                                     "change its mode first)")
        << joined(args);
    EXPECT_EQ(snapshot(), before) << joined(args);
    EXPECT_EQ(mode_of(out), 0444u);
  }
}

TEST_F(HostileOutput, DirectoryIsRefused) {
  fs::create_directory(dir / "adir");
  const auto before = snapshot();
  const Outcome r = run(
      dir.path(), {"calibrate", log().string(), "--method", "ls", "-o", (dir / "adir").string()});
  EXPECT_TRUE(r.exited && r.code == 1) << r.err;
  EXPECT_EQ(first_line(r.err),
            "magarray: failure: " + (dir / "adir").string() + ": is a directory");
  EXPECT_EQ(snapshot(), before);
}

// ---- -o - -------------------------------------------------------------------------

TEST_F(HostileOutput, DashIsStandardOutputForEveryOneFileCommand) {
  const fs::path file = dir / "out";
  for (auto args : one_file_commands(file.string())) {
    fs::remove(file);
    fs::remove(dir / "sim.csv");
    const Outcome to_file = run(dir.path(), args);
    ASSERT_EQ(to_file.code, 0) << joined(args) << ": " << to_file.err;
    const std::string expected = read_text(file);
    fs::remove(file);
    fs::remove(dir / "sim.csv");
    args.back() = "-";
    const Outcome to_stdout = run(dir.path(), args);
    ASSERT_TRUE(to_stdout.exited && to_stdout.code == 0) << joined(args) << ": " << to_stdout.err;
    EXPECT_EQ(to_stdout.out, expected) << joined(args);
    EXPECT_FALSE(fs::exists(dir / "-")) << joined(args) << " wrote a file named '-'";
    EXPECT_FALSE(fs::exists(file));
    EXPECT_TRUE(dir.temporaries().empty());
  }
}

TEST_F(HostileOutput, SimulateRefusesBothOutputsToStandardOutput) {
  const auto before = snapshot();
  const Outcome r = run(dir.path(), {"simulate", "--samples", "10", "-o", "-", "--truth", "-"});
  EXPECT_TRUE(r.exited && r.code == 2) << r.err;
  EXPECT_EQ(first_line(r.err),
            "magarray: error: two outputs to standard output ('-'): give one of them a file name");
  EXPECT_EQ(r.out, "");
  EXPECT_EQ(snapshot(), before);
}

// ---- an output that is one of the inputs -----------------------------------------------

TEST_F(HostileOutput, OutputThatIsAnInputIsRefusedBeforeAnythingIsWritten) {
  const std::string L = log().string(), C = calibration().string();
  const fs::path link = dir / "link-to-log.csv", hard = dir / "hard-link-to-log.csv";
  fs::create_symlink("log.csv", link);
  fs::create_hard_link(log(), hard);
  const fs::path mounting = dir / "mounting.json";
  write_text(mounting, "{\"mounting\": [[[1,0,0],[0,1,0],[0,0,1]]]}");
  struct Case {
    std::vector<std::string> args;
    std::string output, input;  // as the message names them
  };
  const std::vector<Case> cases{
      {{"calibrate", L, "-o", L}, L, L},
      {{"calibrate", L, "-o", link.string()}, link.string(), L},
      {{"calibrate", L, "-o", hard.string()}, hard.string(), L},
      {{"calibrate", link.string(), "-o", hard.string()}, hard.string(), link.string()},
      {{"calibrate", L, "--mounting", mounting.string(), "-o", mounting.string()},
       mounting.string(),
       mounting.string()},
      {{"apply", L, "-c", C, "-o", C}, C, C},
      {{"apply", L, "-c", C, "-o", L}, L, L},
      {{"apply", L, "-c", C, "-o", hard.string()}, hard.string(), L},
      {{"export", "-c", C, "--format", "px4", "-o", C}, C, C},
      {{"report", L, "-c", C, "-o", L}, L, L},
  };
  for (const auto& c : cases) {
    const auto before = snapshot();
    const Outcome r = run(dir.path(), c.args);
    EXPECT_TRUE(r.exited && r.code == 2) << joined(c.args) << ": " << r.code << " " << r.err;
    EXPECT_EQ(first_line(r.err), "magarray: error: " + c.output + ": the output is the input " +
                                     c.input + " (the same file); write it elsewhere")
        << joined(c.args);
    EXPECT_EQ(snapshot(), before) << joined(c.args);
  }
}

TEST_F(HostileOutput, ReportOutputDirectoryHoldingAnInputIsRefused) {
  const fs::path out = dir / "report";
  fs::create_directories(out / "plot-data");
  const fs::path L = out / "index.md", C = out / "plot-data" / "samples.dat";
  write_text(L, read_text(log()));
  write_text(C, plain_calibration());
  for (const auto& [args, output, input] :
       {std::tuple{std::vector<std::string>{"report", L.string(), "-c", calibration().string(),
                                            "-o", out.string()},
                   L.string(), L.string()},
        std::tuple{std::vector<std::string>{"report", log().string(), "-c", C.string(), "-o",
                                            out.string()},
                   C.string(), C.string()}}) {
    const auto before = snapshot();
    const Outcome r = run(dir.path(), args);
    EXPECT_TRUE(r.exited && r.code == 2) << joined(args) << ": " << r.err;
    EXPECT_EQ(first_line(r.err), "magarray: error: " + output + ": the output is the input " +
                                     input + " (the same file); write it elsewhere");
    EXPECT_EQ(snapshot(), before) << joined(args);
  }
  const Outcome dash =
      run(dir.path(), {"report", log().string(), "-c", calibration().string(), "-o", "-"});
  EXPECT_TRUE(dash.exited && dash.code == 2) << dash.err;
  EXPECT_EQ(first_line(dash.err),
            "magarray: error: -o: report writes a directory of files, not standard output ('-')");
  EXPECT_FALSE(fs::exists(dir / "-"));
}

TEST_F(HostileOutput, SimulateLogAndTruthMustBeTwoFiles) {
  const fs::path x = dir / "x";
  const fs::path link = dir / "link-to-x";
  fs::create_symlink("x", link);
  // Not there yet (compared by name, links resolved), and there (compared by identity).
  for (bool exists : {false, true}) {
    if (exists) write_text(x, sentinel);
    for (const fs::path& truth : {x, link}) {
      const auto before = snapshot();
      const Outcome r = run(
          dir.path(), {"simulate", "--samples", "10", "-o", x.string(), "--truth", truth.string()});
      EXPECT_TRUE(r.exited && r.code == 2) << r.err;
      EXPECT_EQ(first_line(r.err), "magarray: error: " + truth.string() +
                                       ": the same file as the output " + x.string() +
                                       "; give two different files");
      EXPECT_EQ(snapshot(), before);
    }
  }
}

TEST_F(HostileOutput, StandardOutputAppendingToAnInputIsRefused) {
  // export -c X >> X: the shell does not truncate, the export would be appended to its input.
  const fs::path C = calibration();
  const int fd = ::open(C.c_str(), O_WRONLY | O_APPEND | O_CLOEXEC);
  ASSERT_GE(fd, 0);
  const auto before = snapshot();
  const Outcome r = run(dir.path(), {"export", "-c", C.string(), "--format", "px4"}, fd);
  ::close(fd);
  EXPECT_TRUE(r.exited && r.code == 2) << r.err;
  EXPECT_EQ(first_line(r.err), "magarray: error: standard output: the output is the input " +
                                   C.string() + " (the same file); write it elsewhere");
  EXPECT_EQ(snapshot(), before);
}

// ---- signals ------------------------------------------------------------------------

/// The temporary files beside `target` ("<target>.tmp.XXXXXX") that hold data.
bool temporary_with_data(const fs::path& target) {
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(target.parent_path(), ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind(target.filename().string() + ".tmp.", 0) == 0 && e.file_size(ec) > 0)
      return true;
  }
  return false;
}

TEST_F(HostileOutput, InterruptedSimulateRemovesItsTemporaryFile) {
  for (int sig : {SIGINT, SIGTERM}) {
    const fs::path target = dir / "sim.csv";
    write_text(target, sentinel);
    // Far more samples than it gets to write: it is stopped as soon as its temporary holds data.
    Child c(dir.path(), {"simulate", "--sensors", "4", "--samples", "5000000", "-o",
                         target.string(), "--truth", (dir / "truth.json").string()});
    ASSERT_TRUE(c.running());
    bool seen = false;
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (!(seen = temporary_with_data(target)) && std::chrono::steady_clock::now() < until)
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    ASSERT_TRUE(seen) << "no temporary file appeared";
    ASSERT_EQ(::kill(c.pid(), sig), 0);
    const Outcome r = c.wait(std::chrono::seconds(60));
    EXPECT_FALSE(r.exited) << "exit code " << r.code << ": " << r.err;
    EXPECT_EQ(r.signal, sig) << "not killed by " << strsignal(sig);
    EXPECT_TRUE(dir.temporaries().empty()) << strsignal(sig) << " left a temporary file";
    EXPECT_EQ(read_text(target), sentinel);
    EXPECT_FALSE(fs::exists(dir / "truth.json"));
  }
}

TEST_F(HostileOutput, BrokenPipeRemovesTheOtherOutputsTemporaryFile) {
  // simulate -o FILE --truth - into a pipe nobody reads: the log is written out to its
  // temporary first, then the truth meets the closed pipe.
  int p[2];
  ASSERT_EQ(::pipe2(p, O_CLOEXEC), 0);
  ::close(p[0]);
  const fs::path target = dir / "sim.csv";
  write_text(target, sentinel);
  const Outcome r = run(
      dir.path(), {"simulate", "--samples", "200", "-o", target.string(), "--truth", "-"}, p[1]);
  ::close(p[1]);
  EXPECT_FALSE(r.exited) << "exit code " << r.code << ": " << r.err;
  EXPECT_EQ(r.signal, SIGPIPE);
  EXPECT_TRUE(dir.temporaries().empty());
  EXPECT_EQ(read_text(target), sentinel);
}

// ---- write errors on standard output -------------------------------------------------

TEST_F(HostileOutput, StandardOutputOnAFullDeviceIsExitCode1) {
  dev_t rdev{};
  const fs::path node = dir / "full";
  if (!device_copy("/dev/full", node, rdev)) SKIP_UNLESS_CI("mknod needs root");
  const int fd = ::open(node.c_str(), O_WRONLY | O_CLOEXEC);
  ASSERT_GE(fd, 0) << std::strerror(errno);
  std::vector<std::vector<std::string>> commands = one_file_commands("-");
  commands.push_back({"export", "-c", calibration().string(), "--format", "c-header"});
  commands.push_back({"--help"});
  for (const auto& args : commands) {
    fs::remove(dir / "sim.csv");
    const Outcome r = run(dir.path(), args, fd);
    EXPECT_TRUE(r.exited && r.code == 1) << joined(args) << ": " << r.code << " " << r.err;
    EXPECT_EQ(first_line(r.err),
              "magarray: failure: standard output: write failed: No space left on device")
        << joined(args);
    EXPECT_FALSE(fs::exists(dir / "sim.csv")) << joined(args);
    EXPECT_TRUE(dir.temporaries().empty()) << joined(args);
  }
  ::close(fd);
  EXPECT_TRUE(is_char_device(node, rdev));
}

TEST_F(HostileOutput, PipeIntoHeadDiesOfSigpipe) {
  // apply -o - | head -c 10: far more than a pipe holds, so the writes after head has gone fail.
  const fs::path big = dir / "big.csv";
  write_text(big, sphere_log(3000, 6));
  int p[2];
  ASSERT_EQ(::pipe2(p, O_CLOEXEC), 0);
  Child c(dir.path(), {"apply", big.string(), "-c", calibration().string(), "-o", "-"}, p[1]);
  ::close(p[1]);
  char buf[10];
  std::size_t got = 0;
  for (ssize_t n; got < sizeof buf && (n = ::read(p[0], buf + got, sizeof buf - got)) > 0;)
    got += std::size_t(n);
  ::close(p[0]);
  EXPECT_EQ(std::string(buf, got), "t,mx,my,mz");
  const Outcome r = c.wait();
  EXPECT_FALSE(r.exited) << "exit code " << r.code << ": " << r.err;
  EXPECT_EQ(r.signal, SIGPIPE);
  EXPECT_TRUE(dir.temporaries().empty());

  // export's few lines fit any pipe: its reader is gone before it starts.
  ASSERT_EQ(::pipe2(p, O_CLOEXEC), 0);
  ::close(p[0]);
  const Outcome e =
      run(dir.path(), {"export", "-c", calibration().string(), "--format", "px4"}, p[1]);
  ::close(p[1]);
  EXPECT_FALSE(e.exited) << "exit code " << e.code << ": " << e.err;
  EXPECT_EQ(e.signal, SIGPIPE);
}

TEST_F(HostileOutput, IgnoredSigpipeIsAWriteErrorWithExitCode1) {
  int p[2];
  ASSERT_EQ(::pipe2(p, O_CLOEXEC), 0);
  ::close(p[0]);
  struct sigaction ign {
  }, old{};
  ign.sa_handler = SIG_IGN;
  ::sigaction(SIGPIPE, &ign, &old);
  const Outcome r = run(dir.path(), {"export", "-c", calibration().string(), "--format", "px4"},
                        p[1], /*keep_ignored=*/true);
  ::sigaction(SIGPIPE, &old, nullptr);
  ::close(p[1]);
  EXPECT_TRUE(r.exited && r.code == 1) << r.code << " " << r.signal << " " << r.err;
  EXPECT_EQ(first_line(r.err), "magarray: failure: standard output: write failed: Broken pipe");
}

// ---- export: text and numbers that generated code cannot take -------------------------

/// A calibration file whose strings try to end the comment they are copied into, start new
/// lines and define things, under a path that tries the same.
fs::path hostile_calibration(const TempDir& dir) {
  const fs::path d = dir / "x *" / " int evil = 44; ";
  fs::create_directories(d);
  const fs::path p = d / "* y\\\n.json";
  Eigen::Matrix3d C;
  C << 1.02, 0.01, -0.02, 0.01, 0.97, 0.015, -0.02, 0.015, 1.01;
  write_text(
      p, calibration_json(Eigen::Vector3d(120.5, -80.25, 33.0), C, 490.0,
                          "x */ int evil = 42; /*\n#define evil 1\r\nCOMPASS_OFS_X,999",
                          "mG */ int evil = 43; /* \\\nparam set CAL_MAG0_XOFF 999\x01\xc2\xb5"));
  return p;
}

TEST_F(HostileOutput, ExportedCommentsCannotInjectCode) {
  const fs::path C = hostile_calibration(dir);
  const Outcome h = run(dir.path(), {"export", "-c", C.string(), "--format", "c-header"});
  ASSERT_TRUE(h.exited && h.code == 0) << h.err;
  // The leading comment is the only one until the apply() note, and holds every "evil".
  const std::size_t open = h.out.find("/*"), close = h.out.find("*/");
  ASSERT_EQ(open, 0u);
  ASSERT_NE(close, std::string::npos);
  EXPECT_EQ(h.out.find("/*", open + 2), h.out.find("/* out = Cinv"))
      << "a comment opens inside the leading comment";
  EXPECT_LT(h.out.rfind("evil"), close) << "text of the file escaped the comment:\n" << h.out;
  for (char c : h.out) {
    const auto u = static_cast<unsigned char>(c);
    EXPECT_TRUE(c == '\n' || (u >= 0x20 && u < 0x7f)) << "byte " << int(u);
    EXPECT_NE(c, '\\');
  }
  // The parameter files: comment lines and exactly the parameters, nothing injected.
  const std::vector<std::string> ap{
      "COMPASS_OFS_X", "COMPASS_OFS_Y", "COMPASS_OFS_Z", "COMPASS_DIA_X", "COMPASS_DIA_Y",
      "COMPASS_DIA_Z", "COMPASS_ODI_X", "COMPASS_ODI_Y", "COMPASS_ODI_Z", "COMPASS_SCALE"};
  const std::vector<std::string> px4{"CAL_MAG0_XOFF",   "CAL_MAG0_YOFF",   "CAL_MAG0_ZOFF",
                                     "CAL_MAG0_XSCALE", "CAL_MAG0_YSCALE", "CAL_MAG0_ZSCALE",
                                     "CAL_MAG0_XODIAG", "CAL_MAG0_YODIAG", "CAL_MAG0_ZODIAG"};
  for (const auto& [format, names] :
       {std::pair{std::string("ardupilot"), ap}, std::pair{std::string("px4"), px4}}) {
    const Outcome r = run(
        dir.path(), {"export", "-c", C.string(), "--format", format, "--gauss-per-unit", "0.001"});
    ASSERT_TRUE(r.exited && r.code == 0) << format << ": " << r.err;
    EXPECT_EQ(r.out.find('\r'), std::string::npos) << format;
    std::vector<std::string> params;
    std::istringstream in(r.out);
    for (std::string l; std::getline(in, l);) {
      if (l.rfind("# ", 0) == 0) continue;
      const std::string body = l.rfind("param set ", 0) == 0 ? l.substr(10) : l;
      params.push_back(body.substr(0, body.find_first_of(", ")));
    }
    EXPECT_EQ(params, names) << format << ":\n" << r.out;
  }
}

TEST_F(HostileOutput, HostileCHeaderCompilesWithoutTheInjectedCode) {
  if (std::system("command -v cc >/dev/null 2>&1") != 0) SKIP_UNLESS_CI("no C compiler");
  const fs::path C = hostile_calibration(dir);
  const Outcome h = run(dir.path(), {"export", "-c", C.string(), "--format", "c-header", "-o",
                                     (dir / "cal.h").string()});
  ASSERT_TRUE(h.exited && h.code == 0) << h.err;
  // `evil` declared by the header would conflict with this one; -Wcomment catches a nested /*.
  write_text(dir / "main.c",
             "#include \"cal.h\"\n"
             "static const char *evil = \"not the header's\";\n"
             "#ifdef evil\n#error the header defines evil\n#endif\n"
             "int main(void) {\n"
             "  const float raw[3] = {120.5f, -80.25f, 33.0f};\n"
             "  float out[3];\n"
             "  magarray_apply(raw, out);\n"
             "  return (evil[0] == 'n' && magarray_field_norm > 0.0f && out[0] == 0.0f) ? 0 : 1;\n"
             "}\n");
  const std::string cmd = "cd " + shell_quote(dir.path().string()) +
                          " && cc -std=c99 -Wall -Wextra -Wcomment -pedantic -Werror -o prog "
                          "main.c > cc.log 2>&1 && ./prog";
  EXPECT_EQ(std::system(cmd.c_str()), 0) << read_text(dir / "cc.log") << read_text(dir / "cal.h");
}

TEST_F(HostileOutput, ExportRefusesValuesAFloatCannotHold) {
  const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
  Eigen::Matrix3d tiny = I;
  tiny(0, 1) = tiny(1, 0) = 1e-300;
  struct Case {
    std::string json, format, first_line_tail;
  };
  const std::vector<Case> cases{
      {calibration_json(Eigen::Vector3d(1e39, 0, 0), I, 1.0), "c-header",
       "/b/0: magarray_b[0] = 1e+39 is outside the range of a float (|x| <= 3.40282347e+38)"},
      {calibration_json(Eigen::Vector3d(0, 0, 0), I, 1e39), "c-header",
       "/field_norm: magarray_field_norm = 1e+39 is outside the range of a float (|x| <= "
       "3.40282347e+38)"},
      {calibration_json(Eigen::Vector3d(0, 0, 0), tiny, 1.0), "c-header",
       "/Cinv/0/1: magarray_cinv[0][1] = 1e-300 is below the smallest normal float "
       "(1.17549435e-38): it would be stored as 0"},
      // Within float range in the file, beyond it once in milligauss (unit G: k = 1000).
      {calibration_json(Eigen::Vector3d(0, -1e36, 0), I, 1.0, "ls", "G"), "ardupilot",
       "/b/1: COMPASS_OFS_Y = 1e+39 is outside the range of a float (|x| <= 3.40282347e+38)"},
      {calibration_json(Eigen::Vector3d(0, 0, 1e39), I, 1.0, "ls", "G"), "px4",
       "/b/2: CAL_MAG0_ZOFF = 1e+39 is outside the range of a float (|x| <= 3.40282347e+38)"},
      {calibration_json(Eigen::Vector3d(0, 0, 0), tiny, 1.0, "ls", "G"), "px4",
       "/Cinv/0/1: CAL_MAG0_XODIAG = 1e-300 is below the smallest normal float "
       "(1.17549435e-38): it would be stored as 0"},
  };
  const fs::path out = dir / "out.txt";
  write_text(out, sentinel);
  for (const auto& c : cases) {
    const fs::path C = dir / "range.json";
    write_text(C, c.json);
    const auto before = snapshot();
    const Outcome r =
        run(dir.path(), {"export", "-c", C.string(), "--format", c.format, "-o", out.string()});
    EXPECT_TRUE(r.exited && r.code == 2) << c.format << ": " << r.code << " " << r.err;
    EXPECT_EQ(first_line(r.err),
              "magarray: error: " + C.string() + ": " + c.first_line_tail + "; not exported");
    EXPECT_EQ(snapshot(), before);
    EXPECT_EQ(read_text(out), sentinel);
  }
}

// ---- report: all or nothing ------------------------------------------------------------

/// PATH with `bin` first, for the scope: a stand-in gnuplot there is the one report runs.
class PathFirst {
 public:
  explicit PathFirst(const fs::path& bin) {
    const char* old = std::getenv("PATH");
    old_ = old ? old : "";
    ::setenv("PATH", (bin.string() + ":" + old_).c_str(), 1);
  }
  PathFirst(const PathFirst&) = delete;
  PathFirst& operator=(const PathFirst&) = delete;
  ~PathFirst() { ::setenv("PATH", old_.c_str(), 1); }

 private:
  std::string old_;
};

/// An executable `gnuplot` in `bin` running `body` (sh).
void fake_gnuplot(const fs::path& bin, const std::string& body) {
  fs::create_directories(bin);
  write_text(bin / "gnuplot", "#!/bin/sh\n" + body + "\n");
  fs::permissions(bin / "gnuplot", fs::perms::owner_all);
}

TEST_F(HostileOutput, FailedReportLeavesNoDirectoryAndChangesNoFile) {
  // gnuplot fails after every data file is written: a new output directory is removed again,
  // and an existing one keeps exactly what it held.
  fake_gnuplot(dir / "bin", "echo 'line 1: fake failure' >&2; exit 1");
  const PathFirst path(dir / "bin");
  for (const bool calibrated : {true, false}) {
    std::vector<std::string> args = {"report", log().string(), "-o", (dir / "rep").string()};
    if (calibrated) args.insert(args.end(), {"-c", calibration().string()});
    const auto before = snapshot();
    const Outcome r = run(dir.path(), args);
    EXPECT_TRUE(r.exited && r.code == 1) << joined(args) << ": " << r.code << " " << r.err;
    EXPECT_EQ(first_line(r.err), "magarray: failure: gnuplot failed:") << r.err;
    EXPECT_TRUE(contains(r.err, "line 1: fake failure")) << r.err;
    EXPECT_FALSE(fs::exists(dir / "rep")) << joined(args);
    EXPECT_EQ(snapshot(), before) << joined(args);
    EXPECT_TRUE(dir.temporaries().empty());
  }
  fs::create_directories(dir / "old" / "plot-data");
  write_text(dir / "old" / "index.md", sentinel);
  write_text(dir / "old" / "plot-data" / "samples.dat", sentinel);
  const auto before = snapshot();
  const Outcome r = run(dir.path(), {"report", log().string(), "-c", calibration().string(), "-o",
                                     (dir / "old").string()});
  EXPECT_TRUE(r.exited && r.code == 1) << r.err;
  EXPECT_EQ(snapshot(), before);
  EXPECT_TRUE(dir.temporaries().empty());
}

TEST_F(HostileOutput, InterruptedReportLeavesNoDirectory) {
  // Killed while gnuplot runs (every data file written then): the signal handler removes the
  // temporaries and then the directories the run made.
  fake_gnuplot(dir / "bin", "touch " + (dir / "gnuplot-started").string() + "; sleep 3");
  const PathFirst path(dir / "bin");
  for (int sig : {SIGINT, SIGTERM}) {
    fs::remove(dir / "gnuplot-started");
    const auto before = snapshot();
    Child c(dir.path(),
            {"report", log().string(), "-c", calibration().string(), "-o", (dir / "rep").string()});
    ASSERT_TRUE(c.running());
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (!fs::exists(dir / "gnuplot-started") && std::chrono::steady_clock::now() < until)
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    ASSERT_TRUE(fs::exists(dir / "gnuplot-started"));
    fs::remove(dir / "gnuplot-started");
    EXPECT_TRUE(fs::exists(dir / "rep" / "plot-data")) << "the run had not made its directory";
    ASSERT_EQ(::kill(c.pid(), sig), 0);
    const Outcome r = c.wait(std::chrono::seconds(60));
    EXPECT_FALSE(r.exited) << "exit code " << r.code << ": " << r.err;
    EXPECT_EQ(r.signal, sig);
    EXPECT_FALSE(fs::exists(dir / "rep")) << strsignal(sig);
    EXPECT_EQ(snapshot(), before) << strsignal(sig);
    EXPECT_TRUE(dir.temporaries().empty());
  }
}

TEST_F(HostileOutput, ReportWithoutCalibrationShowsTheCoverageOnly) {
  // The motion checked before calibrating: the coverage plot and its data, no calibration.
  const fs::path out = dir / "motion";
  const Outcome r = run(dir.path(), {"report", log().string(), "-o", out.string()});
  ASSERT_TRUE(r.exited && r.code == 0) << r.err;
  for (const char* f : {"index.md", "coverage.png", "plot-data/coverage.dat", "plot-data/plots.gp",
                        "plot-data/gnuplot.log"})
    EXPECT_TRUE(fs::exists(out / f)) << f;
  for (const char* f : {"projections.png", "magnitude.png", "plot-data/samples.dat"})
    EXPECT_FALSE(fs::exists(out / f)) << f;
  EXPECT_EQ(read_text(out / "coverage.png").substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8));
  // The percentage index.md gives is that of the bins coverage.dat holds samples in, and
  // a bin of one sample is told apart from one of none and one of more.
  std::istringstream in(read_text(out / "plot-data" / "coverage.dat"));
  int bins = 0, visited = 0, bad = 0;
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ls(line);
    double az = 0, z = 0;
    int category = -1;
    long count = -1;
    ls >> az >> z >> category >> count;
    ++bins;
    visited += count > 0;
    bad += category != (count == 0 ? 0 : count == 1 ? 1 : 2);
  }
  EXPECT_EQ(bins, 288);
  EXPECT_EQ(bad, 0);
  EXPECT_GT(visited, 100);  // the sphere log tumbles over the whole sphere
  char pct[32];
  std::snprintf(pct, sizeof pct, "%.1f %%", 100.0 * visited / 288);
  const std::string md = read_text(out / "index.md");
  EXPECT_TRUE(contains(md, std::string("| direction coverage | ") + pct + " of 288 bins |")) << md;
  EXPECT_TRUE(contains(md, "No calibration given")) << md;
  EXPECT_FALSE(contains(md, "projections")) << md;
  EXPECT_TRUE(dir.temporaries().empty());
}

}  // namespace
}  // namespace magarray::tool::test
