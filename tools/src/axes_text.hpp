// The axes of a log or of an export target as the command line and the calibration file write
// them: a named convention (--frame FRD) or an axis map (--axes y,x,-z), over magarray's AxisMap.
#pragma once

#include <magarray/axes.hpp>

#include <optional>
#include <string>

namespace magarray::tool {

/// A log's (or an export target's) axes: the map to the board frame and, when they were given
/// by name, the convention's name ("FRD"), else "".
struct Axes {
  AxisMap map;
  std::string name;
};

/// "y,x,-z": each board axis's source, as --axes takes it.
std::string axes_text(const AxisMap& map);

/// --axes TEXT: three of x, y, z (each once, optionally signed), comma separated, naming the
/// log's axis that gives the board's x, y and z. Throws InputError naming `what` otherwise.
AxisMap parse_axes(const std::string& text, const std::string& what);

/// --frame NAME (RFU, ENU, FRD, NED, FLU; any case). Throws InputError naming `what` otherwise.
Axes parse_frame(const std::string& text, const std::string& what);

/// The axes --frame or --axes give (at most one of them: the command line keeps them apart),
/// or nothing when neither is.
std::optional<Axes> axes_of(const std::optional<std::string>& frame,
                            const std::optional<std::string>& axes);

/// Empty for a rotation; for a map with determinant −1, the warning that it mirrors the axes
/// (a right-handed sensor never needs one: a sign is probably wrong).
std::string mirror_warning(const Axes& axes);

/// "FRD (y,x,-z)" or "y,x,-z": the axes for a message.
std::string describe(const Axes& axes);

}  // namespace magarray::tool
