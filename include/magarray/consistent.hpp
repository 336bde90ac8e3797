// The consistent streaming ellipsoid fit: adjusted least squares of the 9-parameter model
// (docs/design.md §4.2).
#pragma once

#include <magarray/config.hpp>
#include <magarray/detail/compensated_sum.hpp>
#include <magarray/detail/monomials.hpp>
#include <magarray/detail/state_blob.hpp>
#include <magarray/detail/symmetric_eigen.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/excitation.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <optional>
#include <type_traits>

namespace magarray {

namespace detail {

/// A usable noise covariance: finite (its symmetrized form too: no entry near the scalar's
/// overflow), with a non-negative diagonal and symmetric to 64 ε of its largest entry, and
/// positive semi-definite to 64 ε of its largest eigenvalue (a given Σ is rounded arithmetic).
template <class S>
bool is_covariance(const Matrix3<S>& c) {
  const Matrix3<S> s = symmetrized(c);
  if (!all_finite(c) || !all_finite(s)) return false;
  const S tol = S(64) * std::numeric_limits<S>::epsilon() * c.cwiseAbs().maxCoeff();
  if (!(c.diagonal().minCoeff() >= -tol)) return false;
  if (!((c - c.transpose()).cwiseAbs().maxCoeff() <= tol)) return false;
  const auto es = symmetric_eigen(s);
  return es.converged && es.values(0) >= -S(64) * std::numeric_limits<S>::epsilon() *
                                             std::max(S(0), es.values.maxCoeff());
}

/// Options of ConsistentEstimator<S, T> (docs/design.md §8).
template <class S>
struct ConsistentOptions {
  /// F, the field magnitude in raw units. Required (> 0): R and F² trade freely, so
  /// with F unknown pass any F and use Calibration::with_unit_determinant().
  S field_norm = S(0);
  /// σ², per-axis noise variance of the samples fed, raw units². Empty: estimated
  /// from the data. 0: plain batch LS of eq. (16) (the biased baseline). Isotropic only.
  std::optional<S> noise_variance;
  /// isotropic: one σ² for every axis. per_axis: Σ = diag(σx², σy², σz²) in the raw frame of
  /// the samples fed (docs/design.md §4.5): given (noise_variance_axes), or estimated: the
  /// ratios σa²/σ̄² from the second differences of consecutive samples, which must come
  /// from a continuous motion in time order, and the level σ̄² from the data as for isotropic.
  NoiseModel noise_model = NoiseModel::isotropic;
  /// per_axis: (σx², σy², σz²), raw units², if known. Empty: estimated.
  std::optional<Vector3<S>> noise_variance_axes;
  /// full: Σ, raw units², if known (symmetric to rounding, positive semi-definite; its
  /// symmetric part is used). Empty: estimated, its shape from the second differences'
  /// outer products and its level from the data, as for per_axis.
  std::optional<Matrix3<S>> noise_covariance;
  /// Fewest samples for a fit (never fewer than 10: 9 unknowns, plus one for σ²).
  std::uint64_t min_samples = 10;
  /// Full scale of the sensor, raw units (≥ 0): a sample with any |component| ≥
  /// sensor_range is saturated and refused (out_of_range). 0 (default): no check.
  S sensor_range = S(0);
  /// solve() refuses (weak_excitation) samples whose smallest principal spread is below
  /// this fraction of F (excitation.hpp). Default 0.05.
  ExcitationThreshold<S> excitation;

  /// Options of the plain least-squares baseline of eq. (16): σ² forced to 0.
  static ConsistentOptions least_squares(S f) {
    ConsistentOptions o;
    o.field_norm = f;
    o.noise_variance = S(0);
    return o;
  }

  /// Status::ok, or the first invalid option: invalid_field_norm (F not positive
  /// finite), invalid_argument (σ² negative or not finite, a negative or non-finite
  /// sensor_range or excitation threshold, an unknown noise_model, a noise given for
  /// another model, a noise_covariance not symmetric positive semi-definite).
  Status validate() const {
    if (!(std::isfinite(field_norm) && field_norm > S(0))) return Status::invalid_field_norm;
    if (noise_variance && !(std::isfinite(*noise_variance) && *noise_variance >= S(0)))
      return Status::invalid_argument;
    if (noise_model != NoiseModel::isotropic && noise_model != NoiseModel::per_axis &&
        noise_model != NoiseModel::full)
      return Status::invalid_argument;
    if ((noise_variance && noise_model != NoiseModel::isotropic) ||
        (noise_variance_axes && noise_model != NoiseModel::per_axis) ||
        (noise_covariance && noise_model != NoiseModel::full))
      return Status::invalid_argument;
    if (noise_variance_axes &&
        !(detail::all_finite(*noise_variance_axes) && noise_variance_axes->minCoeff() >= S(0)))
      return Status::invalid_argument;
    if (noise_covariance && !detail::is_covariance(*noise_covariance))
      return Status::invalid_argument;
    if (!(std::isfinite(sensor_range) && sensor_range >= S(0))) return Status::invalid_argument;
    if (!(std::isfinite(excitation.min_least_spread) && excitation.min_least_spread >= S(0)))
      return Status::invalid_argument;
    return Status::ok;
  }
};

/// What ConsistentEstimator<S, T>::solve() reports: everything one fit produces, and why there is
/// none (`status`). Covariances are first order in σ (homoscedastic algebraic residual, σ² taken as
/// exact): Cov(x̂) ≈ (ē²/n) Ψ̄_hh(σ²)⁻¹ with ē² the mean squared algebraic residual, mapped to b and
/// R by the Jacobian of eqs. (25-27). count, rejections and excitation are always filled; the fit's
/// fields only on Status::ok.
template <class S>
struct ConsistentSummary {
  Status status = Status::too_few_samples;
  Calibration<S> calibration{};  ///< R, b, C̄⁻¹, F
  S noise_variance = S(0);       ///< σ² used (given, 0 for LS, or estimated), raw units²
  /// (σx², σy², σz²) used, raw units²; isotropic: σ² three times. noise_variance is their mean.
  Vector3<S> noise_variance_axes = Vector3<S>::Zero();
  /// Σ used, raw units²: σ² I (isotropic), diag(noise_variance_axes) (per_axis), or the full
  /// matrix (full), whose diagonal is noise_variance_axes.
  Matrix3<S> noise_covariance = Matrix3<S>::Zero();
  /// per_axis or full with the shape estimated: the noise variance the second differences show
  /// (mean over the axes of E[Δ²m̃_a]/6) over σ̄² of the fit. About 1 for white noise and a
  /// smooth motion; above max_roughness solve() refuses (rough_motion). Otherwise 0 (also
  /// when the noise is below the solve's resolution, about ε of T relative to the samples'
  /// spread: σ̄² is then the differences' own level).
  S roughness = S(0);
  Matrix3<S> covariance_b = Matrix3<S>::Zero();  ///< Cov(b̂), raw units²
  /// Cov(vec R̂), vec column-major (R dimensionless for F in raw units)
  Matrix9<S> covariance_R = Matrix9<S>::Zero();
  S residual_rms = S(0);     ///< RMS over the samples of residual(m̃) (dimensionless)
  S condition = S(0);        ///< largest/smallest eigenvalue of the equilibrated 9x9 normal matrix
  std::uint64_t count = 0;   ///< accepted samples
  Rejections rejections;     ///< refused samples by reason
  Excitation<S> excitation;  ///< principal spreads of the samples

