// The 9-parameter ellipsoid model (eqs. 13-18, 25-27 as corrected in docs/design.md §3) and
// Calibration.
#pragma once

#include <magarray/config.hpp>
#include <magarray/factorization.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>

#include <cmath>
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
  Vector9<S> x;
  x << A(1, 1), A(2, 2), Ab(0), Ab(1), Ab(2), A(0, 1), A(0, 2), A(1, 2),
      b.dot(Ab) - field_norm * field_norm / R(0, 0);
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
/// Status::non_finite_sample when x holds NaN/Inf.
template <class S>
Status ellipsoid_from_parameters(const Vector9<S>& x, S field_norm, Ellipsoid<S>& out) {
  if (!(std::isfinite(field_norm) && field_norm > S(0))) return Status::invalid_field_norm;
  if (!detail::all_finite(x)) return Status::non_finite_sample;
  const Matrix3<S> A = shape_from_parameters(x);
  if (!spd_eigen(A)) return Status::not_positive_definite;
  const Eigen::LLT<Matrix3<S>> llt(A);
  if (llt.info() != Eigen::Success) return Status::not_positive_definite;
  const Vector3<S> b = llt.solve(x.template segment<3>(2));
  const S d = b.dot(A * b) - x(8);
  if (!(d > S(0)) || !std::isfinite(d)) return Status::not_positive_definite;
  out.R = (field_norm * field_norm / d) * A;
  out.b = b;
  return Status::ok;
}

/// Jacobians of eqs. (25-27) at x, for the delta method: Jb = ∂b/∂x (3x9) and
/// JR = ∂vec R/∂x (9x9, vec column-major). With b = A⁻¹g, d = gᵀb − x9, r11 = F²/d,
/// R = r11 A, and A, g, x9 affine in x:
///   db = A⁻¹(dg − dA b),   dd = 2 dgᵀb − bᵀ dA b − dx9,   dR = −(r11/d) dd A + r11 dA.
/// Status as ellipsoid_from_parameters; Jb and JR are written only on Status::ok.
template <class S>
Status ellipsoid_jacobians(const Vector9<S>& x, S field_norm, Eigen::Matrix<S, 3, 9>& Jb,
                           Matrix9<S>& JR) {
  Ellipsoid<S> e;
  const Status st = ellipsoid_from_parameters(x, field_norm, e);
  if (st != Status::ok) return st;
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
  return Status::ok;
}

/// Optional-returning form of ellipsoid_from_parameters.
template <class S>
std::optional<Ellipsoid<S>> ellipsoid_from_parameters(const Vector9<S>& x, S field_norm) {
  Ellipsoid<S> e;
  if (ellipsoid_from_parameters(x, field_norm, e) != Status::ok) return std::nullopt;
  return e;
}

/// A calibration of a magnetometer (or of an array's unified average):
///   m = C̄⁻¹ (m̃ − b)   (eq. 11),   ‖m‖ = F for every noise-free sample,
/// with R = C̄⁻ᵀ C̄⁻¹. Cinv is the symmetric root of R (the default gauge, eq. 29).
/// Units: b and apply() are in the units of the raw data; R has units of
/// F² / raw²; with F in the raw units R and Cinv are dimensionless.
template <class S>
struct Calibration {
  Matrix3<S> R;     ///< SPD ellipsoid matrix
  Vector3<S> b;     ///< hard-iron bias, raw units
  Matrix3<S> Cinv;  ///< C̄⁻¹, symmetric root of R
  S field_norm;     ///< F: the magnitude of every calibrated sample

  /// Calibrated field m = C̄⁻¹ (m̃ − b) (eq. 11). No allocation, no checks.
  Vector3<S> apply(const Vector3<S>& raw) const { return Cinv * (raw - b); }

  /// The calibration of (R, b, F): empty unless R is SPD and F > 0 is finite.
  static std::optional<Calibration> from_ellipsoid(const Matrix3<S>& R, const Vector3<S>& b,
                                                   S field_norm) {
    if (!(std::isfinite(field_norm) && field_norm > S(0))) return std::nullopt;
    if (!detail::all_finite(b)) return std::nullopt;
    const auto root = symmetric_root(R);
    if (!root) return std::nullopt;
    return Calibration{detail::symmetrized(R), b, *root, field_norm};
  }

  /// The calibration held in the 9-parameter vector x for field norm F.
  static std::optional<Calibration> from_parameters(const Vector9<S>& x, S field_norm) {
    const auto e = ellipsoid_from_parameters(x, field_norm);
    if (!e) return std::nullopt;
    return from_ellipsoid(e->R, e->b, field_norm);
  }

  /// The 9-parameter vector x of this calibration (eq. 18).
  Vector9<S> parameters() const { return ellipsoid_parameters(R, b, field_norm); }

  /// The same calibration with another field norm F': R' = R F'²/F², C̄⁻¹' = C̄⁻¹ F'/F.
  /// R and F² trade freely: the data alone cannot tell them apart (docs/design.md §1).
  Calibration with_field_norm(S new_field_norm) const {
    MAGARRAY_ASSERT(new_field_norm > S(0));
    const S k = new_field_norm / field_norm;
    return Calibration{R * (k * k), b, Cinv * k, new_field_norm};
  }

  /// The same calibration scaled so that det(C̄⁻¹) = 1: it keeps the raw data's
  /// scale and is the choice when no field norm is known (docs/design.md §1).
  Calibration with_unit_determinant() const {
    const S d = Cinv.determinant();
    MAGARRAY_ASSERT(d > S(0));
    return with_field_norm(field_norm / std::cbrt(d));
  }

  template <class T>
  Calibration<T> cast() const {
    return Calibration<T>{R.template cast<T>(), b.template cast<T>(), Cinv.template cast<T>(),
                          static_cast<T>(field_norm)};
  }
};

}  // namespace magarray
