// The paper's adaptive Kalman filter (eqs. 19-24) on the 9-parameter ellipsoid model, then eqs.
// 25-29.
#pragma once

#include <magarray/config.hpp>
#include <magarray/consistent.hpp>
#include <magarray/detail/akf_information.hpp>
#include <magarray/detail/ldlt.hpp>
#include <magarray/detail/monomials.hpp>
#include <magarray/detail/state_blob.hpp>
#include <magarray/detail/ud_factor.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/excitation.hpp>
#include <magarray/factorization.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <type_traits>

namespace magarray {

/// How Λ, the filter's measurement-noise variance, is updated at each sample.
enum class LambdaRecursion : std::uint8_t {
  /// Default: Λ is the variance of v in y = h x + v, learnt jointly with P (the conjugate
  /// "unknown observation variance" Kalman filter). P is carried as P = Λ P̃, so that
  /// eqs. (22-24) read K = P̃hᵀ/(hP̃hᵀ + 1), P̃_k = P̃ − K(hP̃hᵀ + 1)Kᵀ: x̂ does not depend
  /// on Λ at all and start-up innovations cannot reweight the data. Λ is then
  ///   Λ_k = (k₀Λ₀ + Σ_j e_j²/(1 + h_j P̃_{j−1} h_jᵀ)) / (k₀ + ν_k),
  ///   ν_k = Σ_j [1 − ‖P̃_{j−1}h_jᵀ‖²/(p̃₀ (1 + h_j P̃_{j−1} h_jᵀ))],
  /// the residual sum of squares of the (ridge) least-squares fit over its exact degrees
  /// of freedom (p̃₀ = P₀/Λ₀ the prior variance of P̃). A start-up innovation, dominated
  /// by the state's uncertainty (hP̃hᵀ ≫ 1), enters divided by 1 + hP̃hᵀ and adds ≈ 0 to
  /// both sums: it neither inflates nor deflates Λ. On the paper's runs Λ ends within 1%
  /// of the true variance of v. (On weakly exciting motion the early fit is nearly exact
  /// and Λ reads low until the motion covers more directions; x̂ is not affected.)
  noise_variance = 0,
  /// Paper-exact eq. (21): Λ_k = Λ_{k−1} + (e_k² − Λ_{k−1})/k, used in eq. (22) with P as
  /// it is. Λ_1 = e_1² whatever Λ_0 is, Λ keeps the start-up innovations in its mean
  /// (≈ e_1²/k long after convergence) and tracks the innovation variance hPhᵀ + var(v);
  /// P is inflated by the same factor and the data get weights ∝ 1/Λ_k. For comparison.
  paper_eq21 = 1,
};

namespace detail {
/// Whether double arithmetic runs in hardware. Not on an FPU of single precision only (the
/// Cortex-M4F's): there the information form's solve in double runs in software, and
/// AkfForm::automatic picks the U-D form (docs/firmware.md).
#if defined(__ARM_FP) && !(__ARM_FP & 0x8)
inline constexpr bool kHardwareDouble = false;
#else
inline constexpr bool kHardwareDouble = true;
#endif
}  // namespace detail

/// How the filter stores what it has learnt (docs/akf.md, "Two forms").
enum class AkfForm : std::uint8_t {
  /// Default: the information form wherever it is exact (LambdaRecursion::noise_variance,
  /// forgetting ≥ 0.5) and double arithmetic runs in hardware, the U-D form otherwise.
  automatic = 0,
  /// The information form: with the default Λ recursion x̂ does not depend on Λ, and is
  /// exactly the ridge least-squares fit of the accepted samples with prior P̃₀ around x̂₀
  /// (docs/design.md §4.1.1). The filter keeps the degree-≤4 monomial sums of those samples,
  /// the consistent estimator's own accumulator (consistent.hpp), and solves x̂, P and Λ from
  /// them only when they are read. The innovation gate tests against an estimate refreshed
  /// every Options::gate_refresh accepted samples. Forgetting weighs the sums exponentially.
  /// Needs noise_variance and a forgetting factor of at least 0.5 (a memory of two samples).
  information = 1,
  /// Bierman's U-D factorized recursion, one Kalman step per sample: the only form of
  /// LambdaRecursion::paper_eq21 (its weights depend on each innovation).
  ud = 2,
};

/// The adaptive Kalman filter of the paper (eqs. 19-24) on the ellipsoid model of eq. (16):
///   x_k = x_{k−1},   y_k = h_k x_k + v_k,   y = −m̃x², h = h(m̃), x of eq. (18);
///   e_k = y_k − h_k x̂_{k−1}                                    (20)
///   Λ_k: eq. (21), or the default variant (LambdaRecursion)      (21)
///   K_k = P_{k−1} h_kᵀ (h_k P_{k−1} h_kᵀ + Λ_k)⁻¹                 (22)
///   x̂_k = x̂_{k−1} + K_k e_k                                      (23)
///   P_k = P_{k−1} − K_k (h_k P_{k−1} h_kᵀ + Λ_k) K_kᵀ              (24)
/// then x̂ → (R, b) by eqs. (25-27) and R → C̄⁻¹ by eqs. (28-29) (ellipsoid.hpp).
///
/// Numerics (the paper gives none; a literal transcription, x̂₀ = 0 and P₀ = 1e4·I in raw
/// coordinates, ends invalid or with e_R > 10 on over a third of the paper's single-sensor
/// runs, and with preconditioning alone its P turns indefinite in float):
/// - Preconditioning. The filter runs on m' = (m̃ − c)/s, with c the first sample (or
///   Options::centre; after a re-centring, the sample it started at) and s = F (or
///   Options::scale), so h' is O(1) instead of spanning raw⁰..raw². The ellipsoid family
///   is closed under this change: x = T x' + t exactly (T, t depend on c and s only), so
///   the raw x̂ and P are T x̂' + t and T P' Tᵀ, while R, b come from x' directly (R is
///   unchanged, b = c + s b').
/// - U-D factorized covariance (Bierman 1977). P = U diag(D) Uᵀ with U unit upper
///   triangular and D ≥ 0 (P = Λ P̃ by default, the factor then holds P̃). Eqs. (22-24)
///   for the scalar measurement are applied to U and D directly: the update only adds
///   positive terms to hPhᵀ + Λ and scales D by ratios in (0, 1], so P is symmetric
///   positive semi-definite by construction in float as in double, whatever P₀, with no
///   difference of nearly equal numbers as in (24). About 9·9 + 2·8·9 multiply-adds and
///   9 divisions per sample, no square root: the order of the plain covariance form.
/// - An update writes into a spare state and factor and switches to them only when every
///   number it wrote is finite: a refused sample leaves the filter bit-for-bit as it was,
///   without copying the factor back.
/// - The forgetting factor λ_f (default 1: off, as in the paper) divides P by λ_f before
///   each update (D scaled by 1/λ_f): an exponential memory of about 1/(1 − λ_f)
///   samples, for a slowly varying hard iron.
/// - Two forms (AkfForm). The U-D recursion above runs eq. (21). By default
///   (LambdaRecursion::noise_variance) x̂ is the ridge least-squares fit of the accepted
///   samples, weighted λ_f^(k−j) under forgetting, and the filter keeps instead their
///   degree-≤4 monomial sums (so weighted), the
///   consistent estimator's accumulator, at the cost of one consistent add a sample; x̂, P
///   and Λ are solved from them when read, and the χ² gate tests against an estimate
///   solved every Options::gate_refresh samples (docs/design.md §4.1.1). In double x̂ is the
///   U-D form's to about 1e-10 relative.
/// No heap, exceptions or I/O. Not internally synchronized.
template <class S>
class AdaptiveKalmanFilter {
  static_assert(std::is_same_v<S, float> || std::is_same_v<S, double>,
                "AdaptiveKalmanFilter is for float and double");

 public:
  using Scalar = S;

