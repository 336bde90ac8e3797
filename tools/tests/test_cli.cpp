// Command-line tests of every `magarray` command, and of every bad-input case:
// exit code, message (file:line:column and the offending text) and untouched outputs.
#include "cli_util.hpp"
#include "export.hpp"
#include "fit.hpp"
#include "json_io.hpp"
#include "wmm.hpp"

#include <magarray/array_model.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/random.hpp>
#include <magarray/sim/scenario.hpp>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>

namespace magarray::tool::test {
namespace {

constexpr const char* sentinel = "previous calibration: must survive a failed run\n";

/// A single-sensor log of the scenario `p`, with the specific force at rest (up) as ax,ay,az.
std::string scenario_log(const sim::ScenarioParams& p, bool accel) {
  sim::Scenario<double, 1> sc(p);
  std::string s = accel ? "t,mx,my,mz,ax,ay,az\n" : "t,mx,my,mz\n";
  sim::Epoch<double, 1> e;
  while (sc.next(e)) {
    s += num(e.t) + "," + num(e.readings(0, 0)) + "," + num(e.readings(1, 0)) + "," +
         num(e.readings(2, 0));
    if (accel) {
      const Eigen::Vector3d f = sc.attitude(e.k).transpose() * Eigen::Vector3d::UnitZ();
      s += "," + num(f(0)) + "," + num(f(1)) + "," + num(f(2));
    }
    s += "\n";
  }
  return s;
}

/// A single-sensor full-sphere log (identity-free C of eq. 30, paper bias), in-process.
std::string sphere_log(std::size_t samples, std::uint64_t seed, bool accel = false) {
  return scenario_log(sim::full_sphere_params(samples, seed), accel);
}

/// The shipped real recording (header ax,ay,az,mx,my,mz; gauss).
std::string shipped_log() {
  return std::string(MAGARRAY_DATA_DIR) + "/ckexplorer-accmag/acc_mag_log.csv";
}

/// The raw magnetometer samples of a log with mx,my,mz in columns `first`..`first + 2`.
std::vector<Eigen::Vector3d> raw_samples(const std::string& csv, int first) {
  std::vector<Eigen::Vector3d> out;
  std::istringstream in(csv);
  std::string line;
  std::getline(in, line);  // the header
  while (std::getline(in, line)) {
    std::vector<double> v;
    std::istringstream cells(line);
    for (std::string cell; std::getline(cells, cell, ',');) v.push_back(std::stod(cell));
    out.emplace_back(v.at(first), v.at(first + 1), v.at(first + 2));
  }
  return out;
}

/// The line of `text` that starts with `prefix` (empty when none does).
std::string line_starting(const std::string& text, const std::string& prefix) {
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);)
    if (line.rfind(prefix, 0) == 0) return line;
  return "";
}

