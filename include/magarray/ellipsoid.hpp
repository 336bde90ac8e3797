// The 9-parameter ellipsoid model (eqs. 13-18, 25-27 as corrected in docs/design.md §3) and
// Calibration.
#pragma once

#include <magarray/config.hpp>
#include <magarray/factorization.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>

#include <cmath>
#include <limits>
#include <optional>

namespace magarray {

/// Regressor of the linear ellipsoid model y = h x + v (eq. 16):
///   h(m̃) = [m̃y², m̃z², −2m̃x, −2m̃y, −2m̃z, 2m̃x m̃y, 2m̃x m̃z, 2m̃y m̃z, 1].
template <class S>
RowVector9<S> regressor(const Vector3<S>& m) {
  RowVector9<S> h;
  h << m.y() * m.y(), m.z() * m.z(), S(-2) * m.x(), S(-2) * m.y(), S(-2) * m.z(),
      S(2) * m.x() * m.y(), S(2) * m.x() * m.z(), S(2) * m.y() * m.z(), S(1);
  return h;
}

/// Target of the linear ellipsoid model: y(m̃) = −m̃x² (eq. 16).
template <class S>
S target(const Vector3<S>& m) {
  return -m.x() * m.x();
}

/// An ellipsoid (m̃ − b)ᵀ R (m̃ − b) = F² in raw sensor units.
template <class S>
struct Ellipsoid {
  Matrix3<S> R;  ///< symmetric positive definite shape matrix, R = C̄⁻ᵀ C̄⁻¹
  Vector3<S> b;  ///< centre (hard-iron bias), raw units
};

/// x(R, b, F) of eq. (18), corrected: with A = R / r11,
///   x = [A22, A33, (Ab)1, (Ab)2, (Ab)3, A12, A13, A23, bᵀAb − F²/r11].
/// Requires r11 > 0 and F > 0 (checked by MAGARRAY_ASSERT: a caller's bug).
/// Conditioning: x9 cancels by about bᵀRb/F² (the centre's distance in ellipsoid
/// radii, squared), so estimators centre and scale their data before using x.
template <class S>
Vector9<S> ellipsoid_parameters(const Matrix3<S>& R, const Vector3<S>& b, S field_norm) {
  MAGARRAY_ASSERT(R(0, 0) > S(0));
  MAGARRAY_ASSERT(field_norm > S(0));
  const Matrix3<S> A = R / R(0, 0);
  const Vector3<S> Ab = A * b;
  // F²/r11 as (F/√r11)²: F² alone overflows where the quotient does not.
  const S Fr = field_norm / std::sqrt(R(0, 0));
  Vector9<S> x;
  x << A(1, 1), A(2, 2), Ab(0), Ab(1), Ab(2), A(0, 1), A(0, 2), A(1, 2), b.dot(Ab) - Fr * Fr;
  return x;
}

/// The normalized shape A (A11 = 1) held in x (eq. 25's matrix).
template <class S>
Matrix3<S> shape_from_parameters(const Vector9<S>& x) {
  Matrix3<S> A;
  A << S(1), x(5), x(6), x(5), x(0), x(7), x(6), x(7), x(1);
  return A;
}

/// Inverse of ellipsoid_parameters (eqs. 25-27, corrected):
///   b = A⁻¹ [x3 x4 x5]ᵀ, r11 = F² / (bᵀ A b − x9), R = r11 A.
/// Status::not_positive_definite when A is not SPD or r11 ≤ 0 (no real ellipsoid),
/// Status::invalid_field_norm when F is not a positive finite number,
/// Status::non_finite_sample when x holds NaN/Inf,
/// Status::out_of_range when x is finite but b, bᵀAb, r11 or R is not a number of S
/// (overflow, or r11 below the smallest normal). `out` is written only on Status::ok.
/// When `root` is not null it receives the symmetric root of R (eq. 29), from the
/// eigen-decomposition of A the SPD test made anyway: R = r11 A, so √R = √r11 √A.
template <class S>
Status ellipsoid_from_parameters(const Vector9<S>& x, S field_norm, Ellipsoid<S>& out,
                                 Matrix3<S>* root = nullptr) {
  if (!(std::isfinite(field_norm) && field_norm > S(0))) return Status::invalid_field_norm;
  if (!detail::all_finite(x)) return Status::non_finite_sample;
  const Matrix3<S> A = shape_from_parameters(x);
  const auto eig_A = spd_eigen(A);
  if (!eig_A) return Status::not_positive_definite;
  const Eigen::LLT<Matrix3<S>> llt(A);
  if (llt.info() != Eigen::Success) return Status::not_positive_definite;
  const Vector3<S> b = llt.solve(x.template segment<3>(2));
  const S d = b.dot(A * b) - x(8);
  if (!detail::all_finite(b) || !std::isfinite(d)) return Status::out_of_range;
  if (!(d > S(0))) return Status::not_positive_definite;
  // F² overflows past √max even when F²/d would not; a refusal, not an Inf in R.
  const S r11 = field_norm * field_norm / d;
  if (!(std::isfinite(r11) && r11 >= std::numeric_limits<S>::min())) return Status::out_of_range;
  const Matrix3<S> R = r11 * A;
  if (!detail::all_finite(R)) return Status::out_of_range;
  out.R = R;
  out.b = b;
  if (root) *root = std::sqrt(r11) * detail::root_from_eigen(*eig_A);
  return Status::ok;
}

/// Jacobians of eqs. (25-27) at x, for the delta method: Jb = ∂b/∂x (3x9) and
/// JR = ∂vec R/∂x (9x9, vec column-major). With b = A⁻¹g, d = gᵀb − x9, r11 = F²/d,
/// R = r11 A, and A, g, x9 affine in x:
///   db = A⁻¹(dg − dA b),   dd = 2 dgᵀb − bᵀ dA b − dx9,   dR = −(r11/d) dd A + r11 dA.
/// `e` must be what ellipsoid_from_parameters(x, F) gave with Status::ok: it is not decoded
/// again (that costs an eigen-decomposition).
template <class S>
void ellipsoid_jacobians(const Vector9<S>& x, S field_norm, const Ellipsoid<S>& e,
                         Eigen::Matrix<S, 3, 9>& Jb, Matrix9<S>& JR) {
  const Matrix3<S> A = shape_from_parameters(x);
  const Eigen::LLT<Matrix3<S>> llt(A);
  const Vector3<S>& b = e.b;
  const S d = b.dot(A * b) - x(8);
  const S r11 = field_norm * field_norm / d;
  const Matrix3<S> A0 = shape_from_parameters(Vector9<S>(Vector9<S>::Zero()));
  for (int i = 0; i < 9; ++i) {
    const Vector9<S> ei = Vector9<S>::Unit(i);
    const Matrix3<S> dA = shape_from_parameters(ei) - A0;
    const Vector3<S> dg = ei.template segment<3>(2);
    Jb.col(i) = llt.solve(Vector3<S>(dg - dA * b));
    const S dd = S(2) * dg.dot(b) - b.dot(dA * b) - ei(8);
    const Matrix3<S> dR = (-(r11 / d) * dd) * A + r11 * dA;
    JR.col(i) = Eigen::Map<const Vector9<S>>(dR.data());
  }
}

/// The Jacobians at x, decoding x first: Status as ellipsoid_from_parameters; Jb and JR are
/// written only on Status::ok.
template <class S>
Status ellipsoid_jacobians(const Vector9<S>& x, S field_norm, Eigen::Matrix<S, 3, 9>& Jb,
                           Matrix9<S>& JR) {
  Ellipsoid<S> e;
  const Status st = ellipsoid_from_parameters(x, field_norm, e);
  if (st != Status::ok) return st;
  ellipsoid_jacobians(x, field_norm, e, Jb, JR);
  return Status::ok;
}

/// Optional-returning form of ellipsoid_from_parameters.
template <class S>
std::optional<Ellipsoid<S>> ellipsoid_from_parameters(const Vector9<S>& x, S field_norm) {
  Ellipsoid<S> e;
  if (ellipsoid_from_parameters(x, field_norm, e) != Status::ok) return std::nullopt;
  return e;
}

namespace detail {

/// det M = d·2^(3k) without overflow or underflow of det M itself: M is scaled by the power
/// of two 2^-k, k = e − 1 for max|M_ij| = f·2^e (f in [0.5, 1)), so that max|M_ij/2^k| is in
/// [1, 2) and d = det(M/2^k) is of order 1 for any M that is not nearly singular. Scaling by a
/// power of two is exact, so d is the determinant the unscaled M would give without over- or
/// underflow. False when M is not finite or is zero (d and k are then not written).
template <class S>
bool scaled_determinant(const Matrix3<S>& M, S& d, int& k) {
  if (!all_finite(M)) return false;
  const S m = M.cwiseAbs().maxCoeff();
  if (!(m > S(0))) return false;
  int e = 0;
  (void)std::frexp(m, &e);  // m = f·2^e, f in [0.5, 1)
  k = e - 1;
  // One multiplication by 2^-k when that power is a number of S (it is even as a subnormal:
  // the product is then rounded exactly as ldexp rounds it); per entry only for a subnormal m.
  const S f = std::ldexp(S(1), -k);
  const Matrix3<S> Ms = std::isfinite(f)
                            ? Matrix3<S>(M * f)
                            : Matrix3<S>(M.unaryExpr([k](S v) { return std::ldexp(v, -k); }));
  d = Ms.determinant();
  return true;
}

/// ∛det M without overflow or underflow of det M itself (see scaled_determinant):
/// ∛det M = 2^k ∛d. False when M is not finite, zero, or det M ≤ 0. `out` may be Inf or
/// below the smallest normal when ∛det M itself is not a number of S.
template <class S>
bool cbrt_determinant(const Matrix3<S>& M, S& out) {
  S d = S(0);
  int k = 0;
  if (!scaled_determinant(M, d, k) || !(d > S(0))) return false;
  out = std::ldexp(std::cbrt(d), k);
  return true;
}

/// Whether det M = d·2^(3k) > 0 is a finite normal number of S, judged from d's exponent, so
/// that neither det M nor its cube root need be formed.
template <class S>
bool determinant_is_normal(const Matrix3<S>& M) {
  S d = S(0);
  int k = 0;
  if (!scaled_determinant(M, d, k) || !(d > S(0))) return false;
  int e = 0;
  (void)std::frexp(d, &e);  // d = f·2^e, f in [0.5, 1): det M = f·2^(e + 3k)
  const int E = e + 3 * k;
  return E > std::numeric_limits<S>::min_exponent - 1 && E <= std::numeric_limits<S>::max_exponent;
}

/// Whether a calibration (R, b, C̄⁻¹, F) of finite numbers holds only numbers of S
/// (docs/design.md §1): det C̄⁻¹ a finite normal number (so det C̄⁻¹ and det C̄ can be formed
/// and with_unit_determinant() is exact to rounding), F·C̄⁻¹ finite, and the 9 parameters x of
/// eq. (18) finite (so F², bᵀRb and the squared calibrated magnitude are numbers too).
/// Status::out_of_range otherwise, or not_positive_definite for a hand-made R with R11 ≤ 0.
/// R, b and C̄⁻¹ finite and F > 0 finite are the caller's to check first.
template <class S>
Status finite_calibration_representable(const Matrix3<S>& R, const Vector3<S>& b,
                                        const Matrix3<S>& Cinv, S field_norm) {
  if (!determinant_is_normal(Cinv)) return Status::out_of_range;
  if (!all_finite(Matrix3<S>(field_norm * Cinv))) return Status::out_of_range;
  if (!(R(0, 0) > S(0))) return Status::not_positive_definite;  // ellipsoid_parameters' premise
  if (!all_finite(ellipsoid_parameters(R, b, field_norm))) return Status::out_of_range;
  return Status::ok;
}

/// finite_calibration_representable for any (R, b, C̄⁻¹): out_of_range when one is not finite.
template <class S>
Status calibration_representable(const Matrix3<S>& R, const Vector3<S>& b, const Matrix3<S>& Cinv,
                                 S field_norm) {
  if (!all_finite(R) || !all_finite(b) || !all_finite(Cinv)) return Status::out_of_range;
  return finite_calibration_representable(R, b, Cinv, field_norm);
}

}  // namespace detail

/// A calibration of a magnetometer (or of an array's unified average):
///   m = C̄⁻¹ (m̃ − b)   (eq. 11),   ‖m‖ = F for every noise-free sample,
/// with R = C̄⁻ᵀ C̄⁻¹. Cinv is the symmetric root of R (the default gauge, eq. 29).
/// Units: b and apply() are in the units of the raw data; R has units of
/// F² / raw²; with F in the raw units R and Cinv are dimensionless.
/// Every calibration that from_ellipsoid, from_parameters, with_field_norm and
/// with_unit_determinant hand back is representable in S (its numbers finite, det C̄⁻¹
/// normal: see from_ellipsoid): they refuse instead of returning one with an Inf, a zero
/// determinant or a zero F. A hand-made one (the fields are public) is not checked.
template <class S>
struct Calibration {
  Matrix3<S> R;     ///< SPD ellipsoid matrix
  Vector3<S> b;     ///< hard-iron bias, raw units
  Matrix3<S> Cinv;  ///< C̄⁻¹, symmetric root of R
  S field_norm;     ///< F: the magnitude of every calibrated sample

