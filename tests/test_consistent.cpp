// Tests of the consistent (adjusted least squares) streaming estimator: sums, frames, merge,
// the LS baseline, the σ² estimate, refusals, covariances and residuals (short runs).
#include <magarray/magarray.hpp>  // umbrella only: it must provide consistent.hpp
#include <magarray/sim/dataset.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <Eigen/QR>

#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

namespace magarray {
namespace {

using test::Scalars;
using test::Tol;

constexpr double kF = 491.682;
template <class S>
constexpr bool is_float = std::is_same_v<S, float>;

template <class S>
class ConsistentTest : public ::testing::Test {};
TYPED_TEST_SUITE(ConsistentTest, Scalars);

template <class Est, class Range>
void feed(Est& est, const Range& samples) {
  using S = typename Est::Scalar;
  for (const auto& m : samples) ASSERT_EQ(est.add(Vector3<S>(m.template cast<S>())), Status::ok);
}

template <class S>
typename ConsistentEstimator<S>::Options options(std::optional<S> noise_variance = std::nullopt) {
  typename ConsistentEstimator<S>::Options o;
  o.field_norm = static_cast<S>(kF);
  o.noise_variance = noise_variance;
  return o;
}

sim::ScenarioParams sphere(std::uint64_t M, std::uint64_t seed, double noise = 1.0) {
  sim::ScenarioParams p = sim::full_sphere_params(M, seed);
  p.noise_std = noise;
  return p;
}

sim::ScenarioParams paper(std::uint64_t M, std::uint64_t seed, double noise = 1.0) {
  sim::ScenarioParams p;
  p.samples = M;
  p.seed = seed;
  p.noise_std = noise;
  return p;
}

TEST(ConsistentMonomials, IndexTableIsGradedLexicographic) {
  int expected = 0;
  for (int d = 0; d <= 4; ++d)
    for (int a = d; a >= 0; --a)
      for (int b = d - a; b >= 0; --b) {
        EXPECT_EQ(detail::monomial_index(a, b, d - a - b), expected);
        const auto& e = detail::kMonomialExponents.e[static_cast<std::size_t>(expected)];
        EXPECT_EQ(e[0], a);
        EXPECT_EQ(e[1], b);
        EXPECT_EQ(e[2], d - a - b);
        ++expected;
      }
  EXPECT_EQ(expected, detail::kMonomials);
}

TYPED_TEST(ConsistentTest, SumsEqualDirectMonomialsInTheFrame) {
  // Frames change at powers of two and on far samples; whatever the path, the sums must
  // equal Σ ((m − c)/s)^α computed directly in the final frame.
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(sphere(1000, 3));
  ConsistentEstimator<S> est(options<S>());
  const auto data = d.sensor(0);
  feed(est, data);
  const auto mo = est.moments();
  ASSERT_EQ(mo.count, 1000u);
  for (int m = 0; m < detail::kMonomials; ++m) {
    const auto& e = detail::kMonomialExponents.e[static_cast<std::size_t>(m)];
    double ref = 0, abs_ref = 0;
    for (const auto& v : data) {
      const Eigen::Vector3d u =
          (v.template cast<S>().template cast<double>() - mo.centre.template cast<double>()) *
          static_cast<double>(mo.inv_scale);
      const double t = std::pow(u(0), e[0]) * std::pow(u(1), e[1]) * std::pow(u(2), e[2]);
      ref += t;
      abs_ref += std::abs(t);
    }
    EXPECT_LE(std::abs(static_cast<double>(mo.sums(m)) - ref), 100 * Tol<S>::rel * abs_ref)
        << "monomial " << m;
  }
  // The frame followed the data: the centre is within a fraction of the spread of the mean.
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& v : data) mean += v;
  mean /= 1000.0;
  EXPECT_LE((mo.centre.template cast<double>() - mean).norm(),
            0.25 * static_cast<double>(mo.scale));
}

TYPED_TEST(ConsistentTest, NoiseFreeDataGiveTheTruthAndZeroNoise) {
  using S = TypeParam;
  for (const auto& p : {sphere(500, 1, 0.0), paper(3000, 1, 0.0)}) {
    const auto d = sim::generate<double, 32>(p);
    ConsistentEstimator<S> est(options<S>());
    feed(est, d.sensor(0));
    typename ConsistentEstimator<S>::Summary sol;
    ASSERT_EQ(est.solve(sol), Status::ok);
    const Matrix3<S> R = d.truth.R_sensor(0).template cast<S>();
    const Vector3<S> b = d.truth.b_sensor(0).template cast<S>();
    // float: the paper's ±20° tilt amplifies rounding by the condition number (~6e3).
    const double tol = is_float<S> ? (p.motion == sim::Motion::paper_tilt ? 2e-3 : 1e-4) : 1e-9;
    EXPECT_LE(static_cast<double>(error_R(sol.calibration.R, R)), tol);
    EXPECT_LE(static_cast<double>(error_b(sol.calibration.b, b, S(kF))), tol);
    EXPECT_LE(static_cast<double>(sol.noise_variance), is_float<S> ? 1e-2 : 1e-12);
    EXPECT_EQ(sol.count, 3000u * (p.motion == sim::Motion::paper_tilt) +
                             500u * (p.motion == sim::Motion::full_sphere));
  }
}

TEST(ConsistentLeastSquares, ZeroNoiseVarianceIsPlainLeastSquaresOfEq16) {
  // Reference: the same LS problem min Σ (h x − y)² solved by QR on the stacked regressor
  // of ellipsoid.hpp, in coordinates centred at a point of our choosing (LS is
  // translation-equivariant), a different algorithm from the moment normal equations.
  const auto d = sim::generate<double, 1>(paper(800, 4, 3.0));
  const auto data = d.sensor(0);
  const Eigen::Vector3d c = data[17];
  Eigen::MatrixXd Hm(static_cast<Eigen::Index>(data.size()), 9);
  Eigen::VectorXd y(static_cast<Eigen::Index>(data.size()));
  for (std::size_t k = 0; k < data.size(); ++k) {
    const Eigen::Vector3d u = (data[k] - c) / 400.0;
    Hm.row(static_cast<Eigen::Index>(k)) = regressor(u);
    y(static_cast<Eigen::Index>(k)) = target(u);
  }
  const Vector9<double> x = Hm.colPivHouseholderQr().solve(y);
  const auto e = ellipsoid_from_parameters<double>(x, kF / 400.0);
  ASSERT_TRUE(e.has_value());
  const Eigen::Vector3d b_ref = c + 400.0 * e->b;

  ConsistentEstimator<double> est(ConsistentEstimator<double>::Options::least_squares(kF));
  feed(est, data);
  ConsistentEstimator<double>::Summary sol;
  ASSERT_EQ(est.solve(sol), Status::ok);
  EXPECT_EQ(sol.noise_variance, 0.0);
  EXPECT_LE(test::rel_err(sol.calibration.R, e->R), 1e-9);
  EXPECT_LE(test::rel_err(sol.calibration.b, b_ref), 1e-9);

  // And the consistent fit of the same data is a different (bias-corrected) answer.
  ConsistentEstimator<double> als(options<double>());
  feed(als, data);
  const auto cal = als.calibration();
  ASSERT_TRUE(cal.has_value());
  EXPECT_GT(test::rel_err(cal->R, e->R), 1e-3);
}

TYPED_TEST(ConsistentTest, NoiseVarianceEstimateAcrossNoiseLevels) {
  // Full sphere, M = 3000: σ̂ within 10% of σ for σ from 0.1 to 20 mG (seeds 1..5 each).
  using S = TypeParam;
  for (double sigma : {0.1, 1.0, 20.0}) {
    if (is_float<S> && sigma < 1.0) continue;  // σ²/s² ~ 3e-8 < float's ε
    for (std::uint64_t seed = 1; seed <= 5; ++seed) {
      const auto d = sim::generate<double, 1>(sphere(3000, seed, sigma));
      ConsistentEstimator<S> est(options<S>());
      feed(est, d.sensor(0));
      const auto v = est.noise_variance();
      ASSERT_TRUE(v.has_value());
      EXPECT_NEAR(std::sqrt(static_cast<double>(*v)), sigma, 0.1 * sigma)
          << "sigma " << sigma << " seed " << seed;
    }
  }
}

// --- Per-axis noise (docs/design.md §4.5) ----------------------------------------------

/// A sphere-like sensor in full-sphere motion with noise σ = percent·F/100 per axis.
sim::ScenarioParams per_axis_sphere(std::uint64_t M, std::uint64_t seed,
                                    const Eigen::Vector3d& percent) {
  sim::ScenarioParams p = sim::full_sphere_params(M, seed);
  p.C = (Eigen::Matrix3d() << 1.0, 0.02, -0.01, 0.02, 0.95, 0.03, -0.01, 0.03, 1.05).finished();
  p.noise_std_axes = percent * (kF / 100.0);
  return p;
}

template <class S>
typename ConsistentEstimator<S>::Options per_axis_options(
    std::optional<Vector3<S>> given = std::nullopt) {
  typename ConsistentEstimator<S>::Options o = options<S>();
  o.noise_model = NoiseModel::per_axis;
  o.noise_variance_axes = given;
  return o;
}

TYPED_TEST(ConsistentTest, PerAxisOptionsAreValidated) {
  using S = TypeParam;
  using E = ConsistentEstimator<S>;
  EXPECT_EQ(per_axis_options<S>().validate(), Status::ok);
  EXPECT_EQ(per_axis_options<S>(Vector3<S>(1, 2, 0)).validate(), Status::ok);
  auto o = per_axis_options<S>();
  o.noise_variance = S(1);  // an isotropic σ² with the per-axis model
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  auto iso = options<S>();
  iso.noise_variance_axes = Vector3<S>(1, 1, 1);  // per-axis σ² with the isotropic model
  EXPECT_EQ(iso.validate(), Status::invalid_argument);
  EXPECT_EQ(per_axis_options<S>(Vector3<S>(1, -1, 1)).validate(), Status::invalid_argument);
  const S nan = std::numeric_limits<S>::quiet_NaN();
  EXPECT_EQ(per_axis_options<S>(Vector3<S>(1, nan, 1)).validate(), Status::invalid_argument);
  auto bad = options<S>();
  bad.noise_model = static_cast<NoiseModel>(7);
  EXPECT_EQ(bad.validate(), Status::invalid_argument);
  E e(bad);
  EXPECT_EQ(e.add(Vector3<S>(1, 2, 3)), Status::invalid_argument);
}

TYPED_TEST(ConsistentTest, PerAxisWithEqualVariancesIsTheIsotropicFit) {
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(sphere(3000, 3, 2.0));
  ConsistentEstimator<S> iso(options<S>(S(4))), axes(per_axis_options<S>(Vector3<S>(4, 4, 4)));
  feed(iso, d.sensor(0));
  feed(axes, d.sensor(0));
  typename ConsistentEstimator<S>::Summary a, b;
  ASSERT_EQ(iso.solve(a), Status::ok);
  ASSERT_EQ(axes.solve(b), Status::ok);
  EXPECT_LE(test::rel_err(b.calibration.R, a.calibration.R), Tol<S>::loose);
  EXPECT_LE(test::rel_err(b.calibration.b, a.calibration.b), Tol<S>::loose);
  EXPECT_EQ(a.noise_variance_axes, Vector3<S>::Constant(S(4)));
  EXPECT_EQ(b.noise_variance_axes, Vector3<S>::Constant(S(4)));
  EXPECT_EQ(a.roughness, S(0));
  EXPECT_EQ(b.roughness, S(0));  // given, not estimated
}

TYPED_TEST(ConsistentTest, PerAxisEstimatesEachAxisAndBeatsTheIsotropicFit) {
  // σ = (0.5, 0.5, 2)% of F, M = 3000, seeds 1..5: σ̂ per axis within 10%, and R closer to
  // the truth over the seeds than the isotropic fit's (whose correction is wrong here) and
  // plain LS's (sums of e_R: one seed may go either way).
  using S = TypeParam;
  const Eigen::Vector3d percent(0.5, 0.5, 2.0);
  double e_pa = 0, e_iso = 0, e_ls = 0;
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    const auto d = sim::generate<double, 1>(per_axis_sphere(3000, seed, percent));
    const Matrix3<S> R = d.truth.R_sensor(0).template cast<S>();
    ConsistentEstimator<S> pa(per_axis_options<S>()), iso(options<S>()),
        ls(ConsistentEstimator<S>::Options::least_squares(S(kF)));
    feed(pa, d.sensor(0));
    feed(iso, d.sensor(0));
    feed(ls, d.sensor(0));
    typename ConsistentEstimator<S>::Summary s;
    ASSERT_EQ(pa.solve(s), Status::ok) << seed;
    Vector3<S> v = Vector3<S>::Zero();
    ASSERT_EQ(pa.noise_variance_axes(v), Status::ok);
    EXPECT_EQ(v, s.noise_variance_axes);
    EXPECT_EQ(*pa.noise_variance(), s.noise_variance);
    for (int a = 0; a < 3; ++a)
      EXPECT_NEAR(std::sqrt(static_cast<double>(s.noise_variance_axes(a))), percent(a) * kF / 100.0,
                  0.1 * percent(a) * kF / 100.0)
          << "axis " << a << " seed " << seed;
    EXPECT_NEAR(static_cast<double>(s.roughness), 1.0, 0.1) << seed;
    const auto ci = iso.calibration();
    const auto cl = ls.calibration();
    ASSERT_TRUE(ci && cl);
    e_pa += static_cast<double>(error_R(s.calibration.R, R));
    e_iso += static_cast<double>(error_R(ci->R, R));
    e_ls += static_cast<double>(error_R(cl->R, R));
    // The residual's noise std weighs each axis by its own σ.
    const Vector3<S> m = d.sensor(0)[7].template cast<S>();
    const Vector3<S> g = s.calibration.R * (m - s.calibration.b);
    const S F2 = S(kF) * S(kF);
    EXPECT_NEAR(static_cast<double>(s.residual_std(m)),
                static_cast<double>(S(2) * std::sqrt(g.cwiseAbs2().dot(v)) / F2),
                1e-6 * static_cast<double>(s.residual_std(m)));
  }
  EXPECT_LT(e_pa, 0.75 * e_iso);
  EXPECT_LT(e_pa, 0.75 * e_ls);
}

