// The calibration JSON format (see json_io.hpp).
#include "json_io.hpp"

#include "commands.hpp"
#include "errors.hpp"
#include "wmm.hpp"

#include <magarray/calibrate.hpp>
#include <magarray/consistent.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>

#include <sys/stat.h>

#include <charconv>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <limits>
#include <sstream>

namespace magarray::tool {

Json json_of(const Eigen::Matrix3d& M) {
  Json j = Json::array();
  for (int r = 0; r < 3; ++r) j.push_back(Json::array({M(r, 0), M(r, 1), M(r, 2)}));
  return j;
}

Json json_of(const Eigen::Vector3d& v) { return Json::array({v(0), v(1), v(2)}); }

namespace {

[[noreturn]] void bad(const std::string& path, const std::string& pointer,
                      const std::string& what) {
  throw InputError(path + ": " + (pointer.empty() ? "/" : pointer) + ": " + what);
}

double number_at(const Json& j, const std::string& path, const std::string& pointer) {
  if (!j.is_number()) bad(path, pointer, "expected a number, found " + quote(j.dump()));
  const double v = j.get<double>();
  if (!std::isfinite(v)) bad(path, pointer, "expected a finite number");
  return v;
}

/// An integer in [lo, hi]: not a float, not out of range (nlohmann's get<> would
/// truncate or convert with undefined behaviour).
std::int64_t integer_at(const Json& j, const std::string& path, const std::string& pointer,
                        std::int64_t lo, std::int64_t hi) {
  if (j.is_number_unsigned()) {
    const auto v = j.get<std::uint64_t>();
    if (v <= static_cast<std::uint64_t>(hi) && static_cast<std::int64_t>(v) >= lo)
      return static_cast<std::int64_t>(v);
  } else if (j.is_number_integer()) {
    const auto v = j.get<std::int64_t>();
    if (v >= lo && v <= hi) return v;
  } else {
    bad(path, pointer, "expected an integer, found " + quote(j.dump()));
  }
  bad(path, pointer,
      "integer " + j.dump() + " out of range [" + std::to_string(lo) + ", " + std::to_string(hi) +
          "]");
}

std::uint64_t count_at(const Json& j, const std::string& path, const std::string& pointer) {
  return static_cast<std::uint64_t>(
      integer_at(j, path, pointer, 0, std::numeric_limits<std::int64_t>::max()));
}

const Json& member(const Json& j, const char* key, const std::string& path) {
  if (!j.contains(key)) bad(path, "", std::string("missing member \"") + key + "\"");
  return j[key];
}

Json calibration_members(const Calibration<double>& c) {
  Json j;
  j["field_norm"] = c.field_norm;
  j["b"] = json_of(c.b);
  j["R"] = json_of(c.R);
  j["Cinv"] = json_of(c.Cinv);
  return j;
}

Calibration<double> calibration_at(const Json& j, const std::string& path, const std::string& at) {
  Calibration<double> c;
  if (!j.contains("field_norm")) bad(path, at, "missing member \"field_norm\"");
  c.field_norm = number_at(j["field_norm"], path, at + "/field_norm");
  if (!(c.field_norm > 0)) bad(path, at + "/field_norm", "must be positive");
  for (const char* k : {"b", "R", "Cinv"})
    if (!j.contains(k)) bad(path, at, std::string("missing member \"") + k + "\"");
  c.b = json_vector3(j["b"], path, at + "/b");
  c.R = json_matrix3(j["R"], path, at + "/R");
  c.Cinv = json_matrix3(j["Cinv"], path, at + "/Cinv");
  // apply() uses Cinv; R must be the same calibration (R = Cinvᵀ Cinv). Compared at the
  // scale of Cinv's largest entry, so that no product overflows (1e200 squared is inf, and
  // inf compares equal to inf).
  const double s = c.Cinv.cwiseAbs().maxCoeff();
  if (!(s > 0)) bad(path, at + "/Cinv", "must have a positive determinant");
  const Eigen::Matrix3d Cn = c.Cinv / s;
  const Eigen::Matrix3d Rn = (c.R / s) / s;
  if (!Rn.allFinite() || (Cn.transpose() * Cn - Rn).norm() > 1e-6 * Rn.norm())
    bad(path, at + "/Cinv", "does not match R (R must equal Cinvᵀ Cinv)");
  if (!(Cn.determinant() > 0)) bad(path, at + "/Cinv", "must have a positive determinant");
  // R itself must be representable: apply() and the exports use it and F with it.
  if (!(c.R.cwiseAbs().maxCoeff() < std::numeric_limits<double>::max()) ||
      !std::isfinite(c.field_norm * s))
    bad(path, at + "/R", "values beyond double precision's range");
  return c;
}

}  // namespace

Eigen::Matrix3d json_matrix3(const Json& j, const std::string& path, const std::string& pointer) {
  if (!j.is_array() || j.size() != 3)
    bad(path, pointer, "expected 3 rows of 3 numbers (row-major)");
  Eigen::Matrix3d M;
  for (std::size_t r = 0; r < 3; ++r) {
    const std::string p = pointer + "/" + std::to_string(r);
    if (!j[r].is_array() || j[r].size() != 3) bad(path, p, "expected a row of 3 numbers");
    for (std::size_t c = 0; c < 3; ++c)
      M(static_cast<int>(r), static_cast<int>(c)) =
          number_at(j[r][c], path, p + "/" + std::to_string(c));
  }
  return M;
}

Eigen::Vector3d json_vector3(const Json& j, const std::string& path, const std::string& pointer) {
  if (!j.is_array() || j.size() != 3) bad(path, pointer, "expected 3 numbers");
  Eigen::Vector3d v;
  for (std::size_t i = 0; i < 3; ++i)
    v(static_cast<int>(i)) = number_at(j[i], path, pointer + "/" + std::to_string(i));
  return v;
}

namespace {

bool flat_array(const Json& j) {
  if (!j.is_array()) return false;
  for (const auto& e : j)
    if (!(e.is_number() || e.is_null() || e.is_boolean() || e.is_string())) return false;
  return true;
}

/// j as JSON text. A string that is not UTF-8 (a log's name may be any bytes) has each
/// invalid sequence written as U+FFFD: JSON text must be UTF-8.
std::string dump(const Json& j) { return j.dump(-1, ' ', false, Json::error_handler_t::replace); }

void pretty(const Json& j, int indent, std::string& out) {
  const std::string pad(static_cast<std::size_t>(indent + 2), ' ');
  if (j.is_object() && !j.empty()) {
    out += "{\n";
    std::size_t i = 0;
    for (auto it = j.begin(); it != j.end(); ++it, ++i) {
      out += pad + dump(Json(it.key())) + ": ";
      pretty(it.value(), indent + 2, out);
      out += i + 1 < j.size() ? ",\n" : "\n";
    }
    out += std::string(static_cast<std::size_t>(indent), ' ') + "}";
  } else if (j.is_array() && !j.empty() && !flat_array(j)) {
    out += "[\n";
    for (std::size_t i = 0; i < j.size(); ++i) {
      out += pad;
      pretty(j[i], indent + 2, out);
      out += i + 1 < j.size() ? ",\n" : "\n";
    }
    out += std::string(static_cast<std::size_t>(indent), ' ') + "]";
  } else if (j.is_array()) {
    out += "[";
    for (std::size_t i = 0; i < j.size(); ++i) out += (i ? ", " : "") + dump(j[i]);
    out += "]";
  } else {
    out += dump(j);
  }
}

}  // namespace

std::string pretty_json(const Json& j) {
  std::string out;
  pretty(j, 0, out);
  return out + "\n";
}

namespace {

/// "LINE:COL" of byte `stop` in text (1-based).
std::string position(const std::string& text, std::size_t stop) {
  std::size_t line = 1, col = 1;
  for (std::size_t i = 0; i < stop && i < text.size(); ++i) {
    if (text[i] == '\n') {
      ++line;
      col = 1;
    } else {
      ++col;
    }
  }
  return std::to_string(line) + ":" + std::to_string(col);
}

/// Byte offset of the first bracket that opens level max_json_depth + 1, outside strings;
/// npos when the nesting stays within the limit. Run before parsing, so that no deep
/// value reaches the parser or the recursive code that reads its result.
std::size_t too_deep(const std::string& text) {
  std::size_t depth = 0;
  bool in_string = false, escape = false;
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      if (escape)
        escape = false;
      else if (c == '\\')
        escape = true;
      else if (c == '"')
        in_string = false;
    } else if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > max_json_depth) return i;
    } else if ((c == ']' || c == '}') && depth > 0) {
      --depth;
    }
  }
  return std::string::npos;
}

