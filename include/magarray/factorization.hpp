// R -> C̄⁻¹: the symmetric square root of the ellipsoid matrix (paper eqs. 28-29); gauge C = G Q.
#pragma once

#include <magarray/types.hpp>

#include <Eigen/Eigenvalues>
#include <Eigen/SVD>

#include <cmath>
#include <limits>
#include <optional>

namespace magarray {

/// Smallest eigenvalue ratio λ_min/λ_max accepted as positive definite.
/// Below this the root would amplify rounding error past the scalar's precision.
template <class S>
constexpr S min_eigenvalue_ratio() {
  return S(64) * std::numeric_limits<S>::epsilon();
}

/// Eigen-decomposition R = U Q Uᵀ of a symmetric 3x3 matrix, refusing one that
/// is not finite, not symmetric (to a relative 1e3·ε) or not positive definite.
/// For SPD R this equals the SVD of eq. (28): U is orthogonal, Q > 0.
template <class S>
std::optional<Eigen::SelfAdjointEigenSolver<Matrix3<S>>> spd_eigen(const Matrix3<S>& R) {
  if (!detail::all_finite(R)) return std::nullopt;
  const S scale = R.cwiseAbs().maxCoeff();
  if (!(scale > S(0))) return std::nullopt;
  if ((R - R.transpose()).cwiseAbs().maxCoeff() >
      S(1000) * std::numeric_limits<S>::epsilon() * scale)
    return std::nullopt;
  // The iterative solver (not computeDirect) keeps full accuracy in float.
  Eigen::SelfAdjointEigenSolver<Matrix3<S>> es(detail::symmetrized(R));
  if (es.info() != Eigen::Success) return std::nullopt;
  const Vector3<S> q = es.eigenvalues();  // ascending
  if (!(q(0) > min_eigenvalue_ratio<S>() * q(2))) return std::nullopt;
  return es;
}

namespace detail {

/// U √Q Uᵀ from the decomposition R = U Q Uᵀ that spd_eigen(R) accepted (eq. 29).
template <class S>
Matrix3<S> root_from_eigen(const Eigen::SelfAdjointEigenSolver<Matrix3<S>>& es) {
  const Matrix3<S>& U = es.eigenvectors();
  return symmetrized(Matrix3<S>(U * es.eigenvalues().cwiseSqrt().asDiagonal() * U.transpose()));
}

}  // namespace detail

/// The symmetric root C̄⁻¹ = U √Q Uᵀ of R (eq. 29), so that C̄⁻ᵀ C̄⁻¹ = R and
/// C̄⁻¹ = C̄⁻ᵀ. Empty when R is not symmetric positive definite. This is the
/// default gauge: any Q_o C̄⁻¹ with Q_o orthogonal fits the data equally well.
template <class S>
std::optional<Matrix3<S>> symmetric_root(const Matrix3<S>& R) {
  const auto es = spd_eigen(R);
  if (!es) return std::nullopt;
  return detail::root_from_eigen(*es);
}

/// Inverse of the symmetric root, C̄ = U Q^{-1/2} Uᵀ, so that (C̄ C̄ᵀ)⁻¹ = R.
template <class S>
std::optional<Matrix3<S>> symmetric_root_inverse(const Matrix3<S>& R) {
  const auto es = spd_eigen(R);
  if (!es) return std::nullopt;
  const Matrix3<S>& U = es->eigenvectors();
  const Matrix3<S> c =
      U * es->eigenvalues().cwiseSqrt().cwiseInverse().asDiagonal() * U.transpose();
  return detail::symmetrized(c);
}

/// Closest rotation to M (the orthogonal polar factor), via SVD: M = U Σ Vᵀ,
/// polar(M) = U diag(1, 1, det(U Vᵀ)) Vᵀ. Used to fix or compare gauges.
template <class S>
Matrix3<S> polar_rotation(const Matrix3<S>& M) {
  Eigen::JacobiSVD<Matrix3<S>> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Matrix3<S> D = Matrix3<S>::Identity();
  D(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < S(0) ? S(-1) : S(1);
  return svd.matrixU() * D * svd.matrixV().transpose();
}

namespace detail {

/// Symmetric gauge of a full C: G = (C Cᵀ)^½ (C = G Q, Q orthogonal). Empty if C is singular.
template <class S>
std::optional<Matrix3<S>> symmetric_gauge(const Matrix3<S>& C) {
  if (!all_finite(C)) return std::nullopt;
  return symmetric_root(Matrix3<S>(C * C.transpose()));
}

/// A full C split as C = G Q: its symmetric gauge G = (C Cᵀ)^½ and the orthogonal
/// Q = G⁻¹ C. Moving to the gauge, C → C Qᵀ = G and u → Q u, fixes the rotation that
/// the data cannot see (docs/design.md §4.4), as crlb, joint_crlb and the ML solvers do.
template <class S>
struct GaugeFix {
  Matrix3<S> G;      ///< (C Cᵀ)^½, symmetric positive definite
  Matrix3<S> G_inv;  ///< G⁻¹
  Matrix3<S> Q;      ///< G⁻¹ C, orthogonal
};

/// The gauge fix C = G Q of a full C. Empty if C is singular or not finite.
template <class S>
std::optional<GaugeFix<S>> symmetric_gauge_fix(const Matrix3<S>& C) {
  const auto G = symmetric_gauge(C);
  if (!G) return std::nullopt;
  GaugeFix<S> f;
  f.G = *G;
  f.G_inv = G->inverse();  // 3x3 SPD with a checked eigenvalue ratio
  f.Q = f.G_inv * C;
  return f;
}

}  // namespace detail

}  // namespace magarray