std::string printed(const char* format, double v) {
  char buf[128];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

class Cli : public ::testing::Test {
 protected:
  TempDir dir;
  fs::path good() {
    const fs::path p = dir / "good.csv";
    if (!fs::exists(p)) write_text(p, sphere_log(600, 3));
    return p;
  }
  /// Runs calibrate on `csv` into an output that already holds `sentinel`, and
  /// checks that the run failed with exit code 2 and left that file as it was.
  RunResult bad_calibrate(const std::string& content, std::vector<std::string> extra = {}) {
    const fs::path in = dir / "bad.csv";
    write_text(in, content);
    const fs::path out = dir / "calib.json";
    write_text(out, sentinel);
    std::vector<std::string> args{"calibrate", in.string(), "-o", out.string(), "--method", "ls"};
    args.insert(args.end(), extra.begin(), extra.end());
    RunResult r = run_magarray(args);
    EXPECT_EQ(r.code, 2) << r.err;
    EXPECT_EQ(read_text(out), sentinel) << "a failed run changed the output";
    EXPECT_TRUE(dir.temporaries().empty()) << "temporary file left behind";
    EXPECT_TRUE(contains(r.err, in.string())) << "message does not name the file: " << r.err;
    return r;
  }
};

TEST_F(Cli, HelpAndVersion) {
  EXPECT_EQ(run_magarray({"--help"}).code, 0);
  const RunResult v = run_magarray({"--version"});
  EXPECT_EQ(v.code, 0);
  EXPECT_TRUE(contains(v.out, "0.1.0")) << v.out;
  const RunResult none = run_magarray({});
  EXPECT_EQ(none.code, 2);
  const RunResult unknown =
      run_magarray({"calibrate", good().string(), "-o", (dir / "x.json").string(), "--bogus"});
  EXPECT_EQ(unknown.code, 2);
  EXPECT_FALSE(fs::exists(dir / "x.json"));
}

// ---- simulate --------------------------------------------------------------

TEST_F(Cli, SimulateWritesThePaperScenarioAndItsTruth) {
  const RunResult r = run_magarray(
      {"simulate", "--scenario", "paper", "--sensors", "4", "--samples", "50", "--seed", "7", "-o",
       (dir / "sim.csv").string(), "--truth", (dir / "truth.json").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  const std::string csv = read_text(dir / "sim.csv");
  EXPECT_EQ(csv.substr(0, csv.find('\n')),
            "t,m0_x,m0_y,m0_z,m1_x,m1_y,m1_z,m2_x,m2_y,m2_z,m3_x,m3_y,m3_z");
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 51);
  // The first epoch equals the library's scenario stream, bit for bit.
  sim::ScenarioParams p;
  p.samples = 50;
  p.seed = 7;
  sim::Scenario<double, 4> sc(p);
  sim::Epoch<double, 4> e;
  ASSERT_TRUE(sc.next(e));
  const std::string row =
      csv.substr(csv.find('\n') + 1, csv.find('\n', csv.find('\n') + 1) - csv.find('\n') - 1);
  std::string expect = num(0.0);
  for (int i = 0; i < 4; ++i)
    for (int a = 0; a < 3; ++a) expect += "," + num(e.readings(a, i));
  EXPECT_EQ(row, expect);
  // The truth file is a calibration file with R̄, b̄ and each sensor's truth.
  const CalibrationFile t = read_calibration((dir / "truth.json").string());
  const auto truth = sc.truth();
  EXPECT_EQ(t.method, "truth");
  EXPECT_EQ(t.sensors, 4);
  EXPECT_LE((t.cal.R - truth.R_bar).norm(), 1e-12);
  EXPECT_LE((t.cal.b - truth.b_bar).norm(), 1e-12);
  EXPECT_NEAR(t.cal.field_norm, 491.682, 1e-12);
  ASSERT_EQ(t.per_sensor.size(), 4u);
  EXPECT_LE((t.per_sensor[2].cal.R - truth.R_sensor(2)).norm(), 1e-12);
  EXPECT_LE((t.per_sensor[2].cal.b - truth.b_sensor(2)).norm(), 1e-12);
  EXPECT_TRUE(t.extra.contains("scenario"));
}

TEST_F(Cli, SimulateFullSphereSingleSensorWithAccelerometer) {
  const RunResult r =
      run_magarray({"simulate", "--scenario", "full-sphere", "--sensors", "1", "--samples", "20",
                    "--accelerometer", "-o", (dir / "s.csv").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  const std::string csv = read_text(dir / "s.csv");
  EXPECT_EQ(csv.substr(0, csv.find('\n')), "t,mx,my,mz,ax,ay,az");
  // The dwell scenarios: an array's columns, the accelerometer's and gyroscope's, and the
  // truth's; options of the other scenarios are refused, and so are theirs elsewhere.
  const RunResult d =
      run_magarray({"simulate", "--scenario", "dwells-tilt", "--sensors", "2", "--dwells", "2",
                    "-o", (dir / "d.csv").string(), "--truth", (dir / "d.json").string()});
  ASSERT_EQ(d.code, 0) << d.err;
  const std::string dcsv = read_text(dir / "d.csv");
  EXPECT_EQ(dcsv.substr(0, dcsv.find('\n')),
            "t,m0_x,m0_y,m0_z,m1_x,m1_y,m1_z,ax,ay,az,gx,gy,gz,true_at_rest,true_qw,true_qx,"
            "true_qy,true_qz,true_heading_deg");
  EXPECT_EQ(std::count(dcsv.begin(), dcsv.end(), '\n'), 1 + 2 * 70);
  const CalibrationFile dt = read_calibration((dir / "d.json").string());
  EXPECT_EQ(dt.sensors, 2);
  ASSERT_TRUE(dt.accelerometer && dt.alignment);
  EXPECT_NEAR(dt.alignment->angle_deg,
              Eigen::AngleAxisd(dt.alignment->rotation).angle() * 180 / 3.14159265358979323846,
              1e-9);
  for (const auto& args : std::vector<std::vector<std::string>>{
           {"--scenario", "dwells", "--samples", "100"},
           {"--scenario", "dwells", "--tilt-amplitude", "10"},
           {"--scenario", "dwells-tilt", "--soft-iron-std", "0.1"},
           {"--scenario", "paper", "--dwells", "10"},
           {"--scenario", "full-sphere", "--misalignment", "1"},
           {"--scenario", "dwells", "--accelerometer"},
           {"--scenario", "dwells", "--sensors", "1", "--mounting-std", "0.2"}}) {
    std::vector<std::string> a = {"simulate"};
    a.insert(a.end(), args.begin(), args.end());
    a.insert(a.end(), {"-o", (dir / "x.csv").string(), "--truth", (dir / "x.json").string()});
    const RunResult refused = run_magarray(a);
    const std::string& option = args[args.size() == 5 ? 4 : 2];
    EXPECT_EQ(refused.code, 2) << args[1] << " " << option;
    EXPECT_TRUE(contains(refused.err, option)) << refused.err;
    EXPECT_FALSE(fs::exists(dir / "x.csv"));
    EXPECT_FALSE(fs::exists(dir / "x.json"));
  }
  const RunResult bad =
      run_magarray({"simulate", "--scenario", "moon", "-o", (dir / "m.csv").string()});
  EXPECT_EQ(bad.code, 2);
  EXPECT_TRUE(contains(bad.err, "'moon'")) << bad.err;
  EXPECT_FALSE(fs::exists(dir / "m.csv"));
}

// ---- calibrate -------------------------------------------------------------

TEST_F(Cli, CalibrateWritesTheDocumentedJson) {
  write_text(dir / "a.csv", sphere_log(2000, 5, true));
  const fs::path out = dir / "c.json";
  const RunResult r = run_magarray({"calibrate", (dir / "a.csv").string(), "-o", out.string(),
                                    "--method", "ls", "--unit", "mG", "--field-norm", "491.682"});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_TRUE(contains(r.err, "2000 rows, 2000 used, 0 rejected")) << r.err;
  EXPECT_TRUE(contains(r.err, "relative std")) << r.err;
  EXPECT_EQ(r.err.find('\r'), std::string::npos) << "progress bar drawn on a non-terminal";
  const Json j = parse_json_file(out.string());
  for (const char* k : {"format", "version", "method", "unit", "field_norm", "b", "R", "Cinv",
                        "noise_sigma", "samples", "quality"})
    EXPECT_TRUE(j.contains(k)) << k;
  EXPECT_EQ(j["version"], 1);
  EXPECT_EQ(j["method"], "ls");
  EXPECT_EQ(j["unit"], "mG");
  EXPECT_EQ(j["samples"]["used"], 2000);
  EXPECT_EQ(j["R"].size(), 3u);
  EXPECT_EQ(j["R"][0].size(), 3u);
  const CalibrationFile c = read_calibration(out.string());
  // Accuracy of the plain fit on a full sphere with σ = 1 mG, F = 491.682 mG.
  sim::Scenario<double, 1> sc(sim::full_sphere_params(2000, 5));
  const auto truth = sc.truth();
  EXPECT_LE(error_R(c.cal.R, truth.R_sensor(0)), 0.02);
  EXPECT_LE(error_b(c.cal.b, truth.b_sensor(0), 491.682), 0.01);
  ASSERT_TRUE(c.quality);
  EXPECT_LT(c.quality->magnitude_rel_std, 0.004);
  EXPECT_GT(c.quality->direction_coverage, 0.75);
  EXPECT_EQ(c.quality->direction_bins, 288);
  EXPECT_LT(c.quality->fit_condition, 100);
  ASSERT_TRUE(c.quality->field_gravity_cos_std);
  EXPECT_EQ(c.quality->field_gravity_samples, 2000u);
  ASSERT_TRUE(c.noise_sigma);
  EXPECT_NEAR(*c.noise_sigma, 1.0, 0.15);  // residual estimate of σ = 1 mG
  EXPECT_EQ(c.noise_sigma_source, "residual");
}

TEST_F(Cli, PerAxisNoiseIsEstimatedAndReported) {
  // σ = (0.5, 0.5, 2)% of F on a sphere: the per-axis fit reports each axis's σ (within 10%
  // here); the isotropic file has none. (Accuracy: test_consistent_mc.)
  const fs::path log = dir / "axes.csv";
  ASSERT_EQ(run_magarray({"simulate", "--scenario", "full-sphere", "--sensors", "1", "--samples",
                          "3000", "--noise-sigma-axes", "2.458,2.458,9.834", "--seed", "2",
                          "--truth", (dir / "truth.json").string(), "-o", log.string()})
                .code,
            0);
  const CalibrationFile truth = read_calibration((dir / "truth.json").string());
  ASSERT_TRUE(truth.noise_sigma_axes);
  EXPECT_EQ(*truth.noise_sigma_axes, Eigen::Vector3d(2.458, 2.458, 9.834));
  const fs::path pa = dir / "pa.json", iso = dir / "iso.json";
  const RunResult r = run_magarray({"calibrate", log.string(), "-o", pa.string(), "--noise-model",
                                    "per-axis", "--field-norm", "491.682"});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_TRUE(contains(r.err, "noise sigma per axis x ")) << r.err;
  ASSERT_EQ(
      run_magarray({"calibrate", log.string(), "-o", iso.string(), "--field-norm", "491.682"}).code,
      0);
  const CalibrationFile a = read_calibration(pa.string()), b = read_calibration(iso.string());
  ASSERT_TRUE(a.noise_sigma_axes);
  EXPECT_FALSE(b.noise_sigma_axes);
  EXPECT_FALSE(parse_json_file(iso.string()).contains("noise_sigma_axes"));
  EXPECT_FALSE(parse_json_file(pa.string()).contains("noise_covariance"));  // one sensor
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR((*a.noise_sigma_axes)(i), (*truth.noise_sigma_axes)(i),
                0.1 * (*truth.noise_sigma_axes)(i))
        << i;
  EXPECT_EQ(a.noise_sigma_source, "estimated");
  // The report shows them.
  const RunResult rep = run_magarray(
      {"report", log.string(), "--calibration", pa.string(), "-o", (dir / "rep").string()});
  ASSERT_EQ(rep.code, 0) << rep.err;
  EXPECT_TRUE(contains(read_text(dir / "rep" / "index.md"), "noise σ per axis x, y, z"));
  EXPECT_TRUE(contains(read_text(dir / "rep" / "index.html"), "noise σ per axis (x, y, z)"));
  // What per-axis noise cannot be given with: exit 2, no file.
  const std::vector<std::vector<std::string>> refused = {
      {"--noise-model", "per-axis", "--method", "akf"},
      {"--noise-model", "per-axis", "--method", "ls"},
      {"--noise-model", "per-axis", "--noise-sigma", "1"},
      {"--noise-model", "anisotropic"}};
  for (const auto& extra : refused) {
    std::vector<std::string> args = {"calibrate", log.string(), "-o", (dir / "no.json").string()};
    args.insert(args.end(), extra.begin(), extra.end());
    const RunResult e = run_magarray(args);
    EXPECT_EQ(e.code, 2) << extra[extra.size() - 1] << ": " << e.err;
    EXPECT_FALSE(fs::exists(dir / "no.json"));
  }
}

TEST_F(Cli, LocationGivesTheFieldModelsNormInTheDataUnit) {
  // --location and --date: F is WMM2025's there, converted from nT to the --unit; the file
  // records the place, the date and the model's F, inclination and declination. The log is
  // simulated at that F in mG and written in each unit.
  const GeomagneticField f =
      MagneticModel::wmm2025().at(-33.9, 18.4, 120, decimal_year("2027-04-20", "date"));
  const fs::path log = dir / "loc.csv";
  ASSERT_EQ(
      run_magarray({"simulate", "--scenario", "full-sphere", "--sensors", "1", "--samples", "2000",
                    "--seed", "4", "--field-norm", num(f.f / 100), "-o", log.string()})
          .code,
      0);
  std::vector<std::string> lines;
  std::istringstream text(read_text(log));
  for (std::string l; std::getline(text, l);) lines.push_back(l);
  for (const auto& [unit, per_nT] : std::vector<std::pair<std::string, double>>{
           {"mG", 1e-2}, {"uT", 1e-3}, {"nT", 1.0}, {"G", 1e-5}}) {
    const fs::path in = dir / ("loc_" + unit + ".csv"), out = dir / ("loc_" + unit + ".json");
    std::string s = lines[0] + "\n";  // t,mx,my,mz
    for (std::size_t k = 1; k < lines.size(); ++k) {
      std::stringstream ls(lines[k]);
      std::string cell;
      std::getline(ls, cell, ',');
      s += cell;
      while (std::getline(ls, cell, ',')) s += "," + num(std::stod(cell) * per_nT * 100);
      s += "\n";
    }
    write_text(in, s);
    const RunResult r = run_magarray({"calibrate", in.string(), "-o", out.string(), "--location",
                                      "-33.9,18.4,120", "--date", "2027-04-20", "--unit", unit});
    ASSERT_EQ(r.code, 0) << r.err;
    EXPECT_TRUE(contains(r.err, "field model WMM-2025 at -33.9, 18.4, 120 m on 2027-04-20"))
        << r.err;
    const CalibrationFile c = read_calibration(out.string());
    EXPECT_NEAR(c.cal.field_norm, f.f * per_nT, 1e-12 * f.f * per_nT) << unit;
    EXPECT_EQ(c.field_norm_source, "WMM-2025");
    EXPECT_TRUE(field_norm_known(c.field_norm_source));
    ASSERT_TRUE(c.location);
    EXPECT_EQ(c.location->model, "WMM-2025");
    EXPECT_EQ(c.location->date, "2027-04-20");
    EXPECT_EQ(c.location->latitude_deg, -33.9);
    EXPECT_EQ(c.location->longitude_deg, 18.4);
    EXPECT_EQ(c.location->altitude_m, 120.0);
    EXPECT_EQ(c.location->field_norm_nT, f.f);
    EXPECT_EQ(c.location->inclination_deg, f.inclination_deg);
    EXPECT_EQ(c.location->declination_deg, f.declination_deg);
  }
  // The altitude defaults to 0 and the date to today (UTC): refused once WMM2025 has expired.
  const fs::path today = dir / "today.json";
  const RunResult now = run_magarray({"calibrate", (dir / "loc_mG.csv").string(), "-o",
                                      today.string(), "--location", "51.5,-0.1", "--unit", "mG"});
  const double year = decimal_year(today_utc(), "today");
  if (year < MagneticModel::wmm2025().valid_until()) {
    ASSERT_EQ(now.code, 0) << now.err;
    const CalibrationFile t = read_calibration(today.string());
    ASSERT_TRUE(t.location);
    EXPECT_EQ(t.location->altitude_m, 0.0);
    EXPECT_EQ(t.location->date, today_utc());
    EXPECT_FALSE(contains(now.err, "warning")) << now.err;  // F of 0.49 G on data of 0.25
  } else {
    EXPECT_EQ(now.code, 2);
    EXPECT_TRUE(contains(now.err, "WMM-2025 is valid from")) << now.err;
  }
  // The wrong unit (mG data said to be in uT): F about a tenth of the data's scale, a warning.
  const RunResult wrong =
      run_magarray({"calibrate", (dir / "loc_mG.csv").string(), "-o", (dir / "wrong.json").string(),
                    "--location", "-33.9,18.4,120", "--date", "2027-04-20", "--unit", "uT"});
  ASSERT_EQ(wrong.code, 0) << wrong.err;
  EXPECT_TRUE(contains(wrong.err, "warning: the field model's F is 0.0")) << wrong.err;  // ~0.1
  EXPECT_TRUE(contains(wrong.err, "times the data's own scale: is --unit uT the data's unit?"))
      << wrong.err;
  // Refused, exit 2 and no file: no unit, F twice, a date without a place, malformed or
  // out-of-model places and dates.
  const std::vector<std::pair<std::vector<std::string>, std::string>> refused = {
      {{"--location", "10,20"},
       "--location: the field model gives F in nT; give the data's --unit"},
      {{"--location", "10,20", "--unit", "mG", "--field-norm", "500"},
       "--field-norm and --location both set F"},
      {{"--date", "2026-01-01", "--unit", "mG"},
       "--date is the field model's date: give --location"},
      {{"--location", "10", "--unit", "mG"}, "is not LAT,LON or LAT,LON,ALT_M"},
      {{"--location", "10,20,30,40", "--unit", "mG"}, "is not LAT,LON or LAT,LON,ALT_M"},
      {{"--location", "10,,20", "--unit", "mG"}, "is not LAT,LON or LAT,LON,ALT_M"},
      {{"--location", "10,east", "--unit", "mG"}, "is not LAT,LON or LAT,LON,ALT_M"},
      {{"--location", "nan,20", "--unit", "mG"}, "is not LAT,LON or LAT,LON,ALT_M"},
      {{"--location", "91,20", "--unit", "mG", "--date", "2026-01-01"},
       "--location 91,20: latitude must be in [-90, 90] degrees"},
      {{"--location", "10,20,900000", "--unit", "mG", "--date", "2026-01-01"},
       "--location 10,20,900000: height must be in [-1 km, 850 km]"},
      {{"--location", "10,20", "--unit", "mG", "--date", "2031-01-01"},
       "--date 2031-01-01: WMM-2025 is valid from 2025-01-01 to 2029-12-31"},
      {{"--location", "10,20", "--unit", "mG", "--date", "2026-02-30"},
       "--date: '2026-02-30' is not a date YYYY-MM-DD"}};
  for (const auto& [extra, message] : refused) {
    std::vector<std::string> args = {"calibrate", log.string(), "-o", (dir / "no.json").string()};
    args.insert(args.end(), extra.begin(), extra.end());
    const RunResult e = run_magarray(args);
    EXPECT_EQ(e.code, 2) << message << ": " << e.err;
    EXPECT_TRUE(contains(e.err, message)) << e.err;
    EXPECT_FALSE(fs::exists(dir / "no.json"));
  }
}

TEST_F(Cli, PerAxisNoiseOfAMixedArrayIsAFullCovariance) {
  // Four sensors, three of them tilted by 45° on the board, each with σ = (2.5, 2.5, 10) in
  // its own frame: the unified average's noise is correlated in the board frame. With the
  // mountings given, --noise-model per-axis fits the full covariance and writes it (one
  // sensor's, as the board frame sees it) within 15% of the truth.
  const fs::path sim = dir / "arr.csv";
  ASSERT_EQ(run_magarray({"simulate", "--scenario", "full-sphere", "--sensors", "4", "--samples",
                          "3000", "--noise-sigma", "0", "--seed", "3", "--truth",
                          (dir / "truth.json").string(), "-o", sim.string()})
                .code,
            0);
  const double F = read_calibration((dir / "truth.json").string()).cal.field_norm;
  const auto rx = [](double deg) {
    return Eigen::Matrix3d(Eigen::AngleAxisd(deg * sim::deg, Eigen::Vector3d::UnitX()));
  };
  const std::vector<Eigen::Matrix3d> M = {Eigen::Matrix3d::Identity(), rx(45), rx(45),
                                          rx(-45) * sim::rot_z(30 * sim::deg)};
  const Eigen::Vector3d sigma(2.5, 2.5, 10.0);
  std::vector<std::string> lines;
  std::istringstream in(read_text(sim));
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  std::string s = lines[0] + "\n";
  sim::NormalSampler rng(17);
  for (std::size_t k = 1; k < lines.size(); ++k) {
    std::vector<double> v;
    std::stringstream ls(lines[k]);
    for (std::string c; std::getline(ls, c, ',');) v.push_back(std::stod(c));
    ASSERT_EQ(v.size(), 13u);
    s += num(v[0]);
    for (std::size_t i = 0; i < 4; ++i) {
      Eigen::Vector3d eta;
      for (int a = 0; a < 3; ++a) eta(a) = rng() * sigma(a);
      const Eigen::Vector3d m =
          M[i] * Eigen::Vector3d(v[1 + 3 * i], v[2 + 3 * i], v[3 + 3 * i]) + eta;
      for (int a = 0; a < 3; ++a) s += "," + num(m(a));
    }
    s += "\n";
  }
  write_text(dir / "mixed.csv", s);
  Json mj;
  mj["mounting"] = Json::array();
  for (const auto& R : M) mj["mounting"].push_back(json_of(R));
  write_text(dir / "mount.json", mj.dump());
  const fs::path full = dir / "full.json";
  const RunResult r = run_magarray({"calibrate", (dir / "mixed.csv").string(), "-o", full.string(),
                                    "--noise-model", "per-axis", "--mounting",
                                    (dir / "mount.json").string(), "--field-norm", num(F)});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_TRUE(contains(r.err, "noise correlation (board frame")) << r.err;
  const CalibrationFile c = read_calibration(full.string());
  ASSERT_TRUE(c.noise_covariance && c.noise_sigma_axes);
  const Eigen::Matrix3d truth =
      4.0 *
      average_noise_covariance(M.begin(), M.end(), Eigen::Matrix3d(sigma.cwiseAbs2().asDiagonal()));
  EXPECT_LE((*c.noise_covariance - truth).norm(), 0.15 * truth.norm())
      << *c.noise_covariance << "\nagainst\n"
      << truth;
  EXPECT_LE(((*c.noise_sigma_axes).cwiseAbs2() - c.noise_covariance->diagonal()).norm(),
            1e-9 * truth.norm());
  // The isotropic fit of the same log writes no covariance.
  const fs::path iso = dir / "iso.json";
  ASSERT_EQ(run_magarray({"calibrate", (dir / "mixed.csv").string(), "-o", iso.string(),
                          "--mounting", (dir / "mount.json").string(), "--field-norm", num(F)})
                .code,
            0);
  EXPECT_FALSE(parse_json_file(iso.string()).contains("noise_covariance"));
}

TEST_F(Cli, DefaultFieldNormKeepsTheRawScale) {
  const fs::path out = dir / "c.json";
  const RunResult r =
      run_magarray({"calibrate", good().string(), "-o", out.string(), "--method", "ls"});
  ASSERT_EQ(r.code, 0) << r.err;
  const CalibrationFile c = read_calibration(out.string());
  EXPECT_NEAR(c.cal.Cinv.determinant(), 1.0, 1e-12);
  EXPECT_EQ(c.field_norm_source, "unit determinant");
}

TEST_F(Cli, DefaultMethodIsConsistent) {
  const fs::path out = dir / "c.json";
  const RunResult r = run_magarray({"calibrate", good().string(), "-o", out.string()});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(read_calibration(out.string()).method, "consistent");
}

TEST_F(Cli, UnavailableMethodsAreClearErrors) {
  // Every method runs where this build has it; ML without Ceres is a clear error and no
  // file, never another method's result.
  for (const char* m : {"akf", "ml", "consistent", "ls"}) {
    const fs::path out = dir / (std::string(m) + ".json");
    const RunResult r =
        run_magarray({"calibrate", good().string(), "-o", out.string(), "--method", m});
    if (method_available(*parse_method(m))) {
      EXPECT_EQ(r.code, 0) << m << ": " << r.err;
      continue;
    }
    EXPECT_EQ(r.code, 2) << m;
    EXPECT_TRUE(contains(r.err, std::string("method '") + m + "' is not available")) << r.err;
    EXPECT_FALSE(fs::exists(out));
  }
  const RunResult r = run_magarray(
      {"calibrate", good().string(), "-o", (dir / "x.json").string(), "--method", "magic"});
  EXPECT_EQ(r.code, 2);
  EXPECT_TRUE(contains(r.err, "'magic'")) << r.err;
}

TEST_F(Cli, ColumnsOptionMapsOtherNames) {
  std::string s = "time,MagX,MagY,MagZ,extra\n";
  const std::string g = read_text(good());
  std::istringstream in(g);
  std::string line;
  std::getline(in, line);
  while (std::getline(in, line)) s += line + ",0\n";
  write_text(dir / "named.csv", s);
  const RunResult r =
      run_magarray({"calibrate", (dir / "named.csv").string(), "-o", (dir / "c.json").string(),
                    "--method", "ls", "--columns", "t=time,mx=MagX,my=MagY,mz=MagZ"});
  ASSERT_EQ(r.code, 0) << r.err;
  const RunResult ref = run_magarray(
      {"calibrate", good().string(), "-o", (dir / "ref.json").string(), "--method", "ls"});
  ASSERT_EQ(ref.code, 0);
  EXPECT_LE((read_calibration((dir / "c.json").string()).cal.R -
             read_calibration((dir / "ref.json").string()).cal.R)
                .norm(),
            1e-12);
}

TEST_F(Cli, NonFiniteCellsAreCountedAndSkippedUnlessStrict) {
  std::string g = read_text(good());
  // Lines 3 and 6 (1-based, header is line 1) get a NaN and an Inf.
  std::vector<std::string> lines;
  std::istringstream in(g);
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  lines[2] = "0.04,NaN,1,2";
  lines[5] = "0.1,1,-inf,2";
  std::string s;
  for (const auto& l : lines) s += l + "\n";
  write_text(dir / "nan.csv", s);
  const fs::path out = dir / "c.json";
  const RunResult r =
      run_magarray({"calibrate", (dir / "nan.csv").string(), "-o", out.string(), "--method", "ls"});
  ASSERT_EQ(r.code, 0) << r.err;
  const CalibrationFile c = read_calibration(out.string());
  EXPECT_EQ(c.rows, 600u);
  EXPECT_EQ(c.used, 598u);
  EXPECT_EQ(c.rejected, 2u);
  EXPECT_EQ(c.rejected_by_reason.at("non-finite cell"), 2u);
  EXPECT_TRUE(contains(r.err, "2 rejected")) << r.err;

  write_text(out, sentinel);
  const RunResult strict = run_magarray(
      {"calibrate", (dir / "nan.csv").string(), "-o", out.string(), "--method", "ls", "--strict"});
  EXPECT_EQ(strict.code, 2);
  EXPECT_TRUE(contains(strict.err,
                       (dir / "nan.csv").string() + ":3:6: non-finite value 'NaN' in column 'mx'"))
      << strict.err;
  EXPECT_EQ(read_text(out), sentinel);
}

TEST_F(Cli, WeakMotionIsRefusedWithTheMissingRotation) {
  // Yaw only: the board never tilts, so rotations about x and y are missing.
  const fs::path sim = dir / "yaw.csv";
  ASSERT_EQ(
      run_magarray({"simulate", "--sensors", "1", "--tilt-amplitude", "0", "-o", sim.string()})
          .code,
      0);
  const fs::path out = dir / "c.json";
  write_text(out, sentinel);
  const RunResult r =
      run_magarray({"calibrate", sim.string(), "-o", out.string(), "--method", "ls"});
  EXPECT_EQ(r.code, 3) << r.err;
  EXPECT_TRUE(contains(r.err, "too little motion")) << r.err;
  EXPECT_TRUE(contains(r.err, "rotate about the x axis and the y axis")) << r.err;
  EXPECT_EQ(read_text(out), sentinel);

  // A board that does not move at all: noise only. Seed 4 has no ellipsoid at all; the
  // ellipsoid fitted to seed 7 (where rounding lets one be found) leaves the calibrated
  // magnitude spread by half its mean. Both are refused.
  for (const std::uint64_t seed : {std::uint64_t{4}, std::uint64_t{7}}) {
    sim::NormalSampler rng(seed);
    std::string s = "mx,my,mz\n";
    for (int k = 0; k < 300; ++k)
      s += num(100 + rng()) + "," + num(20 + rng()) + "," + num(30 + rng()) + "\n";
    write_text(dir / "still.csv", s);
    const RunResult still = run_magarray(
        {"calibrate", (dir / "still.csv").string(), "-o", out.string(), "--method", "ls"});
    EXPECT_EQ(still.code, 3) << seed;
    EXPECT_TRUE(contains(still.err, "ellipsoid")) << still.err;
    EXPECT_TRUE(contains(still.err, "rotate the board about the x, y and z axes")) << still.err;
    EXPECT_EQ(read_text(out), sentinel);
  }

  // ±5° of tilt of the 32-sensor array is too little for a trustworthy fit: its smallest
  // principal spread is below the library's threshold (5%).
  const fs::path small = dir / "small.csv";
  ASSERT_EQ(
      run_magarray({"simulate", "--sensors", "32", "--tilt-amplitude", "5", "-o", small.string()})
          .code,
      0);
  const RunResult weak =
      run_magarray({"calibrate", small.string(), "-o", out.string(), "--method", "ls"});
  EXPECT_EQ(weak.code, 3);
  EXPECT_TRUE(contains(weak.err, "too little motion")) << weak.err;
  EXPECT_TRUE(contains(weak.err, "rotate about the x axis and the y axis")) << weak.err;
  EXPECT_EQ(read_text(out), sentinel);
}

TEST_F(Cli, ArrayEpochMissingASensorIsRefusedAndCounted) {
  const fs::path sim = dir / "arr.csv";
  ASSERT_EQ(
      run_magarray({"simulate", "--sensors", "8", "--samples", "400", "-o", sim.string()}).code, 0);
  std::vector<std::string> lines;
  std::istringstream in(read_text(sim));
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  // Empty the m5_y cell (field 1 + 5*3 + 1 = 17) of line 10.
  std::vector<std::string> f;
  std::stringstream ls(lines[9]);
  for (std::string c; std::getline(ls, c, ',');) f.push_back(c);
  f[17] = "";
  std::string joined;
  for (std::size_t i = 0; i < f.size(); ++i) joined += (i ? "," : "") + f[i];
  lines[9] = joined;
  std::string s;
  for (const auto& l : lines) s += l + "\n";
  write_text(dir / "gap.csv", s);
  const RunResult r = run_magarray(
      {"calibrate", (dir / "gap.csv").string(), "-o", (dir / "c.json").string(), "--method", "ls"});
  ASSERT_EQ(r.code, 0) << r.err;
  const CalibrationFile c = read_calibration((dir / "c.json").string());
  EXPECT_EQ(c.sensors, 8);
  EXPECT_EQ(c.rows, 400u);
  EXPECT_EQ(c.used, 399u);
  EXPECT_EQ(c.rejected_by_reason.at("empty cell"), 1u);
}

TEST_F(Cli, MountingRotationsAreUndoneBeforeAveraging) {
  // Sensor 1 soldered turned by 90° about z: its readings are Rz(90°)ᵀ... in its own
  // frame. With the nominal mounting given, the unified calibration is unchanged.
  const fs::path sim = dir / "arr.csv";
  ASSERT_EQ(
      run_magarray({"simulate", "--sensors", "2", "--samples", "600", "-o", sim.string()}).code, 0);
  const Eigen::Matrix3d M = sim::rot_z(90 * sim::deg).transpose();  // C_b^{b_1}: board -> sensor 1
  std::vector<std::string> lines;
  std::istringstream in(read_text(sim));
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  std::string s = lines[0] + "\n";
  for (std::size_t k = 1; k < lines.size(); ++k) {
    std::vector<double> v;
    std::stringstream ls(lines[k]);
    for (std::string c; std::getline(ls, c, ',');) v.push_back(std::stod(c));
    const Eigen::Vector3d m1 = M * Eigen::Vector3d(v[4], v[5], v[6]);
    s += num(v[0]) + "," + num(v[1]) + "," + num(v[2]) + "," + num(v[3]) + "," + num(m1(0)) + "," +
         num(m1(1)) + "," + num(m1(2)) + "\n";
  }
  write_text(dir / "turned.csv", s);
  Json mj;
  mj["mounting"] = Json::array({json_of(Eigen::Matrix3d(Eigen::Matrix3d::Identity())), json_of(M)});
  write_text(dir / "mount.json", mj.dump());
  ASSERT_EQ(
      run_magarray({"calibrate", sim.string(), "-o", (dir / "ref.json").string(), "--method", "ls"})
          .code,
      0);
  const RunResult r =
      run_magarray({"calibrate", (dir / "turned.csv").string(), "-o", (dir / "c.json").string(),
                    "--method", "ls", "--mounting", (dir / "mount.json").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto ref = read_calibration((dir / "ref.json").string()).cal;
  const auto got = read_calibration((dir / "c.json").string()).cal;
  EXPECT_LE((ref.R - got.R).norm(), 1e-6 * ref.R.norm());
  EXPECT_LE((ref.b - got.b).norm(), 1e-6 * ref.b.norm());
  // Without the mounting the turned sensor spoils the average.
  ASSERT_EQ(run_magarray({"calibrate", (dir / "turned.csv").string(), "-o",
                          (dir / "wrong.json").string(), "--method", "ls"})
                .code,
            0);
  EXPECT_GT((read_calibration((dir / "wrong.json").string()).cal.R - ref.R).norm(),
            1e-2 * ref.R.norm());
}

TEST_F(Cli, ProgressBarOnlyOnATerminalForLongFiles) {
  if (std::system("command -v script >/dev/null 2>&1") != 0)
    SKIP_UNLESS_CI("util-linux script(1) not installed");
  write_text(dir / "big.csv", sphere_log(120000, 2));
  const fs::path out = dir / "c.json";
  const RunResult plain =
      run_magarray({"calibrate", (dir / "big.csv").string(), "-o", out.string(), "--method", "ls"});
  ASSERT_EQ(plain.code, 0) << plain.err;
  EXPECT_EQ(plain.err.find('\r'), std::string::npos);
  // Under a pseudo-terminal the bar is drawn.
  const std::string cmd = "script -qec " +
                          shell_quote(shell_quote(MAGARRAY_CLI_PATH) + " calibrate " +
                                      shell_quote((dir / "big.csv").string()) + " -o " +
                                      shell_quote(out.string()) + " --method ls") +
                          " /dev/null > " + shell_quote((dir / "tty.txt").string());
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  const std::string tty = read_text(dir / "tty.txt");
  EXPECT_TRUE(contains(tty, "\r")) << tty;
  EXPECT_TRUE(contains(tty, "100%")) << tty;
  // A short file shows no bar even on a terminal.
  const std::string cmd2 =
      "script -qec " +
      shell_quote(shell_quote(MAGARRAY_CLI_PATH) + " calibrate " + shell_quote(good().string()) +
                  " -o " + shell_quote(out.string()) + " --method ls") +
      " /dev/null > " + shell_quote((dir / "tty2.txt").string());
  ASSERT_EQ(std::system(cmd2.c_str()), 0);
  EXPECT_FALSE(contains(read_text(dir / "tty2.txt"), "%]"));
  EXPECT_FALSE(contains(read_text(dir / "tty2.txt"), "100%"));
}

// ---- bad input: exit 2, file:line:column and the text, nothing changed -------

TEST_F(Cli, BadInputMalformedNumber) {
  const RunResult r = bad_calibrate("mx,my,mz\n1,2,3\n4,5x,6\n");
  EXPECT_TRUE(contains(r.err, "bad.csv:3:3: malformed number '5x' in column 'my'")) << r.err;
}

TEST_F(Cli, BadInputWrongColumnCount) {
  const RunResult r = bad_calibrate("mx,my,mz\n1,2,3\n4,5,6,7\n");
  EXPECT_TRUE(contains(
      r.err, "bad.csv:3:7: wrong column count: 4 fields where the header has 3 in '4,5,6,7'"))
      << r.err;
  const RunResult few = bad_calibrate("mx,my,mz\n1,2\n");
  EXPECT_TRUE(contains(few.err,
                       "bad.csv:2:4: wrong column count: 2 fields where the header has 3 in '1,2'"))
      << few.err;
}

TEST_F(Cli, BadInputMissingHeader) {
  const RunResult r = bad_calibrate("1.5,2,3\n4,5,6\n");
  EXPECT_TRUE(
      contains(r.err, "bad.csv:1:1: missing header: the first line '1.5,2,3' holds numbers"))
      << r.err;
}

TEST_F(Cli, BadInputUnknownColumnInColumnsOption) {
  const RunResult r = bad_calibrate("a,b,c\n1,2,3\n", {"--columns", "mx=a,my=b,mz=zz"});
  EXPECT_TRUE(contains(
      r.err,
      "bad.csv:1: --columns names column 'zz', which the header does not have (header: 'a,b,c')"))
      << r.err;
}

TEST_F(Cli, BadInputHeaderWithoutATriple) {
  const RunResult r = bad_calibrate("t,mx,my\n0,1,2\n");
  EXPECT_TRUE(contains(
      r.err,
      "bad.csv:1:1: the header has no complete magnetometer triple: mz is missing (header: 't,mx,my')"))
      << r.err;
  const RunResult arr = bad_calibrate("m0_x,m0_y,m0_z,m1_x,m1_z\n1,2,3,4,5\n");
  EXPECT_TRUE(contains(arr.err, "no complete triple for sensor 1: 'm1_y' is missing")) << arr.err;
  const RunResult none = bad_calibrate("x,y,z\n1,2,3\n");
  EXPECT_TRUE(contains(none.err, "no complete magnetometer triple (header: 'x,y,z')")) << none.err;
}

TEST_F(Cli, BadInputEmptyFile) {
  const RunResult r = bad_calibrate("");
  EXPECT_TRUE(contains(r.err, "bad.csv: empty file")) << r.err;
  const RunResult header_only = bad_calibrate("mx,my,mz\n");
  EXPECT_TRUE(contains(header_only.err, "bad.csv: no data rows after the header"))
      << header_only.err;
}

TEST_F(Cli, BadInputNonUtf8Header) {
  const RunResult r = bad_calibrate(
      "mx,my,m\xff"
      "z\n1,2,3\n");
  EXPECT_TRUE(contains(r.err, "bad.csv:1:8: header is not valid UTF-8 at 'mx,my,m\\xffz'"))
      << r.err;
}

TEST_F(Cli, BadInputForApplyAndReportToo) {
  ASSERT_EQ(run_magarray(
                {"calibrate", good().string(), "-o", (dir / "c.json").string(), "--method", "ls"})
                .code,
            0);
  write_text(dir / "bad.csv", "mx,my,mz\n1,2,3\n4,five,6\n");
  write_text(dir / "out.csv", sentinel);
  const RunResult a = run_magarray({"apply", "-c", (dir / "c.json").string(),
                                    (dir / "bad.csv").string(), "-o", (dir / "out.csv").string()});
  EXPECT_EQ(a.code, 2);
  EXPECT_TRUE(contains(a.err, "bad.csv:3:3: malformed number 'five' in column 'my'")) << a.err;
  EXPECT_EQ(read_text(dir / "out.csv"), sentinel);
  EXPECT_TRUE(dir.temporaries().empty());
  const RunResult rep = run_magarray({"report", (dir / "bad.csv").string(), "-c",
                                      (dir / "c.json").string(), "-o", (dir / "rep").string()});
  EXPECT_EQ(rep.code, 2);
  EXPECT_TRUE(contains(rep.err, "bad.csv:3:3: malformed number 'five'")) << rep.err;
  EXPECT_FALSE(fs::exists(dir / "rep"));
}

TEST_F(Cli, ApplyRefusesAMalformedTimeOrAccelerometerCell) {
  // apply reads records as calibrate does: a t or accelerometer cell that is not a number is
  // an input error with its place, not a row passed through.
  ASSERT_EQ(run_magarray(
                {"calibrate", good().string(), "-o", (dir / "c.json").string(), "--method", "ls"})
                .code,
            0);
  const std::pair<const char*, const char*> cases[] = {
      {"t,mx,my,mz\n0,1,2,3\n0.1o,4,5,6\n", "bad.csv:3:1: malformed number '0.1o' in column 't'"},
      {"mx,my,mz,ax,ay,az\n1,2,3,0,0,1\n4,5,6,0,O,1\n",
       "bad.csv:3:9: malformed number 'O' in column 'ay'"}};
  for (const auto& [text, message] : cases) {
    write_text(dir / "bad.csv", text);
    write_text(dir / "out.csv", sentinel);
    const RunResult a =
        run_magarray({"apply", "-c", (dir / "c.json").string(), (dir / "bad.csv").string(), "-o",
                      (dir / "out.csv").string()});
    EXPECT_EQ(a.code, 2) << text;
    EXPECT_TRUE(contains(a.err, message)) << a.err;
    EXPECT_EQ(read_text(dir / "out.csv"), sentinel);
    EXPECT_TRUE(dir.temporaries().empty());
  }
}

TEST_F(Cli, BadCalibrationJson) {
  write_text(
      dir / "broken.json",
      "{\n  \"format\": \"magarray-calibration\",\n  \"version\": 1,\n  \"R\": [1, 2,,]\n}\n");
  const RunResult r =
      run_magarray({"export", "-c", (dir / "broken.json").string(), "--format", "px4"});
  EXPECT_EQ(r.code, 2);
  EXPECT_TRUE(contains(r.err, "broken.json:4:14: JSON syntax error")) << r.err;
  write_text(dir / "v2.json", "{\"format\": \"magarray-calibration\", \"version\": 2}");
  const RunResult v = run_magarray({"export", "-c", (dir / "v2.json").string(), "--format", "px4"});
  EXPECT_EQ(v.code, 2);
  EXPECT_TRUE(contains(v.err, "v2.json: /version: format version 2 is not supported")) << v.err;
}

// ---- apply -----------------------------------------------------------------

TEST_F(Cli, ApplyAppendsCalibratedColumns) {
  ASSERT_EQ(run_magarray({"calibrate", good().string(), "-o", (dir / "c.json").string(), "--method",
                          "ls", "--field-norm", "491.682"})
                .code,
            0);
  const RunResult r = run_magarray({"apply", "--calibration", (dir / "c.json").string(),
                                    good().string(), "-o", (dir / "out.csv").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  const CalibrationFile c = read_calibration((dir / "c.json").string());
  std::istringstream in(read_text(dir / "out.csv")), orig(read_text(good()));
  std::string line, oline;
  std::getline(in, line);
  std::getline(orig, oline);
  EXPECT_EQ(line, oline + ",cal_x,cal_y,cal_z");
  int rows = 0;
  while (std::getline(in, line)) {
    std::getline(orig, oline);
    ASSERT_EQ(line.substr(0, oline.size()), oline);  // original text kept verbatim
    std::vector<double> v;
    std::stringstream ls(line);
    for (std::string cell; std::getline(ls, cell, ',');) v.push_back(std::stod(cell));
    ASSERT_EQ(v.size(), 7u);
    const Eigen::Vector3d m = c.cal.apply(Eigen::Vector3d(v[1], v[2], v[3]));
    EXPECT_NEAR(v[4], m(0), 1e-9 * 491.682);
    EXPECT_NEAR(v[6], m(2), 1e-9 * 491.682);
    EXPECT_NEAR(Eigen::Vector3d(v[4], v[5], v[6]).norm(), 491.682, 0.02 * 491.682);
    ++rows;
  }
  EXPECT_EQ(rows, 600);
  // A calibration of another sensor set is refused.
  ASSERT_EQ(run_magarray(
                {"simulate", "--sensors", "3", "--samples", "10", "-o", (dir / "arr.csv").string()})
                .code,
            0);
  const RunResult mismatch =
      run_magarray({"apply", "-c", (dir / "c.json").string(), (dir / "arr.csv").string(), "-o",
                    (dir / "o2.csv").string()});
  EXPECT_EQ(mismatch.code, 2);
  EXPECT_TRUE(contains(mismatch.err, "3 sensor(s)")) << mismatch.err;
  EXPECT_FALSE(fs::exists(dir / "o2.csv"));
}

TEST_F(Cli, HelpShowsEveryDefault) {
  // Each option with a default shows it after '=' (CLI11's form), from the options structs.
  const std::vector<std::pair<std::string, std::vector<std::string>>> cases = {
      {"calibrate", {"--method TEXT=consistent", "--min-coverage FLOAT:NUMBER [0, 1]=0.4"}},
      {"simulate",
       {"--scenario TEXT=paper", "--sensors INT:INTEGER [1, 64]=32",
        "--samples UINT:INTEGER [1, 1000000000000]=3000", "=491.682", "[0, 90]=20"}},
      {"report", {"--format TEXT=png", "--max-points UINT:INTEGER [1, 10000000]=4000"}},
      {"export", {"--name TEXT=magarray"}}};
  for (const auto& [command, shown] : cases) {
    const RunResult r = run_magarray({command, "--help"});
    ASSERT_EQ(r.code, 0) << command << ": " << r.err;
    for (const auto& s : shown)
      EXPECT_TRUE(contains(r.out, s)) << command << ": " << s << "\n" << r.out;
  }
  // --instance's internal "first of the format" (-1) is not shown as a value.
  const RunResult e = run_magarray({"export", "--help"});
  EXPECT_FALSE(contains(e.out, "=-1")) << e.out;
}

// ---- report ----------------------------------------------------------------

/// The data the page embeds: the text of its <script type="application/json" id="data">.
std::string page_data_text(const std::string& html) {
  const std::string open = "<script type=\"application/json\" id=\"data\">";
  const auto a = html.find(open);
  if (a == std::string::npos) return "";
  const auto b = html.find("</script>", a);
  return html.substr(a + open.size(), b - a - open.size());
}

/// The page needs nothing but itself: no address, no external script, style, font or image;
/// its only links are to the plot files `links` beside it.
void expect_self_contained(const std::string& html, const std::vector<std::string>& links) {
  std::string low = html;
  for (char& c : low) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  for (const char* s : {"http:", "https:", "ftp:", "//cdn", "src=", "<link", "@import",
                        "@font-face", "fetch(", "xmlhttprequest", "<iframe", "<img", "<object"})
    EXPECT_FALSE(contains(low, s)) << s;
  for (std::size_t p = low.find("url("); p != std::string::npos; p = low.find("url(", p + 1))
    EXPECT_EQ(low.substr(p, 5), "url(#") << low.substr(p, 40);  // a pattern of the page itself
  std::size_t hrefs = 0;
  for (std::size_t p = html.find("href=\""); p != std::string::npos;
       p = html.find("href=\"", p + 1)) {
    const std::string target = html.substr(p + 6, html.find('"', p + 6) - p - 6);
    EXPECT_NE(std::find(links.begin(), links.end(), target), links.end()) << target;
    ++hrefs;
  }
  EXPECT_EQ(hrefs, links.size());
}

TEST_F(Cli, ReportWritesPlotsAndIndex) {
  write_text(dir / "a.csv", sphere_log(1500, 4, true));
  ASSERT_EQ(run_magarray({"calibrate", (dir / "a.csv").string(), "-o", (dir / "c.json").string(),
                          "--method", "ls"})
                .code,
            0);
  const RunResult r = run_magarray({"report", (dir / "a.csv").string(), "--calibration",
                                    (dir / "c.json").string(), "-o", (dir / "rep").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  for (const char* f : {"projections.png", "magnitude.png", "coverage.png"}) {
    const std::string png = read_text(dir / "rep" / f);
    ASSERT_GT(png.size(), 5000u) << f;
    EXPECT_EQ(png.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8)) << f;
  }
  const std::string md = read_text(dir / "rep" / "index.md");
  for (const char* s : {"![projections](projections.png)", "![magnitude](magnitude.png)",
                        "![coverage](coverage.png)", "relative std of the calibrated magnitude",
                        "direction coverage", "cos(field, accelerometer)"})
    EXPECT_TRUE(contains(md, s)) << s;
  EXPECT_TRUE(dir.temporaries().empty());
  const RunResult svg =
      run_magarray({"report", (dir / "a.csv").string(), "-c", (dir / "c.json").string(), "-o",
                    (dir / "rep-svg").string(), "--format", "svg"});
  ASSERT_EQ(svg.code, 0) << svg.err;
  EXPECT_TRUE(contains(read_text(dir / "rep-svg" / "coverage.svg"), "<svg"));
  expect_self_contained(read_text(dir / "rep-svg" / "index.html"),
                        {"projections.svg", "magnitude.svg", "coverage.svg"});
}

TEST_F(Cli, ReportPageEmbedsTheSamplesAndFigures) {
  // DIR/index.html: the samples thinned as the plots are, the calibrated ones as apply gives
  // them, every sample counted in the coverage, and the summary's figures as calibrate's.
  const std::string log = sphere_log(1500, 4, true);
  write_text(dir / "a.csv", log);
  const RunResult cal = run_magarray(
      {"calibrate", (dir / "a.csv").string(), "-o", (dir / "c.json").string(), "--unit", "mG"});
  ASSERT_EQ(cal.code, 0) << cal.err;
  const RunResult r =
      run_magarray({"report", (dir / "a.csv").string(), "-c", (dir / "c.json").string(), "-o",
                    (dir / "rep").string(), "--max-points", "400"});
  ASSERT_EQ(r.code, 0) << r.err;
  const std::string html = read_text(dir / "rep" / "index.html");
  expect_self_contained(html, {"projections.png", "magnitude.png", "coverage.png"});
  const auto j = nlohmann::json::parse(page_data_text(html));
  const CalibrationFile c = read_calibration((dir / "c.json").string());
  const std::vector<Eigen::Vector3d> raw = raw_samples(log, 1);
  ASSERT_EQ(raw.size(), 1500u);
  EXPECT_TRUE(j.at("calibrated").get<bool>());
  EXPECT_EQ(j.at("samples").get<std::size_t>(), 1500u);
  ASSERT_EQ(j.at("stride").get<std::size_t>(), 4u);  // ⌈1500 / 400⌉
  ASSERT_EQ(j.at("raw").size(), 3u * 375);
  ASSERT_EQ(j.at("cal").size(), 3u * 375);
  ASSERT_EQ(j.at("t").size(), 375u);
  double worst = 0;
  for (std::size_t k = 0; k < 375; ++k) {
    const Eigen::Vector3d m = c.cal.apply(raw[4 * k]);
    for (int a = 0; a < 3; ++a) {
      EXPECT_EQ(j["raw"][3 * k + a].get<double>(), raw[4 * k](a)) << k;  // exact round trip
      worst = std::max(worst, std::abs(j["cal"][3 * k + a].get<double>() - m(a)));
    }
  }
  EXPECT_LE(worst, 1e-12 * c.cal.field_norm);
  EXPECT_EQ(j.at("F").get<double>(), c.cal.field_norm);
  // Every sample lies in one bin; the residual map's bins average to the mean of |m| - F.
  const auto& count = j.at("coverage").at("count");
  const auto& residual = j.at("residual");
  ASSERT_EQ(count.size(), 288u);
  ASSERT_EQ(residual.size(), 288u);
  std::uint64_t total = 0, visited = 0;
  double weighted = 0;
  for (std::size_t k = 0; k < 288; ++k) {
    const auto n = count[k].get<std::uint64_t>();
    total += n;
    visited += n > 0;
    EXPECT_EQ(residual[k].is_null(), n == 0) << k;
    if (n > 0) weighted += static_cast<double>(n) * residual[k].get<double>();
  }
  EXPECT_EQ(total, 1500u);
  double mean = 0;
  for (const auto& m : raw) mean += (c.cal.apply(m).norm() - c.cal.field_norm) / 1500;
  EXPECT_NEAR(weighted / 1500, mean, 1e-9 * c.cal.field_norm);
  EXPECT_NEAR(j.at("coverage").at("share").get<double>(), static_cast<double>(visited) / 288,
              1e-15);
  // The summary states the fitness and the coverage as calibrate's summary does.
  const std::string fitness = line_starting(cal.err, "  fitness: ");
  ASSERT_FALSE(fitness.empty()) << cal.err;
  std::string verdict;  // as HTML text: "ArduPilot's" with its ' escaped
  for (char ch : fitness.substr(fitness.find("): ") + 3))
    verdict += ch == '\'' ? std::string("&#39;") : std::string(1, ch);
  EXPECT_TRUE(contains(html, verdict)) << verdict;
  EXPECT_TRUE(contains(
      html, printed("%.1f", 100.0 * static_cast<double>(visited) / 288) + " % of 288 bins"));
  EXPECT_TRUE(contains(html, "<td class=\"v pass\">")) << "the fitness's level";
  EXPECT_TRUE(contains(html, "dip angle"));
}

TEST_F(Cli, ReportPageEscapesTextFromFiles) {
  // A method, a unit and a file name that would end the data's <script>, open elements or
  // break the JSON: shown as text, read back exactly from the JSON. (The log is calibrated
  // under a plain name: the calibration file records the log's name, and JSON holds UTF-8.)
  const std::string name = "a<b>&'\"\xff.csv";
  write_text(dir / name, sphere_log(600, 3));
  write_text(dir / "plain.csv", read_text(dir / name));
  ASSERT_EQ(
      run_magarray({"calibrate", (dir / "plain.csv").string(), "-o", (dir / "c.json").string()})
          .code,
      0);
  const std::string method = "</script><script>alert(1)</script><!--";
  // The unit is also a label of the gnuplot script: it must not end its string or its line.
  const std::string pwned = (dir / "pwned").string();
  const std::string unit =
      "<img src=x onerror=alert(2)>\"\\\u2028&amp;'\nsystem 'touch " + pwned + "'\n'";
  auto c = nlohmann::json::parse(read_text(dir / "c.json"));
  c["method"] = method;
  c["unit"] = unit;
  write_text(dir / "c.json", c.dump(2));
  const RunResult r = run_magarray({"report", (dir / name).string(), "-c",
                                    (dir / "c.json").string(), "-o", (dir / "rep").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_FALSE(fs::exists(pwned)) << "gnuplot ran a command from the unit";
  const std::string html = read_text(dir / "rep" / "index.html");
  for (const char* s : {"<img", "<script>alert", "<!--", "<b>"})
    EXPECT_FALSE(contains(html, s)) << s;
  std::size_t scripts = 0;
  for (auto p = html.find("</script"); p != std::string::npos; p = html.find("</script", p + 1))
    ++scripts;
  EXPECT_EQ(scripts, 2u);  // the data's and the code's, nothing else ended one
  EXPECT_TRUE(contains(html, "&lt;/script&gt;&lt;script&gt;alert(1)&lt;/script&gt;&lt;!--"));
  EXPECT_TRUE(contains(html, "&lt;img src=x onerror=alert(2)&gt;&quot;"));
  EXPECT_TRUE(contains(html, "a&lt;b&gt;&amp;&#39;&quot;"));
  const std::string text = page_data_text(html);
  EXPECT_FALSE(contains(text, "<")) << "a < in the data could end its script";
  const auto j = nlohmann::json::parse(text);
  EXPECT_EQ(j.at("method").get<std::string>(), method);
  EXPECT_EQ(j.at("unit").get<std::string>(), unit);
  // The byte that is not UTF-8 becomes U+FFFD; the rest of the name is kept.
  EXPECT_EQ(j.at("log").get<std::string>(), (dir / "a<b>&'\"").string() + "\xef\xbf\xbd.csv");
}

TEST_F(Cli, ALogNameThatIsNotUtf8IsRecordedWithAReplacementCharacter) {
  // The calibration file records the log's name, and JSON text is UTF-8: a byte that is not
  // is written as U+FFFD, and the log is calibrated as any other (it was a failure, exit 1).
  const std::string name = "raw\xff.csv";
  write_text(dir / name, sphere_log(600, 3));
  const RunResult r =
      run_magarray({"calibrate", (dir / name).string(), "-o", (dir / "c.json").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  const std::string text = read_text(dir / "c.json");
  EXPECT_TRUE(contains(text, "raw\xef\xbf\xbd.csv")) << text;
  EXPECT_FALSE(contains(text, "raw\xff"));
  EXPECT_TRUE(nlohmann::json::parse(text).is_object());
  EXPECT_EQ(read_calibration((dir / "c.json").string()).sensors, 1);
}

// ---- export ----------------------------------------------------------------

/// "NAME,VALUE" or "param set NAME VALUE" lines -> name -> float, as the autopilot stores them.
std::map<std::string, float> parse_params(const std::string& text) {
  std::map<std::string, float> p;
  std::istringstream in(text);
  for (std::string l; std::getline(in, l);) {
    if (l.empty() || l[0] == '#') continue;
    if (l.rfind("param set ", 0) == 0) {
      std::istringstream ls(l.substr(10));
      std::string name, value;
      ls >> name >> value;
      p[name] = std::stof(value);
    } else {
      const auto c = l.find(',');
      p[l.substr(0, c)] = std::stof(l.substr(c + 1));
    }
  }
  return p;
}

TEST_F(Cli, ExportArduPilotAndPx4ReproduceApply) {
  write_text(dir / "a.csv", sphere_log(1500, 8));
  ASSERT_EQ(run_magarray({"calibrate", (dir / "a.csv").string(), "-o", (dir / "c.json").string(),
                          "--method", "ls", "--unit", "mG"})
                .code,
            0);
  const CalibrationFile c = read_calibration((dir / "c.json").string());
  const RunResult ap =
      run_magarray({"export", "-c", (dir / "c.json").string(), "--format", "ardupilot"});
  ASSERT_EQ(ap.code, 0) << ap.err;
  const RunResult px = run_magarray(
      {"export", "-c", (dir / "c.json").string(), "--format", "px4", "--instance", "1"});
  ASSERT_EQ(px.code, 0) << px.err;
  auto a = parse_params(ap.out);
  auto p = parse_params(px.out);
  ASSERT_EQ(a.size(), 10u) << ap.out;
  ASSERT_EQ(p.size(), 9u) << px.out;
  ASSERT_TRUE(p.count("CAL_MAG1_XOFF")) << px.out;
  EXPECT_EQ(a["COMPASS_SCALE"], 0.0f) << "F was not given: " << ap.out;
  // Apply them the way each autopilot does (float parameters and arithmetic).
  std::istringstream in(read_text(dir / "a.csv"));
  std::string line;
  std::getline(in, line);
  double worst_ap = 0, worst_px = 0;
  while (std::getline(in, line)) {
    std::vector<double> v;
    std::stringstream ls(line);
    for (std::string cell; std::getline(ls, cell, ',');) v.push_back(std::stod(cell));
    const Eigen::Vector3d raw(v[1], v[2], v[3]);
    const Eigen::Vector3d m = c.cal.apply(raw);
    // ArduPilot, raw in mG: mag += offsets; mag *= scale; mag = M * mag.
    Eigen::Vector3f mag =
        raw.cast<float>() +
        Eigen::Vector3f(a["COMPASS_OFS_X"], a["COMPASS_OFS_Y"], a["COMPASS_OFS_Z"]);
    // ArduPilot applies COMPASS_SCALE only within 1/1.5..1.5 (Compass::have_scale_factor);
    // without --field-norm it is 0, no scale factor.
    if (!(a["COMPASS_SCALE"] < 1.0 / 1.5 || a["COMPASS_SCALE"] > 1.5)) mag *= a["COMPASS_SCALE"];
    Eigen::Matrix3f M;
    M << a["COMPASS_DIA_X"], a["COMPASS_ODI_X"], a["COMPASS_ODI_Y"], a["COMPASS_ODI_X"],
        a["COMPASS_DIA_Y"], a["COMPASS_ODI_Z"], a["COMPASS_ODI_Y"], a["COMPASS_ODI_Z"],
        a["COMPASS_DIA_Z"];
    mag = M * mag;
    worst_ap = std::max(worst_ap, (mag.cast<double>() - m).norm() / c.cal.field_norm);
    // PX4, raw in gauss: S (raw - offset).
    const Eigen::Vector3f rg = (raw * 1e-3).cast<float>();
    Eigen::Matrix3f S;
    S << p["CAL_MAG1_XSCALE"], p["CAL_MAG1_XODIAG"], p["CAL_MAG1_YODIAG"], p["CAL_MAG1_XODIAG"],
        p["CAL_MAG1_YSCALE"], p["CAL_MAG1_ZODIAG"], p["CAL_MAG1_YODIAG"], p["CAL_MAG1_ZODIAG"],
        p["CAL_MAG1_ZSCALE"];
    const Eigen::Vector3f cg =
        S * (rg - Eigen::Vector3f(p["CAL_MAG1_XOFF"], p["CAL_MAG1_YOFF"], p["CAL_MAG1_ZOFF"]));
    worst_px = std::max(worst_px, (cg.cast<double>() * 1e3 - m).norm() / c.cal.field_norm);
  }
  EXPECT_LE(worst_ap, 1e-6);
  EXPECT_LE(worst_px, 1e-6);
  std::printf("export round trip, worst |autopilot - apply| / F: ardupilot %.2e, px4 %.2e\n",
              worst_ap, worst_px);
}

TEST_F(Cli, ExportNeedsAKnownUnitOrAScale) {
  ASSERT_EQ(run_magarray(
                {"calibrate", good().string(), "-o", (dir / "c.json").string(), "--method", "ls"})
                .code,
            0);
  const RunResult r =
      run_magarray({"export", "-c", (dir / "c.json").string(), "--format", "ardupilot"});
  EXPECT_EQ(r.code, 2);
  EXPECT_TRUE(contains(r.err, "pass --gauss-per-unit")) << r.err;
  const RunResult ok = run_magarray({"export", "-c", (dir / "c.json").string(), "--format",
                                     "ardupilot", "--gauss-per-unit", "0.001", "--instance", "2",
                                     "-o", (dir / "ap.param").string()});
  ASSERT_EQ(ok.code, 0) << ok.err;
  EXPECT_TRUE(contains(read_text(dir / "ap.param"), "COMPASS_OFS2_X,"));
  EXPECT_EQ(ok.out, "");
}

TEST_F(Cli, ExportCHeaderCompilesAndReproducesApply) {
  if (std::system("command -v cc >/dev/null 2>&1") != 0) SKIP_UNLESS_CI("no C compiler");
  write_text(dir / "a.csv", sphere_log(300, 9));
  ASSERT_EQ(run_magarray({"calibrate", (dir / "a.csv").string(), "-o", (dir / "c.json").string(),
                          "--method", "ls"})
                .code,
            0);
  const RunResult h =
      run_magarray({"export", "-c", (dir / "c.json").string(), "--format", "c-header", "--name",
                    "board_mag", "-o", (dir / "board_mag.h").string()});
  ASSERT_EQ(h.code, 0) << h.err;
  write_text(
      dir / "main.c",
      "#include <stdio.h>\n#include \"board_mag.h\"\n"
      "int main(void) { float raw[3], out[3];\n"
      "  while (scanf(\"%f %f %f\", &raw[0], &raw[1], &raw[2]) == 3) {\n"
      "    board_mag_apply(raw, out); printf(\"%.9g %.9g %.9g\\n\", out[0], out[1], out[2]); }\n"
      "  return 0; }\n");
  const std::string cc =
      "cc -std=c99 -Wall -Wextra -Werror -o " + shell_quote((dir / "applyc").string()) + " " +
      shell_quote((dir / "main.c").string()) + " -I" + shell_quote(dir.path().string());
  ASSERT_EQ(std::system(cc.c_str()), 0);
  const CalibrationFile c = read_calibration((dir / "c.json").string());
  std::istringstream in(read_text(dir / "a.csv"));
  std::string line, input;
  std::getline(in, line);
  std::vector<Eigen::Vector3d> expect;
  while (std::getline(in, line)) {
    std::vector<double> v;
    std::stringstream ls(line);
    for (std::string cell; std::getline(ls, cell, ',');) v.push_back(std::stod(cell));
    input += num(v[1]) + " " + num(v[2]) + " " + num(v[3]) + "\n";
    expect.push_back(c.cal.apply(Eigen::Vector3d(v[1], v[2], v[3])));
  }
  write_text(dir / "in.txt", input);
  ASSERT_EQ(std::system((shell_quote((dir / "applyc").string()) + " < " +
                         shell_quote((dir / "in.txt").string()) + " > " +
                         shell_quote((dir / "out.txt").string()))
                            .c_str()),
            0);
  std::istringstream out(read_text(dir / "out.txt"));
  double worst = 0;
  for (const auto& e : expect) {
    Eigen::Vector3d got;
    out >> got(0) >> got(1) >> got(2);
    worst = std::max(worst, (got - e).norm() / c.cal.field_norm);
  }
  EXPECT_LE(worst, 1e-6);
}

}  // namespace
}  // namespace magarray::tool::test

namespace magarray::tool::test {
namespace {

TEST_F(Cli, MlSolvesAnArrayJointlyAndApplyUsesEverySensor) {
  if (!method_available(Method::ml)) {
    const RunResult r = run_magarray(
        {"calibrate", good().string(), "-o", (dir / "c.json").string(), "--method", "ml"});
    EXPECT_EQ(r.code, 2);
    EXPECT_TRUE(contains(r.err, "method 'ml' is not available")) << r.err;
    return;
  }
  const fs::path sim = dir / "arr.csv", truth = dir / "truth.json";
  ASSERT_EQ(run_magarray({"simulate", "--sensors", "4", "--samples", "600", "-o", sim.string(),
                          "--truth", truth.string()})
                .code,
            0);
  const RunResult r = run_magarray({"calibrate", sim.string(), "-o", (dir / "c.json").string(),
                                    "--method", "ml", "--field-norm", "491.682"});
  ASSERT_EQ(r.code, 0) << r.err;
  const CalibrationFile c = read_calibration((dir / "c.json").string());
  const CalibrationFile t = read_calibration(truth.string());
  ASSERT_EQ(c.per_sensor.size(), 4u);
  EXPECT_EQ(c.noise_sigma_source, "estimated");
  EXPECT_NEAR(*c.noise_sigma, 1.0, 0.1);
  EXPECT_LE(error_R(c.cal.R, t.cal.R), 0.02);
  for (int i = 0; i < 4; ++i)
    EXPECT_LE(error_R(c.per_sensor[i].cal.R, t.per_sensor[i].cal.R), 0.02) << i;
  const RunResult a = run_magarray(
      {"apply", "-c", (dir / "c.json").string(), sim.string(), "-o", (dir / "out.csv").string()});
  ASSERT_EQ(a.code, 0) << a.err;
  const std::string out = read_text(dir / "out.csv");
  EXPECT_TRUE(
      contains(out.substr(0, out.find('\n')), ",cal_x,cal_y,cal_z,m0_cal_x,m0_cal_y,m0_cal_z,"))
      << out.substr(0, 300);
}

TEST_F(Cli, ApplyCalibratesEachWholeSensorOfAnIncompleteEpoch) {
  // The simulator's truth is a per-sensor calibration. Sensor 1 loses a cell on row 5 and
  // sensor 2 reads NaN on row 9: those epochs get no fused field (never an average of fewer
  // sensors), but each whole sensor of them is still calibrated by its own calibration.
  const fs::path sim = dir / "arr.csv", truth = dir / "truth.json";
  ASSERT_EQ(run_magarray({"simulate", "--sensors", "3", "--samples", "40", "-o", sim.string(),
                          "--truth", truth.string()})
                .code,
            0);
  std::vector<std::vector<std::string>> rows;
  {
    std::istringstream in(read_text(sim));
    for (std::string line; std::getline(in, line);) {
      rows.emplace_back();
      std::stringstream ls(line);
      for (std::string cell; std::getline(ls, cell, ',');) rows.back().push_back(cell);
      if (line.back() == ',') rows.back().push_back("");
    }
  }
  ASSERT_EQ(rows.size(), 41u);
  ASSERT_EQ(rows[0][4], "m1_x");
  ASSERT_EQ(rows[0][9], "m2_z");
  rows[5][4] = "";
  rows[9][9] = "nan";
  std::string text;
  for (const auto& r : rows) {
    for (std::size_t i = 0; i < r.size(); ++i) text += (i ? "," : "") + r[i];
    text += "\n";
  }
  write_text(dir / "holes.csv", text);
  const RunResult r = run_magarray({"apply", "-c", truth.string(), (dir / "holes.csv").string(),
                                    "-o", (dir / "out.csv").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  const CalibrationFile t = read_calibration(truth.string());
  ASSERT_EQ(t.per_sensor.size(), 3u);
  std::istringstream out(read_text(dir / "out.csv"));
  std::string line;
  std::getline(out, line);
  EXPECT_EQ(line, text.substr(0, text.find('\n')) +
                      ",cal_x,cal_y,cal_z,m0_cal_x,m0_cal_y,m0_cal_z,m1_cal_x,m1_cal_y,m1_cal_z,"
                      "m2_cal_x,m2_cal_y,m2_cal_z");
  const double F = t.cal.field_norm;
  for (std::size_t k = 1; k < rows.size(); ++k) {
    ASSERT_TRUE(std::getline(out, line)) << k;
    std::vector<std::string> cells;
    std::stringstream ls(line);
    for (std::string cell; std::getline(ls, cell, ',');) cells.push_back(cell);
    if (line.back() == ',') cells.push_back("");
    ASSERT_EQ(cells.size(), 10u + 3u + 9u) << line;
    for (std::size_t i = 0; i < 10; ++i) EXPECT_EQ(cells[i], rows[k][i]) << k;  // verbatim
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    bool whole = true;
    for (int s = 0; s < 3; ++s) {
      const bool hole = (k == 5 && s == 1) || (k == 9 && s == 2);
      whole = whole && !hole;
      const std::size_t at = 13 + 3 * static_cast<std::size_t>(s);
      if (hole) {
        for (std::size_t a = 0; a < 3; ++a) EXPECT_EQ(cells[at + a], "") << k << " " << s;
        continue;
      }
      Eigen::Vector3d raw;
      for (int c = 0; c < 3; ++c)
        raw(c) = std::stod(rows[k][1 + 3 * static_cast<std::size_t>(s) + c]);
      sum += raw;
      const Eigen::Vector3d m = t.per_sensor[static_cast<std::size_t>(s)].cal.apply(raw);
      for (int c = 0; c < 3; ++c)
        EXPECT_NEAR(std::stod(cells[at + static_cast<std::size_t>(c)]), m(c), 1e-9 * F)
            << k << " " << s;
    }
    if (!whole) {
      for (std::size_t a = 10; a < 13; ++a) EXPECT_EQ(cells[a], "") << k;
      continue;
    }
    // No mounting given: the unified average is the mean of the readings.
    const Eigen::Vector3d m = t.cal.apply(Eigen::Vector3d(sum / 3));
    for (int c = 0; c < 3; ++c)
      EXPECT_NEAR(std::stod(cells[10 + static_cast<std::size_t>(c)]), m(c), 1e-9 * F) << k;
  }
  EXPECT_FALSE(std::getline(out, line));
}

TEST_F(Cli, AkfCalibrates) {
  write_text(dir / "a.csv", sphere_log(2000, 6));
  const RunResult r =
      run_magarray({"calibrate", (dir / "a.csv").string(), "-o", (dir / "c.json").string(),
                    "--method", "akf", "--field-norm", "491.682"});
  ASSERT_EQ(r.code, 0) << r.err;
  sim::Scenario<double, 1> sc(sim::full_sphere_params(2000, 6));
  EXPECT_LE(error_R(read_calibration((dir / "c.json").string()).cal.R, sc.truth().R_sensor(0)),
            0.02);
}

// ---- the calibrate summary: fitness, coverage, unit, dip --------------------

/// RMS of |m| − F over `raw` under the calibration in `json`, computed here from b, Cinv, F.
double rms_residual(const std::string& json, const std::vector<Eigen::Vector3d>& raw) {
  const CalibrationFile c = read_calibration(json);
  double sum = 0;
  for (const auto& m : raw) {
    const double r = (c.cal.Cinv * (m - c.cal.b)).norm() - c.cal.field_norm;
    sum += r * r;
  }
  return std::sqrt(sum / static_cast<double>(raw.size()));
}

TEST_F(Cli, FitnessIsTheRmsOfTheMagnitudeResidualInMilligauss) {
  const std::string log = shipped_log();
  const fs::path out = dir / "c.json";
  const RunResult r = run_magarray({"calibrate", log, "-o", out.string(), "--unit", "G"});
  ASSERT_EQ(r.code, 0) << r.err;
  const CalibrationFile c = read_calibration(out.string());
  const std::vector<Eigen::Vector3d> raw = raw_samples(read_text(log), 3);
  ASSERT_EQ(c.used, raw.size()) << "the independent figure needs every sample used";
  const double fitness = 1000 * rms_residual(out.string(), raw);  // G -> mG
  ASSERT_TRUE(c.quality && c.quality->fitness);
  EXPECT_NEAR(*c.quality->fitness, fitness, 1e-9 * fitness);
  EXPECT_EQ(c.quality->fitness_unit, "mG");
  const Json j = parse_json_file(out.string());
  EXPECT_TRUE(j["quality"].contains("fitness"));
  EXPECT_EQ(j["quality"]["fitness_unit"], "mG");
  // The documented format and level: within 16 mG (ArduPilot's default COMPASS_CAL_FIT) passes.
  ASSERT_LE(fitness, 16.0);
  EXPECT_EQ(line_starting(r.err, "  fitness: "),
            "  fitness: " + printed("%.3g", fitness) + " mG (RMS of |m| - F; |m| relative std " +
                printed("%.3f", 100 * c.quality->magnitude_rel_std) +
                "%): pass, within ArduPilot's default COMPASS_CAL_FIT of 16 mG")
      << r.err;
  // A unit is given: no word about a missing one.
  EXPECT_FALSE(contains(r.err, "unit: none given")) << r.err;
}

TEST_F(Cli, FitnessLevelsInMilligaussAndRelativeToFWithoutAUnit) {
  // σ per axis on a sphere of F = 491.682 mG: |m| - F has an RMS of about σ times the gain of
  // C̄⁻¹ (eq. 30's C is no rotation), so the three σ's land in the three levels.
  const struct {
    double sigma;
    const char* level;
  } cases[] = {{8, "pass"}, {25, "warn"}, {60, "fail"}};
  for (const auto& k : cases) {
    sim::ScenarioParams p = sim::full_sphere_params(3000, 8);
    p.noise_std = k.sigma;
    const std::string csv = scenario_log(p, false);
    write_text(dir / "n.csv", csv);
    const fs::path out = dir / "n.json";
    const RunResult r = run_magarray({"calibrate", (dir / "n.csv").string(), "-o", out.string(),
                                      "--unit", "mG", "--field-norm", "491.682"});
    ASSERT_EQ(r.code, 0) << r.err;
    const CalibrationFile c = read_calibration(out.string());
    ASSERT_EQ(c.used, 3000u) << r.err;
    const double fitness = rms_residual(out.string(), raw_samples(csv, 1));
    ASSERT_TRUE(c.quality && c.quality->fitness);
    EXPECT_NEAR(*c.quality->fitness, fitness, 1e-9 * fitness);
    const std::string level = fitness <= 16 ? "pass" : fitness <= 32 ? "warn" : "fail";
    EXPECT_EQ(level, k.level) << "sigma " << k.sigma << " gives " << fitness << " mG";
    const std::string line = line_starting(r.err, "  fitness: ");
    EXPECT_EQ(line.substr(0, line.find(" (")), "  fitness: " + printed("%.3g", fitness) + " mG")
        << r.err;
    EXPECT_TRUE(contains(line, "): " + level + ", ")) << k.sigma << ": " << line;
  }

  // Without --unit: the data's own unit, the level relative to F (16 mG of a 500 mG field,
  // 3.2%), and the summary says that export will need a unit.
  const std::string csv = sphere_log(2000, 5);
  write_text(dir / "a.csv", csv);
  const fs::path out = dir / "a.json";
  const RunResult r = run_magarray({"calibrate", (dir / "a.csv").string(), "-o", out.string()});
  ASSERT_EQ(r.code, 0) << r.err;
  const CalibrationFile c = read_calibration(out.string());
  const double fitness = rms_residual(out.string(), raw_samples(csv, 1));
  ASSERT_TRUE(c.quality && c.quality->fitness);
  EXPECT_NEAR(*c.quality->fitness, fitness, 1e-9 * fitness);
  EXPECT_EQ(c.quality->fitness_unit, "");
  const double rel = fitness / c.cal.field_norm;
  ASSERT_LE(rel, 0.032);
  EXPECT_EQ(line_starting(r.err, "  fitness: "),
            "  fitness: " + printed("%.3g", fitness) +
                " data units (RMS of |m| - F; |m| relative std " +
                printed("%.3f", 100 * c.quality->magnitude_rel_std) + "%): pass, " +
                printed("%.3g", 100 * rel) + "% of F, within 3.2%")
      << r.err;
  EXPECT_EQ(line_starting(r.err, "  unit: "),
            "  unit: none given; export will need one (--unit at calibrate or --gauss-per-unit at "
            "export)")
      << r.err;
}

TEST_F(Cli, PartialCoverageWarnsWithTheMissingDirections) {
  // The shipped recording with only the samples of raw z > 0.1 G: one cap of the sphere.
  const std::string full = read_text(shipped_log());
  std::istringstream in(full);
  std::string line, part;
  std::getline(in, line);
  part = line + "\n";
  while (std::getline(in, line))
    if (std::stod(line.substr(line.rfind(',') + 1)) > 0.1) part += line + "\n";
  write_text(dir / "part.csv", part);
  const fs::path out = dir / "part.json";
  const RunResult r =
      run_magarray({"calibrate", (dir / "part.csv").string(), "-o", out.string(), "--unit", "G"});
  ASSERT_EQ(r.code, 0) << r.err;  // a warning, not a refusal
  const CalibrationFile c = read_calibration(out.string());
  ASSERT_TRUE(c.quality);
  ASSERT_LT(c.quality->direction_coverage, 0.4);
  const std::string warning = line_starting(r.err, "magarray calibrate: warning: ");
  EXPECT_EQ(warning.substr(0, warning.find(':', 30)),
            "magarray calibrate: warning: direction coverage " +
                printed("%.1f", 100 * c.quality->direction_coverage) +
                "% of 288 bins is below --min-coverage 40%")
      << r.err;
  // The field never came from below the cap: the board must be turned over, and turned
  // about the axes the cap lacks.
  EXPECT_TRUE(contains(warning, "never came from the sensor's")) << warning;
  EXPECT_TRUE(contains(warning, "-z")) << warning;
  EXPECT_TRUE(contains(warning, "turn the board upside down")) << warning;
  EXPECT_TRUE(contains(warning, "rotate about the x axis")) << warning;
  // -q drops the summary, not the warning; a lower --min-coverage drops the warning.
  const RunResult q = run_magarray(
      {"calibrate", (dir / "part.csv").string(), "-o", out.string(), "--unit", "G", "-q"});
  EXPECT_EQ(q.code, 0);
  EXPECT_EQ(q.err, warning + "\n");
  const RunResult low = run_magarray({"calibrate", (dir / "part.csv").string(), "-o", out.string(),
                                      "--unit", "G", "--min-coverage", "0.2"});
  EXPECT_EQ(low.code, 0);
  EXPECT_FALSE(contains(low.err, "warning")) << low.err;

  // The whole recording covers enough of the sphere: no warning at the default.
  const RunResult f = run_magarray({"calibrate", shipped_log(), "-o", out.string(), "--unit", "G"});
  ASSERT_EQ(f.code, 0) << f.err;
  EXPECT_GE(read_calibration(out.string()).quality->direction_coverage, 0.4);
  EXPECT_FALSE(contains(f.err, "warning")) << f.err;
  // The option's range is checked before anything is read.
  for (const char* bad : {"1.5", "-0.1", "nan"}) {
    const RunResult b = run_magarray(
        {"calibrate", shipped_log(), "-o", (dir / "x.json").string(), "--min-coverage", bad});
    EXPECT_EQ(b.code, 2) << bad;
    EXPECT_TRUE(contains(b.err, "--min-coverage")) << b.err;
    EXPECT_FALSE(fs::exists(dir / "x.json"));
  }
}

TEST_F(Cli, UnknownUnitIsRefusedListingTheKnownOnes) {
  const fs::path out = dir / "c.json";
  write_text(out, sentinel);
  const RunResult r =
      run_magarray({"calibrate", good().string(), "-o", out.string(), "--unit", "furlong"});
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_TRUE(
      contains(r.err, "--unit: 'furlong' is not a known magnetic unit; accepted: " + known_units()))
      << r.err;
  for (const char* u : {"G", "mG", "uT", "nT", "mT", "T"}) {
    EXPECT_TRUE(gauss_per_unit(u)) << u;
    EXPECT_TRUE(contains(", " + known_units() + ",", std::string(", ") + u + ",")) << u;
  }
  EXPECT_EQ(read_text(out), sentinel);
  EXPECT_TRUE(dir.temporaries().empty());
  const RunResult ok =
      run_magarray({"calibrate", good().string(), "-o", out.string(), "--unit", "uT"});
  EXPECT_EQ(ok.code, 0) << ok.err;
  EXPECT_EQ(read_calibration(out.string()).unit, "uT");
}

TEST_F(Cli, DipAngleIsTheInclinationPositiveBelowTheHorizontal) {
  // C = I: the calibration's gauge is the truth's, so the calibrated field keeps its angle to
  // the accelerometer (the specific force, up at rest) and the dip is the scenario's I.
  for (const double inclination : {47.5, -30.0}) {
    sim::ScenarioParams p = sim::full_sphere_params(2000, 9);
    p.C = Eigen::Matrix3d::Identity();
    p.inclination_deg = inclination;
    write_text(dir / "d.csv", scenario_log(p, true));
    const fs::path out = dir / "d.json";
    const RunResult r = run_magarray({"calibrate", (dir / "d.csv").string(), "-o", out.string(),
                                      "--unit", "mG", "--field-norm", "491.682"});
    ASSERT_EQ(r.code, 0) << r.err;
    const CalibrationFile c = read_calibration(out.string());
    ASSERT_TRUE(c.quality && c.quality->field_gravity_cos_mean);
    const double dip = std::asin(-*c.quality->field_gravity_cos_mean) * 180 / M_PI;
    EXPECT_NEAR(dip, inclination, 0.2);
    const std::string line = line_starting(r.err, "  dip angle ");
    EXPECT_EQ(line.substr(0, line.find(';')),
              "  dip angle " + printed("%.2f", dip) +
                  " deg (inclination, positive below the horizontal as WMM's I)")
        << r.err;
    EXPECT_FALSE(contains(r.err, "cos mean")) << r.err;
  }
}

TEST_F(Cli, QgcExportIsForTheVehicleGiven) {
  const fs::path cal = dir / "c.json";
  ASSERT_EQ(
      run_magarray({"calibrate", good().string(), "-o", cal.string(), "--unit", "mG", "-q"}).code,
      0);
  const RunResult r =
      run_magarray({"export", "-c", cal.string(), "--format", "qgc", "--system-id", "7"});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_TRUE(contains(r.out, "# Onboard parameters for Vehicle 7\n")) << r.out;
  EXPECT_TRUE(contains(r.out, "\n7\t1\tCAL_MAG0_XOFF\t")) << r.out;
  // Out of MAVLink's range, or for a format that names no vehicle: exit 2, nothing written.
  for (const auto& extra :
       std::vector<std::vector<std::string>>{{"--format", "qgc", "--system-id", "0"},
                                             {"--format", "qgc", "--system-id", "256"},
                                             {"--format", "px4", "--system-id", "7"}}) {
    std::vector<std::string> args{"export", "-c", cal.string(), "-o", (dir / "p").string()};
    args.insert(args.end(), extra.begin(), extra.end());
    const RunResult b = run_magarray(args);
    EXPECT_EQ(b.code, 2) << b.err;
    EXPECT_TRUE(contains(b.err, "--system-id")) << b.err;
    EXPECT_FALSE(fs::exists(dir / "p"));
  }
}

}  // namespace
}  // namespace magarray::tool::test
