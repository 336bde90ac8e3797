// Column detection from a CSV header (see layout.hpp).
#include "layout.hpp"

#include "errors.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cstdio>
#include <limits>
#include <map>

namespace magarray::tool {

namespace {

std::string lower(std::string s) {
  for (auto& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

/// "m12_y" -> (12, 1); anything else -> nullopt.
std::optional<std::pair<int, int>> array_role(const std::string& name) {
  if (name.size() < 4 || name[0] != 'm') return std::nullopt;
  const auto us = name.find('_');
  if (us == std::string::npos || us < 2 || us + 2 != name.size()) return std::nullopt;
  const std::string digits = name.substr(1, us - 1);
  if (digits.size() > 3 || !std::all_of(digits.begin(), digits.end(), [](char c) {
        return std::isdigit(static_cast<unsigned char>(c)) != 0;
      }))
    return std::nullopt;
  const char axis = name[us + 1];
  if (axis != 'x' && axis != 'y' && axis != 'z') return std::nullopt;
  return std::make_pair(std::stoi(digits), axis - 'x');
}

std::string header_list(const std::vector<std::string>& h) {
  std::string s;
  for (std::size_t i = 0; i < h.size(); ++i) s += (i ? "," : "") + h[i];
  return quote(s, 80);
}

bool known_role(const std::string& r) {
  return r == "mx" || r == "my" || r == "mz" || r == "t" || r == "ax" || r == "ay" || r == "az" ||
         r == "gx" || r == "gy" || r == "gz" || array_role(r).has_value();
}

bool all_digits(const std::string& s) {
  return !s.empty() && std::all_of(s.begin(), s.end(), [](char c) {
    return std::isdigit(static_cast<unsigned char>(c)) != 0;
  });
}

}  // namespace

ColumnMap parse_column_map(const std::string& spec) {
  ColumnMap map;
  std::string named_item, positional_item;  // the first of each, for the mixing message
  std::size_t bare = 0;
  std::size_t pos = 0;
  while (pos <= spec.size()) {
    const std::size_t comma = std::min(spec.find(',', pos), spec.size());
    const std::string item = spec.substr(pos, comma - pos);
    pos = comma + 1;
    if (item.empty()) {
      if (comma >= spec.size()) break;
      continue;
    }
    const auto eq = item.find('=');
    std::string r, value;
    if (eq == std::string::npos) {
      // A bare position list is mx,my,mz in order, as `cut -f 2,3,4` would list them.
      if (!all_digits(item))
        throw InputError("--columns: " + quote(item) +
                         " is not role=column (e.g. mx=MagX) nor a position (e.g. 2,3,4)");
      static const char* const axes[3] = {"mx", "my", "mz"};
      if (bare == 3)
        throw InputError("--columns: more than 3 bare positions in " + quote(spec) +
                         " (a bare list gives mx,my,mz; name other roles, e.g. t=1,ax=5)");
      r = axes[bare++];
      value = item;
    } else {
      r = lower(item.substr(0, eq));
      value = item.substr(eq + 1);
      if (!known_role(r))
        throw InputError("--columns: unknown role " + quote(r) +
                         " (roles: mx my mz t ax ay az gx gy gz m<i>_x m<i>_y m<i>_z)");
    }
    ColumnMap::Item it{r, value, 0};
    if (all_digits(value)) {
      if (positional_item.empty()) positional_item = item;
      unsigned long long p = 0;
      const auto res = std::from_chars(value.data(), value.data() + value.size(), p);
      it.position = res.ec == std::errc() && p < (1ULL << 32)
                        ? static_cast<std::size_t>(p)
                        : std::numeric_limits<std::size_t>::max();
      if (it.position == 0)
        throw InputError("--columns: position 0 in " + quote(item) +
                         ": positions count from 1, as in cut and awk");
    } else if (named_item.empty()) {
      named_item = item;
    }
    if (!named_item.empty() && !positional_item.empty())
      throw InputError("--columns: " + quote(spec) + " mixes column names (" + quote(named_item) +
                       ") and positions (" + quote(positional_item) +
                       "); positions (e.g. 2,3,4 or mx=2,my=3,mz=4) are for a file with no header");
    for (const auto& prev : map.items)
      if (prev.role == r)
        throw InputError("--columns: role " + quote(r) + " is given twice (" + quote(prev.name) +
                         " and " + quote(value) + ")");
    map.items.push_back(it);
    if (comma >= spec.size()) break;
  }
  map.positional = !positional_item.empty();
  if (map.positional && bare != 0 && bare != 3)
    throw InputError("--columns: a bare position list gives mx,my,mz: 3 positions, not " +
                     std::to_string(bare) + " (e.g. --columns 2,3,4)");
  return map;
}

bool positional_columns(const std::optional<std::string>& columns) {
  return columns && parse_column_map(*columns).positional;
}

std::optional<std::string> calibrated_export_warning(const CsvReader& csv) {
  if (csv.headerless()) return std::nullopt;
  const auto& header = csv.header();
  bool ofs = false;  // ArduPilot's MAG message logs OfsX beside MagX
  for (const auto& h : header)
    if (lower(h) == "ofsx" || lower(h).find(".ofsx") != std::string::npos) ofs = true;
  for (std::size_t i = 0; i < header.size(); ++i) {
    const std::string n = lower(header[i]);
    const char* what = nullptr;
    // MAG.MagX, MAG2.MagX, MAG[0].MagX, MAG_MagX; a bare MagX only beside OfsX.
    if (n.size() >= 4 && n.compare(n.size() - 4, 3, "mag") == 0 &&
        (n.back() == 'x' || n.back() == 'y' || n.back() == 'z')) {
      const std::string prefix = n.substr(0, n.size() - 4);
      const bool message = prefix.size() >= 4 && prefix.compare(0, 3, "mag") == 0 &&
                           (prefix.back() == '.' || prefix.back() == '_');
      if (message || (prefix.empty() && ofs)) what = "ArduPilot's MAG.MagX";
    }
    // vehicle_magnetometer's (and the older sensor_combined's) magnetometer_ga[0..2].
    if (n.find("magnetometer_ga") != std::string::npos) what = "PX4's magnetometer_ga";
    if (!what) continue;
    return csv.path() + ":" + std::to_string(csv.header_line()) + ":" +
           std::to_string(csv.header_column(i)) + ": column " + quote(header[i]) + " looks like " +
           what +
           ", which the autopilot has already calibrated; calibration needs raw sensor "
           "values, e.g. ArduPilot's MAG.MagX minus its offsets, or PX4's sensor_mag";
  }
  return std::nullopt;
}

std::string Layout::describe(const std::vector<std::string>& header) const {
  if (!array) return header[mag[0][0]] + "," + header[mag[0][1]] + "," + header[mag[0][2]];
  return header[mag.front()[0]] + ".." + header[mag.back()[2]] + " (" + std::to_string(mag.size()) +
         " sensors)";
}

Layout detect_layout(const CsvReader& csv, const std::optional<std::string>& columns) {
  const auto& header = csv.header();
  if (const auto w = calibrated_export_warning(csv))
    std::fprintf(stderr, "magarray: warning: %s\n", w->c_str());
  const std::string at_header = csv.path() + ":" + std::to_string(csv.header_line());
  // role name -> field index
  std::map<std::string, std::size_t> role;
  std::map<std::string, std::size_t> by_name;
  for (std::size_t i = 0; i < header.size(); ++i) {
    const std::string n = lower(header[i]);
    if (by_name.count(n))
      throw InputError(at_header + ":" + std::to_string(csv.header_column(i)) +
                       ": duplicate column name " + quote(header[i]));
    by_name[n] = i;
  }

  if (columns) {
    // Explicit mapping: every role named, nothing detected.
    const ColumnMap map = parse_column_map(*columns);
    if (map.positional != csv.headerless())
      throw InputError("--columns: a " + std::string(map.positional ? "positional" : "named") +
                       " map needs a file opened " +
                       (map.positional ? "without a header" : "with a header"));
    for (const auto& [r, name, position] : map.items) {
      std::size_t field = 0;
      if (map.positional) {
        if (position > header.size())
          throw InputError(at_header + ":" + std::to_string(csv.text().size() + 1) +
                           ": --columns gives " + r + " position " + std::to_string(position) +
                           ", beyond the " + std::to_string(header.size()) +
                           " fields of the first line " + quote(std::string(csv.text()), 60));
        field = position - 1;
      } else {
        const auto it = by_name.find(lower(name));
        if (it == by_name.end())
          throw InputError(at_header + ": --columns names column " + quote(name) +
                           ", which the header does not have (header: " + header_list(header) +
                           ")");
        field = it->second;
      }
      for (const auto& [r2, i2] : role)
        if (i2 == field)
          throw InputError("--columns: column " +
                           quote(map.positional ? std::to_string(position) : name) +
                           " is given two roles (" + quote(r2) + " and " + quote(r) + ")");
      role[r] = field;
    }
  } else {
    for (const auto& [n, i] : by_name) {
      if (known_role(n)) role[n] = i;
    }
  }

  Layout L;
  const bool single = role.count("mx") || role.count("my") || role.count("mz");
  std::map<int, std::array<std::optional<std::size_t>, 3>> sensors;
  for (const auto& [r, i] : role) {
    const auto a = array_role(r);
    if (!a) continue;
    auto& slot = sensors[a->first][static_cast<std::size_t>(a->second)];
    // m1_x and m01_x name one axis of one sensor: taking either would drop the other.
    if (slot)
      throw InputError(at_header + ":" + std::to_string(csv.header_column(std::max(*slot, i))) +
                       ": columns " + quote(header[std::min(*slot, i)]) + " and " +
                       quote(header[std::max(*slot, i)]) + " both name axis " +
                       static_cast<char>('x' + a->second) + " of sensor " +
                       std::to_string(a->first) + "; rename one, or choose with --columns");
    slot = i;
  }

  const std::string expect = " (expected mx,my,mz or m<i>_x,m<i>_y,m<i>_z for i = 0..N-1)";
  if (single && !sensors.empty())
    throw InputError(at_header +
                     ":1: the header has both mx/my/mz and m<i>_ columns; choose with "
                     "--columns (header: " +
                     header_list(header) + ")");
  if (single) {
    std::array<std::size_t, 3> t{};
    const char* axes[3] = {"mx", "my", "mz"};
    for (int a = 0; a < 3; ++a) {
      const auto it = role.find(axes[a]);
      if (it == role.end())
        throw InputError(at_header + ":1: the header has no complete magnetometer triple: " +
                         axes[a] + " is missing (header: " + header_list(header) + ")" + expect);
      t[static_cast<std::size_t>(a)] = it->second;
    }
    L.mag.push_back(t);
  } else if (!sensors.empty()) {
    L.array = true;
    int expected_index = 0;
    for (const auto& [i, axes] : sensors) {
      if (i != expected_index)
        throw InputError(at_header + ":1: array sensors must be numbered 0..N-1: sensor " +
                         std::to_string(expected_index) + " is missing before " +
                         quote("m" + std::to_string(i) + "_x") +
                         " (header: " + header_list(header) + ")");
      std::array<std::size_t, 3> t{};
      for (int a = 0; a < 3; ++a) {
        if (!axes[static_cast<std::size_t>(a)])
          throw InputError(at_header + ":1: the header has no complete triple for sensor " +
                           std::to_string(i) + ": " +
                           quote("m" + std::to_string(i) + "_" + static_cast<char>('x' + a)) +
                           " is missing (header: " + header_list(header) + ")");
        t[static_cast<std::size_t>(a)] = *axes[static_cast<std::size_t>(a)];
      }
      L.mag.push_back(t);
      ++expected_index;
    }
    if (L.sensors() > max_sensors)
      throw InputError(at_header + ":1: " + std::to_string(L.sensors()) +
                       " sensors in the header; at most " + std::to_string(max_sensors) +
                       " are supported");
  } else {
    throw InputError(at_header + ":1: the header has no complete magnetometer triple (header: " +
                     header_list(header) + ")" + expect);
  }
  if (const auto it = role.find("t"); it != role.end()) L.t = it->second;
  const bool any_acc = role.count("ax") || role.count("ay") || role.count("az");
  if (any_acc) {
    if (role.count("ax") && role.count("ay") && role.count("az"))
      L.acc = std::array<std::size_t, 3>{role["ax"], role["ay"], role["az"]};
    else
      throw InputError(at_header +
                       ":1: the header has an incomplete accelerometer triple "
                       "(ax,ay,az; header: " +
                       header_list(header) + ")");
  }
  if (role.count("gx") || role.count("gy") || role.count("gz")) {
    if (role.count("gx") && role.count("gy") && role.count("gz"))
      L.gyro = std::array<std::size_t, 3>{role["gx"], role["gy"], role["gz"]};
    else
      L.gyro_incomplete = at_header +
                          ":1: the header has an incomplete gyroscope triple (gx,gy,gz; "
                          "header: " +
                          header_list(header) + ")";
  }
  return L;
}

}  // namespace magarray::tool
