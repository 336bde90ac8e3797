// Export formats (see export.hpp).
#include "export.hpp"

#include <Eigen/SVD>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <stdexcept>
#include <utility>

namespace magarray::tool {

namespace {

/// Each known label and its gauss per unit (µT with the micro sign and with Greek mu).
constexpr std::pair<const char*, double> units[] = {
    {"G", 1.0},           {"Gs", 1.0},   {"gauss", 1.0},      {"Gauss", 1.0},
    {"mG", 1e-3},         {"mGs", 1e-3}, {"mgauss", 1e-3},    {"milligauss", 1e-3},
    {"mGauss", 1e-3},     {"uT", 1e-2},  {"\xC2\xB5T", 1e-2}, {"\xCE\xBCT", 1e-2},
    {"microtesla", 1e-2}, {"nT", 1e-5},  {"nanotesla", 1e-5}, {"mT", 10.0},
    {"millitesla", 10.0}, {"T", 1e4},    {"tesla", 1e4}};

}  // namespace

std::optional<double> gauss_per_unit(const std::string& unit) {
  for (const auto& [name, g] : units)
    if (unit == name) return g;
  return std::nullopt;
}

std::string known_units() {
  std::string s;
  for (const auto& u : units) s += (s.empty() ? "" : ", ") + std::string(u.first);
  return s;
}

bool symmetric_cinv(const Calibration<double>& cal) {
  return (cal.Cinv - cal.Cinv.transpose()).norm() <= 1e-9 * cal.Cinv.norm();
}

bool field_norm_known(const std::string& field_norm_source) {
  return field_norm_source == "given" || field_norm_source.rfind("WMM", 0) == 0;
}

ArduPilotParams to_ardupilot(const Calibration<double>& cal, double k, bool field_norm_known) {
  ArduPilotParams p;
  p.ofs = -k * cal.b;
  p.dia = cal.Cinv.diagonal();
  p.odi = Eigen::Vector3d(cal.Cinv(0, 1), cal.Cinv(0, 2), cal.Cinv(1, 2));
  // With F the raw scale (det C̄⁻¹ = 1) a scale factor of 1 would claim a true field strength.
  p.scale = field_norm_known ? 1.0 : 0.0;
  return p;
}

namespace {

constexpr double pi = 3.14159265358979323846, deg = pi / 180;

Eigen::Matrix3d rot_x(double a) {
  Eigen::Matrix3d m;
  m << 1, 0, 0, 0, std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a);
  return m;
}
Eigen::Matrix3d rot_y(double a) {
  Eigen::Matrix3d m;
  m << std::cos(a), 0, std::sin(a), 0, 1, 0, -std::sin(a), 0, std::cos(a);
  return m;
}
Eigen::Matrix3d rot_z(double a) {
  Eigen::Matrix3d m;
  m << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
  return m;
}

}  // namespace

Eigen::Matrix3d rotation_matrix(const ArduPilotRotation& r) {
  return rot_z(r.yaw * deg) * rot_y(r.pitch * deg) * rot_x(r.roll * deg);
}

ArduPilotRotation ardupilot_rotation(const Eigen::Matrix3d& Q) {
  // The first column is (cos p cos y, cos p sin y, −sin p): yaw from it, pitch against its
  // length (atan2 keeps pitch accurate near ±90°, where asin loses half the digits). Roll then
  // from what Q leaves once yaw and pitch are undone: near gimbal lock yaw is poorly defined,
  // and that rest is still a turn about x that makes up for it.
  const double yaw = std::atan2(Q(1, 0), Q(0, 0));
  const double pitch = std::atan2(-Q(2, 0), std::hypot(Q(0, 0), Q(1, 0)));
  const Eigen::Matrix3d rest = (rot_z(yaw) * rot_y(pitch)).transpose() * Q;
  const double roll = std::atan2(rest(2, 1), rest(1, 1));
  return {roll / deg + 0.0, pitch / deg + 0.0, yaw / deg + 0.0};  // + 0: no "-0" in the file
}

double rotation_angle_deg(const Eigen::Matrix3d& Q) {
  // atan2 of the sine and the cosine: accurate at small angles too, where acos is not.
  const Eigen::Vector3d s(Q(2, 1) - Q(1, 2), Q(0, 2) - Q(2, 0), Q(1, 0) - Q(0, 1));
  return std::atan2(0.5 * s.norm(), 0.5 * (Q.trace() - 1)) / deg;
}

