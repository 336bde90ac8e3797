// The batch entry point: samples in, an LS, AKF or consistent calibration and its figures out.
#pragma once

#include <magarray/akf.hpp>
#include <magarray/consistent.hpp>
#include <magarray/detail/calibrate_details.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/excitation.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <iterator>
#include <limits>
#include <optional>
#include <type_traits>
#include <utility>

namespace magarray {

/// The estimator calibrate() runs. (The maximum-likelihood solver needs Ceres and the
/// samples in memory: it is magarray::ml_calibrate in <magarray/ceres/ml.hpp>.)
enum class Method : std::uint8_t {
  /// Plain batch least squares of eq. (16): ConsistentEstimator with
  /// Options::least_squares (σ² = 0), the fit in its centred, scaled frame. Biased by σ²
  /// (docs/design.md §4.2): the baseline.
  least_squares,
  /// The paper's adaptive Kalman filter, eqs. (19-24) (AdaptiveKalmanFilter).
  akf,
  /// Adjusted least squares with σ² estimated: bias-free (ConsistentEstimator). The default.
  consistent,
};

/// "least_squares", "akf", "consistent".
constexpr const char* to_string(Method m) noexcept {
  switch (m) {
    case Method::least_squares: return "least_squares";
    case Method::akf: return "akf";
    case Method::consistent: return "consistent";
  }
  return "unknown method";
}

/// Mean, covariance and RMS spread of a set of raw samples, by the two-pass algorithm (the
/// mean first, then the deviations from it, so nothing cancels). calibrate() preconditions
/// with them; sample_statistics() gives them for a solver that calibrate() does not run.
template <class S>
struct SampleStatistics {
  std::uint64_t count = 0;                     ///< samples used (finite, within range)
  Vector3<S> mean = Vector3<S>::Zero();        ///< m̄, raw units
  Matrix3<S> covariance = Matrix3<S>::Zero();  ///< (1/n) Σ (m̃ − m̄)(m̃ − m̄)ᵀ, raw units²
  S spread = S(0);                             ///< √((1/n) Σ |m̃ − m̄|²), raw units

  /// The motion these samples show (excitation.hpp) relative to field norm F.
  Excitation<S> excitation(S field_norm) const {
    return detail::excitation_from_covariance(covariance, field_norm, count);
  }
};

/// Figures of a calibration over the raw samples it is meant for (the second pass of
/// calibrate(); also calibration_quality()). With m = C̄⁻¹(m̃ − b) (eq. 11):
template <class S>
struct CalibrationQuality {
  std::uint64_t count = 0;  ///< samples assessed (finite, within range)
  S magnitude_mean = S(0);  ///< mean |m|, raw units (F for a perfect fit)
  /// The |m| spread: population std of |m| over its mean. About σ/F for a good fit; noise
  /// alone, on the paper's scenario, gives 0.2%.
  S magnitude_rel_std = S(0);
  DirectionCoverage coverage;  ///< directions of m visited (288 equal-area bins)
  /// Condition number λmax/λmin of the normal matrix (1/n) Σ hᵀh of eq. (16) at the
  /// calibrated samples on the unit sphere, z = m/F: it measures the motion, not the
  /// sensor. A uniformly covered sphere gives 37; it grows without bound as the motion
  /// degenerates to a plane; ∞ without samples.
  S fit_condition = std::numeric_limits<S>::infinity();
  /// Per-axis noise σ implied by the spread of |m| (docs/design.md §5), raw units:
  /// σ ≈ std|m| / √(mean_k |C̄⁻ᵀ u_k|²), u_k = m_k/|m_k|. It includes any model misfit.
  S residual_sigma = S(0);
};

/// Options of calibrate() (docs/design.md §8, the batch entry point). The defaults are those
/// of the `magarray` program, so that it and any other caller get the same numbers and the
/// same refusals.
template <class S>
struct CalibrateOptions {
  static_assert(std::is_same_v<S, float> || std::is_same_v<S, double>,
                "CalibrateOptions<S> supports S = float or double");
  using Scalar = S;