TYPED_TEST(ConsistentTest, PerAxisRefusesSamplesOutOfTimeOrder) {
  // The same samples shuffled: consecutive ones are far apart, the second differences
  // measure the motion, not the noise. Refused (rough_motion) rather than a wrong Σ; the
  // isotropic fit and given per-axis variances still solve.
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(per_axis_sphere(3000, 1, {0.5, 0.5, 2.0}));
  std::vector<Eigen::Vector3d> shuffled = d.sensor(0);
  sim::NormalSampler rng(9);
  for (std::size_t k = shuffled.size() - 1; k > 0; --k)
    std::swap(
        shuffled[k],
        shuffled[static_cast<std::size_t>(rng.uniform() * static_cast<double>(k + 1)) % (k + 1)]);
  ConsistentEstimator<S> pa(per_axis_options<S>()), iso(options<S>()),
      given(per_axis_options<S>(Vector3<S>(S(6.04), S(6.04), S(96.7))));
  feed(pa, shuffled);
  feed(iso, shuffled);
  feed(given, shuffled);
  typename ConsistentEstimator<S>::Summary s;
  EXPECT_EQ(pa.solve(s), Status::rough_motion);
  EXPECT_FALSE(pa.calibration().has_value());
  EXPECT_FALSE(pa.noise_variance().has_value());
  EXPECT_EQ(iso.solve(s), Status::ok);
  EXPECT_EQ(given.solve(s), Status::ok);
  EXPECT_STREQ(to_string(Status::rough_motion), "motion too rough for per-axis noise");
}

