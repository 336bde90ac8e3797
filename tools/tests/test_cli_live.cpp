// Command-line tests of `magarray live`: streams piped through standard input (CSV and
// MotionCal's Raw: lines), the criteria, damaged lines, and the status lines without a terminal.
// The terminal view is tested through tmux by test_live_tmux.py.
#include "cli_util.hpp"
#include "json_io.hpp"

#include <magarray/metrics.hpp>
#include <magarray/sim/scenario.hpp>

#include <cmath>
#include <cstdio>

namespace magarray::tool::test {
namespace {

constexpr const char* sentinel = "previous calibration: must survive a failed run\n";

/// Runs `input | magarray live ARGS` through the shell; stdout and stderr captured.
RunResult run_live(const std::string& input, const std::vector<std::string>& args) {
  std::string cmd = input + " | " + shell_quote(MAGARRAY_CLI_PATH) + " live";
  for (const auto& a : args) cmd += " " + shell_quote(a);
  return run_captured(cmd, "");
}

std::string cat(const fs::path& p) { return "cat " + shell_quote(p.string()); }

/// The lines of `text`.
std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) out.push_back(line);
  return out;
}

/// A single-sensor full-sphere scenario in-process (mG), with the specific force at rest (g).
struct Stream {
  std::vector<Eigen::Vector3d> m, acc;
  Calibration<double> truth;
};

Stream full_sphere(std::size_t samples, std::uint64_t seed) {
  sim::Scenario<double, 1> sc(sim::full_sphere_params(samples, seed));
  Stream s;
  sim::Epoch<double, 1> e;
  while (sc.next(e)) {
    s.m.emplace_back(e.readings.col(0));
    s.acc.push_back(sc.attitude(e.k).transpose() * Eigen::Vector3d::UnitZ());
  }
  const auto t = sc.truth();
  const auto cal = Calibration<double>::from_ellipsoid(t.R_sensor(0), t.b_sensor(0), t.field_norm);
  if (!cal) std::abort();
  s.truth = *cal;
  return s;
}

/// The stream as MotionCal's sketches print it: a banner, then per sample a Raw: line of
/// integer counts (magnetometer 0.1 uT = 1 mG a count, accelerometer 8192 a g), with Uni: and
/// Cal1: lines between, each ended with CR LF (Serial.println).
std::string motioncal_text(const Stream& s) {
  std::string out = "MotionCal calibration sketch ready\r\n";
  for (std::size_t k = 0; k < s.m.size(); ++k) {
    const auto c = [](double v) { return std::to_string(std::lround(v)); };
    const Eigen::Vector3d a = s.acc[k] * 8192.0, m = s.m[k];  // mG = counts
    out += "Raw:" + c(a(0)) + "," + c(a(1)) + "," + c(a(2)) + ",0,0,0," + c(m(0)) + "," + c(m(1)) +
           "," + c(m(2)) + "\r\n";
    if (k % 50 == 0) out += "Uni:0.00,0.00,9.81,0.0000,0.0000,0.0000,12.30,-4.50,30.10\r\n";
    if (k % 500 == 0) out += "Cal1:0.000,0.000,0.000,0.000,0.000,0.000,0.000,0.000,0.000,0.000\r\n";
  }
  return out;
}

std::string csv_text(const std::vector<Eigen::Vector3d>& m) {
  std::string out = "mx,my,mz\n";
  for (const auto& v : m) out += num(v(0)) + "," + num(v(1)) + "," + num(v(2)) + "\n";
  return out;
}

class Live : public ::testing::Test {
 protected:
  TempDir dir;
  /// `magarray simulate --scenario full-sphere` of one sensor and its truth.
  void simulate(std::size_t samples, std::uint64_t seed) {
    const RunResult r =
        run_magarray({"simulate", "--scenario", "full-sphere", "--sensors", "1", "--samples",
                      std::to_string(samples), "--seed", std::to_string(seed), "-o",
                      (dir / "sim.csv").string(), "--truth", (dir / "truth.json").string()});
    ASSERT_EQ(r.code, 0) << r.err;
  }
};