  Method method = Method::consistent;
  /// F, the field magnitude in raw units, or 0 (default): unknown. Unknown, the estimator
  /// runs with the samples' RMS spread as a provisional F (R and F² trade freely,
  /// docs/design.md §1) and the result is rescaled to det C̄⁻¹ = 1
  /// (Calibration::with_unit_determinant), keeping the raw data's scale.
  S field_norm = S(0);
  /// σ², per-axis noise variance of the samples, raw units² (Method::consistent only; the
  /// other methods ignore it). Empty (default): estimated from the data.
  std::optional<S> noise_variance;
  /// Full scale of the sensor, raw units (≥ 0): a sample with any |component| ≥
  /// sensor_range is refused as saturated, and no pass uses it. 0 (default): no check.
  S sensor_range = S(0);
  /// Fewest accepted samples for a calibration (≥ 1; the consistent estimator never takes
  /// fewer than its 10). Default 20.
  std::uint64_t min_samples = 20;
  /// Refusal threshold of the estimators (excitation.hpp): the smallest principal spread
  /// of the samples must reach min_least_spread · F (default 0.05; F as the estimator has it).
  ExcitationThreshold<S> excitation;
  /// The second pass over the samples with the calibration found: CalibrationQuality and
  /// the two limits below. false: calibrate() makes a single pass when it needs no
  /// preconditioning (see passes()), over a single-pass source too.
  bool assess = true;
  /// Refused (weak_excitation) when CalibrationQuality::fit_condition exceeds this (the
  /// motion does not determine the ellipsoid; the paper's ±20° tilt gives about 1e4). 0: off.
  S max_fit_condition = S(1e6);
  /// Refused (weak_excitation) when CalibrationQuality::magnitude_rel_std exceeds this: no
  /// ellipsoid explains the samples, as for a board at rest whose samples are a ball of
  /// noise (a fit to one gives 0.4 to 0.6). Default 0.25. 0: off.
  S max_magnitude_spread = S(0.25);
  /// Method::akf: run the filter in the frame of the samples' mean and RMS spread (two more
  /// passes; the best conditioned frame). false: the filter's own (akf.centre and akf.scale,
  /// by default the first sample and F).
  bool akf_frame_from_data = true;
  /// Method::akf: the filter's own options. calibrate() overrides field_norm, sensor_range,
  /// min_samples and excitation with the fields above, and centre and scale when
  /// akf_frame_from_data is set.
  typename AdaptiveKalmanFilter<S>::Options akf;

  /// Passes calibrate() makes over the samples: 1 for the fit, 2 more for the mean and
  /// spread when F is unknown or the AKF runs in the data's frame, 1 more to assess.
  /// Above 1 the source must rewind (a forward-iterator range, or a source with rewind()).
  int passes() const { return 1 + (needs_statistics() ? 2 : 0) + (assess ? 1 : 0); }
  /// The mean and spread passes are needed: F unknown, or the AKF in the data's frame.
  bool needs_statistics() const {
    return !(field_norm > S(0)) || (method == Method::akf && akf_frame_from_data);
  }

  /// The consistent estimator's options for Method::least_squares and Method::consistent
  /// with field norm F (the given one, or the provisional one).
  typename ConsistentEstimator<S>::Options consistent_options(S F) const {
    using O = typename ConsistentEstimator<S>::Options;
    O o = method == Method::least_squares ? O::least_squares(F) : O{};
    o.field_norm = F;
    if (method == Method::consistent) o.noise_variance = noise_variance;
    o.min_samples = min_samples;
    o.sensor_range = sensor_range;
    o.excitation = excitation;
    return o;
  }

  /// The filter's options for Method::akf with field norm F; `frame` (the samples' mean
  /// and spread) sets centre and scale when akf_frame_from_data is set.
  typename AdaptiveKalmanFilter<S>::Options akf_options(
      S F, const SampleStatistics<S>* frame = nullptr) const {
    typename AdaptiveKalmanFilter<S>::Options o = akf;
    o.field_norm = F;
    o.sensor_range = sensor_range;
    o.min_samples = static_cast<std::uint32_t>(
        std::min<std::uint64_t>(min_samples, std::numeric_limits<std::uint32_t>::max()));
    o.excitation = excitation;
    if (akf_frame_from_data && frame && frame->count > 0 && frame->spread > S(0) &&
        std::isfinite(frame->spread)) {
      o.centre = frame->mean;
      o.scale = frame->spread;
    }
    return o;
  }

  /// The two limits on the second pass: Status::ok, or weak_excitation.
  Status check(const CalibrationQuality<S>& q) const {
    if (max_fit_condition > S(0) && !(q.fit_condition <= max_fit_condition))
      return Status::weak_excitation;
    if (max_magnitude_spread > S(0) && !(q.magnitude_rel_std <= max_magnitude_spread))
      return Status::weak_excitation;
    return Status::ok;
  }

