// `magarray calibrate` with accelerometer columns (the accelerometer and alignment blocks)
// and `magarray heading`, driven as a user would, on logs of the dwell simulation.
#include "cli_util.hpp"
#include "imu.hpp"
#include "json_io.hpp"

#include <magarray/heading.hpp>
#include <magarray/sim/dwells.hpp>

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace magarray::tool::test {
namespace {

using sim::deg;

/// A log of the dwell simulation (mx,my,mz,ax,ay,az; mG and g) and its samples.
std::vector<sim::DwellSample> write_log(const sim::DwellParams& p, const fs::path& path,
                                        sim::DwellTruth& truth) {
  sim::DwellScenario sc(p);
  truth = sc.truth();
  std::vector<sim::DwellSample> run;
  std::ofstream out(path);
  out << "mx,my,mz,ax,ay,az\n";
  char buf[256];
  sim::DwellSample s;
  while (sc.next(s)) {
    std::snprintf(buf, sizeof buf, "%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", s.mag(0), s.mag(1), s.mag(2),
                  s.accel(0), s.accel(1), s.accel(2));
    out << buf;
    run.push_back(s);
  }
  return run;
}

/// The log's first three columns alone (mx,my,mz): a log without accelerometer columns.
void write_magnetometer_only(const fs::path& log, const fs::path& path) {
  std::ifstream in(log);
  std::ofstream out(path);
  std::string line;
  while (std::getline(in, line)) {
    std::size_t cut = 0;
    for (int i = 0; i < 3; ++i) cut = line.find(',', cut + 1);
    out << line.substr(0, cut) << "\n";
  }
}

/// The rows of `heading`'s output: empty optionals for empty cells.
std::vector<std::optional<std::pair<double, double>>> read_headings(const fs::path& path) {
  std::vector<std::optional<std::pair<double, double>>> rows;
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "heading_deg,heading_std_deg");
  while (std::getline(in, line)) {
    if (line == ",") {
      rows.emplace_back();
      continue;
    }
    const auto comma = line.find(',');
    rows.emplace_back(
        std::make_pair(std::stod(line.substr(0, comma)), std::stod(line.substr(comma + 1))));
  }
  return rows;
}

double wrapped_deg(double a) { return std::remainder(a, 360.0); }

// The acceptance through the program: one magnetometer (0.4% of F) and an
// accelerometer (2 mg), a 2° misalignment, 70 dwells at random attitudes with moves between
// them. Seeds 1..8: alignment error ≤ 0.1°, dip error ≤ 0.05°, and the RMS of the static
// headings ≤ 1.15× that of the same formula with the true parameters; the error bar honest
// (the RMS heading error within 20% of the RMS predicted 1σ). For each alignment method
// (streaming, and ml in a build with Ceres, its default there).
TEST(CliHeading, DwellsMeetTheTargets) {
  TempDir dir;
  std::vector<std::string> methods = {"streaming"};
  if (have_alignment_ml()) methods.push_back("ml");
  for (const std::string& method : methods) {
    double se_rot = 0, se_dip = 0, se_h = 0, se_true = 0, sv = 0;
    std::uint64_t n_h = 0;
    const int seeds = 8;
    for (int seed = 1; seed <= seeds; ++seed) {
      sim::DwellParams p;
      p.seed = static_cast<std::uint64_t>(seed);
      sim::DwellTruth t;
      const fs::path log = dir / ("dwells" + std::to_string(seed) + ".csv");
      const auto run = write_log(p, log, t);
      const fs::path cal = dir / ("cal" + std::to_string(seed) + ".json");
      std::vector<std::string> args = {"calibrate",    log.string(), "-o",     cal.string(),
                                       "--field-norm", "491.682",    "--unit", "mG"};
      // The default is ml where the build has it.
      if (method == "streaming") args.insert(args.end(), {"--alignment-method", "streaming"});
      const RunResult r = run_magarray(args);
      ASSERT_EQ(r.code, 0) << r.err;
      EXPECT_NE(r.err.find("alignment (" + method + "):"), std::string::npos) << r.err;
      const CalibrationFile c = read_calibration(cal.string());
      ASSERT_TRUE(c.accelerometer && c.alignment) << r.err;
      EXPECT_EQ(c.alignment->method, method);
      EXPECT_TRUE(c.alignment->parameter_covariance.has_value());  // the heading's 1σ uses it
      EXPECT_EQ(c.accelerometer->cal.field_norm, 1.0);
      const Eigen::AngleAxisd e(t.alignment * c.alignment->rotation.transpose());
      se_rot += e.angle() * e.angle();
      se_dip += std::pow(c.alignment->dip_deg * deg - t.dip, 2);

      const fs::path out = dir / ("heading" + std::to_string(seed) + ".csv");
      const RunResult h = run_magarray({"heading", log.string(), "-c", cal.string(), "-o",
                                        out.string(), "--declination", "-5.9"});
      ASSERT_EQ(h.code, 0) << h.err;
      const auto rows = read_headings(out);
      ASSERT_EQ(rows.size(), run.size());
      // The same formula with the true calibrations and alignment, on the same rows.
      Calibration<double> true_mag, true_acc;
      ASSERT_EQ(Calibration<double>::from_ellipsoid((t.C_m * t.C_m.transpose()).inverse(), t.b_m,
                                                    p.field_norm, true_mag),
                Status::ok);
      ASSERT_EQ(Calibration<double>::from_ellipsoid((t.C_a * t.C_a.transpose()).inverse(), t.b_a,
                                                    1.0, true_acc),
                Status::ok);
      const Eigen::Matrix3d P_a = sim::symmetric_root_rotation(t.C_a);
      std::uint64_t moving_with_heading = 0;
      for (std::size_t k = 0; k < run.size(); ++k) {
        if (!rows[k]) continue;
        if (!run[k].at_rest) {
          ++moving_with_heading;
          continue;
        }
        const Eigen::Vector3d fwd = run[k].attitude * P_a.transpose() * Eigen::Vector3d::UnitY();
        const double truth = std::atan2(fwd(0), fwd(1)) / deg;
        Heading<double> ht;
        ASSERT_EQ(tilt_compensated_heading<double>(true_acc.apply(run[k].accel),
                                                   true_mag.apply(run[k].mag), t.alignment,
                                                   -5.9 * deg, {}, ht),
                  Status::ok);
        se_h += std::pow(wrapped_deg(rows[k]->first - truth), 2);
        se_true += std::pow(wrapped_deg(ht.heading / deg - truth), 2);
        sv += rows[k]->second * rows[k]->second;
        ++n_h;
      }
      EXPECT_EQ(moving_with_heading, 0u) << seed;
    }
    const double rot = std::sqrt(se_rot / seeds) / deg, dip = std::sqrt(se_dip / seeds) / deg;
    const double h = std::sqrt(se_h / static_cast<double>(n_h));
    const double h_true = std::sqrt(se_true / static_cast<double>(n_h));
    const double predicted = std::sqrt(sv / static_cast<double>(n_h));
    std::printf(
        "through the CLI (%s), seeds 1..%d: alignment RMS %.4f deg, dip RMS %.4f deg; static "
        "heading RMS %.4f deg, with the true parameters %.4f deg (ratio %.3f); predicted "
        "1 sigma %.4f deg (error/predicted %.3f) over %llu headings\n",
        method.c_str(), seeds, rot, dip, h, h_true, h / h_true, predicted, h / predicted,
        static_cast<unsigned long long>(n_h));
    EXPECT_LT(rot, 0.1) << method;
    EXPECT_LT(dip, 0.05) << method;
    EXPECT_LT(h / h_true, 1.15) << method;
    EXPECT_NEAR(h / predicted, 1.0, 0.2) << method;
  }
}

// A calibration without the blocks, a log without accelerometer columns, and a rotation in
// the file that is not one: exit 2 with a message naming the cause; nothing written.
TEST(CliHeading, RefusesWhatCannotGiveAHeading) {
  TempDir dir;
  sim::DwellParams p;
  p.dwells = 30;
  sim::DwellTruth t;
  const fs::path log = dir / "dwells.csv";
  (void)write_log(p, log, t);
  const fs::path cal = dir / "cal.json";
  ASSERT_EQ(run_magarray({"calibrate", log.string(), "-o", cal.string(), "-q"}).code, 0);
  // The magnetometer alone.
  const fs::path mag_only = dir / "mag.csv";
  write_magnetometer_only(log, mag_only);
  const fs::path cal_mag = dir / "cal_mag.json";
  ASSERT_EQ(run_magarray({"calibrate", mag_only.string(), "-o", cal_mag.string(), "-q"}).code, 0);
  EXPECT_FALSE(read_calibration(cal_mag.string()).alignment.has_value());
  const fs::path out = dir / "h.csv";
  RunResult r = run_magarray({"heading", log.string(), "-c", cal_mag.string(), "-o", out.string()});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("no accelerometer and alignment blocks"), std::string::npos) << r.err;
  r = run_magarray({"heading", mag_only.string(), "-c", cal.string(), "-o", out.string()});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("no accelerometer columns"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(out));
  // A damaged alignment block is refused where it is read.
  std::string text = read_text(cal);
  const auto at = text.find("\"rotation\": [");
  ASSERT_NE(at, std::string::npos);
  const auto row = text.find('[', at + 13);  // the first row
  ASSERT_NE(row, std::string::npos);
  text.replace(row + 1, 1, "2");  // its first entry now starts with 2: not a rotation
  const fs::path bad = dir / "bad.json";
  write_text(bad, text);
  r = run_magarray({"heading", log.string(), "-c", bad.string(), "-o", out.string()});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("/alignment/rotation"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(out));
}

