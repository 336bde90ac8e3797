// How well the motion in a set of samples determines the ellipsoid: the figure, the refusal, the
// coverage.
#pragma once

#include <magarray/detail/symmetric_eigen.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Core>

#include <array>
#include <bitset>
#include <cmath>
#include <cstddef>
#include <cstdint>

namespace magarray {

/// The motion seen by an estimator, from the covariance of its raw samples:
///   Σ = (1/k) Σ_j (m̃_j − m̄)(m̃_j − m̄)ᵀ = V diag(s²) Vᵀ,   s₁ ≥ s₂ ≥ s₃.
/// The ellipsoid of eq. (16) has 9 unknowns; the samples determine it only when they
/// curve away from every plane, i.e. when the smallest principal spread s₃ is a fair
/// fraction of F. A board turned flat on a table leaves its samples on a circle (s₃ is
/// the noise); a few degrees of tilt about one attitude leave a small, nearly flat cap.
/// Measured on the paper's scenario (M = 3000): s₃/F = 0.132 at its ±20° tilt, 0.067 at
/// ±10°, 0.034 at ±5°, 0.002 flat; 0.45 for a full-sphere rotation (a uniformly covered
/// sphere gives 1/√3 = 0.577).
template <class S>
struct Excitation {
  Vector3<S> spread = Vector3<S>::Zero();       ///< s₁, s₂, s₃ divided by F, descending
  Vector3<S> least_axis = Vector3<S>::UnitZ();  ///< unit principal axis of s₃ (raw frame):
                                                ///< rotate the board about axes ⟂ to it
  std::uint64_t samples = 0;

  /// s₃/F: 0 for samples on a plane.
  S least_spread() const { return spread(2); }
  /// s₃/s₁ (0 for a plane).
  S planarity() const { return spread(0) > S(0) ? spread(2) / spread(0) : S(0); }
  /// s₃/F relative to a uniformly covered sphere (1/√3): a 0..1 "keep rotating" meter
  /// (values a little above 1 are possible for strongly non-uniform coverage).
  S completeness() const { return spread(2) * std::sqrt(S(3)); }
};

/// Refusal threshold of the estimators' calibration: the smallest principal spread s₃
/// of the samples must reach min_least_spread · F. Default 0.05: the paper's ±20° tilt
/// (0.13) passes with a margin of 2.6, a flat rotation (0.002) or a cap of a few degrees
/// is refused. 0 disables the check.
template <class S>
struct ExcitationThreshold {
  S min_least_spread = S(0.05);

  /// ok, invalid_argument (threshold negative or not finite), or weak_excitation.
  Status check(const Excitation<S>& e) const {
    if (!(std::isfinite(min_least_spread) && min_least_spread >= S(0)))
      return Status::invalid_argument;
    if (min_least_spread == S(0)) return Status::ok;
    return e.least_spread() >= min_least_spread ? Status::ok : Status::weak_excitation;
  }
};

namespace detail {

/// Excitation from the samples' covariance in raw units² and F. Heap-free (Jacobi).
template <class S>
Excitation<S> excitation_from_covariance(const Matrix3<S>& cov, S field_norm,
                                         std::uint64_t samples) {
  Excitation<S> e;
  e.samples = samples;
  if (!(field_norm > S(0)) || !detail::all_finite(cov)) return e;
  const auto eig = symmetric_eigen<S, 3>(cov);
  for (int i = 0; i < 3; ++i) {
    const S v = eig.values(2 - i);  // ascending → descending
    e.spread(i) = v > S(0) ? std::sqrt(v) / field_norm : S(0);
  }
  e.least_axis = eig.vectors.col(0);
  return e;
}

}  // namespace detail

/// Share of equal-area direction bins that a stream of directions visited: 12 bands of
/// equal height in z (equal area, Archimedes) times 24 azimuth sectors = 288 bins of
/// about 143 square degrees each. Feed it calibrated directions C̄⁻¹(m̃ − b) (any length;
/// zero and non-finite vectors are ignored) to show a user where to turn the board.
/// 36 bytes of state, no heap.
class DirectionCoverage {
 public:
  static constexpr int bands = 12;
  static constexpr int sectors = 24;
  static constexpr int bins = bands * sectors;

  /// Bin index of a direction, or −1 for a zero or non-finite vector.
  template <class S>
  static int bin(const Vector3<S>& d) {
    const S n = d.norm();
    if (!(n > S(0)) || !std::isfinite(n)) return -1;
    const S z = d(2) / n;
    int band = static_cast<int>(std::floor((z + S(1)) * S(0.5) * S(bands)));
    band = band < 0 ? 0 : (band >= bands ? bands - 1 : band);
    const S az = std::atan2(d(1), d(0));  // (−π, π]
    const S pi = S(3.14159265358979323846);
    int sector = static_cast<int>(std::floor((az + pi) / (S(2) * pi) * S(sectors)));
    sector = sector < 0 ? 0 : (sector >= sectors ? sectors - 1 : sector);
    return band * sectors + sector;
  }

  /// Marks the bin of d; false (nothing marked) for a zero or non-finite vector.
  template <class S>
  bool add(const Vector3<S>& d) {
    const int b = bin(d);
    if (b < 0) return false;
    visited_.set(static_cast<std::size_t>(b));
    return true;
  }

  bool visited(int bin_index) const { return visited_.test(static_cast<std::size_t>(bin_index)); }
  int visited_bins() const { return static_cast<int>(visited_.count()); }
  /// Visited share of the sphere, 0..1.
  double share() const { return static_cast<double>(visited_.count()) / bins; }
  void reset() { visited_.reset(); }

 private:
  std::bitset<bins> visited_;
};

}  // namespace magarray
