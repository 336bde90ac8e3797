// Calibration export in each autopilot's own convention (ArduPilot, PX4) and as a C header.
#pragma once

#include <magarray/ellipsoid.hpp>

#include <Eigen/Core>

#include <cstddef>
#include <optional>
#include <string>
#include <vector>

namespace magarray::tool {

/// Gauss per data unit for a known unit label ("G", "gauss", "mG", "uT", "nT", "T", ...).
std::optional<double> gauss_per_unit(const std::string& unit);

/// ArduPilot (AP_Compass_Backend::correct_field): with raw field r in milligauss,
///   corrected = M · (s · (r + OFS)),  M = [[DIA.x ODI.x ODI.y] [ODI.x DIA.y ODI.z] [ODI.y ODI.z
///   DIA.z]],
/// s = COMPASS_SCALE (1). magarray's m = C̄⁻¹(m̃ − b) maps onto it with k = mG per data unit:
///   OFS = −k b,  DIA = diag C̄⁻¹,  ODI = (C̄⁻¹₀₁, C̄⁻¹₀₂, C̄⁻¹₁₂),  corrected = k m.
/// C̄⁻¹ must be symmetric (the default gauge) since M is.
struct ArduPilotParams {
  Eigen::Vector3d ofs, dia, odi;
  double scale = 1.0;
};
ArduPilotParams to_ardupilot(const Calibration<double>& cal, double mgauss_per_unit);
/// ArduPilot's correction, as its source applies it, in float (its parameter type).
Eigen::Vector3f ardupilot_correct(const ArduPilotParams& p, const Eigen::Vector3f& raw_mgauss);

/// PX4 (calibration::Magnetometer::Correct): with raw field r in gauss,
///   corrected = S · (r − OFF),  S = [[XSCALE XODIAG YODIAG] [XODIAG YSCALE ZODIAG] [YODIAG ZODIAG
///   ZSCALE]].
/// With g = gauss per data unit: OFF = g b, SCALE = diag C̄⁻¹, ODIAG = (C̄⁻¹₀₁, C̄⁻¹₀₂, C̄⁻¹₁₂),
/// corrected = g m.
struct Px4Params {
  Eigen::Vector3d off, scale, odiag;
};
Px4Params to_px4(const Calibration<double>& cal, double gauss_per_unit);
Eigen::Vector3f px4_correct(const Px4Params& p, const Eigen::Vector3f& raw_gauss);

/// True when C̄⁻¹ is symmetric to a relative 1e-9 (required by both autopilots).
bool symmetric_cinv(const Calibration<double>& cal);

/// Parameter files. ArduPilot: "NAME,VALUE" lines (Mission Planner / MAVProxy
/// .param); compass instance 1..3 (COMPASS_OFS_X, COMPASS_OFS2_X, ...). PX4: "param set
/// NAME VALUE" lines (nsh / MAVLink shell); instance 0..3 (CAL_MAG0_XOFF ...).
/// Values printed with 9 significant digits (exact for float parameters).
std::string format_ardupilot(const ArduPilotParams& p, int instance, const std::string& comment);
std::string format_px4(const Px4Params& p, int instance, const std::string& comment);
/// A C header with b, C̄⁻¹, F as float constants and an inline apply() (eq. 11),
/// in the data's own units. `prefix` must be a C identifier.
std::string format_c_header(const Calibration<double>& cal, const std::string& prefix,
                            const std::string& comment);

/// Warnings about values the autopilot would refuse or treat specially.
std::vector<std::string> ardupilot_warnings(const ArduPilotParams& p, double field_mgauss);
std::vector<std::string> px4_warnings(const Px4Params& p);

/// Number with 9 significant digits (round-trips a float).
std::string float_text(double v);

/// Text from the calibration file or the command line (method, unit, file name) made safe for
/// one line of a comment in generated code or a parameter file: printable ASCII only (any
/// other byte, a newline or a carriage return included, becomes '?'), '\' becomes '/', "*/"
/// and "/*" are split by a space (a C comment cannot be closed or nested early), and more
/// than `max_len` characters are cut with "...".
std::string comment_text(const std::string& text, std::size_t max_len = 200);

/// One exported number: its name in the output (COMPASS_OFS_X, magarray_cinv[0][1]), the
/// calibration member it comes from (a JSON pointer: /b/0, /Cinv/0/1, /field_norm) and the
/// value as written.
struct ExportedValue {
  std::string name, member;
  double value = 0;
};
std::vector<ExportedValue> ardupilot_values(const ArduPilotParams& p, int instance);
std::vector<ExportedValue> px4_values(const Px4Params& p, int instance);
std::vector<ExportedValue> c_header_values(const Calibration<double>& cal,
                                           const std::string& prefix);

/// Why a value cannot be exported as a float (every ArduPilot and PX4 parameter, every
/// c-header constant), or empty: its printed text must read back as a finite float, and a
/// non-zero value as a normal one (below FLT_MIN it would become 0 or lose its precision).
std::string float_problem(double v);
/// The first value of `values` that float_problem() refuses, as a message naming it and its
/// member; empty when all fit.
std::string unrepresentable_value(const std::vector<ExportedValue>& values);

}  // namespace magarray::tool
