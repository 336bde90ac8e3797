// The calibration JSON format (version 1) and JSON file helpers with line:column errors.
#pragma once

#include "axes_text.hpp"

#include <magarray/ellipsoid.hpp>

#include <nlohmann/json.hpp>

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace magarray {
// Declared only: a header of the program's tools must not bring magarray::CalibrateOptions
// into TUs that also see magarray::tool::CalibrateOptions through using-directives.
template <class S>
struct CalibrateSummary;
}  // namespace magarray

namespace magarray::tool {

using Json = nlohmann::ordered_json;

inline constexpr int calibration_format_version = 1;
inline constexpr const char* calibration_format_name = "magarray-calibration";

/// Quality figures of a calibration on the samples it was fitted to.
struct Quality {
  double magnitude_rel_std = 0;  ///< std(|m|) / mean(|m|) of the calibrated samples
  /// RMS of |m| − F over the calibrated samples, in `fitness_unit`: "mG" when the data unit is
  /// known, "" (the data's own unit) otherwise. Absent in files written before it existed.
  std::optional<double> fitness;
  std::string fitness_unit;
  double direction_coverage = 0;  ///< share of equal-area direction bins visited
  int direction_bins = 0;         ///< number of bins (12 z-bands x 24 sectors)
  double fit_condition = 0;       ///< condition number of the normal matrix of eq. (16)
  /// Cosine of the angle between the calibrated field and the accelerometer vector
  /// (constant for a fixed place; its std measures the calibration). Only with ax,ay,az.
  std::optional<double> field_gravity_cos_mean, field_gravity_cos_std;
  std::uint64_t field_gravity_samples = 0;
};

/// One sensor's own calibration when an array is solved jointly.
struct SensorCalibration {
  int index = 0;
  Calibration<double> cal;
};

/// The Earth field model's values where and when the log was recorded (calibrate
/// --location): the place (WGS84), the date, and what the model gives there.
struct FieldModelAt {
  std::string model;  ///< "WMM-2025"
  double latitude_deg = 0, longitude_deg = 0, altitude_m = 0;
  std::string date;  ///< YYYY-MM-DD
  double field_norm_nT = 0, inclination_deg = 0, declination_deg = 0;
};

/// The accelerometer's own calibration (calibrate with ax,ay,az): apply() gives the specific
/// force in g (field_norm 1), in the board frame when the log's axes were given.
struct AccelerometerBlock {
  Calibration<double> cal{};
  double noise_sigma = 0;     ///< per-axis σ of the raw accelerometer, its raw units
  std::uint64_t samples = 0;  ///< samples at rest it was fitted on
};

/// The rotation from the calibrated magnetometer frame into the calibrated accelerometer
/// frame, and the dip (docs/design.md §4.6).
struct AlignmentBlock {
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  /// Cov of the rotation error φ (R_true = exp([φ]×) R), rad², accelerometer frame.
  Eigen::Matrix3d rotation_covariance = Eigen::Matrix3d::Zero();
  double angle_deg = 0, angle_std_deg = 0;  ///< rotation angle of R and √tr Cov φ
  double dip_deg = 0, dip_std_deg = 0;      ///< δ, positive below the horizontal
  std::string method = "streaming";         ///< "streaming" (AlignmentEstimator)
  std::uint64_t pairs = 0;                  ///< static pairs it was fitted on
  bool ambiguous = false;                   ///< coplanar verticals: a half turn left open
  /// Cov of the joint model's θ = [g_m, β_m, g_a, β_a, φ, δ] (docs/design.md §4.9), the
  /// bound at the file's calibrations and alignment: the heading's 1σ holds the
  /// calibrations' own errors with it. Absent when the bound does not exist there.
  std::optional<Eigen::Matrix<double, 22, 22>> parameter_covariance;
};

/// Everything a calibration file holds. `cal` is the calibration of the
/// samples fitted (the unified average for an array).
struct CalibrationFile {
  int version = calibration_format_version;
  std::string method;
  std::string unit;
  /// "given", "unit determinant" (det Cinv = 1) or the field model's name ("WMM-2025": F from
  /// `location`)
  std::string field_norm_source;
  Calibration<double> cal{};
  /// Set when the log's axes were given (--frame, --axes): `cal` is then in the board frame
  /// (x right, y forward, z up) and this is the map from the log's axes. Unset: `cal` is in
  /// the log's own axes, whatever they are.
  std::optional<Axes> log_axes;
  std::optional<double> noise_sigma;  ///< per-sensor σ, data units (per-axis: RMS of the axes)
  /// Per-axis noise (--noise-model per-axis): each sensor's (σx, σy, σz), data units
  std::optional<Eigen::Vector3d> noise_sigma_axes;
  /// --noise-model per-axis on an array whose mountings mix the axes: the sensors' noise as
  /// the board frame sees it, the mean of T_iᵀ Σ T_i (N times the average's, data units²)
  std::optional<Eigen::Matrix3d> noise_covariance;
  std::string noise_sigma_source;  ///< "given", "estimated" or "residual"
  int sensors = 1;                 ///< sensors averaged into each sample
  std::uint64_t rows = 0, used = 0, rejected = 0;
  std::map<std::string, std::uint64_t> rejected_by_reason;
  std::optional<Quality> quality;
  std::optional<FieldModelAt> location;  ///< calibrate --location: the field model's values
  std::optional<AccelerometerBlock> accelerometer;  ///< with ax,ay,az and samples at rest
  std::optional<AlignmentBlock> alignment;          ///< only with `accelerometer`
  std::vector<SensorCalibration> per_sensor;
  Json input = Json::object();  ///< provenance: file, columns, ...
  Json extra = Json::object();  ///< further members written as they are (e.g. "scenario")
};

/// The fit's refusals as the calibration file counts them, one reason per cause
/// ("estimator: outlier (the filter's gate)", "estimator: outlier (robust pass)"), added to
/// `by_reason` (CalibrationFile::rejected_by_reason).
void count_rejections(const magarray::CalibrateSummary<double>& s,
                      std::map<std::string, std::uint64_t>& by_reason);

Json to_json(const CalibrationFile& c);
/// Validates and reads a calibration. Throws InputError naming `path` and the
/// JSON member (e.g. "calib.json: /R/1/2: expected a number").
CalibrationFile calibration_from_json(const Json& j, const std::string& path);
CalibrationFile read_calibration(const std::string& path);

/// Indented JSON text, with vectors and matrix rows of numbers kept on one line.
std::string pretty_json(const Json& j);

/// Parses a JSON file; a syntax error throws InputError "FILE:LINE:COL: ...".
Json parse_json_file(const std::string& path);
/// Deepest nesting of arrays and objects parse_json_file() accepts (a calibration needs 4).
inline constexpr std::size_t max_json_depth = 64;
/// Largest JSON file parse_json_file() reads (a calibration of 64 sensors is about 40 KB).
inline constexpr std::size_t max_json_bytes = std::size_t{64} << 20;

/// Row-major nested arrays <-> Eigen, with errors naming the member.
Json json_of(const Eigen::Matrix3d& M);
Json json_of(const Eigen::Vector3d& v);
Eigen::Matrix3d json_matrix3(const Json& j, const std::string& path, const std::string& pointer);
Eigen::Vector3d json_vector3(const Json& j, const std::string& path, const std::string& pointer);

}  // namespace magarray::tool
