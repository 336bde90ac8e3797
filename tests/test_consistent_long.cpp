// Long-stream accuracy of the consistent estimator in float: 10⁷ full-sphere samples
// (σ = 1 mG on F = 491.682 mG). The sums stay at float's rounding level, where plain
// float summation does not, and e_R stays within 2x of the double run.
#include <magarray/consistent.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/scenario.hpp>

#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <limits>

namespace magarray {
namespace {

constexpr double kF = 491.682;
constexpr std::uint64_t kSamples = 10000000;
using Sums = std::array<long double, detail::kMonomials>;

/// Monomial sums moved from the frame u = (m − c0)·i0 to u' = (m − c1)·i1, written out
/// independently of the library: u' = p u + q with p = i1/i0, q = i1 (c0 − c1).
Sums to_frame(const Sums& s, const Eigen::Vector3d& c0, long double i0, const Eigen::Vector3d& c1,
              long double i1) {
  // u'_a = (i1/i0) u_a + i1 (c0 − c1)_a = p u_a + q_a
  const long double p = i1 / i0;
  long double q[3];
  for (int a = 0; a < 3; ++a) q[a] = i1 * (static_cast<long double>(c0(a)) - c1(a));
  auto binom = [](int n, int k) {
    long double r = 1;
    for (int i = 1; i <= k; ++i) r = r * (n - k + i) / i;
    return r;
  };
  Sums out{};
  for (int m = 0; m < detail::kMonomials; ++m) {
    const auto& e = detail::kMonomialExponents.e[static_cast<std::size_t>(m)];
    long double acc = 0;
    for (int i = 0; i <= e[0]; ++i)
      for (int j = 0; j <= e[1]; ++j)
        for (int l = 0; l <= e[2]; ++l)
          acc += binom(e[0], i) * binom(e[1], j) * binom(e[2], l) * std::pow(p, i + j + l) *
                 std::pow(q[0], e[0] - i) * std::pow(q[1], e[1] - j) * std::pow(q[2], e[2] - l) *
                 s[static_cast<std::size_t>(detail::monomial_index(i, j, l))];
    out[static_cast<std::size_t>(m)] = acc;
  }
  return out;
}

template <class U>
void monomials(const U u[3], U out[detail::kMonomials]) {
  for (int m = 0; m < detail::kMonomials; ++m) {
    const auto& e = detail::kMonomialExponents.e[static_cast<std::size_t>(m)];
    U v = 1;
    for (int a = 0; a < 3; ++a)
      for (int k = 0; k < e[static_cast<std::size_t>(a)]; ++k) v *= u[a];
    out[m] = v;
  }
}

/// One pass over the 10⁷ samples, shared by the tests below.
class ConsistentLongStream : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const auto p = sim::full_sphere_params(kSamples, 1);
    sim::Scenario<double, 1> sc(p);
    const auto truth = sc.truth();
    R_ = truth.R_sensor(0);
    b_ = truth.b_sensor(0);
    // Reference frame: the true centre, scale 500 mG. Reference sums in long double of
    // the float samples (exactly as fed), and plain float sums in the same frame.
    const float cf[3] = {static_cast<float>(b_(0)), static_cast<float>(b_(1)),
                         static_cast<float>(b_(2))};
    c_ref_ = Eigen::Vector3d(cf[0], cf[1], cf[2]);
    const float inv_f = 1.0f / 500.0f;
    i_ref_ = inv_f;
    ConsistentEstimator<float>::Options of;
    of.field_norm = static_cast<float>(kF);
    ConsistentEstimator<double>::Options od;
    od.field_norm = kF;
    ConsistentEstimator<float> ef(of);
    ConsistentEstimator<double> ed(od);
    ref_.fill(0);
    abs_.fill(0);
    naive_.fill(0);
    sim::Epoch<double, 1> e;
    while (sc.next(e)) {
      const Eigen::Vector3d m = e.readings.col(0);
      const Eigen::Vector3f mf = m.cast<float>();
      ASSERT_EQ(ed.add(m), Status::ok);
      ASSERT_EQ(ef.add(mf), Status::ok);
      long double ul[3];
      float uf[3];
      for (int a = 0; a < 3; ++a) {
        ul[a] = (static_cast<long double>(mf(a)) - c_ref_(a)) * i_ref_;
        uf[a] = (mf(a) - cf[a]) * inv_f;
      }
      long double ml[detail::kMonomials];
      float mfl[detail::kMonomials];
      monomials(ul, ml);
      monomials(uf, mfl);
      for (std::size_t k = 0; k < static_cast<std::size_t>(detail::kMonomials); ++k) {
        ref_[k] += ml[k];
        abs_[k] += std::abs(ml[k]);
        naive_[k] += mfl[k];
      }
    }
    moments_ = ef.moments();
    float_ok_ = ef.solve(float_sol_);
    double_ok_ = ed.solve(double_sol_);
  }

