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
#include <array>
#include <cmath>
#include <cstddef>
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

/// Figures of a calibration over the raw samples it is meant for (the last pass of
/// calibrate(), over the samples the fit used; also calibration_quality()). With m = C̄⁻¹(m̃ − b)
/// (eq. 11):
template <class S>
struct CalibrationQuality {
  /// Samples assessed: those the fit used (calibrate()), or the finite ones within range
  /// (calibration_quality()).
  std::uint64_t count = 0;
  S magnitude_mean = S(0);  ///< mean |m|, raw units (F for a perfect fit)
  /// The |m| spread: population std of |m| over its mean. About σ/F for a good fit; noise
  /// alone, on the paper's scenario, gives 0.2%.
  S magnitude_rel_std = S(0);
  /// RMS of |m| − F, raw units: √(std|m|² + (mean|m| − F)²), the spread and the offset of the
  /// magnitude together (docs/design.md §8). In milligauss it is the "fitness" ArduPilot's
  /// compass calibrator reports and accepts up to COMPASS_CAL_FIT (RMS of its radius residual).
  S magnitude_rms_error = S(0);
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

/// Converter limits found in a log (CalibrateOptions::detect_pinned): per axis, whether its
/// lowest and its highest value are a limit at which the reading is pinned, and the value.
/// A sample holding a pinned value on any axis is pinned: its true reading is unknown.
template <class S>
struct ConverterLimits {
  std::array<bool, 3> low{};   ///< axis a's minimum is a limit (low_value(a))
  std::array<bool, 3> high{};  ///< axis a's maximum is a limit (high_value(a))
  Vector3<S> low_value = Vector3<S>::Zero();
  Vector3<S> high_value = Vector3<S>::Zero();