// A simulated full-sphere stream through stdin: the calibration is calibrate --method
// consistent's on the same log (the same estimator with the same options over the same samples
// in the same order: equal to rounding; 1e-12 of F leaves room for the last bits of the solve,
// as calibrate's sums pass through its spool file and live's do not), and close to the truth.
TEST_F(Live, FullSphereStreamGivesCalibrateConsistentsCalibration) {
  simulate(3000, 4);
  const fs::path out = dir / "live.json", cal = dir / "cal.json";
  const RunResult r = run_live(
      cat(dir / "sim.csv"), {"-", "-o", out.string(), "--unit", "mG", "--field-norm", "491.682"});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_TRUE(contains(r.err, "wrote " + out.string())) << r.err;
  EXPECT_TRUE(contains(r.err, "3001 lines, 3000 records, 3000 used, 1 skipped, 0 damaged"))
      << r.err;
  const RunResult c =
      run_magarray({"calibrate", (dir / "sim.csv").string(), "-o", cal.string(), "--method",
                    "consistent", "--unit", "mG", "--field-norm", "491.682"});
  ASSERT_EQ(c.code, 0) << c.err;
  const CalibrationFile l = read_calibration(out.string());
  const CalibrationFile b = read_calibration(cal.string());
  const double F = 491.682;
  EXPECT_EQ(l.method, "consistent");
  EXPECT_EQ(l.unit, "mG");
  EXPECT_EQ(l.field_norm_source, "given");
  EXPECT_EQ(l.cal.field_norm, F);
  EXPECT_LE((l.cal.b - b.cal.b).norm(), 1e-12 * F);
  EXPECT_LE((l.cal.Cinv - b.cal.Cinv).norm(), 1e-12);
  EXPECT_LE((l.cal.R - b.cal.R).norm(), 1e-12);
  ASSERT_TRUE(l.noise_sigma && b.noise_sigma);
  EXPECT_NEAR(*l.noise_sigma, *b.noise_sigma, 1e-9);
  EXPECT_EQ(l.used, 3000u);
  EXPECT_EQ(l.rows, 3000u);
  // The truth of `simulate --truth`: the accuracy test_cli asks of calibrate on a full sphere.
  const CalibrationFile t = read_calibration((dir / "truth.json").string());
  EXPECT_LE(error_R(l.cal.R, t.cal.R), 0.02);
  EXPECT_LE(error_b(l.cal.b, t.cal.b, F), 0.01);
  // The same layout as calibrate's file: every member calibrate writes.
  const Json lj = parse_json_file(out.string()), bj = parse_json_file(cal.string());
  for (const auto& [k, v] : bj.items()) EXPECT_TRUE(lj.contains(k)) << k;
  ASSERT_TRUE(l.quality && l.quality->fitness);
  EXPECT_EQ(l.quality->fitness_unit, "mG");
  EXPECT_LT(*l.quality->fitness, 16.0);
  EXPECT_GE(l.quality->direction_coverage, 0.4);
  EXPECT_TRUE(lj["live"].contains("quality_samples"));
  EXPECT_LE(lj["live"]["quality_samples"].get<std::uint64_t>(), 8u * 288u);
  EXPECT_TRUE(dir.temporaries().empty());
}

// F unknown: det Cinv = 1, as calibrate keeps the raw scale.
TEST_F(Live, FieldNormUnknownKeepsTheRawScale) {
  simulate(3000, 5);
  const fs::path out = dir / "live.json", cal = dir / "cal.json";
  ASSERT_EQ(run_live(cat(dir / "sim.csv"), {"-o", out.string()}).code, 0);
  ASSERT_EQ(run_magarray({"calibrate", (dir / "sim.csv").string(), "-o", cal.string()}).code, 0);
  const CalibrationFile l = read_calibration(out.string());
  const CalibrationFile b = read_calibration(cal.string());
  EXPECT_EQ(l.field_norm_source, "unit determinant");
  EXPECT_NEAR(l.cal.Cinv.determinant(), 1.0, 1e-12);
  EXPECT_LE((l.cal.b - b.cal.b).norm(), 1e-9 * b.cal.field_norm);
  EXPECT_NEAR(l.cal.field_norm, b.cal.field_norm, 1e-9 * b.cal.field_norm);
}