TYPED_TEST(ConsistentTest, PerAxisNeedsTenDifferences) {
  // Eleven samples: enough for the isotropic fit, one difference short of ten.
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(sphere(12, 1, 0.0));
  ConsistentEstimator<S> pa(per_axis_options<S>());
  for (int k = 0; k < 11; ++k) ASSERT_EQ(pa.add(d.sensor(0)[k].template cast<S>()), Status::ok);
  typename ConsistentEstimator<S>::Summary s;
  EXPECT_EQ(pa.solve(s), Status::too_few_samples);
  ASSERT_EQ(pa.add(d.sensor(0)[11].template cast<S>()), Status::ok);
  EXPECT_NE(pa.solve(s), Status::too_few_samples);
}

/// `one` takes every sample; `first` samples [0, 1500); `merged` is `first` merged with an
/// estimator of samples [1500, 2500), then takes the rest. The merge takes the second as
/// the later stream: the samples after it continue its chain of differences. The three
/// come with the options to use.
template <class S>
void split_and_merge(const std::vector<Eigen::Vector3d>& data, ConsistentEstimator<S>& one,
                     ConsistentEstimator<S>& first, ConsistentEstimator<S>& merged) {
  ConsistentEstimator<S> second(first.options());
  for (std::size_t k = 0; k < data.size(); ++k) {
    ASSERT_EQ(one.add(data[k].template cast<S>()), Status::ok);
    if (k < 2500) {
      ASSERT_EQ((k < 1500 ? first : second).add(data[k].template cast<S>()), Status::ok);
    }
  }
  merged = first;
  ASSERT_EQ(merged.merge(second), Status::ok);
  for (std::size_t k = 2500; k < data.size(); ++k)
    ASSERT_EQ(merged.add(data[k].template cast<S>()), Status::ok);
}

/// Adds samples [1500, 2000) to `first`, saves it, restores the blob into `restored` and feeds
/// both the rest of `data`: the restored estimator continues bit for bit.
template <class S>
void save_restore_continue(const std::vector<Eigen::Vector3d>& data, ConsistentEstimator<S>& first,
                           ConsistentEstimator<S>& restored) {
  for (std::size_t k = 1500; k < 2000; ++k)
    ASSERT_EQ(first.add(data[k].template cast<S>()), Status::ok);
  const auto blob = test::state_blob(first);
  ASSERT_EQ(restored.restore(blob.data(), blob.size()), Status::ok);
  EXPECT_EQ(restored.options().noise_model, first.options().noise_model);
  for (std::size_t k = 2000; k < data.size(); ++k) {
    ASSERT_EQ(first.add(data[k].template cast<S>()), Status::ok);
    ASSERT_EQ(restored.add(data[k].template cast<S>()), Status::ok);
  }
  EXPECT_EQ(test::state_blob(restored), test::state_blob(first));
}

TYPED_TEST(ConsistentTest, PerAxisMergeAndRestoreKeepTheDifferences) {
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(per_axis_sphere(3000, 2, {2.0, 0.5, 0.5}));
  const auto data = d.sensor(0);
  ConsistentEstimator<S> one(per_axis_options<S>()), first(per_axis_options<S>()),
      merged(per_axis_options<S>());
  split_and_merge(data, one, first, merged);
  Vector3<S> a = Vector3<S>::Zero(), b = a;
  ASSERT_EQ(one.noise_variance_axes(a), Status::ok);
  ASSERT_EQ(merged.noise_variance_axes(b), Status::ok);
  // Two differences fewer (at the seam) in 2998: the ratios move by far less than 1%.
  EXPECT_LE(test::rel_err(b, a), 1e-2);
  EXPECT_GT(test::rel_err(b, a), 0.0);
  typename ConsistentEstimator<S>::Summary ms;
  ASSERT_EQ(merged.solve(ms), Status::ok);
  EXPECT_NEAR(static_cast<double>(ms.roughness), 1.0, 0.1);
  // A restored estimator continues bit for bit, second differences included.
  ConsistentEstimator<S> restored(options<S>());
  save_restore_continue(data, first, restored);
  EXPECT_EQ(restored.options().noise_model, NoiseModel::per_axis);
  Vector3<S> c = Vector3<S>::Zero(), r = c;
  ASSERT_EQ(first.noise_variance_axes(c), Status::ok);
  ASSERT_EQ(restored.noise_variance_axes(r), Status::ok);
  EXPECT_EQ(c, r);
  EXPECT_EQ(c, a);  // first saw every sample in order, as one did
}

// --- A full noise covariance (docs/design.md §4.5) -------------------------------------

/// Rx(45°): the mounting that mixes y and z most.
Eigen::Matrix3d tilt_x45() {
  return Eigen::AngleAxisd(M_PI / 4, Eigen::Vector3d::UnitX()).toRotationMatrix();
}

/// The per-axis sphere of per_axis_sphere() seen through the mounting M (M maps the sensor
/// frame into the frame of the samples): noise of covariance M diag(σ²) Mᵀ there.
std::vector<Eigen::Vector3d> mixed(const std::vector<Eigen::Vector3d>& samples,
                                   const Eigen::Matrix3d& M) {
  std::vector<Eigen::Vector3d> out;
  for (const auto& m : samples) out.push_back(M * m);
  return out;
}

template <class S>
typename ConsistentEstimator<S>::Options full_options(
    std::optional<Matrix3<S>> given = std::nullopt) {
  typename ConsistentEstimator<S>::Options o = options<S>();
  o.noise_model = NoiseModel::full;
  o.noise_covariance = given;
  return o;
}

TEST(ConsistentMonomials, PairingTableHoldsEveryPairing) {
  // Per monomial of degree d: C(d, 2) single pairs and, at degree 4, 3 double pairings;
  // the unpaired factors are the monomial less the paired ones.
  int singles[detail::kMonomials] = {}, doubles[detail::kMonomials] = {};
  for (const detail::PairingTerm& t : detail::kPairingTermTable.t) {
    const auto& e = detail::kMonomialExponents.e[t.target];
    const auto& r = detail::kMonomialExponents.e[t.source];
    int paired[3] = {0, 0, 0};
    for (int k = 0; k < t.pairs; ++k) {
      ++paired[t.axis[k][0]];
      ++paired[t.axis[k][1]];
    }
    for (int a = 0; a < 3; ++a) EXPECT_EQ(r[a] + paired[a], e[a]) << int(t.target);
    (t.pairs == 1 ? singles : doubles)[t.target]++;
  }
  for (int m = 0; m < detail::kMonomials; ++m) {
    const auto& e = detail::kMonomialExponents.e[static_cast<std::size_t>(m)];
    const int d = e[0] + e[1] + e[2];
    EXPECT_EQ(singles[m], d * (d - 1) / 2) << m;
    EXPECT_EQ(doubles[m], d == 4 ? 3 : 0) << m;
  }
}