// --alignment-method: exit 2, nothing written, for a log without accelerometer columns and
// for an unknown method; the joint ML says when it thins the log, and its alignment agrees
// with the streaming one within their 1σ.
TEST(CliHeading, AlignmentMethodOption) {
  TempDir dir;
  sim::DwellParams p;
  p.dwells = 30;
  sim::DwellTruth t;
  const fs::path log = dir / "dwells.csv";
  (void)write_log(p, log, t);
  const fs::path mag_only = dir / "mag.csv";
  write_magnetometer_only(log, mag_only);
  const fs::path cal = dir / "cal.json";
  RunResult r = run_magarray(
      {"calibrate", mag_only.string(), "-o", cal.string(), "--alignment-method", "streaming"});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("no accelerometer columns"), std::string::npos) << r.err;
  r = run_magarray({"calibrate", log.string(), "-o", cal.string(), "--alignment-method", "best"});
  EXPECT_EQ(r.code, 2);
  EXPECT_FALSE(fs::exists(cal));
  if (!have_alignment_ml()) {
    r = run_magarray({"calibrate", log.string(), "-o", cal.string(), "--alignment-method", "ml"});
    EXPECT_EQ(r.code, 2);
    EXPECT_NE(r.err.find("not available in this build"), std::string::npos) << r.err;
    return;
  }
  const fs::path streaming = dir / "streaming.json";
  ASSERT_EQ(run_magarray({"calibrate", log.string(), "-o", streaming.string(), "--field-norm",
                          "491.682", "--alignment-method", "streaming", "-q"})
                .code,
            0);
  r = run_magarray({"calibrate", log.string(), "-o", cal.string(), "--field-norm", "491.682",
                    "--max-samples", "1000"});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.err.find("alignment (ml):"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("the joint ML fitted every 3-th epoch (--max-samples 1000)"),
            std::string::npos)
      << r.err;
  const CalibrationFile a = read_calibration(cal.string()),
                        b = read_calibration(streaming.string());
  ASSERT_TRUE(a.alignment && b.alignment);
  // The parameters' bound counts the epochs the thinned ML fitted (every 3rd): about three
  // times the variance of the bound over every epoch.
  ASSERT_TRUE(a.alignment->parameter_covariance && b.alignment->parameter_covariance);
  const double thinned = a.alignment->parameter_covariance->diagonal().segment<4>(18).sum();
  const double all = b.alignment->parameter_covariance->diagonal().segment<4>(18).sum();
  EXPECT_GT(thinned / all, 2.0);
  EXPECT_LT(thinned / all, 4.5);
  const Eigen::AngleAxisd between(a.alignment->rotation * b.alignment->rotation.transpose());
  EXPECT_LT(between.angle() / deg,
            3 * std::hypot(a.alignment->angle_std_deg, b.alignment->angle_std_deg));
  EXPECT_LT(std::abs(a.alignment->dip_deg - b.alignment->dip_deg),
            3 * std::hypot(a.alignment->dip_std_deg, b.alignment->dip_std_deg));
}

