// Hostile and damaged input to `magarray`: exit code, first line of the message, files untouched.
#include "cli_util.hpp"
#include "json_io.hpp"

#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>

#include <charconv>
#include <cmath>
#include <random>
#include <sstream>

namespace magarray::tool::test {
namespace {

constexpr const char* sentinel = "previous output: must survive a failed run\n";

/// Runs `script` with bash; stdout and stderr captured (stdin as the script sets it).
RunResult run_shell(const std::string& script, const std::string& scratch) {
  const std::string out = scratch + "/.out", err = scratch + "/.err";
  const std::string cmd =
      "bash -c " + shell_quote(script) + " >" + shell_quote(out) + " 2>" + shell_quote(err);
  const int status = std::system(cmd.c_str());
  RunResult r;
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  r.out = read_text(out);
  r.err = read_text(err);
  fs::remove(out);
  fs::remove(err);
  return r;
}

std::string cli() { return shell_quote(MAGARRAY_CLI_PATH); }

/// A single-sensor log: field of norm F at directions drawn by `direction`, through a fixed
/// soft iron C and bias b, plus N(0, σ²) per axis.
template <class Direction>
std::string log_of(std::size_t n, double F, double sigma, std::uint64_t seed, Direction direction) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> noise(0.0, sigma);
  Eigen::Matrix3d C;
  C << 1.05, 0.02, -0.01, 0.02, 0.97, 0.03, -0.01, 0.03, 1.01;
  const Eigen::Vector3d b(120.0, -80.0, 45.0);
  std::string s = "mx,my,mz\n";
  for (std::size_t k = 0; k < n; ++k) {
    const Eigen::Vector3d u = direction(rng, k);
    const Eigen::Vector3d m = C * (F * u) + b + Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
    s += num(m(0)) + "," + num(m(1)) + "," + num(m(2)) + "\n";
  }
  return s;
}

/// Uniform random directions, each independent of the one before (no motion order at all).
Eigen::Vector3d random_direction(std::mt19937_64& rng, std::size_t) {
  std::normal_distribution<double> g(0.0, 1.0);
  Eigen::Vector3d u(g(rng), g(rng), g(rng));
  return u.normalized();
}

/// A continuous tumble covering the sphere.
Eigen::Vector3d tumble(std::mt19937_64&, std::size_t k) {
  const double t = static_cast<double>(k) * 0.01;
  const double z = std::cos(0.37 * t);
  const double r = std::sqrt(std::max(0.0, 1 - z * z));
  return {r * std::cos(t * 2.1), r * std::sin(t * 2.1), z};
}

class Hostile : public ::testing::Test {
 protected:
  TempDir dir;
  std::string p(const std::string& name) const { return (dir / name).string(); }

