// Which CSV columns hold the magnetometer(s), the time and the accelerometer.
#pragma once

#include "csv.hpp"

#include <array>
#include <optional>
#include <string>
#include <vector>

namespace magarray::tool {

/// Largest array the program handles (SensorArray<S, N> is instantiated for 1..N).
inline constexpr int max_sensors = 64;

/// Field indices (0-based) of the roles found in a header.
struct Layout {
  /// One triple (x, y, z) per sensor; sensor i of an array is m<i>_x,m<i>_y,m<i>_z.
  std::vector<std::array<std::size_t, 3>> mag;
  bool array = false;  ///< true for m<i>_ columns (averaged by the unified model)
  std::optional<std::size_t> t;
  std::optional<std::array<std::size_t, 3>> acc;
  int sensors() const { return static_cast<int>(mag.size()); }
  /// "mx,my,mz" or "m0_x..m31_z (32 sensors)", for messages.
  std::string describe(const std::vector<std::string>& header) const;
};

/// Detects the layout from the header (names are matched case-insensitively):
/// `mx,my,mz` (one sensor) or `m<i>_x,m<i>_y,m<i>_z` for i = 0..N−1 (an array),
/// optional `t`, optional `ax,ay,az`. `columns` (the --columns option,
/// "role=name,...", roles mx my mz t ax ay az m<i>_x ...) overrides detection.
/// Throws InputError naming the file, line and column of the problem.
Layout detect_layout(const CsvReader& csv, const std::optional<std::string>& columns);

}  // namespace magarray::tool
