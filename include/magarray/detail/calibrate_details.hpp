// Internals of calibrate.hpp: sample sources over iterator ranges, rewinding, and the passes.
#pragma once

#include <magarray/detail/symmetric_eigen.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/excitation.hpp>
#include <magarray/metrics.hpp>
#include <magarray/types.hpp>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <iterator>
#include <limits>
#include <type_traits>
#include <utility>

namespace magarray::detail {

/// True when a source has a member rewind(): it can be read more than once.
template <class Source, class = void>
struct has_rewind : std::false_type {};
template <class Source>
struct has_rewind<Source, std::void_t<decltype(std::declval<Source&>().rewind())>>
    : std::true_type {};
template <class Source>
inline constexpr bool can_rewind = has_rewind<std::remove_reference_t<Source>>::value;

template <class Iterator>
inline constexpr bool is_multi_pass =
    std::is_base_of_v<std::forward_iterator_tag,
                      typename std::iterator_traits<Iterator>::iterator_category>;

/// [first, last) as a source: each call writes *it into m. Single pass for input iterators.
template <class S, class Iterator, bool = is_multi_pass<Iterator>>
class RangeSource {
 public:
  RangeSource(Iterator first, Iterator last) : first_(first), it_(first), last_(last) {}
  bool operator()(Vector3<S>& m) {
    if (it_ == last_) return false;
    m = *it_;
    ++it_;
    return true;
  }

 protected:
  Iterator first_, it_, last_;
};

/// A multi-pass range also rewinds.
template <class S, class Iterator>
class RangeSource<S, Iterator, true> : public RangeSource<S, Iterator, false> {
 public:
  using RangeSource<S, Iterator, false>::RangeSource;
  void rewind() { this->it_ = this->first_; }
};

/// Back to the first sample (called only for sources that can).
template <class Source>
void rewind(Source& source) {
  if constexpr (can_rewind<Source>) source.rewind();
}

/// A sample every pass uses: finite, and inside the sensor range when there is one (the
/// same test as the estimators' sensor_range).
template <class S>
bool usable(const Vector3<S>& m, S sensor_range) {
  if (!all_finite(m)) return false;
  return !(sensor_range > S(0)) || m.cwiseAbs().maxCoeff() < sensor_range;
}

/// usable() as a predicate of the sample alone.
template <class S>
struct Usable {
  S sensor_range = S(0);
  bool operator()(const Vector3<S>& m) const { return usable(m, sensor_range); }
};

/// Sums of d = m − ref over a set of samples: Σd, Σ|d|², Σ d dᵀ. With ref the exact mean
/// of the same set this is the second of the two-pass algorithm; with another ref (close to
/// the set, e.g. the mean of a superset) the mean is corrected by Σd/n.
template <class S>
struct CentredSums {
  explicit CentredSums(const Vector3<S>& r) : ref(r) {}
  void add(const Vector3<S>& m) {
    const Vector3<S> d = m - ref;
    s2 += d.squaredNorm();
    dd.noalias() += d * d.transpose();
    sum_d += d;
    ++count;
  }
  /// The set's statistics; `ref_is_mean`: ref is the set's own mean (Σd is rounding).
  template <class Statistics>
  Statistics statistics(bool ref_is_mean) const {
    Statistics st;
    st.count = count;
    if (count == 0) return st;
    const S n = static_cast<S>(count);
    if (ref_is_mean) {
      st.mean = ref;
      st.covariance = dd / n;
      st.spread = std::sqrt(s2 / n);
    } else {
      const Vector3<S> delta = sum_d / n;
      st.mean = ref + delta;
      st.covariance = dd / n - delta * delta.transpose();
      st.spread = std::sqrt(std::max(S(0), s2 / n - delta.squaredNorm()));
    }
    return st;
  }