/// Σ over the sets of disjoint pairs of the factors f[i..] (unpaired flags in `used`) of
/// Π_pairs (−t Ρ(a, b)) Π_unpaired u_a: the unbiased counterpart of the monomial, by direct
/// enumeration (pair the first free factor with each later one, or leave it unpaired).
double isserlis(const int* f, int d, bool* used, int i, const Eigen::Vector3d& u,
                const Eigen::Matrix3d& rho, double t) {
  while (i < d && used[i]) ++i;
  if (i == d) return 1.0;
  used[i] = true;
  double sum = u(f[i]) * isserlis(f, d, used, i + 1, u, rho, t);
  for (int j = i + 1; j < d; ++j) {
    if (used[j]) continue;
    used[j] = true;
    sum += -t * rho(f[i], f[j]) * isserlis(f, d, used, i + 1, u, rho, t);
    used[j] = false;
  }
  used[i] = false;
  return sum;
}

TEST(ConsistentMonomials, PairingTableIsTheIsserlisExpansion) {
  // At random points u, shapes Ρ (symmetric, with off-diagonals) and levels t: the table's
  // polynomial, u^α + Σ_terms (−t)^k Π Ρ u^source, equals the direct expansion for each of
  // the 35 monomials, and x²y² is the one written out in docs/design.md §4.5.
  sim::NormalSampler rng(29);
  for (int trial = 0; trial < 20; ++trial) {
    const Eigen::Vector3d u(rng(), rng(), rng());
    Eigen::Matrix3d A;
    for (int i = 0; i < 9; ++i) A(i) = rng();
    const Eigen::Matrix3d rho = A * A.transpose();
    const double t = 0.1 + rng.uniform();
    const auto mono = [&](int m) {
      const auto& e = detail::kMonomialExponents.e[static_cast<std::size_t>(m)];
      return std::pow(u(0), e[0]) * std::pow(u(1), e[1]) * std::pow(u(2), e[2]);
    };
    double table[detail::kMonomials];
    for (int m = 0; m < detail::kMonomials; ++m) table[m] = mono(m);
    for (const detail::PairingTerm& p : detail::kPairingTermTable.t) {
      double c = -t * rho(p.axis[0][0], p.axis[0][1]);
      if (p.pairs == 2) c *= -t * rho(p.axis[1][0], p.axis[1][1]);
      table[p.target] += c * mono(p.source);
    }
    for (int m = 0; m < detail::kMonomials; ++m) {
      const auto& e = detail::kMonomialExponents.e[static_cast<std::size_t>(m)];
      int f[4], d = 0;
      for (int a = 0; a < 3; ++a)
        for (int k = 0; k < e[static_cast<std::size_t>(a)]; ++k) f[d++] = a;
      bool used[4] = {false, false, false, false};
      const double direct = isserlis(f, d, used, 0, u, rho, t);
      EXPECT_NEAR(table[m], direct, 1e-12 * (1 + std::abs(direct))) << trial << " " << m;
    }
    const double x = u(0), y = u(1);
    const double x2y2 = x * x * y * y -
                        t * (rho(0, 0) * y * y + rho(1, 1) * x * x + 4 * rho(0, 1) * x * y) +
                        t * t * (rho(0, 0) * rho(1, 1) + 2 * rho(0, 1) * rho(0, 1));
    EXPECT_NEAR(table[detail::monomial_index(2, 2, 0)], x2y2, 1e-12 * (1 + std::abs(x2y2)));
  }
}

TYPED_TEST(ConsistentTest, FullOptionsAreValidated) {
  using S = TypeParam;
  EXPECT_EQ(full_options<S>().validate(), Status::ok);
  const Matrix3<S> c = (tilt_x45() * Eigen::Vector3d(1, 2, 4).asDiagonal() * tilt_x45().transpose())
                           .template cast<S>();
  EXPECT_EQ(full_options<S>(c).validate(), Status::ok);
  EXPECT_EQ(full_options<S>(Matrix3<S>::Zero()).validate(), Status::ok);  // no noise
  Matrix3<S> singular = Matrix3<S>::Zero();  // rank 1: positive semi-definite
  singular.row(0) << 1, 1, 0;
  singular.row(1) << 1, 1, 0;
  EXPECT_EQ(full_options<S>(singular).validate(), Status::ok);
  Matrix3<S> asym = c;
  asym(0, 1) += S(0.1);
  EXPECT_EQ(full_options<S>(asym).validate(), Status::invalid_argument);
  Matrix3<S> indefinite = Matrix3<S>::Identity();
  indefinite(2, 2) = S(-1);
  EXPECT_EQ(full_options<S>(indefinite).validate(), Status::invalid_argument);
  Matrix3<S> nan = c;
  nan(1, 1) = std::numeric_limits<S>::quiet_NaN();
  EXPECT_EQ(full_options<S>(nan).validate(), Status::invalid_argument);
  // Finite, but its symmetrized form overflows (a variance near the scalar's largest).
  const Matrix3<S> huge = Matrix3<S>::Identity() * (std::numeric_limits<S>::max() / S(1.5));
  EXPECT_EQ(full_options<S>(huge).validate(), Status::invalid_argument);
  EXPECT_EQ(full_options<S>(Matrix3<S>(huge / S(4))).validate(), Status::ok);
  // Each model reads its own noise: another's is refused.
  auto o = full_options<S>();
  o.noise_variance_axes = Vector3<S>(1, 1, 1);
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  o = full_options<S>();
  o.noise_variance = S(1);
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  auto pa = per_axis_options<S>();
  pa.noise_covariance = c;
  EXPECT_EQ(pa.validate(), Status::invalid_argument);
}

TYPED_TEST(ConsistentTest, FullWithADiagonalCovarianceIsThePerAxisFit) {
  // Isserlis' pairings with a diagonal Σ are the axes' Hermite polynomials.
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(per_axis_sphere(3000, 4, {0.5, 0.5, 2.0}));
  const Vector3<S> v(S(6.04), S(6.04), S(96.7));
  ConsistentEstimator<S> axes(per_axis_options<S>(v)), full(full_options<S>(v.asDiagonal()));
  feed(axes, d.sensor(0));
  feed(full, d.sensor(0));
  typename ConsistentEstimator<S>::Summary a, b;
  ASSERT_EQ(axes.solve(a), Status::ok);
  ASSERT_EQ(full.solve(b), Status::ok);
  EXPECT_LE(test::rel_err(b.calibration.R, a.calibration.R), Tol<S>::loose);
  EXPECT_LE(test::rel_err(b.calibration.b, a.calibration.b), Tol<S>::loose);
  EXPECT_EQ(b.noise_variance_axes, v);
  EXPECT_EQ(b.noise_covariance, Matrix3<S>(v.asDiagonal()));
  EXPECT_EQ(a.noise_covariance, Matrix3<S>(v.asDiagonal()));
}

