// Tests of the heap-free Jacobi eigen-decomposition against Eigen's solver.
#include <magarray/detail/symmetric_eigen.hpp>

#include <Eigen/Eigenvalues>

#include "test_util.hpp"

namespace magarray {
namespace {

using test::Scalars;

template <class S>
class SymmetricEigenTest : public ::testing::Test {};
TYPED_TEST_SUITE(SymmetricEigenTest, Scalars);

template <class S, int n>
void check_random(std::uint64_t seed, double cond) {
  sim::NormalSampler rng(seed);
  for (int trial = 0; trial < 50; ++trial) {
    // Random orthogonal Q (QR of a Gaussian matrix) and log-spread eigenvalues, some negative.
    Eigen::Matrix<double, n, n> G;
    for (int i = 0; i < n * n; ++i) G.data()[i] = rng();
    const Eigen::Matrix<double, n, n> Q =
        Eigen::HouseholderQR<Eigen::Matrix<double, n, n>>(G).householderQ();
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

}  // namespace
}  // namespace magarray
