// Axis maps as text (see axes_text.hpp).
#include "axes_text.hpp"

#include "errors.hpp"

#include <array>
#include <cctype>

namespace magarray::tool {

namespace {

constexpr AxisConvention conventions[] = {AxisConvention::rfu, AxisConvention::enu,
                                          AxisConvention::frd, AxisConvention::ned,
                                          AxisConvention::flu};

std::string trimmed(const std::string& s) {
  std::size_t a = 0, b = s.size();
  while (a < b && std::isspace(static_cast<unsigned char>(s[a]))) ++a;
  while (b > a && std::isspace(static_cast<unsigned char>(s[b - 1]))) --b;
  return s.substr(a, b - a);
}

}  // namespace

std::string axes_text(const AxisMap& map) {
  std::string s;
  for (std::size_t k = 0; k < 3; ++k) {
    if (k) s += ',';
    if (map.sign[k] < 0) s += '-';
    s += static_cast<char>('x' + map.index[k]);
  }
  return s;
}

AxisMap parse_axes(const std::string& text, const std::string& what) {
  const std::string usage = what + ": " + quote(text) +
                            " is not an axis map: give the log's axis for the board's x "
                            "(right), y (forward) and z (up), e.g. y,x,-z for an FRD log";
  std::array<int, 3> source{{0, 0, 0}};
  std::size_t k = 0, at = 0;
  while (true) {
    const std::size_t comma = text.find(',', at);
    const std::string item =
        trimmed(text.substr(at, comma == std::string::npos ? std::string::npos : comma - at));
    if (k == 3) throw InputError(usage + " (more than three axes)");
    int sign = 1;
    std::size_t i = 0;
    if (i < item.size() && (item[i] == '-' || item[i] == '+')) sign = item[i++] == '-' ? -1 : 1;
    const char c =
        i < item.size() ? static_cast<char>(std::tolower(static_cast<unsigned char>(item[i]))) : 0;
    if (item.size() != i + 1 || c < 'x' || c > 'z') throw InputError(usage);
    source[k++] = sign * (c - 'x' + 1);
    if (comma == std::string::npos) break;
    at = comma + 1;
  }
  if (k != 3) throw InputError(usage + " (three axes are needed)");
  AxisMap map;
  if (AxisMap::from_sources(source, map) != Status::ok)
    throw InputError(usage + " (each of x, y and z once)");
  return map;
}

Axes parse_frame(const std::string& text, const std::string& what) {
  std::string upper;
  for (char c : trimmed(text))
    upper += static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  for (AxisConvention c : conventions)
    if (upper == name(c)) return Axes{AxisMap::of(c), name(c)};
  throw InputError(what + ": " + quote(text) +
                   " is not a frame magarray knows: RFU (x right, y forward, z up: magarray's "
                   "board frame), ENU, FRD (x forward, y right, z down), NED, FLU (x forward, "
                   "y left, z up); or give --axes");
}

std::optional<Axes> axes_of(const std::optional<std::string>& frame,
                            const std::optional<std::string>& axes) {
  if (frame) return parse_frame(*frame, "--frame");
  if (axes) return Axes{parse_axes(*axes, "--axes"), ""};
  return std::nullopt;
}

std::string mirror_warning(const Axes& axes) {
  if (axes.map.is_rotation()) return std::string();
  return "the axis map " + axes_text(axes.map) +
         " mirrors the axes (determinant -1): no rotation of a right-handed sensor gives it, so "
         "one sign is probably wrong; the calibration is still fitted, in the mirrored frame";
}

std::string describe(const Axes& axes) {
  return axes.name.empty() ? axes_text(axes.map) : axes.name + " (" + axes_text(axes.map) + ")";
}

}  // namespace magarray::tool
