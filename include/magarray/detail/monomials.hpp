// Monomial tables of the consistent estimator: the 35 monomials of degree ≤ 4, Hermite
// coefficients and the components of z = [x², h] (docs/design.md §4.2).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

namespace magarray {

namespace detail {

/// The 35 monomials u_x^a u_y^b u_z^c of degree a+b+c ≤ 4, in graded lexicographic
/// order (1; x, y, z; xx, xy, xz, yy, yz, zz; xxx, ...; ...; zzzz).
inline constexpr int kMonomials = 35;

/// Position of u_x^a u_y^b u_z^c in that order.
constexpr int monomial_index(int a, int b, int c) {
  const int d = a + b + c;
  return d * (d + 1) * (d + 2) / 6 + (d - a) * (d - a + 1) / 2 + (d - a - b);
}

struct MonomialExponents {
  std::array<std::array<int, 3>, kMonomials> e{};
};

constexpr MonomialExponents make_monomial_exponents() {
  MonomialExponents t{};
  for (int d = 0; d <= 4; ++d)
    for (int a = d; a >= 0; --a)
      for (int b = d - a; b >= 0; --b) {
        const int c = d - a - b;
        const int i = monomial_index(a, b, c);
        t.e[static_cast<std::size_t>(i)][0] = a;
        t.e[static_cast<std::size_t>(i)][1] = b;
        t.e[static_cast<std::size_t>(i)][2] = c;
      }
  return t;
}
inline constexpr MonomialExponents kMonomialExponents = make_monomial_exponents();

constexpr int binomial(int n, int k) {
  int r = 1;
  for (int i = 1; i <= k; ++i) r = r * (n - k + i) / i;
  return r;
}

/// Coefficient of u^k in the probabilists' Hermite polynomial He_n for noise
/// variance t, with the power of t factored out: He_n(u) = Σ_k coef(n,k) t^((n−k)/2) u^k.
/// E[He_n(μ + e)] = μ^n for e ~ N(0, t): x² → x² − t, x³ → x³ − 3tx, x⁴ → x⁴ − 6tx² + 3t².
constexpr int hermite_coefficient(int n, int k) {
  if (k > n || (n - k) % 2 != 0) return 0;
  constexpr int table[5][5] = {
      {1, 0, 0, 0, 0}, {0, 1, 0, 0, 0}, {-1, 0, 1, 0, 0}, {0, -3, 0, 1, 0}, {3, 0, -6, 0, 1}};
  return table[n][k];
}

/// The terms of a change of frame u' = (u − d)/k of the sums (consistent.hpp, transform()):
/// Σ u'^α = k^−|α| Σ_{β≤α} Π_i C(α_i, β_i) (−d_i)^(α_i−β_i) Σ u^β, one entry per (α, β), in
/// the order of α and then of β (x, y, z exponents ascending): 210 terms.
struct FrameTerm {
  std::uint8_t target = 0;            ///< monomial_index(α)
  std::uint8_t source = 0;            ///< monomial_index(β)
  std::uint8_t power[3] = {0, 0, 0};  ///< α_i − β_i
  int coefficient = 0;                ///< Π_i C(α_i, β_i)
};
inline constexpr int kFrameTerms = 210;
struct FrameTerms {
  std::array<FrameTerm, kFrameTerms> t{};
};
constexpr FrameTerms make_frame_terms() {
  FrameTerms f{};
  int n = 0;
  for (int m = 0; m < kMonomials; ++m) {
    const auto& e = kMonomialExponents.e[static_cast<std::size_t>(m)];
    for (int i = 0; i <= e[0]; ++i)
      for (int j = 0; j <= e[1]; ++j)
        for (int l = 0; l <= e[2]; ++l) {
          FrameTerm& t = f.t[static_cast<std::size_t>(n++)];
          t.target = static_cast<std::uint8_t>(m);
          t.source = static_cast<std::uint8_t>(monomial_index(i, j, l));
          t.power[0] = static_cast<std::uint8_t>(e[0] - i);
          t.power[1] = static_cast<std::uint8_t>(e[1] - j);
          t.power[2] = static_cast<std::uint8_t>(e[2] - l);
          t.coefficient = binomial(e[0], i) * binomial(e[1], j) * binomial(e[2], l);
        }
  }
  return f;
}
inline constexpr FrameTerms kFrameTermTable = make_frame_terms();

/// Isserlis' pairings of each monomial (docs/design.md §4.5, a full noise covariance): for
/// u = μ + e, e ~ N(0, tΡ), the unbiased counterpart of μ^α is Σ over the sets of disjoint
/// pairs of α's factors of (−t)^k Π_pairs Ρ(a, b) u^(α less the paired factors), k the
/// number of pairs. With Ρ diagonal this is the product of the axes' Hermite polynomials.
/// One entry per pairing with k ≥ 1, in monomial order (the k = 0 term is u^α itself):
/// 6 of degree 2, 30 of degree 3, 135 of degree 4.
struct PairingTerm {
  std::uint8_t target = 0;                     ///< monomial_index(α)
  std::uint8_t source = 0;                     ///< monomial_index of the unpaired factors
  std::uint8_t pairs = 0;                      ///< k: 1 or 2
  std::uint8_t axis[2][2] = {{0, 0}, {0, 0}};  ///< the pairs' axes (a, b)
};
inline constexpr int kPairingTerms = 171;
struct PairingTerms {
  std::array<PairingTerm, kPairingTerms> t{};
};
constexpr PairingTerms make_pairing_terms() {
  PairingTerms f{};
  int n = 0;
  for (int m = 0; m < kMonomials; ++m) {
    const auto& e = kMonomialExponents.e[static_cast<std::size_t>(m)];
    int axis[4] = {0, 0, 0, 0};  // α's factors, one axis each
    int d = 0;
    for (int a = 0; a < 3; ++a)
      for (int k = 0; k < e[static_cast<std::size_t>(a)]; ++k) axis[d++] = a;
    for (int p = 0; p < d; ++p)
      for (int q = p + 1; q < d; ++q) {
        int rest[3] = {e[0], e[1], e[2]};
        --rest[axis[p]];
        --rest[axis[q]];
        PairingTerm& t = f.t[static_cast<std::size_t>(n++)];
        t.target = static_cast<std::uint8_t>(m);
        t.source = static_cast<std::uint8_t>(monomial_index(rest[0], rest[1], rest[2]));
        t.pairs = 1;
        t.axis[0][0] = static_cast<std::uint8_t>(axis[p]);
        t.axis[0][1] = static_cast<std::uint8_t>(axis[q]);
      }
    if (d == 4) {
      constexpr int matching[3][4] = {{0, 1, 2, 3}, {0, 2, 1, 3}, {0, 3, 1, 2}};
      for (const auto& mt : matching) {
        PairingTerm& t = f.t[static_cast<std::size_t>(n++)];
        t.target = static_cast<std::uint8_t>(m);
        t.source = 0;
        t.pairs = 2;
        t.axis[0][0] = static_cast<std::uint8_t>(axis[mt[0]]);
        t.axis[0][1] = static_cast<std::uint8_t>(axis[mt[1]]);
        t.axis[1][0] = static_cast<std::uint8_t>(axis[mt[2]]);
        t.axis[1][1] = static_cast<std::uint8_t>(axis[mt[3]]);
      }
    }
  }
  return f;
}
inline constexpr PairingTerms kPairingTermTable = make_pairing_terms();

/// The 10 components of z = [x², h] with h the regressor of eq. (16):
/// z = [x², y², z², −2x, −2y, −2z, 2xy, 2xz, 2yz, 1]; z·[1; x] = x² + h x = h x − y.
inline constexpr int kZExponent[10][3] = {{2, 0, 0}, {0, 2, 0}, {0, 0, 2}, {1, 0, 0}, {0, 1, 0},
                                          {0, 0, 1}, {1, 1, 0}, {1, 0, 1}, {0, 1, 1}, {0, 0, 0}};
inline constexpr int kZCoefficient[10] = {1, 1, 1, -2, -2, -2, 2, 2, 2, 1};

/// Q(i, j) = c_i c_j m[α_i + α_j] as a table: the monomial index and the coefficient of
/// each entry of the moment matrix below.
struct ZMomentTable {
  std::array<std::array<int, 10>, 10> index{};
  std::array<std::array<int, 10>, 10> coefficient{};
};
constexpr ZMomentTable make_z_moment_table() {
  ZMomentTable t{};
  for (int i = 0; i < 10; ++i)
    for (int j = 0; j < 10; ++j) {
      const int a = kZExponent[i][0] + kZExponent[j][0];
      const int b = kZExponent[i][1] + kZExponent[j][1];
      const int c = kZExponent[i][2] + kZExponent[j][2];
      t.index[static_cast<std::size_t>(i)][static_cast<std::size_t>(j)] = monomial_index(a, b, c);
      t.coefficient[static_cast<std::size_t>(i)][static_cast<std::size_t>(j)] =
          kZCoefficient[i] * kZCoefficient[j];
    }
  return t;
}
inline constexpr ZMomentTable kZMomentTable = make_z_moment_table();

/// The moment matrix Σ z zᵀ (or its mean, or a Hermite-corrected one) from the 35 monomial
/// sums `m` (a std::array, indexed by monomial_index): Q(i, j) = c_i c_j m[α_i + α_j]. Its
/// bottom-right 9x9 block is Σ hᵀh of eq. (16) and −Q(1:9, 0) is Σ hᵀy.
template <class T, class Sums, class Matrix10>
void z_moment_matrix(const Sums& m, Matrix10& Q) {
  for (std::size_t j = 0; j < 10; ++j)
    for (std::size_t i = 0; i < 10; ++i)
      Q(static_cast<int>(i), static_cast<int>(j)) =
          static_cast<T>(kZMomentTable.coefficient[i][j]) *
          m[static_cast<std::size_t>(kZMomentTable.index[i][j])];
}

}  // namespace detail

}  // namespace magarray