  /// Options. Λ₀ and P₀ are in the filter's normalized coordinates (data m' = (m̃ − c)/s,
  /// with s = F by default), where they are dimensionless and |x'| is O(1).
  struct Options {
    /// F, in the units of the raw data (> 0, finite). Required: 0 makes update() fail.
    S field_norm = S(0);
    /// Preconditioning scale s, raw units; 0 (default) means s = F. (F/s)² must be a normal
    /// number of S (x̂₀' holds it), else invalid_argument.
    S scale = S(0);
    /// Preconditioning centre c, raw units; empty (default) means the first sample.
    /// A rough hard iron (e.g. a previous b) conditions the problem best. A re-centring
    /// (recentre_patience) replaces it by the sample it starts again at.
    std::optional<Vector3<S>> centre;
    /// x̂₀ in raw coordinates (e.g. a previous Calibration::parameters()); empty (default)
    /// means the sphere of radius F around c: x' = [1 1 0 0 0 0 0 0 −(F/s)²].
    std::optional<Vector9<S>> initial_x;
    /// P₀ = initial_variance · I in normalized coordinates. Default 1e4 (a std of 100
    /// where the entries of x' are O(1)): uninformative, and harmless in this form.
    S initial_variance = S(1e4);
    /// Λ₀ (normalized units, > 0). Default 1e-5, a noise std of ~0.16% of F. With the
    /// default recursion it only sets P before the first samples and, with weight k₀,
    /// Λ itself; eq. (21) forgets it at once.
    S initial_lambda = S(1e-5);
    LambdaRecursion lambda_recursion = LambdaRecursion::noise_variance;
    /// k₀: prior weight of Λ₀ in samples (noise_variance only; > 0). Default 0.1.
    S lambda_prior_weight = S(0.1);
    /// Lower bound of Λ (normalized units, > 0), which keeps P positive definite on
    /// noise-free data. Default 1e-30.
    S lambda_floor = S(1e-30);
    /// λ_f in (0, 1]; default 1 = no forgetting (the paper).
    S forgetting = S(1);
    /// calibration() stays empty before this many samples (≥ 1). Default 9, the
    /// number of unknowns.
    std::uint32_t min_samples = 9;
    /// Full scale of the sensor, raw units (≥ 0): a sample with any |component| ≥
    /// sensor_range is saturated and refused (out_of_range). 0 (default): no check.
    S sensor_range = S(0);
    /// Innovation gate, in standard deviations (≥ 0): a sample whose innovation e of
    /// eq. (20) has e² > gate² · Var(e), Var(e) = h P hᵀ + max(Λ, Λ₀) (eq. 22, Λ before
    /// this sample; Λ₀ = initial_lambda, the prior noise level), is refused as an outlier. Default
    /// 10: the algebraic residual is not homoscedastic (its spread varies over the ellipsoid with
    /// the axis ratios), so 10 keeps false refusals of Gaussian inliers below ~1e-8, while a spike
    /// of twice the field is already hundreds of σ out. 0: off.
    S outlier_gate = S(10);
    /// The gate applies only once Λ rests on this many residual degrees of freedom
    /// (ν of LambdaRecursion; samples − 9 for eq. 21), so that the start-up Λ cannot
    /// lock good samples out. Default 30.
    S outlier_gate_dof = S(30);
    /// Excursion gate, in units of F (≥ 0): a sample farther than max_excursion · F from
    /// the preconditioning centre c is refused as an outlier, whatever the filter's state.
    /// c is on the ellipsoid (the first sample) or near its centre (Options::centre), so
    /// valid samples lie within about 2F times the largest soft-iron gain of it. Why a
    /// second gate: a sample far out has huge leverage in the linear model, and while
    /// some directions of x̂ are still uncertain (the paper's slow yaw) its innovation
    /// variance h P hᵀ is huge too, so the χ² gate alone cannot refuse it. Default 8
    /// (a spike of 10x the field is refused). 0: off.
    S max_excursion = S(8);
    /// After this many consecutive outliers the data no longer fit the model (e.g. the
    /// hard iron jumped): the gate stays open, accepting samples, until one passes it
    /// again; with forgetting the filter then tracks the change. Default 20.
    std::uint32_t outlier_patience = 20;
    /// After this many consecutive refusals by the excursion gate (max_excursion), the
    /// next sample beyond its reach re-centres the filter: the filter starts again at that
    /// sample, as a fresh filter would (centre c = that sample, x̂₀, P₀, Λ₀, no motion), and
    /// the refusals already counted stay counted. The cure for a garbage centre (a bad
    /// first sample, a wrong Options::centre) and for a change of more than max_excursion·F,
    /// both of which the gate would otherwise refuse forever. A sample within reach ends
    /// the run. Default 100 (2 s at 50 Hz): longer than a burst of spikes, and a garbage
    /// first sample costs 100 good ones. 0: never. While it is on, max_excursion must be 0
    /// or at least 2 (the field sphere's diameter): a narrower gate refuses valid samples.
    std::uint32_t recentre_patience = 100;
    /// calibration() refuses (weak_excitation) samples whose smallest principal spread
    /// is below this fraction of F (excitation.hpp). Default 0.05.
    ExcitationThreshold<S> excitation;
    /// Storage and algorithm (AkfForm). Default automatic: the information form wherever it
    /// is exact. information with paper_eq21 or forgetting < 0.5 is invalid_argument.
    AkfForm form = AkfForm::automatic;
    /// Information form: the innovation gate's estimate (x̂, P̃ and Λ) is solved again after
    /// this many accepted samples (1..64; fewer while the fit is young: never more than the
    /// samples it rests on). Default 64.
    std::uint32_t gate_refresh = 64;

    /// The information form's smallest forgetting factor. Its sums weigh sample j by
    /// λ_f^−(j−1), renormalized when the weight passes 2^16; with λ_f ≥ 0.5 no weight passes
    /// 2^17, which keeps float sums far from overflow. (A memory under two samples fits
    /// nothing of 9 unknowns anyway.)
    static constexpr S min_information_forgetting() { return S(0.5); }

    /// True when these options run the information form.
    bool information_form() const {
      return form == AkfForm::information ||
             (form == AkfForm::automatic && detail::kHardwareDouble &&
              lambda_recursion == LambdaRecursion::noise_variance &&
              forgetting >= min_information_forgetting());
    }

    /// Status::ok, or the first invalid option (invalid_field_norm, invalid_argument).
    Status validate() const {
      const Options& o = *this;
      if (!(std::isfinite(o.field_norm) && o.field_norm > S(0))) return Status::invalid_field_norm;
      if (!(std::isfinite(o.scale) && o.scale >= S(0))) return Status::invalid_argument;
      if (o.centre && !detail::all_finite(*o.centre)) return Status::invalid_argument;
      if (o.initial_x && !detail::all_finite(*o.initial_x)) return Status::invalid_argument;
      if (!(std::isfinite(o.initial_variance) && o.initial_variance > S(0)))
        return Status::invalid_argument;
      if (!(std::isfinite(o.initial_lambda) && o.initial_lambda > S(0)))
        return Status::invalid_argument;
      if (o.lambda_recursion != LambdaRecursion::noise_variance &&
          o.lambda_recursion != LambdaRecursion::paper_eq21)
        return Status::invalid_argument;
      if (!(std::isfinite(o.lambda_prior_weight) && o.lambda_prior_weight > S(0)))
        return Status::invalid_argument;
      if (!(std::isfinite(o.lambda_floor) && o.lambda_floor > S(0)))
        return Status::invalid_argument;
      if (!(o.forgetting > S(0) && o.forgetting <= S(1))) return Status::invalid_argument;
      // P̃₀ = P₀/Λ₀ (P₀ for eq. 21) and its inverse must both be normal numbers.
      const S p0 = o.lambda_recursion == LambdaRecursion::paper_eq21
                       ? o.initial_variance
                       : o.initial_variance / o.initial_lambda;
      if (!(std::isfinite(p0) && p0 >= std::numeric_limits<S>::min() &&
            S(1) / p0 >= std::numeric_limits<S>::min()))
        return Status::invalid_argument;
      // x̂₀' holds −(F/s)², and the calibration divides by it: a normal number of S.
      if (o.scale > S(0)) {
        const S fn = o.field_norm / o.scale;
        if (!(std::isfinite(fn * fn) && fn * fn >= std::numeric_limits<S>::min()))
          return Status::invalid_argument;
      }
      if (o.min_samples < 1) return Status::invalid_argument;
      if (!(std::isfinite(o.sensor_range) && o.sensor_range >= S(0)))
        return Status::invalid_argument;
      if (!(std::isfinite(o.outlier_gate) && o.outlier_gate >= S(0)))
        return Status::invalid_argument;
      if (!(std::isfinite(o.outlier_gate_dof) && o.outlier_gate_dof >= S(0)))
        return Status::invalid_argument;
      if (!(std::isfinite(o.max_excursion) && o.max_excursion >= S(0)))
        return Status::invalid_argument;
      // Re-centring restarts the fit on the excursion gate's refusals. A gate narrower than
      // the field sphere (2F across) refuses valid samples of a perfect sensor, the far side
      // of the sphere from a centre on it, and would restart a good fit over and over.
      if (o.recentre_patience > 0 && o.max_excursion > S(0) && o.max_excursion < S(2))
        return Status::invalid_argument;
      if (!(std::isfinite(o.excitation.min_least_spread) && o.excitation.min_least_spread >= S(0)))
        return Status::invalid_argument;
      if (o.form != AkfForm::automatic && o.form != AkfForm::information && o.form != AkfForm::ud)
        return Status::invalid_argument;
      if (o.form == AkfForm::information &&
          (o.lambda_recursion != LambdaRecursion::noise_variance ||
           !(o.forgetting >= min_information_forgetting())))
        return Status::invalid_argument;
      if (o.gate_refresh < 1 || o.gate_refresh > 64) return Status::invalid_argument;
      return Status::ok;
    }
  };