// MotionCal's Raw: lines: counts / 10 in uT, the other lines skipped and counted.
TEST_F(Live, MotionCalRawStreamCalibratesInMicrotesla) {
  const Stream s = full_sphere(3000, 6);
  write_text(dir / "motioncal.txt", motioncal_text(s));
  const fs::path out = dir / "mc.json";
  const RunResult r = run_live(cat(dir / "motioncal.txt"), {"-", "-o", out.string()});
  ASSERT_EQ(r.code, 0) << r.err;
  // 3000 Raw:, 60 Uni:, 6 Cal1: and the banner.
  EXPECT_TRUE(contains(r.err, "3067 lines, 3000 records, 3000 used, 67 skipped, 0 damaged"))
      << r.err;
  const CalibrationFile c = read_calibration(out.string());
  EXPECT_EQ(c.unit, "uT");
  // The truth in uT (1 mG = 0.1 uT); the counts round to 0.1 uT, a noise of 0.03 uT per axis.
  const Eigen::Vector3d b_uT = s.truth.b / 10;
  const double F_uT = s.truth.field_norm / 10;
  EXPECT_LE(error_b(c.cal.b, b_uT, F_uT), 0.01) << c.cal.b.transpose();
  const auto scaled = c.cal.with_field_norm(F_uT);
  ASSERT_TRUE(scaled);
  EXPECT_LE(error_R(scaled->R, s.truth.R), 0.02);
  ASSERT_TRUE(c.quality && c.quality->fitness);
  EXPECT_EQ(c.quality->fitness_unit, "mG");  // uT is a known unit
  EXPECT_LT(*c.quality->fitness, 16.0);
  // The accelerometer (ax,ay,az) of every kept sample gives the field/gravity figures.
  const Json j = parse_json_file(out.string());
  ASSERT_TRUE(c.quality->field_gravity_cos_std);
  EXPECT_EQ(c.quality->field_gravity_samples, j["live"]["quality_samples"].get<std::uint64_t>());
  EXPECT_EQ(j["input"]["format"], "MotionCal Raw: lines");
  EXPECT_EQ(j["live"]["skipped_lines"], 67);

  // --unit must agree with MotionCal's.
  const RunResult g =
      run_live(cat(dir / "motioncal.txt"), {"-o", (dir / "g.json").string(), "--unit", "G"});
  EXPECT_EQ(g.code, 2) << g.err;
  EXPECT_TRUE(contains(g.err, "0.1 uT")) << g.err;
  EXPECT_FALSE(fs::exists(dir / "g.json"));
}

// The same stream logged in FLU (x forward, y left, z up, from the definition, not the
// program's map; its matrix is not its own inverse) with --frame FLU: the board stream's
// calibration and field/gravity figure, with log_axes recorded.
TEST_F(Live, FrameTurnsTheStreamIntoTheBoardFrame) {
  const Stream s = full_sphere(3000, 6);
  Stream frd = s;
  const auto turn = [](const Eigen::Vector3d& v) { return Eigen::Vector3d(v.y(), -v.x(), v.z()); };
  for (auto& m : frd.m) m = turn(m);
  for (auto& a : frd.acc) a = turn(a);
  for (const bool motioncal : {true, false}) {
    write_text(dir / "board.txt", motioncal ? motioncal_text(s) : csv_text(s.m));
    write_text(dir / "frd.txt", motioncal ? motioncal_text(frd) : csv_text(frd.m));
    const fs::path board_out = dir / "board.json", frd_out = dir / "frd.json";
    ASSERT_EQ(run_live(cat(dir / "board.txt"), {"-o", board_out.string()}).code, 0);
    const RunResult r = run_live(cat(dir / "frd.txt"), {"-o", frd_out.string(), "--frame", "FLU"});
    ASSERT_EQ(r.code, 0) << r.err;
    const CalibrationFile b = read_calibration(board_out.string());
    const CalibrationFile f = read_calibration(frd_out.string());
    ASSERT_TRUE(f.log_axes) << motioncal;
    EXPECT_EQ(f.log_axes->name, "FLU");
    EXPECT_FALSE(b.log_axes);
    EXPECT_LE((f.cal.b - b.cal.b).norm(), 1e-9 * b.cal.field_norm) << motioncal;
    EXPECT_LE((f.cal.Cinv - b.cal.Cinv).norm(), 1e-9) << motioncal;
    if (motioncal) {
      ASSERT_TRUE(f.quality && b.quality && f.quality->field_gravity_cos_mean);
      EXPECT_NEAR(*f.quality->field_gravity_cos_mean, *b.quality->field_gravity_cos_mean, 1e-9);
    }
  }
}