  /// Calibrated field m = C̄⁻¹ (m̃ − b) (eq. 11). No allocation, no checks.
  Vector3<S> apply(const Vector3<S>& raw) const { return Cinv * (raw - b); }

  /// The calibration of (R, b, F) into `out`, written only on Status::ok:
  /// invalid_field_norm when F is not a positive finite number, non_finite_sample when
  /// R or b holds NaN/Inf, not_positive_definite when R is not symmetric positive
  /// definite (spd_eigen), out_of_range when R is SPD but the calibration is not
  /// representable in S: an entry of R beyond max/2 (its symmetrization would overflow),
  /// det C̄⁻¹ = √det R overflowing or below the smallest normal (R = 1e300·I in double),
  /// F·C̄⁻¹ or the parameters x overflowing.
  static Status from_ellipsoid(const Matrix3<S>& R, const Vector3<S>& b, S field_norm,
                               Calibration& out) {
    if (!(std::isfinite(field_norm) && field_norm > S(0))) return Status::invalid_field_norm;
    if (!detail::all_finite(b) || !detail::all_finite(R)) return Status::non_finite_sample;
    // No SPD R with such an entry has a representable det C̄⁻¹ (its smallest eigenvalue
    // is at least min_eigenvalue_ratio() of the largest), so nothing usable is lost.
    if (R.cwiseAbs().maxCoeff() > std::numeric_limits<S>::max() / S(2)) return Status::out_of_range;
    const auto root = symmetric_root(R);
    if (!root) return Status::not_positive_definite;
    return from_ellipsoid_and_root(R, b, *root, field_norm, out);
  }

