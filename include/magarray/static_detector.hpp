// At-rest detection from the accelerometer (and a gyroscope, if any) over a sliding window.
#pragma once

#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Core>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>

namespace magarray {

/// Thresholds of StaticDetector (docs/design.md §4.8). A window is at rest when all hold.
/// The defaults suit a MEMS accelerometer of a few mg noise sampled at 25–200 Hz: a
/// 2 mg part at rest gives a norm spread near 0.002 and a direction RMS near 0.002 rad;
/// turning by hand at 10°/s over a 25-sample window at 50 Hz gives a direction RMS of
/// about 0.03 rad.
template <class S>
struct StaticOptions {
  /// Samples in the window, 2 ≤ window ≤ the detector's capacity W.
  std::uint32_t window = 25;
  /// The spread of |a| in the window (its standard deviation over its mean) must not exceed
  /// this: motion acceleration changes |a|. Default 0.01 (10 mg at 1 g).
  S max_norm_spread = S(0.01);
  /// The RMS angle of the window's directions a/|a| from their mean must not exceed this,
  /// radians: rotation turns a. Default 0.01 (0.57°).
  S max_direction_rms = S(0.01);
  /// With a gyroscope: the RMS of |ω| over the window must not exceed this, in the gyro's
  /// units (rad/s: default 0.05, about 3°/s; it includes the gyro's bias).
  S max_rate_rms = S(0.05);

  /// ok, or invalid_argument (a window outside 2..capacity, a threshold negative or not
  /// finite).
  Status validate(std::uint32_t capacity) const {
    if (window < 2 || window > capacity) return Status::invalid_argument;
    for (S t : {max_norm_spread, max_direction_rms, max_rate_rms})
      if (!(std::isfinite(t) && t >= S(0))) return Status::invalid_argument;
    return Status::ok;
  }
};

/// The figures of the window that ended at the last accepted sample.
template <class S>
struct StaticFigures {
  bool at_rest = false;    ///< the window is full and every figure within its threshold
  S norm_spread = S(0);    ///< std |a| / mean |a|
  S direction_rms = S(0);  ///< radians
  S rate_rms = S(0);       ///< RMS |ω|, gyro units (0 without a gyroscope)
  Vector3<S> mean = Vector3<S>::Zero();  ///< mean specific force of the window
};

/// Sliding-window rest detector: add() each accelerometer sample (with the gyroscope's,
/// if there is one); figures() says whether the last `window` samples were at rest. The
/// verdict belongs to the window's centre, the sample centre() (counted from 0 over the
/// accepted samples): half a window late, so that the first samples of a motion, still
/// slow, are judged with the motion after them in view (a trailing verdict lets them pass,
/// and their motion acceleration then biases an accelerometer fitted on them). W is the
/// capacity of the window's ring buffer (no heap). O(window) per sample.
/// A refused sample (non_finite_sample; out_of_range for a zero vector) leaves the window
/// as it was. Samples of one detector must all have a gyroscope reading or none.
template <class S, int W = 64>
class StaticDetector {
  static_assert(W >= 2, "StaticDetector needs room for two samples");

 public:
  using Scalar = S;
  using Options = StaticOptions<S>;
  static constexpr std::uint32_t capacity = W;

  explicit StaticDetector(const Options& options = Options())
      : options_(options), options_status_(options.validate(capacity)) {}

  Status options_status() const { return options_status_; }
  const Options& options() const { return options_; }

  /// Feeds one accelerometer sample (any unit).
  Status add(const Vector3<S>& a) { return push(a, Vector3<S>::Zero(), false); }
  /// Feeds one accelerometer sample and the gyroscope's sample of the same instant.
  Status add(const Vector3<S>& a, const Vector3<S>& gyro) { return push(a, gyro, true); }

  /// The window that ended at the last accepted sample.
  const StaticFigures<S>& figures() const { return figures_; }
  /// True when that window was at rest.
  bool at_rest() const { return figures_.at_rest; }
  /// Samples accepted since construction or reset().
  std::uint64_t count() const { return count_; }
  /// The index of the sample the verdict belongs to: the window's centre,
  /// count() − 1 − (window − 1)/2 (meaningful once count() ≥ window).
  std::uint64_t centre() const {
    const std::uint64_t half = (options_.window - 1) / 2;
    return count_ > half ? count_ - 1 - half : 0;
  }

  /// Empties the window.
  void reset() {
    size_ = 0;
    head_ = 0;
    count_ = 0;
    figures_ = StaticFigures<S>{};
  }

 private:
  Status push(const Vector3<S>& a, const Vector3<S>& gyro, bool has_gyro) {
    if (options_status_ != Status::ok) return options_status_;
    if (!a.allFinite() || (has_gyro && !gyro.allFinite())) return Status::non_finite_sample;
    const S n = a.stableNorm();
    if (!(n > S(0) && std::isfinite(n))) return Status::out_of_range;
    a_[head_] = a;
    w_[head_] = has_gyro ? gyro : Vector3<S>::Zero();
    head_ = (head_ + 1) % options_.window;
    if (size_ < options_.window) ++size_;
    ++count_;
    evaluate();
    return Status::ok;
  }

  void evaluate() {
    StaticFigures<S> f;
    const S k = static_cast<S>(size_);
    S sum_n = S(0), sum_n2 = S(0), sum_w2 = S(0);
    Vector3<S> sum_u = Vector3<S>::Zero(), sum_a = Vector3<S>::Zero();
    for (std::uint32_t i = 0; i < size_; ++i) {
      const S n = a_[i].stableNorm();
      sum_n += n;
      sum_n2 += n * n;
      sum_u += a_[i] / n;
      sum_a += a_[i];
      sum_w2 += w_[i].squaredNorm();
    }
    const S mean_n = sum_n / k;
    f.norm_spread = std::sqrt(std::max(sum_n2 / k - mean_n * mean_n, S(0))) / mean_n;
    // |mean of unit vectors| = 1 − E θ²/2 for small angles θ from their mean direction.
    f.direction_rms = std::sqrt(std::max(S(2) * (S(1) - (sum_u / k).norm()), S(0)));
    f.rate_rms = std::sqrt(sum_w2 / k);
    f.mean = sum_a / k;
    f.at_rest = size_ == options_.window && f.norm_spread <= options_.max_norm_spread &&
                f.direction_rms <= options_.max_direction_rms &&
                f.rate_rms <= options_.max_rate_rms;
    figures_ = f;
  }

  Options options_;
  Status options_status_;
  std::array<Vector3<S>, W> a_{};
  std::array<Vector3<S>, W> w_{};
  std::uint32_t size_ = 0;
  std::uint32_t head_ = 0;
  std::uint64_t count_ = 0;
  StaticFigures<S> figures_;
};

}  // namespace magarray