  /// Everything solve() reports: the calibration with its covariances under the filter's
  /// own model (constant Λ, v independent; delta method through eqs. 25-27), the motion
  /// and the refusals. `status` says why there is no calibration; the other fields are
  /// filled whenever the filter has samples.
  struct Summary {
    Status status = Status::too_few_samples;
    Calibration<S> calibration{};  ///< R, b, C̄⁻¹, F: valid only when status is ok
    Matrix3<S> covariance_b = Matrix3<S>::Zero();  ///< Cov(b̂), raw units² (ok only)
    Matrix9<S> covariance_R = Matrix9<S>::Zero();  ///< Cov(vec R̂), column-major (ok only)
    S lambda = S(0);                               ///< Λ in raw units (those of y², raw⁴)
    std::uint64_t count = 0;                       ///< accepted samples
    Rejections rejections;                         ///< refused samples by reason
    Excitation<S> excitation;                      ///< principal spreads of the accepted samples
  };

  explicit AdaptiveKalmanFilter(const Options& o)
      : opt_(o),
        opt_status_(o.validate()),
        info_(o.information_form()),
        sums_(sums_options(o.field_norm)) {
    reset();
  }

  /// Status::ok when the options are valid; otherwise what every add() and solve() returns.
  Status options_status() const { return opt_status_; }
  const Options& options() const { return opt_; }

  /// Back to the state before the first sample (same options).
  void reset() {
    st_[0] = State{};
    st_[0].lambda = opt_.initial_lambda;
    st_[1] = st_[0];
    fac_[0] = fac_[1] = Factor{};
    cur_ = 0;
    rejections_ = Rejections{};
    sums_.reset();
    gate_ = Gate{};
  }

  /// True when the filter runs the information form (Options::form).
  bool information_form() const { return info_; }

  /// One raw sample m̃ (eqs. 20-24). A refusal leaves the state bit-for-bit unchanged:
  /// the options' status when they are invalid, non_finite_sample for NaN/Inf,
  /// out_of_range when the sample is so far out that the update would overflow S.
  /// Gates (Options): out_of_range for a saturated sample, outlier for one that fails
  /// the innovation gate. Refusals are counted by reason (rejections()).
  [[nodiscard]] Status add(const Vector3<S>& sample) {
    if (opt_status_ != Status::ok) return opt_status_;
    const Status st = gated_update(sample);
    rejections_.record(st);
    return st;
  }
  /// add() under the Kalman filter's own name, for navigation code.
  [[nodiscard]] Status update(const Vector3<S>& sample) { return add(sample); }

  /// Refused samples by reason since construction or reset() (not saved in a state blob).
  const Rejections& rejections() const { return rejections_; }

  /// The motion seen so far: principal spreads of the accepted samples (excitation.hpp).
  Excitation<S> excitation() const {
    if (info_) return sums_.excitation();
    const State& s = state();
    const Matrix3<S> cov = detail::symmetrized(s.cov) * (s.scale * s.scale);
    return detail::excitation_from_covariance(cov, opt_.field_norm, s.count);
  }

  /// The calibration of x̂ (eqs. 25-29) and its quality figures, or why there is none
  /// (also in summary.status): the options' status, too_few_samples (fewer than
  /// min_samples), weak_excitation (Options::excitation), not_positive_definite (x̂ is not
  /// a real ellipsoid: A not positive definite, r11 ≤ 0). No allocation.
  Status solve(Summary& summary) const {
    summary.count = state().count;
    summary.rejections = rejections_;
    summary.excitation = excitation();
    summary.lambda = lambda();
    summary.status = calibrate(summary.calibration);
    if (summary.status == Status::ok) {
      Eigen::Matrix<S, 3, 9> Jb = Eigen::Matrix<S, 3, 9>::Zero();
      Matrix9<S> JR = Matrix9<S>::Zero();
      // x̂ decoded in calibrate(), so it decodes here too.
      if (!frame_jacobians(Jb, JR)) return summary.status = Status::not_positive_definite;
      const Matrix9<S> P = normalized_P();
      summary.covariance_b = detail::symmetrized(sandwich(Jb, P));
      summary.covariance_R = detail::symmetrized(sandwich(JR, P));
    }
    return summary.status;
  }
  /// The calibration alone, as an optional: empty whenever solve() refuses.
  std::optional<Calibration<S>> calibration() const {
    Calibration<S> c;
    if (calibrate(c) != Status::ok) return std::nullopt;
    return c;
  }
  /// Number k of accepted samples.
  std::uint64_t count() const { return state().count; }

  /// x̂ in raw coordinates, comparable with ellipsoid_parameters(R, b, F). Before the first
  /// sample (which fixes the coordinates) x̂ and P hold no prior yet.
  Vector9<S> x() const { return to_raw(normalized_x(), state().centre, state().scale); }
  /// P in raw coordinates, T P' Tᵀ (symmetric).
  Matrix9<S> P() const {
    const Matrix9<S> T = raw_jacobian(state().centre, state().scale);
    return detail::symmetrized(sandwich(T, normalized_P()));
  }
  /// Λ in raw units (those of y², raw⁴): s⁴ Λ'.
  S lambda() const {
    const S s2 = state().scale * state().scale;
    return normalized_lambda() * s2 * s2;
  }
  /// x̂', P', Λ' of the normalized problem m' = (m̃ − c)/s that the filter runs. In the
  /// information form each is solved from the sums when read.
  /// (Information form: before the first sample, or should the solve fail, the prior x̂₀'.)
  Vector9<S> normalized_x() const {
    Vector9<S> x;
    (void)solved_x(x);
    return x;
  }
  Matrix9<S> normalized_P() const {
    if (!info_) return detail::symmetrized(Matrix9<S>(p_scale() * fac().P.covariance()));
    InfoFit f;
    if (info_fit(f) != Status::ok) return p_scale() * fac().P.covariance();
    Matrix9W Pt;
    const W lambda = info_lambda(f, &Pt);
    return detail::symmetrized(Matrix9W(lambda * Pt)).template cast<S>();
  }
  S normalized_lambda() const {
    if (!info_) return state().lambda;
    InfoFit f;
    if (info_fit(f) != Status::ok) return state().lambda;
    // Within S's range (float): a residual variance beyond it is no less informative at max.
    return static_cast<S>(std::min(info_lambda(f, nullptr), W(std::numeric_limits<S>::max())));
  }
  /// Preconditioning centre c and scale s (set by the first sample, or a re-centring).
  const Vector3<S>& centre() const { return state().centre; }
  S scale() const { return state().scale; }

  /// Cov(b̂), raw units², by the delta method from P: J_b P J_bᵀ; empty with calibration().
  /// It is the covariance under the filter's own model (constant Λ, v independent).
  std::optional<Matrix3<S>> bias_covariance() const {
    Eigen::Matrix<S, 3, 9> Jb;
    Matrix9<S> JR;
    if (!jacobians(Jb, JR)) return std::nullopt;
    return detail::symmetrized(sandwich(Jb, normalized_P()));
  }
  /// Cov(vec R̂) (column-major vec; 9x9 of rank 6 since R is symmetric), delta method.
  std::optional<Matrix9<S>> R_covariance() const {
    Eigen::Matrix<S, 3, 9> Jb;
    Matrix9<S> JR;
    if (!jacobians(Jb, JR)) return std::nullopt;
    return detail::symmetrized(sandwich(JR, normalized_P()));
  }
  /// ∂b/∂x' (raw units) and ∂vec R/∂x' at x̂' (normalized coordinates), for the delta
  /// method; false when calibration() is empty.
  bool jacobians(Eigen::Matrix<S, 3, 9>& Jb, Matrix9<S>& JR) const {
    return calibration() && frame_jacobians(Jb, JR);
  }