  bool any() const {
    for (std::size_t a = 0; a < 3; ++a)
      if (low[a] || high[a]) return true;
    return false;
  }
  /// The sample holds a pinned value.
  bool holds(const Vector3<S>& m) const {
    for (std::size_t a = 0; a < 3; ++a) {
      const int i = static_cast<int>(a);
      if ((low[a] && m(i) == low_value(i)) || (high[a] && m(i) == high_value(i))) return true;
    }
    return false;
  }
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
  /// other methods ignore it). Empty (default): estimated from the data. Isotropic only.
  std::optional<S> noise_variance;
  /// Method::consistent: the noise model (ConsistentEstimator's Options::noise_model; per_axis
  /// needs the samples in time order, docs/design.md §4.5). The robust pass's screening fits
  /// stay isotropic.
  NoiseModel noise_model = NoiseModel::isotropic;
  /// Method::consistent, per_axis: (σx², σy², σz²), raw units², if known; empty: estimated.
  std::optional<Vector3<S>> noise_variance_axes;
  /// Method::consistent, full: Σ of the samples, raw units², if known (the unified average
  /// of an array: average_noise_covariance(), array_model.hpp); empty: estimated.
  std::optional<Matrix3<S>> noise_covariance;
  /// Full scale of the sensor, raw units (≥ 0): a sample with any |component| ≥
  /// sensor_range is refused as saturated, and no pass uses it. 0 (default): no check.
  S sensor_range = S(0);
  /// Find the readings pinned at a converter's limit (ConverterLimits, in the first pass),
  /// which a sensor_range may not describe or may not be known, and leave them out of every
  /// pass, counted in CalibrateSummary::pinned. An axis's lowest (highest) usable value over
  /// the log is a limit by
  ///  - the int16 rule: every usable value of the log is an integer in [−32768, 32767], and
  ///    that value is −32768 (32767): int16 counts at the end of their range; or
  ///  - the repeat rule: at least pinned_min_repeats samples hold that value exactly, and at
  ///    least 5 times as many as hold the next value inward. A clipped reading piles up on
  ///    the limit; a motion turning at an axis's extreme piles at most about 2.4 times the
  ///    next value's samples on it (the time spent within δ of a turning point grows as √δ).
  /// Continuous-valued data repeat no value exactly and hold non-integers, so neither rule
  /// fires on them. Quantized data (integer counts, few printed decimals) repeat values:
  /// the ratio keeps the repeat rule off simulated integer logs (F of 100 to 10⁴ counts, σ
  /// of 0 to 3 counts), but a board resting exactly where an axis peaks would still trip
  /// it (set pinned_min_repeats to 0 to keep the int16 rule alone). Default on.
  bool detect_pinned = true;
  /// The repeat rule's fewest repeats (0: the rule off). Default 8.
  std::uint64_t pinned_min_repeats = 8;
  /// The robust pass (Method::least_squares and Method::consistent; docs/design.md §8):
  /// screening fits find the ellipsoid of the bulk of the samples, and the fit then leaves
  /// out every sample whose normalized residual under it (|m| − F over the first-order gain
  /// of per-axis noise, about N(0, σ²) for an inlier) exceeds robust_threshold · σ̂, with
  /// σ̂ = 1.4826 · median |residual| (a robust σ: the share of outliers hardly moves it).
  /// They are counted in CalibrateSummary::robust_outliers. The screening fits are
  /// consistent fits (whatever the method, so that the residuals hold noise and no bias)
  /// over the samples within 4·2⁻ʲ RMS spreads of their mean (j = 0..5) and over all of
  /// them, each refitted over the samples whose calibrated magnitude it puts within F/2 of
  /// F: far glitches inflate the spread, so some radius leaves them out, and the refit takes
  /// back the clean samples a radius left out. The refit that keeps the most samples
  /// within the sharpest refit's cut (robust_threshold times its σ̂) is the screening fit. On clean
  /// data no sample lies beyond 6σ̂ (2·10⁻⁹ a sample): the fit then sees every sample in the same
  /// order with the same F, and the result is the one without the pass, bit for bit. Method::akf
  /// ignores the option: the filter gates each sample itself
  /// (AdaptiveKalmanFilter::Options::outlier_gate and max_excursion), counted in
  /// CalibrateSummary::rejections.outlier. Default on.
  bool robust = true;
  /// The robust pass's cut, in robust σ's (finite, ≥ 3: closer cuts trim the noise's own
  /// tails and bias the fit). Default 6.
  S robust_threshold = S(6);
  /// Fewest accepted samples for a calibration (≥ 1; the consistent estimator never takes
  /// fewer than its 10). Default 20.
  std::uint64_t min_samples = 20;
  /// Refusal threshold of the estimators (excitation.hpp): the smallest principal spread
  /// of the samples must reach min_least_spread · F (default 0.05; F as the estimator has it).
  ExcitationThreshold<S> excitation;
  /// The last pass over the samples with the calibration found: CalibrationQuality over
  /// the samples used and the two limits below. false, with robust and detect_pinned off:
  /// calibrate() makes a single pass when it needs no preconditioning (see passes()), over a
  /// single-pass source too.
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

  /// Passes calibrate() makes over the samples (fewer when it refuses early, or when every
  /// first screening fit is refused): 1 for the fit; 2 more for the mean (with the pinned
  /// scan) and the spread when needs_statistics(), else 1 for the pinned scan alone when
  /// detect_pinned; 3 more for the robust pass (uses_robust_pass()); 1 more to assess. Above 1 the
  /// source must rewind (a forward-iterator range, or a source with rewind()).
  int passes() const {
    return 1 + (needs_statistics() ? 2 : (detect_pinned ? 1 : 0)) + (uses_robust_pass() ? 3 : 0) +
           (assess ? 1 : 0);
  }
  /// The mean and spread passes are needed: F unknown, the AKF in the data's frame, or the
  /// robust pass (its screening radii).
  bool needs_statistics() const {
    return !(field_norm > S(0)) || (method == Method::akf && akf_frame_from_data) ||
           uses_robust_pass();
  }
  /// The robust pass runs: `robust`, and a method other than the AKF.
  bool uses_robust_pass() const { return robust && method != Method::akf; }

