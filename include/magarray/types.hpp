// Fixed-size Eigen aliases shared by every magarray header.
#pragma once

#include <Eigen/Core>

#include <cstdint>
#include <type_traits>

namespace magarray {

/// The sensor noise an estimator models (docs/design.md §4.2-§4.4).
enum class NoiseModel : std::uint8_t {
  isotropic,  ///< η ~ N(0, σ² I): one σ for every axis. The default.
  /// η ~ N(0, diag(σx², σy², σz²)) in the sensor's raw frame (where the noise is added):
  /// each axis its own σ, estimated with the fit unless given.
  per_axis,
  /// η ~ N(0, Σ), Σ a full symmetric positive semi-definite 3x3 in the frame of the samples
  /// fed: the unified average of an array whose sensors, each with per-axis noise, are
  /// mounted at other than 90° to each other (docs/design.md §4.5). Consistent estimator only.
  full,
};

template <class S>
using Vector3 = Eigen::Matrix<S, 3, 1>;
template <class S>
using Matrix3 = Eigen::Matrix<S, 3, 3>;
template <class S>
using Vector9 = Eigen::Matrix<S, 9, 1>;
template <class S>
using Matrix9 = Eigen::Matrix<S, 9, 9>;
template <class S>
using RowVector9 = Eigen::Matrix<S, 1, 9>;

namespace detail {

template <class Derived>
bool all_finite(const Eigen::MatrixBase<Derived>& m) {
  // allFinite() is (x - x == 0) per entry: no allocation, NaN/Inf both caught.
  return m.allFinite();
}

/// (M + Mᵀ)/2 of a square fixed-size matrix, evaluated: the one home of the
/// symmetrization that every covariance and shape matrix gets after rounding.
template <class Derived>
Eigen::Matrix<typename Derived::Scalar, Derived::RowsAtCompileTime, Derived::ColsAtCompileTime>
symmetrized(const Eigen::MatrixBase<Derived>& m) {
  using Scalar = typename Derived::Scalar;
  return Scalar(0.5) * (m + m.transpose());
}

}  // namespace detail
}  // namespace magarray