  /// Normalized algebraic residual of one sample under this estimate:
  /// e = ((m̃ − b)ᵀ R (m̃ − b) − F²) / F² ≈ 2 (‖C̄⁻¹(m̃ − b)‖ − F) / F. It is the residual
  /// h x − y of eq. (16) times r11/F².
  S residual(const Vector3<S>& m) const {
    const Vector3<S> d = m - calibration.b;
    const S F2 = calibration.field_norm * calibration.field_norm;
    return (d.dot(calibration.R * d) - F2) / F2;
  }
  /// First-order standard deviation of residual(m̃) due to the noise alone,
  /// 2 ‖Σ^½ R (m̃ − b)‖ / F² (isotropic: 2 σ ‖R (m̃ − b)‖ / F²); residual / residual_std is
  /// ~N(0, 1) for inliers (0 for the LS baseline, whose σ² is 0).
  S residual_std(const Vector3<S>& m) const {
    const S F2 = calibration.field_norm * calibration.field_norm;
    const Vector3<S> g = calibration.R * (m - calibration.b);
    const Vector3<S>& v = noise_variance_axes;
    const Matrix3<S>& c = noise_covariance;
    if (c(0, 1) != S(0) || c(0, 2) != S(0) || c(1, 2) != S(0))
      return S(2) * std::sqrt(std::max(S(0), g.dot(c * g))) / F2;
    if (v(0) == v(1) && v(1) == v(2)) return S(2) * std::sqrt(noise_variance) * g.norm() / F2;
    return S(2) * std::sqrt(g.cwiseAbs2().dot(v)) / F2;
  }
};

}  // namespace detail

/// The accumulated state of a ConsistentEstimator: sums Σ u^α of u = (m̃ − centre)·inv_scale,
/// α in the graded lexicographic order of detail::monomial_index (index 0 is the count).
template <class S>
struct ConsistentMoments {
  std::uint64_t count = 0;
  Vector3<S> centre = Vector3<S>::Zero();
  S scale = S(1);      ///< the frame's scale, ≈ 1/inv_scale
  S inv_scale = S(1);  ///< the exact multiplier add() applies: u = (m̃ − centre)·inv_scale
  Eigen::Array<S, 35, 1> sums = Eigen::Array<S, 35, 1>::Zero();
};

/// Consistent (bias-free) streaming fit of the ellipsoid model y = h x + v of eq. (16)
/// by adjusted least squares (Markovsky, Kukush & Van Huffel 2004), docs/design.md §4.2.
///
/// Model: m̃ = m + η, η ~ N(0, σ² I), (m − b)ᵀ R (m − b) = F². Plain LS solves
/// Σ hᵀh x = Σ hᵀy; both sides hold monomials of the noisy m̃ of degree ≤ 4, so their
/// expectation carries terms in σ² and the fit a bias ∝ σ² that more samples never
/// remove. Here every monomial is replaced by its unbiased Hermite counterpart
/// (x² → x² − σ², x³ → x³ − 3σ²x, x⁴ → x⁴ − 6σ²x² + 3σ⁴, products of axes multiply),
/// giving the corrected moment matrix Ψ(σ²) of z = [x², h]; the estimate solves the
/// corrected 9x9 normal equations Ψ_hh(σ²) x = −Ψ_h,x²(σ²). With σ² = 0 this is plain
/// batch LS of eq. (16). When σ² is not given it is estimated as the smallest
/// positive root of λ_min(Ψ(σ²)) = 0 (the corrected moments of noise-free points on
/// a quadric are singular).
///
/// Per-axis noise (Options::noise_model = per_axis): axis a's corrections use σa² = ρa σ̄²,
/// so with the ratios ρ known Ψ is again a polynomial in one unknown σ̄² and the same root
/// search finds it. The 35 sums cannot tell the ratios (docs/design.md §4.5), so they come
/// from the samples' second differences Δ²m̃_k = m̃_k − 2 m̃_k−1 + m̃_k−2, whose variance per
/// axis is 6 σa² plus the motion's, negligible for a continuous motion sampled densely
/// (Summary::roughness checks it): six more sums, O(1) per sample.
///
/// Full noise covariance (noise_model = full): Σ = σ̄² Ρ with Ρ a symmetric shape of mean
/// diagonal 1; the corrections are Isserlis' pairings (detail::kPairingTermTable) in place
/// of the axes' Hermite polynomials, and Ρ comes from the second differences' outer
/// products (three more sums, of the cross products).
///
/// State: the 35 sums Σ u^α, |α| ≤ 4, of the preconditioned samples u = (m̃ − c)/s.
/// The frame (c, s) follows the data (the samples' mean and RMS spread, re-fitted when
/// the count reaches a power of two and the frame is off by more than 1/8 of the spread);
/// every change of frame transforms the sums exactly (binomial expansion). Summation is
/// cascaded: 8 samples are summed plainly into a block, then the block is folded into
/// the total with an error-free transformation (Knuth's TwoSum), so the total carries its
/// own rounding error: it stays accurate to about ε over any number of samples, and
/// its hi + lo pair holds more than S's precision (which a wider solve scalar T uses).
///
/// Units: samples, b and σ in raw units; σ² is the per-axis noise variance of the
/// samples actually fed (σ²/N for the average of N equal sensors). Not internally
/// synchronized.
template <class S>
class AdaptiveKalmanFilter;

template <class S, class T = S>
class ConsistentEstimator {
  static_assert(std::is_same_v<S, float> || std::is_same_v<S, double>,
                "ConsistentEstimator<S> supports S = float or double");
  static_assert((std::is_same_v<T, float> || std::is_same_v<T, double>)&&sizeof(T) >= sizeof(S),
                "the solve scalar T must be float or double and at least as precise as S");

 public:
  using Scalar = S;       ///< samples, sums and results
  using SolveScalar = T;  ///< the O(1) solve in solve()/calibration()/noise_variance()
  using Sums = Eigen::Array<S, 36, 1>;  ///< 35 monomial sums, padded to 36 for SIMD
  using Moments = ConsistentMoments<S>;

  /// Options (validate() says whether they are usable; the constructor records it) and
  /// results: independent of the solve scalar T.
  using Options = detail::ConsistentOptions<S>;
  using Summary = detail::ConsistentSummary<S>;

  /// Samples summed plainly before being folded into the compensated total.
  static constexpr std::uint32_t block_size = 8;
  static_assert((block_size & (block_size - 1)) == 0 && block_size <= 16,
                "every power of two from 16 on must end a block (the frame refit flushes there)");
  /// Fewest samples accepted for a fit: 9 unknowns, plus one for σ².
  static constexpr std::uint64_t minimum_samples = 10;
  /// Largest Summary::roughness with which estimated per-axis ratios are used: above it the
  /// motion, not the noise, dominates the second differences (solve() refuses: rough_motion).
  static constexpr double max_roughness = 1.5;

  ConsistentEstimator() : ConsistentEstimator(Options{}) {}
  explicit ConsistentEstimator(const Options& options)
      : options_(options), options_status_(options.validate()) {
    reset();
  }

  const Options& options() const { return options_; }
  /// Status::ok when the options are valid; otherwise what every add() and solve() returns.
  Status options_status() const { return options_status_; }
  /// Number of samples accepted since construction or reset().
  std::uint64_t count() const { return n_; }
  /// Current internal frame (diagnostics): samples enter as u = (m̃ − centre)/scale.
  /// It moves with the data; results never depend on it beyond rounding.
  const Vector3<S>& centre() const { return centre_; }
  S scale() const { return scale_; }
  /// The exact multiplier add() applies: u = (m̃ − centre)·inv_scale (≈ 1/scale).
  S inv_scale() const { return inv_scale_; }

  /// The sums of moments() (index 0 the count) as hi + lo rounded once in the solve scalar
  /// T: when T is wider than S they keep the compensated total's extra precision. The AKF's
  /// information form solves from them (akf.hpp).
  std::array<T, detail::kMonomials> wide_sums() const {
    Sums hi, lo;
    folded(hi, lo);
    std::array<T, detail::kMonomials> out{};
    for (int i = 0; i < detail::kMonomials; ++i)
      out[static_cast<std::size_t>(i)] = static_cast<T>(hi(i)) + static_cast<T>(lo(i));
    return out;
  }

  /// Forget every sample (options are kept) and the rejection counts.
  void reset() {
    rejections_ = Rejections{};
    block_.setZero();
    hi_.setZero();
    lo_.setZero();
    centre_.setZero();
    scale_ = S(1);
    inv_scale_ = S(1);
    n_ = 0;
    block_n_ = 0;
    reset_differences();
  }

  /// Accumulate one sample: 35 monomials added to the block sums. Refused, state
  /// unchanged, and counted by reason (rejections()): non_finite_sample (NaN/Inf),
  /// out_of_range (saturated: Options::sensor_range; or a finite sample whose offset
  /// from the frame centre overflows S).
  Status add(const Vector3<S>& m) {
    if (options_status_ != Status::ok) return options_status_;
    Status st;
    if (options_.sensor_range > S(0) && !(m.cwiseAbs().maxCoeff() < options_.sensor_range))
      st = detail::all_finite(m) ? Status::out_of_range : Status::non_finite_sample;
    else
      st = add_sample(m);
    if (st == Status::ok && options_.noise_model != NoiseModel::isotropic) add_difference(m);
    rejections_.record(st);
    return st;
  }