  /// from_ellipsoid for a caller that has the symmetric root of R already (as
  /// ellipsoid_from_parameters gives it): `root` must be symmetric_root(R), up to rounding,
  /// for an R that from_ellipsoid's tests accept; only the representability checks run.
  static Status from_ellipsoid_and_root(const Matrix3<S>& R, const Vector3<S>& b,
                                        const Matrix3<S>& root, S field_norm, Calibration& out) {
    if (!(std::isfinite(field_norm) && field_norm > S(0))) return Status::invalid_field_norm;
    if (!detail::all_finite(b) || !detail::all_finite(R)) return Status::non_finite_sample;
    if (R.cwiseAbs().maxCoeff() > std::numeric_limits<S>::max() / S(2)) return Status::out_of_range;
    if (!detail::all_finite(root)) return Status::out_of_range;
    const Calibration c{detail::symmetrized(R), b, root, field_norm};
    const Status st = detail::finite_calibration_representable(c.R, c.b, c.Cinv, c.field_norm);
    if (st != Status::ok) return st;
    out = c;
    return Status::ok;
  }

  /// Optional-returning form of from_ellipsoid: empty when refused.
  static std::optional<Calibration> from_ellipsoid(const Matrix3<S>& R, const Vector3<S>& b,
                                                   S field_norm) {
    Calibration c{};
    if (from_ellipsoid(R, b, field_norm, c) != Status::ok) return std::nullopt;
    return c;
  }