  /// A good full-sphere log of n rows.
  std::string good_log(const std::string& name = "good.csv", std::size_t n = 2000) {
    const std::string path = p(name);
    if (!fs::exists(path)) write_text(path, log_of(n, 500.0, 1.0, 11, tumble));
    return path;
  }
  /// A calibration of good_log().
  std::string good_calibration() {
    const std::string out = p("good.json");
    if (!fs::exists(out)) {
      const RunResult r = run_magarray({"calibrate", good_log(), "-o", out, "-q"});
      EXPECT_EQ(r.code, 0) << r.err;
    }
    return out;
  }
  /// `out` holds the sentinel; after a refused run it must still, and no temporary remains.
  void expect_untouched(const std::string& out) {
    EXPECT_EQ(read_text(out), sentinel) << out << " was changed";
    EXPECT_TRUE(dir.temporaries().empty()) << "temporary file left behind";
  }
};

// ---- deep JSON -------------------------------------------------------------------------

TEST_F(Hostile, DeeplyNestedJsonIsRefusedWithItsPosition) {
  // 10^5 levels under an unknown key: the parser and the readers of its result would recurse.
  const std::string deep = std::string(100000, '[') + std::string(100000, ']');
  std::string cal = read_text(good_calibration());
  cal.insert(cal.find('{') + 1, "\n  \"junk\": " + deep + ",");
  write_text(p("deep.json"), cal);
  write_text(p("mount.json"), "{\"mounting\": " + deep + "}");
  const std::string out = p("out");
  write_text(out, sentinel);
  const std::vector<std::vector<std::string>> runs = {
      {"apply", good_log(), "-c", p("deep.json"), "-o", out},
      {"export", "-c", p("deep.json"), "--format", "px4", "-o", out},
      {"report", good_log(), "-c", p("deep.json"), "-o", p("report-dir")},
      {"calibrate", good_log(), "--mounting", p("mount.json"), "-o", out}};
  for (const auto& args : runs) {
    const RunResult r = run_magarray(args);
    EXPECT_EQ(r.code, 2) << args[0] << ": " << r.err;
    const std::string file = args[0] == "calibrate" ? p("mount.json") : p("deep.json");
    const std::string where = args[0] == "calibrate" ? ":1:" : ":2:";
    EXPECT_TRUE(contains(first_line(r.err), file + where)) << r.err;
    EXPECT_TRUE(contains(first_line(r.err), "nested deeper than 64 levels")) << r.err;
    expect_untouched(out);
  }
  EXPECT_FALSE(fs::exists(p("report-dir")));
  // Nesting within the limit under an unknown key is kept as it is.
  std::string ok = read_text(good_calibration());
  ok.insert(ok.find('{') + 1, "\n  \"junk\": [[[[[[1]]]]]],");
  write_text(p("ok.json"), ok);
  const RunResult r =
      run_magarray({"export", "-c", p("ok.json"), "--format", "px4", "--gauss-per-unit", "1"});
  EXPECT_EQ(r.code, 0) << r.err;
}

// ---- numeric options -------------------------------------------------------------------

TEST_F(Hostile, EveryNumericOptionRefusesNonNumbersAndOutOfRangeValues) {
  const std::string log = good_log(), cal = good_calibration(), out = p("out");
  write_text(out, sentinel);
  struct Case {
    std::vector<std::string> base;
    std::string option;
    std::vector<std::string> bad;
  };
  const std::vector<std::string> not_numbers = {"", "nan", "inf", "-inf", "+-5", "1e400", "x"};
  const auto with = [&](std::vector<std::string> v, std::vector<std::string> more) {
    v.insert(v.end(), more.begin(), more.end());
    return v;
  };
  const std::vector<std::string> calibrate = {"calibrate", log, "-o", out};
  const std::vector<std::string> simulate = {"simulate", "--samples", "10", "-o", out};
  const std::vector<std::string> report = {"report", log, "-c", cal, "-o", p("rep")};
  const std::vector<std::string> exp = {"export", "-c", cal, "--format", "px4", "-o", out};
  const std::vector<Case> cases = {
      {calibrate, "--field-norm", with(not_numbers, {"0", "-1"})},
      {calibrate, "--noise-sigma", with(not_numbers, {"-1"})},
      {calibrate, "--sensor-range", with(not_numbers, {"0", "-5"})},
      {with(calibrate, {"--method", "ml"}), "--max-samples", {"", "0", "-5", "1.5", "x"}},
      {simulate, "--sensors", {"", "0", "65", "-1", "2.5", "nan"}},
      {{"simulate", "-o", out}, "--samples", {"", "0", "-5", "1e3", "nan"}},
      {simulate, "--seed", {"", "-1", "x", "1.5"}},
      {simulate, "--noise-sigma", with(not_numbers, {"-1"})},
      {simulate, "--bias-std", with(not_numbers, {"-1"})},
      {simulate, "--field-norm", with(not_numbers, {"0", "-1"})},
      {simulate, "--tilt-amplitude", with(not_numbers, {"-1", "91"})},
      {simulate, "--mounting-std", with(not_numbers, {"-1", "91"})},
      {simulate, "--soft-iron-std", with(not_numbers, {"-1", "2"})},
      {simulate, "--rate", with(not_numbers, {"0", "-1"})},
      {report, "--max-points", {"", "0", "-1", "1.5", "nan"}},
      {exp, "--gauss-per-unit", with(not_numbers, {"0", "-1"})},
      {exp, "--instance", {"", "-1", "4", "1.5", "x"}},
  };
  for (const Case& c : cases) {
    for (const std::string& v : c.bad) {
      const RunResult r = run_magarray(with(c.base, {c.option, v}));
      EXPECT_EQ(r.code, 2) << c.option << " '" << v << "': " << r.err;
      EXPECT_TRUE(contains(first_line(r.err), c.option)) << c.option << " '" << v << "': " << r.err;
      expect_untouched(out);
    }
  }
  EXPECT_FALSE(fs::exists(p("rep")));
  // An empty file name is no file name.
  for (const auto& args : std::vector<std::vector<std::string>>{
           {"calibrate", log, "-o", ""},
           {"calibrate", "", "-o", out},
           {"apply", log, "-c", "", "-o", out},
           {"simulate", "--samples", "10", "-o", out, "--truth", ""}}) {
    const RunResult r = run_magarray(args);
    EXPECT_EQ(r.code, 2) << r.err;
    // --truth is optional: an empty value reaches the output check, with its own words.
    EXPECT_TRUE(contains(first_line(r.err), "'' is empty: a file name is needed") ||
                contains(first_line(r.err), "an output file name is empty"))
        << r.err;
    expect_untouched(out);
  }
  // The review's cases by name: the message names the option that is wrong.
  const RunResult bias = run_magarray(with(simulate, {"--bias-std", "inf", "--seed", "3"}));
  EXPECT_TRUE(contains(first_line(bias.err), "--bias-std")) << bias.err;
  const RunResult zero = run_magarray(with(report, {"--max-points", "0"}));
  EXPECT_EQ(zero.code, 2) << zero.err;
}

// ---- reading -------------------------------------------------------------------------

TEST_F(Hostile, ReadErrorMidFileIsAFailureAndWritesNothing) {
  const std::string log = good_log("big.csv", 4000), cal = good_calibration(), out = p("out");
  ASSERT_GT(fs::file_size(log), 3u * 65536u);
  write_text(out, sentinel);
  const std::string env = "ASAN_OPTIONS=verify_asan_link_order=0:detect_leaks=0 LD_PRELOAD=" +
                          shell_quote(MAGARRAY_FAIL_READ_PATH) +
                          " MAGARRAY_FAIL_READ_SUFFIX=/big.csv MAGARRAY_FAIL_READ_AFTER=65536 ";
  for (const std::string& cmd :
       {"calibrate " + shell_quote(log) + " -o " + shell_quote(out),
        "apply " + shell_quote(log) + " -c " + shell_quote(cal) + " -o " + shell_quote(out)}) {
    const RunResult r = run_shell(env + cli() + " " + cmd, dir.path().string());
    EXPECT_EQ(r.code, 1) << cmd << ": " << r.err;
    EXPECT_TRUE(contains(first_line(r.err), log + ": read error after line")) << r.err;
    expect_untouched(out);
  }
  // The shim itself passes reads through when the limit is not reached.
  const RunResult fine = run_shell(
      "LD_PRELOAD=" + shell_quote(MAGARRAY_FAIL_READ_PATH) +
          " ASAN_OPTIONS=verify_asan_link_order=0:detect_leaks=0 MAGARRAY_FAIL_READ_SUFFIX=/big.csv"
          " MAGARRAY_FAIL_READ_AFTER=100000000 " +
          cli() + " calibrate " + shell_quote(log) + " -q -o " + shell_quote(p("fine.json")),
      dir.path().string());
  EXPECT_EQ(fine.code, 0) << fine.err;
}

TEST_F(Hostile, AliasColumnsForOneAxisAreRefusedNamingBoth) {
  const std::string out = p("out");
  write_text(out, sentinel);
  const std::vector<std::pair<std::string, std::string>> headers = {
      {"m0_x,m0_y,m0_z,m1_x,m1_y,m1_z,m01_x",
       "columns 'm1_x' and 'm01_x' both name axis x of sensor 1"},
      {"m0_x,m0_y,m0_z,m00_x,m00_y,m00_z",
       "columns 'm0_x' and 'm00_x' both name axis x of sensor 0"}};
  for (const auto& [header, names] : headers) {
    std::string csv = header + "\n";
    const std::size_t cols =
        static_cast<std::size_t>(std::count(header.begin(), header.end(), ','));
    for (int k = 0; k < 30; ++k) {
      for (std::size_t c = 0; c <= cols; ++c)
        csv += (c ? "," : "") + num(100.0 + static_cast<double>(k) * static_cast<double>(c + 1));
      csv += "\n";
    }
    write_text(p("alias.csv"), csv);
    const RunResult r = run_magarray({"calibrate", p("alias.csv"), "-o", out});
    EXPECT_EQ(r.code, 2) << header << ": " << r.err;
    EXPECT_TRUE(contains(first_line(r.err), names)) << r.err;
    EXPECT_TRUE(contains(first_line(r.err), p("alias.csv") + ":1:")) << r.err;
    expect_untouched(out);
  }
  // The same role twice in --columns, and one column given two roles.
  for (const auto& [spec, what] : std::vector<std::pair<std::string, std::string>>{
           {"mx=mx,my=my,mz=mz,mx=my", "role 'mx' is given twice"},
           {"mx=mx,my=mx,mz=mz", "column 'mx' is given two roles"}}) {
    const RunResult r = run_magarray({"calibrate", good_log(), "--columns", spec, "-o", out});
    EXPECT_EQ(r.code, 2) << spec << ": " << r.err;
    EXPECT_TRUE(contains(first_line(r.err), what)) << r.err;
    expect_untouched(out);
  }
}

TEST_F(Hostile, SignAfterPlusAndOutOfRangeNumbersAreCalledSo) {
  const std::string out = p("out");
  write_text(out, sentinel);
  for (const auto& [cell, what] : std::vector<std::pair<std::string, std::string>>{
           {"+-5", "malformed number '+-5'"},
           {"++5", "malformed number '++5'"},
           {"1e400", "number out of range '1e400'"},
           {"-1e-400", "number out of range '-1e-400'"}}) {
    std::string csv = read_text(good_log());
    const std::size_t line3 = csv.find('\n', csv.find('\n') + 1) + 1;
    csv.replace(line3, csv.find(',', line3) - line3, cell);
    write_text(p("cell.csv"), csv);
    const RunResult r = run_magarray({"calibrate", p("cell.csv"), "-o", out});
    EXPECT_EQ(r.code, 2) << cell << ": " << r.err;
    EXPECT_TRUE(contains(first_line(r.err), p("cell.csv") + ":3:1: " + what)) << r.err;
    expect_untouched(out);
  }
  // One '+' is a number.
  std::string csv = read_text(good_log());
  const std::size_t line3 = csv.find('\n', csv.find('\n') + 1) + 1;
  csv.insert(line3, "+");
  write_text(p("plus.csv"), csv);
  EXPECT_EQ(run_magarray({"calibrate", p("plus.csv"), "-q", "-o", p("plus.json")}).code, 0);
}

TEST_F(Hostile, OverflowingCalibrationIsRefused) {
  const std::string out = p("out");
  write_text(out, sentinel);
  Json j = parse_json_file(good_calibration());
  const Json big_R = Json::array(
      {Json::array({1e308, 0, 0}), Json::array({0, 1e308, 0}), Json::array({0, 0, 1e308})});
  const Json big_C = Json::array(
      {Json::array({1e200, 0, 0}), Json::array({0, 1e200, 0}), Json::array({0, 0, 1e200})});
  j["R"] = big_R;
  j["Cinv"] = big_C;
  write_text(p("big.json"), j.dump());
  for (const auto& args : std::vector<std::vector<std::string>>{
           {"apply", good_log(), "-c", p("big.json"), "-o", out},
           {"export", "-c", p("big.json"), "--format", "c-header", "-o", out}}) {
    const RunResult r = run_magarray(args);
    EXPECT_EQ(r.code, 2) << args[0] << ": " << r.err;
    EXPECT_TRUE(contains(first_line(r.err), p("big.json") + ": /Cinv: does not match R")) << r.err;
    expect_untouched(out);
  }
}

TEST_F(Hostile, PipesFifosAndStandardInputAreRead) {
  const std::string log = good_log();
  const RunResult file = run_magarray({"calibrate", log, "-q", "-o", p("file.json")});
  ASSERT_EQ(file.code, 0) << file.err;
  const Json expect = parse_json_file(p("file.json"));
  const auto same_calibration = [&](const std::string& path) {
    const Json j = parse_json_file(path);
    EXPECT_EQ(j["b"], expect["b"]) << path;
    EXPECT_EQ(j["R"], expect["R"]) << path;
    EXPECT_EQ(j["samples"]["used"], expect["samples"]["used"]) << path;
  };
  const std::string d = dir.path().string();
  // Standard input as "-", a pipe through /dev/stdin, a process substitution, a FIFO.
  const RunResult dash = run_shell("cat " + shell_quote(log) + " | " + cli() +
                                       " calibrate - -q -o " + shell_quote(p("dash.json")),
                                   d);
  ASSERT_EQ(dash.code, 0) << dash.err;
  same_calibration(p("dash.json"));
  const RunResult devstdin =
      run_shell("cat " + shell_quote(log) + " | " + cli() + " calibrate /dev/stdin -q -o " +
                    shell_quote(p("s.json")),
                d);
  ASSERT_EQ(devstdin.code, 0) << devstdin.err;
  same_calibration(p("s.json"));
  const RunResult subst = run_shell(
      cli() + " calibrate <(cat " + shell_quote(log) + ") -q -o " + shell_quote(p("sub.json")), d);
  ASSERT_EQ(subst.code, 0) << subst.err;
  same_calibration(p("sub.json"));
  ASSERT_EQ(::mkfifo(p("fifo").c_str(), 0600), 0);
  const RunResult fifo = run_shell("cat " + shell_quote(log) + " > " + shell_quote(p("fifo")) +
                                       " & " + cli() + " calibrate " + shell_quote(p("fifo")) +
                                       " -q -o " + shell_quote(p("fifo.json")) + "; wait",
                                   d);
  ASSERT_EQ(fifo.code, 0) << fifo.err;
  same_calibration(p("fifo.json"));
  // apply reads standard input too.
  const RunResult apply =
      run_shell("cat " + shell_quote(log) + " | " + cli() + " apply - -c " +
                    shell_quote(p("file.json")) + " -o " + shell_quote(p("applied.csv")),
                d);
  EXPECT_EQ(apply.code, 0) << apply.err;
  const std::string applied = read_text(p("applied.csv"));
  EXPECT_EQ(std::count(applied.begin(), applied.end(), '\n'), 2001);
  // An empty pipe is an empty file; a directory says so.
  const std::string out = p("out");
  write_text(out, sentinel);
  const RunResult empty =
      run_shell("printf '' | " + cli() + " calibrate - -o " + shell_quote(out), d);
  EXPECT_EQ(empty.code, 2) << empty.err;
  EXPECT_TRUE(contains(first_line(empty.err), "<stdin>: empty file")) << empty.err;
  fs::create_directory(p("adir"));
  const RunResult isdir = run_magarray({"calibrate", p("adir"), "-o", out});
  EXPECT_EQ(isdir.code, 2) << isdir.err;
  EXPECT_TRUE(contains(first_line(isdir.err), p("adir") + ": is a directory")) << isdir.err;
  const RunResult jsondir = run_magarray({"apply", log, "-c", p("adir"), "-o", out});
  EXPECT_EQ(jsondir.code, 2) << jsondir.err;
  EXPECT_TRUE(contains(first_line(jsondir.err), p("adir") + ": is a directory")) << jsondir.err;
  expect_untouched(out);
}

TEST_F(Hostile, LineLengthIsCapped) {
  const std::string out = p("out");
  write_text(out, sentinel);
  std::string csv = read_text(good_log());
  csv.insert(csv.find('\n', csv.find('\n') + 1), std::string(2u << 20, '7'));
  write_text(p("long.csv"), csv);
  const RunResult r = run_magarray({"calibrate", p("long.csv"), "-o", out});
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_TRUE(contains(first_line(r.err), p("long.csv") + ":2:1: line longer than 1 MiB")) << r.err;
  expect_untouched(out);
  // /dev/zero is one endless line: refused at the cap, not read until memory runs out.
  const RunResult zero = run_magarray({"calibrate", "/dev/zero", "-o", out});
  EXPECT_EQ(zero.code, 2) << zero.err;
  EXPECT_TRUE(contains(first_line(zero.err), "/dev/zero:1:1: line longer than 1 MiB")) << zero.err;
  expect_untouched(out);
}

// ---- real-world logs -------------------------------------------------------------------

TEST_F(Hostile, DiscreteOrientationsCalibrateAndAStillBoardIsRefused) {
  // 20,000 independent random orientations, σ = 1% of F: no motion order at all.
  write_text(p("points.csv"), log_of(20000, 500.0, 5.0, 21, random_direction));
  const RunResult points = run_magarray({"calibrate", p("points.csv"), "-o", p("points.json")});
  ASSERT_EQ(points.code, 0) << points.err;
  // The same field directions in a continuous motion give the same calibration.
  write_text(p("tumble.csv"), log_of(20000, 500.0, 5.0, 21, tumble));
  ASSERT_EQ(run_magarray({"calibrate", p("tumble.csv"), "-q", "-o", p("tumble.json")}).code, 0);
  const CalibrationFile a = read_calibration(p("points.json"));
  const CalibrationFile b = read_calibration(p("tumble.json"));
  EXPECT_LT((a.cal.b - b.cal.b).norm(), 1.0) << "bias differs by more than 0.2% of F";
  EXPECT_LT((a.cal.b - Eigen::Vector3d(120.0, -80.0, 45.0)).norm(), 1.0);
  // A board that never moved: one direction plus noise stays refused, with the advice.
  const std::string out = p("out");
  write_text(out, sentinel);
  write_text(p("still.csv"), log_of(20000, 500.0, 5.0, 22, [](std::mt19937_64&, std::size_t) {
               return Eigen::Vector3d(0.6, 0.0, 0.8);
             }));
  const RunResult still = run_magarray({"calibrate", p("still.csv"), "-o", out});
  EXPECT_EQ(still.code, 3) << still.err;
  EXPECT_TRUE(contains(first_line(still.err), "as when the board does not move")) << still.err;
  EXPECT_TRUE(contains(first_line(still.err), "rotate the board about the x, y and z axes"))
      << still.err;
  expect_untouched(out);
}

TEST_F(Hostile, MlThinsToMaxSamplesAndSaysSo) {
  const std::string log = good_log("ml.csv", 3000);
  const RunResult r = run_magarray(
      {"calibrate", log, "--method", "ml", "--max-samples", "500", "-o", p("ml.json")});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_TRUE(contains(r.err, "ml fits every 6-th of 3000 epochs (500; --max-samples 500)"))
      << r.err;
  const Json j = parse_json_file(p("ml.json"));
  EXPECT_EQ(j["thinned"]["fitted"], 500);
  EXPECT_EQ(j["thinned"]["stride"], 6);
  EXPECT_EQ(j["samples"]["used"], 500);
  // Without thinning nothing is said and every epoch is fitted.
  const RunResult all = run_magarray({"calibrate", log, "--method", "ml", "-o", p("all.json")});
  ASSERT_EQ(all.code, 0) << all.err;
  EXPECT_FALSE(contains(all.err, "ml fits every")) << all.err;
  EXPECT_FALSE(parse_json_file(p("all.json")).contains("thinned"));
  EXPECT_LT((read_calibration(p("ml.json")).cal.b - read_calibration(p("all.json")).cal.b).norm(),
            1.0);
}

// ---- memory stays flat (release only: label long) ---------------------------------------

/// Runs magarray with `args`, its standard input from `input` through a pipe (a `cat` child)
/// when `input` is not empty; returns the exit code and the program's own peak RSS, bytes.
std::pair<int, long> run_measured(const std::vector<std::string>& args, const std::string& input) {
  int fds[2] = {-1, -1};
  if (!input.empty() && ::pipe(fds) != 0) return {-1, 0};
  pid_t cat = -1;
  if (!input.empty()) {
    cat = ::fork();
    if (cat == 0) {
      ::dup2(fds[1], 1);
      ::close(fds[0]);
      ::close(fds[1]);
      ::execlp("cat", "cat", input.c_str(), static_cast<char*>(nullptr));
      ::_exit(127);
    }
  }
  const pid_t pid = ::fork();
  if (pid == 0) {
    if (!input.empty()) {
      ::dup2(fds[0], 0);
      ::close(fds[0]);
      ::close(fds[1]);
    }
    std::vector<char*> argv{const_cast<char*>(MAGARRAY_CLI_PATH)};
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    ::execv(MAGARRAY_CLI_PATH, argv.data());
    ::_exit(127);
  }
  if (!input.empty()) {
    ::close(fds[0]);
    ::close(fds[1]);
  }
  int status = 0;
  struct rusage ru {};
  ::wait4(pid, &status, 0, &ru);
  if (cat > 0) ::waitpid(cat, nullptr, 0);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, ru.ru_maxrss * 1024L};
}