int ardupilot_custom_rotation(int instance) {
  return instance == 1 || instance == 2 ? instance : 0;
}

bool to_ardupilot_aligned(const Calibration<double>& cal, const Eigen::Matrix3d& alignment,
                          double k, bool field_norm_known, ArduPilotParams& params,
                          ArduPilotRotation& rotation) {
  const Eigen::Matrix3d A = alignment * cal.Cinv;
  if (!(A.determinant() > 0)) return false;
  // A = U S Vᵀ: P = U S Uᵀ, Q = U Vᵀ (det Q = sign det A = +1).
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(A, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d U = svd.matrixU();
  const Eigen::Matrix3d P0 = U * svd.singularValues().asDiagonal() * U.transpose();
  const Eigen::Matrix3d P = 0.5 * (P0 + P0.transpose());
  const Eigen::Matrix3d Q = U * svd.matrixV().transpose();
  params.ofs = -k * (Q * cal.b);
  params.dia = P.diagonal();
  params.odi = Eigen::Vector3d(P(0, 1), P(0, 2), P(1, 2));
  params.scale = field_norm_known ? 1.0 : 0.0;
  rotation = ardupilot_rotation(Q);
  return true;
}

Eigen::Vector3f ardupilot_correct(const ArduPilotParams& p, const Eigen::Vector3f& raw) {
  // Parameters are float in ArduPilot; the arithmetic is float too.
  const Eigen::Vector3f ofs = p.ofs.cast<float>(), odi = p.odi.cast<float>();
  Eigen::Vector3f dia = p.dia.cast<float>();
  // correct_field resets an all-zero DIA (AP_Math's is_zero: below FLT_EPSILON) to ones.
  if ((dia.array().abs() < std::numeric_limits<float>::epsilon()).all()) dia.setOnes();
  Eigen::Vector3f mag = raw + ofs;
  const float s = static_cast<float>(p.scale);
  if (s >= ardupilot_min_scale && s <= ardupilot_max_scale) mag *= s;  // have_scale_factor
  Eigen::Matrix3f mat;
  mat << dia.x(), odi.x(), odi.y(), odi.x(), dia.y(), odi.z(), odi.y(), odi.z(), dia.z();
  return mat * mag;
}

Px4Params to_px4(const Calibration<double>& cal, double g) {
  Px4Params p;
  p.off = g * cal.b;
  p.scale = cal.Cinv.diagonal();
  p.odiag = Eigen::Vector3d(cal.Cinv(0, 1), cal.Cinv(0, 2), cal.Cinv(1, 2));
  return p;
}

Eigen::Vector3f px4_correct(const Px4Params& p, const Eigen::Vector3f& raw) {
  const Eigen::Vector3f off = p.off.cast<float>(), sc = p.scale.cast<float>(),
                        od = p.odiag.cast<float>();
  Eigen::Matrix3f S;
  S << sc.x(), od.x(), od.y(), od.x(), sc.y(), od.z(), od.y(), od.z(), sc.z();
  return S * (raw - off);
}

std::string float_text(double v) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.9g", v);
  return buf;
}

std::string comment_text(const std::string& text, std::size_t max_len) {
  std::string out;
  for (char ch : text) {
    if (out.size() >= max_len) {
      out += "...";
      break;
    }
    const auto u = static_cast<unsigned char>(ch);
    char c = u >= 0x20 && u < 0x7f ? ch : '?';
    if (c == '\\') c = '/';
    // "*/" would end a C comment, "/*" open a nested one (-Wcomment): keep them apart.
    if (!out.empty() && ((out.back() == '*' && c == '/') || (out.back() == '/' && c == '*')))
      out += ' ';
    out += c;
  }
  return out;
}

std::string float_problem(double v) {
  const std::string text = float_text(v);
  const float f = std::strtof(text.c_str(), nullptr);
  if (!std::isfinite(v) || !std::isfinite(f))
    return "is outside the range of a float (|x| <= " +
           float_text(std::numeric_limits<float>::max()) + ")";
  if (v != 0 && !(std::fabs(f) >= std::numeric_limits<float>::min()))
    return "is below the smallest normal float (" + float_text(std::numeric_limits<float>::min()) +
           "): it would be stored as " + (f == 0 ? "0" : "a denormal");
  return std::string();
}