  /// The calibration held in the 9-parameter vector x for field norm F.
  static std::optional<Calibration> from_parameters(const Vector9<S>& x, S field_norm) {
    const auto e = ellipsoid_from_parameters(x, field_norm);
    if (!e) return std::nullopt;
    return from_ellipsoid(e->R, e->b, field_norm);
  }

  /// The 9-parameter vector x of this calibration (eq. 18).
  Vector9<S> parameters() const { return ellipsoid_parameters(R, b, field_norm); }

  /// The same calibration with another field norm F': R' = R F'²/F², C̄⁻¹' = C̄⁻¹ F'/F,
  /// into `out` (which may be *this), written only on Status::ok.
  /// R and F² trade freely: the data alone cannot tell them apart (docs/design.md §1).
  /// Status::invalid_field_norm when F' (or this calibration's F) is not a positive finite
  /// number; Status::out_of_range when the rescaled calibration is not representable
  /// in S (see from_ellipsoid), e.g. F' = 1e30 F in float.
  Status with_field_norm(S new_field_norm, Calibration& out) const {
    if (!(std::isfinite(new_field_norm) && new_field_norm > S(0)))
      return Status::invalid_field_norm;
    if (!(std::isfinite(field_norm) && field_norm > S(0))) return Status::invalid_field_norm;
    const S k = new_field_norm / field_norm;
    // (R k) k: k² alone can overflow where R k² does not.
    const Calibration c{Matrix3<S>(R * k * k), b, Matrix3<S>(Cinv * k), new_field_norm};
    const Status st = detail::calibration_representable(c.R, c.b, c.Cinv, c.field_norm);
    if (st != Status::ok) return st;
    out = c;
    return Status::ok;
  }

