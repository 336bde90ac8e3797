// Magnetometer-to-accelerometer alignment R and dip δ from static samples (docs/design.md §4.6).
#pragma once

#include <magarray/config.hpp>
#include <magarray/detail/compensated_sum.hpp>
#include <magarray/detail/ldlt.hpp>
#include <magarray/detail/state_blob.hpp>
#include <magarray/detail/symmetric_eigen.hpp>
#include <magarray/factorization.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <optional>
#include <type_traits>

namespace magarray {

template <class S>
using Vector4 = Eigen::Matrix<S, 4, 1>;
template <class S>
using Matrix4 = Eigen::Matrix<S, 4, 4>;

/// The rotation R from the calibrated magnetometer frame into the calibrated accelerometer
/// frame, and the dip δ of the field (the inclination: positive below the horizontal, as the
/// World Magnetic Model's I). At rest, with unit vectors m̂ = m/|m| and â = a/|a| of the
/// calibrated field m and specific force a (which points up):
///   (R m̂)·â = −sin δ                                                           (A1)
template <class S>
struct Alignment {
  Matrix3<S> rotation = Matrix3<S>::Identity();  ///< R: calibrated mag → calibrated accel
  S dip = S(0);                                  ///< δ, radians
  /// Covariance of (φ, δ), radians²: φ the rotation-vector error of R on the left,
  /// R_true = exp([φ]×) R (accelerometer frame), δ the dip. From the fit's residual.
  Matrix4<S> covariance = Matrix4<S>::Zero();

  /// R m: a calibrated magnetometer vector in the accelerometer's frame.
  Vector3<S> apply(const Vector3<S>& m) const { return rotation * m; }
  /// Rotation angle of R, radians (0..π).
  S angle() const { return Eigen::AngleAxis<S>(rotation).angle(); }
  /// 1σ of the rotation error as an angle: √tr Cov(φ), radians.
  S angle_std() const { return std::sqrt(covariance.template topLeftCorner<3, 3>().trace()); }
  /// 1σ of δ, radians.
  S dip_std() const { return std::sqrt(covariance(3, 3)); }
};

/// Options of AlignmentEstimator.
template <class S>
struct AlignmentOptions {
  /// solve() refuses (too_few_samples) below this many static pairs. At least 5: four
  /// unknowns and a residual to estimate the noise from.
  std::uint64_t min_samples = 20;
  /// solve() refuses (weak_excitation) when the orientations leave a rotation of R
  /// unobservable: the figure AlignmentSummary::observability must reach this. It is
  /// √λmin of the per-sample information about φ (δ eliminated) over cos δ, 0 when all
  /// orientations share one vertical, 1/√3 = 0.577 for orientations covering the sphere.
  /// Default 0.05; 0 disables the check.
  S min_observability = S(0.05);
  std::uint32_t max_iterations = 30;  ///< Gauss-Newton steps from each start, 1..1000
  /// Converged when a step's rotation (radians) and its change of sin δ are both below this.
  S tolerance = std::is_same_v<S, float> ? S(1e-6) : S(1e-12);