  // --- Save / restore ---------------------------------------------------------------
  /// Format version of a saved state; a blob of another version is refused
  /// (version_mismatch: a saved state is not migrated).
  /// 3: Options::recentre_patience and its run of excursion refusals.
  /// 4: the information form (Options::form, gate_refresh, the sums and the gate's estimate).
  /// 5: the sums' own blob gained the consistent estimator's per-axis noise (version 2).
  /// 6: the sums' own blob gained its full noise covariance (version 3).
  static constexpr std::uint16_t state_version = 6;
  static constexpr std::uint32_t state_magic = 0x464B414Du;  // "MAKF" in little-endian bytes
  /// Size in bytes of a header: magic, version, scalar size, reserved byte, payload length.
  static constexpr std::size_t state_header_bytes = detail::BlobFormat::header_bytes;
  /// Exact size of a saved state: header, payload (options, state), CRC-32 of the rest.
  static constexpr std::size_t state_bytes =
      state_header_bytes + (7 + 3 + 9 + 5) * sizeof(S) + 1 + 1 + 1 + 4 + 4 + 4 +  // options
      1 + 4 +                                                                     // form
      8 + 4 + 4 + (3 + 1 + 1 + 1 + 1 + 1 + 3 + 6 + 36 + 9 + 9 + 9) * sizeof(S) +  // state
      ConsistentEstimator<S, double>::state_bytes +                               // sums
      1 + 8 + (3 + 1 + 9 + 1) * sizeof(S) + (9 + 36 + 9) * sizeof(double) +       // gate
      4;                                                                          // CRC-32

  /// Writes the whole filter (options included) into out[0, state_bytes); nothing else
  /// is touched. Status::size_mismatch when capacity < state_bytes. Native byte order.
  Status save(std::uint8_t* out, std::size_t capacity) const {
    detail::ByteWriter w;
    if (const Status st = blob_format().begin(out, capacity, w); st != Status::ok) return st;
    const Vector3<S> c0 = opt_.centre.value_or(Vector3<S>::Zero());
    const Vector9<S> x0 = opt_.initial_x.value_or(Vector9<S>::Zero());
    for (S v : {opt_.field_norm, opt_.scale, opt_.initial_variance, opt_.initial_lambda,
                opt_.lambda_prior_weight, opt_.lambda_floor, opt_.forgetting})
      w.put(v);
    for (int i = 0; i < 3; ++i) w.put(c0(i));
    for (int i = 0; i < 9; ++i) w.put(x0(i));
    w.put(static_cast<std::uint8_t>(opt_.centre.has_value()));
    w.put(static_cast<std::uint8_t>(opt_.initial_x.has_value()));
    w.put(static_cast<std::uint8_t>(opt_.lambda_recursion));
    w.put(opt_.min_samples);
    for (S v : {opt_.sensor_range, opt_.outlier_gate, opt_.outlier_gate_dof, opt_.max_excursion,
                opt_.excitation.min_least_spread})
      w.put(v);
    w.put(opt_.outlier_patience);
    w.put(opt_.recentre_patience);
    w.put(static_cast<std::uint8_t>(opt_.form));
    w.put(opt_.gate_refresh);
    const State& s = state();
    w.put(s.count);
    w.put(s.consecutive_outliers);
    w.put(s.consecutive_excursions);
    for (int i = 0; i < 3; ++i) w.put(s.centre(i));
    for (S v : {s.scale, s.lambda, s.dof, s.prior_info, s.weight}) w.put(v);
    for (int i = 0; i < 3; ++i) w.put(s.mean(i));
    for (int r = 0; r < 3; ++r)
      for (int c = r; c < 3; ++c) w.put(s.cov(r, c));
    for (int r = 0; r < 9; ++r)
      for (int c = r + 1; c < 9; ++c) w.put(fac().P.U(r, c));
    for (int i = 0; i < 9; ++i) w.put(fac().P.D(i));
    for (int i = 0; i < 9; ++i) w.put(fac().x(i));
    for (int i = 0; i < 9; ++i) w.put(fac().x_lo(i));
    using Sums = ConsistentEstimator<S, double>;
    if (const Status st = sums_.save(w.reserve(Sums::state_bytes), Sums::state_bytes);
        st != Status::ok)
      return st;
    const Gate& g = gate_;
    w.put(static_cast<std::uint8_t>(g.valid));
    w.put(g.at);
    for (int i = 0; i < 3; ++i) w.put(g.centre(i));
    w.put(g.inv_scale);
    for (int i = 0; i < 9; ++i) w.put(g.x(i));
    w.put(g.threshold);
    for (int i = 0; i < 9; ++i) w.put(g.D(i));
    for (int r = 1; r < 9; ++r)
      for (int c = 0; c < r; ++c) w.put(g.info.L(r, c));
    for (int i = 0; i < 9; ++i) w.put(g.info.d(i));
    return blob_format().end(out, w);
  }

  /// Replaces the whole filter (options included) by a saved one. Refused, leaving the
  /// filter untouched: corrupt_state (truncated, damaged, or an impossible state) or
  /// version_mismatch (another format version, or saved with the other scalar type).
  Status restore(const std::uint8_t* in, std::size_t size) {
    detail::ByteReader r;
    if (const Status st = blob_format().open(in, size, r); st != Status::ok) return st;

    Options o;
    o.field_norm = r.get<S>();
    o.scale = r.get<S>();
    o.initial_variance = r.get<S>();
    o.initial_lambda = r.get<S>();
    o.lambda_prior_weight = r.get<S>();
    o.lambda_floor = r.get<S>();
    o.forgetting = r.get<S>();
    Vector3<S> c0;
    Vector9<S> x0;
    for (int i = 0; i < 3; ++i) c0(i) = r.get<S>();
    for (int i = 0; i < 9; ++i) x0(i) = r.get<S>();
    const auto has_c0 = r.get<std::uint8_t>();
    const auto has_x0 = r.get<std::uint8_t>();
    const auto mode = r.get<std::uint8_t>();
    o.min_samples = r.get<std::uint32_t>();
    o.sensor_range = r.get<S>();
    o.outlier_gate = r.get<S>();
    o.outlier_gate_dof = r.get<S>();
    o.max_excursion = r.get<S>();
    o.excitation.min_least_spread = r.get<S>();
    o.outlier_patience = r.get<std::uint32_t>();
    o.recentre_patience = r.get<std::uint32_t>();
    const auto form = r.get<std::uint8_t>();
    o.gate_refresh = r.get<std::uint32_t>();
    if (has_c0 > 1 || has_x0 > 1 || mode > 1 || form > 2) return Status::corrupt_state;
    o.form = static_cast<AkfForm>(form);
    if (has_c0) o.centre = c0;
    if (has_x0) o.initial_x = x0;
    o.lambda_recursion = static_cast<LambdaRecursion>(mode);
    if (o.validate() != Status::ok) return Status::corrupt_state;

    State s;
    s.count = r.get<std::uint64_t>();
    s.consecutive_outliers = r.get<std::uint32_t>();
    s.consecutive_excursions = r.get<std::uint32_t>();
    for (int i = 0; i < 3; ++i) s.centre(i) = r.get<S>();
    s.scale = r.get<S>();
    s.lambda = r.get<S>();
    s.dof = r.get<S>();
    s.prior_info = r.get<S>();
    s.weight = r.get<S>();
    for (int i = 0; i < 3; ++i) s.mean(i) = r.get<S>();
    for (int row = 0; row < 3; ++row)
      for (int c = row; c < 3; ++c) s.cov(row, c) = s.cov(c, row) = r.get<S>();
    Factor f;
    for (int row = 0; row < 9; ++row)
      for (int c = row + 1; c < 9; ++c) f.P.U(row, c) = r.get<S>();
    for (int i = 0; i < 9; ++i) f.P.D(i) = r.get<S>();
    for (int i = 0; i < 9; ++i) f.x(i) = r.get<S>();
    for (int i = 0; i < 9; ++i) f.x_lo(i) = r.get<S>();
    using Sums = ConsistentEstimator<S, double>;
    Sums sums(sums_options(o.field_norm));
    if (sums.restore(r.skip(Sums::state_bytes), Sums::state_bytes) != Status::ok)
      return Status::corrupt_state;
    Gate g;
    const auto valid = r.get<std::uint8_t>();
    g.valid = valid == 1;
    g.at = r.get<std::uint64_t>();
    for (int i = 0; i < 3; ++i) g.centre(i) = r.get<S>();
    g.inv_scale = r.get<S>();
    for (int i = 0; i < 9; ++i) g.x(i) = r.get<S>();
    g.threshold = r.get<S>();
    for (int i = 0; i < 9; ++i) g.D(i) = r.get<W>();
    for (int row = 1; row < 9; ++row)
      for (int c = 0; c < row; ++c) g.info.L(row, c) = r.get<W>();
    for (int i = 0; i < 9; ++i) g.info.d(i) = r.get<W>();
    MAGARRAY_ASSERT(r.size() == state_bytes - 4);
    // The sums are the accepted samples of the current start (information form), or none;
    // the gate rests on at most as many, and its factor is positive definite.
    const bool info = o.information_form();
    sums.weighted_ = info && o.forgetting < S(1);
    const bool gate_ok = valid <= 1 && g.at <= s.count && detail::all_finite(g.centre) &&
                         std::isfinite(g.inv_scale) && g.inv_scale >= S(0) &&
                         detail::all_finite(g.x) && std::isfinite(g.threshold) &&
                         g.threshold >= S(0) && detail::all_finite(g.D) &&
                         detail::all_finite(g.info.L) && detail::all_finite(g.info.d) &&
                         g.info.d.minCoeff() >= W(0) && (!g.valid || g.info.d.minCoeff() > W(0));
    if (!gate_ok || sums.count() != (info ? s.count : 0)) return Status::corrupt_state;
    const bool finite =
        detail::all_finite(s.centre) && std::isfinite(s.scale) && std::isfinite(s.lambda) &&
        std::isfinite(s.dof) && std::isfinite(s.prior_info) && std::isfinite(s.weight) &&
        detail::all_finite(s.mean) && detail::all_finite(s.cov) && detail::all_finite(f.P.U) &&
        detail::all_finite(f.P.D) && detail::all_finite(f.x) && detail::all_finite(f.x_lo);
    // The run of excursion refusals never exceeds the patience (and is not counted at 0).
    if (!finite || !(s.scale > S(0)) || !(s.lambda > S(0)) || !(s.dof > S(0)) ||
        !(s.prior_info >= S(0)) || !(s.weight >= S(0)) || !(f.P.D.minCoeff() >= S(0)) ||
        (sums.weighted_ && s.count > 0 && !(s.weight > S(0) && s.weight <= S(65536))) ||
        s.consecutive_excursions > o.recentre_patience)
      return Status::corrupt_state;
    opt_ = o;
    opt_status_ = Status::ok;
    info_ = info;
    st_[0] = s;
    fac_[0] = f;
    cur_ = 0;
    rejections_ = Rejections{};
    sums_ = sums;
    gate_ = g;
    return Status::ok;
  }