std::string unrepresentable_value(const std::vector<ExportedValue>& values) {
  for (const auto& v : values) {
    const std::string why = float_problem(v.value);
    if (!why.empty())
      return (v.member.empty() ? "" : v.member + ": ") + v.name + " = " + float_text(v.value) +
             " " + why;
  }
  return std::string();
}

namespace {

const char* const axis[3] = {"X", "Y", "Z"};
// The Cinv entries of the diagonal and of the off-diagonal triple (xy, xz, yz).
const char* const diag_member[3] = {"/Cinv/0/0", "/Cinv/1/1", "/Cinv/2/2"};
const char* const offdiag_member[3] = {"/Cinv/0/1", "/Cinv/0/2", "/Cinv/1/2"};
const char* const b_member[3] = {"/b/0", "/b/1", "/b/2"};

std::string comment_lines(const std::string& comment, const char* lead) {
  std::string out;
  std::size_t pos = 0;
  while (pos < comment.size()) {
    const std::size_t nl = std::min(comment.find('\n', pos), comment.size());
    out += lead + comment_text(comment.substr(pos, nl - pos), std::string::npos) + "\n";
    pos = nl + 1;
  }
  return out;
}

}  // namespace

std::vector<ExportedValue> ardupilot_values(const ArduPilotParams& p, int instance,
                                            const std::optional<ArduPilotRotation>& rotation) {
  const std::string n = instance <= 1 ? "" : std::to_string(instance);
  std::vector<ExportedValue> v;
  for (int i = 0; i < 3; ++i)
    v.push_back({"COMPASS_OFS" + n + "_" + axis[i], b_member[i], p.ofs(i)});
  for (int i = 0; i < 3; ++i)
    v.push_back({"COMPASS_DIA" + n + "_" + axis[i], diag_member[i], p.dia(i)});
  for (int i = 0; i < 3; ++i)
    v.push_back({"COMPASS_ODI" + n + "_" + axis[i], offdiag_member[i], p.odi(i)});
  v.push_back({"COMPASS_SCALE" + n, "", p.scale});
  if (rotation) {
    const int c = ardupilot_custom_rotation(instance);
    if (c == 0)
      throw std::invalid_argument("ardupilot_values: compass slot " + std::to_string(instance) +
                                  " has no custom rotation");
    const std::string r = "CUSTOM_ROT" + std::to_string(c) + "_";
    v.push_back({"CUSTOM_ROT_ENABLE", "", 1});
    v.push_back({r + "ROLL", "/alignment/rotation", rotation->roll});
    v.push_back({r + "PITCH", "/alignment/rotation", rotation->pitch});
    v.push_back({r + "YAW", "/alignment/rotation", rotation->yaw});
    v.push_back({"COMPASS_ORIENT" + n, "", 100.0 + c});  // ROTATION_CUSTOM_1, _2
  }
  return v;
}

std::vector<ExportedValue> px4_values(const Px4Params& p, int instance) {
  const std::string n = "CAL_MAG" + std::to_string(instance) + "_";
  std::vector<ExportedValue> v;
  for (int i = 0; i < 3; ++i) v.push_back({n + axis[i] + "OFF", b_member[i], p.off(i)});
  for (int i = 0; i < 3; ++i) v.push_back({n + axis[i] + "SCALE", diag_member[i], p.scale(i)});
  for (int i = 0; i < 3; ++i) v.push_back({n + axis[i] + "ODIAG", offdiag_member[i], p.odiag(i)});
  return v;
}

std::vector<ExportedValue> c_header_values(const Calibration<double>& cal,
                                           const std::string& prefix,
                                           const std::optional<Eigen::Matrix3d>& alignment) {
  std::vector<ExportedValue> v;
  for (int i = 0; i < 3; ++i)
    v.push_back({prefix + "_b[" + std::to_string(i) + "]", b_member[i], cal.b(i)});
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c)
      v.push_back({prefix + "_cinv[" + std::to_string(r) + "][" + std::to_string(c) + "]",
                   "/Cinv/" + std::to_string(r) + "/" + std::to_string(c), cal.Cinv(r, c)});
  v.push_back({prefix + "_field_norm", "/field_norm", cal.field_norm});
  if (alignment)
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c)
        v.push_back({prefix + "_rotation[" + std::to_string(r) + "][" + std::to_string(c) + "]",
                     "/alignment/rotation", (*alignment)(r, c)});
  return v;
}