  /// ok, or invalid_argument (min_samples < 5, a threshold negative or not finite,
  /// max_iterations outside 1..1000).
  Status validate() const {
    if (min_samples < 5 || max_iterations == 0 || max_iterations > 1000)
      return Status::invalid_argument;
    if (!(std::isfinite(min_observability) && min_observability >= S(0)))
      return Status::invalid_argument;
    if (!(std::isfinite(tolerance) && tolerance > S(0))) return Status::invalid_argument;
    return Status::ok;
  }
};

/// What AlignmentEstimator::solve() found, and the figures that say how well.
template <class S>
struct AlignmentSummary {
  Status status = Status::too_few_samples;
  std::uint64_t count = 0;
  Rejections rejections;
  Alignment<S> alignment;  ///< written only on Status::ok
  /// 1σ of the residual of (A1), from the fit: ≈ √(σ̂a² + σ̂m²)·cos δ for unit-vector
  /// noise σ̂a, σ̂m per axis (rad). Filled when a fit was made.
  S residual_std = S(0);
  /// √λmin of the information about φ per sample, over cos δ (AlignmentOptions::
  /// min_observability). Filled when a fit was made.
  S observability = S(0);
  std::uint32_t iterations = 0;  ///< Gauss-Newton steps of the start kept
  /// Another minimum fits the data as well (costs within 5·√(2n)·σ̂²) and lies elsewhere:
  /// the verticals all lay in one plane (two of them, or tilts about one axis), which leaves
  /// a half turn about its normal (and the dip's sign) open. The minimum nearer the identity
  /// is the one given; a vertical off that plane settles it. Only set on Status::ok.
  bool ambiguous = false;
};

namespace detail {

/// [v]×: the matrix of v × ·.
template <class S>
Matrix3<S> skew(const Vector3<S>& v) {
  Matrix3<S> m;
  m << S(0), -v(2), v(1), v(2), S(0), -v(0), -v(1), v(0), S(0);
  return m;
}

/// exp([φ]×), a proper rotation.
template <class S>
Matrix3<S> rotation_exp(const Vector3<S>& phi) {
  const S a = phi.norm();
  if (!(a > S(0))) return Matrix3<S>::Identity();
  return Eigen::AngleAxis<S>(a, phi / a).toRotationMatrix();
}

/// The sufficient statistics of (A1): z = (vec R, sin δ), residual ρ = [vec(â m̂ᵀ); 1]ᵀ z,
/// so Σ ρ² = zᵀ M z with M = Σ [v; 1][v; 1]ᵀ, v = vec(â m̂ᵀ) (column-major: vᵀ vec R =
/// âᵀ R m̂).
template <class T>
using AlignmentMoments = Eigen::Matrix<T, 10, 10>;

/// The Gauss-Newton fit of (R, s = sin δ) to M from one start. Returns the cost zᵀ M z;
/// H is the Gauss-Newton matrix at the end (of (φ, s)).
template <class T>
struct AlignmentFit {
  Matrix3<T> R = Matrix3<T>::Identity();
  T s = T(0);
  T cost = T(0);
  Matrix4<T> H = Matrix4<T>::Zero();
  std::uint32_t iterations = 0;
  bool converged = false;
};

template <class T>
Eigen::Matrix<T, 9, 3> rotation_jacobian(const Matrix3<T>& R) {
  // d vec(exp([φ]×) R)/dφ at φ = 0: column j is vec([e_j]× R).
  Eigen::Matrix<T, 9, 3> J;
  for (int j = 0; j < 3; ++j) {
    const Matrix3<T> d = skew<T>(Vector3<T>::Unit(j)) * R;
    J.col(j) = Eigen::Map<const Vector9<T>>(d.data());
  }
  return J;
}

template <class T>
AlignmentFit<T> fit_alignment(const AlignmentMoments<T>& M, Matrix3<T> R, T s,
                              std::uint32_t max_iterations, T tolerance) {
  AlignmentFit<T> f;
  const Matrix9<T> S2 = M.template topLeftCorner<9, 9>();
  const Vector9<T> S1 = M.template block<9, 1>(0, 9);
  const T n = M(9, 9);
  for (std::uint32_t it = 0;; ++it) {
    const Eigen::Map<const Vector9<T>> r(R.data());
    const Eigen::Matrix<T, 9, 3> J = rotation_jacobian(R);
    const Vector9<T> Sr = S2 * r + s * S1;  // half the gradient of zᵀMz in vec R
    f.H.template topLeftCorner<3, 3>() = J.transpose() * S2 * J;
    f.H.template block<3, 1>(0, 3) = J.transpose() * S1;
    f.H.template block<1, 3>(3, 0) = f.H.template block<3, 1>(0, 3).transpose();
    f.H(3, 3) = n;
    Vector4<T> g;
    g.template head<3>() = J.transpose() * Sr;
    g(3) = S1.dot(r) + n * s;
    f.R = R;
    f.s = s;
    f.cost = r.dot(S2 * r) + T(2) * s * S1.dot(r) + n * s * s;
    f.iterations = it;
    if (it == max_iterations) return f;
    // A little damping keeps the step finite along a direction the data leave undetermined
    // (one vertical only); it does not move the fixed point g = 0. The caller judges the
    // information afterwards.
    Matrix4<T> Hd = f.H;
    Hd.diagonal().array() +=
        std::sqrt(std::numeric_limits<T>::epsilon()) * f.H.diagonal().maxCoeff();
    Ldlt<T, 4> ldlt;
    if (!ldlt.compute(Hd, std::numeric_limits<T>::epsilon())) return f;
    const Vector4<T> step = -ldlt.solve(g);
    if (!step.allFinite()) return f;
    R = polar_rotation<T>(rotation_exp<T>(step.template head<3>()) * R);
    s += step(3);
    if (step.template head<3>().norm() < tolerance && std::abs(step(3)) < tolerance) {
      f.converged = true;
      tolerance = T(0);  // one more pass to refresh H, g and the cost at the new point
      max_iterations = it + 1;
    }
  }
}

/// Closed-form start: (A1) is linear in z = (vec R, sin δ); the unit z that minimizes zᵀ M z
/// (the smallest eigenvector of M), its 3x3 part projected onto SO(3). Its sign is the one
/// whose 3x3 part has a positive determinant.
template <class T>
std::optional<Matrix3<T>> closed_form_rotation(const AlignmentMoments<T>& M) {
  const SymmetricEigen<T, 10> es = symmetric_eigen<T, 10>(M);
  if (!es.converged) return std::nullopt;
  const Eigen::Matrix<T, 10, 1> z = es.vectors.col(0);
  Matrix3<T> A = Eigen::Map<const Matrix3<T>>(z.data());
  if (!A.allFinite()) return std::nullopt;
  if (A.determinant() < T(0)) A = -A;
  return polar_rotation<T>(A);
}

}  // namespace detail

/// Fisher information of (φ, δ) from one static pair, at the true R and δ, for noise-free unit
/// vectors m̂, â and per-axis noise σm, σa of those unit vectors (the raw noise over |m|, |a|):
///   J = [ (R m̂ × â)ᵀ, cos δ ],  var ρ = (σa² + σm²) cos² δ,  I = Jᵀ J / var ρ,
/// for noise isotropic about each unit vector. The Cramér–Rao bound of N pairs is (Σ I)⁻¹
/// (docs/design.md §4.6). Zero at |δ| = 90° (a vertical field: the pair tells nothing).
template <class S>
Matrix4<S> alignment_information(const Matrix3<S>& R, S dip, const Vector3<S>& m_unit,
                                 const Vector3<S>& a_unit, S sigma_m, S sigma_a) {
  Vector4<S> J;
  J.template head<3>() = (R * m_unit).cross(a_unit);
  J(3) = std::cos(dip);
  const S var = (sigma_a * sigma_a + sigma_m * sigma_m) * std::cos(dip) * std::cos(dip);
  if (!(var > S(0))) return Matrix4<S>::Zero();
  return J * J.transpose() / var;
}

/// Streaming estimator of the alignment R and dip δ (A1) from static pairs of calibrated
/// vectors: O(1) memory (the 55 distinct sums of M), no heap, no exceptions.
///
/// At the truth the residual ρ of (A1) has the same variance (σa² + σm²) cos² δ in every
/// pair, so least squares on (A1) over SO(3) × s is the maximum-likelihood estimate for given
/// calibrations, when the noise about each unit vector is isotropic (after C̄⁻¹ it is not
/// quite: least squares then stays consistent, a little above the bound). Normalizing
/// shrinks the mean of each unit vector by 1 − σ², which biases sin δ by −(σa² + σm²) sin δ:
/// solve() corrects it with σ̂² from the residual. solve() starts Gauss-Newton from the closed
/// form, from R = I and from the half turn that coplanar verticals leave open, and keeps the
/// best.
///
/// S is the scalar of the sums (compensated: hi + lo); T that of solve(), double by default
/// whatever S is, as the residual's cost cancels to the noise level (in float, σ̂ and the
/// covariance would be lost below σ ≈ 3·10⁻⁴).
///
/// The contract of docs/design.md §8, where it differs: the sample is a pair
/// add(m, a), of the calibrated field and specific force at rest (any units: both are
/// normalized), and calibration() is an Alignment.
template <class S, class T = double>
class AlignmentEstimator {
  static_assert(std::is_floating_point_v<S> && std::is_floating_point_v<T>);