  // --- The exact map between normalized and raw coordinates ---------------------------
  /// x = T x' + t for data m' = (m̃ − c)/s: A is unchanged, A b = A c + s A b',
  /// x9 = cᵀAc + 2s cᵀ(A b') + s² x9'.
  static Vector9<S> to_raw(const Vector9<S>& xn, const Vector3<S>& c, S s) {
    return detail::frame_to_raw(xn, c, s);
  }
  /// The inverse map x' = T⁻¹(x − t).
  static Vector9<S> to_normalized(const Vector9<S>& x, const Vector3<S>& c, S s) {
    return detail::frame_to_normalized(x, c, s);
  }
  /// T = ∂x/∂x' (constant: the map is affine in x').
  static Matrix9<S> raw_jacobian(const Vector3<S>& c, S s) { return detail::frame_jacobian(c, s); }

 private:
  /// Scalars of the filter (small: copied freely).
  struct State {
    std::uint64_t count = 0;
    std::uint32_t consecutive_outliers = 0;  ///< the gate's memory (Options::outlier_patience)
    /// Excursion refusals since the last sample within reach (Options::recentre_patience).
    std::uint32_t consecutive_excursions = 0;
    Vector3<S> centre = Vector3<S>::Zero();
    S scale = S(1);
    S lambda = S(1);
    S dof = S(1);         ///< k₀ + ν_k (noise_variance)
    S prior_info = S(1);  ///< 1/p̃₀, discounted by λ_f (information form: in the sums' scale)
    // Running mean and covariance of the accepted samples u = (m̃ − c)/s (weights
    // discounted by λ_f like P), for excitation(). Kept as running means, not sums,
    // so that they do not stop changing in float on long runs. (Information form under
    // forgetting: weight is the last sample's weight in the sums, info_add_weighted().)
    S weight = S(0);
    Vector3<S> mean = Vector3<S>::Zero();
    Matrix3<S> cov = Matrix3<S>::Zero();
  };
  /// P = p_scale() · U diag(D) Uᵀ (the storage, detail::UdFactor), and x̂ (normalized
  /// coordinates).
  struct Factor {
    detail::UdFactor<S, 9> P;
    Vector9<S> x = Vector9<S>::Zero();
    /// x̂ = x + x_lo: the rounding error of every step of eq. (23) is carried (TwoSum), so
    /// that x̂ keeps following the data when its steps fall below S's resolution (about
    /// 1/k of x̂ after k samples; in float, from ~10⁶ samples on).
    Vector9<S> x_lo = Vector9<S>::Zero();
  };

  const Factor& fac() const { return fac_[cur_]; }
  const State& state() const { return st_[cur_]; }
  State& state() { return st_[cur_]; }

  static constexpr detail::BlobFormat blob_format() {
    return detail::BlobFormat{state_magic, state_version, sizeof(S), state_bytes};
  }

  /// The calibration of x̂, or why there is none (see solve()). `out` is written only on ok.
  /// x̂' and ok; in the information form the solve's refusal (singular, out_of_range), x
  /// then holding the prior.
  Status solved_x(Vector9<S>& x) const {
    if (!info_) {
      x = fac().x + fac().x_lo;
      return Status::ok;
    }
    InfoFit f;
    Status st = info_fit(f);
    if (st == Status::ok) {
      x = f.xA.template cast<S>();
      if (detail::all_finite(x)) return st;
      st = Status::out_of_range;  // beyond S's range (float)
    }
    x = fac().x;
    return st;
  }

  Status calibrate(Calibration<S>& out) const {
    if (opt_status_ != Status::ok) return opt_status_;
    if (state().count < opt_.min_samples) return Status::too_few_samples;
    if (const Status ex = opt_.excitation.check(excitation()); ex != Status::ok) return ex;
    const State& s = state();
    Vector9<S> x;
    if (const Status sx = solved_x(x); sx != Status::ok) return sx;
    Ellipsoid<S> e;
    Matrix3<S> root;  // √R from the decomposition the decoding makes: one, not two
    const Status st = ellipsoid_from_parameters(x, opt_.field_norm / s.scale, e, &root);
    if (st != Status::ok) return st;
    Calibration<S> cal;
    if (Calibration<S>::from_ellipsoid_and_root(e.R, Vector3<S>(s.centre + s.scale * e.b), root,
                                                opt_.field_norm, cal) != Status::ok)
      return Status::not_positive_definite;
    out = cal;
    return Status::ok;
  }

  /// jacobians() without its calibration() test, for solve(), which has made it already.
  bool frame_jacobians(Eigen::Matrix<S, 3, 9>& Jb, Matrix9<S>& JR) const {
    // b = c + s b': ∂b/∂x' is s times the Jacobian in the frame.
    if (ellipsoid_jacobians(normalized_x(), opt_.field_norm / state().scale, Jb, JR) != Status::ok)
      return false;
    Jb *= state().scale;
    return true;
  }

  /// P = p_scale · U D Uᵀ: Λ for the default recursion (P = Λ P̃), 1 for eq. (21).
  S p_scale() const {
    return opt_.lambda_recursion == LambdaRecursion::paper_eq21 ? S(1) : state().lambda;
  }

  /// Fixes the preconditioning at centre c and sets x̂₀, P₀, Λ₀: the state of a fresh
  /// filter about to take its first sample.
  void start(State& s, Factor& f, const Vector3<S>& c) const {
    s.count = 0;
    s.consecutive_outliers = 0;
    s.consecutive_excursions = 0;
    s.centre = c;
    // The motion moments start with the data (a restored empty state may hold others).
    s.weight = S(0);
    s.mean.setZero();
    s.cov.setZero();
    s.scale = opt_.scale > S(0) ? opt_.scale : opt_.field_norm;
    const S Fn = opt_.field_norm / s.scale;
    if (opt_.initial_x) {
      f.x = to_normalized(*opt_.initial_x, s.centre, s.scale);
    } else {
      f.x << S(1), S(1), S(0), S(0), S(0), S(0), S(0), S(0), -Fn * Fn;
    }
    s.lambda = opt_.initial_lambda;
    // Default recursion: P̃₀ = P₀/Λ₀. Eq. (21): P₀ itself.
    const S p0 = opt_.lambda_recursion == LambdaRecursion::paper_eq21
                     ? opt_.initial_variance
                     : opt_.initial_variance / opt_.initial_lambda;
    f.P.set_isotropic(p0);
    s.prior_info = S(1) / p0;
    s.dof = opt_.lambda_prior_weight;
  }

  /// An outlier: counted towards outlier_patience, and `excursions` is the run of
  /// excursion refusals it leaves (recentre_patience); the estimate itself is untouched.
  Status gate_refusal(const State& s, std::uint32_t excursions) {
    state().consecutive_outliers = s.consecutive_outliers + 1;
    state().consecutive_excursions = excursions;
    return Status::outlier;
  }

