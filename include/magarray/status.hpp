// magarray::Status: the reason codes every fallible magarray call returns.
#pragma once

#include <cstdint>

namespace magarray {

/// Result of an operation that can refuse its input. `Status::ok` is the only
/// success value; every other value names one reason for refusal. A refused
/// sample never changes an estimator's state.
enum class [[nodiscard]] Status : std::uint8_t{
    ok = 0,
    non_finite_sample,      ///< a reading holds NaN or Inf
    out_of_range,           ///< a reading exceeds the configured sensor range (saturation)
    outlier,                ///< a reading fails the innovation / residual gate
    missing_sensor,         ///< an epoch lacks a sensor of the calibration set
    empty_epoch,            ///< an epoch with no sensor in the calibration set
    invalid_field_norm,     ///< the field norm F is zero, negative or not finite
    not_positive_definite,  ///< a matrix that must be SPD is not (R, A, a covariance)
    too_few_samples,        ///< not enough samples to determine the ellipsoid
    singular,               ///< the system is numerically singular
    weak_excitation,        ///< the samples do not cover enough directions
    not_converged,          ///< an iterative solve stopped before converging
    invalid_argument,       ///< an option or argument is out of its documented domain
    corrupt_state,          ///< a saved state blob is truncated or damaged
    version_mismatch,       ///< a saved state blob comes from another format version
    size_mismatch,          ///< sizes of two objects disagree (e.g. merge of different N)
    /// the samples change too much from one to the next to estimate per-axis noise from them
    /// (not consecutive samples of a continuous motion)
    rough_motion,
};

/// A short, stable, lower-case name of a status, for logs and messages.
constexpr const char* to_string(Status s) noexcept {
  switch (s) {
    case Status::ok: return "ok";
    case Status::non_finite_sample: return "non-finite sample";
    case Status::out_of_range: return "sample out of sensor range";
    case Status::outlier: return "outlier";
    case Status::missing_sensor: return "missing sensor in epoch";
    case Status::empty_epoch: return "empty epoch";
    case Status::invalid_field_norm: return "invalid field norm";
    case Status::not_positive_definite: return "not positive definite";
    case Status::too_few_samples: return "too few samples";
    case Status::singular: return "singular system";
    case Status::weak_excitation: return "weak excitation";
    case Status::not_converged: return "not converged";
    case Status::invalid_argument: return "invalid argument";
    case Status::corrupt_state: return "corrupt state";
    case Status::version_mismatch: return "state version mismatch";
    case Status::size_mismatch: return "size mismatch";
    case Status::rough_motion: return "motion too rough for per-axis noise";
  }
  return "unknown status";
}

/// Samples an estimator refused, by reason. Diagnostics only: they are not part of
/// the estimator's state (not saved, never change an estimate); reset() clears them.
struct Rejections {
  std::uint64_t non_finite = 0;    ///< Status::non_finite_sample
  std::uint64_t out_of_range = 0;  ///< Status::out_of_range: saturated, or would overflow
  std::uint64_t outlier = 0;       ///< Status::outlier: failed the innovation gate
  /// Outliers since the last accepted sample: a long run of them means the data no
  /// longer fit the model (e.g. the hard iron changed): reset or recalibrate.
  std::uint64_t consecutive_outliers = 0;

  std::uint64_t total() const noexcept { return non_finite + out_of_range + outlier; }
  /// Counts one update's outcome (other statuses are not sample refusals).
  void record(Status s) noexcept {
    switch (s) {
      case Status::ok: consecutive_outliers = 0; break;
      case Status::non_finite_sample: ++non_finite; break;
      case Status::out_of_range: ++out_of_range; break;
      case Status::outlier:
        ++outlier;
        ++consecutive_outliers;
        break;
      default: break;
    }
  }
};

/// True only for Status::ok.
constexpr bool is_ok(Status s) noexcept { return s == Status::ok; }

}  // namespace magarray