 public:
  using Scalar = S;
  using Options = AlignmentOptions<S>;
  using Summary = AlignmentSummary<S>;
  /// Distinct sums of M: its upper triangle, row by row.
  static constexpr int sum_count = 55;

  explicit AlignmentEstimator(const Options& options = Options())
      : options_(options), options_status_(options.validate()) {}

  Status options_status() const { return options_status_; }
  const Options& options() const { return options_; }
  /// Pairs accepted since construction or reset().
  std::uint64_t count() const { return n_; }
  /// Refused pairs by reason since construction or reset().
  const Rejections& rejections() const { return rejections_; }

  /// Feeds one static pair: m the calibrated magnetometer vector, a the calibrated
  /// accelerometer vector (specific force, pointing up at rest). Refused, changing nothing:
  /// the options' status, non_finite_sample, out_of_range (a vector of zero length).
  Status add(const Vector3<S>& m, const Vector3<S>& a) {
    const Status st = add_pair(m, a);
    rejections_.record(st);
    return st;
  }

  /// Adds another estimator's pairs: exactly as one pass over both, up to rounding.
  /// size_mismatch when their options differ (refused, changing nothing).
  Status merge(const AlignmentEstimator& other) {
    if (options_status_ != Status::ok) return options_status_;
    if (!same_options(other.options_)) return Status::size_mismatch;
    detail::compensated_add(hi_, lo_, other.hi_);
    detail::compensated_add(hi_, lo_, other.lo_);
    n_ += other.n_;
    return Status::ok;
  }