// Only the +z hemisphere of the calibrated field: below --min-coverage 0.6 (a hemisphere
// visits half the directions), nothing written, exit 3, the missing side named.
TEST_F(Live, HemisphereStreamWritesNothingAndNamesTheMissingSide) {
  const Stream s = full_sphere(4000, 7);
  std::vector<Eigen::Vector3d> half;
  for (const auto& m : s.m)
    if (s.truth.apply(m)(2) > 0) half.push_back(m);
  ASSERT_GT(half.size(), 1000u);
  write_text(dir / "half.csv", csv_text(half));
  const fs::path out = dir / "half.json";
  write_text(out, sentinel);
  const RunResult r =
      run_live(cat(dir / "half.csv"), {"-", "-o", out.string(), "--min-coverage", "0.6"});
  EXPECT_EQ(r.code, 3) << r.err;
  EXPECT_TRUE(contains(r.err, "the criteria were never met, nothing written")) << r.err;
  EXPECT_TRUE(contains(r.err, "never came from the sensor's -z side")) << r.err;
  EXPECT_TRUE(contains(r.err, "turn the board upside down")) << r.err;
  EXPECT_EQ(read_text(out), sentinel) << "a failed run changed the output";
  EXPECT_TRUE(dir.temporaries().empty());
  // The status line says why too: the coverage is there, the criteria are not met.
  EXPECT_TRUE(contains(r.out, "criteria not met")) << r.out;
  EXPECT_FALSE(contains(r.out, "criteria met")) << r.out;
}

// Too little motion for any fit: exit 3 with the library's refusal.
TEST_F(Live, TooFewSamplesAreRefused) {
  write_text(dir / "few.csv", "mx,my,mz\n1,2,3\n2,3,4\n");
  const fs::path out = dir / "few.json";
  const RunResult r = run_live(cat(dir / "few.csv"), {"-o", out.string()});
  EXPECT_EQ(r.code, 3) << r.err;
  EXPECT_TRUE(contains(r.err, "too few samples")) << r.err;
  EXPECT_FALSE(fs::exists(out));
}

// Damaged lines are reported with FILE:LINE:COLUMN and skipped; the stream goes on.
TEST_F(Live, DamagedLinesAreReportedAndSkipped) {
  const Stream s = full_sphere(2000, 8);
  std::string csv = csv_text(s.m);
  // After line 101 (the header and 100 records): a malformed number, a short line, a repeat
  // of the header, a comment and a NaN cell.
  std::size_t at = 0;
  for (int k = 0; k < 101; ++k) at = csv.find('\n', at) + 1;
  csv.insert(at, "1.5,2x,3\n1,2\nmx,my,mz\n# a comment\nnan,1,2\n");
  write_text(dir / "damaged.csv", csv);
  const fs::path out = dir / "d.json";
  const RunResult r = run_live(cat(dir / "damaged.csv"), {"-o", out.string()});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_TRUE(contains(r.err, "<stdin>:102:5: malformed number '2x' in column 'my'; line skipped"))
      << r.err;
  EXPECT_TRUE(contains(r.err, "<stdin>:103:4: wrong column count: 2 fields where the header has 3"))
      << r.err;
  EXPECT_TRUE(contains(r.err, "2003 records, 2000 used, 3 skipped, 2 damaged, 1 refused")) << r.err;
  const Json j = parse_json_file(out.string());
  EXPECT_EQ(j["samples"]["rejected_by_reason"]["damaged line (skipped)"], 2);
  EXPECT_EQ(j["samples"]["rejected_by_reason"]["non-finite cell"], 1);
  EXPECT_EQ(j["samples"]["rejected"], 3);
  EXPECT_TRUE(contains(r.out, ", 2 damaged, 3 skipped;")) << r.out;

  // MotionCal: the column of the bad field.
  write_text(dir / "raw.txt",
             "Raw:0,0,8192,0,0,0,100,200,300\r\nRaw:0,0,8192,0,x0,0,1,2,3\r\n"
             "Raw:1,2,3,4,5,6,7,8\r\nRaw:0,0,0,0,0,0,1,2,40000\r\n");
  const RunResult m = run_live(cat(dir / "raw.txt"), {"-o", (dir / "m.json").string()});
  EXPECT_EQ(m.code, 3) << m.err;  // four lines calibrate nothing
  EXPECT_TRUE(contains(m.err, "<stdin>:2:16: field gy 'x0' is not an integer")) << m.err;
  EXPECT_TRUE(contains(m.err, "<stdin>:3:20: 8 fields where a Raw: line has 9")) << m.err;
  EXPECT_TRUE(contains(m.err, "<stdin>:4:21: field mz '40000' is outside MotionCal's int16 range"))
      << m.err;
}