  /// Optional-returning form of with_field_norm: empty when refused.
  std::optional<Calibration> with_field_norm(S new_field_norm) const {
    Calibration c{};
    if (with_field_norm(new_field_norm, c) != Status::ok) return std::nullopt;
    return c;
  }

  /// The same calibration scaled so that det(C̄⁻¹) = 1, into `out` (which may be *this),
  /// written only on Status::ok: it keeps the raw data's scale and is the choice when no
  /// field norm is known (docs/design.md §1). ∛det C̄⁻¹ is formed from C̄⁻¹ scaled to
  /// order 1, so it neither overflows nor underflows where det C̄⁻¹ would.
  /// Status::not_positive_definite when det C̄⁻¹ ≤ 0 or C̄⁻¹ is not finite (never for a
  /// calibration from from_ellipsoid), invalid_field_norm as with_field_norm,
  /// out_of_range when F' = F / ∛det C̄⁻¹ or the result is not representable in S.
  Status with_unit_determinant(Calibration& out) const {
    if (!(std::isfinite(field_norm) && field_norm > S(0))) return Status::invalid_field_norm;
    S c = S(0);
    if (!detail::cbrt_determinant(Cinv, c)) return Status::not_positive_definite;
    const S new_field_norm = field_norm / c;
    if (!(std::isfinite(new_field_norm) && new_field_norm > S(0))) return Status::out_of_range;
    return with_field_norm(new_field_norm, out);
  }

  /// Optional-returning form of with_unit_determinant: empty when refused.
  std::optional<Calibration> with_unit_determinant() const {
    Calibration c{};
    if (with_unit_determinant(c) != Status::ok) return std::nullopt;
    return c;
  }

  /// The same calibration in a frame B with v_B = Q v_A, this one's frame being A, into `out`
  /// (which may be *this), written only on Status::ok:
  ///   R' = Q R Qᵀ,  b' = Q b,  C̄⁻¹' = Q C̄⁻¹ Qᵀ,  F' = F,
  /// so that apply'(Q m̃) = Q apply(m̃) for any gauge of C̄⁻¹; a symmetric root stays the
  /// symmetric root of R' (exactly so for a signed permutation, which only moves entries). Q is a
  /// change of axes (an AxisMap's matrix(), or a rotation): Status::invalid_argument when it is
  /// not orthogonal to within 64ε per entry of QᵀQ − I or holds NaN/Inf; out_of_range when
  /// the result is not representable in S (see from_ellipsoid).
  Status in_frame(const Matrix3<S>& Q, Calibration& out) const {
    if (!detail::all_finite(Q)) return Status::invalid_argument;
    const S tolerance = S(64) * std::numeric_limits<S>::epsilon();
    if (!((Q.transpose() * Q - Matrix3<S>::Identity()).cwiseAbs().maxCoeff() <= tolerance))
      return Status::invalid_argument;
    const Calibration c{detail::symmetrized(Matrix3<S>(Q * R * Q.transpose())), Vector3<S>(Q * b),
                        Matrix3<S>(Q * Cinv * Q.transpose()), field_norm};
    const Status st = detail::calibration_representable(c.R, c.b, c.Cinv, c.field_norm);
    if (st != Status::ok) return st;
    out = c;
    return Status::ok;
  }

  /// Optional-returning form of in_frame: empty when refused.
  std::optional<Calibration> in_frame(const Matrix3<S>& Q) const {
    Calibration c{};
    if (in_frame(Q, c) != Status::ok) return std::nullopt;
    return c;
  }

  /// The calibration in another scalar type, unchecked: a narrowing cast of one that T
  /// cannot hold gives Inf or zeros; pass the cast R, b, F to from_ellipsoid to check it.
  template <class T>
  Calibration<T> cast() const {
    return Calibration<T>{R.template cast<T>(), b.template cast<T>(), Cinv.template cast<T>(),
                          static_cast<T>(field_norm)};
  }
};

}  // namespace magarray