  /// The consistent estimator's options for Method::least_squares and Method::consistent
  /// with field norm F (the given one, or the provisional one).
  typename ConsistentEstimator<S>::Options consistent_options(S F) const {
    using O = typename ConsistentEstimator<S>::Options;
    O o = method == Method::least_squares ? O::least_squares(F) : O{};
    o.field_norm = F;
    if (method == Method::consistent) {
      o.noise_variance = noise_variance;
      o.noise_model = noise_model;
      o.noise_variance_axes = noise_variance_axes;
      o.noise_covariance = noise_covariance;
    }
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

  /// The two limits on the last pass: Status::ok, or weak_excitation.
  Status check(const CalibrationQuality<S>& q) const {
    if (max_fit_condition > S(0) && !(q.fit_condition <= max_fit_condition))
      return Status::weak_excitation;
    if (max_magnitude_spread > S(0) && !(q.magnitude_rel_std <= max_magnitude_spread))
      return Status::weak_excitation;
    return Status::ok;
  }

  /// Status::ok, or the first invalid option: invalid_field_norm (F negative or not
  /// finite), invalid_argument (an unknown method, per-axis noise with a method other than
  /// Method::consistent or invalid for it, σ² or a range or limit negative or not
  /// finite, min_samples 0, robust_threshold below 3 or not finite, or the AKF's own
  /// options invalid).
  Status validate() const {
    const auto non_negative = [](S v) { return std::isfinite(v) && v >= S(0); };
    if (method != Method::least_squares && method != Method::akf && method != Method::consistent)
      return Status::invalid_argument;
    if (!non_negative(field_norm)) return Status::invalid_field_norm;
    if (noise_variance && !non_negative(*noise_variance)) return Status::invalid_argument;
    if (method == Method::consistent) {
      const Status st = consistent_options(field_norm > S(0) ? field_norm : S(1)).validate();
      if (st != Status::ok) return st;
    } else if (noise_model != NoiseModel::isotropic || noise_variance_axes || noise_covariance) {
      return Status::invalid_argument;  // per-axis noise is the consistent estimator's
    }
    if (!non_negative(sensor_range) || !non_negative(excitation.min_least_spread))
      return Status::invalid_argument;
    if (min_samples < 1) return Status::invalid_argument;
    if (!non_negative(max_fit_condition) || !non_negative(max_magnitude_spread))
      return Status::invalid_argument;
    if (!(std::isfinite(robust_threshold) && robust_threshold >= S(3)))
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
/// on Status::ok; `quality` whenever `assessed`. Every sample of the fit pass is counted
/// once: samples = count + rejected(), rejected() = rejections.total() + pinned +
/// robust_outliers.
template <class S>
struct CalibrateSummary {
  Status status = Status::too_few_samples;
  Method method = Method::consistent;
  /// R, b, C̄⁻¹ and F (the given F, or det C̄⁻¹ = 1). Set on ok, and left in place when one
  /// of the limits on the last pass refuses it (assessed, status weak_excitation).
  Calibration<S> calibration{};
  S fit_field_norm = S(0);    ///< F the estimator ran with: given, or the samples' RMS spread
  std::uint64_t samples = 0;  ///< samples the source gave in the fit pass
  std::uint64_t count = 0;    ///< samples the estimator accepted: the samples used
  /// Samples the estimator refused, by reason: non-finite, out of sensor_range (or
  /// overflowing), and the AKF's gate (outlier)
  Rejections rejections;
  /// Samples pinned at a converter limit (CalibrateOptions::detect_pinned), kept from the
  /// estimator and every pass
  std::uint64_t pinned = 0;
  /// Samples the robust pass dropped (CalibrateOptions::robust), kept from the estimator and
  /// the assessment
  std::uint64_t robust_outliers = 0;
  ConverterLimits<S> limits;  ///< the limits found (detect_pinned)
  /// The robust pass's screening fit succeeded and its cut applied (robust_sigma set)
  bool robust = false;
  S robust_sigma = S(0);     ///< σ̂ of the robust pass, raw units (0 when it did not apply)
  Excitation<S> excitation;  ///< principal spreads of the accepted samples / fit_field_norm
  /// σ² (raw units²) of the samples: Method::consistent's, given or estimated. Empty for the
  /// others (least squares assumes 0; the AKF's Λ is of the algebraic residual). per_axis:
  /// the mean of noise_variance_axes.
  std::optional<S> noise_variance;
  /// (σx², σy², σz²), raw units²: Method::consistent's (isotropic: σ² three times).
  std::optional<Vector3<S>> noise_variance_axes;
  /// Σ, raw units²: Method::consistent's (ConsistentEstimator's Summary::noise_covariance:
  /// full for NoiseModel::full, diagonal otherwise).
  std::optional<Matrix3<S>> noise_covariance;
  Matrix3<S> covariance_b = Matrix3<S>::Zero();  ///< Cov(b̂), raw units² (the estimator's model)
  /// Cov(vec R̂), column-major, for the F of `calibration`
  Matrix9<S> covariance_R = Matrix9<S>::Zero();
  S condition = S(0);  ///< LS and consistent: the estimator's equilibrated normal matrix's; AKF: 0
  S lambda = S(0);     ///< AKF: Λ in raw units (those of y², raw⁴); 0 otherwise
  bool assessed = false;          ///< `quality` is filled
  CalibrationQuality<S> quality;  ///< the last pass (CalibrateOptions::assess): samples used

  /// Samples of the fit pass not used, whatever the reason.
  std::uint64_t rejected() const { return rejections.total() + pinned + robust_outliers; }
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

/// What calibrate() does with one sample of the fit and assessment passes.
enum class Verdict : std::uint8_t {
  use,       ///< into the estimator
  unusable,  ///< into the estimator, which refuses it (non-finite, out of range)
  pinned,    ///< at a converter limit: left out
  outlier,   ///< beyond the robust pass's cut: left out
};

/// The sample screen of calibrate(): usable(), the converter limits, the robust pass's cut.
template <class S>
struct SampleScreen {
  S sensor_range = S(0);
  ConverterLimits<S> limits;
  bool robust = false;  ///< the cut applies: |normalized_residual(cal, m)| ≤ cut
  Calibration<S> cal{};
  S cut = S(0);

  /// Usable and not pinned: the samples the statistics and the screening fit see.
  bool candidate(const Vector3<S>& m) const { return usable(m, sensor_range) && !limits.holds(m); }
  Verdict operator()(const Vector3<S>& m) const {
    if (!usable(m, sensor_range)) return Verdict::unusable;
    if (limits.holds(m)) return Verdict::pinned;
    if (robust && !(std::abs(normalized_residual(cal, m)) <= cut)) return Verdict::outlier;
    return Verdict::use;
  }
};

/// The robust pass's screening fits (robust_passes()). The first fits run over every
/// candidate and over those within 4·2⁻ʲ RMS spreads of their mean, j = 0..screening_fits − 2:
/// a fraction ε of far glitches inflates the spread to about √ε times their distance, so
/// some radius leaves the glitches out while keeping the clean samples, which lie within 2
/// spreads of their mean unless the board rests through most of the log.
constexpr int screening_fits = 7;
template <class S>
constexpr S screening_gate = S(4);
/// Each first fit is refitted over the candidates whose calibrated magnitude under it is
/// within this share of F (its band): a glitch far enough to steer a fit lies several F off
/// its ellipsoid; the clean samples that a gate left out (the far side of a log at rest
/// most of the time), or that a glitch bent the fit away from, lie well within.
template <class S>
constexpr S screening_band = S(0.5);

/// A fixed number of estimators with the same options.
template <class S, std::size_t J>
std::array<ConsistentEstimator<S>, J> estimators(
    const typename ConsistentEstimator<S>::Options& o) {
  std::array<ConsistentEstimator<S>, J> est;
  for (auto& e : est) e = ConsistentEstimator<S>(o);
  return est;
}

/// The robust pass's first three passes: the first screening fits (see screening_fits), their
/// refits, then per refit the candidates it explains and a histogram of the normalized
/// residuals of every candidate under it. The screening fit gives the cut: robust_threshold
/// times the robust σ̂ of its residuals. Without a first fit (every one refused) the screen
/// is left as it was: no cut.
template <class S, class Source>
void robust_passes(const CalibrateOptions<S>& options, Source& source,
                   const SampleStatistics<S>& stats, S F, SampleScreen<S>& screen,
                   CalibrateSummary<S>& out) {
  constexpr std::size_t J = screening_fits;
  // Consistent fits whatever the method: the residuals of a biased one are not noise alone.
  typename ConsistentEstimator<S>::Options eo = options.consistent_options(F);
  if (options.method != Method::consistent) eo.noise_variance.reset();
  eo.noise_model = NoiseModel::isotropic;  // a screen: the ratios need not be known yet
  eo.noise_variance_axes.reset();
  eo.noise_covariance.reset();
  eo.excitation.min_least_spread = S(0);  // F may be a glitch-inflated spread: the fit checks
  std::array<S, J> r2;  // squared radii, decreasing from +∞; none but it without a spread
  r2[0] = std::numeric_limits<S>::infinity();
  for (std::size_t j = 1; j < J; ++j) {
    const S r = std::ldexp(screening_gate<S>, 1 - static_cast<int>(j)) * stats.spread;
    r2[j] = std::isfinite(r) && r > S(0) ? r * r : S(-1);
  }
  std::array<Calibration<S>, J> cal{};
  std::array<bool, J> ok{};
  Vector3<S> m;
  typename ConsistentEstimator<S>::Summary s;
  {
    auto est = estimators<S, J>(eo);
    while (source(m))
      if (screen.candidate(m)) {
        const S d2 = (m - stats.mean).squaredNorm();
        for (std::size_t j = 0; j < J && d2 <= r2[j]; ++j) (void)est[j].add(m);
      }
    rewind(source);
    for (std::size_t j = 0; j < J; ++j) {
      // The sets are nested: one as large as the wider one's is the same set, the same fit.
      if (j > 0 && est[j].count() == est[j - 1].count()) continue;
      if ((ok[j] = est[j].solve(s) == Status::ok)) cal[j] = s.calibration;
    }
  }
  if (std::find(ok.begin(), ok.end(), true) == ok.end()) return;
  {
    auto est = estimators<S, J>(eo);
    const auto within = [](const Calibration<S>& c, const Vector3<S>& x, S share) {
      return std::abs(c.apply(x).norm() - c.field_norm) <= share * c.field_norm;
    };
    while (source(m))
      if (screen.candidate(m))
        for (std::size_t j = 0; j < J; ++j)
          if (ok[j] && within(cal[j], m, screening_band<S>)) (void)est[j].add(m);
    rewind(source);
    for (std::size_t j = 0; j < J; ++j)
      if (ok[j] && est[j].solve(s) == Status::ok) cal[j] = s.calibration;  // else the first
    std::array<OctaveHistogram, J> h;
    while (source(m))
      if (screen.candidate(m))
        for (std::size_t j = 0; j < J; ++j)
          if (ok[j]) h[j].add(std::abs(normalized_residual(cal[j], m)) / cal[j].field_norm);
    rewind(source);
    // Each refit's robust σ̂ (in units of its F); the sharpest sets a common cut, and the
    // refit that keeps the most candidates within it is the screening fit.
    std::array<double, J> sigma{};
    double sharpest = std::numeric_limits<double>::infinity();
    for (std::size_t j = 0; j < J; ++j)
      if (ok[j]) {
        // 1/Φ⁻¹(3/4): the MAD of a normal variable is 0.6745 σ. The floor keeps
        // rounding-level residuals (noise-free data) from being cut.
        sigma[j] = std::max(1.4826 * h[j].quantile(0.5),
                            std::sqrt(static_cast<double>(std::numeric_limits<S>::epsilon())));
        sharpest = std::min(sharpest, sigma[j]);
      }
    const double common = static_cast<double>(options.robust_threshold) * sharpest;
    std::array<double, J> kept{};
    double most = 0;
    for (std::size_t j = 0; j < J; ++j)
      if (ok[j]) most = std::max(most, kept[j] = h[j].at_or_below(common));
    std::size_t best = J;  // the widest radius within a thousandth of the most
    for (std::size_t j = 0; j < J && best == J; ++j)
      if (ok[j] && kept[j] >= most - most / 1024) best = j;
    if (best == J) return;
    const Calibration<S>& c = cal[best];
    const S sig = static_cast<S>(sigma[best]) * c.field_norm;
    if (!std::isfinite(sig)) return;  // most samples far off: nothing can be told apart
    screen.robust = true;
    screen.cal = c;
    screen.cut = options.robust_threshold * sig;
    out.robust = true;
    out.robust_sigma = sig;
  }
}

/// The fit pass of calibrate(): each sample by its verdict into the estimator or the
/// counts; `kept` sums the used samples about the statistics' mean (their spread).
template <class Estimator, class S, class Source>
void feed_pass(Estimator& est, Source& source, const SampleScreen<S>& screen,
               CalibrateSummary<S>& out, CentredSums<S>* kept) {
  Vector3<S> m;
  while (source(m)) {
    ++out.samples;
    switch (screen(m)) {
      case Verdict::pinned: ++out.pinned; break;
      case Verdict::outlier: ++out.robust_outliers; break;
      case Verdict::use:
        if (kept) kept->add(m);
        [[fallthrough]];
      case Verdict::unusable: (void)est.add(m); break;  // refusals counted by the estimator
    }
  }
}

/// The estimator's solve() into the summary.
template <class Estimator, class S>
Status solve_into(const Estimator& est, CalibrateSummary<S>& out, typename Estimator::Summary& s) {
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
/// estimator of options.method over the samples, then the quality figures of its
/// calibration over the samples it used (CalibrateOptions::assess). State is O(1) in the
/// number of samples; no heap, exceptions or I/O. The passes (CalibrateOptions::passes()):
///   1. (needs_statistics() or detect_pinned) the mean of the usable samples and each axis's
///      extremes: the converter limits (ConverterLimits), whose samples no later pass uses;
///   2. (needs_statistics()) the RMS spread (the provisional F) and the covariance about
///      the mean: SampleStatistics;
///   3. (the robust pass, CalibrateOptions::robust) the first screening fits;
///   4. (the robust pass) their refits;
///   5. (the robust pass) the normalized residuals under each refit: the screening fit and
///      the cut;
///   6. the fit: each sample into the estimator (its refusals counted), or counted as pinned
///      or beyond the cut, then its solve(). F unknown, the provisional F is the RMS spread
///      of the samples used, and the calibration is rescaled to det C̄⁻¹ = 1, Cov(vec R)
///      with it;
///   7. (assess) CalibrationQuality of that calibration over the samples used (for the AKF,
///      those its gate accepted: a second filter replays the first), and the limits on it
///      (check()).
/// Reading starts where the source stands; rewind() is called between passes, not after
/// the last. The summary is overwritten; its status is returned: the options' (validate());
/// invalid_argument for a null summary, or a source that cannot rewind when more than one
/// pass is needed; then the estimator's refusal (too_few_samples, weak_excitation,
/// singular, not_positive_definite, not_converged); weak_excitation by a limit on the last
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

  detail::SampleScreen<S> screen;
  screen.sensor_range = options.sensor_range;
  SampleStatistics<S> stats;
  if (options.needs_statistics() || options.detect_pinned) {
    detail::ExtremeScan<S> scan;
    Vector3<S> m;
    while (source(m))
      if (detail::usable(m, options.sensor_range)) scan.add(m);
    detail::rewind(source);
    if (options.detect_pinned)
      screen.limits = scan.template limits<ConverterLimits<S>>(options.pinned_min_repeats);
    out.limits = screen.limits;
    if (options.needs_statistics() && scan.count > 0) {
      // The mean is of every usable sample, pinned ones too: with some pinned it is only
      // the reference, corrected by the deviations' mean (CentredSums).
      detail::CentredSums<S> c(scan.mean());
      while (source(m))
        if (screen.candidate(m)) c.add(m);
      detail::rewind(source);
      stats = c.template statistics<SampleStatistics<S>>(!screen.limits.any());
    }
  }
  // Without a usable spread the provisional F is 1: the estimator then refuses on its own
  // terms (too few samples, no excitation).
  const bool given = options.field_norm > S(0);
  const auto provisional = [&](S spread) {
    return given ? options.field_norm : (spread > S(0) && std::isfinite(spread) ? spread : S(1));
  };
  S F = provisional(stats.spread);

  if (options.method == Method::akf) {
    AdaptiveKalmanFilter<S> akf(options.akf_options(F, &stats));
    typename AdaptiveKalmanFilter<S>::Summary s;
    detail::feed_pass<AdaptiveKalmanFilter<S>, S>(akf, source, screen, out, nullptr);
    out.status = detail::solve_into(akf, out, s);
    out.lambda = s.lambda;
  } else {
    if (options.uses_robust_pass()) detail::robust_passes(options, source, stats, F, screen, out);
    // The samples are summed whatever F is (it enters only solve()), so they go into an
    // estimator first and into one with the F of the samples used after: the move into an
    // empty estimator is exact (merge()).
    ConsistentEstimator<S> first(options.consistent_options(F));
    detail::CentredSums<S> kept(stats.mean);
    detail::feed_pass(first, source, screen, out, &kept);
    if (out.robust_outliers > 0)
      F = provisional(kept.template statistics<SampleStatistics<S>>(false).spread);
    ConsistentEstimator<S> est(options.consistent_options(F));
    (void)est.merge(first);  // into an empty estimator: a copy of the sums, exact
    typename ConsistentEstimator<S>::Summary s;
    out.status = detail::solve_into(est, out, s);
    out.rejections = first.rejections();  // a merge moves the sums, not the counts
    out.condition = s.condition;
    if (out.status == Status::ok && options.method == Method::consistent) {
      out.noise_variance = s.noise_variance;
      out.noise_variance_axes = s.noise_variance_axes;
      out.noise_covariance = s.noise_covariance;
    }
  }
  out.fit_field_norm = F;
  if (out.status != Status::ok) return out.status;

  if (!given) {
    if ((out.status = out.calibration.with_unit_determinant(out.calibration)) != Status::ok)
      return out.status;
    const S k2 = (out.calibration.field_norm / F) * (out.calibration.field_norm / F);
    out.covariance_R *= k2 * k2;  // R' = k² R
  }
  if (!options.assess) return out.status;
  detail::rewind(source);
  if (options.method == Method::akf) {
    // The filter's own gate decides as it goes: a second filter fed the same samples makes
    // the same decisions, so the figures cover the samples it accepted.
    AdaptiveKalmanFilter<S> replay(options.akf_options(F, &stats));
    out.quality = detail::quality_pass<S, CalibrationQuality<S>>(
        out.calibration, source, [&](const Vector3<S>& m) {
          const detail::Verdict v = screen(m);
          if (v == detail::Verdict::pinned) return false;
          return replay.add(m) == Status::ok && v == detail::Verdict::use;
        });
  } else {
    out.quality = detail::quality_pass<S, CalibrationQuality<S>>(
        out.calibration, source,
        [&screen](const Vector3<S>& m) { return screen(m) == detail::Verdict::use; });
  }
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
  return detail::statistics_passes<S, SampleStatistics<S>>(source, detail::Usable<S>{sensor_range});
}

/// CalibrationQuality of `cal` over the samples in [first, last) that are finite and, when
/// sensor_range > 0, inside it: the last pass of calibrate(), for a calibration from
/// elsewhere (another solver, a file). CalibrateOptions::check() applies its limits.
template <class S, class Iterator>
CalibrationQuality<S> calibration_quality(const Calibration<S>& cal, Iterator first, Iterator last,
                                          S sensor_range = S(0)) {
  detail::RangeSource<S, Iterator> source(first, last);
  return detail::quality_pass<S, CalibrationQuality<S>>(cal, source,
                                                        detail::Usable<S>{sensor_range});
}

}  // namespace magarray