  Status gated_update(const Vector3<S>& sample) {
    if (!(std::isfinite(sample(0)) && std::isfinite(sample(1)) && std::isfinite(sample(2))))
      return Status::non_finite_sample;
    if (opt_.sensor_range > S(0) &&
        !(std::abs(sample(0)) < opt_.sensor_range && std::abs(sample(1)) < opt_.sensor_range &&
          std::abs(sample(2)) < opt_.sensor_range))
      return Status::out_of_range;
    const bool running = state().count > 0;
    if (running && !recentre_due(sample))
      return info_ ? info_step(sample) : step(state(), fac_[cur_], sample);
    return start_at(sample, running ? sample : opt_.centre.value_or(sample));
  }

  /// The first sample fixes the preconditioning (centre c) and the prior, and so does a
  /// re-centring: built aside, so that a refused start leaves the filter as it was. Out of
  /// line, so that the path of every other sample does not set up its frame.
  [[gnu::noinline]] Status start_at(const Vector3<S>& sample, const Vector3<S>& c) {
    State s;
    Factor prior;
    start(s, prior, c);
    // Options::initial_x carried to a centre far out can overflow S. The U-D step would then
    // refuse the sample; the sums would take it and leave a prior that is not finite.
    if (!detail::all_finite(prior.x)) return Status::out_of_range;
    if (!info_) return step(s, prior, sample);
    // Information form: the factor keeps the prior (x̂₀' and P̃₀) and the sums start empty.
    ConsistentEstimator<S, double> sums(sums_options(opt_.field_norm));
    sums.weighted_ = opt_.forgetting < S(1);
    if (const Status st = sums.add(sample); st != Status::ok) return st;
    s.count = 1;
    if (sums.weighted_) s.weight = S(1);  // the first sample's weight, as the prior's
    st_[cur_] = s;
    fac_[cur_] = prior;
    sums_ = sums;
    gate_ = Gate{};
    after_accept();
    return Status::ok;
  }

  /// Options::recentre_patience: the excursion gate has refused that many samples in a row
  /// and would refuse this one too.
  bool recentre_due(const Vector3<S>& sample) const {
    if (opt_.recentre_patience == 0 || state().consecutive_excursions < opt_.recentre_patience)
      return false;
    return beyond_excursion(state(), Vector3<S>((sample - state().centre) / state().scale));
  }

  /// Eqs. (20-24) from (from, in) into the spare state and factor, as a sequence of named
  /// steps; switches to them only when everything written is finite.
  Status step(const State& from, const Factor& in, const Vector3<S>& sample) {
    State& s = st_[cur_ ^ 1];
    s = from;
    const Vector3<S> m = (sample - s.centre) / s.scale;
    const RowVector9<S> h = regressor(m);
    const S y = target(m);
    if (!detail::all_finite(h) || !std::isfinite(y)) return Status::out_of_range;
    if (beyond_excursion(s, m))  // counted towards recentre_patience when that is on
      return gate_refusal(s, opt_.recentre_patience > 0 ? s.consecutive_excursions + 1 : 0);
    s.consecutive_excursions = 0;                                            // within reach
    const Memory mem = discount(s);                                          // λ_f
    const S e = (y - h.dot(in.x.transpose())) - h.dot(in.x_lo.transpose());  // (20)
    Vector9<S> f, v;
    in.P.project(h, mem.discount, f, v);
    if (!passes_gate(s, e, v.dot(f))) return gate_refusal(s, 0);
    ++s.count;
    const S r = paper_lambda(s, e);  // (21)
    Factor& out = fac_[cur_ ^ 1];
    Vector9<S> k, probe = Vector9<S>::Zero();  // k = P hᵀ; probe: x·0 is 0 unless x is not finite
    const S q = in.P.update(f, v, r, mem.discount, out.P, k, probe);  // (22), (24)
    update_x(in, k * (e * q), out);                                   // (23)
    noise_variance_lambda(s, e, q, k);                                // Λ
    accumulate_moments(s, m, mem.keep);
    probe += (out.P.D + out.x + out.x_lo) * S(0);
    // The motion moments too: a restored state may hold moments near overflow.
    probe.template head<3>() += s.mean * S(0);
    const S moments =
        s.cov(0, 0) + s.cov(1, 1) + s.cov(2, 2) + s.cov(0, 1) + s.cov(0, 2) + s.cov(1, 2);
    return commit(probe.sum() + (s.lambda + s.dof + s.prior_info + moments) * S(0));
  }

  /// The excursion gate (Options::max_excursion): m far from the centre c.
  bool beyond_excursion(const State& s, const Vector3<S>& m) const {
    if (!(opt_.max_excursion > S(0) && s.count > 0)) return false;
    const S reach = opt_.max_excursion * opt_.field_norm / s.scale;  // in units of m
    return m.squaredNorm() > reach * reach;
  }

  /// λ_f (keep) and 1/λ_f (discount) of one step.
  struct Memory {
    S keep = S(1);
    S discount = S(1);
  };
  /// Forgetting: P_{k−1} ← P_{k−1}/λ_f, and the same discount on Λ's sums (Λ, their
  /// ratio, is unchanged). No forgetting (λ_f = 1) and at the first sample: 1 and 1.
  Memory discount(State& s) const {
    if (!(opt_.forgetting < S(1) && s.count > 0)) return Memory{};
    s.dof *= opt_.forgetting;
    s.prior_info *= opt_.forgetting;
    return Memory{opt_.forgetting, S(1) / opt_.forgetting};
  }

  /// The innovation gate: e² ≤ gate² Var(e), Var(e) = h P hᵀ + Λ with the Λ before this
  /// sample (P = Λ P̃ by default), Λ no lower than Λ₀: while the motion has covered little
  /// of the sphere the fit follows the data closely and Λ reads low (1000x on a slow
  /// full-sphere start). After outlier_patience failures in a row it stays open until a
  /// sample passes again.
  bool passes_gate(State& s, S e, S hPh) const {
    if (!(opt_.outlier_gate > S(0))) return true;
    const bool paper = opt_.lambda_recursion == LambdaRecursion::paper_eq21;
    const S lambda = std::max(s.lambda, opt_.initial_lambda);
    const S var = paper ? hPh + lambda : lambda * (S(1) + hPh);
    const S dof = paper ? static_cast<S>(s.count) - S(9) : s.dof;
    const bool fails =
        dof >= opt_.outlier_gate_dof && e * e > opt_.outlier_gate * opt_.outlier_gate * var;
    if (fails && s.consecutive_outliers < opt_.outlier_patience) return false;
    s.consecutive_outliers = fails ? s.consecutive_outliers : 0;
    return true;
  }

  /// Eq. (21) for LambdaRecursion::paper_eq21, and the variance of v in P's units: 1 for
  /// P̃ (default), Λ_k for eq. (21).
  S paper_lambda(State& s, S e) const {
    if (opt_.lambda_recursion != LambdaRecursion::paper_eq21) return S(1);
    s.lambda += (e * e - s.lambda) / static_cast<S>(s.count);
    if (!(s.lambda > opt_.lambda_floor)) s.lambda = opt_.lambda_floor;
    return s.lambda;
  }

  /// (23), x̂ += K e exactly as x + x_lo (Knuth's TwoSum, elementwise).
  static void update_x(const Factor& in, const Vector9<S>& step, Factor& out) {
    const Vector9<S> sum = in.x + step;
    const Vector9<S> bb = sum - in.x;
    out.x_lo = in.x_lo + ((in.x - (sum - bb)) + (step - bb));
    out.x = sum;
  }

  /// Λ of LambdaRecursion::noise_variance: the residual sum of squares over ν kept as a
  /// running mean, so that neither sum stops growing in float on long runs:
  /// Λ += (e²q − Λ dν)/ν, q = 1/(1 + h P̃ hᵀ), dν = 1 − leverage.
  void noise_variance_lambda(State& s, S e, S q, const Vector9<S>& k) const {
    if (opt_.lambda_recursion != LambdaRecursion::noise_variance) return;
    // 1 − leverage, in [0, 1] in exact arithmetic; clamped against rounding.
    const S dnu = std::min(S(1), std::max(S(0), S(1) - s.prior_info * k.squaredNorm() * q));
    s.dof += dnu;
    s.lambda += (e * e * q - s.lambda * dnu) / s.dof;
    if (!(s.lambda > opt_.lambda_floor)) s.lambda = opt_.lambda_floor;
  }

  /// Running mean and covariance of m for excitation(), weights discounted as P's.
  static void accumulate_moments(State& s, const Vector3<S>& m, S keep) {
    s.weight = s.weight * keep + S(1);
    const S w = S(1) / s.weight;
    const Vector3<S> d = m - s.mean;
    s.mean += w * d;
    s.cov += w * (d * (m - s.mean).transpose() - s.cov);
  }