// Without a terminal: one status line a second. The stream comes in three parts 1.3 s apart.
TEST_F(Live, WithoutATerminalOneStatusLineASecond) {
  simulate(3000, 9);
  const std::string f = shell_quote((dir / "sim.csv").string());
  const std::string input = "{ head -n 1001 " + f + "; sleep 1.3; sed -n 1002,2001p " + f +
                            "; sleep 1.3; sed -n '2002,$p' " + f + "; }";
  const fs::path out = dir / "paced.json";
  const RunResult r = run_live(input, {"-", "-o", out.string(), "--unit", "mG"});
  ASSERT_EQ(r.code, 0) << r.err;
  const std::vector<std::string> lines = lines_of(r.out);
  // "magarray live T s: N samples, D damaged, S skipped; (coverage C%, fitness F mG LEVEL | no
  // fit (why)); criteria (met|not met)[; wrote FILE (Kx)]"
  const auto parse = [](const std::string& line, double& t, unsigned long long& n) {
    unsigned long long damaged = 0, skipped = 0;
    int used = 0;
    if (std::sscanf(line.c_str(),
                    "magarray live %lf s: %llu samples, %llu damaged, %llu skipped; %n", &t, &n,
                    &damaged, &skipped, &used) != 4 ||
        used == 0)
      return false;
    const std::string rest = line.substr(static_cast<std::size_t>(used));
    const bool fit = rest.rfind("coverage ", 0) == 0 && contains(rest, "%, fitness ") &&
                     (contains(rest, " mG pass; ") || contains(rest, " mG warn; ") ||
                      contains(rest, " mG fail; "));
    const bool no_fit = rest.rfind("no fit (", 0) == 0;
    return (fit || no_fit) &&
           (contains(rest, "; criteria met") || contains(rest, "; criteria not met"));
  };
  ASSERT_GE(lines.size(), 3u) << r.out;
  ASSERT_LE(lines.size(), 6u) << r.out;  // about 2.6 s of stream, and the last line
  double last_t = -1;
  unsigned long long last_n = 0;
  for (std::size_t k = 0; k < lines.size(); ++k) {
    double t = 0;
    unsigned long long n = 0;
    ASSERT_TRUE(parse(lines[k], t, n)) << lines[k];
    if (k + 1 < lines.size() && last_t >= 0) {
      EXPECT_GE(t - last_t, 0.9) << r.out;
    }
    EXPECT_GE(n, last_n) << r.out;
    last_t = t;
    last_n = n;
  }
  EXPECT_TRUE(contains(lines.back(), "3000 samples")) << r.out;
  EXPECT_TRUE(contains(lines.back(), "criteria met")) << r.out;
  // The first line comes before the second part (1.3 s): at most the first part's samples.
  double t0 = 0;
  unsigned long long n0 = 0;
  ASSERT_TRUE(parse(lines.front(), t0, n0));
  EXPECT_LE(n0, 1000u) << r.out;
}

// Usage and stream errors: exit 2, nothing written.
TEST_F(Live, BadUsageAndHeadersAreErrors) {
  write_text(dir / "s.csv", "mx,my,mz\n1,2,3\n");
  const fs::path out = dir / "o.json";
  write_text(out, sentinel);
  for (const std::vector<std::string>& args :
       {std::vector<std::string>{"-o", "-"},
        {"-o", out.string(), "--format", "nmea"},
        {"-o", out.string(), "--unit", "furlong"},
        {"-o", out.string(), "--baud", "12345"},
        {"-o", out.string(), "--format", "motioncal", "--columns", "1,2,3"}}) {
    const RunResult r = run_live(cat(dir / "s.csv"), args);
    EXPECT_EQ(r.code, 2) << args[1] << ": " << r.err;
  }
  write_text(dir / "noheader.csv", "x,y,z\n1,2,3\n");
  const RunResult h = run_live(cat(dir / "noheader.csv"), {"-o", out.string(), "--format", "csv"});
  EXPECT_EQ(h.code, 2) << h.err;
  EXPECT_TRUE(contains(h.err, "<stdin>:1:1: the header has no complete magnetometer triple"))
      << h.err;
  // The output is not one of the inputs.
  const RunResult same = run_magarray({"live", out.string(), "-o", out.string()});
  EXPECT_EQ(same.code, 2) << same.err;
  EXPECT_EQ(read_text(out), sentinel);
}

}  // namespace
}  // namespace magarray::tool::test
