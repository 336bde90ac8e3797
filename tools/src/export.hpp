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
/// The labels gauss_per_unit() knows, comma-separated, for messages.
std::string known_units();

/// ArduPilot (AP_Compass_Backend::correct_field): with raw field r in milligauss,
///   corrected = M · (s · (r + OFS)),  M = [[DIA.x ODI.x ODI.y] [ODI.x DIA.y ODI.z] [ODI.y ODI.z
///   DIA.z]],
/// where s = COMPASS_SCALE is applied only within 1/1.5..1.5 (Compass::have_scale_factor): 0
/// means no scale factor. magarray's m = C̄⁻¹(m̃ − b) maps onto it with k = mG per data unit:
///   OFS = −k b,  DIA = diag C̄⁻¹,  ODI = (C̄⁻¹₀₁, C̄⁻¹₀₂, C̄⁻¹₁₂),  corrected = k m.
/// C̄⁻¹ must be symmetric (the default gauge) since M is.
struct ArduPilotParams {
  Eigen::Vector3d ofs, dia, odi;
  double scale = 1.0;
};
/// COMPASS_SCALE is 1 when F is a real field strength (`field_norm_known`), else 0: ArduPilot
/// then applies no scale factor and EKF3 does not take the field strength from its world
/// magnetic model (what CompassCalibrator::fix_radius writes without a location).
ArduPilotParams to_ardupilot(const Calibration<double>& cal, double mgauss_per_unit,
                             bool field_norm_known = false);

/// One of ArduPilot's two custom rotations (AP_CustomRotations): CUSTOM_ROTn_ROLL, _PITCH, _YAW
/// in degrees, Euler 321, Q = Rz(yaw) Ry(pitch) Rx(roll) (Matrix3::from_euler). COMPASS_ORIENT =
/// 100 + n (ROTATION_CUSTOM_n) applies it to the raw field before correct_field as v' = Q v
/// (AP_Compass_Backend::rotate_field, AP_CustomRotations::rotate).
struct ArduPilotRotation {
  double roll = 0, pitch = 0, yaw = 0;  ///< degrees
};
/// Q = Rz(yaw) Ry(pitch) Rx(roll) of the angles (degrees).
Eigen::Matrix3d rotation_matrix(const ArduPilotRotation& r);
/// The Euler 321 angles of a rotation Q: roll and yaw in [-180, 180], pitch in [-90, 90]. At
/// and near pitch = +-90 deg (gimbal lock) yaw is any and roll takes up the rest, so that
/// rotation_matrix() of the result is Q to rounding everywhere.
ArduPilotRotation ardupilot_rotation(const Eigen::Matrix3d& Q);
/// The angle of a rotation matrix, degrees (0..180).
double rotation_angle_deg(const Eigen::Matrix3d& Q);
/// ArduPilot's custom rotation that compass slot `instance` can use (1 for 1, 2 for 2), or 0:
/// there are two, so slot 3 has none.
int ardupilot_custom_rotation(int instance);

/// The aligned field k R C̄⁻¹ (m̃ − b) (R: the alignment, from the calibrated magnetometer into
/// the accelerometer's calibrated frame, in the same axes as `cal`) in ArduPilot's
///   corrected = M (s (Q r + OFS)),  Q: a custom rotation (COMPASS_ORIENT),
/// by the left polar decomposition A = R C̄⁻¹ = P Q (P = (A Aᵀ)^½ symmetric positive definite, Q
/// = P⁻¹ A a rotation; Q = R when C̄⁻¹ is positive definite): M = P (DIA, ODI), OFS = −k Q b, Q
/// into `rotation`. Then Q r + OFS = k Q (m̃ − b) and corrected = k P Q (m̃ − b). False (and
/// nothing written) unless det A > 0. COMPASS_SCALE as to_ardupilot.
bool to_ardupilot_aligned(const Calibration<double>& cal, const Eigen::Matrix3d& alignment,
                          double mgauss_per_unit, bool field_norm_known, ArduPilotParams& params,
                          ArduPilotRotation& rotation);