TYPED_TEST(ConsistentTest, FullEstimatesAMixedCovarianceAndBeatsTheDiagonalModel) {
  // The per-axis sphere with σ = (0.5, 0.5, 2)% of F seen through Rx(45°): Σ has a yz
  // correlation of 0.88. Seeds 1..5, M = 3000: Σ̂ within 10% (Frobenius) and roughness about
  // 1 every seed; over the seeds R closer to the truth than the per-axis (diagonal) fit's,
  // whose correction is wrong here, and than plain LS's.
  using S = TypeParam;
  const Eigen::Vector3d percent(0.5, 0.5, 2.0);
  const Eigen::Vector3d sigma = percent * (kF / 100.0);
  const Eigen::Matrix3d Q = tilt_x45();
  const Eigen::Matrix3d truth_cov = Q * sigma.cwiseAbs2().asDiagonal() * Q.transpose();
  double e_full = 0, e_diag = 0, e_ls = 0;
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    const auto d = sim::generate<double, 1>(per_axis_sphere(3000, seed, percent));
    const auto samples = mixed(d.sensor(0), Q);
    const Eigen::Matrix3d R = Q * d.truth.R_sensor(0) * Q.transpose();
    ConsistentEstimator<S> full(full_options<S>()), diag(per_axis_options<S>()),
        ls(ConsistentEstimator<S>::Options::least_squares(S(kF)));
    feed(full, samples);
    feed(diag, samples);
    feed(ls, samples);
    typename ConsistentEstimator<S>::Summary s;
    ASSERT_EQ(full.solve(s), Status::ok) << seed;
    Matrix3<S> c = Matrix3<S>::Zero();
    ASSERT_EQ(full.noise_covariance(c), Status::ok);
    EXPECT_EQ(c, s.noise_covariance);
    EXPECT_EQ(s.noise_variance_axes, Vector3<S>(c.diagonal()));
    EXPECT_EQ(*full.noise_variance(), s.noise_variance);
    EXPECT_LE(test::rel_err(s.noise_covariance.template cast<double>().eval(), truth_cov), 0.1)
        << seed;
    EXPECT_NEAR(static_cast<double>(s.roughness), 1.0, 0.1) << seed;
    const auto cd = diag.calibration();
    const auto cl = ls.calibration();
    ASSERT_TRUE(cd && cl);
    e_full += static_cast<double>(error_R(s.calibration.R, R.cast<S>().eval()));
    e_diag += static_cast<double>(error_R(cd->R, R.cast<S>().eval()));
    e_ls += static_cast<double>(error_R(cl->R, R.cast<S>().eval()));
    // The residual's noise std uses the whole Σ.
    const Vector3<S> m = samples[7].template cast<S>();
    const Vector3<S> g = s.calibration.R * (m - s.calibration.b);
    const S F2 = S(kF) * S(kF);
    EXPECT_NEAR(static_cast<double>(s.residual_std(m)),
                static_cast<double>(S(2) * std::sqrt(g.dot(c * g)) / F2),
                1e-6 * static_cast<double>(s.residual_std(m)));
  }
  EXPECT_LT(e_full, e_diag);
  EXPECT_LT(e_full, 0.75 * e_ls);
}

TYPED_TEST(ConsistentTest, FullMergeAndRestoreKeepTheCrossProducts) {
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(per_axis_sphere(3000, 2, {0.5, 0.5, 2.0}));
  const auto data = mixed(d.sensor(0), tilt_x45().transpose());  // a yz correlation of 0.88
  ConsistentEstimator<S> one(full_options<S>()), first(full_options<S>()),
      merged(full_options<S>());
  split_and_merge(data, one, first, merged);
  Matrix3<S> a = Matrix3<S>::Zero(), b = a;
  ASSERT_EQ(one.noise_covariance(a), Status::ok);
  ASSERT_EQ(merged.noise_covariance(b), Status::ok);
  EXPECT_LE(test::rel_err(b, a), 1e-2);  // two differences fewer, at the seam
  EXPECT_GT(static_cast<double>(a(1, 2)), 0.5 * static_cast<double>(a(1, 1)));
  // A restored estimator continues bit for bit, cross products included.
  ConsistentEstimator<S> restored(options<S>());
  save_restore_continue(data, first, restored);
  EXPECT_EQ(restored.options().noise_model, NoiseModel::full);
  Matrix3<S> c = Matrix3<S>::Zero(), r = c;
  ASSERT_EQ(first.noise_covariance(c), Status::ok);
  ASSERT_EQ(restored.noise_covariance(r), Status::ok);
  EXPECT_EQ(c, r);
  EXPECT_EQ(c, a);
  // A given Σ travels in the blob too, as given: one asymmetric within the rounding that
  // validate() accepts comes back unchanged, and the state bit for bit.
  Matrix3<S> given = a;
  given(0, 1) += S(4) * std::numeric_limits<S>::epsilon() * a.cwiseAbs().maxCoeff();
  ASSERT_NE(given(0, 1), given(1, 0));
  ConsistentEstimator<S> g(full_options<S>(given));
  ASSERT_EQ(g.options_status(), Status::ok);
  ASSERT_TRUE(g.options().noise_covariance.has_value());
  EXPECT_EQ(*g.options().noise_covariance, given);
  ASSERT_EQ(g.add(data[0].template cast<S>()), Status::ok);
  const auto blob = test::state_blob(g);
  ASSERT_EQ(restored.restore(blob.data(), blob.size()), Status::ok);
  ASSERT_TRUE(restored.options().noise_covariance.has_value());
  EXPECT_EQ(*restored.options().noise_covariance, given);
  EXPECT_EQ(test::state_blob(restored), test::state_blob(g));
}

TYPED_TEST(ConsistentTest, MergeAcrossNoiseModelsKeepsWhatEachCollects) {
  // A per_axis stream has no cross products: merged into a full estimator it must not dilute
  // the correlation (its differences do not join); merged into a per_axis one, a full stream's
  // squares do.
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(per_axis_sphere(3000, 4, {0.5, 0.5, 2.0}));
  const auto data = mixed(d.sensor(0), tilt_x45());  // a yz correlation of −0.88
  const auto corr = [](const Matrix3<S>& c) {
    return static_cast<double>(c(1, 2) / std::sqrt(c(1, 1) * c(2, 2)));
  };
  ConsistentEstimator<S> full(full_options<S>()), first(full_options<S>()),
      other(per_axis_options<S>());
  for (std::size_t k = 0; k < data.size(); ++k) {
    ASSERT_EQ(full.add(data[k].template cast<S>()), Status::ok);
    ASSERT_EQ((k < 1500 ? first : other).add(data[k].template cast<S>()), Status::ok);
  }
  Matrix3<S> whole = Matrix3<S>::Zero(), part = whole, merged = whole;
  ASSERT_EQ(full.noise_covariance(whole), Status::ok);
  ASSERT_EQ(first.noise_covariance(part), Status::ok);
  ASSERT_GT(std::abs(corr(whole)), 0.8);
  ConsistentEstimator<S> m = first;
  ASSERT_EQ(m.merge(other), Status::ok);
  EXPECT_EQ(m.count(), full.count());
  ASSERT_EQ(m.noise_covariance(merged), Status::ok);
  EXPECT_NEAR(corr(merged), corr(part), 1e-5);  // first's differences alone
  ConsistentEstimator<S> empty(full_options<S>());
  ASSERT_EQ(empty.merge(other), Status::ok);
  ASSERT_EQ(empty.add(data[0].template cast<S>()), Status::ok);  // continues other's chain
  // With no differences of its own a full estimator has no shape yet.
  EXPECT_NE(empty.noise_covariance(merged), Status::ok);
  // per_axis takes a full stream's squares: its ratios equal a one-pass per_axis fit's.
  ConsistentEstimator<S> diag(per_axis_options<S>()), a(per_axis_options<S>()),
      b(full_options<S>());
  for (std::size_t k = 0; k < data.size(); ++k) {
    ASSERT_EQ(diag.add(data[k].template cast<S>()), Status::ok);
    ASSERT_EQ((k < 1500 ? a : b).add(data[k].template cast<S>()), Status::ok);
  }
  ASSERT_EQ(a.merge(b), Status::ok);
  Vector3<S> va = Vector3<S>::Zero(), vd = va;
  ASSERT_EQ(a.noise_variance_axes(va), Status::ok);
  ASSERT_EQ(diag.noise_variance_axes(vd), Status::ok);
  EXPECT_LE(test::rel_err(va, vd), 1e-2);  // two differences fewer, at the seam
}

