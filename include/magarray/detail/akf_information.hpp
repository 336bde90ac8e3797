// The AKF's information form in its solve's scalar W: the map between frames, the prior
// carried into the sums' frame, the normal equations and the closed forms of J, Λ and P̃.
#pragma once

#include <magarray/detail/ldlt.hpp>
#include <magarray/detail/monomials.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Core>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

namespace magarray {
namespace detail {

// Free functions of W alone, not members of AdaptiveKalmanFilter<S>: the filter solves in
// double whatever S is, and a translation unit that uses both AdaptiveKalmanFilter<float>
// and <double> then compiles each of these once (the solves were most of the form's compile
// time).

/// The exact map between the ellipsoid parameters of raw data and of m' = (m̃ − c)/s:
/// x = T x' + t. A is unchanged, A b = A c + s A b', x9 = cᵀAc + 2s cᵀ(A b') + s² x9'.
template <class T>
Vector9<T> frame_to_raw(const Vector9<T>& xn, const Vector3<T>& c, T s) {
  const Matrix3<T> A = shape_from_parameters(xn);
  const Vector3<T> g = xn.template segment<3>(2);
  Vector9<T> x = xn;
  x.template segment<3>(2) = A * c + s * g;
  x(8) = c.dot(A * c) + T(2) * s * c.dot(g) + s * s * xn(8);
  return x;
}
/// Its inverse x' = T⁻¹(x − t).
template <class T>
Vector9<T> frame_to_normalized(const Vector9<T>& x, const Vector3<T>& c, T s) {
  const Matrix3<T> A = shape_from_parameters(x);
  const Vector3<T> g = (x.template segment<3>(2) - A * c) / s;
  Vector9<T> xn = x;
  xn.template segment<3>(2) = g;
  xn(8) = (x(8) - c.dot(A * c) - T(2) * s * c.dot(g)) / (s * s);
  return xn;
}
/// T = ∂x/∂x' (constant: the map is affine in x').
template <class T>
Matrix9<T> frame_jacobian(const Vector3<T>& c, T s) {
  Matrix9<T> J = Matrix9<T>::Identity();
  J(2, 2) = J(3, 3) = J(4, 4) = s;
  J(2, 5) = c(1), J(2, 6) = c(2);
  J(3, 5) = c(0), J(3, 0) = c(1), J(3, 7) = c(2);
  J(4, 6) = c(0), J(4, 7) = c(1), J(4, 1) = c(2);
  J(8, 0) = c(1) * c(1), J(8, 1) = c(2) * c(2);
  J(8, 5) = T(2) * c(0) * c(1), J(8, 6) = T(2) * c(0) * c(2), J(8, 7) = T(2) * c(1) * c(2);
  J(8, 2) = T(2) * s * c(0), J(8, 3) = T(2) * s * c(1), J(8, 4) = T(2) * s * c(2);
  J(8, 8) = s * s;
  return J;
}

/// The prior x̂₀, P̃₀ of frame A (the filter's) carried into frame B (the sums'):
/// u_B = (u_A − delta)/k, Π = p̃₀⁻¹ Tᵀ T / k⁴ (docs/design.md §4.1.1).
template <class W>
struct InfoPrior {
  Vector3<W> delta = Vector3<W>::Zero();  ///< (c_B − c_A)/s_A
  W k = W(1);                             ///< s_B/s_A
  W k4 = W(1);
  Matrix9<W> Pi = Matrix9<W>::Zero();
  Vector9<W> x0 = Vector9<W>::Zero();    ///< x̂₀ in frame B
  Vector9<W> Pix0 = Vector9<W>::Zero();  ///< Π x̂₀
  W x0Pix0 = W(0);                       ///< x̂₀ᵀ Π x̂₀
};
/// The prior of frame B, from x̂₀ in frame A and the prior weight p̃₀⁻¹ (in the sums' scale).
template <class W>
void make_info_prior(const Vector3<W>& delta, W k, W prior_info, const Vector9<W>& x0A,
                     InfoPrior<W>& p) {
  p.delta = delta;
  p.k = k;
  p.k4 = (k * k) * (k * k);
  const Matrix9<W> T = frame_jacobian(delta, k);
  p.Pi = T.transpose().lazyProduct(T) * (prior_info / p.k4);
  p.x0 = frame_to_normalized(x0A, delta, k);
  p.Pix0 = p.Pi.lazyProduct(p.x0);
  p.x0Pix0 = p.x0.dot(p.Pix0);
}

/// The normal equations (H_B + Π) x_B = rhs of the sums and the prior, equilibrated (D) and
/// factored (info), their solution x_B, and Q and rhs for J.
template <class W>
struct InfoNormal {
  Vector9<W> D = Vector9<W>::Ones();
  Ldlt<W, 9> info;  ///< D (H_B + Π) D
  Vector9<W> xB = Vector9<W>::Zero();
  Eigen::Matrix<W, 10, 10> Q;
  Vector9<W> rhs;
};
template <class W>
Status solve_info_normal(const std::array<W, kMonomials>& sums, const InfoPrior<W>& prior,
                         InfoNormal<W>& n) {
  z_moment_matrix<W>(sums, n.Q);
  const Matrix9<W> A = n.Q.template bottomRightCorner<9, 9>() + prior.Pi;
  n.rhs = -n.Q.template block<9, 1>(1, 0) + prior.Pix0;
  const Vector9<W> diag = A.diagonal();
  if (!(diag.allFinite() && diag.minCoeff() > W(0))) return Status::singular;
  n.D = diag.cwiseSqrt().cwiseInverse();
  const Matrix9<W> Ae = n.D.asDiagonal() * A * n.D.asDiagonal();
  if (!n.info.compute(Ae, W(16) * std::numeric_limits<W>::epsilon())) return Status::singular;
  n.xB = n.D.cwiseProduct(n.info.solve(n.D.cwiseProduct(n.rhs)));
  return n.xB.allFinite() ? Status::ok : Status::out_of_range;
}

/// The exponential weights in the units of the problem (docs/design.md §4.1.1): the sums
/// and the prior divided by w = w_k. decay = λ_f^(k−1) (the prior's and k₀'s weight),
/// n = Σ λ_f^(k−j) = (1 − λ_f^k)/(1 − λ_f), the weighted count. Without forgetting 1, 1, k.
template <class W>
struct InfoWeights {
  W w = W(1);
  W decay = W(1);
  W n = W(0);
};

/// x̂ in frame A and J(x̂) by its quadratic form (frame A units, divided by w), from the
/// solved normal equations; out_of_range when either is not finite.
template <class W>
Status info_estimate(const InfoNormal<W>& n, const InfoPrior<W>& prior, W w, Vector9<W>& xA, W& J) {
  xA = frame_to_raw(n.xB, prior.delta, prior.k);
  Eigen::Matrix<W, 10, 1> xi;
  xi(0) = W(1);
  xi.template tail<9>() = n.xB;
  const Vector9<W> dx = n.xB - prior.x0;
  J = std::max(W(0), prior.k4 * (xi.dot(n.Q.lazyProduct(xi)) + dx.dot(prior.Pi.lazyProduct(dx)))) /
      w;
  return xA.allFinite() && std::isfinite(J) ? Status::ok : Status::out_of_range;
}

/// What Λ starts from, in the units of the problem: k₀ (undiscounted), Λ₀, the floor, and
/// the prior weight p̃₀⁻¹ in the sums' scale. A struct, so that four scalars cannot swap.
template <class W>
struct InfoLambdaPrior {
  W k0 = W(0);
  W lambda0 = W(0);
  W floor = W(0);
  W prior_info = W(0);
};

/// Λ' of the fit (LambdaRecursion::noise_variance in closed form) and, when asked, P̃' in
/// frame A.
template <class W>
W info_lambda(const InfoNormal<W>& n, const InfoPrior<W>& prior, const InfoWeights<W>& m, W J,
              const InfoLambdaPrior<W>& l, Matrix9<W>* Pt_out) {
  Matrix9<W> Ainv;  // (H_B + Π)⁻¹ = D (D A D)⁻¹ D
  for (int j = 0; j < 9; ++j) {
    Vector9<W> e = Vector9<W>::Zero();
    e(j) = n.D(j);
    Ainv.col(j) = n.D.cwiseProduct(n.info.solve(e));
  }
  const Matrix9<W> T = frame_jacobian(prior.delta, prior.k);
  const Matrix9<W> Pt = T.lazyProduct(Ainv).lazyProduct(T.transpose()) * (m.w / prior.k4);
  if (Pt_out) *Pt_out = Pt;
  // Under forgetting, ν of the U-D recursion also keeps a memory of the past leverages
  // (docs/design.md §4.1.1); this closed form leaves it out.
  const W nu = m.n - W(9) * m.decay + (l.prior_info / m.w) * Pt.trace();
  const W k0d = l.k0 * m.decay;
  const W lambda = (k0d * l.lambda0 + J) / (k0d + std::max(W(0), nu));
  return std::max(lambda, l.floor);
}

}  // namespace detail
}  // namespace magarray