TEST(HostileLong, CalibrateOf10MillionRowsStaysUnder64MB) {
  TempDir dir;
  const std::string log = (dir / "huge.csv").string();
  const RunResult sim = run_magarray({"simulate", "--scenario", "full-sphere", "--sensors", "1",
                                      "--samples", "10000000", "-o", log});
  ASSERT_EQ(sim.code, 0) << sim.err;
  constexpr long limit = 64L << 20;
  for (const char* method : {"ls", "akf", "consistent"}) {
    const std::string out = (dir / (std::string(method) + ".json")).string();
    const auto [code, rss] =
        run_measured({"calibrate", log, "--method", method, "-q", "-o", out}, "");
    EXPECT_EQ(code, 0) << method;
    EXPECT_LE(rss, limit) << method << ": peak RSS " << (rss >> 20) << " MiB";
    std::printf("calibrate --method %s of 10^7 rows: peak RSS %.1f MiB\n", method,
                static_cast<double>(rss) / (1 << 20));
  }
  // Standard input ("-", a pipe) streams too.
  const std::string out = (dir / "stdin.json").string();
  const auto [code, rss] = run_measured({"calibrate", "-", "-q", "-o", out}, log);
  EXPECT_EQ(code, 0);
  EXPECT_LE(rss, limit) << "stdin: peak RSS " << (rss >> 20) << " MiB";
  std::printf("calibrate - (a pipe) of 10^7 rows: peak RSS %.1f MiB\n",
              static_cast<double>(rss) / (1 << 20));
  EXPECT_EQ(parse_json_file(out)["b"], parse_json_file((dir / "consistent.json").string())["b"]);
}

