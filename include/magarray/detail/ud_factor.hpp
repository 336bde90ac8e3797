// U-D factorized covariance storage and Bierman's scalar measurement update (Bierman 1977).
#pragma once

#include <magarray/config.hpp>

#include <Eigen/Core>

namespace magarray {
namespace detail {

/// P = U diag(D) Uᵀ with U unit upper triangular and D ≥ 0. U is stored whole, with its
/// unit diagonal and zero lower part, so that every column operation of the update runs
/// over all N rows: fixed-size, branch-free, vectorized. Kept apart from the filter that
/// uses it: the filter supplies h, the noise variance and the discount, this stores P.
template <class S, int N>
struct UdFactor {
  using Matrix = Eigen::Matrix<S, N, N>;
  using Vector = Eigen::Matrix<S, N, 1>;

  Matrix U = Matrix::Identity();
  Vector D = Vector::Ones();

  /// P = σ² I.
  void set_isotropic(S variance) {
    U.setIdentity();
    D.setConstant(variance);
  }

  /// U D Uᵀ, by a lazy product: Eigen's GEMM kernel at this size references malloc
  /// (heap-free firmware could not link).
  Matrix covariance() const {
    Matrix UD;
    for (int j = 0; j < N; ++j) UD.col(j) = U.col(j) * D(j);
    return UD.lazyProduct(U.transpose());
  }

  /// f = Uᵀhᵀ and v = discount·D∘f, so that h (discount·P) hᵀ = fᵀv: the projections
  /// that both the innovation variance and the update need.
  MAGARRAY_ALWAYS_INLINE void project(const Eigen::Matrix<S, 1, N>& h, S discount, Vector& f,
                                      Vector& v) const {
    for (int j = 0; j < N; ++j) f(j) = U.col(j).dot(h.transpose());
    v = (discount * D).cwiseProduct(f);
  }

  /// Bierman's update of discount·P by a scalar measurement of variance r, written into
  /// `out` (this factor is left as it was). α_j = r + Σ_{i≤j} v_i f_i grows
  /// monotonically, so D_j α_{j−1}/α_j ≥ 0 and P stays positive semi-definite by
  /// construction, with no difference of nearly equal numbers as in the covariance form.
  /// On return k = P hᵀ (the gain's numerator), the result is 1/(h P hᵀ + r), and
  /// `probe` has had (every U column written, and h P hᵀ + r)·0 added: NaN when any of
  /// them is not finite.
  MAGARRAY_ALWAYS_INLINE S update(const Vector& f, const Vector& v, S r, S discount, UdFactor& out,
                                  Vector& k, Vector& probe) const {
    // α_j and α_{j−1} for all j first (a prefix sum), so that the N divisions are
    // independent of one another and of the column updates. Each 1/α_j is taken as soon as
    // α_j is known, in a register: a vector division of the stored α reads back pairs of
    // scalar stores, which the CPU cannot forward (measured: add() 7% slower in double).
    Vector alpha_prev, inv;
    S acc = r;
    for (int j = 0; j < N; ++j) {
      alpha_prev(j) = acc;
      acc += v(j) * f(j);
      inv(j) = S(1) / acc;
    }
    out.D = (discount * D).cwiseProduct(alpha_prev).cwiseProduct(inv);
    // k accumulates U D f; its rows ≥ j are still 0 when column j is updated, so the
    // diagonal and lower part of U stay exact.
    k = U.col(0) * v(0);
    for (int j = 1; j < N; ++j) {
      const S p = -f(j) * inv(j - 1);
      out.U.col(j) = U.col(j) + k * p;
      k += U.col(j) * v(j);
      probe += out.U.col(j) * S(0);
    }
    probe(0) += acc * S(0);  // α_N = h P hᵀ + r
    return inv(N - 1);
  }
};

}  // namespace detail
}  // namespace magarray