  /// Refused samples by reason since construction or reset().
  const Rejections& rejections() const { return rejections_; }

  /// The motion seen so far: principal spreads of the samples (excitation.hpp), from
  /// the first and second moments among the sums.
  Excitation<S> excitation() const {
    if (n_ == 0) return Excitation<S>{};
    Sums hi, lo;
    folded(hi, lo);
    const Sums t = hi + lo;
    const S n = total_weight(t);
    const Vector3<S> mean = first_moments(t) / n;
    Matrix3<S> cov;
    cov << t(4), t(5), t(6), t(5), t(7), t(8), t(6), t(8), t(9);
    cov = (cov / n - mean * mean.transpose()) * (scale_ * scale_);
    return detail::excitation_from_covariance(cov, options_.field_norm, n_);
  }

  /// Add the samples of another estimator (its options are ignored). The sums of both
  /// are transformed exactly into a common frame (the pooled mean and spread) and added,
  /// so a merge equals one pass over both streams up to rounding. Status::out_of_range
  /// (state unchanged) if the frames are so far apart that the transformed sums overflow.
  /// The second differences (per_axis, full) of both add up, less the two across the seam; other
  /// is taken as the later stream: the next add() continues its chain. Other's differences
  /// join only when it collected what this one uses: an isotropic stream has none, a per_axis
  /// one no cross products (a full estimator keeps its own rather than dilute them).
  Status merge(const ConsistentEstimator& other) {
    if (other.n_ == 0) return Status::ok;
    const NoiseModel mine = options_.noise_model, theirs = other.options_.noise_model;
    const bool differences_join =
        mine == theirs || (mine == NoiseModel::per_axis && theirs == NoiseModel::full);
    const Vector3<S> zero = Vector3<S>::Zero();
    const Vector3<S>& o_d2_hi = differences_join ? other.d2_hi_ : zero;
    const Vector3<S>& o_d2_lo = differences_join ? other.d2_lo_ : zero;
    const Vector3<S>& o_d2x_hi = differences_join ? other.d2x_hi_ : zero;
    const Vector3<S>& o_d2x_lo = differences_join ? other.d2x_lo_ : zero;
    const std::uint64_t o_d2_n = differences_join ? other.d2_n_ : 0;
    if (n_ == 0) {
      block_ = other.block_;
      hi_ = other.hi_;
      lo_ = other.lo_;
      centre_ = other.centre_;
      scale_ = other.scale_;
      inv_scale_ = other.inv_scale_;
      n_ = other.n_;
      block_n_ = other.block_n_;
      recent_ = other.recent_;
      chain_ = other.chain_;
      d2_hi_ = o_d2_hi;
      d2_lo_ = o_d2_lo;
      d2x_hi_ = mine == NoiseModel::full ? o_d2x_hi : zero;
      d2x_lo_ = mine == NoiseModel::full ? o_d2x_lo : zero;
      d2_n_ = o_d2_n;
      return Status::ok;
    }
    Sums ahi, alo, bhi, blo;
    folded(ahi, alo);
    other.folded(bhi, blo);
    // Pooled mean and spread in raw units, from each side's first and second moments.
    const S na = static_cast<S>(n_), nb = static_cast<S>(other.n_);
    const Vector3<S> ma = centre_ + scale_ * first_moments(ahi + alo) / na;
    const Vector3<S> mb = other.centre_ + other.scale_ * first_moments(bhi + blo) / nb;
    const Vector3<S> mean = (na * ma + nb * mb) / (na + nb);
    const S va = spread_squared(ahi + alo, na) * scale_ * scale_ + (ma - mean).squaredNorm();
    const S vb =
        spread_squared(bhi + blo, nb) * other.scale_ * other.scale_ + (mb - mean).squaredNorm();
    S s = std::sqrt((na * va + nb * vb) / (na + nb));
    if (!(std::isfinite(s) && s > S(0))) s = scale_;
    const Vector3<S> c = mean;
    const S inv = S(1) / s;
    transform_total(ahi, alo, centre_, inv_scale_, c, inv);
    transform_total(bhi, blo, other.centre_, other.inv_scale_, c, inv);
    if (!(ahi.allFinite() && alo.allFinite() && bhi.allFinite() && blo.allFinite()))
      return Status::out_of_range;
    Vector3<S> d2_hi = d2_hi_, d2_lo = d2_lo_, d2x_hi = d2x_hi_, d2x_lo = d2x_lo_;
    detail::compensated_add(d2_hi, d2_lo, o_d2_hi);
    d2_lo += o_d2_lo;
    if (mine == NoiseModel::full) {
      detail::compensated_add(d2x_hi, d2x_lo, o_d2x_hi);
      d2x_lo += o_d2x_lo;
    }
    if (!(detail::all_finite(d2_hi) && detail::all_finite(d2_lo) && detail::all_finite(d2x_hi) &&
          detail::all_finite(d2x_lo)))
      return Status::out_of_range;
    detail::compensated_add(ahi, alo, bhi);
    alo += blo;
    hi_ = ahi;
    lo_ = alo;
    block_.setZero();
    block_n_ = 0;
    centre_ = c;
    scale_ = s;
    inv_scale_ = inv;
    n_ += other.n_;
    // The other stream's second differences join, and it is taken as the later stream: its
    // last samples are the chain the next add() continues.
    d2_hi_ = d2_hi;
    d2_lo_ = d2_lo;
    d2x_hi_ = d2x_hi;
    d2x_lo_ = d2x_lo;
    d2_n_ += o_d2_n;
    recent_ = other.recent_;
    chain_ = other.chain_;
    return Status::ok;
  }

  // --- Save / restore ---------------------------------------------------------------
  /// Format version of a saved state; a blob of another version is refused.
  /// 2: per-axis noise (Options::noise_model, noise_variance_axes; the second differences).
  /// 3: a full noise covariance (Options::noise_covariance; the differences' cross products).
  static constexpr std::uint16_t state_version = 3;
  static constexpr std::uint32_t state_magic = 0x5343414Du;  // "MACS" in little-endian bytes
  /// Exact size of a saved state: header, options, sums and frame, the second differences,
  /// CRC-32 of the rest.
  static constexpr std::size_t state_bytes = detail::BlobFormat::header_bytes +
                                             (4 + 3 + 1 + 1 + 3 * 36) * sizeof(S) + 1 + 8 +  //
                                             8 + 4 +                                         //
                                             1 + 1 + 3 * sizeof(S) +                         //
                                             (6 + 6) * sizeof(S) + 1 + 8 +                   //
                                             1 + (9 + 6) * sizeof(S) +                       //
                                             4;

  /// Writes the whole estimator (options included; not the rejection counts) into
  /// out[0, state_bytes); nothing else is touched. Status::size_mismatch when capacity <
  /// state_bytes. Native byte order.
  Status save(std::uint8_t* out, std::size_t capacity) const {
    detail::ByteWriter w;
    if (const Status st = blob_format().begin(out, capacity, w); st != Status::ok) return st;
    for (S v : {options_.field_norm, options_.noise_variance.value_or(S(0)), options_.sensor_range,
                options_.excitation.min_least_spread})
      w.put(v);
    w.put(static_cast<std::uint8_t>(options_.noise_variance.has_value()));
    w.put(options_.min_samples);
    for (int i = 0; i < 3; ++i) w.put(centre_(i));
    w.put(scale_);
    w.put(inv_scale_);
    for (const Sums* a : {&block_, &hi_, &lo_})
      for (int i = 0; i < 36; ++i) w.put((*a)(i));
    w.put(n_);
    w.put(block_n_);
    w.put(static_cast<std::uint8_t>(options_.noise_model));
    w.put(static_cast<std::uint8_t>(options_.noise_variance_axes.has_value()));
    const Vector3<S> axes = options_.noise_variance_axes.value_or(Vector3<S>::Zero());
    for (const Vector3<S>* v : {&axes, &recent_[0], &recent_[1], &d2_hi_, &d2_lo_})
      for (int i = 0; i < 3; ++i) w.put((*v)(i));
    w.put(chain_);
    w.put(d2_n_);
    // 3: the given Σ (all nine entries, row by row: validate() allows rounding asymmetry,
    // and a restored estimator holds it as given) and the differences' cross products.
    w.put(static_cast<std::uint8_t>(options_.noise_covariance.has_value()));
    const Matrix3<S> cov = options_.noise_covariance.value_or(Matrix3<S>::Zero());
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) w.put(cov(i, j));
    for (const Vector3<S>* v : {&d2x_hi_, &d2x_lo_})
      for (int i = 0; i < 3; ++i) w.put((*v)(i));
    return blob_format().end(out, w);
  }