  Vector3<S> ref;
  Vector3<S> sum_d = Vector3<S>::Zero();
  Matrix3<S> dd = Matrix3<S>::Zero();
  S s2 = S(0);
  std::uint64_t count = 0;
};

/// Mean, covariance and RMS spread of the samples `keep` accepts (two passes: the mean
/// first, then the deviations from it), leaving the source rewound.
template <class S, class Statistics, class Source, class Keep>
Statistics statistics_passes(Source& source, Keep keep) {
  Vector3<S> m;
  Vector3<S> sum = Vector3<S>::Zero();
  std::uint64_t n = 0;
  while (source(m))
    if (keep(m)) {
      sum += m;
      ++n;
    }
  rewind(source);
  if (n == 0) return Statistics{};
  CentredSums<S> c(sum / static_cast<S>(n));
  while (source(m))
    if (keep(m)) c.add(m);
  rewind(source);
  return c.template statistics<Statistics>(true);
}

/// The two largest distinct values seen at one end of one axis, with how many samples held
/// each exactly (0: none yet).
template <class S>
struct TopTwo {
  S first = -std::numeric_limits<S>::infinity();
  S second = -std::numeric_limits<S>::infinity();
  std::uint64_t first_count = 0;
  std::uint64_t second_count = 0;
  void add(S v) {
    if (v > first) {
      second = first;
      second_count = first_count;
      first = v;
      first_count = 1;
    } else if (v == first) {
      ++first_count;
    } else if (v > second) {
      second = v;
      second_count = 1;
    } else if (v == second) {
      ++second_count;
    }
  }
};

/// The first pass of calibrate(): the sum of the usable samples (their mean) and, per axis,
/// the extremes with their repeat counts and whether every value is an int16 count.
template <class S>
struct ExtremeScan {
  void add(const Vector3<S>& m) {
    sum += m;
    ++count;
    for (int a = 0; a < 3; ++a) {
      const S v = m(a);
      high[a].add(v);
      low[a].add(-v);  // exact: the minimum as the largest of −v
      int16 = int16 && v >= S(-32768) && v <= S(32767) && std::floor(v) == v;
    }
  }
  Vector3<S> mean() const { return count > 0 ? Vector3<S>(sum / static_cast<S>(count)) : sum; }

  /// Whether one end is pinned (CalibrateOptions::detect_pinned): the int16 rule, or the
  /// repeat rule (at least min_repeats samples, and pinned_ratio times the runner-up's).
  static bool pinned(const TopTwo<S>& t, bool at_int16_limit, std::uint64_t min_repeats) {
    if (t.first_count == 0) return false;
    if (at_int16_limit) return true;
    return min_repeats > 0 && t.second_count > 0 && t.first_count >= min_repeats &&
           t.first_count / pinned_ratio >= t.second_count;
  }
  template <class Limits>
  Limits limits(std::uint64_t min_repeats) const {
    Limits l;
    for (int a = 0; a < 3; ++a) {
      const auto i = static_cast<std::size_t>(a);
      l.low[i] = pinned(low[a], int16 && -low[a].first == S(-32768), min_repeats);
      l.high[i] = pinned(high[a], int16 && high[a].first == S(32767), min_repeats);
      l.low_value(a) = l.low[i] ? -low[a].first : S(0);
      l.high_value(a) = l.high[i] ? high[a].first : S(0);
    }
    return l;
  }

  /// The repeat rule's ratio: a pinned extreme holds this many times the samples of the
  /// next value inward (a motion turning at the extreme piles at most about 2.4 times).
  static constexpr std::uint64_t pinned_ratio = 5;

  Vector3<S> sum = Vector3<S>::Zero();
  std::uint64_t count = 0;
  TopTwo<S> high[3], low[3];  // low holds −value
  bool int16 = true;
};

/// Normalized residual of a raw sample under a calibration, raw units: (|m| − F)/g with
/// m = C̄⁻¹(m̃ − b) and g = |C̄⁻ᵀ u|, u = m/|m|, the first-order gain of per-axis noise on
/// |m| (docs/design.md §5): about N(0, σ²) for an inlier whatever its direction. +∞ where
/// the gain is not defined (m = 0).
template <class S>
S normalized_residual(const Calibration<S>& cal, const Vector3<S>& raw) {
  const Vector3<S> m = cal.apply(raw);
  const S r = m.norm();
  const S g = (cal.Cinv.transpose() * m).norm();  // = r·|C̄⁻ᵀ u|
  if (!(g > S(0))) return std::numeric_limits<S>::infinity();
  return (r - cal.field_norm) * (r / g);
}

/// Counts of positive values in bins of 1/4 octave (2^-28 to 2^4, plus an underflow and an
/// overflow bin): a quantile to a few percent in O(1) space, for the robust pass's median.
class OctaveHistogram {
 public:
  static constexpr int per_octave = 4;
  static constexpr int min_exponent = -28;
  static constexpr int max_exponent = 4;
  static constexpr int bins = (max_exponent - min_exponent) * per_octave + 2;