// ---- delimiters, positional columns, calibrated exports --------------------------------

/// The lines of `text`, without their line breaks.
std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) out.push_back(line);
  return out;
}

/// `line` with every ',' replaced by `with`.
std::string replace_commas(const std::string& line, const std::string& with) {
  std::string s;
  for (char c : line) s += c == ',' ? with : std::string(1, c);
  return s;
}

TEST_F(Hostile, TabSemicolonSpaceAndHeaderlessLogsCalibrateAsTheCommaLog) {
  const std::vector<std::string> lines = lines_of(read_text(good_log()));
  ASSERT_EQ(lines.front(), "mx,my,mz");
  struct Variant {
    std::string name, text;
    std::vector<std::string> columns;
    std::string described;
  };
  std::vector<Variant> variants(5);
  variants[0] = {"tab.tsv", "", {}, "mx,my,mz"};
  variants[1] = {"semicolon.csv", "", {}, "mx,my,mz"};
  variants[2] = {"space.txt", "", {}, "mx,my,mz"};
  variants[3] = {"headerless.csv", "", {"--columns", "2,3,4"}, "2,3,4"};
  variants[4] = {"headerless.tsv", "", {"--columns", "mx=2,my=3,mz=4,t=1"}, "2,3,4"};
  for (std::size_t k = 0; k < lines.size(); ++k) {
    const std::string& l = lines[k];
    variants[0].text += replace_commas(l, "\t") + "\n";
    variants[1].text += replace_commas(l, ";") + "\r\n";
    variants[2].text += "  " + replace_commas(l, k % 2 ? "   " : " ") + " \n";
    if (k == 0) continue;  // Magneto-style files have no header: the first line is data
    variants[3].text += std::to_string(k) + "," + l + "\n";
    variants[4].text += num(0.02 * static_cast<double>(k)) + "\t" + replace_commas(l, "\t") + "\n";
  }
  const std::string ref_out = p("comma.json");
  const RunResult ref = run_magarray({"calibrate", good_log(), "-q", "-o", ref_out});
  ASSERT_EQ(ref.code, 0) << ref.err;
  Json want = parse_json_file(ref_out);
  for (const Variant& v : variants) {
    SCOPED_TRACE(v.name);
    write_text(p(v.name), v.text);
    const std::string out = p(v.name + ".json");
    std::vector<std::string> args = {"calibrate", p(v.name), "-q", "-o", out};
    args.insert(args.end(), v.columns.begin(), v.columns.end());
    const RunResult r = run_magarray(args);
    ASSERT_EQ(r.code, 0) << r.err;
    EXPECT_EQ(r.err, "");
    Json got = parse_json_file(out);
    // The same numbers read from any layout give the same calibration, to the bit.
    for (const char* key : {"b", "R", "Cinv", "field_norm", "noise_sigma", "samples", "quality"})
      EXPECT_EQ(got[key], want[key]) << key;
    EXPECT_EQ(got["input"]["columns"], v.described);
  }

  // apply keeps the log's delimiter, and a headerless log stays headerless.
  const std::string calib = ref_out;
  const RunResult comma = run_magarray({"apply", good_log(), "-c", calib, "-o", p("comma.out")});
  ASSERT_EQ(comma.code, 0) << comma.err;
  const RunResult tab = run_magarray({"apply", p("tab.tsv"), "-c", calib, "-o", p("tab.out")});
  ASSERT_EQ(tab.code, 0) << tab.err;
  const RunResult bare = run_magarray(
      {"apply", p("headerless.csv"), "-c", calib, "--columns", "2,3,4", "-o", p("bare.out")});
  ASSERT_EQ(bare.code, 0) << bare.err;
  const std::vector<std::string> c = lines_of(read_text(p("comma.out")));
  const std::vector<std::string> t = lines_of(read_text(p("tab.out")));
  const std::vector<std::string> h = lines_of(read_text(p("bare.out")));
  ASSERT_EQ(c.size(), lines.size());
  ASSERT_EQ(t.size(), lines.size());
  ASSERT_EQ(h.size(), lines.size() - 1);
  EXPECT_EQ(t[0], "mx\tmy\tmz\tcal_x\tcal_y\tcal_z");
  for (std::size_t k = 1; k < lines.size(); ++k) {
    EXPECT_EQ(t[k], replace_commas(c[k], "\t")) << k;
    EXPECT_EQ(h[k - 1], std::to_string(k) + "," + c[k]) << k;
  }
}

