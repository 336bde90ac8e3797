// A fixed-size LDLᵀ factorization of a symmetric positive definite matrix, heap-free.
#pragma once

#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <limits>

namespace magarray {

namespace detail {

/// A = L diag(d) Lᵀ, L unit lower triangular, for a fixed N. Hand-written rather than
/// Eigen's LDLT: at these sizes Eigen dispatches to its blocked kernels, which reference
/// malloc, and the firmware links heap-free. No pivoting: it is for positive definite
/// matrices (the AKF's equilibrated information matrix), and compute() refuses any other.
template <class T, int N>
struct Ldlt {
  Eigen::Matrix<T, N, N> L = Eigen::Matrix<T, N, N>::Identity();  ///< strictly lower part used
  Eigen::Matrix<T, N, 1> d = Eigen::Matrix<T, N, 1>::Ones();

  /// Factors A (its lower triangle is read). false, leaving a partial factor, when a pivot is
  /// not above rel_tol times the largest diagonal entry of A (not numerically positive
  /// definite) or not finite.
  bool compute(const Eigen::Matrix<T, N, N>& A, T rel_tol) {
    T amax = T(0);
    for (int j = 0; j < N; ++j) amax = std::max(amax, std::abs(A(j, j)));
    const T inf = std::numeric_limits<T>::infinity();
    if (!(amax > T(0) && amax < inf)) return false;
    const T tol = rel_tol * amax;
    T v[N];  // v_k = L(j, k) d(k), k < j
    for (int j = 0; j < N; ++j) {
      T dj = A(j, j);
      for (int k = 0; k < j; ++k) {
        v[k] = L(j, k) * d(k);
        dj -= L(j, k) * v[k];
      }
      if (!(dj > tol && dj < inf)) return false;  // NaN fails too
      d(j) = dj;
      L(j, j) = T(1);
      const T inv = T(1) / dj;
      for (int i = j + 1; i < N; ++i) {
        T a = A(i, j);
        for (int k = 0; k < j; ++k) a -= L(i, k) * v[k];
        L(i, j) = a * inv;
      }
    }
    return true;
  }

  /// w = L⁻¹ b (forward substitution).
  Eigen::Matrix<T, N, 1> forward(const Eigen::Matrix<T, N, 1>& b) const {
    Eigen::Matrix<T, N, 1> w = b;
    for (int i = 1; i < N; ++i)
      for (int k = 0; k < i; ++k) w(i) -= L(i, k) * w(k);
    return w;
  }

  /// A⁻¹ b.
  Eigen::Matrix<T, N, 1> solve(const Eigen::Matrix<T, N, 1>& b) const {
    Eigen::Matrix<T, N, 1> w = forward(b).cwiseQuotient(d);
    for (int i = N - 2; i >= 0; --i)
      for (int k = i + 1; k < N; ++k) w(i) -= L(k, i) * w(k);
    return w;
  }

  /// vᵀ A⁻¹ v = Σ (L⁻¹v)ᵢ² / dᵢ, ≥ 0 by construction.
  T inverse_quadratic(const Eigen::Matrix<T, N, 1>& v) const {
    const Eigen::Matrix<T, N, 1> w = forward(v);
    return w.cwiseAbs2().cwiseQuotient(d).sum();
  }
};

}  // namespace detail

}  // namespace magarray