TYPED_TEST(ConsistentTest, RestoreRefusesImpossibleDifferences) {
  // A valid checksum over an impossible state: a non-finite cross product, or any cross
  // product in a per_axis state; and another format version.
  using S = TypeParam;
  using E = ConsistentEstimator<S>;
  const auto d = sim::generate<double, 1>(per_axis_sphere(3000, 5, {0.5, 0.5, 2.0}));
  const auto data = mixed(d.sensor(0), tilt_x45());
  const auto with_crc = [](std::vector<std::uint8_t> b) {
    const std::uint32_t crc = detail::crc32(b.data(), b.size() - 4);
    std::memcpy(b.data() + b.size() - 4, &crc, 4);
    return b;
  };
  // The cross products' hi parts (xy, xz, yz) are the six scalars before the CRC, then lo.
  const std::size_t xy_at = E::state_bytes - 4 - 6 * sizeof(S);
  for (const NoiseModel model : {NoiseModel::full, NoiseModel::per_axis}) {
    E src(model == NoiseModel::full ? full_options<S>() : per_axis_options<S>());
    feed(src, data);
    const auto good = test::state_blob(src);
    E dst(options<S>());
    const auto untouched = test::state_blob(dst);
    S xy;
    std::memcpy(&xy, good.data() + xy_at, sizeof(S));
    EXPECT_EQ(xy == S(0), model == NoiseModel::per_axis);
    const S nan = std::numeric_limits<S>::quiet_NaN();
    auto bad = good;
    std::memcpy(bad.data() + xy_at, &nan, sizeof(S));
    EXPECT_EQ(dst.restore(with_crc(bad).data(), bad.size()), Status::corrupt_state);
    const S small = S(1e-3);  // possible for full, never written by per_axis
    bad = good;
    std::memcpy(bad.data() + xy_at, &small, sizeof(S));
    EXPECT_EQ(dst.restore(with_crc(bad).data(), bad.size()),
              model == NoiseModel::full ? Status::ok : Status::corrupt_state);
    dst = E(options<S>());
    EXPECT_EQ(test::state_blob(dst), untouched);
    bad = good;
    const std::uint16_t v2 = 2;
    std::memcpy(bad.data() + 4, &v2, 2);
    EXPECT_EQ(dst.restore(with_crc(bad).data(), bad.size()), Status::version_mismatch);
    EXPECT_EQ(test::state_blob(dst), untouched);
    EXPECT_EQ(dst.restore(good.data(), good.size()), Status::ok);
  }
}

TEST(ConsistentNoise, FloatSamplesWithDoubleSolveResolveSmallNoise) {
  // The paper's 32-sensor average has σ = 1/√32 mG: σ²/s² ≈ 2e-7 in the frame, about 2ε
  // of float, too small for a float solve (it finds σ² ≈ 0 and falls back to LS). The
  // float sums' hi + lo carry it, and ConsistentEstimator<float, double> resolves it.
  const double sigma = 1.0 / std::sqrt(32.0);
  for (std::uint64_t seed = 1; seed <= 8; ++seed) {
    const auto d = sim::generate<double, 1>(paper(3000, seed, sigma));
    ConsistentEstimator<float, double> est(options<float>());
    ConsistentEstimator<double> ref(options<double>());
    feed(est, d.sensor(0));
    feed(ref, d.sensor(0));
    const auto v = est.noise_variance();
    const auto vr = ref.noise_variance();
    ASSERT_TRUE(v.has_value() && vr.has_value());
    EXPECT_NEAR(std::sqrt(static_cast<double>(*v)), sigma, 0.05 * sigma) << "seed " << seed;
    EXPECT_NEAR(std::sqrt(static_cast<double>(*v)), std::sqrt(*vr), 0.03 * sigma)
        << "seed " << seed;
  }
}

TYPED_TEST(ConsistentTest, KnownNoiseVarianceIsUsedAsGiven) {
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(sphere(3000, 2, 2.0));
  ConsistentEstimator<S> given(options<S>(S(4)));
  ConsistentEstimator<S> estimated(options<S>());
  feed(given, d.sensor(0));
  feed(estimated, d.sensor(0));
  typename ConsistentEstimator<S>::Summary a, b;
  ASSERT_EQ(given.solve(a), Status::ok);
  ASSERT_EQ(estimated.solve(b), Status::ok);
  EXPECT_NEAR(static_cast<double>(a.noise_variance), 4.0, 4.0 * Tol<S>::rel);
  EXPECT_EQ(*given.noise_variance(), S(4));
  EXPECT_NEAR(static_cast<double>(b.noise_variance), 4.0, 0.4);
  // Both consistent: the two fits agree far better than either agrees with plain LS.
  ConsistentEstimator<S> ls(ConsistentEstimator<S>::Options::least_squares(S(kF)));
  feed(ls, d.sensor(0));
  const auto c = ls.calibration();
  ASSERT_TRUE(c.has_value());
  const Matrix3<S> R = d.truth.R_sensor(0).template cast<S>();
  EXPECT_LT(error_R(a.calibration.R, b.calibration.R), S(0.5) * error_R(c->R, R));
}

TYPED_TEST(ConsistentTest, RawUnitsAndOffsetsMapConsistently) {
  // The same data in other units (×1e-6, e.g. mG → a unit a million times larger) and
  // shifted by an offset: R unchanged, b and σ² follow the units, σ² scales by the square.
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(sphere(3000, 5, 2.0));
  const double k = 1e-6;
  const Eigen::Vector3d off(3e3, -2e3, 1e3);
  ConsistentEstimator<S> a(options<S>());
  typename ConsistentEstimator<S>::Options ob;
  ob.field_norm = static_cast<S>(kF * k);
  ConsistentEstimator<S> bk(ob);
  ConsistentEstimator<S> c(options<S>());
  for (const auto& m : d.sensor(0)) {
    ASSERT_EQ(a.add(m.template cast<S>()), Status::ok);
    ASSERT_EQ(bk.add((k * m).template cast<S>()), Status::ok);
    ASSERT_EQ(c.add((m + off).template cast<S>()), Status::ok);
  }
  typename ConsistentEstimator<S>::Summary sa, sb, sc;
  ASSERT_EQ(a.solve(sa), Status::ok);
  ASSERT_EQ(bk.solve(sb), Status::ok);
  ASSERT_EQ(c.solve(sc), Status::ok);
  const double tol = is_float<S> ? 2e-4 : 1e-9;
  EXPECT_LE(test::rel_err(sb.calibration.R, sa.calibration.R), tol);
  EXPECT_LE(test::rel_err(Vector3<S>(sb.calibration.b / S(k)), sa.calibration.b), tol);
  EXPECT_NEAR(static_cast<double>(sb.noise_variance) / (k * k),
              static_cast<double>(sa.noise_variance), is_float<S> ? 0.05 : 1e-6);
  EXPECT_LE(test::rel_err(sc.calibration.R, sa.calibration.R), tol);
  EXPECT_LE(test::rel_err(Vector3<S>(sc.calibration.b - off.cast<S>()), sa.calibration.b),
            is_float<S> ? 1e-3 : 1e-9);  // float: |b + off| ~ 3e3 loses digits
  EXPECT_NEAR(static_cast<double>(sc.noise_variance), static_cast<double>(sa.noise_variance),
              is_float<S> ? 0.05 : 1e-6);
}