std::string format_ardupilot(const ArduPilotParams& p, int instance, const std::string& comment,
                             const std::optional<ArduPilotRotation>& rotation) {
  const std::string n = instance <= 1 ? "" : std::to_string(instance);
  // Slot i's calibration (AP_Compass var_info: OFS, DIA, ODI, SCALE of _priv_instance[i])
  // applies to the compass whose id is slot i's DEV_ID, whatever the COMPASS_PRIOn_ID order.
  std::string notes =
      "ArduPilot's calibration slots: COMPASS_OFS_*, DIA_*, ODI_*, SCALE belong to the compass "
      "whose id is COMPASS_DEV_ID; OFS2_* ... SCALE2 to COMPASS_DEV_ID2; OFS3_* ... SCALE3 to "
      "COMPASS_DEV_ID3 (slot order, not the COMPASS_PRIOn_ID order)\n"
      "This file writes slot " +
      std::to_string(instance) + " (--instance " + std::to_string(instance) + "): COMPASS_OFS" + n +
      "_*, COMPASS_DIA" + n + "_*, COMPASS_ODI" + n + "_*, COMPASS_SCALE" + n +
      ", for the compass whose id is COMPASS_DEV_ID" + n + "\n";
  notes += p.scale == 0
               ? "COMPASS_SCALE" + n +
                     " = 0: the calibration's field norm F is not a known field strength (it "
                     "keeps the raw scale; calibrate with --field-norm to give it), and 0 tells "
                     "ArduPilot to apply no scale factor"
               : "COMPASS_SCALE" + n + " = " + float_text(p.scale) +
                     ": F is the field strength given at calibration time";
  if (rotation) {
    const std::string c = std::to_string(ardupilot_custom_rotation(instance));
    const std::string orient = "COMPASS_ORIENT" + n + " = 10" + c;
    const std::string ext = instance <= 1 ? "COMPASS_EXTERNAL" : "COMPASS_EXTERN" + n;
    char angle[32];
    std::snprintf(angle, sizeof angle, "%.3f", rotation_angle_deg(rotation_matrix(*rotation)));
    notes += std::string("\nAlignment: custom rotation ") + c + " (CUSTOM_ROT" + c +
             "_ROLL/PITCH/YAW, Euler 321), a turn of " + angle +
             " deg, takes the field into the accelerometer's calibrated frame, which is taken "
             "as the body frame; " +
             orient + " (ROTATION_CUSTOM_" + c +
             ") applies it to the raw field before the correction above\n" + orient +
             " replaces the orientation the log was recorded with: the log's readings must be "
             "ArduPilot's with COMPASS_ORIENT" +
             n + " = 0 (ROTATION_NONE)\n" + "COMPASS_ORIENT" + n +
             " applies only to an external compass (" + ext +
             " = 1): an internal one follows AHRS_ORIENTATION instead, which cannot hold this "
             "alignment; for an internal compass export with --no-alignment\n"
             "CUSTOM_ROT" +
             c + " is shared: nothing else (AHRS_ORIENTATION, another COMPASS_ORIENT) may use 10" +
             c + " for another rotation; CUSTOM_ROT_ENABLE and CUSTOM_ROT" + c +
             "_* take effect after a reboot";
  }
  std::string out = comment_lines(comment, "# ") + comment_lines(notes, "# ");
  for (const auto& v : ardupilot_values(p, instance, rotation))
    out += v.name + "," + float_text(v.value) + "\n";
  return out;
}

std::string format_px4(const Px4Params& p, int instance, const std::string& comment) {
  std::string out = comment_lines(comment, "# ");
  for (const auto& v : px4_values(p, instance))
    out += "param set " + v.name + " " + float_text(v.value) + "\n";
  return out;
}