  /// Forgets every pair and the rejection counts; keeps the options.
  void reset() {
    hi_.setZero();
    lo_.setZero();
    n_ = 0;
    rejections_ = Rejections{};
  }

  /// The alignment and its figures, or why there is none (also in summary.status): the
  /// options' status, too_few_samples, weak_excitation (the orientations leave a rotation
  /// unobservable: all about one vertical, say), not_converged.
  Status solve(Summary& summary) const {
    summary.count = n_;
    summary.rejections = rejections_;
    summary.alignment = Alignment<S>{};
    summary.residual_std = S(0);
    summary.observability = S(0);
    summary.iterations = 0;
    summary.ambiguous = false;
    summary.status = solve_fit(summary);
    if (summary.status != Status::ok) {
      summary.alignment = Alignment<S>{};
      summary.ambiguous = false;
    }
    return summary.status;
  }

  /// The optional form of solve().
  std::optional<Alignment<S>> calibration() const {
    Summary s;
    if (solve(s) != Status::ok) return std::nullopt;
    return s.alignment;
  }

  /// The sums M of (A1) (docs/design.md §4.6), in T.
  detail::AlignmentMoments<T> moments() const { return moments_of(hi_, lo_); }

  // --- Save / restore ---------------------------------------------------------------
  static constexpr std::uint16_t state_version = 1;
  static constexpr std::uint32_t state_magic = 0x4C41414Du;  // "MAAL" in little-endian bytes
  /// Exact size of a saved state: header, options, the sums (hi and lo), the count, CRC-32.
  static constexpr std::size_t state_bytes =
      detail::BlobFormat::header_bytes + 8 + 2 * sizeof(S) + 4 + 2 * sum_count * sizeof(S) + 8 + 4;