template <class S, class T>
void check_merge(double tol, double sigma2_tol) {
  // Halves of the paper's run: yaw 0..180° and 180..360°, so their frames differ.
  const auto d = sim::generate<double, 1>(paper(3000, 9));
  const auto data = d.sensor(0);
  using Est = ConsistentEstimator<S, T>;
  Est one(options<S>()), first(options<S>()), second(options<S>());
  const std::size_t half = 1234;  // not a block or power-of-two boundary
  for (std::size_t k = 0; k < data.size(); ++k) {
    ASSERT_EQ(one.add(data[k].template cast<S>()), Status::ok);
    ASSERT_EQ((k < half ? first : second).add(data[k].template cast<S>()), Status::ok);
  }
  ASSERT_GT((first.centre() - second.centre()).norm(), S(100));
  ASSERT_NE(first.scale(), second.scale());
  Est merged = first;
  ASSERT_EQ(merged.merge(second), Status::ok);
  EXPECT_EQ(merged.count(), one.count());
  typename Est::Summary a, b;
  ASSERT_EQ(one.solve(a), Status::ok);
  ASSERT_EQ(merged.solve(b), Status::ok);
  // Each against the one pass solved in double: the rounding of a float solve (~3e-4 of R
  // here) is then not counted twice, as it is when two float solves are compared.
  ConsistentEstimator<S, double> ref(options<S>());
  for (const auto& m : data) ASSERT_EQ(ref.add(m.template cast<S>()), Status::ok);
  typename ConsistentEstimator<S, double>::Summary r;
  ASSERT_EQ(ref.solve(r), Status::ok);
  for (const auto* x : {&a, &b}) {
    EXPECT_LE(test::rel_err(x->calibration.R, r.calibration.R), tol)
        << (x == &a ? "one pass" : "merged");
    EXPECT_LE(test::rel_err(x->calibration.b, r.calibration.b), tol)
        << (x == &a ? "one pass" : "merged");
  }
  EXPECT_NEAR(static_cast<double>(b.noise_variance), static_cast<double>(a.noise_variance),
              sigma2_tol * static_cast<double>(a.noise_variance));
  // Merging in the other order, and into an empty estimator, gives the same.
  Est reversed = second;
  ASSERT_EQ(reversed.merge(first), Status::ok);
  const auto cr = reversed.calibration();
  ASSERT_TRUE(cr.has_value());
  EXPECT_LE(test::rel_err(cr->R, r.calibration.R), tol);
  Est empty(options<S>());
  ASSERT_EQ(empty.merge(one), Status::ok);
  ASSERT_EQ(empty.merge(Est(options<S>())), Status::ok);  // merging nothing is a no-op
  const auto ce = empty.calibration();
  ASSERT_TRUE(ce.has_value());
  EXPECT_EQ(ce->R, a.calibration.R);
}

TEST(ConsistentMerge, HalvesEqualOnePassDouble) { check_merge<double, double>(1e-9, 1e-9); }
// float: the merged and one-pass sums differ by rounding (~ε), and the float solve adds
// its own, which the paper's weak excitation (condition ~6e3) amplifies in R: measured
// 3.2e-4 and 3.0e-4 (R) against the double solve.
TEST(ConsistentMerge, HalvesEqualOnePassFloat) { check_merge<float, float>(5e-4, 2e-2); }
TEST(ConsistentMerge, HalvesEqualOnePassFloatSamplesDoubleSolve) {
  check_merge<float, double>(2e-4, 1e-3);
}

TEST(ConsistentMerge, FarApartFramesEqualOnePass) {
  // Frames forced far apart: one part fed in mG offset by 10⁴ radii would not be the same
  // data, so instead split the full sphere by octant: each part's frame sits at its own
  // cap, 0.5–1 radius from the ellipsoid centre, with a small spread.
  const auto d = sim::generate<double, 1>(sphere(4000, 6));
  const auto data = d.sensor(0);
  const Eigen::Vector3d b = d.truth.b_sensor(0);
  ConsistentEstimator<double> one(options<double>());
  std::vector<ConsistentEstimator<double>> parts(8, ConsistentEstimator<double>(options<double>()));
  for (const auto& m : data) {
    ASSERT_EQ(one.add(m), Status::ok);
    const Eigen::Vector3d r = m - b;
    const int oct = (r(0) > 0) + 2 * (r(1) > 0) + 4 * (r(2) > 0);
    ASSERT_EQ(parts[static_cast<std::size_t>(oct)].add(m), Status::ok);
  }
  ConsistentEstimator<double> merged(options<double>());
  for (const auto& p : parts) ASSERT_EQ(merged.merge(p), Status::ok);
  EXPECT_EQ(merged.count(), 4000u);
  ConsistentEstimator<double>::Summary a, c;
  ASSERT_EQ(one.solve(a), Status::ok);
  ASSERT_EQ(merged.solve(c), Status::ok);
  EXPECT_LE(test::rel_err(c.calibration.R, a.calibration.R), 1e-9);
  EXPECT_LE(test::rel_err(c.calibration.b, a.calibration.b), 1e-9);
  EXPECT_NEAR(c.noise_variance, a.noise_variance, 1e-6 * a.noise_variance);
}