  /// Switches to the spare state and factor when `probe` (a sum of everything written,
  /// times 0) is 0, i.e. all of it is finite, and the spare is a state restore() accepts.
  Status commit(S probe) {
    const State& s = st_[cur_ ^ 1];
    if (!(probe == S(0))) return Status::out_of_range;
    if (!(s.lambda > S(0) && s.dof > S(0) && s.prior_info >= S(0))) return Status::out_of_range;
    cur_ ^= 1;
    return Status::ok;
  }

  /// J P Jᵀ with coefficient-wise products: at these sizes Eigen's operator* dispatches to
  /// its GEMM kernel, which references malloc.
  template <int Rows>
  static Eigen::Matrix<S, Rows, Rows> sandwich(const Eigen::Matrix<S, Rows, 9>& J,
                                               const Matrix9<S>& P) {
    const Eigen::Matrix<S, Rows, 9> JP = J.lazyProduct(P);
    return JP.lazyProduct(J.transpose());
  }

  // --- The information form (AkfForm::information) --------------------------------
  // x̂ minimizes J(x') = Σ (y'_j − h'_j x')² + p̃₀⁻¹ ‖x' − x̂₀'‖² over the accepted samples, in the
  // filter's frame A (m' = (m̃ − c)/s), which is what the U-D recursion computes step by step.
  // The sums live in the consistent estimator's frame B (its centre and scale follow the
  // data: centred, O(1) coordinates), u_B = (u_A − δ)/k. The algebraic residual obeys
  // r_A = k² r_B, and x_A = T(δ, k) x_B + t (to_raw with c = δ, s = k), so J is minimized
  // in frame B with the prior carried over (docs/design.md §4.1.1):
  //   (H_B + Π) x_B = g_B + Π x̂₀_B,  Π = TᵀT/(p̃₀ k⁴),  x̂₀_B = T⁻¹(x̂₀' − t),
  // with H_B, g_B from the sums (detail::z_moment_matrix), equilibrated and factored (LDLᵀ)
  // in double whatever S is. Then P̃' = T (k⁴(H_B + Π))⁻¹ Tᵀ, and Λ = (k₀Λ₀ + J_min)/(k₀ + ν)
  // with ν = k − 9 + p̃₀⁻¹ tr P̃' (the sums of LambdaRecursion in closed form).
  using W = double;  ///< the solve's scalar
  using Vector9W = Vector9<W>;
  using Matrix9W = Matrix9<W>;

  /// The accumulator's options: only F (its excitation figures) matters.
  static typename ConsistentEstimator<S, W>::Options sums_options(S field_norm) {
    typename ConsistentEstimator<S, W>::Options o;
    o.field_norm = field_norm;
    o.noise_variance = S(0);
    return o;
  }

  /// The prior carried into a frame B of the sums (a function of the two frames and of the
  /// prior weight only).
  struct PriorMap : detail::InfoPrior<W> {
    bool set = false;
    Vector3<S> centre = Vector3<S>::Zero();  ///< frame B, as the sums apply it
    S inv_scale = S(0);
    S prior_info = S(0);  ///< State::prior_info it was made with
  };
  /// The innovation gate's estimate, refreshed every Options::gate_refresh accepted samples.
  struct Gate {
    bool valid = false;
    std::uint64_t at = 0;                    ///< count when it was solved
    Vector3<S> centre = Vector3<S>::Zero();  ///< its frame B
    S inv_scale = S(0);
    Vector9<S> x = Vector9<S>::Zero();  ///< x̂ in frame B
    S threshold = S(0);             ///< gate² max(Λ, Λ₀)/k⁴: r_B² above it needs h P̃ hᵀ
    Vector9W D = Vector9W::Ones();  ///< equilibration of H_B + Π
    detail::Ldlt<W, 9> info;        ///< D (H_B + Π) D
    PriorMap prior;                 ///< cache for the next refresh (not saved)
  };
  /// One solve from the sums.
  struct InfoFit {
    PriorMap prior;
    detail::InfoNormal<W> normal;
    Vector9W xA = Vector9W::Zero();
    W J = W(0);  ///< J(x̂), frame A units (under forgetting, weighted λ_f^(k−j))
  };

  void make_prior(const Vector3<S>& centre, S inv_scale, PriorMap& p) const {
    const State& s = state();
    const W sA = W(s.scale);
    p.centre = centre;
    p.inv_scale = inv_scale;
    p.prior_info = s.prior_info;
    detail::make_info_prior<W>((centre.template cast<W>() - s.centre.template cast<W>()) / sA,
                               (W(1) / W(inv_scale)) / sA, W(s.prior_info),
                               fac().x.template cast<W>(), p);
    p.set = true;
  }

  /// The normal equations from the current sums, solved (detail::solve_info_normal).
  /// `prior` is the frame's prior map, kept when it is of the sums' frame and made again
  /// otherwise.
  Status solve_normal(PriorMap& prior, detail::InfoNormal<W>& n) const {
    if (opt_status_ != Status::ok) return opt_status_;
    if (state().count == 0) return Status::too_few_samples;
    if (!(prior.set && prior.centre == sums_.centre() && prior.inv_scale == sums_.inv_scale() &&
          prior.prior_info == state().prior_info))
      make_prior(sums_.centre(), sums_.inv_scale(), prior);
    return detail::solve_info_normal<W>(sums_.wide_sums(), prior, n);
  }

  /// x̂ (frames A and B) and J(x̂), from the current sums.
  Status info_fit(InfoFit& f) const {
    if (const Status st = solve_normal(f.prior, f.normal); st != Status::ok) return st;
    return detail::info_estimate<W>(f.normal, f.prior, info_weights().w, f.xA, f.J);
  }

  /// Λ' of the fit (LambdaRecursion::noise_variance in closed form) and, when asked, P̃'.
  W info_lambda(const InfoFit& f, Matrix9W* Pt_out) const {
    detail::InfoLambdaPrior<W> l;
    l.k0 = W(opt_.lambda_prior_weight);
    l.lambda0 = W(opt_.initial_lambda);
    l.floor = W(opt_.lambda_floor);
    l.prior_info = W(state().prior_info);
    return detail::info_lambda<W>(f.normal, f.prior, info_weights(), f.J, l, Pt_out);
  }

  /// The residual degrees of freedom the gate counts on, k₀ + k − 9: the lower bound of
  /// k₀ + ν (ν ≥ k − 9), so the gate never applies earlier than the U-D form's. Under
  /// forgetting (k₀ − 9) λ_f^(k−1) + Σ λ_f^(k−j).
  S info_gate_dof() const {
    if (!(opt_.forgetting < S(1)))
      return opt_.lambda_prior_weight + static_cast<S>(state().count) - S(9);
    const InfoWeights m = info_weights();  // the same bound, weighted
    return static_cast<S>((W(opt_.lambda_prior_weight) - W(9)) * m.decay + m.n);
  }

  /// The innovation gate of the information form: e² > gate² Var(e), Var(e) = Λ (1 + h P̃ hᵀ),
  /// against the estimate g, e = y − h x̂ = −k² r_B. This part tests e² > gate² Λ alone, which
  /// most samples pass: they pass whatever h P̃ hᵀ ≥ 0 is, and so by any estimate's P̃.
  MAGARRAY_ALWAYS_INLINE static bool info_gate_suspects(const Gate& g, const Vector3<S>& sample) {
    if (!g.valid) return false;  // not yet solved, or the gate is off
    const S x = (sample(0) - g.centre(0)) * g.inv_scale;
    const S y = (sample(1) - g.centre(1)) * g.inv_scale;
    const S z = (sample(2) - g.centre(2)) * g.inv_scale;
    const Vector9<S>& p = g.x;
    const S r = x * x + p(0) * (y * y) + p(1) * (z * z) - S(2) * (p(2) * x + p(3) * y + p(4) * z) +
                S(2) * (p(5) * (x * y) + p(6) * (x * z) + p(7) * (y * z)) + p(8);
    return r * r > g.threshold;
  }
  /// The whole test against g.
  static bool info_gate_fails(const Gate& g, const Vector3<S>& sample) {
    if (!info_gate_suspects(g, sample)) return false;
    return info_gate_fails_given_hph(g, Vector3<S>((sample - g.centre) * g.inv_scale));
  }
  /// The rest of the test, with h P̃ hᵀ (out of line: the fast path is the one above).
  [[gnu::noinline]] static bool info_gate_fails_given_hph(const Gate& g, const Vector3<S>& u) {
    const Vector3<W> v = u.template cast<W>();
    const Eigen::Matrix<W, 1, 9> h = regressor(v);
    const W rw = v(0) * v(0) + h.dot(g.x.template cast<W>().transpose());
    const W hPh = g.info.inverse_quadratic(g.D.cwiseProduct(h.transpose()));
    return rw * rw > W(g.threshold) * (W(1) + hPh);
  }

