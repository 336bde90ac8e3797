// Tests of the heap-free Jacobi eigen-decomposition against Eigen's solver, and of the
// heap-free LDLᵀ (detail/ldlt.hpp) against Eigen's.
#include <magarray/detail/ldlt.hpp>
#include <magarray/detail/symmetric_eigen.hpp>

#include <Eigen/Cholesky>

#include <Eigen/Eigenvalues>

#include "test_util.hpp"

namespace magarray {
namespace {

using test::Scalars;

template <class S>
class SymmetricEigenTest : public ::testing::Test {};
TYPED_TEST_SUITE(SymmetricEigenTest, Scalars);

/// A random orthogonal matrix: the Q of the QR factorization of a Gaussian one.
template <int n>
Eigen::Matrix<double, n, n> random_orthogonal(sim::NormalSampler& rng) {
  Eigen::Matrix<double, n, n> G;
  for (int i = 0; i < n * n; ++i) G.data()[i] = rng();
  return Eigen::HouseholderQR<Eigen::Matrix<double, n, n>>(G).householderQ();
}

template <class S, int n>
void check_random(std::uint64_t seed, double cond) {
  sim::NormalSampler rng(seed);
  for (int trial = 0; trial < 50; ++trial) {
    // Random orthogonal Q and log-spread eigenvalues, some negative.
    const Eigen::Matrix<double, n, n> Q = random_orthogonal<n>(rng);
    Eigen::Matrix<double, n, 1> l;
    for (int i = 0; i < n; ++i) l(i) = (i % 3 == 0 ? -1.0 : 1.0) * std::pow(cond, rng.uniform());
    const Eigen::Matrix<double, n, n> A = Q * l.asDiagonal() * Q.transpose();
    const Eigen::Matrix<S, n, n> As = A.template cast<S>();
    const auto es = detail::symmetric_eigen(As);
    ASSERT_TRUE(es.converged);
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, n, n>> ref(
        As.template cast<double>());
    const double scale = l.cwiseAbs().maxCoeff();
    const double tol = 50.0 * n * static_cast<double>(std::numeric_limits<S>::epsilon());
    for (int i = 0; i < n; ++i)
      EXPECT_NEAR(static_cast<double>(es.values(i)), ref.eigenvalues()(i), tol * scale);
    // Ascending, orthogonal, and A V = V Λ.
    for (int i = 0; i + 1 < n; ++i) EXPECT_LE(es.values(i), es.values(i + 1));
    const Eigen::Matrix<S, n, n> VtV = es.vectors.transpose() * es.vectors;
    EXPECT_LE(static_cast<double>((VtV - Eigen::Matrix<S, n, n>::Identity()).norm()), tol);
    const Eigen::Matrix<S, n, n> res = As * es.vectors - es.vectors * es.values.asDiagonal();
    EXPECT_LE(static_cast<double>(res.norm()), tol * scale);
  }
}

TYPED_TEST(SymmetricEigenTest, MatchesEigen3x3) { check_random<TypeParam, 3>(1, 1e3); }
TYPED_TEST(SymmetricEigenTest, MatchesEigen9x9) { check_random<TypeParam, 9>(2, 1e4); }
TYPED_TEST(SymmetricEigenTest, MatchesEigen10x10) { check_random<TypeParam, 10>(3, 1e4); }

TYPED_TEST(SymmetricEigenTest, DiagonalAndRepeatedEigenvalues) {
  using S = TypeParam;
  Eigen::Matrix<S, 4, 4> A = Eigen::Matrix<S, 4, 4>::Identity() * S(2);
  A(3, 3) = S(-1);
  const auto es = detail::symmetric_eigen(A);
  ASSERT_TRUE(es.converged);
  EXPECT_EQ(es.values(0), S(-1));
  EXPECT_EQ(es.values(3), S(2));
}

// LDLᵀ of random positive definite 9x9 matrices (condition up to 1e4): L D Lᵀ = A, solve and
// vᵀA⁻¹v agree with Eigen's LDLT; an indefinite or non-finite matrix is refused.
TYPED_TEST(SymmetricEigenTest, LdltFactorsAndSolves) {
  using S = TypeParam;
  constexpr int n = 9;
  sim::NormalSampler rng(11);
  const double eps = static_cast<double>(std::numeric_limits<S>::epsilon());
  for (int trial = 0; trial < 50; ++trial) {
    const Eigen::Matrix<double, n, n> Q = random_orthogonal<n>(rng);
    Eigen::Matrix<double, n, 1> l;
    for (int i = 0; i < n; ++i) l(i) = std::pow(1e4, rng.uniform());
    const Eigen::Matrix<S, n, n> A = (Q * l.asDiagonal() * Q.transpose()).template cast<S>();
    Eigen::Matrix<S, n, 1> b;
    for (int i = 0; i < n; ++i) b(i) = static_cast<S>(rng());
    detail::Ldlt<S, n> f;
    ASSERT_TRUE(f.compute(A, S(16) * std::numeric_limits<S>::epsilon()));
    Eigen::Matrix<S, n, n> L = f.L.template triangularView<Eigen::StrictlyLower>();
    L.diagonal().setOnes();
    const Eigen::Matrix<S, n, n> LDLt = L * f.d.asDiagonal() * L.transpose();
    EXPECT_LE(static_cast<double>((LDLt - A).norm() / A.norm()), 50.0 * n * eps);
    const Eigen::LDLT<Eigen::Matrix<double, n, n>> ref(A.template cast<double>());
    const Eigen::Matrix<double, n, 1> x = ref.solve(b.template cast<double>());
    const double cond = l.maxCoeff() / l.minCoeff();
    EXPECT_LE((f.solve(b).template cast<double>() - x).norm() / x.norm(), 50.0 * n * eps * cond);
    const double q = b.template cast<double>().dot(x);
    EXPECT_NEAR(static_cast<double>(f.inverse_quadratic(b)), q, 50.0 * n * eps * cond * q);
  }
  Eigen::Matrix<S, n, n> A = Eigen::Matrix<S, n, n>::Identity();
  A(4, 4) = S(-1);
  detail::Ldlt<S, n> f;
  EXPECT_FALSE(f.compute(A, S(0)));
  A(4, 4) = std::numeric_limits<S>::quiet_NaN();
  EXPECT_FALSE(f.compute(A, S(0)));
  A(4, 4) = S(1e-9);  // positive, but below the relative tolerance
  EXPECT_FALSE(f.compute(A, S(1e-6)));
  EXPECT_TRUE(f.compute(A, S(1e-12)));
}

}  // namespace
}  // namespace magarray
