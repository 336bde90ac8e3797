// Export formats (see export.hpp).
#include "export.hpp"

#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>

namespace magarray::tool {

std::optional<double> gauss_per_unit(const std::string& unit) {
  if (unit == "G" || unit == "Gs" || unit == "gauss" || unit == "Gauss") return 1.0;
  if (unit == "mG" || unit == "mGs" || unit == "mgauss" || unit == "milligauss" || unit == "mGauss")
    return 1e-3;
  if (unit == "uT" || unit == "\xC2\xB5T" || unit == "\xCE\xBCT" || unit == "microtesla")
    return 1e-2;
  if (unit == "nT" || unit == "nanotesla") return 1e-5;
  if (unit == "mT" || unit == "millitesla") return 10.0;
  if (unit == "T" || unit == "tesla") return 1e4;
  return std::nullopt;
}

bool symmetric_cinv(const Calibration<double>& cal) {
  return (cal.Cinv - cal.Cinv.transpose()).norm() <= 1e-9 * cal.Cinv.norm();
}

ArduPilotParams to_ardupilot(const Calibration<double>& cal, double k) {
  ArduPilotParams p;
  p.ofs = -k * cal.b;
  p.dia = cal.Cinv.diagonal();
  p.odi = Eigen::Vector3d(cal.Cinv(0, 1), cal.Cinv(0, 2), cal.Cinv(1, 2));
  p.scale = 1.0;
  return p;
}

Eigen::Vector3f ardupilot_correct(const ArduPilotParams& p, const Eigen::Vector3f& raw) {
  // Parameters are float in ArduPilot; the arithmetic is float too.
  const Eigen::Vector3f ofs = p.ofs.cast<float>(), dia = p.dia.cast<float>(),
                        odi = p.odi.cast<float>();
  Eigen::Vector3f mag = raw + ofs;
  mag *= static_cast<float>(p.scale);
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

std::vector<ExportedValue> ardupilot_values(const ArduPilotParams& p, int instance) {
  const std::string n = instance <= 1 ? "" : std::to_string(instance);
  std::vector<ExportedValue> v;
  for (int i = 0; i < 3; ++i)
    v.push_back({"COMPASS_OFS" + n + "_" + axis[i], b_member[i], p.ofs(i)});
  for (int i = 0; i < 3; ++i)
    v.push_back({"COMPASS_DIA" + n + "_" + axis[i], diag_member[i], p.dia(i)});
  for (int i = 0; i < 3; ++i)
    v.push_back({"COMPASS_ODI" + n + "_" + axis[i], offdiag_member[i], p.odi(i)});
  v.push_back({"COMPASS_SCALE" + n, "", p.scale});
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
                                           const std::string& prefix) {
  std::vector<ExportedValue> v;
  for (int i = 0; i < 3; ++i)
    v.push_back({prefix + "_b[" + std::to_string(i) + "]", b_member[i], cal.b(i)});
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c)
      v.push_back({prefix + "_cinv[" + std::to_string(r) + "][" + std::to_string(c) + "]",
                   "/Cinv/" + std::to_string(r) + "/" + std::to_string(c), cal.Cinv(r, c)});
  v.push_back({prefix + "_field_norm", "/field_norm", cal.field_norm});
  return v;
}

std::string format_ardupilot(const ArduPilotParams& p, int instance, const std::string& comment) {
  std::string out = comment_lines(comment, "# ");
  for (const auto& v : ardupilot_values(p, instance))
    out += v.name + "," + float_text(v.value) + "\n";
  return out;
}

std::string format_px4(const Px4Params& p, int instance, const std::string& comment) {
  std::string out = comment_lines(comment, "# ");
  for (const auto& v : px4_values(p, instance))
    out += "param set " + v.name + " " + float_text(v.value) + "\n";
  return out;
}

std::string format_c_header(const Calibration<double>& cal, const std::string& prefix,
                            const std::string& comment) {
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
                    " * for a noise-free sample. Units are those of the raw data.\n */\n";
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
  out += "}\n\n#endif /* " + guard + " */\n";
  return out;
}

std::vector<std::string> ardupilot_warnings(const ArduPilotParams& p, double field_mgauss) {
  // ArduPilot's own calibrator accepts (CompassCalibrator::fit_acceptable): field
  // 150..950 mG, diagonals 0.2..5, |off-diagonals| < 1, |offsets| < COMPASS_OFFS_MAX.
  std::vector<std::string> w;
  if (!(field_mgauss > 150 && field_mgauss < 950))
    w.push_back(
        "the calibrated field is " + float_text(field_mgauss) +
        " mG; ArduPilot expects an Earth field of 150..950 mG (give --field-norm or check the unit)");
  for (int i = 0; i < 3; ++i) {
    if (!(p.dia(i) > 0.2 && p.dia(i) < 5.0))
      w.push_back("COMPASS_DIA_" + std::string(1, static_cast<char>('X' + i)) + " = " +
                  float_text(p.dia(i)) + " is outside ArduPilot's accepted 0.2..5");
    if (!(std::abs(p.odi(i)) < 1.0))
      w.push_back("COMPASS_ODI_" + std::string(1, static_cast<char>('X' + i)) + " = " +
                  float_text(p.odi(i)) + " is outside ArduPilot's accepted -1..1");
  }
  if (p.ofs.cwiseAbs().maxCoeff() >= 1800)
    w.push_back("an offset exceeds 1800 mG: raise COMPASS_OFFS_MAX or ArduPilot will flag it");
  return w;
}

std::vector<std::string> px4_warnings(const Px4Params& p) {
  // Magnetometer::set_offset/set_scale/set_offdiagonal ignore a change of 0.01 or
  // less from the reset values (offset 0, scale identity) when loading parameters.
  std::vector<std::string> w;
  if (p.off.norm() > 0 && p.off.norm() <= 0.01)
    w.push_back("PX4 ignores an offset vector of 0.01 G or less (|OFF| = " +
                float_text(p.off.norm()) + ")");
  if ((p.scale - Eigen::Vector3d::Ones()).norm() > 0 &&
      (p.scale - Eigen::Vector3d::Ones()).norm() <= 0.01)
    w.push_back("PX4 ignores SCALE values within 0.01 of 1");
  if (p.odiag.norm() > 0 && p.odiag.norm() <= 0.01)
    w.push_back(
        "PX4 ignores ODIAG values within 0.01 of 0 (|ODIAG| = " + float_text(p.odiag.norm()) + ")");
  w.push_back(
      "PX4 applies CAL_MAGn_* only to the sensor whose device id is CAL_MAGn_ID; set it too");
  return w;
}

}  // namespace magarray::tool