/// ArduPilot's correction, as its source applies it, in float (its parameter type): DIA all
/// zero counts as the identity, and the scale only within have_scale_factor's range.
Eigen::Vector3f ardupilot_correct(const ArduPilotParams& p, const Eigen::Vector3f& raw_mgauss);
/// COMPASS_SCALE values ArduPilot applies (COMPASS_MIN/MAX_SCALE_FACTOR, inclusive).
inline constexpr double ardupilot_min_scale = 1.0 / 1.5, ardupilot_max_scale = 1.5;
/// True when the calibration's F is a field strength and not the raw scale: its
/// field_norm_source is "given" (calibrate --field-norm, simulate's truth) or a field model's
/// ("WMM-2025": calibrate --location). Anything else, an absent member included (files written
/// before it existed), counts as not known.
bool field_norm_known(const std::string& field_norm_source);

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
/// .param); compass instance 1..3 (COMPASS_OFS_X, COMPASS_OFS2_X, ...), with comment lines
/// naming the COMPASS_DEV_ID slot written and why COMPASS_SCALE is 0 when it is. PX4: "param
/// set NAME VALUE" lines (nsh / MAVLink shell); instance 0..3 (CAL_MAG0_XOFF ...). QGC: the
/// same PX4 parameters as a QGroundControl .params file (ParameterManager::
/// writeParametersToStream): '#' header lines, then "1<TAB>1<TAB>NAME<TAB>VALUE<TAB>9" (vehicle
/// id, component id, name, value, MAV_PARAM_TYPE_REAL32).
/// Values printed with 9 significant digits (exact for float parameters).
/// With `rotation` (slot 1 or 2 only: ardupilot_custom_rotation), the file also sets the custom
/// rotation of the slot (CUSTOM_ROT_ENABLE, CUSTOM_ROTn_*, COMPASS_ORIENTn = 100 + n) and says
/// in comments what ArduPilot needs for it (an external compass, COMPASS_ORIENT 0 in the log, a
/// reboot).
std::string format_ardupilot(const ArduPilotParams& p, int instance, const std::string& comment,
                             const std::optional<ArduPilotRotation>& rotation = std::nullopt);
std::string format_px4(const Px4Params& p, int instance, const std::string& comment);
/// The vehicle id (MAV_SYS_ID) format_qgc writes by default, and the component id
/// (MAV_COMP_ID_AUTOPILOT1) it always writes.
inline constexpr int qgc_vehicle_id = 1, qgc_component_id = 1;
/// `vehicle_id`: the MAV_SYS_ID of the vehicle the file is for (1..255).
std::string format_qgc(const Px4Params& p, int instance, const std::string& comment,
                       int vehicle_id = qgc_vehicle_id);
/// MAV_PARAM_TYPE_REAL32, the type of every CAL_MAGn_* parameter.
inline constexpr int qgc_float_type = 9;
/// A C header with b, C̄⁻¹, F as float constants and an inline apply() (eq. 11),
/// in the data's own units. `prefix` must be a C identifier. With `alignment` (R, in the axes of
/// `cal`) also <prefix>_rotation[3][3] and <prefix>_apply_aligned(): R apply(raw), the field in
/// the accelerometer's calibrated frame.
std::string format_c_header(const Calibration<double>& cal, const std::string& prefix,
                            const std::string& comment,
                            const std::optional<Eigen::Matrix3d>& alignment = std::nullopt);

/// The comment line of an export that leaves an alignment of `angle_deg` out, `why` saying
/// what the target lacks; and PX4's reason (its parameters cannot hold the rotation).
std::string alignment_left_out(double angle_deg, const std::string& why);
std::string px4_alignment_reason();

/// Warnings about values the autopilot would refuse or treat specially. ArduPilot: its pre-arm
/// checks (AP_Arming::compass_checks: |OFS| above COMPASS_OFFS_MAX, default 1800 mG; a
/// corrected field outside 185..875 mG) and what its own calibrator would not accept
/// (CompassCalibrator::fit_acceptable: DIA outside 0.2..5, |ODI| >= 1). PX4: the 0.01 rule of
/// Magnetometer::set_offset/set_scale/set_offdiagonal, a SCALE it refuses, CAL_MAGn_ID.
std::vector<std::string> ardupilot_warnings(const ArduPilotParams& p, double field_mgauss,
                                            int instance = 1);
std::vector<std::string> px4_warnings(const Px4Params& p, int instance = 0);
/// COMPASS_OFFS_MAX's default (AP_COMPASS_OFFSETS_MAX_DEFAULT) and the pre-arm field range
/// (AP_ARMING_COMPASS_MAGFIELD_MIN/MAX), milligauss.
inline constexpr double ardupilot_offsets_max = 1800, ardupilot_field_min = 185,
                        ardupilot_field_max = 875;
/// PX4 ignores a change of a calibration vector whose norm is at most this (relative to the
/// value in use).
inline constexpr double px4_ignored_change = 0.01;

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
std::vector<ExportedValue> ardupilot_values(
    const ArduPilotParams& p, int instance,
    const std::optional<ArduPilotRotation>& rotation = std::nullopt);
std::vector<ExportedValue> px4_values(const Px4Params& p, int instance);
std::vector<ExportedValue> c_header_values(
    const Calibration<double>& cal, const std::string& prefix,
    const std::optional<Eigen::Matrix3d>& alignment = std::nullopt);

/// Why a value cannot be exported as a float (every ArduPilot and PX4 parameter, every
/// c-header constant), or empty: its printed text must read back as a finite float, and a
/// non-zero value as a normal one (below FLT_MIN it would become 0 or lose its precision).
std::string float_problem(double v);
/// The first value of `values` that float_problem() refuses, as a message naming it and its
/// member; empty when all fit.
std::string unrepresentable_value(const std::vector<ExportedValue>& values);

}  // namespace magarray::tool