TYPED_TEST(ConsistentTest, RefusalsSayWhy) {
  using S = TypeParam;
  using Est = ConsistentEstimator<S>;
  typename Est::Summary sol;
  const auto d = sim::generate<double, 1>(sphere(600, 1));
  const auto data = d.sensor(0);

  Est no_f;  // F not set: the options are refused, and with them every sample
  EXPECT_EQ(no_f.options_status(), Status::invalid_field_norm);
  EXPECT_EQ(no_f.add(data[0].template cast<S>()), Status::invalid_field_norm);
  EXPECT_EQ(no_f.count(), 0u);
  EXPECT_EQ(no_f.solve(sol), Status::invalid_field_norm);
  EXPECT_FALSE(no_f.calibration().has_value());
  EXPECT_FALSE(no_f.noise_variance().has_value());
  // σ² does not depend on F: any F gives the same estimate.
  Est f1(options<S>()), f2(options<S>());
  {
    auto o2 = options<S>();
    o2.field_norm *= S(7);
    f2 = Est(o2);
  }
  feed(f1, data);
  feed(f2, data);
  ASSERT_TRUE(f1.noise_variance().has_value());
  EXPECT_EQ(*f1.noise_variance(), *f2.noise_variance());

  Est few(options<S>());
  for (std::size_t k = 0; k < 9; ++k) ASSERT_EQ(few.add(data[k].template cast<S>()), Status::ok);
  EXPECT_EQ(few.solve(sol), Status::too_few_samples);
  EXPECT_EQ(Est(options<S>()).solve(sol), Status::too_few_samples);
  typename Est::Options omin = options<S>();
  omin.min_samples = 1000;
  Est more(omin);
  feed(more, data);
  EXPECT_EQ(more.solve(sol), Status::too_few_samples);

  Est same(options<S>());  // one point repeated: no ellipsoid
  for (int k = 0; k < 100; ++k) ASSERT_EQ(same.add(data[0].template cast<S>()), Status::ok);
  EXPECT_EQ(same.solve(sol), Status::singular);

  Est circle(options<S>());  // noise-free points on one circle: a one-parameter family fits
  for (int k = 0; k < 200; ++k) {
    const double a = 2 * 3.14159265358979 * k / 200.0;
    ASSERT_EQ(circle.add(Vector3<S>(S(100 + 400 * std::cos(a)), S(-50 + 400 * std::sin(a)), S(7))),
              Status::ok);
  }
  EXPECT_EQ(circle.solve(sol), Status::singular);

  Est huge(options<S>(S(1e5)));  // σ² given far above the data's spread: Ψ not PD
  feed(huge, data);
  EXPECT_EQ(huge.solve(sol), Status::not_positive_definite);

  Est neg(options<S>(S(-1)));
  EXPECT_EQ(neg.add(data[0].template cast<S>()), Status::invalid_argument);
  EXPECT_EQ(neg.solve(sol), Status::invalid_argument);
  EXPECT_FALSE(neg.noise_variance().has_value());
  Est nan(options<S>(std::numeric_limits<S>::quiet_NaN()));
  EXPECT_EQ(nan.add(data[0].template cast<S>()), Status::invalid_argument);
  EXPECT_EQ(nan.solve(sol), Status::invalid_argument);

  // A refused solve says why in the summary and leaves its calibration untouched.
  sol.calibration.b = Vector3<S>(S(1), S(2), S(3));
  EXPECT_EQ(same.solve(sol), Status::singular);
  EXPECT_EQ(sol.status, Status::singular);
  EXPECT_EQ(sol.calibration.b, Vector3<S>(S(1), S(2), S(3)));
  EXPECT_EQ(sol.count, same.count());
}

TYPED_TEST(ConsistentTest, RejectedSamplesLeaveStateUnchanged) {
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(sphere(300, 2));
  ConsistentEstimator<S> est(options<S>());
  feed(est, d.sensor(0));
  const auto before = est.moments();
  const S inf = std::numeric_limits<S>::infinity();
  EXPECT_EQ(est.add(Vector3<S>(std::numeric_limits<S>::quiet_NaN(), S(0), S(0))),
            Status::non_finite_sample);
  EXPECT_EQ(est.add(Vector3<S>(S(0), inf, S(0))), Status::non_finite_sample);
  const S big = std::numeric_limits<S>::max();
  EXPECT_EQ(est.add(Vector3<S>(-big, S(0), S(0))), Status::ok);  // far, but representable
  ConsistentEstimator<S> far(options<S>());
  ASSERT_EQ(far.add(Vector3<S>(-big, S(0), S(0))), Status::ok);
  const auto far_before = far.moments();
  EXPECT_EQ(far.add(Vector3<S>(big, S(0), S(0))), Status::out_of_range);  // m − c overflows
  const auto far_after = far.moments();
  EXPECT_EQ(far_after.count, far_before.count);
  EXPECT_TRUE((far_after.sums == far_before.sums).all());
  // The NaN/Inf refusals changed nothing in `est`.
  ConsistentEstimator<S> ref(options<S>());
  feed(ref, d.sensor(0));
  const auto r = ref.moments();
  EXPECT_EQ(before.count, r.count);
  EXPECT_TRUE((before.sums == r.sums).all());
}

TYPED_TEST(ConsistentTest, FarSampleWidensTheFrameWithoutOverflow) {
  // First sample near the origin fixes a tiny scale; the rest lie on a sphere of radius 10⁶:
  // u would reach 10⁹ (u⁴ = 10³⁶, overflowing float's sums), so the frame is widened.
  using S = TypeParam;
  typename ConsistentEstimator<S>::Options o;
  o.field_norm = S(1e6);
  ConsistentEstimator<S> est(o);
  const Vector3<S> b(S(2e5), S(-1e5), S(3e5));
  ASSERT_EQ(est.add(Vector3<S>(S(1e-3), S(1e-3), S(1e-3))), Status::ok);
  sim::NormalSampler rng(8);
  for (int k = 0; k < 5000; ++k) {
    const Vector3<S> u = test::random_unit(rng).cast<S>();
    ASSERT_EQ(est.add(Vector3<S>(b + S(1e6) * u)), Status::ok);
  }
  EXPECT_TRUE(est.moments().sums.allFinite());
  // The one stray point near the origin is an outlier; the fit is still close.
  const auto cal = est.calibration();
  ASSERT_TRUE(cal.has_value());
  EXPECT_LE(static_cast<double>(error_R(cal->R, Matrix3<S>(Matrix3<S>::Identity()))), 2e-3);
}

TYPED_TEST(ConsistentTest, ResetForgetsEverything) {
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(sphere(500, 3));
  ConsistentEstimator<S> est(options<S>());
  feed(est, d.sensor(0));
  const auto first = est.calibration();
  ASSERT_TRUE(first.has_value());
  est.reset();
  EXPECT_EQ(est.count(), 0u);
  typename ConsistentEstimator<S>::Summary sol;
  EXPECT_EQ(est.solve(sol), Status::too_few_samples);
  feed(est, d.sensor(0));
  const auto again = est.calibration();
  ASSERT_TRUE(again.has_value());
  EXPECT_EQ(again->R, first->R);
  EXPECT_EQ(again->b, first->b);
}

TYPED_TEST(ConsistentTest, ResidualsMatchTheirDefinitionAndNoiseModel) {
  using S = TypeParam;
  const auto d = sim::generate<double, 1>(sphere(3000, 4, 2.0));
  const auto data = d.sensor(0);
  ConsistentEstimator<S> est(options<S>());
  feed(est, data);
  typename ConsistentEstimator<S>::Summary sol;
  ASSERT_EQ(est.solve(sol), Status::ok);
  RunningStats<double> e2, z;
  for (const auto& m : data) {
    const Vector3<S> ms = m.template cast<S>();
    const double e = static_cast<double>(sol.residual(ms));
    const Eigen::Vector3d r =
        ms.template cast<double>() - sol.calibration.b.template cast<double>();
    const double F = static_cast<double>(sol.calibration.field_norm);
    const double e_ref = (r.dot(sol.calibration.R.template cast<double>() * r) - F * F) / (F * F);
    EXPECT_NEAR(e, e_ref, is_float<S> ? 1e-5 : 1e-12);
    e2.add(e * e);
    z.add(e / static_cast<double>(sol.residual_std(ms)));
  }
  // residual_rms comes from the moments; it must equal the RMS of residual() over the data.
  EXPECT_NEAR(static_cast<double>(sol.residual_rms), std::sqrt(e2.mean()),
              (is_float<S> ? 2e-2 : 1e-6) * std::sqrt(e2.mean()));
  // Standardized residuals of inliers are ~N(0, 1).
  EXPECT_NEAR(z.mean(), 0.0, 0.1);
  EXPECT_NEAR(z.std(), 1.0, 0.05);
}

}  // namespace
}  // namespace magarray