std::string read_json_text(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode))
    throw InputError(path + ": is a directory (expected a JSON file)");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path + ": cannot open file for reading");
  std::string text;
  char buf[1 << 16];
  while (in.read(buf, sizeof buf) || in.gcount() > 0) {
    text.append(buf, static_cast<std::size_t>(in.gcount()));
    if (text.size() > max_json_bytes)
      throw InputError(path + ": larger than " + std::to_string(max_json_bytes >> 20) +
                       " MiB (not a magarray JSON file)");
  }
  if (in.bad()) throw SystemError(path + ": read error");
  return text;
}

}  // namespace

Json parse_json_file(const std::string& path) {
  const std::string text = read_json_text(path);
  if (text.find_first_not_of(" \t\r\n") == std::string::npos)
    throw InputError(path + ": empty file (expected JSON)");
  if (const std::size_t at = too_deep(text); at != std::string::npos)
    throw InputError(path + ":" + position(text, at) + ": JSON nested deeper than " +
                     std::to_string(max_json_depth) + " levels");
  try {
    return Json::parse(text);
  } catch (const nlohmann::json::out_of_range& e) {
    // e.g. a number beyond double's range (406): nlohmann gives no position for it.
    std::string what = e.what();
    if (const auto p = what.find("] "); p != std::string::npos) what = what.substr(p + 2);
    throw InputError(path + ": JSON value out of range (" + what + ")");
  } catch (const nlohmann::json::parse_error& e) {
    // e.byte is 1-based: the position where parsing stopped.
    const std::size_t stop = e.byte > 0 ? std::min<std::size_t>(e.byte - 1, text.size()) : 0;
    const std::size_t from = stop >= 10 ? stop - 10 : 0;
    std::string what = e.what();
    // nlohmann's message: "[json.exception.parse_error.101] parse error at line 1, column 5: ..."
    if (const auto p = what.find(": "); p != std::string::npos) what = what.substr(p + 2);
    throw InputError(path + ":" + position(text, stop) + ": JSON syntax error near " +
                     quote(text.substr(from, 20)) + " (" + what + ")");
  }
}