  /// Status::ok, or the first invalid option: invalid_field_norm (F negative or not
  /// finite), invalid_argument (an unknown method, σ² or a range or limit negative or not
  /// finite, min_samples 0, or the AKF's own options invalid).
  Status validate() const {
    const auto non_negative = [](S v) { return std::isfinite(v) && v >= S(0); };
    if (method != Method::least_squares && method != Method::akf && method != Method::consistent)
      return Status::invalid_argument;
    if (!non_negative(field_norm)) return Status::invalid_field_norm;
    if (noise_variance && !non_negative(*noise_variance)) return Status::invalid_argument;
    if (!non_negative(sensor_range) || !non_negative(excitation.min_least_spread))
      return Status::invalid_argument;
    if (min_samples < 1) return Status::invalid_argument;
    if (!non_negative(max_fit_condition) || !non_negative(max_magnitude_spread))
      return Status::invalid_argument;
    if (method == Method::akf) {
      const Status st = akf_options(field_norm > S(0) ? field_norm : S(1)).validate();
      if (st != Status::ok) return st;
    }
    return Status::ok;
  }
};

/// What calibrate() found, and why there is no calibration (`status`). The counts, the
/// rejections and the excitation are filled whenever the fit pass ran; the fit's figures
/// on Status::ok; `quality` whenever `assessed`.
template <class S>
struct CalibrateSummary {
  Status status = Status::too_few_samples;
  Method method = Method::consistent;
  /// R, b, C̄⁻¹ and F (the given F, or det C̄⁻¹ = 1). Set on ok, and left in place when one
  /// of the limits on the second pass refuses it (assessed, status weak_excitation).
  Calibration<S> calibration{};
  S fit_field_norm = S(0);    ///< F the estimator ran with: given, or the samples' RMS spread
  std::uint64_t samples = 0;  ///< samples the source gave in the fit pass
  std::uint64_t count = 0;    ///< samples the estimator accepted
  Rejections rejections;      ///< samples the estimator refused, by reason
  Excitation<S> excitation;   ///< principal spreads of the accepted samples / fit_field_norm
  /// σ² (raw units²) of the samples: Method::consistent's, given or estimated. Empty for the
  /// others (least squares assumes 0; the AKF's Λ is of the algebraic residual).
  std::optional<S> noise_variance;
  Matrix3<S> covariance_b = Matrix3<S>::Zero();  ///< Cov(b̂), raw units² (the estimator's model)
  /// Cov(vec R̂), column-major, for the F of `calibration`
  Matrix9<S> covariance_R = Matrix9<S>::Zero();
  S condition = S(0);  ///< LS and consistent: the estimator's equilibrated normal matrix's; AKF: 0
  S lambda = S(0);     ///< AKF: Λ in raw units (those of y², raw⁴); 0 otherwise
  bool assessed = false;          ///< `quality` is filled
  CalibrationQuality<S> quality;  ///< the second pass (CalibrateOptions::assess)
};

/// Bundles two callables into a rewindable source for calibrate(): `next(Vector3<S>& m)`
/// writes the next sample and returns true, or returns false at the end; `rewind()` goes
/// back to the first sample.
template <class Next, class Rewind>
class RewindableSource {
 public:
  RewindableSource(Next next, Rewind rewind) : next_(std::move(next)), rewind_(std::move(rewind)) {}
  template <class V>
  bool operator()(V& m) {
    return next_(m);
  }
  void rewind() { rewind_(); }

