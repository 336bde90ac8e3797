// Which CSV columns hold the magnetometer(s), the time, the accelerometer and the gyroscope.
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
  /// gx,gy,gz: the gyroscope, in the accelerometer's axes; the rest detector uses it.
  std::optional<std::array<std::size_t, 3>> gyro;
  /// Set when the header names some of gx,gy,gz but not all: the message for the commands
  /// that read the gyroscope (calibrate, heading); the others leave such columns alone.
  std::optional<std::string> gyro_incomplete;
  int sensors() const { return static_cast<int>(mag.size()); }
  /// "mx,my,mz" or "m0_x..m31_z (32 sensors)", for messages.
  std::string describe(const std::vector<std::string>& header) const;
};

/// The --columns option parsed: each role with a column name or a 1-based position.
struct ColumnMap {
  struct Item {
    std::string role;      ///< lower case: mx my mz t ax ay az gx gy gz m<i>_x ...
    std::string name;      ///< the column's name, or the position as written
    std::size_t position;  ///< 1-based position; 0 for a name
  };
  std::vector<Item> items;
  bool positional = false;  ///< positions: the file has no header
};

/// Parses --columns: "role=name,..." (a header's names) or positions, 1-based as in cut and
/// awk: "2,3,4" (mx,my,mz) or "mx=2,my=3,mz=4,t=1" (any role, m<i>_x ... for an array).
/// Throws InputError for an unknown role, a role given twice, position 0, names mixed with
/// positions, or a bare list of other than 3 positions.
ColumnMap parse_column_map(const std::string& spec);

/// True when --columns maps positions: the log is then read headerless.
bool positional_columns(const std::optional<std::string>& columns);

/// A warning when the header looks like an autopilot's export of values it has already
/// calibrated (ArduPilot's MAG.MagX, PX4's magnetometer_ga); "FILE:LINE:COL: ..." naming the
/// first such column.
std::optional<std::string> calibrated_export_warning(const CsvReader& csv);

/// Detects the layout from the header (names are matched case-insensitively):
/// `mx,my,mz` (one sensor) or `m<i>_x,m<i>_y,m<i>_z` for i = 0..N−1 (an array),
/// optional `t`, optional `ax,ay,az`, optional `gx,gy,gz`. `columns` (the --columns option,
/// "role=name,...", roles mx my mz t ax ay az gx gy gz m<i>_x ..., or positions, parse_column_map)
/// overrides detection; positions need `csv` opened headerless (positional_columns). It
/// prints calibrated_export_warning() on stderr.
/// Throws InputError naming the file, line and column of the problem.
Layout detect_layout(const CsvReader& csv, const std::optional<std::string>& columns);

}  // namespace magarray::tool
