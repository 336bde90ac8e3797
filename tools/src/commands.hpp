// The commands of `magarray` and their options.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace magarray::tool {

/// The log a command reads and how to read it: the same options for calibrate, apply and report.
struct LogInput {
  std::string log;
  std::optional<std::string> columns, mounting;
  /// The log's axes: a named convention (--frame) or an axis map (--axes), at most one.
  std::optional<std::string> frame, axes;
  bool strict = false;
};

/// Rest detection (docs/cli.md, "Accelerometer and alignment"): the library's defaults unless
/// given. calibrate and heading take the same options.
struct RestOptions {
  std::optional<double> norm_spread, direction_rms;
  std::optional<double> max_rate;        ///< with gx,gy,gz: RMS |ω| at rest at most this, rad/s
  std::optional<std::string> gyro_unit;  ///< of the gx,gy,gz cells: rad/s (default) or deg/s
};

/// calibrate's --min-coverage default (docs/cli.md, "Coverage"), also report's threshold.
inline constexpr double default_min_coverage = 0.4;

struct CalibrateOptions {
  LogInput input;
  std::string output;
  std::string method = "consistent";
  std::optional<double> field_norm, noise_sigma;
  /// "isotropic" or "per-axis" (docs/design.md §4.5): consistent and single-sensor ml only.
  std::string noise_model = "isotropic";
  std::optional<double> sensor_range;  ///< full scale, data units (refuses saturated readings)
  std::optional<std::uint64_t> max_samples;  ///< ml: thin to at most this many epochs
  std::string unit;
  /// --location LAT,LON[,ALT_M] and --date YYYY-MM-DD: F (and the dip and declination) from
  /// the World Magnetic Model (docs/cli.md, "The Earth field model").
  std::optional<std::string> location, date;
  /// Direction coverage below which the summary warns (docs/cli.md, "Coverage"); 0..1.
  double min_coverage = default_min_coverage;
  /// Rest detection for the accelerometer and the alignment.
  RestOptions rest;
  /// "streaming" or "ml" (the joint ML, refining the streaming estimate); default ml when
  /// the build has Ceres, else streaming.
  std::optional<std::string> alignment_method;
  bool quiet = false;
};

struct HeadingOptions {
  LogInput input;
  std::string calibration, output;
  /// Declination, degrees east of true north: true heading. Default: the calibration's
  /// location block, else magnetic heading.
  std::optional<double> declination_deg;
  bool magnetic = false;  ///< magnetic heading even when the calibration has a location
  RestOptions rest;
};

struct ApplyOptions {
  LogInput input;
  std::string calibration, output;
};

/// `simulate` (docs/cli.md, "simulate"). Unset options take the scenario's defaults; an
/// option the scenario does not have is refused.
struct SimulateOptions {
  /// paper, full-sphere (sim/scenario.hpp), dwells, dwells-tilt (sim/dwells.hpp)
  std::string scenario = "paper";
  int sensors = 32;
  std::uint64_t seed = 1;
  std::optional<std::uint64_t> samples;  ///< paper, full-sphere: epochs M (default 3000)
  /// Per sensor and axis, mG (default: 1 for paper and full-sphere, 0.4% of F for dwells).
  std::optional<double> noise_sigma;
  double bias_std = 490.0, field_norm = 491.682;
  std::vector<double> noise_sigma_axes;      ///< empty, or (σx, σy, σz): replaces noise_sigma
  std::optional<double> tilt_amplitude_deg;  ///< paper: degrees (default 20)
  std::optional<double> soft_iron_std;       ///< paper, full-sphere (default 0)
  std::optional<double> mounting_std_deg;    ///< arrays' mountings, degrees (default 0.1)
  double rate_hz = 50.0;
  bool accelerometer = false;  ///< paper, full-sphere: add ax,ay,az (dwells always have them)
  std::optional<int> dwells;   ///< dwells: attitudes held (default 70)
  std::optional<double> misalignment_deg;  ///< dwells: magnetometer to IMU (default 2)
  std::string output;
  std::optional<std::string> truth;
};

struct ReportOptions {
  LogInput input;
  std::string calibration, output_dir;
  std::string format = "png";
  std::size_t max_points = 4000;
};

struct ExportOptions {
  std::string calibration, format;
  std::optional<std::string> output;
  std::optional<double> gauss_per_unit;
  int instance = -1;             ///< -1: the format's first instance
  std::optional<int> system_id;  ///< qgc: the vehicle's MAV_SYS_ID (default 1)
  /// The axes to export in (--frame, --axes): by default FRD for ArduPilot, the log's own
  /// axes otherwise (docs/cli.md, "Frames and axes").
  std::optional<std::string> frame, axes;
  std::string name = "magarray";
  /// Export the magnetometer's calibration alone, without the file's alignment block.
  bool no_alignment = false;
};

struct LiveOptions {
  std::string source = "-";  ///< "-" (standard input), a file, a FIFO or a serial device
  std::string output;
  std::string format = "auto";  ///< auto, csv or motioncal
  std::optional<std::string> columns, mounting;
  std::optional<std::string> frame, axes;  ///< the stream's axes, as LogInput's
  std::optional<double> field_norm;
  std::optional<double> max_fitness;  ///< in the fitness's unit; default: the pass level
  std::string unit;
  double min_coverage = default_min_coverage;
  std::uint32_t baud = 115200;
};

void run_calibrate(const CalibrateOptions& o);
void run_apply(const ApplyOptions& o);
void run_heading(const HeadingOptions& o);
void run_simulate(const SimulateOptions& o);
void run_report(const ReportOptions& o);
void run_export(const ExportOptions& o);
void run_live(const LiveOptions& o);

/// Shortest text that reads back as the same double.
std::string number_text(double v);

}  // namespace magarray::tool