TEST_F(Hostile, MixedDelimitersAndBadPositionsAreRefusedWithTheirPlace) {
  const std::string out = p("out");
  write_text(out, sentinel);
  std::vector<std::string> lines = lines_of(read_text(good_log()));
  std::string tsv;
  for (std::size_t k = 0; k < lines.size(); ++k)
    tsv += (k == 4 ? lines[k] : replace_commas(lines[k], "\t")) + "\n";  // line 5 has commas
  write_text(p("mixed.tsv"), tsv);
  const std::size_t comma_col = lines[4].find(',') + 1;
  const RunResult mixed = run_magarray({"calibrate", p("mixed.tsv"), "-o", out});
  EXPECT_EQ(mixed.code, 2) << mixed.err;
  EXPECT_TRUE(contains(first_line(mixed.err), "magarray: error: " + p("mixed.tsv") +
                                                  ":5:" + std::to_string(comma_col) +
                                                  ": mixed delimiters: ',' in a line of fields "
                                                  "split by tab (the delimiter of line 1)"))
      << mixed.err;
  expect_untouched(out);

  std::string bare;
  for (std::size_t k = 1; k < lines.size(); ++k) bare += "7," + lines[k] + "\n";
  write_text(p("bare.csv"), bare);
  const std::string first = "7," + lines[1];
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"2,3,9", p("bare.csv") + ":1:" + std::to_string(first.size() + 1) +
                    ": --columns gives mz position 9, beyond the 4 fields of the first line"},
      {"0,2,3", "--columns: position 0 in '0': positions count from 1, as in cut and awk"},
      {"mx=2,my=b,mz=4", "--columns: 'mx=2,my=b,mz=4' mixes column names ('my=b') and positions"},
      {"2,2,4", "--columns: column '2' is given two roles ('mx' and 'my')"},
      {"2,3", "--columns: a bare position list gives mx,my,mz: 3 positions, not 2"}};
  for (const auto& [spec, what] : cases) {
    const RunResult r = run_magarray({"calibrate", p("bare.csv"), "--columns", spec, "-o", out});
    EXPECT_EQ(r.code, 2) << spec << ": " << r.err;
    EXPECT_EQ(first_line(r.err).rfind("magarray: error: " + what, 0), 0u) << spec << ": " << r.err;
    expect_untouched(out);
  }
  // Positions on a file that has a header: the header is not data.
  const RunResult header = run_magarray({"calibrate", good_log(), "--columns", "1,2,3", "-o", out});
  EXPECT_EQ(header.code, 2) << header.err;
  EXPECT_EQ(first_line(header.err),
            "magarray: error: " + good_log() +
                ":1:1: the first line 'mx,my,mz' looks like a header, but a positional --columns "
                "map means the file has none: map the columns by name instead (e.g. --columns "
                "mx=MagX,...)");
  // A headerless file without positions still says how to give them.
  const RunResult none = run_magarray({"calibrate", p("bare.csv"), "-o", out});
  EXPECT_EQ(none.code, 2) << none.err;
  EXPECT_TRUE(contains(first_line(none.err), "or give their positions with --columns")) << none.err;
  expect_untouched(out);
}

