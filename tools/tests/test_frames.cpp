// Command-line tests of the log's axes (--frame, --axes) through calibrate, apply and export:
// each log below is written in other axes from its definition ("FRD: x forward, y right,
// z down"), never from the program's own map, and the autopilots' formulas applied to the
// exported parameters reproduce `apply` in the axes they correct in.
#include "autopilot_formulas.hpp"
#include "cli_util.hpp"
#include "json_io.hpp"

#include <magarray/sim/random.hpp>
#include <magarray/sim/scenario.hpp>

#include <Eigen/Geometry>

#include <cmath>
#include <cstdlib>
#include <functional>

namespace magarray::tool::test {
namespace {

using Turn = std::function<Eigen::Vector3d(const Eigen::Vector3d&)>;

/// The board frame is x right, y forward, z up. Each named log's axes in board terms:
Eigen::Vector3d board_to_frd(const Eigen::Vector3d& v) {  // x forward, y right, z down
  return {v.y(), v.x(), -v.z()};
}
Eigen::Vector3d board_to_flu(const Eigen::Vector3d& v) {  // x forward, y left, z up
  return {v.y(), -v.x(), v.z()};
}
/// A log whose x is the board's −forward, y the board's −up, z the board's right: --axes
/// z,-x,-y names it (board x = its z, board y = −its x, board z = −its y).
Eigen::Vector3d board_to_odd(const Eigen::Vector3d& v) { return {-v.y(), -v.z(), v.x()}; }

/// A full-sphere single-sensor log with soft iron and bias, the magnetometer and the
/// accelerometer (specific force at rest, up) turned into other axes by `turn`.
std::string log_in_axes(const Turn& turn, double inclination_deg = 47.5) {
  sim::ScenarioParams p = sim::full_sphere_params(3000, 11);
  p.inclination_deg = inclination_deg;
  sim::Scenario<double, 1> sc(p);
  std::string s = "t,mx,my,mz,ax,ay,az\n";
  sim::Epoch<double, 1> e;
  while (sc.next(e)) {
    const Eigen::Vector3d m = turn(e.readings.col(0));
    const Eigen::Vector3d f = turn(sc.attitude(e.k).transpose() * Eigen::Vector3d::UnitZ());
    s += num(e.t) + "," + num(m(0)) + "," + num(m(1)) + "," + num(m(2)) + "," + num(f(0)) + "," +
         num(f(1)) + "," + num(f(2)) + "\n";
  }
  return s;
}

/// Rows of a CSV as numbers (header skipped).
std::vector<std::vector<double>> rows_of(const std::string& csv) {
  std::vector<std::vector<double>> rows;
  std::istringstream in(csv);
  std::string line;
  std::getline(in, line);
  while (std::getline(in, line)) {
    std::vector<double> v;
    std::istringstream cells(line);
    for (std::string cell; std::getline(cells, cell, ',');) v.push_back(std::stod(cell));
    rows.push_back(v);
  }
  return rows;
}

class Frames : public ::testing::Test {
 protected:
  TempDir dir;