  /// Writes the whole estimator (options included; not the rejection counts) into
  /// out[0, state_bytes). Status::size_mismatch when capacity < state_bytes.
  Status save(std::uint8_t* out, std::size_t capacity) const {
    detail::ByteWriter w;
    if (const Status st = blob_format().begin(out, capacity, w); st != Status::ok) return st;
    w.put(options_.min_samples);
    w.put(options_.min_observability);
    w.put(options_.tolerance);
    w.put(options_.max_iterations);
    for (const Sums* a : {&hi_, &lo_})
      for (int i = 0; i < sum_count; ++i) w.put((*a)(i));
    w.put(n_);
    return blob_format().end(out, w);
  }

  /// Replaces the whole estimator (options included) by a saved one. Refused, leaving it
  /// untouched: corrupt_state (truncated, damaged, or an impossible state) or
  /// version_mismatch (another format version, or saved with another scalar type).
  Status restore(const std::uint8_t* in, std::size_t size) {
    detail::ByteReader r;
    if (const Status st = blob_format().open(in, size, r); st != Status::ok) return st;
    Options o;
    o.min_samples = r.get<std::uint64_t>();
    o.min_observability = r.get<S>();
    o.tolerance = r.get<S>();
    o.max_iterations = r.get<std::uint32_t>();
    Sums a[2];
    for (Sums& x : a)
      for (int i = 0; i < sum_count; ++i) x(i) = r.get<S>();
    const auto n = r.get<std::uint64_t>();
    MAGARRAY_ASSERT(r.size() == state_bytes - 4);
    if (o.validate() != Status::ok || !a[0].allFinite() || !a[1].allFinite() ||
        !plausible(moments_of(a[0], a[1]), n))
      return Status::corrupt_state;
    options_ = o;
    options_status_ = Status::ok;
    hi_ = a[0];
    lo_ = a[1];
    n_ = n;
    rejections_ = Rejections{};
    return Status::ok;
  }

 private:
  using Sums = Eigen::Matrix<S, sum_count, 1>;

  static detail::BlobFormat blob_format() {
    return {state_magic, state_version, static_cast<std::uint8_t>(sizeof(S)), state_bytes};
  }

  template <class Sums_>
  static detail::AlignmentMoments<T> moments_of(const Sums_& hi, const Sums_& lo) {
    detail::AlignmentMoments<T> M;
    int k = 0;
    for (int i = 0; i < 10; ++i)
      for (int j = i; j < 10; ++j, ++k)
        M(i, j) = M(j, i) = static_cast<T>(hi(k)) + static_cast<T>(lo(k));
    return M;
  }

  /// What sums of n pairs of unit vectors must satisfy: finite; the count M(9, 9) = n; every
  /// |M_ij| ≤ n (|v_i| ≤ 1); trace of the 9x9 block n (|v|² = |â|²|m̂|² = 1); a non-negative
  /// diagonal. (Not required: M positive semi-definite, which rounding may break.)
  static bool plausible(const detail::AlignmentMoments<T>& M, std::uint64_t n) {
    if (!M.allFinite()) return false;
    const T N = static_cast<T>(n);
    const T slack = T(1e-4) * N + T(1);  // rounding of unit vectors in S, summed
    if (!(std::abs(M(9, 9) - N) <= T(1e-9) * N + T(0.5))) return false;
    if (!(M.cwiseAbs().maxCoeff() <= N + slack)) return false;
    if (!(M.diagonal().minCoeff() >= -slack)) return false;
    return std::abs(M.template topLeftCorner<9, 9>().trace() - N) <= slack;
  }

  bool same_options(const Options& o) const {
    return o.min_samples == options_.min_samples &&
           o.min_observability == options_.min_observability && o.tolerance == options_.tolerance &&
           o.max_iterations == options_.max_iterations;
  }