TEST_F(Hostile, CalibratedAutopilotExportsAreWarnedOf) {
  const std::vector<std::string> lines = lines_of(read_text(good_log()));
  const std::string tail =
      ", which the autopilot has already calibrated; calibration needs raw sensor values, e.g. "
      "ArduPilot's MAG.MagX minus its offsets, or PX4's sensor_mag";
  std::string ap = "TimeUS,MAG.MagX,MAG.MagY,MAG.MagZ\n";
  std::string px4 = "timestamp,magnetometer_ga[0],magnetometer_ga[1],magnetometer_ga[2]\n";
  for (std::size_t k = 1; k < lines.size(); ++k) {
    ap += std::to_string(20000 * k) + "," + lines[k] + "\n";
    px4 += std::to_string(20000 * k) + "," + lines[k] + "\n";
  }
  write_text(p("ap.csv"), ap);
  write_text(p("px4.csv"), px4);
  // Mapped with --columns, it still calibrates, after the warning.
  const RunResult a = run_magarray({"calibrate", p("ap.csv"), "-q", "-o", p("ap.json"), "--columns",
                                    "mx=MAG.MagX,my=MAG.MagY,mz=MAG.MagZ"});
  EXPECT_EQ(a.code, 0) << a.err;
  EXPECT_EQ(first_line(a.err), "magarray: warning: " + p("ap.csv") +
                                   ":1:8: column 'MAG.MagX' looks like ArduPilot's MAG.MagX" +
                                   tail);
  EXPECT_TRUE(fs::exists(p("ap.json")));
  // Unmapped, the warning comes before the refusal.
  const RunResult x = run_magarray({"calibrate", p("px4.csv"), "-o", p("px4.json")});
  EXPECT_EQ(x.code, 2) << x.err;
  EXPECT_EQ(first_line(x.err),
            "magarray: warning: " + p("px4.csv") +
                ":1:11: column 'magnetometer_ga[0]' looks like PX4's magnetometer_ga" + tail);
  EXPECT_TRUE(contains(x.err, "no complete magnetometer triple")) << x.err;
  EXPECT_FALSE(fs::exists(p("px4.json")));
  // A raw log is not warned of.
  const RunResult raw = run_magarray({"calibrate", good_log(), "-q", "-o", p("raw.json")});
  EXPECT_EQ(raw.code, 0) << raw.err;
  EXPECT_EQ(raw.err, "");
}

}  // namespace
}  // namespace magarray::tool::test