 private:
  Next next_;
  Rewind rewind_;
};
template <class Next, class Rewind>
RewindableSource<Next, Rewind> rewindable_source(Next next, Rewind rewind) {
  return RewindableSource<Next, Rewind>(std::move(next), std::move(rewind));
}

namespace detail {

template <class S>
using Identity = typename CalibrateOptions<S>::Scalar;

/// The fit pass: every sample into the estimator, then its solve() into the summary.
template <class Estimator, class S, class Source>
Status fit_pass(Estimator& est, Source& source, CalibrateSummary<S>& out,
                typename Estimator::Summary& s) {
  Vector3<S> m;
  while (source(m)) {
    ++out.samples;
    (void)est.add(m);  // refusals are counted by the estimator (rejections())
  }
  const Status st = est.solve(s);
  out.count = s.count;
  out.rejections = s.rejections;
  out.excitation = s.excitation;
  if (st != Status::ok) return st;
  out.calibration = s.calibration;
  out.covariance_b = s.covariance_b;
  out.covariance_R = s.covariance_R;
  return Status::ok;
}

}  // namespace detail

/// Calibrates from a source of raw samples (see RewindableSource for its shape): the
/// estimator of options.method over every sample, then the quality figures of its
/// calibration over the samples again (CalibrateOptions::assess). State is O(1) in the
/// number of samples; no heap, exceptions or I/O. The passes (CalibrateOptions::passes()):
///   1. (F unknown, or the AKF in the data's frame) the mean, then the RMS spread (the
///      provisional F) and the covariance: SampleStatistics;
///   2. the fit: every sample into the estimator (its refusals counted), then its solve();
///      with F unknown the calibration is then rescaled to det C̄⁻¹ = 1, Cov(vec R) with it;
///   3. (assess) CalibrationQuality of that calibration, and the limits on it (check()).
/// Reading starts where the source stands; rewind() is called between passes, not after
/// the last. The summary is overwritten; its status is returned: the options' (validate());
/// invalid_argument for a null summary, or a source that cannot rewind when more than one
/// pass is needed; then the estimator's refusal (too_few_samples, weak_excitation,
/// singular, not_positive_definite, not_converged); weak_excitation by a limit on the second
/// pass (the summary says which: quality.fit_condition, quality.magnitude_rel_std).
template <class S, class Source>
Status calibrate(const CalibrateOptions<S>& options, Source&& source,
                 CalibrateSummary<detail::Identity<S>>* summary) {
  if (summary == nullptr) return Status::invalid_argument;
  CalibrateSummary<S>& out = *summary;
  out = CalibrateSummary<S>{};
  out.method = options.method;
  if ((out.status = options.validate()) != Status::ok) return out.status;
  if (options.passes() > 1 && !detail::can_rewind<Source>)
    return out.status = Status::invalid_argument;

  SampleStatistics<S> stats;
  if (options.needs_statistics())
    stats = detail::statistics_passes<S, SampleStatistics<S>>(source, options.sensor_range);
  // Without a usable spread the provisional F is 1: the estimator then refuses on its own
  // terms (too few samples, no excitation).
  const bool given = options.field_norm > S(0);
  const bool spread_ok = stats.spread > S(0) && std::isfinite(stats.spread);
  const S F = given ? options.field_norm : (spread_ok ? stats.spread : S(1));
  out.fit_field_norm = F;

  if (options.method == Method::akf) {
    AdaptiveKalmanFilter<S> akf(options.akf_options(F, &stats));
    typename AdaptiveKalmanFilter<S>::Summary s;
    out.status = detail::fit_pass(akf, source, out, s);
    out.lambda = s.lambda;
  } else {
    ConsistentEstimator<S> est(options.consistent_options(F));
    typename ConsistentEstimator<S>::Summary s;
    out.status = detail::fit_pass(est, source, out, s);
    out.condition = s.condition;
    if (out.status == Status::ok && options.method == Method::consistent)
      out.noise_variance = s.noise_variance;
  }
  if (out.status != Status::ok) return out.status;

  if (!given) {
    out.calibration = out.calibration.with_unit_determinant();
    const S k2 = (out.calibration.field_norm / F) * (out.calibration.field_norm / F);
    out.covariance_R *= k2 * k2;  // R' = k² R
  }
  if (!options.assess) return out.status;
  detail::rewind(source);
  out.quality =
      detail::quality_pass<S, CalibrationQuality<S>>(out.calibration, source, options.sensor_range);
  out.assessed = true;
  return out.status = options.check(out.quality);
}

/// calibrate() over the raw samples [first, last): any iterator whose value is assignable
/// to Vector3<S>; forward iterators when more than one pass is needed (passes()). Equal to
/// the source form over the same samples, bit for bit.
template <class S, class Iterator>
Status calibrate(const CalibrateOptions<S>& options, Iterator first, Iterator last,
                 CalibrateSummary<detail::Identity<S>>* summary) {
  detail::RangeSource<S, Iterator> source(first, last);
  return calibrate(options, source, summary);
}

/// SampleStatistics of the samples in [first, last) (forward iterators over Eigen vectors of
/// scalar S) that are finite and, when sensor_range > 0, inside it.
template <class Iterator, class S = typename std::iterator_traits<Iterator>::value_type::Scalar>
SampleStatistics<S> sample_statistics(Iterator first, Iterator last, S sensor_range = S(0)) {
  static_assert(detail::is_multi_pass<Iterator>, "sample_statistics reads [first, last) twice");
  detail::RangeSource<S, Iterator> source(first, last);
  return detail::statistics_passes<S, SampleStatistics<S>>(source, sensor_range);
}

/// CalibrationQuality of `cal` over the samples in [first, last) that are finite and, when
/// sensor_range > 0, inside it: the second pass of calibrate(), for a calibration from
/// elsewhere (another solver, a file). CalibrateOptions::check() applies its limits.
template <class S, class Iterator>
CalibrationQuality<S> calibration_quality(const Calibration<S>& cal, Iterator first, Iterator last,
                                          S sensor_range = S(0)) {
  detail::RangeSource<S, Iterator> source(first, last);
  return detail::quality_pass<S, CalibrationQuality<S>>(cal, source, sensor_range);
}

}  // namespace magarray
