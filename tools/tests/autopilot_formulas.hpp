// The autopilots' own corrections, step by step as their sources do them, on parameters read
// back from an exported file as the autopilot stores them (float): the yardstick of the export
// tests.
#pragma once

#include <Eigen/Core>

#include <cfloat>
#include <cmath>
#include <map>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace magarray::tool::test {

/// The five tab-separated fields of a QGroundControl .params line (ParameterManager::
/// readParametersFromStream takes a line that is not a '#' line and has exactly five).
inline std::vector<std::string> tab_fields(const std::string& line) {
  std::vector<std::string> f;
  std::size_t pos = 0;
  for (std::size_t tab; (tab = line.find('\t', pos)) != std::string::npos; pos = tab + 1)
    f.push_back(line.substr(pos, tab - pos));
  f.push_back(line.substr(pos));
  return f;
}

/// The printed text read back as the autopilot stores it (float parameters): "NAME,VALUE",
/// "param set NAME VALUE" or a QGroundControl line.
inline std::map<std::string, double> read_back(const std::string& text) {
  std::map<std::string, double> p;
  std::istringstream in(text);
  for (std::string l; std::getline(in, l);) {
    if (l.empty() || l[0] == '#') continue;
    if (const auto f = tab_fields(l); f.size() == 5) {
      p[f[2]] = static_cast<double>(std::stof(f[3]));
    } else if (l.rfind("param set ", 0) == 0) {
      std::istringstream ls(l.substr(10));
      std::string name, value;
      ls >> name >> value;
      p[name] = static_cast<double>(std::stof(value));
    } else {
      const auto c = l.find(',');
      p[l.substr(0, c)] = static_cast<double>(std::stof(l.substr(c + 1)));
    }
  }
  return p;
}

/// ArduPilot's AP_Compass_Backend::correct_field, step by step, on the parameters of slot
/// `n` ("", "2", "3") as read back, raw in milligauss: an all-zero DIA is the identity;
/// mag += offsets; mag *= scale only if Compass::have_scale_factor (1/1.5..1.5); mag = M mag.
inline Eigen::Vector3f ardupilot_as_its_source(const std::map<std::string, double>& v,
                                               const std::string& n, Eigen::Vector3f mag) {
  const auto f = [&](const std::string& name) { return static_cast<float>(v.at(name)); };
  const auto vec = [&](const std::string& stem) {
    return Eigen::Vector3f(f(stem + n + "_X"), f(stem + n + "_Y"), f(stem + n + "_Z"));
  };
  Eigen::Vector3f dia = vec("COMPASS_DIA");
  const Eigen::Vector3f odi = vec("COMPASS_ODI");
  if (dia.cwiseAbs().maxCoeff() < FLT_EPSILON) dia.setOnes();
  mag += vec("COMPASS_OFS");
  const float scale = f("COMPASS_SCALE" + n);
  if (!(scale < 1.0 / 1.5 || scale > 1.5)) mag *= scale;
  Eigen::Matrix3f mat;
  mat << dia.x(), odi.x(), odi.y(), odi.x(), dia.y(), odi.z(), odi.y(), odi.z(), dia.z();
  return mat * mag;
}

/// ArduPilot's custom rotation `n` (1 or 2) as AP_CustomRotation::init builds it from the
/// parameters read back: Matrix3f::from_euler(radians(roll), radians(pitch), radians(yaw)) in
/// float, Euler 321, written here from its definition as Rz(yaw) Ry(pitch) Rx(roll), each a
/// right-handed turn about the named axis.
inline Eigen::Matrix3f ardupilot_custom_rotation_as_its_source(
    const std::map<std::string, double>& v, int n) {
  const std::string r = "CUSTOM_ROT" + std::to_string(n) + "_";
  const float to_rad = 3.14159265358979323846f / 180.0f;  // AP_Math's DEG_TO_RAD, a float
  const float roll = static_cast<float>(v.at(r + "ROLL")) * to_rad,
              pitch = static_cast<float>(v.at(r + "PITCH")) * to_rad,
              yaw = static_cast<float>(v.at(r + "YAW")) * to_rad;
  Eigen::Matrix3f x, y, z;
  x << 1, 0, 0, 0, std::cos(roll), -std::sin(roll), 0, std::sin(roll), std::cos(roll);
  y << std::cos(pitch), 0, std::sin(pitch), 0, 1, 0, -std::sin(pitch), 0, std::cos(pitch);
  z << std::cos(yaw), -std::sin(yaw), 0, std::sin(yaw), std::cos(yaw), 0, 0, 0, 1;
  return z * y * x;
}

/// ArduPilot's whole path of an external compass in slot `n` ("", "2", "3"), raw in milligauss
/// as the driver hands it over: AP_Compass_Backend::rotate_field with COMPASS_ORIENTn (absent
/// or 0: ROTATION_NONE; 101, 102: ROTATION_CUSTOM_1, _2, v = Q v, which needs
/// CUSTOM_ROT_ENABLE = 1; any other value is not what an export writes and throws), then
/// correct_field as ardupilot_as_its_source.
inline Eigen::Vector3f ardupilot_external_as_its_source(const std::map<std::string, double>& v,
                                                        const std::string& n, Eigen::Vector3f mag) {
  const auto orient = v.find("COMPASS_ORIENT" + n);
  const int rotation = orient == v.end() ? 0 : static_cast<int>(orient->second);
  if (rotation == 101 || rotation == 102) {
    if (v.at("CUSTOM_ROT_ENABLE") != 1) throw std::runtime_error("CUSTOM_ROT_ENABLE is not 1");
    mag = ardupilot_custom_rotation_as_its_source(v, rotation - 100) * mag;
  } else if (rotation != 0) {
    throw std::runtime_error("COMPASS_ORIENT" + n + " = " + std::to_string(rotation));
  }
  return ardupilot_as_its_source(v, n, mag);
}

/// PX4's calibration::Magnetometer of instance `n` after a boot, raw in gauss: Reset()
/// (offset 0, scale identity), then ParametersUpdate()'s set_offset, set_scale and
/// set_offdiagonal, each taking its vector only when it differs from the one in use by more
/// than 0.01 (set_scale also wants three positive values); Correct() before the rotation.
struct Px4Magnetometer {
  Eigen::Vector3f offset = Eigen::Vector3f::Zero();
  Eigen::Matrix3f scale = Eigen::Matrix3f::Identity();

  void load(const std::map<std::string, double>& v, int instance) {
    const std::string n = "CAL_MAG" + std::to_string(instance) + "_";
    const auto vec = [&](const std::string& what) {
      return Eigen::Vector3f(static_cast<float>(v.at(n + "X" + what)),
                             static_cast<float>(v.at(n + "Y" + what)),
                             static_cast<float>(v.at(n + "Z" + what)));
    };
    const Eigen::Vector3f off = vec("OFF"), sc = vec("SCALE"), od = vec("ODIAG");
    if ((offset - off).norm() > 0.01f) offset = off;
    if ((scale.diagonal() - sc).norm() > 0.01f && sc.minCoeff() > 0.f) scale.diagonal() = sc;
    if ((Eigen::Vector3f(scale(0, 1), scale(0, 2), scale(1, 2)) - od).norm() > 0.01f) {
      scale(0, 1) = scale(1, 0) = od(0);
      scale(0, 2) = scale(2, 0) = od(1);
      scale(1, 2) = scale(2, 1) = od(2);
    }
  }
  Eigen::Vector3f correct(const Eigen::Vector3f& raw) const { return scale * (raw - offset); }
};

}  // namespace magarray::tool::test