/// The rows of a CSV with a header, each split at its commas.
std::vector<std::vector<std::string>> csv_rows(const fs::path& path,
                                               std::vector<std::string>& header) {
  std::ifstream in(path);
  std::string line;
  std::vector<std::vector<std::string>> rows;
  const auto split = [](const std::string& l) {
    std::vector<std::string> f;
    std::size_t at = 0;
    for (;;) {
      const auto c = l.find(',', at);
      f.push_back(l.substr(at, c == std::string::npos ? std::string::npos : c - at));
      if (c == std::string::npos) return f;
      at = c + 1;
    }
  };
  std::getline(in, line);
  header = split(line);
  while (std::getline(in, line)) rows.push_back(split(line));
  return rows;
}

std::size_t column(const std::vector<std::string>& header, const std::string& name) {
  for (std::size_t i = 0; i < header.size(); ++i)
    if (header[i] == name) return i;
  ADD_FAILURE() << "no column " << name;
  return 0;
}

// `simulate --scenario dwells` through the program, as a user runs it: the log has the
// gyroscope, and calibrate's rest detector uses it. With it, the samples at rest are exactly
// those whose whole window lies in one dwell: the rate catches the first samples of the next
// move, which the accelerometer barely sees; without it, more windows pass. The
// truth columns hold: heading with the truth file gives the noise-limited heading, and the
// calibration's heading is within 1.15x of it, with an error bar honest to 20%.
TEST(CliHeading, SimulatedDwellsWithTheGyroscope) {
  TempDir dir;
  const fs::path log = dir / "d.csv", truth = dir / "t.json";
  RunResult r = run_magarray({"simulate", "--scenario", "dwells", "--sensors", "1", "--seed", "3",
                              "-o", log.string(), "--truth", truth.string()});
  ASSERT_EQ(r.code, 0) << r.err;
  std::vector<std::string> header;
  const auto rows = csv_rows(log, header);
  ASSERT_EQ(rows.size(), 70u * 70u);
  EXPECT_EQ(header, (std::vector<std::string>{"t", "mx", "my", "mz", "ax", "ay", "az", "gx", "gy",
                                              "gz", "true_at_rest", "true_qw", "true_qx", "true_qy",
                                              "true_qz", "true_heading_deg"}));
  const CalibrationFile t = read_calibration(truth.string());
  ASSERT_TRUE(t.accelerometer && t.alignment);
  EXPECT_EQ(t.method, "truth");

  const fs::path cal = dir / "c.json", cal_acc = dir / "c_acc.json";
  r = run_magarray({"calibrate", log.string(), "-o", cal.string(), "--field-norm", "491.682"});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.err.find("at rest: 1120 of 4900 samples with accelerometer and gyroscope readings"),
            std::string::npos)
      << r.err;
  // The same log without the gyroscope's columns, named away by --columns.
  r = run_magarray({"calibrate", log.string(), "-o", cal_acc.string(), "--field-norm", "491.682",
                    "--columns", "mx=mx,my=my,mz=mz,ax=ax,ay=ay,az=az"});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto at = r.err.find("at rest: ");
  ASSERT_NE(at, std::string::npos) << r.err;
  EXPECT_GT(std::stoul(r.err.substr(at + 9)), 1120u) << r.err;
  EXPECT_NE(r.err.find("samples with an accelerometer reading"), std::string::npos) << r.err;

  const CalibrationFile c = read_calibration(cal.string());
  ASSERT_TRUE(c.alignment);
  const Eigen::AngleAxisd e(t.alignment->rotation * c.alignment->rotation.transpose());
  EXPECT_LT(e.angle() / deg, 0.1);
  EXPECT_LT(std::abs(c.alignment->dip_deg - t.alignment->dip_deg), 0.05);

  const std::size_t rest_col = column(header, "true_at_rest"),
                    heading_col = column(header, "true_heading_deg"),
                    qw = column(header, "true_qw"), ax = column(header, "ax");
  // The attitude columns: the heading of their forward axis is the heading column, and at
  // rest their up axis is the truth's calibrated specific force, to the accelerometer's noise.
  double worst_heading = 0, worst_up = 0;
  for (const auto& row : rows) {
    const Eigen::Quaterniond q(std::stod(row[qw]), std::stod(row[qw + 1]), std::stod(row[qw + 2]),
                               std::stod(row[qw + 3]));
    EXPECT_NEAR(q.norm(), 1.0, 1e-12);
    const Eigen::Matrix3d C = q.toRotationMatrix();
    const Eigen::Vector3d fwd = C * Eigen::Vector3d::UnitY();
    worst_heading = std::max(worst_heading, std::abs(wrapped_deg(std::atan2(fwd(0), fwd(1)) / deg -
                                                                 std::stod(row[heading_col]))));
    if (row[rest_col] != "1") continue;
    const Eigen::Vector3d a(std::stod(row[ax]), std::stod(row[ax + 1]), std::stod(row[ax + 2]));
    worst_up =
        std::max(worst_up,
                 (C.transpose() * Eigen::Vector3d::UnitZ() - t.accelerometer->cal.apply(a)).norm());
  }
  EXPECT_LT(worst_heading, 1e-9);
  EXPECT_LT(worst_up, 0.012);  // 6 sigma of |noise| with 2 mg per axis
  double se_est = 0, se_true = 0, sv = 0, sv_true = 0;
  std::uint64_t n = 0;
  for (const auto& [file, est] : {std::make_pair(cal, true), std::make_pair(truth, false)}) {
    const fs::path out = dir / (est ? "h.csv" : "h_true.csv");
    r = run_magarray({"heading", log.string(), "-c", file.string(), "-o", out.string(),
                      "--declination", "-5.9"});
    ASSERT_EQ(r.code, 0) << r.err;
    EXPECT_NE(r.err.find("1120 at rest (accelerometer and gyroscope)"), std::string::npos) << r.err;
    const auto h = read_headings(out);
    ASSERT_EQ(h.size(), rows.size());
    std::uint64_t in_window = 0;
    for (std::size_t k = 0; k < rows.size(); ++k) {
      const int j = static_cast<int>(k % 70);
      const bool whole_window = j >= 12 && j + 12 < 40;  // 25 samples, all in the dwell
      in_window += whole_window;
      EXPECT_EQ(h[k].has_value(), whole_window) << k;
      if (!h[k]) continue;
      ASSERT_EQ(rows[k][rest_col], "1");
      const double err = wrapped_deg(h[k]->first - std::stod(rows[k][heading_col]));
      (est ? se_est : se_true) += err * err;
      (est ? sv : sv_true) += h[k]->second * h[k]->second;
      n += est;
    }
    EXPECT_EQ(in_window, 1120u);
  }
  ASSERT_EQ(n, 1120u);
  const double count = static_cast<double>(n);
  const double rms_est = std::sqrt(se_est / count), rms_true = std::sqrt(se_true / count);
  const double ratio = rms_est / std::sqrt(sv / count);
  // With the truth file the 1σ is the noise's alone, and the error must match it too: a
  // truth in another frame (the board's, not the calibrated accelerometer's) would not.
  const double ratio_true = rms_true / std::sqrt(sv_true / count);
  std::printf(
      "simulated dwells, seed 3: heading RMS %.4f deg (true parameters %.4f), "
      "error / predicted 1 sigma %.3f (true parameters %.3f)\n",
      rms_est, rms_true, ratio, ratio_true);
  EXPECT_GT(ratio_true, 0.8);
  EXPECT_LT(ratio_true, 1.2);
  EXPECT_LT(rms_est, 1.15 * rms_true);
  EXPECT_GT(ratio, 0.8);
  EXPECT_LT(ratio, 1.2);
}