  Status add_pair(const Vector3<S>& m, const Vector3<S>& a) {
    if (options_status_ != Status::ok) return options_status_;
    if (!detail::all_finite(m) || !detail::all_finite(a)) return Status::non_finite_sample;
    Vector3<S> mu, au;
    if (!unit(m, mu) || !unit(a, au)) return Status::out_of_range;
    Eigen::Matrix<S, 10, 1> v;
    for (int j = 0; j < 3; ++j)
      for (int i = 0; i < 3; ++i) v(3 * j + i) = au(i) * mu(j);  // vec(â m̂ᵀ), column-major
    v(9) = S(1);
    Sums x;
    int k = 0;
    for (int i = 0; i < 10; ++i)
      for (int j = i; j < 10; ++j) x(k++) = v(i) * v(j);
    detail::compensated_add(hi_, lo_, x);
    ++n_;
    return Status::ok;
  }

  /// v/|v|, a unit vector to rounding whatever v's scale: v is first divided by its largest
  /// |component| (a subnormal v divided by its norm alone is not unit: (1, 1, 0)·ulp has a
  /// norm that rounds to 1 ulp). False for a zero vector.
  static bool unit(const Vector3<S>& v, Vector3<S>& u) {
    const S big = v.cwiseAbs().maxCoeff();
    if (!(big > S(0) && std::isfinite(big))) return false;
    u = v / big;
    u /= u.norm();  // |u| in [1, √3] before: no overflow, no loss
    return true;
  }