std::string number_text(double v) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, r.ptr);
}

void count_rejections(const magarray::CalibrateSummary<double>& s,
                      std::map<std::string, std::uint64_t>& by_reason) {
  const Rejections& r = s.rejections;
  const std::pair<const char*, std::uint64_t> counts[] = {
      {"non-finite sample", r.non_finite},
      {"sample out of sensor range", r.out_of_range},
      {"outlier (the filter's gate)", r.outlier},
      {"pinned at the converter limit", s.pinned},
      {"outlier (robust pass)", s.robust_outliers}};
  for (const auto& [what, n] : counts)
    if (n > 0) by_reason[std::string("estimator: ") + what] += n;
}

Json to_json(const CalibrationFile& c) {
  Json j;
  j["format"] = calibration_format_name;
  j["version"] = c.version;
  j["method"] = c.method;
  j["unit"] = c.unit;
  j["field_norm"] = c.cal.field_norm;
  j["field_norm_source"] = c.field_norm_source;
  j["b"] = json_of(c.cal.b);
  j["R"] = json_of(c.cal.R);
  j["Cinv"] = json_of(c.cal.Cinv);
  if (c.log_axes) {
    j["log_axes"] = axes_text(c.log_axes->map);
    if (!c.log_axes->name.empty()) j["log_frame"] = c.log_axes->name;
  }
  j["noise_sigma"] = c.noise_sigma ? Json(*c.noise_sigma) : Json(nullptr);
  j["noise_sigma_source"] = c.noise_sigma_source;
  if (c.noise_sigma_axes) j["noise_sigma_axes"] = json_of(*c.noise_sigma_axes);
  if (c.noise_covariance) j["noise_covariance"] = json_of(*c.noise_covariance);
  if (c.location) {
    const FieldModelAt& l = *c.location;
    j["location"] = {{"model", l.model},
                     {"latitude_deg", l.latitude_deg},
                     {"longitude_deg", l.longitude_deg},
                     {"altitude_m", l.altitude_m},
                     {"date", l.date},
                     {"field_norm_nT", l.field_norm_nT},
                     {"inclination_deg", l.inclination_deg},
                     {"declination_deg", l.declination_deg}};
  }
  if (c.accelerometer) {
    const AccelerometerBlock& a = *c.accelerometer;
    Json e = calibration_members(a.cal);
    e["unit"] = "g";
    e["noise_sigma"] = a.noise_sigma;
    e["samples"] = a.samples;
    j["accelerometer"] = e;
  }
  if (c.alignment) {
    const AlignmentBlock& a = *c.alignment;
    j["alignment"] = {{"method", a.method},
                      {"rotation", json_of(a.rotation)},
                      {"angle_deg", a.angle_deg},
                      {"angle_std_deg", a.angle_std_deg},
                      {"dip_deg", a.dip_deg},
                      {"dip_std_deg", a.dip_std_deg},
                      {"rotation_covariance", json_of(a.rotation_covariance)},
                      {"pairs", a.pairs},
                      {"ambiguous", a.ambiguous}};
    if (a.parameter_covariance) {
      Json rows = Json::array();
      for (int r = 0; r < 22; ++r) {
        Json row = Json::array();
        for (int col = 0; col < 22; ++col) row.push_back((*a.parameter_covariance)(r, col));
        rows.push_back(row);
      }
      j["alignment"]["parameter_covariance"] = rows;
    }
  }
  j["sensors"] = c.sensors;
  Json s;
  s["rows"] = c.rows;
  s["used"] = c.used;
  s["rejected"] = c.rejected;
  Json reasons = Json::object();
  for (const auto& [k, v] : c.rejected_by_reason) reasons[k] = v;
  s["rejected_by_reason"] = reasons;
  j["samples"] = s;
  if (c.quality) {
    const Quality& q = *c.quality;
    Json jq;
    jq["magnitude_rel_std"] = q.magnitude_rel_std;
    if (q.fitness) {
      jq["fitness"] = *q.fitness;
      jq["fitness_unit"] = q.fitness_unit;
    }
    jq["direction_coverage"] = q.direction_coverage;
    jq["direction_bins"] = q.direction_bins;
    jq["fit_condition"] = q.fit_condition;
    if (q.field_gravity_cos_std) {
      jq["field_gravity_cos_mean"] = *q.field_gravity_cos_mean;
      jq["field_gravity_cos_std"] = *q.field_gravity_cos_std;
      jq["field_gravity_samples"] = q.field_gravity_samples;
    }
    j["quality"] = jq;
  }
  if (!c.per_sensor.empty()) {
    Json arr = Json::array();
    for (const auto& s2 : c.per_sensor) {
      Json e;
      e["index"] = s2.index;
      const Json members = calibration_members(s2.cal);
      for (auto& [k, v] : members.items()) e[k] = v;
      arr.push_back(e);
    }
    j["per_sensor"] = arr;
  }
  if (!c.input.empty()) j["input"] = c.input;
  for (auto& [k, v] : c.extra.items()) j[k] = v;
  return j;
}