  /// calibrate `log` (written to NAME.csv) with `extra`; the calibration file.
  CalibrationFile calibrate(const std::string& name, const std::string& log,
                            std::vector<std::string> extra, RunResult* result = nullptr) {
    write_text(dir / (name + ".csv"), log);
    std::vector<std::string> args{"calibrate", (dir / (name + ".csv")).string(),
                                  "-o",        (dir / (name + ".json")).string(),
                                  "--unit",    "mG",
                                  "-q"};
    args.insert(args.end(), extra.begin(), extra.end());
    const RunResult r = run_magarray(args);
    if (result) *result = r;
    EXPECT_EQ(r.code, 0) << r.err;
    return read_calibration((dir / (name + ".json")).string());
  }
  /// apply NAME.json to NAME.csv: the rows with cal_x, cal_y, cal_z last.
  std::vector<std::vector<double>> apply(const std::string& name,
                                         std::vector<std::string> extra = {}) {
    std::vector<std::string> args{"apply", (dir / (name + ".csv")).string(),
                                  "-c",    (dir / (name + ".json")).string(),
                                  "-o",    (dir / (name + ".applied.csv")).string()};
    args.insert(args.end(), extra.begin(), extra.end());
    const RunResult r = run_magarray(args);
    EXPECT_EQ(r.code, 0) << r.err;
    return rows_of(read_text(dir / (name + ".applied.csv")));
  }
  std::map<std::string, double> exported(const std::string& name, const std::string& format,
                                         std::vector<std::string> extra = {}) {
    std::vector<std::string> args{"export", "-c", (dir / (name + ".json")).string(), "--format",
                                  format};
    args.insert(args.end(), extra.begin(), extra.end());
    const RunResult r = run_magarray(args);
    EXPECT_EQ(r.code, 0) << r.err;
    last_export = r.out;
    return read_back(r.out);
  }
  std::string last_export;
};

/// The worst |autopilot − expected| / F over the rows: ArduPilot's correct_field on the raw
/// reading turned by `to_target` (mG), or PX4's Correct (gauss), against `expected(row)`.
double worst_ardupilot(const std::map<std::string, double>& params,
                       const std::vector<std::vector<double>>& rows, const Turn& to_target,
                       const std::function<Eigen::Vector3d(const std::vector<double>&)>& expected,
                       double F) {
  double worst = 0;
  for (const auto& r : rows) {
    const Eigen::Vector3d raw = to_target(Eigen::Vector3d(r[1], r[2], r[3]));
    const Eigen::Vector3f got = ardupilot_as_its_source(params, "", raw.cast<float>());
    worst = std::max(worst, (got.cast<double>() - expected(r)).norm() / F);
  }
  return worst;
}
double worst_px4(const std::map<std::string, double>& params,
                 const std::vector<std::vector<double>>& rows, const Turn& to_target,
                 const std::function<Eigen::Vector3d(const std::vector<double>&)>& expected,
                 double F) {
  Px4Magnetometer mag;
  mag.load(params, 0);
  double worst = 0;
  for (const auto& r : rows) {
    const Eigen::Vector3d raw = to_target(Eigen::Vector3d(r[1], r[2], r[3]));
    const Eigen::Vector3f got = mag.correct((1e-3 * raw).cast<float>());
    worst = std::max(worst, (1e3 * got.cast<double>() - expected(r)).norm() / F);
  }
  return worst;
}

Eigen::Vector3d cal_columns(const std::vector<double>& r) {
  return {r[r.size() - 3], r[r.size() - 2], r[r.size() - 1]};
}
Turn same = [](const Eigen::Vector3d& v) { return v; };

TEST_F(Frames, AFrdLogCalibratesInTheBoardFrameAndExportsForBothAutopilots) {
  const CalibrationFile board = calibrate("board", log_in_axes(same), {});
  RunResult run;
  const CalibrationFile frd = calibrate("frd", log_in_axes(board_to_frd), {"--frame", "frd"}, &run);
  // The calibration is in the board frame: the same as the board log's, to rounding.
  ASSERT_TRUE(frd.log_axes);
  EXPECT_EQ(frd.log_axes->name, "FRD");
  EXPECT_FALSE(board.log_axes);
  const double F = board.cal.field_norm;
  EXPECT_NEAR(frd.cal.field_norm, F, 1e-9 * F);
  EXPECT_LE((frd.cal.b - board.cal.b).norm(), 1e-9 * F);
  EXPECT_LE((frd.cal.Cinv - board.cal.Cinv).norm(), 1e-9);
  // So is the field/gravity figure (the dip): the accelerometer turned with the field.
  ASSERT_TRUE(frd.quality && frd.quality->field_gravity_cos_mean);
  EXPECT_NEAR(*frd.quality->field_gravity_cos_mean, *board.quality->field_gravity_cos_mean, 1e-9);

  // apply writes the calibrated field in the log's axes: FRD of the board log's.
  const auto board_rows = apply("board");
  const auto frd_rows = apply("frd");
  ASSERT_EQ(frd_rows.size(), board_rows.size());
  for (std::size_t k = 0; k < frd_rows.size(); ++k)
    ASSERT_LE((cal_columns(frd_rows[k]) - board_to_frd(cal_columns(board_rows[k]))).norm(),
              1e-9 * F)
        << k;

  // report turns the log with the calibration's axes: the same figures as the board log's.
  const auto figures = [&](const std::string& name) {
    const RunResult r = run_magarray({"report", (dir / (name + ".csv")).string(), "-c",
                                      (dir / (name + ".json")).string(), "-o",
                                      (dir / (name + "-report")).string()});
    EXPECT_EQ(r.code, 0) << r.err;
    const std::string md = read_text(dir / (name + "-report") / "index.md");
    return md.substr(md.find("| figure"), md.find("b = [") - md.find("| figure"));
  };
  EXPECT_EQ(figures("frd"), figures("board"));
  // ArduPilot (default: its body frame FRD) on the FRD readings; PX4 (default: the log's
  // axes, FRD here) on the same readings: both give apply's FRD field.
  const auto ap = exported("frd", "ardupilot");
  EXPECT_TRUE(contains(last_export, "# axes: FRD (y,x,-z)")) << last_export;
  const auto px = exported("frd", "px4");
  EXPECT_TRUE(contains(last_export, "# axes: FRD (y,x,-z)")) << last_export;
  const double w_ap = worst_ardupilot(ap, frd_rows, same, cal_columns, F);
  const double w_px = worst_px4(px, frd_rows, same, cal_columns, F);
  EXPECT_LE(w_ap, 1e-6);
  EXPECT_LE(w_px, 1e-6);
  std::printf("FRD log, worst |autopilot - apply| / F: ardupilot %.2e, px4 %.2e\n", w_ap, w_px);
}

TEST_F(Frames, ABoardLogExportsToArduPilotInFrdAndToAnyFrameAsked) {
  calibrate("rfu", log_in_axes(same), {"--frame", "RFU"});
  const auto rows = apply("rfu");  // the log's axes: the board frame
  const double F = read_calibration((dir / "rfu.json").string()).cal.field_norm;
  const auto in_frd = [](const std::vector<double>& r) { return board_to_frd(cal_columns(r)); };
  const auto in_flu = [](const std::vector<double>& r) { return board_to_flu(cal_columns(r)); };
  // ArduPilot corrects in FRD: its readings are the board's turned to FRD, and so is the field.
  const auto ap = exported("rfu", "ardupilot");
  EXPECT_LE(worst_ardupilot(ap, rows, board_to_frd, in_frd, F), 1e-6);
  // PX4 in the log's own axes by default, and in FLU when asked (its sensor's axes then).
  EXPECT_LE(worst_px4(exported("rfu", "px4"), rows, same, cal_columns, F), 1e-6);
  EXPECT_LE(worst_px4(exported("rfu", "px4", {"--frame", "FLU"}), rows, board_to_flu, in_flu, F),
            1e-6);
  EXPECT_TRUE(contains(last_export, "# axes: FLU (-y,x,z)")) << last_export;
  // --axes names the same as --frame: y,x,-z is FRD.
  EXPECT_EQ(exported("rfu", "ardupilot", {"--axes", "y,x,-z"}), ap);
}

TEST_F(Frames, AnyAxisMapTurnsTheLogIntoTheBoardFrame) {
  const CalibrationFile board = calibrate("board", log_in_axes(same), {});
  const CalibrationFile odd = calibrate("odd", log_in_axes(board_to_odd), {"--axes", "z,-x,-y"});
  const double F = board.cal.field_norm;
  ASSERT_TRUE(odd.log_axes);
  EXPECT_EQ(odd.log_axes->name, "");
  EXPECT_LE((odd.cal.b - board.cal.b).norm(), 1e-9 * F);
  EXPECT_LE((odd.cal.Cinv - board.cal.Cinv).norm(), 1e-9);
  // Exported in FRD, ArduPilot's correction of the FRD readings is the FRD field.
  const auto rows = apply("odd");  // in the odd log's own axes
  const auto board_rows = apply("board");
  for (std::size_t k = 0; k < rows.size(); ++k)
    ASSERT_LE((cal_columns(rows[k]) - board_to_odd(cal_columns(board_rows[k]))).norm(), 1e-9 * F);
  const Turn odd_to_frd = [](const Eigen::Vector3d& v) {
    return board_to_frd(Eigen::Vector3d(v.z(), -v.x(), -v.y()));  // odd -> board by definition
  };
  const auto frd_field = [&](const std::vector<double>& r) { return odd_to_frd(cal_columns(r)); };
  EXPECT_LE(worst_ardupilot(exported("odd", "ardupilot"), rows, odd_to_frd, frd_field, F), 1e-6);
}

TEST_F(Frames, CoverageNamesTheBoardsSides) {
  // An FRD log of a cap: the field only ever points down on the board (FRD z > 0), so the
  // board's +z side (up) is never seen. With --frame the warning says so; without, it names
  // the log's own axes, where the unseen side is -z.
  const CalibrationFile board = calibrate("board", log_in_axes(same), {});
  const double centre = -board.cal.b.z();  // the FRD z of the ellipsoid's centre
  std::istringstream in(log_in_axes(board_to_frd));
  std::string line, cap;
  std::getline(in, line);
  cap = line + "\n";
  while (std::getline(in, line)) {
    std::vector<double> v;
    std::istringstream cells(line);
    for (std::string c; std::getline(cells, c, ',');) v.push_back(std::stod(c));
    if (v[3] > centre + 0.2 * board.cal.field_norm) cap += line + "\n";
  }
  RunResult turned, plain;
  calibrate("cap", cap, {"--frame", "FRD", "--min-coverage", "0.9"}, &turned);
  calibrate("cap-plain", cap, {"--min-coverage", "0.9"}, &plain);
  const std::string w = first_line(turned.err.substr(turned.err.find("warning: direction")));
  const std::string p = first_line(plain.err.substr(plain.err.find("warning: direction")));
  const auto sides = [](const std::string& warning) {
    const std::size_t at = warning.find("never came from the sensor's ");
    return at == std::string::npos ? std::string()
                                   : warning.substr(at, warning.find(" side", at) - at);
  };
  EXPECT_TRUE(contains(sides(w), "+z") && !contains(sides(w), "-z")) << w;
  EXPECT_TRUE(contains(sides(p), "-z") && !contains(sides(p), "+z")) << p;
}

TEST_F(Frames, ApplyTakesTheCalibrationsAxesAndAnotherLogsOwn) {
  calibrate("frd", log_in_axes(board_to_frd), {"--frame", "FRD"});
  const auto frd_rows = apply("frd");
  // The same motion logged in FLU, applied with the FRD calibration: --frame FLU says so, and
  // the output is in FLU.
  write_text(dir / "flu.csv", log_in_axes(board_to_flu));
  fs::copy_file(dir / "frd.json", dir / "flu.json");
  const auto flu_rows = apply("flu", {"--frame", "FLU"});
  const double F = read_calibration((dir / "frd.json").string()).cal.field_norm;
  ASSERT_EQ(flu_rows.size(), frd_rows.size());
  for (std::size_t k = 0; k < flu_rows.size(); ++k) {
    const Eigen::Vector3d frd = cal_columns(frd_rows[k]);
    const Eigen::Vector3d flu(frd.x(), -frd.y(), -frd.z());  // FRD -> FLU by definition
    ASSERT_LE((cal_columns(flu_rows[k]) - flu).norm(), 1e-9 * F) << k;
  }
}

TEST_F(Frames, BadAxesAreRefusedWithNothingWritten) {
  write_text(dir / "log.csv", log_in_axes(same));
  const fs::path out = dir / "out.json";
  write_text(out, "previous\n");
  const auto refused = [&](std::vector<std::string> extra, const std::string& says) {
    std::vector<std::string> args{"calibrate", (dir / "log.csv").string(), "-o", out.string()};
    args.insert(args.end(), extra.begin(), extra.end());
    const RunResult r = run_magarray(args);
    EXPECT_EQ(r.code, 2) << r.err;
    EXPECT_TRUE(contains(r.err, says)) << r.err;
    EXPECT_EQ(read_text(out), "previous\n");
  };
  refused({"--frame", "XYZ"}, "'XYZ' is not a frame magarray knows");
  refused({"--axes", "x,x,z"}, "each of x, y and z once");
  refused({"--axes", "x,y"}, "three axes are needed");
  refused({"--axes", "x,y,z,x"}, "more than three axes");
  refused({"--axes", "x,y,w"}, "'x,y,w' is not an axis map");
  refused({"--axes", "x,y,z", "--frame", "FRD"}, "excludes");

  // A calibration without log_axes cannot be turned: export and apply say why.
  ASSERT_EQ(run_magarray(
                {"calibrate", (dir / "log.csv").string(), "-o", out.string(), "--unit", "mG", "-q"})
                .code,
            0);
  for (const auto& args : std::vector<std::vector<std::string>>{
           {"export", "-c", out.string(), "--format", "ardupilot", "--frame", "FRD"},
           {"apply", (dir / "log.csv").string(), "-c", out.string(), "-o", (dir / "a.csv").string(),
            "--axes", "y,x,-z"}}) {
    const RunResult r = run_magarray(args);
    EXPECT_EQ(r.code, 2) << r.err;
    EXPECT_TRUE(contains(r.err, "has no log_axes")) << r.err;
    EXPECT_FALSE(fs::exists(dir / "a.csv"));
  }

  // A damaged log_axes or log_frame in the file names the member.
  const std::string good = read_text(out);
  const auto with = [&](const std::string& members) {
    std::string t = good;
    t.insert(t.find('{') + 1, members);
    write_text(dir / "edited.json", t);
    return run_magarray({"export", "-c", (dir / "edited.json").string(), "--format", "px4"});
  };
  for (const auto& [members, says] : std::vector<std::pair<std::string, std::string>>{
           {"\"log_axes\": \"x,z\",", "/log_axes"},
           {"\"log_axes\": 7,", "/log_axes: expected a string"},
           {"\"log_axes\": \"y,x,-z\", \"log_frame\": \"FLU\",", "/log_frame: FLU is -y,x,z"},
           {"\"log_frame\": \"FRD\",", "/log_frame: given without /log_axes"}}) {
    const RunResult r = with(members);
    EXPECT_EQ(r.code, 2) << members << r.err;
    EXPECT_TRUE(contains(r.err, says)) << members << ": " << r.err;
  }
  EXPECT_EQ(with("\"log_axes\": \"y,x,-z\", \"log_frame\": \"frd\",").code, 0);
}

TEST_F(Frames, AGaugeThatIsNotSymmetricIsNotMadeSymmetricByTheTurn) {
  // C̄⁻¹ turned by a rotation U: the same R, a calibration in another gauge. Turned into FRD
  // for ArduPilot it is still not symmetric, so export refuses it as it refuses it unturned.
  CalibrationFile c = calibrate("frd", log_in_axes(board_to_frd), {"--frame", "FRD"});
  const Eigen::Matrix3d U = Eigen::AngleAxisd(0.4, Eigen::Vector3d(1, 2, 3).normalized()).matrix();
  c.cal.Cinv = U * c.cal.Cinv;
  write_text(dir / "gauge.json", pretty_json(to_json(c)));
  for (const char* format : {"ardupilot", "px4"}) {
    const RunResult r =
        run_magarray({"export", "-c", (dir / "gauge.json").string(), "--format", format});
    EXPECT_EQ(r.code, 2) << r.err;
    EXPECT_TRUE(contains(r.err, "/Cinv is not symmetric")) << r.err;
  }
}

TEST_F(Frames, AMirroringMapIsFittedWithAWarning) {
  RunResult r;
  const CalibrationFile c = calibrate("m", log_in_axes(same), {"--axes", "x,y,-z"}, &r);
  EXPECT_TRUE(contains(r.err, "warning: the axis map x,y,-z mirrors the axes")) << r.err;
  ASSERT_TRUE(c.log_axes);
  EXPECT_FALSE(c.log_axes->map.is_rotation());
  // A rotation gives no such warning.
  calibrate("r", log_in_axes(same), {"--axes", "y,-x,z"}, &r);
  EXPECT_FALSE(contains(r.err, "mirrors")) << r.err;
}

// ---- export of the alignment ------------------------------------------------

constexpr double pi = 3.14159265358979323846;

Eigen::Matrix3d turn_deg(double angle, const Eigen::Vector3d& axis) {
  return Eigen::AngleAxisd(angle * pi / 180, axis.normalized()).toRotationMatrix();
}
/// The matrix of a linear map, column by column.
Eigen::Matrix3d matrix_of(const Turn& f) {
  Eigen::Matrix3d m;
  for (int i = 0; i < 3; ++i) m.col(i) = f(Eigen::Vector3d::Unit(i));
  return m;
}
Eigen::Vector3d frd_to_board(const Eigen::Vector3d& v) { return {v.y(), v.x(), -v.z()}; }
/// A rotation given in FRD's axes, in the board frame's: v -> frd_to_board(Q board_to_frd(v)).
Eigen::Matrix3d board_rotation_of_frd(const Eigen::Matrix3d& Q) {
  return matrix_of([&](const Eigen::Vector3d& v) { return frd_to_board(Q * board_to_frd(v)); });
}

/// A calibration of the board frame (soft iron, hard iron of about F, F = 500 mG given) whose
/// log was in the odd axes (z,-x,-y), with an accelerometer block and the alignment R (board
/// frame).
CalibrationFile aligned_calibration(const Eigen::Matrix3d& R, bool ambiguous = false) {
  sim::NormalSampler rng(51);
  CalibrationFile c;
  c.method = "consistent";
  c.unit = "mG";
  c.field_norm_source = "given";
  Eigen::Matrix3d C = Eigen::Matrix3d::Identity();
  for (int i = 0; i < 9; ++i) C(i / 3, i % 3) += 0.12 * rng();
  c.cal = *Calibration<double>::from_ellipsoid((C * C.transpose()).inverse(),
                                               Eigen::Vector3d(300, -420, 250), 500);
  AxisMap odd;
  EXPECT_EQ(AxisMap::from_sources({3, -1, -2}, odd), Status::ok);
  c.log_axes = Axes{odd, ""};
  AccelerometerBlock a;
  a.cal = *Calibration<double>::from_ellipsoid(Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero(),
                                               1.0);
  a.noise_sigma = 0.002;
  a.samples = 1000;
  c.accelerometer = a;
  AlignmentBlock al;
  al.rotation = R;
  al.angle_deg = Eigen::AngleAxisd(R).angle() * 180 / pi;
  al.angle_std_deg = 0.02;
  al.dip_deg = 47.5;
  al.dip_std_deg = 0.01;
  al.pairs = 1000;
  al.ambiguous = ambiguous;
  c.alignment = al;
  return c;
}

/// Raw board readings on the calibration's ellipsoid (|apply| = F).
std::vector<Eigen::Vector3d> raw_on_ellipsoid(const Calibration<double>& cal, int n) {
  sim::NormalSampler rng(52);
  std::vector<Eigen::Vector3d> raws;
  for (int i = 0; i < n; ++i)
    raws.push_back(cal.b +
                   cal.Cinv.inverse() *
                       (cal.field_norm * Eigen::Vector3d(rng(), rng(), rng()).normalized()));
  return raws;
}

/// Worst |ArduPilot's path (COMPASS_ORIENT, then correct_field) on the FRD reading − the
/// aligned field in FRD| / F, for compass slot n.
double worst_aligned_ardupilot(const std::map<std::string, double>& params, const std::string& n,
                               const CalibrationFile& c) {
  double worst = 0;
  for (const Eigen::Vector3d& raw : raw_on_ellipsoid(c.cal, 400)) {
    const Eigen::Vector3d aligned = board_to_frd(c.alignment->rotation * c.cal.apply(raw));
    const Eigen::Vector3f got =
        ardupilot_external_as_its_source(params, n, board_to_frd(raw).cast<float>());
    worst = std::max(worst, (got.cast<double>() - aligned).norm() / c.cal.field_norm);
  }
  return worst;
}

TEST_F(Frames, ArduPilotHoldsTheAlignmentInACustomRotation) {
  struct Case {
    const char* what;
    Eigen::Matrix3d R;  // board frame
  };
  const Eigen::Matrix3d Ry90 = turn_deg(90, {0, 1, 0});
  const std::vector<Case> cases{
      {"3 deg", turn_deg(3, {1, 2, 3})},
      {"120 deg", turn_deg(120, {-1, 0.5, 2})},
      // In FRD: Rz(40) Ry(+-90) Rx(10), and a pitch a hair below 90 (gimbal lock).
      {"pitch 90 in FRD",
       board_rotation_of_frd(turn_deg(40, {0, 0, 1}) * Ry90 * turn_deg(10, {1, 0, 0}))},
      {"pitch -90 in FRD", board_rotation_of_frd(turn_deg(-100, {0, 0, 1}) * Ry90.transpose() *
                                                 turn_deg(25, {1, 0, 0}))},
      {"pitch 89.9999 in FRD",
       board_rotation_of_frd(turn_deg(-30, {0, 0, 1}) * turn_deg(89.9999, {0, 1, 0}) *
                             turn_deg(160, {1, 0, 0}))},
  };
  double worst = 0;
  for (const auto& [what, R] : cases) {
    const CalibrationFile c = aligned_calibration(R);
    write_text(dir / "al.json", pretty_json(to_json(c)));
    for (const int instance : {1, 2}) {
      const std::string n = instance == 1 ? "" : "2";
      const auto v = exported("al", "ardupilot", {"--instance", std::to_string(instance)});
      EXPECT_TRUE(contains(last_export, "# axes: FRD (y,x,-z)")) << last_export;
      EXPECT_EQ(v.at("COMPASS_ORIENT" + n), 100.0 + instance) << what;
      EXPECT_EQ(v.at("CUSTOM_ROT_ENABLE"), 1.0) << what;
      EXPECT_EQ(v.count("COMPASS_ORIENT" + std::string(instance == 1 ? "2" : "")), 0u);
      if (contains(what, "pitch")) {
        EXPECT_GT(std::abs(v.at("CUSTOM_ROT" + std::to_string(instance) + "_PITCH")), 89.99)
            << what;
      }
      const double w = worst_aligned_ardupilot(v, n, c);
      EXPECT_LE(w, 1e-6) << what << ", slot " << instance << "\n" << last_export;
      worst = std::max(worst, w);
    }
  }
  std::printf(
      "aligned ArduPilot export (FRD of a z,-x,-y log), worst |ArduPilot - k R Cinv (raw "
      "- b)| / F: %.2e\n",
      worst);
  // The magnetometer's correction alone would be off by the alignment: the test can fail.
  const CalibrationFile c = aligned_calibration(turn_deg(3, {1, 2, 3}));
  write_text(dir / "al.json", pretty_json(to_json(c)));
  const auto plain = exported("al", "ardupilot", {"--no-alignment"});
  EXPECT_GT(worst_aligned_ardupilot(plain, "", c), 0.04);
}

TEST_F(Frames, SlotThreeAndPx4LeaveTheAlignmentOutAndSaySo) {
  const CalibrationFile c = aligned_calibration(turn_deg(3, {1, 2, 3}));
  CalibrationFile without = c;
  without.alignment.reset();
  const auto text_of = [&](const CalibrationFile& file, const std::vector<std::string>& args,
                           RunResult* result = nullptr) {
    write_text(dir / "cal.json", pretty_json(to_json(file)));
    std::vector<std::string> a{"export", "-c", (dir / "cal.json").string()};
    a.insert(a.end(), args.begin(), args.end());
    const RunResult r = run_magarray(a);
    EXPECT_EQ(r.code, 0) << r.err;
    if (result) *result = r;
    return r.out;
  };
  const auto without_line = [](std::string text, const std::string& line) {
    const std::size_t at = text.find(line);
    EXPECT_NE(at, std::string::npos) << line << "\n" << text;
    if (at != std::string::npos) text.erase(at, line.size());
    return text;
  };
  const std::string px4_line =
      "# The alignment (a turn of 3.000 deg from the calibrated magnetometer into the "
      "accelerometer's calibrated frame) is left out: PX4 has no parameter for it (CAL_MAGn_ROT "
      "takes only the enumerated rotations, in steps of 45 deg; SENS_BOARD_{X,Y,Z}_OFF turns "
      "every sensor, the accelerometer too; CAL_MAGn_{X,Y,Z}ODIAG is symmetric and cannot carry a "
      "rotation); these parameters are the magnetometer's calibration alone\n";
  const std::string slot3_line =
      "# The alignment (a turn of 3.000 deg from the calibrated magnetometer into the "
      "accelerometer's calibrated frame) is left out: ArduPilot has two custom rotations "
      "(CUSTOM_ROT1, CUSTOM_ROT2), for compass slots 1 and 2 (--instance 1 or 2); slot 3 has "
      "none; these parameters are the magnetometer's calibration alone\n";
  for (const std::vector<std::string>& args : std::vector<std::vector<std::string>>{
           {"--format", "ardupilot"},
           {"--format", "ardupilot", "--instance", "2"},
           {"--format", "ardupilot", "--instance", "3"},
           {"--format", "px4"},
           {"--format", "qgc", "--instance", "2"},
           {"--format", "c-header"},
           {"--format", "ardupilot", "--frame", "NED"},
       }) {
    std::vector<std::string> no = args;
    no.push_back("--no-alignment");
    // --no-alignment is the calibration without its alignment block, to the byte.
    const std::string plain = text_of(without, args);
    EXPECT_EQ(text_of(c, no), plain) << args[1];
    EXPECT_EQ(text_of(without, no), plain) << args[1];
    const std::string aligned = text_of(c, args);
    if (args[1] == "px4" || args[1] == "qgc") {
      // PX4: the same numbers, and one comment line more.
      EXPECT_EQ(without_line(aligned, px4_line), plain);
      EXPECT_EQ(read_back(aligned), read_back(plain));
    } else if (args.size() == 4 && args[3] == "3") {
      EXPECT_EQ(without_line(aligned, slot3_line), plain);
      EXPECT_FALSE(contains(aligned, "CUSTOM_ROT_ENABLE")) << aligned;
      EXPECT_FALSE(contains(aligned, "COMPASS_ORIENT3,")) << aligned;
    } else {
      EXPECT_NE(aligned, plain) << args[1];
    }
  }
  // An ambiguous alignment warns where it is exported, not where it is left out.
  const CalibrationFile amb = aligned_calibration(turn_deg(3, {1, 2, 3}), true);
  const std::string warning = "warning: the alignment is ambiguous";
  for (const auto& [args, warns] : std::vector<std::pair<std::vector<std::string>, bool>>{
           {{"--format", "ardupilot"}, true},
           {{"--format", "c-header"}, true},
           {{"--format", "ardupilot", "--instance", "3"}, false},
           {{"--format", "px4"}, false},
           {{"--format", "ardupilot", "--no-alignment"}, false}}) {
    RunResult r;
    text_of(amb, args, &r);
    EXPECT_EQ(contains(r.err, warning), warns) << args[1] << " " << args.back() << ": " << r.err;
  }
}

TEST_F(Frames, TheCHeaderCarriesTheAlignmentInTheLogsAxes) {
  if (std::system("command -v cc >/dev/null 2>&1") != 0) SKIP_UNLESS_CI("no C compiler");
  const CalibrationFile c = aligned_calibration(turn_deg(120, {-1, 0.5, 2}));
  write_text(dir / "al.json", pretty_json(to_json(c)));
  const RunResult h = run_magarray({"export", "-c", (dir / "al.json").string(), "--format",
                                    "c-header", "--name", "mag", "-o", (dir / "mag.h").string()});
  ASSERT_EQ(h.code, 0) << h.err;
  write_text(dir / "main.c",
             "#include <stdio.h>\n#include \"mag.h\"\n"
             "int main(void) { float raw[3], m[3], a[3];\n"
             "  while (scanf(\"%f %f %f\", &raw[0], &raw[1], &raw[2]) == 3) {\n"
             "    mag_apply(raw, m); mag_apply_aligned(raw, a);\n"
             "    printf(\"%.9g %.9g %.9g %.9g %.9g %.9g\\n\", m[0], m[1], m[2], a[0], a[1], "
             "a[2]); }\n"
             "  return 0; }\n");
  const std::string cc =
      "cc -std=c99 -Wall -Wextra -Werror -o " + shell_quote((dir / "alignc").string()) + " " +
      shell_quote((dir / "main.c").string()) + " -I" + shell_quote(dir.path().string());
  ASSERT_EQ(std::system(cc.c_str()), 0);
  // The header is in the log's own axes (z,-x,-y): its readings, its calibrated field.
  const std::vector<Eigen::Vector3d> raws = raw_on_ellipsoid(c.cal, 300);
  std::string input;
  for (const Eigen::Vector3d& raw : raws) {
    const Eigen::Vector3d r = board_to_odd(raw);
    input += num(r(0)) + " " + num(r(1)) + " " + num(r(2)) + "\n";
  }
  write_text(dir / "in.txt", input);
  ASSERT_EQ(std::system((shell_quote((dir / "alignc").string()) + " < " +
                         shell_quote((dir / "in.txt").string()) + " > " +
                         shell_quote((dir / "out.txt").string()))
                            .c_str()),
            0);
  std::istringstream out(read_text(dir / "out.txt"));
  double worst_apply = 0, worst_aligned = 0;
  const double F = c.cal.field_norm;
  for (const Eigen::Vector3d& raw : raws) {
    Eigen::Vector3d m, a;
    out >> m(0) >> m(1) >> m(2) >> a(0) >> a(1) >> a(2);
    worst_apply = std::max(worst_apply, (m - board_to_odd(c.cal.apply(raw))).norm() / F);
    worst_aligned = std::max(
        worst_aligned, (a - board_to_odd(c.alignment->rotation * c.cal.apply(raw))).norm() / F);
  }
  ASSERT_TRUE(out.good());
  EXPECT_LE(worst_apply, 1e-6);
  EXPECT_LE(worst_aligned, 1e-6);
  std::printf("c-header, worst / F: apply %.2e, apply_aligned %.2e\n", worst_apply, worst_aligned);
}

}  // namespace
}  // namespace magarray::tool::test