  Status solve_fit(Summary& out) const {
    if (options_status_ != Status::ok) return options_status_;
    if (n_ < options_.min_samples) return Status::too_few_samples;
    const detail::AlignmentMoments<T> M = moments();
    // Starts: R = I (mountings are usually within a few degrees of the nominal axes), the
    // closed form (fails, or is arbitrary, when M is rank deficient), and below the half
    // turn of the best so far.
    const auto tol = static_cast<T>(options_.tolerance);
    const auto start_s = [&](const Matrix3<T>& R) {
      // The best s for a given R: s = −S1ᵀ vec R / n.
      const Eigen::Map<const Vector9<T>> r(R.data());
      return -M.template block<9, 1>(0, 9).dot(r) / M(9, 9);
    };
    detail::AlignmentFit<T> fits[3];
    int n_fits = 0, best = -1;
    const auto run = [&](const Matrix3<T>& R0, T s0) {
      fits[n_fits] = detail::fit_alignment<T>(M, R0, s0, options_.max_iterations, tol);
      if (fits[n_fits].converged && (best < 0 || fits[n_fits].cost < fits[best].cost))
        best = n_fits;
      ++n_fits;
    };
    run(Matrix3<T>::Identity(), start_s(Matrix3<T>::Identity()));
    if (const auto R0 = detail::closed_form_rotation<T>(M)) run(*R0, start_s(*R0));
    const T n = M(9, 9);
    if (best < 0) {
      // No start converged: wandering along a direction the data leave undetermined
      // (weak_excitation) or not (not_converged).
      int i = 0;
      for (int j = 1; j < n_fits; ++j)
        if (fits[j].cost < fits[i].cost) i = j;
      out.observability = observability(fits[i], n);
      return out.observability < options_.min_observability ? Status::weak_excitation
                                                            : Status::not_converged;
    }
    // Verticals â that all lie in one plane (two of them, or tilts about one axis) leave a half
    // turn about that plane's normal n̂ open: it maps â to −â, so (R, s) and (exp(π[n̂]×) R, −s)
    // fit alike. n̂ is the least direction of Σ â âᵀ, which M holds: Σ_j M(3j + i, 3j + k).
    Matrix3<T> verticals = Matrix3<T>::Zero();
    for (int i = 0; i < 3; ++i)
      for (int k = 0; k < 3; ++k)
        for (int j = 0; j < 3; ++j) verticals(i, k) += M(3 * j + i, 3 * j + k);
    const detail::SymmetricEigen<T, 3> ve = detail::symmetric_eigen<T, 3>(verticals);
    if (ve.converged) {
      const Vector3<T> normal = ve.vectors.col(0).normalized();
      const Matrix3<T> half_turn = T(2) * normal * normal.transpose() - Matrix3<T>::Identity();
      run(Matrix3<T>(half_turn * fits[best].R), -fits[best].s);
    }
    // Distinct minima the data cannot tell apart: their costs within 5σ of the spread of a
    // χ² difference, 5·√(2n)·σ̂². The one nearer the identity is kept, and the summary says
    // so.
    const T margin = T(5) * std::sqrt(T(2) * n) * std::max(fits[best].cost, T(0)) / (n - T(4)) +
                     T(16) * std::numeric_limits<T>::epsilon() * n;
    const int first_best = best;
    bool ambiguous = false;
    for (int i = 0; i < n_fits; ++i) {
      if (i == first_best || !fits[i].converged || fits[i].cost > fits[first_best].cost + margin)
        continue;
      const Matrix3<T> between = fits[i].R * fits[first_best].R.transpose();
      if (Eigen::AngleAxis<T>(between).angle() < T(1e-2)) continue;
      ambiguous = true;
      if (Eigen::AngleAxis<T>(fits[i].R).angle() < Eigen::AngleAxis<T>(fits[best].R).angle())
        best = i;
    }
    const detail::AlignmentFit<T>& fit = fits[best];
    // An indefinite M beyond the rounding of the sums' products in S (a damaged state that
    // passed restore's checks).
    if (fit.cost < -T(64) * static_cast<T>(std::numeric_limits<S>::epsilon()) * n)
      return Status::not_positive_definite;
    if (!(std::abs(fit.s) < T(1))) return Status::not_converged;
    const T c2 = T(1) - fit.s * fit.s;
    out.observability = observability(fit, n);
    const T var = std::max(fit.cost, T(0)) / (n - T(4));
    out.residual_std = static_cast<S>(std::sqrt(var));
    out.iterations = fit.iterations;
    if (out.observability < options_.min_observability) return Status::weak_excitation;
    out.ambiguous = ambiguous;
    // Normalizing shrinks each unit vector's mean by 1 − σ² (σ² per axis), so the fit finds
    // (1 − σa² − σm²) sin δ; the residual gives σa² + σm² = var / cos² δ.
    const T shrink = T(1) - var / c2;
    const T s_true = shrink > T(0.5) ? fit.s / shrink : fit.s;
    if (!(std::abs(s_true) < T(1))) return Status::not_converged;
    // Cov(φ, s) = σ̂² H⁻¹ (factored, not inverted); δ = asin s, dδ = ds / cos δ.
    detail::Ldlt<T, 4> ldlt;
    if (!ldlt.compute(fit.H, std::numeric_limits<T>::epsilon())) return Status::singular;
    Matrix4<T> cov;
    for (int j = 0; j < 4; ++j) cov.col(j) = var * ldlt.solve(Vector4<T>::Unit(j));
    Vector4<T> d = Vector4<T>::Ones();
    d(3) = T(1) / std::sqrt(c2);
    cov = d.asDiagonal() * cov * d.asDiagonal();
    out.alignment.rotation = fit.R.template cast<S>();
    out.alignment.dip = static_cast<S>(std::asin(s_true));
    out.alignment.covariance = detail::symmetrized(cov).template cast<S>();
    return Status::ok;
  }

  /// √λmin of the information about φ with s eliminated (Schur complement), per pair, over
  /// cos δ (AlignmentSummary::observability).
  static S observability(const detail::AlignmentFit<T>& fit, T n) {
    const T c2 = T(1) - fit.s * fit.s;
    if (!(c2 > T(0))) return S(0);
    const Matrix3<T> Iphi =
        fit.H.template topLeftCorner<3, 3>() -
        fit.H.template block<3, 1>(0, 3) * fit.H.template block<1, 3>(3, 0) / fit.H(3, 3);
    const detail::SymmetricEigen<T, 3> es = detail::symmetric_eigen<T, 3>(Iphi);
    return static_cast<S>(std::sqrt(std::max(es.values(0), T(0)) / (n * c2)));
  }

  Options options_;
  Status options_status_ = Status::invalid_argument;
  Sums hi_ = Sums::Zero();  ///< compensated sums: hi_ + lo_ is the total
  Sums lo_ = Sums::Zero();
  std::uint64_t n_ = 0;
  Rejections rejections_;
};

}  // namespace magarray