namespace {
CalibrationFile calibration_from_json_unchecked(const Json& j, const std::string& path) {
  if (!j.is_object()) bad(path, "", "expected a JSON object (a magarray calibration)");
  const Json& fmt = member(j, "format", path);
  if (!fmt.is_string() || fmt.get<std::string>() != calibration_format_name)
    bad(path, "/format", std::string("expected \"") + calibration_format_name + "\"");
  const Json& ver = member(j, "version", path);
  CalibrationFile c;
  c.version =
      static_cast<int>(integer_at(ver, path, "/version", 0, std::numeric_limits<int>::max()));
  if (c.version != calibration_format_version)
    bad(path, "/version",
        "format version " + std::to_string(c.version) +
            " is not supported (this program reads version " +
            std::to_string(calibration_format_version) + ")");
  const Json& method = member(j, "method", path);
  if (!method.is_string()) bad(path, "/method", "expected a string");
  c.method = method.get<std::string>();
  if (j.contains("unit") && j["unit"].is_string()) c.unit = j["unit"].get<std::string>();
  if (j.contains("field_norm_source") && j["field_norm_source"].is_string())
    c.field_norm_source = j["field_norm_source"].get<std::string>();
  c.cal = calibration_at(j, path, "");
  if (j.contains("log_axes")) {
    if (!j["log_axes"].is_string()) bad(path, "/log_axes", "expected a string such as \"y,x,-z\"");
    Axes a{parse_axes(j["log_axes"].get<std::string>(), path + ": /log_axes"), ""};
    if (j.contains("log_frame")) {
      if (!j["log_frame"].is_string()) bad(path, "/log_frame", "expected a string such as \"FRD\"");
      const Axes named = parse_frame(j["log_frame"].get<std::string>(), path + ": /log_frame");
      if (named.map != a.map)
        bad(path, "/log_frame",
            named.name + " is " + axes_text(named.map) + ", not /log_axes " + axes_text(a.map));
      a.name = named.name;
    }
    c.log_axes = a;
  } else if (j.contains("log_frame")) {
    bad(path, "/log_frame", "given without /log_axes");
  }
  if (j.contains("noise_sigma") && !j["noise_sigma"].is_null())
    c.noise_sigma = number_at(j["noise_sigma"], path, "/noise_sigma");
  if (j.contains("noise_sigma_axes")) {
    const Eigen::Vector3d v = json_vector3(j["noise_sigma_axes"], path, "/noise_sigma_axes");
    if (!(v.minCoeff() >= 0)) bad(path, "/noise_sigma_axes", "a sigma is negative");
    c.noise_sigma_axes = v;
  }
  if (j.contains("noise_covariance")) {
    const Eigen::Matrix3d v = json_matrix3(j["noise_covariance"], path, "/noise_covariance");
    if (!magarray::detail::is_covariance(v))
      bad(path, "/noise_covariance", "not a symmetric positive semi-definite matrix");
    // Both are written from one estimate: the sigmas are the diagonal's roots.
    if (c.noise_sigma_axes &&
        !(((*c.noise_sigma_axes).cwiseAbs2() - v.diagonal()).cwiseAbs().maxCoeff() <=
          1e-9 * v.diagonal().maxCoeff()))
      bad(path, "/noise_covariance", "its diagonal does not match /noise_sigma_axes squared");
    c.noise_covariance = v;
  }
  if (j.contains("noise_sigma_source") && j["noise_sigma_source"].is_string())
    c.noise_sigma_source = j["noise_sigma_source"].get<std::string>();
  if (j.contains("sensors"))
    c.sensors = static_cast<int>(integer_at(j["sensors"], path, "/sensors", 1, 1 << 20));
  if (j.contains("samples") && j["samples"].is_object()) {
    const Json& s = j["samples"];
    if (s.contains("rows")) c.rows = count_at(s["rows"], path, "/samples/rows");
    if (s.contains("used")) c.used = count_at(s["used"], path, "/samples/used");
    if (s.contains("rejected")) c.rejected = count_at(s["rejected"], path, "/samples/rejected");
    if (s.contains("rejected_by_reason") && s["rejected_by_reason"].is_object())
      for (auto& [k, v] : s["rejected_by_reason"].items())
        c.rejected_by_reason[k] = count_at(v, path, "/samples/rejected_by_reason/" + k);
  }
  if (j.contains("quality") && j["quality"].is_object()) {
    const Json& q = j["quality"];
    Quality Q;
    if (q.contains("magnitude_rel_std"))
      Q.magnitude_rel_std = number_at(q["magnitude_rel_std"], path, "/quality/magnitude_rel_std");
    if (q.contains("fitness")) {
      Q.fitness = number_at(q["fitness"], path, "/quality/fitness");
      if (q.contains("fitness_unit")) {
        if (!q["fitness_unit"].is_string()) bad(path, "/quality/fitness_unit", "expected a string");
        Q.fitness_unit = q["fitness_unit"].get<std::string>();
      }
    }
    if (q.contains("direction_coverage"))
      Q.direction_coverage =
          number_at(q["direction_coverage"], path, "/quality/direction_coverage");
    if (q.contains("direction_bins"))
      Q.direction_bins = static_cast<int>(
          integer_at(q["direction_bins"], path, "/quality/direction_bins", 0, 1 << 20));
    if (q.contains("fit_condition"))
      Q.fit_condition = number_at(q["fit_condition"], path, "/quality/fit_condition");
    if (q.contains("field_gravity_cos_std")) {
      Q.field_gravity_cos_std =
          number_at(q["field_gravity_cos_std"], path, "/quality/field_gravity_cos_std");
      if (!q.contains("field_gravity_cos_mean"))
        bad(path, "/quality",
            "missing member \"field_gravity_cos_mean\" (given with field_gravity_cos_std)");
      Q.field_gravity_cos_mean =
          number_at(q["field_gravity_cos_mean"], path, "/quality/field_gravity_cos_mean");
      if (q.contains("field_gravity_samples"))
        Q.field_gravity_samples =
            count_at(q["field_gravity_samples"], path, "/quality/field_gravity_samples");
    }
    c.quality = Q;
  }
  if (j.contains("per_sensor")) {
    if (!j["per_sensor"].is_array()) bad(path, "/per_sensor", "expected an array");
    for (std::size_t i = 0; i < j["per_sensor"].size(); ++i) {
      const std::string at = "/per_sensor/" + std::to_string(i);
      const Json& e = j["per_sensor"][i];
      if (!e.is_object()) bad(path, at, "expected an object");
      SensorCalibration s;
      s.index = e.contains("index")
                    ? static_cast<int>(integer_at(e["index"], path, at + "/index", 0, 1 << 20))
                    : static_cast<int>(i);
      s.cal = calibration_at(e, path, at);
      c.per_sensor.push_back(s);
    }
  }
  if (j.contains("location")) {
    const Json& e = j["location"];
    if (!e.is_object()) bad(path, "/location", "expected an object");
    FieldModelAt l;
    const auto at_key = [&](const char* key) -> const Json& {
      if (!e.contains(key)) bad(path, "/location", std::string("missing member \"") + key + "\"");
      return e[key];
    };
    const auto text = [&](const char* key) {
      const Json& v = at_key(key);
      if (!v.is_string()) bad(path, std::string("/location/") + key, "expected a string");
      return v.get<std::string>();
    };
    const auto in_range = [&](const char* key, double lo, double hi) {
      const std::string at = std::string("/location/") + key;
      const double v = number_at(at_key(key), path, at);
      if (!(v >= lo && v <= hi))
        bad(path, at, "out of range [" + number_text(lo) + ", " + number_text(hi) + "]");
      return v;
    };
    l.model = text("model");
    l.date = text("date");
    (void)decimal_year(l.date, path + ": /location/date");
    l.latitude_deg = in_range("latitude_deg", -90, 90);
    l.longitude_deg = in_range("longitude_deg", -180, 360);
    l.altitude_m = in_range("altitude_m", -1000, 850000);
    l.field_norm_nT = in_range("field_norm_nT", 1, 1e6);
    l.inclination_deg = in_range("inclination_deg", -90, 90);
    l.declination_deg = in_range("declination_deg", -180, 180);
    c.location = l;
  }
  if (j.contains("accelerometer")) {
    const Json& e = j["accelerometer"];
    if (!e.is_object()) bad(path, "/accelerometer", "expected an object");
    AccelerometerBlock a;
    a.cal = calibration_at(e, path, "/accelerometer");
    if (a.cal.field_norm != 1.0)
      bad(path, "/accelerometer/field_norm", "must be 1 (the specific force in g)");
    if (!e.contains("unit") || !e["unit"].is_string() || e["unit"].get<std::string>() != "g")
      bad(path, "/accelerometer/unit", "must be \"g\"");
    if (e.contains("noise_sigma")) {
      a.noise_sigma = number_at(e["noise_sigma"], path, "/accelerometer/noise_sigma");
      if (!(a.noise_sigma >= 0)) bad(path, "/accelerometer/noise_sigma", "must not be negative");
    }
    if (e.contains("samples")) a.samples = count_at(e["samples"], path, "/accelerometer/samples");
    c.accelerometer = a;
  }
  if (j.contains("alignment")) {
    const Json& e = j["alignment"];
    if (!e.is_object()) bad(path, "/alignment", "expected an object");
    if (!c.accelerometer)
      bad(path, "/alignment",
          "given without /accelerometer (the rotation maps into its calibrated frame)");
    const auto at_key = [&](const char* key) -> const Json& {
      if (!e.contains(key)) bad(path, "/alignment", std::string("missing member \"") + key + "\"");
      return e[key];
    };
    AlignmentBlock a;
    const Json& m = at_key("method");
    if (!m.is_string()) bad(path, "/alignment/method", "expected a string");
    a.method = m.get<std::string>();
    a.rotation = json_matrix3(at_key("rotation"), path, "/alignment/rotation");
    // A proper rotation, to the printed digits (17 significant digits are written).
    if (!((a.rotation.transpose() * a.rotation - Eigen::Matrix3d::Identity()).norm() <= 1e-9) ||
        !(a.rotation.determinant() > 0))
      bad(path, "/alignment/rotation", "not a proper rotation (orthonormal, determinant +1)");
    const double angle = Eigen::AngleAxisd(a.rotation).angle() * 180 / 3.14159265358979323846;
    a.angle_deg = number_at(at_key("angle_deg"), path, "/alignment/angle_deg");
    if (!(std::abs(a.angle_deg - angle) <= 1e-6))
      bad(path, "/alignment/angle_deg", "is not the rotation's angle (" + number_text(angle) + ")");
    a.dip_deg = number_at(at_key("dip_deg"), path, "/alignment/dip_deg");
    if (!(a.dip_deg >= -90 && a.dip_deg <= 90))
      bad(path, "/alignment/dip_deg", "out of range [-90, 90]");
    const auto non_negative = [&](const char* key) {
      const std::string at = std::string("/alignment/") + key;
      const double v = number_at(at_key(key), path, at);
      if (!(v >= 0)) bad(path, at, "must not be negative");
      return v;
    };
    a.dip_std_deg = non_negative("dip_std_deg");
    if (e.contains("angle_std_deg")) a.angle_std_deg = non_negative("angle_std_deg");
    if (e.contains("rotation_covariance")) {
      a.rotation_covariance =
          json_matrix3(e["rotation_covariance"], path, "/alignment/rotation_covariance");
      if (!magarray::detail::is_covariance(a.rotation_covariance))
        bad(path, "/alignment/rotation_covariance",
            "not a symmetric positive semi-definite matrix");
    }
    if (e.contains("parameter_covariance")) {
      // 22 rows of 22 numbers, symmetric (to the printed digits), the diagonal not negative.
      const std::string at = "/alignment/parameter_covariance";
      const Json& pc = e["parameter_covariance"];
      if (!pc.is_array() || pc.size() != 22) bad(path, at, "expected 22 rows of 22 numbers");
      Eigen::Matrix<double, 22, 22> P;
      for (std::size_t r = 0; r < 22; ++r) {
        const std::string row = at + "/" + std::to_string(r);
        if (!pc[r].is_array() || pc[r].size() != 22) bad(path, row, "expected a row of 22 numbers");
        for (std::size_t col = 0; col < 22; ++col)
          P(static_cast<int>(r), static_cast<int>(col)) =
              number_at(pc[r][col], path, row + "/" + std::to_string(col));
      }
      // Positive semi-definite to rounding: LDLT's D (pivoted) not below −1e-9 of the largest
      // entry; an indefinite matrix would give a negative variance.
      const double scale = P.cwiseAbs().maxCoeff();
      const Eigen::LDLT<Eigen::Matrix<double, 22, 22>> ldlt(0.5 * (P + P.transpose()));
      if (!((P - P.transpose()).cwiseAbs().maxCoeff() <= 1e-9 * scale) ||
          !(P.diagonal().minCoeff() >= 0) || ldlt.info() != Eigen::Success ||
          !(ldlt.vectorD().minCoeff() >= -1e-9 * scale))
        bad(path, at, "not a covariance (symmetric positive semi-definite)");
      a.parameter_covariance = P;
    }
    if (e.contains("pairs")) a.pairs = count_at(e["pairs"], path, "/alignment/pairs");
    if (e.contains("ambiguous")) {
      if (!e["ambiguous"].is_boolean()) bad(path, "/alignment/ambiguous", "expected true or false");
      a.ambiguous = e["ambiguous"].get<bool>();
    }
    c.alignment = a;
  }
  if (j.contains("input") && j["input"].is_object()) c.input = j["input"];
  static const char* known[] = {"format",
                                "version",
                                "method",
                                "unit",
                                "field_norm",
                                "field_norm_source",
                                "b",
                                "R",
                                "Cinv",
                                "noise_sigma",
                                "noise_sigma_axes",
                                "noise_covariance",
                                "noise_sigma_source",
                                "location",
                                "accelerometer",
                                "alignment",
                                "sensors",
                                "samples",
                                "quality",
                                "per_sensor",
                                "input",
                                "log_axes",
                                "log_frame"};
  for (auto& [k, v] : j.items()) {
    bool is_known = false;
    for (const char* n : known) is_known = is_known || k == n;
    if (!is_known) c.extra[k] = v;
  }
  return c;
}

}  // namespace

CalibrationFile calibration_from_json(const Json& j, const std::string& path) {
  try {
    return calibration_from_json_unchecked(j, path);
  } catch (const nlohmann::json::exception& e) {
    throw InputError(path + ": malformed calibration (" + std::string(e.what()) + ")");
  }
}

CalibrationFile read_calibration(const std::string& path) {
  return calibration_from_json(parse_json_file(path), path);
}

}  // namespace magarray::tool