std::string format_qgc(const Px4Params& p, int instance, const std::string& comment,
                       int vehicle_id) {
  // The header QGroundControl writes; its reader skips '#' lines and takes a line of exactly
  // five tab-separated fields, refusing the whole file if the vehicle id is not the vehicle's.
  const std::string id = std::to_string(vehicle_id);
  std::string out = "# Onboard parameters for Vehicle " + id + "\n#\n# Stack: PX4 Pro\n" +
                    comment_lines(comment, "# ") +
                    comment_lines(
                        "QGroundControl loads this file only into the vehicle whose "
                        "MAV_SYS_ID is " +
                            id + " (the first column)",
                        "# ") +
                    "#\n# Vehicle-Id Component-Id Name Value Type\n";
  for (const auto& v : px4_values(p, instance))
    out += id + "\t" + std::to_string(qgc_component_id) + "\t" + v.name + "\t" +
           float_text(v.value) + "\t" + std::to_string(qgc_float_type) + "\n";
  return out;
}

std::string format_c_header(const Calibration<double>& cal, const std::string& prefix,
                            const std::string& comment,
                            const std::optional<Eigen::Matrix3d>& alignment) {
  std::string guard;
  for (char c : prefix) guard += static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  guard += "_CALIBRATION_H";
  // A C float literal needs a '.' or an exponent: "33f" does not compile, "33.0f" does.
  auto f = [](double v) {
    std::string t = float_text(v);
    if (t.find_first_of(".eE") == std::string::npos) t += ".0";
    return t + "f";
  };
  std::string out = "/*\n" + comment_lines(comment, " * ") +
                    " * Calibrated field m = Cinv (raw - b) (magarray eq. 11), |m| = field_norm\n"
                    " * for a noise-free sample. Units are those of the raw data.\n";
  if (alignment) {
    char angle[32];
    std::snprintf(angle, sizeof angle, "%.3f", rotation_angle_deg(*alignment));
    out += " * Aligned field rotation m (" + prefix +
           "_apply_aligned): m turned into the accelerometer's\n * calibrated frame by the "
           "alignment, a turn of " +
           angle + " deg.\n";
  }
  out += " */\n";
  out += "#ifndef " + guard + "\n#define " + guard + "\n\n";
  out += "static const float " + prefix + "_b[3] = {" + f(cal.b(0)) + ", " + f(cal.b(1)) + ", " +
         f(cal.b(2)) + "};\n";
  out += "static const float " + prefix + "_cinv[3][3] = {\n";
  for (int r = 0; r < 3; ++r)
    out += "    {" + f(cal.Cinv(r, 0)) + ", " + f(cal.Cinv(r, 1)) + ", " + f(cal.Cinv(r, 2)) + "}" +
           (r < 2 ? "," : "") + "\n";
  out += "};\n";
  out += "static const float " + prefix + "_field_norm = " + f(cal.field_norm) + ";\n\n";
  out += "/* out = Cinv (raw - b); out may not alias raw. */\n";
  out += "static inline void " + prefix + "_apply(const float raw[3], float out[3]) {\n";
  out += "  const float d0 = raw[0] - " + prefix + "_b[0];\n";
  out += "  const float d1 = raw[1] - " + prefix + "_b[1];\n";
  out += "  const float d2 = raw[2] - " + prefix + "_b[2];\n";
  for (int r = 0; r < 3; ++r) {
    const std::string row = prefix + "_cinv[" + std::to_string(r) + "]";
    out += "  out[" + std::to_string(r) + "] = " + row + "[0] * d0 + " + row + "[1] * d1 + " + row +
           "[2] * d2;\n";
  }
  out += "}\n";
  if (alignment) {
    out += "\nstatic const float " + prefix + "_rotation[3][3] = {\n";
    for (int r = 0; r < 3; ++r)
      out += "    {" + f((*alignment)(r, 0)) + ", " + f((*alignment)(r, 1)) + ", " +
             f((*alignment)(r, 2)) + "}" + (r < 2 ? "," : "") + "\n";
    out += "};\n\n";
    out +=
        "/* out = rotation Cinv (raw - b), the field in the accelerometer's calibrated frame; "
        "out may alias raw. */\n";
    out += "static inline void " + prefix + "_apply_aligned(const float raw[3], float out[3]) {\n";
    out += "  float m[3];\n  " + prefix + "_apply(raw, m);\n";
    for (int r = 0; r < 3; ++r) {
      const std::string row = prefix + "_rotation[" + std::to_string(r) + "]";
      out += "  out[" + std::to_string(r) + "] = " + row + "[0] * m[0] + " + row + "[1] * m[1] + " +
             row + "[2] * m[2];\n";
    }
    out += "}\n";
  }
  out += "\n#endif /* " + guard + " */\n";
  return out;
}