  template <class S>
  void add(S x) {
    ++count_;
    if (!(x > S(0))) {  // 0 (NaN goes above every bin)
      ++c_[x == S(0) ? 0 : bins - 1];
      return;
    }
    const double l = (std::log2(static_cast<double>(x)) - min_exponent) * per_octave;
    const int i = l < 0 ? 0 : (l >= bins - 2 ? bins - 1 : 1 + static_cast<int>(l));
    ++c_[static_cast<std::size_t>(i)];
  }
  std::uint64_t count() const { return count_; }
  /// How many values are at or below x, interpolated geometrically in x's bin (the inverse
  /// of quantile()).
  double at_or_below(double x) const {
    if (!(x > 0)) return x == 0 ? static_cast<double>(c_[0]) : 0.0;
    const double l = (std::log2(x) - min_exponent) * per_octave;
    if (l >= bins - 2) return static_cast<double>(count_ - (std::isinf(x) ? 0 : c_[bins - 1]));
    double below = static_cast<double>(c_[0]);
    if (l < 0) return below;
    const int i = static_cast<int>(l);
    for (int k = 1; k <= i; ++k) below += static_cast<double>(c_[static_cast<std::size_t>(k)]);
    return below + (l - i) * static_cast<double>(c_[static_cast<std::size_t>(i + 1)]);
  }
  /// The value with a share q of the counts at or below it, interpolated geometrically in its
  /// bin: 0 in the underflow bin's lower half, 2^min_exponent in its upper; +∞ in the
  /// overflow bin; 0 without counts.
  double quantile(double q) const {
    if (count_ == 0) return 0;
    const double target = q * static_cast<double>(count_);
    double below = 0;
    for (int i = 0; i < bins; ++i) {
      const double c = static_cast<double>(c_[static_cast<std::size_t>(i)]);
      if (c > 0 && below + c >= target) {
        if (i == 0) return below + c / 2 >= target ? 0.0 : std::ldexp(1.0, min_exponent);
        if (i == bins - 1) return std::numeric_limits<double>::infinity();
        const double f = (target - below) / c;
        return std::exp2(min_exponent + (i - 1 + f) / per_octave);
      }
      below += c;
    }
    return std::numeric_limits<double>::infinity();
  }

 private:
  std::uint64_t c_[bins] = {};
  std::uint64_t count_ = 0;
};

/// λmax/λmin of (1/n) Σ hᵀh, h = regressor(z), from the upper triangle of Σ hᵀh; ∞ when
/// n = 0 or the matrix is singular.
template <class S>
S condition_of_sums(const Matrix9<S>& upper, std::uint64_t n) {
  if (n == 0) return std::numeric_limits<S>::infinity();
  Matrix9<S> G = upper.template selfadjointView<Eigen::Upper>();
  G /= static_cast<S>(n);
  const auto es = symmetric_eigen<S, 9>(G);
  const S lo = es.values(0), hi = es.values(8);
  if (!(lo > S(0))) return std::numeric_limits<S>::infinity();
  return hi / lo;
}

/// One pass of a calibration over the samples `keep` accepts: |m| statistics, coverage, the
/// sums of the fit condition and the residual σ (see CalibrationQuality).
template <class S, class Quality, class Source, class Keep>
Quality quality_pass(const Calibration<S>& cal, Source& source, Keep keep) {
  Quality q;
  RunningStats<S> mag;
  Matrix9<S> upper = Matrix9<S>::Zero();
  S gain = S(0);
  Vector3<S> raw;
  while (source(raw)) {
    if (!keep(raw)) continue;
    const Vector3<S> m = cal.apply(raw);
    mag.add(m.norm());
    q.coverage.add(m);
    const RowVector9<S> h = regressor(Vector3<S>(m / cal.field_norm));
    for (int i = 0; i < 9; ++i)
      for (int j = i; j < 9; ++j) upper(i, j) += h(i) * h(j);
    gain += (cal.Cinv.transpose() * m.normalized()).squaredNorm();
  }
  q.count = mag.count();
  q.magnitude_mean = mag.mean();
  q.magnitude_rel_std = mag.mean() > S(0) ? mag.std() / mag.mean() : S(0);
  // From the running mean and variance: no sum of squares about F to cancel.
  const S offset = mag.mean() - cal.field_norm;
  q.magnitude_rms_error = q.count > 0 ? std::sqrt(mag.variance() + offset * offset) : S(0);
  q.fit_condition = condition_of_sums(upper, q.count);
  q.residual_sigma =
      q.count > 0 && gain > S(0) ? mag.std() / std::sqrt(gain / static_cast<S>(q.count)) : S(0);
  return q;
}

}  // namespace magarray::detail
