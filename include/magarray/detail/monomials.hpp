// Monomial tables of the consistent estimator: the 35 monomials of degree ≤ 4, Hermite
// coefficients and the components of z = [x², h] (docs/design.md §4.2).
#pragma once

#include <array>
#include <cstddef>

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

/// The 10 components of z = [x², h] with h the regressor of eq. (16):
/// z = [x², y², z², −2x, −2y, −2z, 2xy, 2xz, 2yz, 1]; z·[1; x] = x² + h x = h x − y.
inline constexpr int kZExponent[10][3] = {{2, 0, 0}, {0, 2, 0}, {0, 0, 2}, {1, 0, 0}, {0, 1, 0},
                                          {0, 0, 1}, {1, 1, 0}, {1, 0, 1}, {0, 1, 1}, {0, 0, 0}};
inline constexpr int kZCoefficient[10] = {1, 1, 1, -2, -2, -2, 2, 2, 2, 1};

}  // namespace detail

}  // namespace magarray