std::string alignment_left_out(double angle_deg, const std::string& why) {
  char angle[32];
  std::snprintf(angle, sizeof angle, "%.3f", angle_deg);
  return std::string("The alignment (a turn of ") + angle +
         " deg from the calibrated magnetometer into the accelerometer's calibrated frame) is "
         "left out: " +
         why + "; these parameters are the magnetometer's calibration alone";
}

std::string px4_alignment_reason() {
  return "PX4 has no parameter for it (CAL_MAGn_ROT takes only the enumerated rotations, in "
         "steps of 45 deg; SENS_BOARD_{X,Y,Z}_OFF turns every sensor, the accelerometer too; "
         "CAL_MAGn_{X,Y,Z}ODIAG is symmetric and cannot carry a rotation)";
}

std::vector<std::string> ardupilot_warnings(const ArduPilotParams& p, double field_mgauss,
                                            int instance) {
  const std::string n = instance <= 1 ? "" : std::to_string(instance);
  std::vector<std::string> w;
  // AP_Arming::compass_checks: the corrected field's length within 185..875 mG, and the
  // offsets' length (not each axis) at most COMPASS_OFFS_MAX.
  if (!(field_mgauss >= ardupilot_field_min && field_mgauss <= ardupilot_field_max))
    w.push_back("the corrected field is " + float_text(field_mgauss) +
                " mG; ArduPilot's pre-arm check wants 185..875 mG (give --field-norm at "
                "calibrate time, or check the unit)");
  if (!(p.ofs.norm() <= ardupilot_offsets_max))
    w.push_back("|COMPASS_OFS" + n + "| = " + float_text(p.ofs.norm()) +
                " mG exceeds 1800, COMPASS_OFFS_MAX's default: ArduPilot's pre-arm check "
                "fails unless COMPASS_OFFS_MAX is raised");
  // CompassCalibrator::fit_acceptable: what ArduPilot's own calibrator would not accept.
  for (int i = 0; i < 3; ++i) {
    const std::string a(1, static_cast<char>('X' + i));
    if (!(p.dia(i) > 0.2 && p.dia(i) < 5.0))
      w.push_back("COMPASS_DIA" + n + "_" + a + " = " + float_text(p.dia(i)) +
                  " is outside 0.2..5, what ArduPilot's own calibrator accepts");
    if (!(std::abs(p.odi(i)) < 1.0))
      w.push_back("COMPASS_ODI" + n + "_" + a + " = " + float_text(p.odi(i)) +
                  " is outside -1..1, what ArduPilot's own calibrator accepts");
  }
  return w;
}

std::vector<std::string> px4_warnings(const Px4Params& p, int instance) {
  const std::string n = "CAL_MAG" + std::to_string(instance) + "_";
  const std::string limit = float_text(px4_ignored_change);
  std::vector<std::string> w;
  // Magnetometer::set_offset/set_scale/set_offdiagonal take a value only when it differs
  // from the one in use by more than 0.01 (vector norm); at boot that one is the reset value.
  w.push_back("PX4 ignores a change to " + n + "{X,Y,Z}OFF, " + n + "{X,Y,Z}SCALE or " + n +
              "{X,Y,Z}ODIAG whose norm is " + limit +
              " or less relative to the value in use, not only near the reset values; reboot "
              "after loading these so that every value is taken");
  const auto reset_kept = [&](double change, const std::string& what, const std::string& kept) {
    if (change > 0 && change <= px4_ignored_change)
      w.push_back("even after a reboot PX4 keeps " + kept + ": |" + what +
                  "| = " + float_text(change) + " is " + limit + " or less");
  };
  reset_kept(p.off.norm(), n + "{X,Y,Z}OFF", "offset 0");
  reset_kept((p.scale - Eigen::Vector3d::Ones()).norm(), n + "{X,Y,Z}SCALE - 1", "scale 1");
  reset_kept(p.odiag.norm(), n + "{X,Y,Z}ODIAG", "off-diagonals 0");
  if (!(p.scale.minCoeff() > 0))
    w.push_back("PX4 refuses " + n +
                "{X,Y,Z}SCALE unless all three are positive; the scale in "
                "use stays");
  w.push_back("PX4 applies " + n + "* only to the sensor whose device id is " + n +
              "ID; set it too");
  return w;
}

}  // namespace magarray::tool