  /// Replaces the whole estimator (options included) by a saved one. Refused, leaving
  /// it untouched: corrupt_state (truncated, damaged, or an impossible state) or
  /// version_mismatch (another format version, or saved with another scalar type).
  Status restore(const std::uint8_t* in, std::size_t size) {
    detail::ByteReader r;
    if (const Status st = blob_format().open(in, size, r); st != Status::ok) return st;
    Options o;
    if (!read_options(r, o)) return Status::corrupt_state;
    Vector3<S> c;
    for (int i = 0; i < 3; ++i) c(i) = r.get<S>();
    const S sc = r.get<S>(), inv = r.get<S>();
    Sums a[3];
    for (Sums& x : a)
      for (int i = 0; i < 36; ++i) x(i) = r.get<S>();
    const auto n = r.get<std::uint64_t>();
    const auto bn = r.get<std::uint32_t>();
    const auto model = r.get<std::uint8_t>();
    const auto has_axes = r.get<std::uint8_t>();
    Vector3<S> v[5];  // axes, recent_[0], recent_[1], d2_hi_, d2_lo_
    for (Vector3<S>& x : v)
      for (int i = 0; i < 3; ++i) x(i) = r.get<S>();
    const auto chain = r.get<std::uint8_t>();
    const auto d2n = r.get<std::uint64_t>();
    const auto has_cov = r.get<std::uint8_t>();
    Matrix3<S> cov;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) cov(i, j) = r.get<S>();
    Vector3<S> x[2];  // d2x_hi_, d2x_lo_
    for (Vector3<S>& y : x)
      for (int i = 0; i < 3; ++i) y(i) = r.get<S>();
    MAGARRAY_ASSERT(r.size() == state_bytes - 4);
    if (has_axes > 1 || has_cov > 1) return Status::corrupt_state;
    o.noise_model = static_cast<NoiseModel>(model);
    if (has_axes) o.noise_variance_axes = v[0];
    if (has_cov) o.noise_covariance = cov;
    if (o.validate() != Status::ok) return Status::corrupt_state;
    const bool finite = detail::all_finite(c) && std::isfinite(sc) && std::isfinite(inv) &&
                        a[0].allFinite() && a[1].allFinite() && a[2].allFinite();
    if (!finite || !(sc > S(0)) || !(inv > S(0)) || bn >= block_size || bn > n ||
        a[0](35) != S(0) || a[1](35) != S(0) || a[2](35) != S(0))
      return Status::corrupt_state;
    // The second differences: finite and non-negative; chain_ samples held, of the n taken,
    // and at most one difference per sample after the chain's first two.
    const bool differences_valid = detail::all_finite(v[1]) && detail::all_finite(v[2]) &&
                                   detail::all_finite(v[3]) && detail::all_finite(v[4]) &&
                                   (v[3] + v[4]).minCoeff() >= S(0) && detail::all_finite(x[0]) &&
                                   detail::all_finite(x[1]) && chain <= 2 && chain <= n && d2n <= n;
    if (!differences_valid) return Status::corrupt_state;
    // Cross products are full's alone. (Not required: D positive semi-definite, as rounded
    // sums of samples near the scalar's range can leave it indefinite.)
    if (!(o.noise_model == NoiseModel::full ||
          ((x[0].array() == S(0)).all() && (x[1].array() == S(0)).all())))
      return Status::corrupt_state;
    options_ = o;
    options_status_ = Status::ok;
    centre_ = c;
    scale_ = sc;
    inv_scale_ = inv;
    block_ = a[0];
    hi_ = a[1];
    lo_ = a[2];
    n_ = n;
    block_n_ = bn;
    recent_[0] = v[1];
    recent_[1] = v[2];
    d2_hi_ = v[3];
    d2_lo_ = v[4];
    d2x_hi_ = x[0];
    d2x_lo_ = x[1];
    chain_ = chain;
    d2_n_ = d2n;
    rejections_ = Rejections{};
    return Status::ok;
  }

  /// The accumulated sums in the current frame (partial block included).
  Moments moments() const {
    Sums hi, lo;
    folded(hi, lo);
    Moments m;
    m.count = n_;
    m.centre = centre_;
    m.scale = scale_;
    m.inv_scale = inv_scale_;
    m.sums = (hi + lo).template head<35>();
    return m;
  }

  /// The fit and its quality figures, or why there is none (also in summary.status):
  /// the options' status, too_few_samples, weak_excitation (Options::excitation: too
  /// little motion; see excitation()), singular (the normal matrix is numerically
  /// singular: too little excitation), not_positive_definite (the corrected matrix, or
  /// the ellipsoid found, is not positive definite), not_converged (the σ² root search
  /// failed).
  Status solve(Summary& summary) const {
    summary.count = n_;
    summary.rejections = rejections_;
    summary.excitation = excitation();
    summary.status = solve_fit(summary);
    return summary.status;
  }

  /// The calibration, empty until the data determine it (see solve() for the reasons).
  std::optional<Calibration<S>> calibration() const {
    Summary s;
    if (solve_fit(s) != Status::ok) return std::nullopt;
    return s.calibration;
  }

  /// σ² (raw units²): the given value, or the estimate from the data (the same for any valid F);
  /// per_axis and full: the mean of the three axes'. Status: the options' status
  /// (invalid_field_norm, invalid_argument), too_few_samples, singular, not_converged,
  /// rough_motion.
  Status noise_variance(S& out) const {
    Vector3<S> axes;
    const Status st = noise_variance_axes(axes);
    if (st == Status::ok)
      out = options_.noise_model == NoiseModel::isotropic ? axes(0) : axes.mean();
    return st;
  }
  std::optional<S> noise_variance() const {
    S v;
    if (noise_variance(v) != Status::ok) return std::nullopt;
    return v;
  }
  /// (σx², σy², σz²), raw units²: given, or estimated (isotropic: σ² three times; full:
  /// the diagonal of noise_covariance()). The same statuses as noise_variance().
  Status noise_variance_axes(Vector3<S>& out) const {
    Matrix3<S> c;
    const Status st = noise_covariance(c);
    if (st == Status::ok) out = c.diagonal();
    return st;
  }
  /// Σ, raw units²: given, or estimated (isotropic: σ² I; per_axis: diagonal). The same
  /// statuses as noise_variance().
  Status noise_covariance(Matrix3<S>& out) const {
    Status st = options_status_;
    if (st != Status::ok) return st;
    if (options_.noise_variance) {
      out = Matrix3<S>::Identity() * *options_.noise_variance;
      return Status::ok;
    }
    if (options_.noise_variance_axes) {
      out = options_.noise_variance_axes->asDiagonal();
      return Status::ok;
    }
    if (options_.noise_covariance) {
      out = detail::symmetrized(*options_.noise_covariance);
      return Status::ok;
    }
    Problem p;
    Noise nz;
    st = prepare_noise(p, nz);
    if (st != Status::ok) return st;
    out = nz.raw_covariance(inv_scale_);
    return Status::ok;
  }

 private:
  // The AKF's information form keeps its sums in an estimator of its own, and adds to it
  // through add_sample(): it has made add()'s checks, and counts refusals itself.
  template <class>
  friend class AdaptiveKalmanFilter;

  /// The options as save() wrote them; false for options no estimator could have.
  static bool read_options(detail::ByteReader& r, Options& o) {
    o.field_norm = r.get<S>();
    const S sigma2 = r.get<S>();
    o.sensor_range = r.get<S>();
    o.excitation.min_least_spread = r.get<S>();
    const auto has_sigma2 = r.get<std::uint8_t>();
    o.min_samples = r.get<std::uint64_t>();
    if (has_sigma2 > 1) return false;
    if (has_sigma2) o.noise_variance = sigma2;
    return o.validate() == Status::ok;
  }

  static constexpr detail::BlobFormat blob_format() {
    return detail::BlobFormat{state_magic, state_version, sizeof(S), state_bytes};
  }

  /// Largest |u| accepted into the sums before the scale is widened: u⁴ ≤ 2^64 leaves
  /// float 2^64 samples of headroom below its overflow.
  static constexpr S max_coordinate() { return S(65536); }

  using Matrix10T = Eigen::Matrix<T, 10, 10>;
  using Vector10T = Eigen::Matrix<T, 10, 1>;
  using Matrix9T = Matrix9<T>;
  using Vector9T = Vector9<T>;

  /// The noise of one solve: its covariance in the frame is t·rho (isotropic: rho = I;
  /// per_axis: diagonal).
  struct Noise {
    Matrix3<T> rho = Matrix3<T>::Identity();  // Σ/σ̄², mean diagonal 1
    T t = T(0);                               // σ̄²/s²
    T roughness = T(0);                       // Summary::roughness (estimated ratios only)
    Matrix3<S> raw_covariance(S inv) const {
      return (rho * (t / (T(inv) * T(inv)))).template cast<S>();
    }
  };

  /// The corrected moments as a matrix polynomial Ψ(t) = P0 + t P1 + t² P2 in the frame's
  /// noise variance t = σ²/s², equilibrated by D = diag(Ψ(0))^-1/2 (Ψ and DΨD have the
  /// same inertia, so the σ² root is unchanged).
  struct Problem {
    Matrix10T P0, P1, P2;  // equilibrated
    Vector10T D;           // equilibration
    Matrix10T raw0;        // Ψ̄(0) unequilibrated (mean moments), for the residual
    T t_max = T(0);        // λ_min(Ψ(t_max)) ≤ 0: a zero on the diagonal
  };

  MAGARRAY_ALWAYS_INLINE Status add_sample(const Vector3<S>& m) {
    if (n_ == 0) return add_first(m);
    const S x = (m(0) - centre_(0)) * inv_scale_, y = (m(1) - centre_(1)) * inv_scale_,
            z = (m(2) - centre_(2)) * inv_scale_;
    // One test catches NaN, Inf and far samples alike; they take the slow path.
    const S L = max_coordinate();
    if (!(std::abs(x) <= L && std::abs(y) <= L && std::abs(z) <= L))
      return add_far(m, Vector3<S>(x, y, z));
    accumulate(x, y, z);
    ++n_;
    if (++block_n_ == block_size) end_block();
    return Status::ok;
  }

  /// add_sample() with weight w: the 35 monomials times w (the AKF's information form
  /// under forgetting, weighted_ on). Out of line, as is that path.
  Status add_weighted(const Vector3<S>& m, S w) {
    if (n_ == 0) {
      if (!detail::all_finite(m)) return Status::non_finite_sample;
      open_frame(m);
    }
    Vector3<S> u = (m - centre_) * inv_scale_;
    const S L = max_coordinate();
    if (!(std::abs(u(0)) <= L && std::abs(u(1)) <= L && std::abs(u(2)) <= L)) {
      if (const Status st = widen_frame(m, u); st != Status::ok) return st;
      u = (m - centre_) * inv_scale_;
    }
    block_ += monomials(u(0), u(1), u(2)) * w;
    ++n_;
    if (++block_n_ == block_size) end_block();
    return Status::ok;
  }

  /// The first sample opens the frame: centre at the sample, scale its magnitude (refitted
  /// to the data's mean and spread from the 16th sample on).
  [[gnu::noinline]] Status add_first(const Vector3<S>& m) {
    if (!detail::all_finite(m)) return Status::non_finite_sample;
    open_frame(m);
    accumulate(Vector3<S>::Zero());
    ++n_;
    if (++block_n_ == block_size) end_block();
    return Status::ok;
  }
  void open_frame(const Vector3<S>& m) {
    centre_ = m;
    const S a = m.cwiseAbs().maxCoeff();
    scale_ = (a >= std::numeric_limits<S>::min() && std::isfinite(S(1) / a)) ? a : S(1);
    inv_scale_ = S(1) / scale_;
  }

  /// A sample with a non-finite or large frame coordinate.
  [[gnu::noinline]] Status add_far(const Vector3<S>& m, const Vector3<S>& u) {
    if (const Status st = widen_frame(m, u); st != Status::ok) return st;
    accumulate((m - centre_) * inv_scale_);
    ++n_;
    if (++block_n_ == block_size) end_block();
    return Status::ok;
  }
  /// Far outside the frame (frame coordinates u): widen the scale first so that u⁴ cannot
  /// overflow; refused for a non-finite sample, or when the sums would overflow.
  Status widen_frame(const Vector3<S>& m, const Vector3<S>& u) {
    if (!detail::all_finite(m)) return Status::non_finite_sample;
    if (!detail::all_finite(u)) return Status::out_of_range;
    flush();
    if (!reframe(centre_, scale_ * u.cwiseAbs().maxCoeff())) return Status::out_of_range;
    return Status::ok;
  }

  /// A full block: fold it into the total; at powers of two (a multiple of the block size
  /// from 16 on) refit the frame.
  void end_block() {
    flush();
    if (n_ >= 16 && (n_ & (n_ - 1)) == 0) refit_frame();
  }

  /// Multiplies every sum by f, a power of two (exact unless a sum falls below S's normal
  /// range, when it is forgotten anyway): the weights' running scale renormalized.
  void scale_sums(S f) {
    block_ *= f;
    hi_ *= f;
    lo_ *= f;
  }

  /// The sums' weight: the count, or with weights the total weight Σ w (sum 0).
  S total_weight(const Sums& t) const { return weighted_ ? t(0) : static_cast<S>(n_); }

  void accumulate(const Vector3<S>& u) { accumulate(u(0), u(1), u(2)); }
  MAGARRAY_ALWAYS_INLINE void accumulate(S x, S y, S z) {
#if defined(__GNUC__) && (defined(__SSE2__) || defined(__ARM_NEON))
    if constexpr (std::is_same_v<S, float>) {
      const S xx = x * x, xy = x * y, xz = x * z, yy = y * y, yz = y * z, zz = z * z;
      // The same 35 products, formed as 4-wide vectors in registers: a vector stored entry
      // by entry and loaded whole stalls on every load (store forwarding fails), which cost
      // a third of add() in float. Products commute exactly, so the sums are unchanged.
      typedef float v4 __attribute__((vector_size(16)));
      const v4 terms[9] = {v4{1.0f, x, y, z},
                           v4{x, x, x, y} * v4{x, y, z, y},
                           v4{y, z, xx, xx} * v4{z, z, x, y},
                           v4{xx, x, x, x} * v4{z, yy, yz, zz},
                           v4{yy, yy, y, zz} * v4{y, z, zz, z},
                           v4{xx, xx, xx, xx} * v4{xx, xy, xz, yy},
                           v4{xx, xx, xy, xy} * v4{yz, zz, yy, yz},
                           v4{xy, xz, yy, yy} * v4{zz, zz, yy, yz},
                           v4{yy, yz, zz, 0.0f} * v4{zz, zz, zz, 0.0f}};
      float* b = block_.data();
      for (int i = 0; i < 9; ++i) {
        v4 acc;
        std::memcpy(&acc, b + 4 * i, sizeof acc);
        acc += terms[i];
        std::memcpy(b + 4 * i, &acc, sizeof acc);
      }
      return;
    }
#endif
    block_ += monomials(x, y, z);
  }
  /// The 35 monomials u^α of u = (x, y, z), |α| ≤ 4, in detail::monomial_index order (and a
  /// zero of padding).
  MAGARRAY_ALWAYS_INLINE static Sums monomials(S x, S y, S z) {
    const S xx = x * x, xy = x * y, xz = x * z, yy = y * y, yz = y * z, zz = z * z;
    Sums p;
    p << S(1), x, y, z, xx, xy, xz, yy, yz, zz,                                          //
        xx * x, xx * y, xx * z, x * yy, x * yz, x * zz, yy * y, yy * z, y * zz, zz * z,  //
        xx * xx, xx * xy, xx * xz, xx * yy, xx * yz, xx * zz, xy * yy, xy * yz, xy * zz, xz * zz,
        yy * yy, yy * yz, yy * zz, yz * zz, zz * zz, S(0);
    return p;
  }

  void flush() {
    if (block_n_ == 0) return;
    detail::compensated_add(hi_, lo_, block_);
    block_.setZero();
    block_n_ = 0;
  }

  /// The total as (hi, lo) with the partial block folded in, without changing state.
  void folded(Sums& hi, Sums& lo) const {
    hi = hi_;
    lo = lo_;
    if (block_n_ != 0) detail::compensated_add(hi, lo, block_);
  }

  static Vector3<S> first_moments(const Sums& s) { return Vector3<S>(s(1), s(2), s(3)); }
  /// E|u − ū|² from sums (the squared RMS distance from the mean, frame units).
  static S spread_squared(const Sums& s, S n) {
    const Vector3<S> mean = first_moments(s) / n;
    const S e2 = (s(detail::monomial_index(2, 0, 0)) + s(detail::monomial_index(0, 2, 0)) +
                  s(detail::monomial_index(0, 0, 2))) /
                 n;
    return e2 - mean.squaredNorm();
  }

  /// Sums in the frame u' = (u − d)/k from sums in the frame u (exact in exact arithmetic):
  /// Σ u'^α = k^−|α| Σ_{β≤α} Π_i C(α_i, β_i) (−d_i)^(α_i−β_i) Σ u^β.
  template <class U>
  static Eigen::Array<U, 36, 1> transform(const Eigen::Array<U, 36, 1>& s, const Vector3<U>& d,
                                          U k) {
    std::array<std::array<U, 5>, 3> pw{};  // (−d_i)^j
    for (std::size_t i = 0; i < 3; ++i) {
      pw[i][0] = U(1);
      for (std::size_t j = 1; j <= 4; ++j) pw[i][j] = pw[i][j - 1] * -d(static_cast<int>(i));
    }
    const U ik = U(1) / k;
    const U ikp[5] = {U(1), ik, ik * ik, ik * ik * ik, ik * ik * ik * ik};
    Eigen::Array<U, 36, 1> out = Eigen::Array<U, 36, 1>::Zero();
    // The terms in a table (detail::kFrameTermTable), summed in the order of the loops over
    // β ≤ α they replace: the same numbers, without their index arithmetic.
    int n = 0;
    for (int m = 0; m < detail::kMonomials; ++m) {
      const auto& e = detail::kMonomialExponents.e[static_cast<std::size_t>(m)];
      U acc = U(0);
      for (; n < detail::kFrameTerms &&
             detail::kFrameTermTable.t[static_cast<std::size_t>(n)].target == m;
           ++n) {
        const detail::FrameTerm& t = detail::kFrameTermTable.t[static_cast<std::size_t>(n)];
        const U coef = static_cast<U>(t.coefficient) * pw[0][t.power[0]] * pw[1][t.power[1]] *
                       pw[2][t.power[2]];
        acc += coef * s(t.source);
      }
      out(m) = acc * ikp[e[0] + e[1] + e[2]];
    }
    return out;
  }

  /// A compensated total (hi, lo) of sums in the frame (c0, 1/inv0) moved to the frame
  /// (c1, 1/inv1). The frames are taken as add() applies them: u = (m̃ − c)·inv. When T is
  /// wider than S the transform runs on hi + lo in T and is split back, keeping the
  /// total's extra precision; otherwise hi and lo are transformed separately.
  static void transform_total(Sums& hi, Sums& lo, const Vector3<S>& c0, S inv0,
                              const Vector3<S>& c1, S inv1) {
    const Vector3<T> d = (c1.template cast<T>() - c0.template cast<T>()) * T(inv0);
    const T k = T(inv0) / T(inv1);
    if constexpr (sizeof(T) > sizeof(S)) {
      const Eigen::Array<T, 36, 1> r =
          transform<T>(hi.template cast<T>() + lo.template cast<T>(), d, k);
      hi = r.template cast<S>();
      lo = (r - hi.template cast<T>()).template cast<S>();
    } else {
      hi = transform<S>(hi, d, k);
      lo = transform<S>(lo, d, k);
    }
  }

  /// Move the frame to (c, s), transforming the (flushed) sums exactly; false, and
  /// nothing changed, when the transformed sums would overflow (frames far apart).
  [[nodiscard]] bool reframe(const Vector3<S>& c, S s) {
    const S inv = S(1) / s;
    Sums hi = hi_, lo = lo_;
    transform_total(hi, lo, centre_, inv_scale_, c, inv);
    if (!(std::isfinite(inv) && hi.allFinite() && lo.allFinite())) return false;
    hi_ = hi;
    lo_ = lo;
    centre_ = c;
    scale_ = s;
    inv_scale_ = inv;
    return true;
  }

  /// At powers of two: move the frame to the samples' mean and RMS spread when it is off
  /// by more than 1/8 of the spread (either way), so u stays O(1) and sums do not cancel.
  void refit_frame() {
    flush();
    const S n = total_weight(hi_ + lo_);
    const Vector3<S> mean = first_moments(hi_ + lo_) / n;
    const S v = spread_squared(hi_ + lo_, n);
    if (!(std::isfinite(v) && v > S(0))) return;
    const S k = std::sqrt(v);
    if (!(k >= std::numeric_limits<S>::min())) return;
    if (mean.cwiseAbs().maxCoeff() <= S(0.125) * k && k >= S(0.8) && k <= S(1.25)) return;
    (void)reframe(centre_ + scale_ * mean, scale_ * k);  // else the old frame stays: still exact
  }

  /// The fit alone (solve() without the diagnostics).
  Status solve_fit(Summary& out) const {
    Problem p;
    Noise nz;
    Status st = noise_ratios(nz);
    if (st != Status::ok) return st;
    st = prepare_moments(p, nz.rho);
    if (st != Status::ok) return st;
    st = options_.excitation.check(excitation());
    if (st != Status::ok) return st;
    st = noise_level(p, nz);
    if (st != Status::ok) return st;
    return fit(p, nz, out);
  }

  /// The ratios, the moments, and the level: the whole noise estimate.
  Status prepare_noise(Problem& p, Noise& nz) const {
    Status st = noise_ratios(nz);
    if (st == Status::ok) st = prepare_moments(p, nz.rho);
    if (st == Status::ok) st = noise_level(p, nz);
    return st;
  }

  /// nz.rho: I (isotropic), the given Σ over its mean diagonal, or the second differences'
  /// (their squares; full: their outer products) over theirs. too_few_samples before
  /// minimum_samples differences.
  Status noise_ratios(Noise& nz) const {
    if (options_status_ != Status::ok) return options_status_;
    nz.rho.setIdentity();
    if (options_.noise_model == NoiseModel::isotropic) return Status::ok;
    Matrix3<T> v = Matrix3<T>::Zero();
    if (options_.noise_variance_axes) {
      v.diagonal() = options_.noise_variance_axes->template cast<T>();
    } else if (options_.noise_covariance) {
      v = detail::symmetrized(*options_.noise_covariance).template cast<T>();
    } else {
      if (d2_n_ < minimum_samples) return Status::too_few_samples;
      v.diagonal() = d2_hi_.template cast<T>() + d2_lo_.template cast<T>();
      if (options_.noise_model == NoiseModel::full) {
        const Vector3<T> x = d2x_hi_.template cast<T>() + d2x_lo_.template cast<T>();
        v(0, 1) = v(1, 0) = x(0);
        v(0, 2) = v(2, 0) = x(1);
        v(1, 2) = v(2, 1) = x(2);
      }
    }
    const T mean = v.trace() / T(3);
    if (!(std::isfinite(mean) && detail::all_finite(v))) return Status::out_of_range;
    if (mean > T(0)) nz.rho = v / mean;  // all zero: no noise, any ratios
    return Status::ok;
  }

  /// nz.t: given, or the smallest root; with estimated ratios, the roughness check.
  Status noise_level(const Problem& p, Noise& nz) const {
    if (options_.noise_variance_axes || options_.noise_covariance) {
      const T iv = T(inv_scale_);
      const T mean = options_.noise_variance_axes
                         ? options_.noise_variance_axes->template cast<T>().mean()
                         : options_.noise_covariance->template cast<T>().trace() / T(3);
      nz.t = mean * (iv * iv);
      return std::isfinite(nz.t) ? Status::ok : Status::invalid_argument;
    }
    const Status st = noise_variance_frame(p, nz.t);
    if (st != Status::ok || options_.noise_model == NoiseModel::isotropic) return st;
    // E[Δ²m̃_a²] = 6 σa² for white noise: the differences' mean variance over the fit's.
    const T iv = T(inv_scale_);
    const T shown =
        (d2_hi_.template cast<T>() + d2_lo_.template cast<T>()).mean() / static_cast<T>(d2_n_);
    const T level = nz.t / (iv * iv);
    // No noise the solve can resolve (f(0) at its rounding level: float samples of an
    // averaged array), and none in the differences beyond a few ε either: the differences'
    // level, unchecked, as the fit cannot tell it from zero.
    const T shown_t = shown * (iv * iv) / T(6);
    if (nz.t == T(0) && shown_t <= T(64) * std::numeric_limits<T>::epsilon()) {
      nz.t = shown_t;
      nz.roughness = T(0);
      return Status::ok;
    }
    nz.roughness = level > T(0) ? shown / (T(6) * level) : std::numeric_limits<T>::infinity();
    if (shown == T(0)) nz.roughness = T(0);
    return nz.roughness <= static_cast<T>(max_roughness) ? Status::ok : Status::rough_motion;
  }

  Status prepare_moments(Problem& p, const Matrix3<T>& shape) const {
    if (options_status_ != Status::ok) return options_status_;
    if (n_ < std::max(options_.min_samples, minimum_samples)) return Status::too_few_samples;
    Sums hi, lo;
    folded(hi, lo);
    // Mean moments in the frame; hi + lo is rounded only in T.
    const Eigen::Array<T, 36, 1> mu =
        (hi.template cast<T>() + lo.template cast<T>()) / static_cast<T>(n_);
    std::array<T, detail::kMonomials> M[3];
    if (options_.noise_model == NoiseModel::full)
      full_corrections(mu, shape, M);
    else
      axis_corrections(mu, shape.diagonal(), M);
    Matrix10T Q[3];
    for (int q = 0; q < 3; ++q) detail::z_moment_matrix<T>(M[q], Q[q]);
    p.raw0 = Q[0];
    const Vector10T diag = Q[0].diagonal();
    if (!(diag.allFinite() && diag.minCoeff() > T(0))) return Status::singular;
    p.D = diag.cwiseSqrt().cwiseInverse();
    p.P0 = p.D.asDiagonal() * Q[0] * p.D.asDiagonal();
    p.P1 = p.D.asDiagonal() * Q[1] * p.D.asDiagonal();
    p.P2 = p.D.asDiagonal() * Q[2] * p.D.asDiagonal();
    // At t = E[u_i²]/shape(i, i) the diagonal entry 4(E[u_i²] − t·shape(i, i)) of the −2u_i
    // column vanishes.
    p.t_max = std::min({mu(detail::monomial_index(2, 0, 0)) / shape(0, 0),
                        mu(detail::monomial_index(0, 2, 0)) / shape(1, 1),
                        mu(detail::monomial_index(0, 0, 2)) / shape(2, 2)});
    return Status::ok;
  }

  /// The corrected mean moments as a polynomial in t, M0 + t M1 + t² M2, for per-axis noise
  /// (isotropic: rho = 1): axis a's variance is t·rho(a), and a term taking 2k powers off
  /// axis a carries rho(a)^k (the axes' Hermite polynomials).
  static void axis_corrections(const Eigen::Array<T, 36, 1>& mu, const Vector3<T>& rho,
                               std::array<T, detail::kMonomials> (&M)[3]) {
    T rp[3][3];  // rho(a)^k
    for (int a = 0; a < 3; ++a) {
      rp[a][0] = T(1);
      rp[a][1] = rho(a);
      rp[a][2] = rho(a) * rho(a);
    }
    for (int m = 0; m < detail::kMonomials; ++m) {
      const auto& e = detail::kMonomialExponents.e[static_cast<std::size_t>(m)];
      T acc[3] = {T(0), T(0), T(0)};
      for (int i = 0; i <= e[0]; ++i)
        for (int j = 0; j <= e[1]; ++j)
          for (int l = 0; l <= e[2]; ++l) {
            const int c = detail::hermite_coefficient(e[0], i) *
                          detail::hermite_coefficient(e[1], j) *
                          detail::hermite_coefficient(e[2], l);
            if (c == 0) continue;
            const int power = (e[0] + e[1] + e[2] - i - j - l) / 2;
            const T r = rp[0][(e[0] - i) / 2] * rp[1][(e[1] - j) / 2] * rp[2][(e[2] - l) / 2];
            acc[power] += (static_cast<T>(c) * r) * mu(detail::monomial_index(i, j, l));
          }
      for (int q = 0; q < 3; ++q) M[q][static_cast<std::size_t>(m)] = acc[q];
    }
  }

  /// The same for a full covariance t·rho: each monomial less its Isserlis pairings, a
  /// pairing of k pairs (a, b) carrying (−1)^k Π rho(a, b) and landing in M_k.
  static void full_corrections(const Eigen::Array<T, 36, 1>& mu, const Matrix3<T>& rho,
                               std::array<T, detail::kMonomials> (&M)[3]) {
    for (int m = 0; m < detail::kMonomials; ++m) {
      const auto i = static_cast<std::size_t>(m);
      M[0][i] = mu(m);
      M[1][i] = T(0);
      M[2][i] = T(0);
    }
    for (const detail::PairingTerm& e : detail::kPairingTermTable.t) {
      T c = -rho(e.axis[0][0], e.axis[0][1]);
      if (e.pairs == 2) c *= -rho(e.axis[1][0], e.axis[1][1]);
      M[e.pairs][e.target] += c * mu(e.source);
    }
  }

  /// λ_min(Ψ(t)) (equilibrated) and its derivative vᵀ Ψ'(t) v (Hellmann-Feynman).
  static void lambda_min(const Problem& p, T t, T& f, T& df) {
    const Matrix10T P = p.P0 + t * p.P1 + (t * t) * p.P2;
    // Jacobi, not Eigen's solver: above 3x3 that one references malloc (firmware links heap-free).
    const auto es = detail::symmetric_eigen(P);
    f = es.values(0);
    const Vector10T v = es.vectors.col(0);
    df = v.dot((p.P1 + (T(2) * t) * p.P2) * v);
  }

  /// σ²/s² of the frame: given, or the smallest positive root of f(t) = λ_min(Ψ(t)).
  /// Root search: bracketed Newton on [0, t_max] (f(0) > 0 for noisy data, f(t_max) ≤ 0).
  /// Ψ(t) ≈ Ψ0 − t Ψ1 is a linear pencil up to O(t²), so f is concave near its first root:
  /// the first Newton step from 0 lands right of it and Newton then descends to it
  /// monotonically. A step leaving the bracket, or a non-negative slope, bisects instead
  /// (geometrically, as t may lie many decades below t_max). f(0) at the eigenvalue
  /// noise level of T means data on a quadric to working precision: σ² = 0.
  Status noise_variance_frame(const Problem& p, T& t_out) const {
    if (options_.noise_variance) {
      t_out = static_cast<T>(*options_.noise_variance) * (T(inv_scale_) * T(inv_scale_));
      return std::isfinite(t_out) ? Status::ok : Status::invalid_argument;
    }
    const T eps = std::numeric_limits<T>::epsilon();
    const T ftol = T(32) * eps;  // eigenvalue noise level of a unit-diagonal 10x10
    T f, df;
    lambda_min(p, T(0), f, df);
    if (!std::isfinite(f)) return Status::singular;
    if (f <= ftol) {
      t_out = T(0);
      return Status::ok;
    }
    if (!(p.t_max > T(0))) return Status::singular;
    T lo = T(0), hi = p.t_max, t = T(0);
    for (int iter = 0; iter < 100; ++iter) {
      T tn = (df < T(0)) ? t - f / df : std::numeric_limits<T>::quiet_NaN();
      if (!(tn > lo && tn < hi)) tn = lo > T(0) ? std::sqrt(lo * hi) : hi * T(0.0625);
      const T step = std::abs(tn - t);
      t = tn;
      lambda_min(p, t, f, df);
      if (!std::isfinite(f)) return Status::not_converged;
      if (f > T(0))
        lo = t;
      else
        hi = t;
      if (std::abs(f) <= ftol || step <= T(16) * eps * t || hi - lo <= T(16) * eps * hi) {
        t_out = t;
        return Status::ok;
      }
    }
    return Status::not_converged;
  }

  Status fit(const Problem& p, const Noise& nz, Summary& out) const {
    const T t = nz.t;
    const Matrix10T P = p.P0 + t * p.P1 + (t * t) * p.P2;
    const Matrix9T H = P.template bottomRightCorner<9, 9>();
    const Vector9T g = -P.template block<9, 1>(1, 0);
    // The eigenvalues reveal the inertia and the rank. A negative one means an indefinite
    // matrix, which only a corrected one (t > 0) can be; a Gram matrix (t = 0) with one is
    // singular to rounding. One at rounding level means singular. (Jacobi, not Eigen's
    // LDLT or eigensolver: at 9x9 those reference malloc through Eigen's generic kernels,
    // and firmware must link heap-free.)
    const auto es = detail::symmetric_eigen(H);
    if (!es.converged) return Status::singular;
    const Vector9T& lam = es.values;
    const T dmax = lam.cwiseAbs().maxCoeff(), dmin = lam(0);
    const T tol = T(100) * std::numeric_limits<T>::epsilon() * dmax;
    if (!(dmax > T(0)) || !std::isfinite(dmax)) return Status::singular;
    if (dmin < -tol) return t > T(0) ? Status::not_positive_definite : Status::singular;
    if (dmin <= tol) return Status::singular;
    const Matrix9T& V = es.vectors;
    const Vector9T w = V * (V.transpose() * g).cwiseQuotient(lam);
    const Vector9T Dh = p.D.template tail<9>();
    // P = DΨD, so H w = g gives Ψ_hh (D_h w) = −Ψ_h0 D_0.
    const Vector9T x = Dh.cwiseProduct(w) / p.D(0);  // parameters in the frame
    const T s = T(1) / T(inv_scale_);                // the scale add() applies
    const T Fu = T(options_.field_norm) / s;
    Ellipsoid<T> e;
    const Status st = ellipsoid_from_parameters(x, Fu, e);
    if (st != Status::ok) return st;
    const Vector3<T> b = centre_.template cast<T>() + s * e.b;
    const auto cal = Calibration<S>::from_ellipsoid(e.R.template cast<S>(), b.template cast<S>(),
                                                    options_.field_norm);
    if (!cal) return Status::not_positive_definite;

    // First-order covariance of x, then of b and vec R by the Jacobian of eqs. (25-27).
    Vector10T z;
    z(0) = T(1);
    z.template tail<9>() = x;
    const T e2 = std::max(T(0), z.dot(p.raw0 * z));  // mean squared algebraic residual
    const Matrix9T Hinv = (V * lam.cwiseInverse().asDiagonal()).lazyProduct(V.transpose());
    // Ψ̄_hh⁻¹ = D_h H⁻¹ D_h.
    Matrix9T cov_x = (e2 / static_cast<T>(n_)) * (Dh.asDiagonal() * Hinv * Dh.asDiagonal());
    cov_x = detail::symmetrized(cov_x);
    Eigen::Matrix<T, 3, 9> Jb;
    Matrix9T JR;
    ellipsoid_jacobians(x, Fu, e, Jb, JR);  // e decoded from x above
    Jb *= s;                                // b = c + s b'
    const T r11 = e.R(0, 0);
    // lazyProduct: coefficient-wise products, cheaper to compile than GEMM at these sizes.
    const Matrix3<T> cov_b = Jb.lazyProduct(cov_x).lazyProduct(Jb.transpose());
    const Matrix9T cov_R = JR.lazyProduct(cov_x).lazyProduct(JR.transpose());

    out.calibration = *cal;
    out.noise_variance =
        options_.noise_variance ? *options_.noise_variance : static_cast<S>(t * s * s);
    if (options_.noise_model == NoiseModel::per_axis) {
      out.noise_variance_axes = options_.noise_variance_axes
                                    ? *options_.noise_variance_axes
                                    : Vector3<S>(nz.raw_covariance(inv_scale_).diagonal());
      out.noise_variance = out.noise_variance_axes.mean();
      out.noise_covariance = out.noise_variance_axes.asDiagonal();
    } else if (options_.noise_model == NoiseModel::full) {
      out.noise_covariance = options_.noise_covariance
                                 ? Matrix3<S>(detail::symmetrized(*options_.noise_covariance))
                                 : nz.raw_covariance(inv_scale_);
      out.noise_variance_axes = out.noise_covariance.diagonal();
      out.noise_variance = out.noise_variance_axes.mean();
    } else {
      out.noise_variance_axes.setConstant(out.noise_variance);
      out.noise_covariance = Matrix3<S>::Identity() * out.noise_variance;
    }
    out.roughness = static_cast<S>(nz.roughness);
    out.covariance_b = detail::symmetrized(cov_b).template cast<S>();
    out.covariance_R = detail::symmetrized(cov_R).template cast<S>();
    out.residual_rms = static_cast<S>(std::sqrt(e2) * r11 / (Fu * Fu));
    out.condition = static_cast<S>(dmax / dmin);
    return Status::ok;
  }

  Options options_;
  Status options_status_ = Status::invalid_field_norm;
  Rejections rejections_;  ///< diagnostics, not state
  Sums block_;             // plain sums of the current block
  Sums hi_, lo_;           // compensated total: hi_ + lo_
  Vector3<S> centre_;      // frame: u = (m̃ − centre_) / scale_
  S scale_ = S(1);
  S inv_scale_ = S(1);
  std::uint64_t n_ = 0;
  std::uint32_t block_n_ = 0;
  /// The sums are weighted (the AKF sets it; not saved): normalize by Σ w, not the count.
  bool weighted_ = false;
  // per_axis, full: the second differences Δ²m̃ of the accepted samples, raw units.
  std::array<Vector3<S>, 2> recent_;  // the last two accepted samples, newest first
  std::uint8_t chain_ = 0;            // how many of recent_ hold samples
  Vector3<S> d2_hi_, d2_lo_;          // Σ (Δ²m̃)² per axis, compensated: hi + lo
  Vector3<S> d2x_hi_, d2x_lo_;        // full: Σ Δ²m̃_x Δ²m̃_y, _x _z, _y _z, compensated
  std::uint64_t d2_n_ = 0;            // differences summed

  void reset_differences() {
    recent_[0].setZero();
    recent_[1].setZero();
    chain_ = 0;
    d2_hi_.setZero();
    d2_lo_.setZero();
    d2x_hi_.setZero();
    d2x_lo_.setZero();
    d2_n_ = 0;
  }
  /// An accepted sample m enters the chain; with two before it, its second difference is
  /// summed (skipped, the chain restarting at m, if it would make a sum overflow S). A refused
  /// sample is no link: the next difference spans it (a bias of the motion's order, not the
  /// noise's).
  void add_difference(const Vector3<S>& m) {
    if (chain_ == 2) {
      const Vector3<S> d = m - S(2) * recent_[0] + recent_[1];
      Vector3<S> hi = d2_hi_, lo = d2_lo_, xhi = d2x_hi_, xlo = d2x_lo_;
      detail::compensated_add(hi, lo, d.cwiseAbs2());
      if (options_.noise_model == NoiseModel::full)
        detail::compensated_add(xhi, xlo, Vector3<S>(d(0) * d(1), d(0) * d(2), d(1) * d(2)));
      if (detail::all_finite(hi) && detail::all_finite(lo) && detail::all_finite(xhi) &&
          detail::all_finite(xlo)) {
        d2_hi_ = hi;
        d2_lo_ = lo;
        d2x_hi_ = xhi;
        d2x_lo_ = xlo;
        ++d2_n_;
      } else {
        chain_ = 0;
      }
    }
    recent_[1] = recent_[0];
    recent_[0] = m;
    if (chain_ < 2) ++chain_;
  }
};

}  // namespace magarray