  /// Solves the gate's estimate g from the current sums (g.prior is its cache).
  void solve_gate(Gate& g) const {
    g.at = state().count;
    g.valid = false;
    if (!(opt_.outlier_gate > S(0) && info_gate_dof() >= opt_.outlier_gate_dof)) return;
    detail::InfoNormal<W> n;
    if (solve_normal(g.prior, n) != Status::ok) return;
    // At the solution J_B = Q₀₀ + x̂₀ᵀΠx̂₀ − (g + Πx̂₀)ᵀx̂: cheap, and in double accurate
    // enough for a gate.
    const InfoWeights m = info_weights();
    const W J = std::max(W(0), g.prior.k4 * (n.Q(0, 0) + g.prior.x0Pix0 - n.rhs.dot(n.xB))) / m.w;
    if (!std::isfinite(J)) return;
    const W k0 = W(opt_.lambda_prior_weight) * m.decay;
    const W dof = std::max(k0, W(info_gate_dof()));  // ν's lower bound, as the gate's
    const W lambda = std::max((k0 * W(opt_.initial_lambda) + J) / dof, W(opt_.lambda_floor));
    const W gate = W(opt_.outlier_gate);
    const Vector9<S> x = n.xB.template cast<S>();
    const S threshold =
        static_cast<S>(gate * gate * std::max(lambda, W(opt_.initial_lambda)) / g.prior.k4);
    // In S both may overflow (frames far apart): then the gate stays off until the next
    // refresh, and the state stays one that restore() accepts.
    if (!(detail::all_finite(x) && std::isfinite(threshold))) return;
    // h P̃ hᵀ is w hᵀ(H_B + Π)⁻¹h in the weights' running scale: √w goes into D.
    g.D = n.D;
    if (opt_.forgetting < S(1)) g.D *= std::sqrt(m.w);
    g.info = n.info;
    g.valid = true;
    g.centre = g.prior.centre;
    g.inv_scale = g.prior.inv_scale;
    g.x = x;
    g.threshold = threshold;
  }

  /// After an accepted sample: solve the gate's estimate again when it is due
  /// (Options::gate_refresh, at most every as many samples as the last estimate rested on).
  MAGARRAY_ALWAYS_INLINE void after_accept() {
    const std::uint64_t n = state().count;
    // (The estimate keeps its own frame: a move of the sums' frame does not touch it.)
    if (gate_.at != 0) {
      if (n - gate_.at < std::min<std::uint64_t>(opt_.gate_refresh, gate_.at)) return;
    } else if (!(opt_.outlier_gate > S(0) && info_gate_dof() >= opt_.outlier_gate_dof)) {
      return;
    }
    solve_gate(gate_);
  }

  /// One sample of the information form: the gates, then its monomials into the sums. A
  /// refusal leaves everything as it was but the gates' run counters (as step()).
  // Scalar code, forced inline: in a large translation unit the compiler otherwise leaves
  // the small Eigen helpers of this path out of line (measured: 1.3x the time in float).
  MAGARRAY_ALWAYS_INLINE Status info_step(const Vector3<S>& sample) {
    State& s = state();
    const S dx = sample(0) - s.centre(0), dy = sample(1) - s.centre(1),
            dz = sample(2) - s.centre(2);
    // out_of_range as in step(): the regressor in the filter's frame, 2·(d/s)², would
    // overflow S (tested without a division; NaN fails it too).
    const S limit = s.scale * safe_reach();
    if (!(std::abs(dx) <= limit && std::abs(dy) <= limit && std::abs(dz) <= limit))
      return Status::out_of_range;
    // The excursion gate in raw units: |m̃ − c| > max_excursion·F (beyond_excursion()).
    const S reach = opt_.max_excursion * opt_.field_norm;
    if (opt_.max_excursion > S(0) && dx * dx + dy * dy + dz * dz > reach * reach)
      return gate_refusal(s, opt_.recentre_patience > 0 ? s.consecutive_excursions + 1 : 0);
    if (info_gate_suspects(gate_, sample)) return info_gated(sample);
    return info_accept(sample, 0, nullptr);
  }

  /// Just below √(max/2): a frame coordinate up to it keeps 2u² finite.
  static constexpr S safe_reach() {
    if constexpr (std::is_same_v<S, float>)
      return 1.3e19f;
    else
      return 9.4e153;
  }

  /// A sample that the residual test suspects (rare, out of line): decided by the whole test
  /// against the estimate of every sample accepted so far, as by the per-sample gate. A stale
  /// estimate is solved again first, into a copy, so that a refusal changes nothing.
  [[gnu::noinline]] Status info_gated(const Vector3<S>& sample) {
    State& s = state();
    if (gate_.at != s.count) {
      Gate current = gate_;
      solve_gate(current);
      if (!info_gate_fails(current, sample)) return info_accept(sample, 0, &current);
      if (s.consecutive_outliers >= opt_.outlier_patience)  // patience spent: gate open
        return info_accept(sample, s.consecutive_outliers, &current);
      return gate_refusal(s, 0);
    }
    if (!info_gate_fails(gate_, sample)) return info_accept(sample, 0, nullptr);
    if (s.consecutive_outliers >= opt_.outlier_patience)
      return info_accept(sample, s.consecutive_outliers, nullptr);
    return gate_refusal(s, 0);
  }

  /// Accepts a sample: its monomials into the sums, then the gate's estimate (`fresh`, when
  /// one was solved for it, or a refresh when due).
  MAGARRAY_ALWAYS_INLINE Status info_accept(const Vector3<S>& sample, std::uint32_t outliers,
                                            const Gate* fresh) {
    if (opt_.forgetting < S(1)) {
      if (const Status st = info_add_weighted(sample); st != Status::ok) return st;
    } else if (const Status st = sums_.add_sample(sample); st != Status::ok) {
      return st;
    }
    if (fresh) gate_ = *fresh;
    State& s = state();
    s.consecutive_excursions = 0;
    s.consecutive_outliers = outliers;
    ++s.count;
    after_accept();
    return Status::ok;
  }

  /// Forgetting in the information form: sample j enters the sums with weight w_j =
  /// λ_f^−(j−1) in a running scale (s.weight, the last one), the prior with s.prior_info,
  /// so that dividing by w_k gives the weights λ_f^(k−j) of the U-D form's P ← P/λ_f.
  /// When w passes 2^16, the sums, the prior and w are multiplied by a power of two
  /// (exactly), which brings w into [0.5, 1).
  [[gnu::noinline]] Status info_add_weighted(const Vector3<S>& sample) {
    State& s = state();
    const S w = s.weight / opt_.forgetting;
    if (const Status st = sums_.add_weighted(sample, w); st != Status::ok) return st;
    s.weight = w;
    // The weighted mean moves with what the weights remember: the sums' frame is refitted
    // every 256 samples too (when it is off, as at the powers of two).
    if (sums_.count() % 256 == 0) sums_.refit_frame();
    if (w > S(65536)) {
      int e = 0;
      (void)std::frexp(w, &e);
      const S f = std::ldexp(S(1), -e);
      sums_.scale_sums(f);
      s.weight *= f;
      s.prior_info *= f;  // (a prior map made before is made again: PriorMap::prior_info)
    }
    return Status::ok;
  }

  /// The exponential weights in the units of the problem (detail::InfoWeights).
  using InfoWeights = detail::InfoWeights<W>;
  InfoWeights info_weights() const {
    const State& s = state();
    InfoWeights m;
    if (!(opt_.forgetting < S(1))) {
      m.n = static_cast<W>(s.count);
      return m;
    }
    m.w = W(s.weight);
    const S p0 = opt_.initial_variance / opt_.initial_lambda;  // as start() sets 1/p̃₀
    m.decay = (W(s.prior_info) / W(S(1) / p0)) / m.w;
    const W lf = W(opt_.forgetting);
    m.n = (W(1) - lf * m.decay) / (W(1) - lf);
    return m;
  }

  Options opt_;
  Status opt_status_;
  // The current state and factor, and the spares an update writes into: switching to them
  // is the commit, so the next update reads nothing the last one has just stored (copying
  // the state into place at the end of an update cost add() up to 15% in double, as the
  // next update's loads of it waited for those stores, depending on code layout).
  State st_[2];
  Factor fac_[2];
  unsigned char cur_ = 0;  ///< index of the current state and factor
  Rejections rejections_;  ///< diagnostics, not state
  bool info_ = false;      ///< Options::information_form()
  /// Information form: the monomial sums of the accepted samples since the last start.
  ConsistentEstimator<S, W> sums_;
  Gate gate_;
};

}  // namespace magarray
