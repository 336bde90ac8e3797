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
