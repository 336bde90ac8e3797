// Internals of calibrate.hpp: sample sources over iterator ranges, rewinding, and the passes.
#pragma once

#include <magarray/detail/symmetric_eigen.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/excitation.hpp>
#include <magarray/metrics.hpp>
#include <magarray/types.hpp>

#include <cmath>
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

/// Mean, covariance and RMS spread of the usable samples (two passes: the mean first, then
/// the deviations from it), leaving the source rewound.
template <class S, class Statistics, class Source>
Statistics statistics_passes(Source& source, S sensor_range) {
  Statistics st;
  Vector3<S> m;
  Vector3<S> sum = Vector3<S>::Zero();
  while (source(m))
    if (usable(m, sensor_range)) {
      sum += m;
      ++st.count;
    }
  rewind(source);
  if (st.count == 0) return st;
  st.mean = sum / static_cast<S>(st.count);
  S s2 = S(0);
  Matrix3<S> cov = Matrix3<S>::Zero();
  while (source(m))
    if (usable(m, sensor_range)) {
      const Vector3<S> d = m - st.mean;
      s2 += d.squaredNorm();
      cov.noalias() += d * d.transpose();
    }
  rewind(source);
  st.covariance = cov / static_cast<S>(st.count);
  st.spread = std::sqrt(s2 / static_cast<S>(st.count));
  return st;
}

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

/// One pass of a calibration over the usable samples: |m| statistics, coverage, the sums of
/// the fit condition and the residual σ (see CalibrationQuality).
template <class S, class Quality, class Source>
Quality quality_pass(const Calibration<S>& cal, Source& source, S sensor_range) {
  Quality q;
  RunningStats<S> mag;
  Matrix9<S> upper = Matrix9<S>::Zero();
  S gain = S(0);
  Vector3<S> raw;
  while (source(raw)) {
    if (!usable(raw, sensor_range)) continue;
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
  q.fit_condition = condition_of_sums(upper, q.count);
  q.residual_sigma =
      q.count > 0 && gain > S(0) ? mag.std() / std::sqrt(gain / static_cast<S>(q.count)) : S(0);
  return q;
}

}  // namespace magarray::detail
