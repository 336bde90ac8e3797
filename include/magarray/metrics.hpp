// Calibration error metrics (eqs. 32-33) and normalized-magnitude statistics (docs/design.md §5).
#pragma once

#include <magarray/ellipsoid.hpp>
#include <magarray/types.hpp>

#include <cmath>
#include <cstdint>

namespace magarray {

/// e_R = ‖vec(R̂ − R)‖₂ (eq. 32). R is invariant under normalizing the data by F
/// (both sides of (m̃−b)ᵀR(m̃−b) = F² scale by 1/F²), so no F enters.
template <class S>
S error_R(const Matrix3<S>& R_hat, const Matrix3<S>& R) {
  return (R_hat - R).norm();
}

/// e_b = ‖b̂ − b‖₂ / F (eq. 33) on data normalized by the field norm F.
template <class S>
S error_b(const Vector3<S>& b_hat, const Vector3<S>& b, S field_norm) {
  return (b_hat - b).norm() / field_norm;
}

/// Both errors of a calibration against a truth (R, b), normalized by the calibration's F.
/// The estimate must use the truth's F for e_R to be meaningful (R and F² trade).
template <class S>
struct CalibrationError {
  S e_R;
  S e_b;
};
template <class S>
CalibrationError<S> calibration_error(const Calibration<S>& est, const Matrix3<S>& R,
                                      const Vector3<S>& b) {
  return {error_R(est.R, R), error_b(est.b, b, est.field_norm)};
}

/// Streaming mean and standard deviation (Welford's update: stable in float,
/// no storage). `std()` is the population standard deviation.
template <class S>
class RunningStats {
 public:
  void add(S v) {
    ++n_;
    const S d = v - mean_;
    mean_ += d / static_cast<S>(n_);
    m2_ += d * (v - mean_);
  }
  std::uint64_t count() const { return n_; }
  S mean() const { return mean_; }
  S variance() const { return n_ > 0 ? m2_ / static_cast<S>(n_) : S(0); }
  S std() const { return std::sqrt(variance()); }

 private:
  std::uint64_t n_ = 0;
  S mean_ = S(0);
  S m2_ = S(0);
};

/// Normalized calibrated magnitude ‖C̄⁻¹(m̃ − b)‖ / F of one sample.
template <class S>
S normalized_magnitude(const Calibration<S>& cal, const Vector3<S>& raw) {
  return cal.apply(raw).norm() / cal.field_norm;
}

/// Mean and std of the normalized calibrated magnitude over a range of raw samples.
template <class S, class Range>
RunningStats<S> magnitude_statistics(const Calibration<S>& cal, const Range& samples) {
  RunningStats<S> st;
  for (const auto& m : samples) st.add(normalized_magnitude(cal, Vector3<S>(m)));
  return st;
}

/// Noise floor of the normalized magnitude std for per-axis noise σ (docs/design.md §5):
///   (σ/F) √(mean_k u_kᵀ C̄⁻¹ C̄⁻ᵀ u_k),   u_k the unit body-frame field direction.
/// For an array of N equal sensors pass σ/√N. `directions` holds m^b (any length).
template <class S, class Range>
S magnitude_noise_floor(const Matrix3<S>& Cinv, S sigma, S field_norm, const Range& directions) {
  S sum = S(0);
  std::uint64_t n = 0;
  for (const auto& d : directions) {
    const Vector3<S> u = Vector3<S>(d).normalized();
    sum += (Cinv.transpose() * u).squaredNorm();
    ++n;
  }
  return n == 0 ? S(0) : (sigma / field_norm) * std::sqrt(sum / static_cast<S>(n));
}

}  // namespace magarray
