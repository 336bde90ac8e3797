// Heap-free eigen-decomposition of small fixed-size symmetric matrices (cyclic Jacobi).
#pragma once

#include <magarray/types.hpp>

#include <Eigen/Core>

#include <cmath>
#include <limits>

namespace magarray::detail {

/// A = V diag(values) Vᵀ, values ascending, V orthogonal.
template <class S, int n>
struct SymmetricEigen {
  Eigen::Matrix<S, n, 1> values;
  Eigen::Matrix<S, n, n> vectors;
  bool converged = false;
};

/// Cyclic Jacobi rotations on a fixed-size symmetric matrix. Why not Eigen's
/// SelfAdjointEigenSolver: for sizes above 3 its tridiagonalization goes through
/// Eigen's generic blocked kernels, which reference malloc (for large dynamic
/// blocks never met here), so firmware using it cannot link heap-free. Jacobi
/// needs no workspace, is the most accurate symmetric method (small relative
/// error in every eigenvalue), and for n ≤ 10 converges in a handful of sweeps.
template <class S, int n>
SymmetricEigen<S, n> symmetric_eigen(const Eigen::Matrix<S, n, n>& A, int max_sweeps = 30) {
  static_assert(n >= 1, "fixed size only");
  Eigen::Matrix<S, n, n> a = symmetrized(A);
  SymmetricEigen<S, n> out;
  out.vectors.setIdentity();
  const S total = a.squaredNorm();
  const S eps = std::numeric_limits<S>::epsilon();
  for (int sweep = 0; sweep < max_sweeps; ++sweep) {
    S off = S(0);
    for (int p = 0; p < n; ++p)
      for (int q = p + 1; q < n; ++q) off += a(p, q) * a(p, q);
    if (!(off > eps * eps * total * S(1e-2))) {
      out.converged = true;
      break;
    }
    for (int p = 0; p < n; ++p) {
      for (int q = p + 1; q < n; ++q) {
        const S apq = a(p, q);
        if (apq == S(0)) continue;
        const S theta = (a(q, q) - a(p, p)) / (S(2) * apq);
        // t = tan of the rotation angle, the smaller root of t² + 2θt − 1 = 0.
        const S t = std::abs(theta) > S(1) / eps
                        ? S(1) / (S(2) * theta)
                        : (theta >= S(0) ? S(1) : S(-1)) /
                              (std::abs(theta) + std::sqrt(theta * theta + S(1)));
        const S c = S(1) / std::sqrt(t * t + S(1));
        const S s = t * c;
        for (int k = 0; k < n; ++k) {
          const S akp = a(k, p), akq = a(k, q);
          a(k, p) = c * akp - s * akq;
          a(k, q) = s * akp + c * akq;
        }
        for (int k = 0; k < n; ++k) {
          const S apk = a(p, k), aqk = a(q, k);
          a(p, k) = c * apk - s * aqk;
          a(q, k) = s * apk + c * aqk;
        }
        for (int k = 0; k < n; ++k) {
          const S vkp = out.vectors(k, p), vkq = out.vectors(k, q);
          out.vectors(k, p) = c * vkp - s * vkq;
          out.vectors(k, q) = s * vkp + c * vkq;
        }
      }
    }
  }
  out.values = a.diagonal();
  // Selection sort, ascending (n ≤ 10: cheaper than anything clever).
  for (int i = 0; i < n - 1; ++i) {
    int m = i;
    for (int j = i + 1; j < n; ++j)
      if (out.values(j) < out.values(m)) m = j;
    if (m != i) {
      std::swap(out.values(i), out.values(m));
      out.vectors.col(i).swap(out.vectors.col(m));
    }
  }
  return out;
}

}  // namespace magarray::detail
