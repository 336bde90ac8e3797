// Fixed-size Eigen aliases shared by every magarray header.
#pragma once

#include <Eigen/Core>

#include <type_traits>

namespace magarray {

template <class S> using Vector3 = Eigen::Matrix<S, 3, 1>;
template <class S> using Matrix3 = Eigen::Matrix<S, 3, 3>;
template <class S> using Vector9 = Eigen::Matrix<S, 9, 1>;
template <class S> using Matrix9 = Eigen::Matrix<S, 9, 9>;
template <class S> using RowVector9 = Eigen::Matrix<S, 1, 9>;

namespace detail {

template <class S>
inline constexpr bool is_supported_scalar_v =
    std::is_same_v<S, float> || std::is_same_v<S, double> ||
    std::is_same_v<S, long double>;

template <class Derived>
bool all_finite(const Eigen::MatrixBase<Derived>& m) {
  // allFinite() is (x - x == 0) per entry: no allocation, NaN/Inf both caught.
  return m.allFinite();
}

}  // namespace detail
}  // namespace magarray
