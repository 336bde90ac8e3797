// Axis maps: the signed permutation between a log's (or an autopilot's) axes and magarray's board
// frame, and the named conventions FRD, FLU, NED, ENU and RFU.
#pragma once

#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <array>
#include <cstdint>

namespace magarray {

/// Named axis conventions, each read as what its x, y and z point to on the board
/// (docs/design.md §1, "Axis maps"). magarray's board frame is x right, y forward, z up:
/// `rfu`, which `enu` equals for a level board heading north.
enum class AxisConvention : std::uint8_t {
  rfu,  ///< x right, y forward, z up: magarray's board frame
  enu,  ///< x east, y north, z up: the board frame of a level board heading north
  frd,  ///< x forward, y right, z down: ArduPilot's and PX4's body frame
  ned,  ///< x north, y east, z down: FRD for a level board heading north
  flu,  ///< x forward, y left, z up: ROS's base_link (REP 103)
};

/// "RFU", "ENU", "FRD", "NED", "FLU".
constexpr const char* name(AxisConvention c) {
  switch (c) {
    case AxisConvention::rfu: return "RFU";
    case AxisConvention::enu: return "ENU";
    case AxisConvention::frd: return "FRD";
    case AxisConvention::ned: return "NED";
    case AxisConvention::flu: return "FLU";
  }
  return "?";
}

/// A signed permutation of the three axes, from some frame A (a log's axes) to the board frame:
///   v_board[k] = sign[k] · v_A[index[k]],   v_board = matrix() · v_A.
/// It is written as the board axes' sources: "y,x,-z" (FRD) says that the board's x is A's y,
/// its y is A's x and its z is −(A's z). A map with determinant −1 mirrors the axes, which no
/// rotation of a right-handed sensor does (is_rotation()). Make one with from_sources() or
/// of(): the members are public for reading, and one set by hand to anything but a
/// permutation of 0, 1, 2 and signs ±1 is not a map (matrix() would index out of range).
struct AxisMap {
  std::array<std::uint8_t, 3> index{{0, 1, 2}};  ///< the axis of A each board axis comes from
  std::array<std::int8_t, 3> sign{{1, 1, 1}};    ///< +1 or −1

  /// The map whose board axis k is ±(|source[k]|−1) of A, the sign that of source[k]:
  /// {2, 1, -3} is "y,x,-z". Status::invalid_argument (and `out` untouched) unless the
  /// |source[k]| are 1, 2 and 3 in some order.
  static Status from_sources(const std::array<int, 3>& source, AxisMap& out) {
    AxisMap m;
    std::array<bool, 3> seen{{false, false, false}};
    for (std::size_t k = 0; k < 3; ++k) {
      const int s = source[k];
      const int a = s < 0 ? -s : s;
      if (a < 1 || a > 3 || seen[static_cast<std::size_t>(a - 1)]) return Status::invalid_argument;
      seen[static_cast<std::size_t>(a - 1)] = true;
      m.index[k] = static_cast<std::uint8_t>(a - 1);
      m.sign[k] = static_cast<std::int8_t>(s < 0 ? -1 : 1);
    }
    out = m;
    return Status::ok;
  }

  /// The map from convention `c` to the board frame (RFU).
  static AxisMap of(AxisConvention c) {
    AxisMap m;
    std::array<int, 3> s{{1, 2, 3}};                                             // rfu, enu
    if (c == AxisConvention::frd || c == AxisConvention::ned) s = {{2, 1, -3}};  // right = y ...
    if (c == AxisConvention::flu) s = {{-2, 1, 3}};                              // right = −left
    (void)from_sources(s, m);
    return m;
  }

  /// ±(index+1) of board axis k, as from_sources takes it.
  int source(std::size_t k) const { return sign[k] * (index[k] + 1); }

  /// The signed permutation matrix: v_board = matrix() · v_A (orthogonal, entries 0 and ±1).
  template <class S>
  Matrix3<S> matrix() const {
    Matrix3<S> M = Matrix3<S>::Zero();
    for (int k = 0; k < 3; ++k)
      M(k, index[static_cast<std::size_t>(k)]) = S(sign[static_cast<std::size_t>(k)]);
    return M;
  }

  /// The map from the board frame back to A (matrix() transposed).
  AxisMap inverse() const {
    AxisMap m;
    for (std::size_t k = 0; k < 3; ++k) {
      m.index[index[k]] = static_cast<std::uint8_t>(k);
      m.sign[index[k]] = sign[k];
    }
    return m;
  }

  /// This map after `first`: v_board = this(first(v)), for `first` from some frame to A.
  AxisMap after(const AxisMap& first) const {
    AxisMap m;
    for (std::size_t k = 0; k < 3; ++k) {
      m.index[k] = first.index[index[k]];
      m.sign[k] = static_cast<std::int8_t>(sign[k] * first.sign[index[k]]);
    }
    return m;
  }

  /// det matrix(): +1 for a rotation, −1 for a mirror image.
  int determinant() const {
    // The permutation's parity: the number of inversions of index.
    int inversions = 0;
    for (std::size_t i = 0; i < 3; ++i)
      for (std::size_t j = i + 1; j < 3; ++j) inversions += index[i] > index[j] ? 1 : 0;
    const int parity = inversions % 2 == 0 ? 1 : -1;
    return parity * sign[0] * sign[1] * sign[2];
  }
  bool is_rotation() const { return determinant() == 1; }
  bool is_identity() const { return *this == AxisMap{}; }

  friend bool operator==(const AxisMap& a, const AxisMap& b) {
    return a.index == b.index && a.sign == b.sign;
  }
  friend bool operator!=(const AxisMap& a, const AxisMap& b) { return !(a == b); }
};

}  // namespace magarray