// The gyroscope's options: its unit (deg/s cells give the same rests as rad/s ones), a
// threshold above any rate gives the accelerometer's rests, and options that would do
// nothing, or an incomplete triple, are exit 2 with nothing written.
TEST(CliHeading, GyroscopeOptions) {
  TempDir dir;
  const fs::path log = dir / "d.csv";
  ASSERT_EQ(run_magarray({"simulate", "--scenario", "dwells", "--sensors", "1", "--dwells", "20",
                          "-o", log.string()})
                .code,
            0);
  std::vector<std::string> header;
  const auto rows = csv_rows(log, header);
  const std::size_t gx = column(header, "gx");
  // The same log with the rates in deg/s, and with the gyroscope's columns dropped.
  const fs::path deg_log = dir / "deg.csv", no_gyro = dir / "nogyro.csv";
  {
    std::ofstream d(deg_log), n(no_gyro);
    for (std::size_t i = 0; i < header.size(); ++i) {
      d << (i ? "," : "") << header[i];
      if (i < gx || i > gx + 2) n << (i ? "," : "") << header[i];
    }
    d << "\n";
    n << "\n";
    char buf[64];
    for (const auto& row : rows) {
      for (std::size_t i = 0; i < row.size(); ++i) {
        if (i >= gx && i <= gx + 2) {
          std::snprintf(buf, sizeof buf, "%.17g", std::stod(row[i]) * 180 / 3.14159265358979323846);
          d << "," << buf;
        } else {
          d << (i ? "," : "") << row[i];
          n << (i ? "," : "") << row[i];
        }
      }
      d << "\n";
      n << "\n";
    }
  }
  const auto rest_line = [](const std::string& err) {
    const auto at = err.find("at rest: ");
    return at == std::string::npos ? std::string() : err.substr(at, err.find('\n', at) - at);
  };
  const fs::path cal = dir / "c.json";
  const RunResult rad = run_magarray({"calibrate", log.string(), "-o", cal.string()});
  ASSERT_EQ(rad.code, 0) << rad.err;
  const RunResult dps =
      run_magarray({"calibrate", deg_log.string(), "-o", cal.string(), "--gyro-unit", "deg/s"});
  ASSERT_EQ(dps.code, 0) << dps.err;
  EXPECT_EQ(rest_line(rad.err),
            "at rest: 320 of 1400 samples with accelerometer and gyroscope readings");
  EXPECT_EQ(rest_line(dps.err), rest_line(rad.err));
  EXPECT_EQ(rad.err.find("warning: the gyroscope"), std::string::npos) << rad.err;
  // deg/s read as rad/s: every window spins at 57 times its rate, the rests are lost, and
  // the program says what to check.
  const RunResult wrong = run_magarray({"calibrate", deg_log.string(), "-o", cal.string()});
  ASSERT_EQ(wrong.code, 0) << wrong.err;
  EXPECT_NE(rest_line(wrong.err), rest_line(rad.err)) << wrong.err;
  EXPECT_NE(wrong.err.find("warning: the gyroscope leaves 0 of the "), std::string::npos)
      << wrong.err;
  EXPECT_NE(wrong.err.find("--gyro-unit deg/s"), std::string::npos) << wrong.err;
  // A rate threshold no window reaches: the accelerometer's verdicts alone.
  const RunResult loose =
      run_magarray({"calibrate", log.string(), "-o", cal.string(), "--rest-max-rate", "1000"});
  const RunResult acc_only = run_magarray({"calibrate", no_gyro.string(), "-o", cal.string()});
  ASSERT_EQ(loose.code, 0) << loose.err;
  ASSERT_EQ(acc_only.code, 0) << acc_only.err;
  const std::string a = rest_line(acc_only.err);
  EXPECT_EQ(rest_line(loose.err).substr(0, 16), a.substr(0, 16)) << loose.err << acc_only.err;

  // The gyroscope on a third of the rows (a lower rate): a row without it is not at rest,
  // and the program says so.
  const fs::path sparse = dir / "sparse.csv";
  {
    std::ofstream f(sparse);
    for (std::size_t i = 0; i < header.size(); ++i) f << (i ? "," : "") << header[i];
    f << "\n";
    for (std::size_t k = 0; k < rows.size(); ++k) {
      for (std::size_t i = 0; i < rows[k].size(); ++i)
        f << (i ? "," : "") << ((i >= gx && i <= gx + 2 && k % 3 != 0) ? "" : rows[k][i]);
      f << "\n";
    }
  }
  const RunResult few =
      run_magarray({"calibrate", sparse.string(), "-o", (dir / "few.json").string()});
  ASSERT_EQ(few.code, 0) << few.err;
  EXPECT_NE(few.err.find("warning: only 467 of the 1400 rows with an accelerometer reading have "
                         "a gyroscope reading"),
            std::string::npos)
      << few.err;

  const fs::path out = dir / "o.json";
  // A log with a gyroscope but no accelerometer: its columns alone.
  const fs::path gyro_only = dir / "gyro_only.csv";
  {
    std::ofstream f(gyro_only);
    f << "mx,my,mz,gx,gy,gz\n";
    const std::size_t mx = column(header, "mx");
    for (const auto& row : rows)
      f << row[mx] << "," << row[mx + 1] << "," << row[mx + 2] << "," << row[gx] << ","
        << row[gx + 1] << "," << row[gx + 2] << "\n";
  }
  const std::vector<std::pair<std::vector<std::string>, std::string>> refused = {
      {{"calibrate", no_gyro.string(), "-o", out.string(), "--rest-max-rate", "0.1"},
       "--rest-max-rate: " + no_gyro.string() + " has no gyroscope columns (gx,gy,gz)"},
      {{"calibrate", no_gyro.string(), "-o", out.string(), "--gyro-unit", "deg/s"},
       "--gyro-unit: " + no_gyro.string() + " has no gyroscope columns"},
      {{"calibrate", no_gyro.string(), "-o", out.string(), "--gyro-unit", "rad/s"},
       "--gyro-unit: " + no_gyro.string() + " has no gyroscope columns"},
      {{"calibrate", gyro_only.string(), "-o", out.string(), "--rest-max-rate", "0.1"},
       "has no accelerometer columns (ax,ay,az): the gyroscope only helps"},
      {{"calibrate", log.string(), "-o", out.string(), "--gyro-unit", "rpm"}, "--gyro-unit"},
      {{"heading", no_gyro.string(), "-c", cal.string(), "-o", out.string(), "--rest-max-rate",
        "0.1"},
       "--rest-max-rate: " + no_gyro.string() + " has no gyroscope columns"}};
  for (const auto& [args, message] : refused) {
    const RunResult r = run_magarray(args);
    EXPECT_EQ(r.code, 2) << args[3] << " " << args.back();
    EXPECT_NE(r.err.find(message), std::string::npos) << r.err;
    EXPECT_FALSE(fs::exists(out));
  }
  // Without the options, a gyroscope with no accelerometer is left alone.
  const RunResult plain = run_magarray({"calibrate", gyro_only.string(), "-o", out.string()});
  EXPECT_EQ(plain.code, 0) << plain.err;
  fs::remove(out);
  // gx,gy without gz: the header's place is named.
  const fs::path part = dir / "part.csv";
  write_text(part, "mx,my,mz,ax,ay,az,gx,gy\n1,2,3,0,0,1,0,0\n");
  const RunResult r = run_magarray({"calibrate", part.string(), "-o", out.string()});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find(part.string() + ":1:1: the header has an incomplete gyroscope triple"),
            std::string::npos)
      << r.err;
  EXPECT_FALSE(fs::exists(out));
  // Commands that do not read the gyroscope leave such columns alone.
  const fs::path applied = dir / "applied.csv";
  const RunResult ap =
      run_magarray({"apply", "--calibration", cal.string(), part.string(), "-o", applied.string()});
  EXPECT_EQ(ap.code, 0) << ap.err;
}

// Board tilted about one axis only, and no rests on other sides: the accelerometer's fit is
// refused and the program says why; the calibration is still written, without the blocks.
TEST(CliHeading, TooFewSidesIsSaid) {
  TempDir dir;
  sim::DwellParams p;
  p.attitudes = sim::DwellAttitudes::tilt20;
  sim::DwellTruth t;
  const fs::path log = dir / "tilt.csv";
  (void)write_log(p, log, t);
  const fs::path cal = dir / "cal.json";
  const RunResult r = run_magarray({"calibrate", log.string(), "-o", cal.string()});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.err.find("the accelerometer's calibration is refused: weak excitation"),
            std::string::npos)
      << r.err;
  const CalibrationFile c = read_calibration(cal.string());
  EXPECT_FALSE(c.accelerometer.has_value());
  EXPECT_FALSE(c.alignment.has_value());
}

}  // namespace
}  // namespace magarray::tool::test