  static inline Eigen::Matrix3d R_;
  static inline Eigen::Vector3d b_, c_ref_;
  static inline long double i_ref_ = 0;
  static inline Sums ref_, abs_;
  static inline std::array<float, detail::kMonomials> naive_;
  static inline ConsistentMoments<float> moments_;
  static inline typename ConsistentEstimator<float>::Summary float_sol_;
  static inline typename ConsistentEstimator<double>::Summary double_sol_;
  static inline Status float_ok_ = Status::not_converged, double_ok_ = Status::not_converged;
};

TEST_F(ConsistentLongStream, FloatSumsStayAtRoundingLevel) {
  // The estimator's float sums, moved exactly (long double) into the reference frame, must
  // match the long double sums to a few ε of float relative to Σ|u^α|; plain float
  // summation of the same monomials drifts by orders of magnitude more. This is the
  // justification of the cascaded (8-sample block + TwoSum) summation.
  ASSERT_EQ(moments_.count, kSamples);
  Sums est{};
  for (std::size_t k = 0; k < est.size(); ++k) est[k] = moments_.sums(static_cast<int>(k));
  const Eigen::Vector3d c0 = moments_.centre.cast<double>();
  const Sums moved = to_frame(est, c0, moments_.inv_scale, c_ref_, i_ref_);
  double worst = 0, worst_naive = 0;
  for (std::size_t k = 0; k < est.size(); ++k) {
    worst = std::max(worst, static_cast<double>(std::abs(moved[k] - ref_[k]) / abs_[k]));
    worst_naive =
        std::max(worst_naive, static_cast<double>(std::abs(naive_[k] - ref_[k]) / abs_[k]));
  }
  const double eps = std::numeric_limits<float>::epsilon();
  std::printf(
      "10^7 float samples: worst relative sum error %.3g eps (plain float summation %.3g eps)\n",
      worst / eps, worst_naive / eps);
  EXPECT_LE(worst, 4 * eps);
  EXPECT_GE(worst_naive, 100 * worst);
}

TEST_F(ConsistentLongStream, FloatErrorWithinTwiceDouble) {
  ASSERT_EQ(float_ok_, Status::ok);
  ASSERT_EQ(double_ok_, Status::ok);
  const double eRf = error_R(Eigen::Matrix3d(float_sol_.calibration.R.cast<double>()), R_);
  const double eRd = error_R(double_sol_.calibration.R, R_);
  const double ebf = error_b(Eigen::Vector3d(float_sol_.calibration.b.cast<double>()), b_, kF);
  const double ebd = error_b(double_sol_.calibration.b, b_, kF);
  std::printf(
      "10^7 full-sphere samples: e_R float %.3g, double %.3g; e_b float %.3g, double %.3g; "
      "sigma^2 float %.5f, double %.5f\n",
      eRf, eRd, ebf, ebd, static_cast<double>(float_sol_.noise_variance),
      double_sol_.noise_variance);
  EXPECT_LE(eRf, 2 * eRd);
  EXPECT_LE(ebf, 2 * ebd);
  // σ²/s² ≈ 3.4e-6 ≈ 29 ε of float: the float solve resolves it to about 1%.
  EXPECT_NEAR(static_cast<double>(float_sol_.noise_variance), 1.0, 0.02);
}

}  // namespace
}  // namespace magarray
