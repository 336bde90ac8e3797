// The command line of `magarray` (see cli.hpp).
#include "cli.hpp"

#include "csv.hpp"
#include "errors.hpp"
#include "layout.hpp"

#include <magarray/config.hpp>

#include <CLI/CLI.hpp>

#include <charconv>
#include <cmath>
#include <cstdint>
#include <limits>
#include <sstream>

namespace magarray::tool {

namespace {

std::string range_text(double lo, bool lo_open, double hi, bool hi_open) {
  const bool no_hi = hi == std::numeric_limits<double>::infinity();
  if (no_hi) return std::string(lo_open ? "> " : ">= ") + number_text(lo);
  return std::string(lo_open ? "(" : "[") + number_text(lo) + ", " + number_text(hi) +
         (hi_open ? ")" : "]");
}

/// A real number in a range (an open end excludes the bound; hi = ∞: no upper bound).
CLI::Validator real(double lo, bool lo_open, double hi = std::numeric_limits<double>::infinity(),
                    bool hi_open = true) {
  const std::string range = range_text(lo, lo_open, hi, hi_open);
  return CLI::Validator(
      [=](std::string& text) -> std::string {
        double v = 0;
        NumberError why = NumberError::none;
        if (!parse_double(text, v, &why))
          return quote(text) + (text.empty()                       ? " is empty: a number is needed"
                                : why == NumberError::out_of_range ? " is out of range"
                                                                   : " is not a number");
        if (!std::isfinite(v)) return quote(text) + " is not a finite number";
        const bool ok = (lo_open ? v > lo : v >= lo) && (hi_open ? v < hi : v <= hi);
        if (!ok) return quote(text) + " is outside " + range;
        return std::string();
      },
      "NUMBER " + range);
}

/// A whole number in [lo, hi], written in decimal digits (an optional '-' when lo < 0).
CLI::Validator integer(long long lo, unsigned long long hi) {
  const std::string range = "[" + std::to_string(lo) + ", " + std::to_string(hi) + "]";
  return CLI::Validator(
      [=](std::string& text) -> std::string {
        if (text.empty()) return "'' is empty: a whole number is needed";
        const char* first = text.data();
        const char* last = text.data() + text.size();
        if (*first == '-') {
          long long v = 0;
          const auto r = std::from_chars(first, last, v);
          if (r.ptr != last || r.ec != std::errc()) return quote(text) + " is not a whole number";
          if (v < lo) return quote(text) + " is outside " + range;
          return std::string();
        }
        if (*first == '+') ++first;
        unsigned long long v = 0;
        const auto r = std::from_chars(first, last, v);
        if (first == last || r.ptr != last) return quote(text) + " is not a whole number";
        if (r.ec != std::errc() || v > hi || (lo > 0 && v < static_cast<unsigned long long>(lo)))
          return quote(text) + " is outside " + range;
        return std::string();
      },
      "INTEGER " + range);
}

/// A file name: not empty ("-" names standard input or output where the option says so).
const CLI::Validator path_name(
    [](std::string& text) -> std::string {
      return text.empty() ? "'' is empty: a file name is needed" : std::string();
    },
    "PATH");

/// --frame NAME and --axes MAP (one or the other) for the axes described by `what`.
void add_axes_options(CLI::App* command, std::optional<std::string>& frame,
                      std::optional<std::string>& axes, const std::string& what) {
  auto* f = command->add_option("--frame", frame,
                                what +
                                    ", by name: RFU (magarray's board frame), ENU, FRD (x "
                                    "forward, y right, z down), NED, FLU (default: none)");
  auto* a = command->add_option("--axes", axes,
                                what +
                                    ", as the log's axis giving the board's x, y, z: "
                                    "y,x,-z is FRD (default: none)");
  f->excludes(a);
}

/// The log positional argument and the options that say how to read it (LogInput),
/// registered alike on calibrate, apply and report.
void add_log_input(CLI::App* command, LogInput& in) {
  command
      ->add_option("log", in.log,
                   "CSV log (comma, tab, semicolon or space separated), or - for standard input "
                   "(header mx,my,mz or m<i>_x,m<i>_y,m<i>_z; optional t, ax,ay,az; no header "
                   "with a positional --columns)")
      ->required()
      ->check(path_name);
  command->add_option("--columns", in.columns,
                      "explicit columns, role=name,... (roles mx my mz t ax ay az m<i>_x ...), "
                      "or 1-based positions for a file with no header: 2,3,4 (mx,my,mz) or "
                      "mx=2,my=3,mz=4,t=1");
  command
      ->add_option("--mounting", in.mounting,
                   "JSON with each array sensor's nominal mounting rotation")
      ->check(path_name);
  add_axes_options(command, in.frame, in.axes,
                   "the log's axes, turned into the board frame (x right, y forward, z up) as "
                   "they are read");
  command->add_flag("--strict", in.strict,
                    "NaN/Inf/empty magnetometer cells are errors instead of skipped");
}

/// A log and the calibration to use on it (apply, report).
void add_calibrated_log(CLI::App* command, LogInput& in, std::string& calibration) {
  add_log_input(command, in);
  command->add_option("-c,--calibration", calibration, "calibration JSON")
      ->required()
      ->check(path_name);
}

/// The rest detector's thresholds (docs/cli.md, "Accelerometer and alignment").
void add_rest_options(CLI::App* command, RestOptions& rest) {
  command
      ->add_option("--rest-norm-spread", rest.norm_spread,
                   "at rest: the std of |a| over a 25-sample window, relative to its mean, at "
                   "most this (default 0.01)")
      ->check(real(0, false, 1, false));
  command
      ->add_option("--rest-direction-rms", rest.direction_rms,
                   "at rest: the RMS angle of the window's accelerometer directions from their "
                   "mean at most this, radians (default 0.01; 2 switches the check off, for "
                   "hand-held logs without pauses)")
      ->check(real(0, false, 2, false));
  command
      ->add_option("--rest-max-rate", rest.max_rate,
                   "with gyroscope columns (gx,gy,gz): at rest, the RMS of |rate| over the "
                   "window at most this, rad/s (default 0.05, about 3 deg/s)")
      ->check(real(0, false, 1e6, false));
  command
      ->add_option("--gyro-unit", rest.gyro_unit,
                   "unit of gx,gy,gz: rad/s (default) or deg/s (--rest-max-rate stays in rad/s)")
      ->check(CLI::IsMember({"rad/s", "deg/s"}));
}

/// `live`: its options, registered in one place.
CLI::App* add_live(CLI::App& app, LiveOptions& lo) {
  auto* live = app.add_subcommand(
      "live",
      "Calibrate from a stream (standard input or a serial device: CSV or MotionCal's Raw: "
      "lines) with a live view of the coverage, and write the calibration once it is good");
  live->add_option("source", lo.source,
                   "- for standard input, a serial device (set raw at --baud), a file or a FIFO")
      ->check(path_name);
  live->add_option("-o,--output", lo.output,
                   "calibration JSON to write (atomically, at most once a second while the "
                   "criteria are met)")
      ->required()
      ->check(path_name);
  live->add_option("--format", lo.format,
                   "auto (from the first line), csv (a header as calibrate reads) or motioncal "
                   "(Raw:ax,ay,az,gx,gy,gz,mx,my,mz counts: uT = mx / 10)");
  live->add_option("--columns", lo.columns, "CSV: explicit columns, as calibrate's --columns");
  live->add_option("--mounting", lo.mounting, "CSV array: JSON of each sensor's mounting rotation")
      ->check(path_name);
  add_axes_options(live, lo.frame, lo.axes,
                   "the stream's axes, turned into the board frame (x right, y forward, z up) as "
                   "they are read");
  live->add_option("--unit", lo.unit, "unit of the data, as calibrate's (motioncal: uT)");
  live->add_option("--field-norm", lo.field_norm,
                   "field norm F in the data's units (default: keep the raw scale, det(Cinv) = 1)")
      ->check(real(0, true));
  live->add_option("--min-coverage", lo.min_coverage,
                   "criterion: the calibrated field visits at least this share of the directions "
                   "(0..1)")
      ->check(real(0, false, 1, false));
  live->add_option("--max-fitness", lo.max_fitness,
                   "criterion: fitness at most this, in its unit (mG with a known unit, else data "
                   "units; default: the fitness level pass)")
      ->check(real(0, false));
  live->add_option("--baud", lo.baud, "serial speed of a terminal device")
      ->check(integer(50, 4000000));
  return live;
}

}  // namespace

int parse_command_line(int argc, const char* const* argv, CommandLine& cl, std::string& message,
                       bool& to_stdout) {
  CLI::App app{"magarray " MAGARRAY_VERSION_STRING
               ": calibrate MEMS magnetometers and magnetometer arrays"};
  app.set_version_flag("--version", MAGARRAY_VERSION_STRING);
  app.require_subcommand(1);
  // --help shows every option's default value (the subcommands inherit this).
  app.option_defaults()->always_capture_default();

  CalibrateOptions& co = cl.calibrate;
  auto* cal =
      app.add_subcommand("calibrate", "Fit a calibration to a CSV log and write it as JSON");
  add_log_input(cal, co.input);
  cal->add_option("-o,--output", co.output, "calibration JSON to write (- for stdout)")
      ->required()
      ->check(path_name);
  cal->add_option("--method", co.method,
                  "estimator: consistent (default), akf, ml, or ls (plain least squares)");
  cal->add_option("--field-norm", co.field_norm,
                  "field norm F in the data's units (default: keep the raw scale, det(Cinv) = 1)")
      ->check(real(0, true));
  cal->add_option("--noise-sigma", co.noise_sigma,
                  "per-axis noise sigma of each sensor, data units (default: estimated)")
      ->check(real(0, false));
  cal->add_option("--noise-model", co.noise_model,
                  "isotropic (one sigma for every axis) or per-axis (each axis its own, "
                  "estimated; consistent needs the samples in time order): consistent and "
                  "single-sensor ml only")
      ->check(CLI::IsMember({"isotropic", "per-axis"}))
      ->capture_default_str();
  cal->add_option("--sensor-range", co.sensor_range,
                  "full scale of the sensor, data units: a reading with any |component| at or "
                  "beyond it is refused as saturated (default: no limit)")
      ->check(real(0, true));
  cal->add_option("--max-samples", co.max_samples,
                  "ml and the joint ML of the alignment: fit at most this many samples "
                  "(epochs), evenly thinned (default: what keeps the solve under 1 GB)")
      ->check(integer(20, std::numeric_limits<std::uint32_t>::max()));
  cal->add_option("--unit", co.unit,
                  "unit of the data, carried into the output: G, mG, uT, nT, mT, T or their "
                  "names (default: none; export then needs --gauss-per-unit)");
  cal->add_option("--location", co.location,
                  "LAT,LON[,ALT_M]: where the log was recorded (WGS84 degrees, metres above the "
                  "ellipsoid; default 0): F is then the World Magnetic Model's (WMM2025), in the "
                  "--unit given; the file records the dip and declination there");
  cal->add_option("--date", co.date,
                  "YYYY-MM-DD, with --location: the date of the log (default: today, UTC)");
  cal->add_option("--min-coverage", co.min_coverage,
                  "warn when the calibrated field visits less than this share of the directions "
                  "(0..1, default 0.4)")
      ->check(real(0, false, 1, false));
  add_rest_options(cal, co.rest);
  cal->add_option("--alignment-method", co.alignment_method,
                  "with accelerometer columns: streaming (the alignment given the "
                  "calibrations) or ml (refined jointly with both ellipsoids; needs a build "
                  "with Ceres). Default: ml when built with Ceres, else streaming")
      ->check(CLI::IsMember({"streaming", "ml"}));
  cal->add_flag("-q,--quiet", co.quiet, "no summary on stderr");

  ApplyOptions& ao = cl.apply;
  auto* apply = app.add_subcommand("apply", "Append calibrated columns cal_x,cal_y,cal_z to a log");
  add_calibrated_log(apply, ao.input, ao.calibration);
  apply->add_option("-o,--output", ao.output, "CSV to write (- for stdout)")
      ->required()
      ->check(path_name);

  HeadingOptions& ho = cl.heading;
  auto* head = app.add_subcommand(
      "heading",
      "Write the tilt-compensated heading of each row, with its 1 sigma, from a calibration "
      "with accelerometer and alignment blocks");
  add_calibrated_log(head, ho.input, ho.calibration);
  head->add_option("-o,--output", ho.output,
                   "CSV to write (- for stdout): heading_deg,heading_std_deg, one row per log row")
      ->required()
      ->check(path_name);
  head->add_option("--declination", ho.declination_deg,
                   "declination, degrees east of true north, for true heading (default: the "
                   "calibration's location, else magnetic heading)")
      ->check(real(-180, false, 180, false));
  head->add_flag("--magnetic", ho.magnetic,
                 "magnetic heading even when the calibration has a location");
  head->get_option("--magnetic")->excludes("--declination");
  add_rest_options(head, ho.rest);

  SimulateOptions& so = cl.simulate;
  auto* simc = app.add_subcommand(
      "simulate",
      "Write the paper's scenario (or full-sphere motion, or dwells at rest with an "
      "accelerometer and a gyroscope) as a CSV log");
  simc->add_option("--scenario", so.scenario,
                   "paper (eq. 31, +-20 deg tilt), full-sphere, dwells (still at random "
                   "attitudes, moved between; with ax,ay,az, gx,gy,gz and the truth's attitude "
                   "and heading) or dwells-tilt (the same within +-20 deg of level)");
  simc->add_option("--sensors", so.sensors, "number of sensors N (1..64)")
      ->check(integer(1, static_cast<unsigned long long>(max_sensors)));
  simc->add_option("--samples", so.samples, "paper, full-sphere: number of epochs M")
      ->check(integer(1, 1000000000000ULL))
      ->default_str("3000");
  simc->add_option("--seed", so.seed, "random seed")
      ->check(integer(0, std::numeric_limits<std::uint64_t>::max()));
  simc->add_option("--noise-sigma", so.noise_sigma,
                   "per-axis noise sigma of each sensor, mG (default 1; dwells: 0.4% of F)")
      ->check(real(0, false));
  simc->add_option("--noise-sigma-axes", so.noise_sigma_axes,
                   "noise sigma of each axis, mG, as X,Y,Z (replaces --noise-sigma)")
      ->delimiter(',')
      ->expected(3)
      ->check(real(0, false));
  simc->add_option("--bias-std", so.bias_std, "per-axis std of each sensor's bias, mG")
      ->check(real(0, false));
  simc->add_option("--field-norm", so.field_norm, "field norm F, mG")->check(real(0, true));
  simc->add_option("--tilt-amplitude", so.tilt_amplitude_deg,
                   "tilt amplitude of the paper's motion, degrees (0..90)")
      ->check(real(0, false, 90, false))
      ->default_str("20");
  simc->add_option("--mounting-std", so.mounting_std_deg,
                   "std of each mounting Euler angle, degrees (0..90; dwells: arrays only)")
      ->check(real(0, false, 90, false))
      ->default_str("0.1");
  simc->add_option("--soft-iron-std", so.soft_iron_std,
                   "paper, full-sphere: per-entry std of each C_i around eq. (30) (0..1)")
      ->check(real(0, false, 1, false))
      ->default_str("0");
  simc->add_option("--rate", so.rate_hz, "sampling rate, Hz")->check(real(0, true, 1e9, false));
  simc->add_flag("--accelerometer", so.accelerometer,
                 "paper, full-sphere: add ax,ay,az (specific force at rest, g)");
  simc->add_option("--dwells", so.dwells,
                   "dwells: attitudes held, 40 samples each, 30 samples of motion between (70)")
      ->check(integer(1, 100000000ULL));
  simc->add_option("--misalignment", so.misalignment_deg,
                   "dwells: the magnetometer's rotation from the accelerometer, degrees (2)")
      ->check(real(0, false, 180, false));
  simc->add_option("-o,--output", so.output, "CSV to write (- for stdout)")
      ->required()
      ->check(path_name);
  simc->add_option("--truth", so.truth, "truth JSON to write (calibration layout)")
      ->check(path_name);

  ReportOptions& ro = cl.report;
  auto* rep = app.add_subcommand(
      "report",
      "Plot raw vs calibrated samples, magnitude and coverage (gnuplot); without -c, the "
      "coverage of the log alone, to check the motion before calibrating");
  add_log_input(rep, ro.input);
  rep->add_option("-c,--calibration", ro.calibration,
                  "calibration JSON (optional: without it, the coverage only)")
      ->check(path_name);
  rep->add_option("-o,--output", ro.output_dir, "directory to write (created)")
      ->required()
      ->check(path_name);
  rep->add_option("--format", ro.format, "png (default) or svg");
  rep->add_option("--max-points", ro.max_points, "points per scatter plot (1..10^7)")
      ->check(integer(1, 10000000));

  ExportOptions& eo = cl.export_;
  auto* exp = app.add_subcommand(
      "export",
      "Print a calibration as ArduPilot or PX4 parameters (nsh lines or a QGroundControl "
      ".params file) or a C header");
  exp->add_option("-c,--calibration", eo.calibration, "calibration JSON")
      ->required()
      ->check(path_name);
  exp->add_option("--format", eo.format,
                  "ardupilot (.param), px4 (nsh 'param set' lines), qgc (PX4 parameters as a "
                  "QGroundControl .params file) or c-header")
      ->required();
  exp->add_option("-o,--output", eo.output, "file to write (default, or -: stdout)")
      ->check(path_name);
  exp->add_option("--gauss-per-unit", eo.gauss_per_unit,
                  "gauss per data unit when the unit label is not known")
      ->check(real(0, true));
  exp->add_option("--instance", eo.instance,
                  "compass index: ArduPilot 1..3, the COMPASS_DEV_ID slot (default 1); PX4 and "
                  "qgc 0..3, CAL_MAGn (default 0)")
      ->check(integer(0, 3))
      ->default_str("");  // -1 is "the format's first", which the text gives
  exp->add_option("--system-id", eo.system_id,
                  "qgc only: the MAV_SYS_ID of the vehicle the file is for, 1..255 "
                  "(QGroundControl refuses a file of another vehicle; default 1)")
      ->check(integer(1, 255));
  add_axes_options(exp, eo.frame, eo.axes,
                   "the axes to export in, turned from the calibration's board frame "
                   "(default: FRD for ardupilot, the log's own axes otherwise)");
  exp->add_option("--name", eo.name, "C identifier prefix for c-header (default magarray)");
  exp->add_flag("--no-alignment", eo.no_alignment,
                "leave the calibration's alignment block out: the magnetometer's calibration "
                "alone (for an internal ArduPilot compass, which COMPASS_ORIENT does not turn)");

  auto* live = add_live(app, cl.live);

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    std::ostringstream out, err;
    const int code = app.exit(e, out, err);
    if (e.get_exit_code() == 0) {
      message = out.str();
      to_stdout = true;
      return code;
    }
    message = std::string("magarray: error: ") + e.what() + "\nRun 'magarray --help' for usage.\n";
    to_stdout = false;
    return exit_bad_input;
  }
  cl.command = *cal     ? Command::calibrate
               : *apply ? Command::apply
               : *head  ? Command::heading
               : *simc  ? Command::simulate
               : *rep   ? Command::report
               : *exp   ? Command::export_
                        : Command::none;
  if (*live) cl.command = Command::live;
  return -1;
}

}  // namespace magarray::tool
