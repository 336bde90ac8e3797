// Column detection from a CSV header (see layout.hpp).
#include "layout.hpp"

#include "errors.hpp"

#include <algorithm>
#include <cctype>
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

}  // namespace

std::string Layout::describe(const std::vector<std::string>& header) const {
  if (!array) return header[mag[0][0]] + "," + header[mag[0][1]] + "," + header[mag[0][2]];
  return header[mag.front()[0]] + ".." + header[mag.back()[2]] + " (" + std::to_string(mag.size()) +
         " sensors)";
}

Layout detect_layout(const CsvReader& csv, const std::optional<std::string>& columns) {
  const auto& header = csv.header();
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
    std::string spec = *columns;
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
      if (eq == std::string::npos)
        throw InputError("--columns: " + quote(item) + " is not role=column (e.g. mx=MagX)");
      const std::string r = lower(item.substr(0, eq));
      const std::string name = item.substr(eq + 1);
      const bool known = r == "mx" || r == "my" || r == "mz" || r == "t" || r == "ax" ||
                         r == "ay" || r == "az" || array_role(r).has_value();
      if (!known)
        throw InputError("--columns: unknown role " + quote(r) +
                         " (roles: mx my mz t ax ay az m<i>_x m<i>_y m<i>_z)");
      const auto it = by_name.find(lower(name));
      if (it == by_name.end())
        throw InputError(at_header + ": --columns names column " + quote(name) +
                         ", which the header does not have (header: " + header_list(header) + ")");
      if (const auto prev = role.find(r); prev != role.end())
        throw InputError("--columns: role " + quote(r) + " is given twice (" +
                         quote(header[prev->second]) + " and " + quote(name) + ")");
      for (const auto& [r2, i2] : role)
        if (i2 == it->second)
          throw InputError("--columns: column " + quote(name) + " is given two roles (" +
                           quote(r2) + " and " + quote(r) + ")");
      role[r] = it->second;
      if (comma >= spec.size()) break;
    }
  } else {
    for (const auto& [n, i] : by_name) {
      if (n == "mx" || n == "my" || n == "mz" || n == "t" || n == "ax" || n == "ay" || n == "az" ||
          array_role(n))
        role[n] = i;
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
  return L;
}

}  // namespace magarray::tool
