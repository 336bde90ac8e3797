// `magarray export`: a calibration in ArduPilot's, PX4's (nsh or QGroundControl file) or a C
// header's convention.
#include "atomic_file.hpp"
#include "axes_text.hpp"
#include "commands.hpp"
#include "errors.hpp"
#include "export.hpp"
#include "json_io.hpp"

#include <cctype>
#include <cstdio>

namespace magarray::tool {

void run_export(const ExportOptions& o) {
  const std::string output = o.output.value_or("-");
  check_outputs({o.calibration}, {output});
  const CalibrationFile calib = read_calibration(o.calibration);
  // The axes to export in: --frame/--axes, else FRD for ArduPilot (its body frame, where it
  // corrects) and the log's own axes otherwise. Only a calibration in the board frame (one
  // with log_axes) can be turned; one without is exported in its log's axes as it is.
  const std::optional<Axes> given = axes_of(o.frame, o.axes);
  if (given && !calib.log_axes)
    throw InputError(o.calibration +
                     " has no log_axes: it is in the axes of the log it was fitted to, which "
                     "--frame and --axes cannot name; calibrate with --frame or --axes first");
  std::optional<Axes> target;
  if (calib.log_axes)
    target = given                     ? *given
             : o.format == "ardupilot" ? Axes{AxisMap::of(AxisConvention::frd), "FRD"}
                                       : *calib.log_axes;
  Calibration<double> cal = calib.cal;
  // v_target = T v_board: in_frame's map, and the same turn for the alignment, R' = T R Tᵀ.
  const Eigen::Matrix3d T =
      target ? target->map.inverse().matrix<double>() : Eigen::Matrix3d::Identity().eval();
  if (target && calib.cal.in_frame(T, cal) != Status::ok)
    throw InputError(o.calibration + ": the calibration cannot be turned into the axes " +
                     describe(*target) + " (not representable)");
  // The alignment R (calibrated magnetometer -> calibrated accelerometer, both in the board
  // frame, or both in the log's axes without log_axes), in the export's axes.
  std::optional<Eigen::Matrix3d> alignment;
  if (calib.alignment && !o.no_alignment)
    alignment = Eigen::Matrix3d(T * calib.alignment->rotation * T.transpose());
  const double angle = alignment ? rotation_angle_deg(*alignment) : 0.0;
  const std::string ambiguous =
      calib.alignment && calib.alignment->ambiguous
          ? "the alignment is ambiguous (the verticals at rest all lie in one plane): it may be "
            "off by a half turn about that plane's normal; check it, or export with "
            "--no-alignment"
          : "";
  // Text from the file and the command line goes into generated code and parameter files:
  // one printable line each, unable to end the comment it stands in (comment_text).
  std::string comment = "magarray " + comment_text(calib.method) + " calibration from " +
                        comment_text(o.calibration) +
                        (calib.unit.empty() ? "" : " (unit " + comment_text(calib.unit) + ")");
  comment += target ? "\naxes: " + describe(*target) +
                          ", turned from the calibration's board frame (x right, y forward, z "
                          "up); the log's axes were " +
                          describe(*calib.log_axes)
                    : std::string("\naxes: those of the log the calibration was fitted to");
  // Every exported number is a float in the firmware: one it cannot hold is refused.
  const auto refuse_unrepresentable = [&](const std::vector<ExportedValue>& values) {
    const std::string why = unrepresentable_value(values);
    if (!why.empty()) throw InputError(o.calibration + ": " + why + "; not exported");
  };
  if (o.system_id && o.format != "qgc")
    throw InputError("--system-id: only a QGroundControl file (--format qgc) names the vehicle");
  std::string text;
  std::vector<std::string> warnings;
  if (o.format == "c-header") {
    bool ident = !o.name.empty() && !std::isdigit(static_cast<unsigned char>(o.name[0]));
    for (char c : o.name)
      ident = ident && (std::isalnum(static_cast<unsigned char>(c)) || c == '_');
    if (!ident) throw InputError("--name: " + quote(o.name) + " is not a C identifier");
    refuse_unrepresentable(c_header_values(cal, o.name, alignment));
    text = format_c_header(cal, o.name, comment, alignment);
    if (alignment && !ambiguous.empty()) warnings.push_back(ambiguous);
  } else if (o.format == "ardupilot" || o.format == "px4" || o.format == "qgc") {
    if (!symmetric_cinv(cal))
      throw InputError(o.calibration + ": /Cinv is not symmetric; " + o.format +
                       " stores a symmetric correction matrix (export the symmetric-root gauge)");
    double g = 0;
    if (o.gauss_per_unit) {
      g = *o.gauss_per_unit;
      if (!(g > 0)) throw InputError("--gauss-per-unit must be positive");
    } else if (const auto k = gauss_per_unit(calib.unit)) {
      g = *k;
    } else {
      throw InputError(o.calibration + ": /unit " + quote(calib.unit) +
                       " is not a known magnetic unit "
                       "(G, mG, uT, nT, T); pass --gauss-per-unit");
    }
    if (o.format == "ardupilot") {
      const int inst = o.instance < 0 ? 1 : o.instance;
      if (inst < 1 || inst > 3) throw InputError("--instance: ArduPilot compasses are 1..3");
      // The data are in `unit` (g gauss each): k = 1000 g milligauss per data unit.
      const double k = 1000.0 * g;
      const bool known = field_norm_known(calib.field_norm_source);
      // ArduPilot has two custom rotations: slots 1 and 2 can hold the alignment, 3 cannot.
      const bool rotated = alignment && ardupilot_custom_rotation(inst) != 0;
      ArduPilotParams p = to_ardupilot(cal, k, known);
      std::optional<ArduPilotRotation> rotation;
      if (rotated) {
        rotation.emplace();
        if (!to_ardupilot_aligned(cal, *alignment, k, known, p, *rotation))
          throw InputError(o.calibration +
                           ": /alignment/rotation times /Cinv has no positive determinant; not "
                           "exported");
        comment +=
            "\nArduPilot: corrected = M (COMPASS_SCALE (Q raw_mG + COMPASS_OFS)), Q the custom "
            "rotation COMPASS_ORIENT applies (below), M from DIA (diagonal), ODI (xy, xz, yz), the "
            "scale only if 1/1.5..1.5; with R Cinv = M Q (M symmetric), COMPASS_OFS = -k Q b and "
            "corrected = k R Cinv (raw - b)\nraw in milligauss, in the axes above: ArduPilot's "
            "reading with COMPASS_ORIENT = 0";
      } else {
        comment +=
            "\nArduPilot: corrected = M (COMPASS_SCALE (raw_mG + COMPASS_OFS)), M from DIA "
            "(diagonal), ODI (xy, xz, yz), the scale only if 1/1.5..1.5\nraw in milligauss, in the "
            "frame ArduPilot corrects (after COMPASS_ORIENT)";
        if (alignment)
          comment +=
              "\n" + alignment_left_out(angle,
                                        "ArduPilot has two custom rotations (CUSTOM_ROT1, "
                                        "CUSTOM_ROT2), for compass slots 1 and 2 (--instance 1 or "
                                        "2); slot " +
                                            std::to_string(inst) + " has none");
      }
      refuse_unrepresentable(ardupilot_values(p, inst, rotation));
      text = format_ardupilot(p, inst, comment, rotation);
      warnings = ardupilot_warnings(p, k * cal.field_norm, inst);
      if (rotated && !ambiguous.empty()) warnings.push_back(ambiguous);
    } else {
      const int inst = o.instance < 0 ? 0 : o.instance;
      if (inst < 0 || inst > 3)
        throw InputError("--instance: PX4 magnetometer calibrations are 0..3");
      const Px4Params p = to_px4(cal, g);
      comment +=
          "\nPX4: corrected = S (raw_G - OFF), S from SCALE (diagonal), ODIAG (xy, xz, yz); raw in gauss, "
          "in the sensor's own axes (PX4 corrects before CAL_MAGn_ROT): the axes above must be them";
      if (alignment) comment += "\n" + alignment_left_out(angle, px4_alignment_reason());
      refuse_unrepresentable(px4_values(p, inst));
      text = o.format == "qgc" ? format_qgc(p, inst, comment, o.system_id.value_or(qgc_vehicle_id))
                               : format_px4(p, inst, comment);
      warnings = px4_warnings(p, inst);
    }
  } else {
    throw InputError("--format: " + quote(o.format) + " is not ardupilot, px4, qgc or c-header");
  }
  if (target) {
    const std::string mirror = mirror_warning(*target);
    if (!mirror.empty()) warnings.push_back(mirror);
  }
  write_file_atomic(output, text);  // "-" (the default): standard output, write errors checked
  // After the output, so that a failed write is the first thing said.
  for (const auto& w : warnings) std::fprintf(stderr, "magarray export: warning: %s\n", w.c_str());
}

}  // namespace magarray::tool
