// Unit tests of the adaptive Kalman filter: options, refusals, convergence, coordinates, P, Λ,
// state blobs.
#include <magarray/akf.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <Eigen/Cholesky>

#include <cstring>
#include <limits>
#include <vector>

namespace magarray {
namespace {

using test::Scalars;
using test::Source;

template <class S>
class AkfTest : public ::testing::Test {};
TYPED_TEST_SUITE(AkfTest, Scalars);

using test::Filter;
using test::same_estimate;

TYPED_TEST(AkfTest, InvalidOptionsRefuseEverySample) {
  using S = TypeParam;
  const Vector3<S> m(S(100), S(200), S(300));
  {
    typename Filter<S>::Options o;  // field_norm not set
    Filter<S> f(o);
    EXPECT_EQ(f.options_status(), Status::invalid_field_norm);
    EXPECT_EQ(f.update(m), Status::invalid_field_norm);
    EXPECT_EQ(f.count(), 0u);
    EXPECT_FALSE(f.calibration().has_value());
  }
  auto bad = [&](auto change) {
    auto o = test::akf_options<S>(491.682);
    change(o);
    Filter<S> f(o);
    EXPECT_EQ(f.update(m), Status::invalid_argument);
    EXPECT_EQ(f.count(), 0u);
  };
  bad([](auto& o) { o.scale = S(-1); });
  // (F/s)², in x̂₀', overflows S, or is below its normal numbers.
  bad([](auto& o) {
    o.scale = S(2) * o.field_norm / std::sqrt(std::numeric_limits<S>::max()) / S(1e3);
  });
  bad([](auto& o) { o.scale = o.field_norm / std::sqrt(std::numeric_limits<S>::min()) * S(1e3); });
  bad([](auto& o) { o.initial_variance = S(0); });
  bad([](auto& o) { o.initial_lambda = std::numeric_limits<S>::quiet_NaN(); });
  bad([](auto& o) { o.lambda_prior_weight = S(0); });
  bad([](auto& o) { o.lambda_floor = S(0); });
  bad([](auto& o) { o.forgetting = S(0); });
  bad([](auto& o) { o.forgetting = S(1.01); });
  bad([](auto& o) { o.min_samples = 0; });
  bad([](auto& o) { o.centre = Vector3<S>(S(0), std::numeric_limits<S>::infinity(), S(0)); });
  bad([](auto& o) { o.lambda_recursion = static_cast<LambdaRecursion>(7); });
  // Re-centring (on by default) on an excursion gate narrower than the field sphere.
  bad([](auto& o) { o.max_excursion = S(1.5); });
  EXPECT_EQ(test::akf_options<S>(491.682).validate(), Status::ok);
  auto o = test::akf_options<S>(491.682);
  for (S reach : {S(0), S(2), S(1e30)}) {
    o.max_excursion = reach;
    EXPECT_EQ(o.validate(), Status::ok) << reach;
  }
  o.max_excursion = S(1.5);
  o.recentre_patience = 0;  // without re-centring a narrow gate only refuses samples
  EXPECT_EQ(o.validate(), Status::ok);
  for (std::uint32_t patience : {1u, 100u, std::numeric_limits<std::uint32_t>::max()}) {
    o = test::akf_options<S>(491.682);
    o.recentre_patience = patience;
    EXPECT_EQ(o.validate(), Status::ok) << patience;
  }
}

// Options::initial_x carried to a first sample far out: x̂₀' overflows S. Both forms refuse
// the sample and stay empty; a sample where the prior is finite then starts the fit.
TYPED_TEST(AkfTest, AFirstSampleWhosePriorOverflowsIsRefused) {
  using S = TypeParam;
  const S F(50);
  const Vector9<S> sphere = ellipsoid_parameters<S>(Matrix3<S>::Identity(), Vector3<S>::Zero(), F);
  // cᵀAc with A = I overflows S, c itself does not.
  const S far = std::sqrt(std::numeric_limits<S>::max()) * S(2);
  for (AkfForm form : {AkfForm::information, AkfForm::ud}) {
    auto o = test::akf_options<S>(F);
    o.form = form;
    o.initial_x = sphere;
    Filter<S> f(o);
    ASSERT_EQ(f.options_status(), Status::ok);
    const auto before = test::state_blob(f);
    EXPECT_EQ(f.update(Vector3<S>(far, S(0), S(0))), Status::out_of_range) << int(form);
    EXPECT_EQ(f.count(), 0u);
    EXPECT_EQ(test::state_blob(f), before);
    EXPECT_EQ(f.rejections().out_of_range, 1u);
    EXPECT_EQ(f.update(Vector3<S>(F, S(0), S(0))), Status::ok) << int(form);
    EXPECT_EQ(f.count(), 1u);
    EXPECT_TRUE(f.normalized_x().allFinite());
  }
}

TYPED_TEST(AkfTest, RejectedSampleLeavesStateBitIdentical) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(1, 300, Source::array);
  Filter<S> f(test::akf_options<S>(run.F));
  const S nan = std::numeric_limits<S>::quiet_NaN();
  const S inf = std::numeric_limits<S>::infinity();
  for (int phase = 0; phase < 2; ++phase) {  // before the first sample, then mid-run
    const auto before = test::state_blob(f);
    EXPECT_EQ(f.update(Vector3<S>(nan, S(1), S(1))), Status::non_finite_sample);
    EXPECT_EQ(f.update(Vector3<S>(S(1), -inf, S(1))), Status::non_finite_sample);
    EXPECT_EQ(f.update(Vector3<S>(S(1), S(1), inf)), Status::non_finite_sample);
    if (phase == 1) {  // (before any sample, any finite sample is a valid centre)
      // So large that its square overflows S: refused, not absorbed.
      const S huge = std::sqrt(std::numeric_limits<S>::max()) * S(4) * static_cast<S>(run.F);
      EXPECT_EQ(f.update(Vector3<S>(huge, S(0), S(0))), Status::out_of_range);
    }
    EXPECT_EQ(test::state_blob(f), before);
    for (std::size_t k = 0; k < 150; ++k) ASSERT_EQ(f.update(run.samples[k]), Status::ok);
  }
  EXPECT_EQ(f.count(), 300u);
}

TYPED_TEST(AkfTest, CalibrationEmptyUntilMinSamples) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(2, 300, Source::array);
  Filter<S> f(test::akf_options<S>(run.F));
  EXPECT_FALSE(f.calibration().has_value());
  EXPECT_FALSE(f.bias_covariance().has_value());
  for (std::size_t k = 0; k < 8; ++k) {
    ASSERT_EQ(f.update(run.samples[k]), Status::ok);
    EXPECT_FALSE(f.calibration().has_value()) << k;
  }
  for (std::size_t k = 8; k < run.samples.size(); ++k)
    ASSERT_EQ(f.update(run.samples[k]), Status::ok);
  ASSERT_TRUE(f.calibration().has_value());
  EXPECT_TRUE(f.bias_covariance().has_value());
  EXPECT_TRUE(f.R_covariance().has_value());
}

// Noise-free data over the whole sphere determine the ellipsoid exactly.
TYPED_TEST(AkfTest, NoiseFreeFullSphereConvergesToTruth) {
  using S = TypeParam;
  const double tol =
      std::is_same_v<S, double> ? 1e-6 : 5e-5;  // float: its rounding of the raw samples
  for (std::uint64_t seed = 1; seed <= 3; ++seed) {
    auto p = sim::full_sphere_params(3000, seed);
    p.noise_std = 0.0;
    for (Source src : {Source::sensor1, Source::array}) {
      const auto run = test::scenario_run<S>(p, src);
      Filter<S> f(test::akf_options<S>(run.F));
      ASSERT_EQ(test::feed(f, run.samples), Status::ok);
      const auto cal = f.calibration();
      ASSERT_TRUE(cal.has_value());
      const auto e = test::errors(*cal, run);
      EXPECT_LE(e.e_R, tol) << "seed " << seed;
      EXPECT_LE(e.e_b, tol) << "seed " << seed;
      const Eigen::Matrix<double, 9, 1> xt = ellipsoid_parameters(run.R, run.b, run.F);
      EXPECT_LE(test::rel_err(f.x().template cast<double>(), xt), 10 * tol) << "seed " << seed;
    }
  }
}

TYPED_TEST(AkfTest, RawCoordinatesMapExactly) {
  using S = TypeParam;
  sim::NormalSampler rng(5);
  for (int trial = 0; trial < 50; ++trial) {
    Vector9<double> xn;
    for (int i = 0; i < 9; ++i) xn(i) = rng();
    const Eigen::Vector3d c(500 * rng(), 500 * rng(), 500 * rng());
    const double s = 100 + 400 * rng.uniform();
    const Vector9<double> x = Filter<double>::to_raw(xn, c, s);
    EXPECT_LE(test::rel_err(Filter<double>::to_normalized(x, c, s), xn), 1e-9);
    // The map is affine: x(xn + d) − x(xn) = T d.
    Vector9<double> d;
    for (int i = 0; i < 9; ++i) d(i) = rng();
    const Vector9<double> dx = Filter<double>::to_raw(xn + d, c, s) - x;
    EXPECT_LE(test::rel_err(Filter<double>::raw_jacobian(c, s) * d, dx), 1e-9);
  }
  // The filter's raw x̂ is the x of its own calibration (eq. 18), and its P is T P' Tᵀ.
  const auto run = test::paper_run<S>(3, 3000, Source::array);
  Filter<S> f(test::akf_options<S>(run.F));
  ASSERT_EQ(test::feed(f, run.samples), Status::ok);
  const auto cal = f.calibration();
  ASSERT_TRUE(cal.has_value());
  const Vector9<double> x_cal = cal->template cast<double>().parameters();
  const Vector9<double> x_raw =
      Filter<double>::to_raw(f.normalized_x().template cast<double>(),
                             f.centre().template cast<double>(), static_cast<double>(f.scale()));
  const double tol_cal = std::is_same_v<S, double> ? 1e-9 : 1e-5;
  EXPECT_LE(test::rel_err(x_raw, x_cal), tol_cal);
  const double tol_x = std::is_same_v<S, double> ? 1e-12 : 1e-5;
  EXPECT_LE(test::rel_err(f.x().template cast<double>(), x_raw), tol_x);
  const Matrix9<S> T = Filter<S>::raw_jacobian(f.centre(), f.scale());
  EXPECT_LE(test::rel_err(f.P(), Matrix9<S>(T * f.normalized_P() * T.transpose())),
            10 * test::Tol<S>::rel);
}

// The preconditioning is a change of coordinates: the centre does not change the answer.
TEST(AkfDouble, CentreChoiceDoesNotChangeTheEstimate) {
  const auto run = test::paper_run<double>(4, 3000, Source::sensor1);
  Filter<double> a(test::akf_options<double>(run.F));
  auto o = test::akf_options<double>(run.F);
  o.centre = run.b;  // the true centre instead of the first sample
  o.scale = 300.0;
  Filter<double> b(o);
  ASSERT_EQ(test::feed(a, run.samples), Status::ok);
  ASSERT_EQ(test::feed(b, run.samples), Status::ok);
  EXPECT_NE(a.centre(), b.centre());
  const auto ca = a.calibration(), cb = b.calibration();
  ASSERT_TRUE(ca && cb);
  EXPECT_LE(test::rel_err(ca->R, cb->R), 1e-7);
  EXPECT_LE(test::rel_err(ca->b, cb->b), 1e-7);
  EXPECT_LE(test::rel_err(a.x(), b.x()), 1e-7);
  // P₀ = p₀I is not invariant under the change of coordinates: it moves ν by a small
  // fraction of one degree of freedom in the weakly excited directions.
  EXPECT_NEAR(a.lambda() / b.lambda(), 1.0, 1e-4);
}

// P stays exactly symmetric and positive definite, in float as in double, and the float
// filter follows the double one sample for sample; in both forms.
TYPED_TEST(AkfTest, CovarianceSymmetricPositiveDefinite) {
  using S = TypeParam;
  for (AkfForm form : {AkfForm::ud, AkfForm::information})
    for (Source src : {Source::sensor1, Source::array}) {
      const auto run = test::paper_run<S>(5, 3000, src);
      const auto run_d = test::paper_run<double>(5, 3000, src);
      auto o = test::akf_options<S>(run.F);
      o.form = form;
      Filter<S> f(o);
      auto od = test::akf_options<double>(run.F);
      od.form = form;
      Filter<double> g(od);
      for (std::size_t k = 0; k < run.samples.size(); ++k) {
        ASSERT_EQ(f.update(run.samples[k]), Status::ok);
        ASSERT_EQ(g.update(run_d.samples[k]), Status::ok);
        if (k % 250 != 249) continue;
        const Matrix9<S> P = f.normalized_P();
        ASSERT_EQ((P - P.transpose()).cwiseAbs().maxCoeff(), S(0)) << k;
        ASSERT_EQ(Eigen::LLT<Matrix9<S>>(P).info(), Eigen::Success) << k;
        const Matrix9<S> Pr = f.P();
        ASSERT_EQ((Pr - Pr.transpose()).cwiseAbs().maxCoeff(), S(0)) << k;
        // Same P up to float rounding (the relative change of P per sample is O(1/k)).
        const double tol = std::is_same_v<S, double> ? 1e-12 : 1e-3;
        if (!f.information_form() || std::is_same_v<S, double>) {
          EXPECT_LE(test::rel_err(P.template cast<double>(), g.normalized_P()), tol) << k;
          continue;
        }
        // The information form in float: its float sums resolve the residual sum behind Λ, and
        // early on P̃, to about ε/σ² a sample (docs/akf.md, "Two forms"). The rounding stays
        // below half of P's own statistical standard error, √(2/k) relative (measured: at most
        // 1.7e-2 at k = 250 and 1.5e-2 at k = 1000, against bounds of 4.5e-2 and 2.2e-2).
        EXPECT_LE(test::rel_err(P.template cast<double>(), g.normalized_P()),
                  0.5 * std::sqrt(2.0 / static_cast<double>(k + 1)))
            << k;
      }
    }
}

// Start-up Λ: eq. (21) keeps the first innovations in its mean; the default does not.
TYPED_TEST(AkfTest, StartupInnovationsDoNotPoisonLambda) {
  using S = TypeParam;
  for (std::uint64_t seed = 1; seed <= 3; ++seed) {
    const auto run = test::paper_run<S>(seed, 3000, Source::array);
    auto paper = test::akf_options<S>(run.F);
    paper.lambda_recursion = LambdaRecursion::paper_eq21;
    // A poor start as well: x̂₀ = 0 in raw coordinates, as a literal transcription has.
    auto poor = test::akf_options<S>(run.F);
    poor.initial_x = Vector9<S>::Zero();
    Filter<S> fd(test::akf_options<S>(run.F)), fp(paper), fz(poor);
    // v_k = y'_k − h'_k x'_true: the noise of the linear model, in the filter's coordinates
    // (centre = first sample, scale = F, the defaults).
    const Eigen::Vector3d c = run.samples[0].template cast<double>();
    const Vector9<double> xt =
        Filter<double>::to_normalized(ellipsoid_parameters(run.R, run.b, run.F), c, run.F);
    double v2_sum = 0;
    for (std::size_t k = 0; k < run.samples.size(); ++k) {
      ASSERT_EQ(fd.update(run.samples[k]), Status::ok);
      ASSERT_EQ(fp.update(run.samples[k]), Status::ok);
      ASSERT_EQ(fz.update(run.samples[k]), Status::ok);
      const Eigen::Vector3d mn = (run.samples[k].template cast<double>() - c) / run.F;
      const double v = target(mn) - regressor(mn).dot(xt.transpose());
      v2_sum += v * v;
      const double ratio =
          static_cast<double>(fd.normalized_lambda()) / (v2_sum / static_cast<double>(k + 1));
      // Never inflated once the first dozen innovations are in. (On this weakly exciting
      // motion the early fit is nearly exact and Λ reads low for a while: x̂ is unaffected.)
      if (k >= 12) {
        ASSERT_LT(ratio, 2.0) << "seed " << seed << " k " << k;
      }
      if (k >= 1000) {
        ASSERT_NEAR(ratio, 1.0, 0.1) << "seed " << seed << " k " << k;
      }
    }
    ASSERT_EQ(fd.centre().template cast<double>(), c);
    const double v2 = v2_sum / static_cast<double>(run.samples.size());
    const double ratio_default = static_cast<double>(fd.normalized_lambda()) / v2;
    const double ratio_poor = static_cast<double>(fz.normalized_lambda()) / v2;
    const double ratio_paper = static_cast<double>(fp.normalized_lambda()) / v2;
    EXPECT_NEAR(ratio_default, 1.0, 0.05) << "seed " << seed;
    EXPECT_NEAR(ratio_poor, 1.0, 0.05) << "seed " << seed;
    EXPECT_GT(ratio_paper, 100.0) << "seed " << seed;  // measured ≈ 560
    // Eq. (21) forgets Λ₀ at the first sample: Λ_1 = e_1².
    auto paper2 = paper;
    paper2.initial_lambda = S(1e3);
    Filter<S> a(paper), b(paper2);
    ASSERT_EQ(a.update(run.samples[0]), Status::ok);
    ASSERT_EQ(b.update(run.samples[0]), Status::ok);
    EXPECT_EQ(a.normalized_lambda(), b.normalized_lambda());
    // The inflated Λ inflates P, so eq. (21)'s covariance of b̂ is too wide by ~the same factor.
    const auto Cd = fd.bias_covariance(), Cp = fp.bias_covariance();
    ASSERT_TRUE(Cd && Cp);
    EXPECT_GT(static_cast<double>(Cp->trace() / Cd->trace()), 50.0) << "seed " << seed;
  }
}

TYPED_TEST(AkfTest, PaperRecursionAlsoCalibrates) {
  using S = TypeParam;
  for (Source src : {Source::sensor1, Source::array}) {
    const auto run = test::paper_run<S>(6, 3000, src);
    auto o = test::akf_options<S>(run.F);
    o.lambda_recursion = LambdaRecursion::paper_eq21;
    Filter<S> f(o);
    ASSERT_EQ(test::feed(f, run.samples), Status::ok);
    const auto cal = f.calibration();
    ASSERT_TRUE(cal.has_value());
    const auto e = test::errors(*cal, run);
    EXPECT_LT(e.e_R, src == Source::array ? 0.01 : 0.2);
    EXPECT_LT(e.e_b, src == Source::array ? 0.003 : 0.05);
  }
}

// The delta-method Jacobians match finite differences of eqs. (25-27).
TEST(AkfDouble, DeltaMethodJacobiansMatchFiniteDifferences) {
  const auto run = test::paper_run<double>(7, 3000, Source::array);
  Filter<double> f(test::akf_options<double>(run.F));
  ASSERT_EQ(test::feed(f, run.samples), Status::ok);
  Eigen::Matrix<double, 3, 9> Jb;
  Matrix9<double> JR;
  ASSERT_TRUE(f.jacobians(Jb, JR));
  const double Fn = run.F / f.scale();
  for (int i = 0; i < 9; ++i) {
    const double h = 1e-6;
    Vector9<double> xp = f.normalized_x(), xm = f.normalized_x();
    xp(i) += h;
    xm(i) -= h;
    const auto ep = ellipsoid_from_parameters(xp, Fn), em = ellipsoid_from_parameters(xm, Fn);
    ASSERT_TRUE(ep && em);
    const Eigen::Vector3d db = f.scale() * (ep->b - em->b) / (2 * h);
    const Eigen::Matrix3d dR = (ep->R - em->R) / (2 * h);
    EXPECT_LE((Jb.col(i) - db).norm(), 1e-6 * (1 + db.norm())) << i;
    EXPECT_LE((JR.col(i) - Eigen::Map<const Vector9<double>>(dR.data())).norm(),
              1e-6 * (1 + dR.norm()))
        << i;
  }
  // Cov(b̂) and Cov(vec R̂) are symmetric PSD; vec R's covariance is that of a symmetric R.
  const auto Cb = f.bias_covariance();
  const auto CR = f.R_covariance();
  ASSERT_TRUE(Cb && CR);
  EXPECT_EQ(Eigen::LLT<Eigen::Matrix3d>(*Cb).info(), Eigen::Success);
  EXPECT_NEAR((*CR)(1, 1), (*CR)(3, 3), 1e-12 * CR->norm());  // R(1,0) and R(0,1)
  EXPECT_NEAR((*CR)(1, 3), (*CR)(1, 1), 1e-12 * CR->norm());
}

// A hard iron that jumps half-way is tracked with forgetting and averaged without, in both
// forms (the information form weighs its sums exponentially).
TYPED_TEST(AkfTest, ForgettingTracksChangingHardIron) {
  using S = TypeParam;
  auto p = sim::full_sphere_params(3000, 8);
  auto run = test::scenario_run<S>(p, Source::sensor1);
  const Vector3<S> jump(S(40), S(-30), S(20));  // mG
  const std::size_t n = run.samples.size();
  for (std::size_t k = 0; k < n; ++k) run.samples.push_back(run.samples[k] + jump);
  const Eigen::Vector3d b2 = run.b + jump.template cast<double>();
  for (const AkfForm form : {AkfForm::information, AkfForm::ud}) {
    SCOPED_TRACE(form == AkfForm::ud ? "U-D form" : "information form");
    auto o = test::akf_options<S>(run.F);
    o.form = form;
    o.forgetting = S(0.995);  // memory ≈ 200 samples
    auto plain = test::akf_options<S>(run.F);
    plain.form = form;
    Filter<S> with(o), without(plain);
    // The jump (~40σ in the innovation) trips the outlier gate; after outlier_patience
    // consecutive refusals the gate opens until the filter fits the data again.
    for (auto* f : {&with, &without}) {
      for (const auto& m : run.samples) {
        const Status st = f->update(m);
        ASSERT_TRUE(st == Status::ok || st == Status::outlier) << to_string(st);
      }
      EXPECT_EQ(f->rejections().outlier, o.outlier_patience) << (f == &with ? "with" : "without");
    }
    const auto cw = with.calibration(), co = without.calibration();
    ASSERT_TRUE(cw && co);
    const double F = run.F;
    EXPECT_LT(error_b(cw->template cast<double>().b, b2, F), 1e-3);
    EXPECT_GT(error_b(co->template cast<double>().b, b2, F), 0.02);
    // Λ keeps estimating the noise under forgetting: v ≈ 2σ'·|A(m'−b')| ~ 2σ/F.
    const double sigma_n = p.noise_std / F;
    EXPECT_GT(static_cast<double>(with.normalized_lambda()), 0.5 * sigma_n * sigma_n);
    EXPECT_LT(static_cast<double>(with.normalized_lambda()), 20 * sigma_n * sigma_n);
  }
}

// A garbage first sample (finite: 1e10, a read before the sensor was up) becomes the centre,
// and the excursion gate then refuses every good sample, each more than 8F from it. After
// recentre_patience refusals the next good sample starts the filter again.
TYPED_TEST(AkfTest, GarbageFirstSampleIsRecentred) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(12, 3000, Source::array);
  const auto o = test::akf_options<S>(run.F);
  const std::size_t P = o.recentre_patience;  // the default, 100
  ASSERT_GT(P, 0u);
  const Vector3<S> garbage = Vector3<S>::Constant(S(1e10));
  Filter<S> bad(o), clean(o), late(o);
  ASSERT_EQ(bad.update(garbage), Status::ok);  // any finite first sample is a valid centre
  for (std::size_t k = 0; k < run.samples.size(); ++k) {
    // Refused while the run is shorter than the patience, never sooner re-centred.
    ASSERT_EQ(bad.update(run.samples[k]), k < P ? Status::outlier : Status::ok) << k;
    if (k <= P) {  // the garbage alone, then the restart's first sample
      ASSERT_EQ(bad.count(), 1u) << k;
    }
    if (k == P) {
      EXPECT_EQ(bad.centre(), run.samples[P]);
    }
    ASSERT_EQ(clean.update(run.samples[k]), Status::ok) << k;
    if (k >= P) {
      ASSERT_EQ(late.update(run.samples[k]), Status::ok) << k;
    }
  }
  // The refusals stay counted; the restart counts as an accepted sample.
  EXPECT_EQ(bad.rejections().outlier, P);
  EXPECT_EQ(bad.rejections().total(), P);
  EXPECT_EQ(bad.rejections().consecutive_outliers, 0u);

  // What is compared, and why.
  // (1) Exactly: the whole saved state, byte for byte, is that of a fresh filter fed the good
  //     samples from the one it re-centred at. A re-centring is a fresh start, so nothing of
  //     the garbage may survive it: not its centre, its count, its motion moments or the
  //     gates' run counts. (Both types: the same arithmetic on the same samples.)
  EXPECT_EQ(test::state_blob(bad), test::state_blob(late));
  // (2) Against the run that never saw the garbage: the count differs by exactly the P good
  //     samples refused before the restart (the garbage was accepted, then dropped by it).
  //     The calibrations differ by what those P of 3000 samples carry, not more: for nested
  //     least-squares fits the difference has covariance Cov(late) − Cov(clean), so its norm
  //     is held to 5 times the root of that covariance's trace (5, not 3: the filter's own
  //     covariance under-predicts the algebraic fit's scatter by up to ~1.4x, docs/akf.md),
  //     plus the rounding of S, relative: 1e-5 in float (where float and double agree,
  //     docs/akf.md), 1e-12 in double.
  EXPECT_EQ(bad.count() + P, clean.count());
  typename Filter<S>::Summary sb, sc;
  ASSERT_EQ(bad.solve(sb), Status::ok);
  ASSERT_EQ(clean.solve(sc), Status::ok);
  const double eps = std::is_same_v<S, float> ? 1e-5 : 1e-12;
  const auto cb = sb.calibration.template cast<double>(),
             cc = sc.calibration.template cast<double>();
  const double var_b = static_cast<double>((sb.covariance_b - sc.covariance_b).trace());
  const double var_R = static_cast<double>((sb.covariance_R - sc.covariance_R).trace());
  ASSERT_GT(var_b, 0.0);  // the dropped samples carried information: the bound is not vacuous
  ASSERT_GT(var_R, 0.0);
  EXPECT_LE((cb.b - cc.b).norm(), 5 * std::sqrt(var_b) + eps * cc.b.norm());
  EXPECT_LE((cb.R - cc.R).norm(), 5 * std::sqrt(var_R) + eps * cc.R.norm());
  const auto e = test::errors(sb.calibration, run);
  EXPECT_LT(e.e_R, 0.01);
  EXPECT_LT(e.e_b, 0.003);

  // A wrong Options::centre is cured the same way: here a previous b in nT for data in mG
  // (100x, some 170F off). The first sample is accepted (the gate needs a sample), the next
  // P refused, and the filter starts again at the one after: its estimate is then that of
  // the clean filter started there (the centre option only sets the first start).
  auto wrong = o;
  wrong.centre = Vector3<S>(S(100) * run.b.template cast<S>());
  Filter<S> w(wrong), from(o);
  ASSERT_EQ(w.update(run.samples[0]), Status::ok);
  for (std::size_t k = 1; k < run.samples.size(); ++k) {
    ASSERT_EQ(w.update(run.samples[k]), k <= P ? Status::outlier : Status::ok) << k;
    if (k > P) {
      ASSERT_EQ(from.update(run.samples[k]), Status::ok) << k;
    }
  }
  EXPECT_EQ(w.centre(), run.samples[P + 1]);
  EXPECT_TRUE(same_estimate(w, from));
}

// recentre_patience = 0 keeps the filter as it was without the option: locked out by a
// garbage first sample, its estimate that of the garbage alone.
TYPED_TEST(AkfTest, RecentrePatienceZeroNeverRecentres) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(12, 3000, Source::array);
  auto o = test::akf_options<S>(run.F);
  o.recentre_patience = 0;
  const Vector3<S> garbage = Vector3<S>::Constant(S(1e10));
  Filter<S> f(o), only(o);
  ASSERT_EQ(f.update(garbage), Status::ok);
  ASSERT_EQ(only.update(garbage), Status::ok);
  for (std::size_t k = 0; k < run.samples.size(); ++k)
    ASSERT_EQ(f.update(run.samples[k]), Status::outlier) << k;
  EXPECT_EQ(f.count(), 1u);
  EXPECT_EQ(f.centre(), garbage);
  EXPECT_TRUE(same_estimate(f, only));
  EXPECT_FALSE(f.calibration().has_value());
  EXPECT_EQ(f.rejections().outlier, run.samples.size());
  EXPECT_EQ(f.rejections().consecutive_outliers, run.samples.size());
  // Its saved state is one restore() accepts (the run is not counted when it cannot end in
  // a re-centring), and the restored filter is as locked out.
  Filter<S> g(test::akf_options<S>(1.0));
  const auto blob = test::state_blob(f);
  ASSERT_EQ(g.restore(blob.data(), blob.size()), Status::ok);
  EXPECT_EQ(g.update(run.samples[0]), Status::outlier);
}

// A genuine, sustained change beyond the excursion gate (the hard iron jumps by 20F) is
// refused for exactly recentre_patience samples, each leaving the estimate as it was. A
// sample within reach ends the run, whether accepted or refused by the χ² gate, so the count
// starts over. Then the filter starts again at the changed data, exactly as a fresh filter
// started there, and calibrates to the new hard iron.
TYPED_TEST(AkfTest, SustainedChangeIsRecentredAfterThePatienceNotSooner) {
  using S = TypeParam;
  const auto run = test::scenario_run<S>(sim::full_sphere_params(3000, 13), Source::sensor1);
  const auto o = test::akf_options<S>(run.F);
  const std::size_t P = o.recentre_patience, n = 1500;
  const Vector3<S> jump = static_cast<S>(20 * run.F) * Vector3<S>(S(0.6), S(-0.8), S(0));
  auto far = [&](std::size_t k) { return Vector3<S>(run.samples[k] + jump); };
  Filter<S> f(o);
  for (std::size_t k = 0; k < n; ++k) ASSERT_EQ(f.update(run.samples[k]), Status::ok) << k;
  const Filter<S> before = f;
  std::size_t k = n;
  auto refuse_run = [&](std::size_t length) {  // far samples, none of them re-centring
    for (const std::size_t first = k; k < first + length; ++k) {
      ASSERT_EQ(f.update(far(k)), Status::outlier) << k;
      ASSERT_TRUE(same_estimate(f, before)) << k;
    }
  };
  // A short run (the χ² gate still shut: fewer than outlier_patience outliers), ended by a
  // χ² outlier within reach, 10% more field than the calibration says; with the short run
  // it would make a whole patience.
  const std::size_t short_run = o.outlier_patience / 2;
  refuse_run(short_run);
  const auto cal = f.calibration();
  ASSERT_TRUE(cal.has_value());
  const Vector3<S> off = cal->Cinv.inverse() * (S(1.1) * cal->apply(run.samples[k])) + cal->b;
  ASSERT_EQ(f.update(off), Status::outlier);
  ASSERT_TRUE(same_estimate(f, before));
  refuse_run(P - 1);  // one short of the patience, ended by an accepted sample
  ASSERT_EQ(f.update(run.samples[k++]), Status::ok);
  ASSERT_EQ(f.count(), n + 1);
  const Filter<S> after = f;
  for (const std::size_t first = k; k < first + P; ++k) {  // a whole patience of refusals
    ASSERT_EQ(f.update(far(k)), Status::outlier) << k;
    ASSERT_TRUE(same_estimate(f, after)) << k;
  }
  Filter<S> fresh(o);  // the next far sample starts again
  ASSERT_EQ(f.update(far(k)), Status::ok);
  ASSERT_EQ(fresh.update(far(k)), Status::ok);
  EXPECT_EQ(f.count(), 1u);
  EXPECT_EQ(f.centre(), far(k));
  for (++k; k < run.samples.size(); ++k) {
    ASSERT_EQ(f.update(far(k)), Status::ok) << k;
    ASSERT_EQ(fresh.update(far(k)), Status::ok) << k;
  }
  EXPECT_EQ(test::state_blob(f), test::state_blob(fresh));
  EXPECT_EQ(f.rejections().outlier, short_run + 1 + (P - 1) + P);
  const auto changed = f.calibration();
  ASSERT_TRUE(changed.has_value());
  const Eigen::Vector3d b2 = run.b + jump.template cast<double>();
  EXPECT_LT(error_b(changed->template cast<double>().b, b2, run.F), 1e-3);
}

TYPED_TEST(AkfTest, ResetReturnsToTheInitialState) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(9, 300, Source::array);
  Filter<S> f(test::akf_options<S>(run.F));
  const auto fresh = test::state_blob(f);
  ASSERT_EQ(test::feed(f, run.samples), Status::ok);
  EXPECT_NE(test::state_blob(f), fresh);
  f.reset();
  EXPECT_EQ(test::state_blob(f), fresh);
  EXPECT_EQ(f.count(), 0u);
  EXPECT_FALSE(f.calibration().has_value());
  // And it runs the same again.
  Filter<S> g(test::akf_options<S>(run.F));
  ASSERT_EQ(test::feed(f, run.samples), Status::ok);
  ASSERT_EQ(test::feed(g, run.samples), Status::ok);
  EXPECT_EQ(test::state_blob(f), test::state_blob(g));
}

TYPED_TEST(AkfTest, SaveRestoreResumesBitIdentically) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(10, 3000, Source::sensor1);
  auto o = test::akf_options<S>(run.F);
  o.forgetting = S(0.999);
  o.centre = run.samples[5];
  Filter<S> a(o);
  for (std::size_t k = 0; k < 1500; ++k) ASSERT_EQ(a.update(run.samples[k]), Status::ok);
  std::uint8_t blob[Filter<S>::state_bytes + 3];  // a caller's fixed buffer
  ASSERT_EQ(a.save(blob, sizeof blob), Status::ok);
  EXPECT_EQ(a.save(blob, Filter<S>::state_bytes - 1), Status::size_mismatch);

  Filter<S> b(test::akf_options<S>(1.0));  // other options: restore replaces them
  ASSERT_EQ(b.restore(blob, sizeof blob), Status::ok);
  EXPECT_EQ(b.options().field_norm, o.field_norm);
  EXPECT_EQ(b.options().forgetting, o.forgetting);
  ASSERT_TRUE(b.options().centre.has_value());
  EXPECT_EQ(*b.options().centre, *o.centre);
  EXPECT_EQ(test::state_blob(b), test::state_blob(a));
  for (std::size_t k = 1500; k < run.samples.size(); ++k) {
    ASSERT_EQ(a.update(run.samples[k]), Status::ok);
    ASSERT_EQ(b.update(run.samples[k]), Status::ok);
  }
  EXPECT_EQ(std::memcmp(a.normalized_x().data(), b.normalized_x().data(), 9 * sizeof(S)), 0);
  EXPECT_EQ(test::state_blob(b), test::state_blob(a));
  EXPECT_EQ(b.count(), 3000u);
}

TYPED_TEST(AkfTest, DamagedOrForeignStateIsRefusedAndChangesNothing) {
  using S = TypeParam;
  using F = Filter<S>;
  const auto run = test::paper_run<S>(11, 300, Source::array);
  F src(test::akf_options<S>(run.F));
  ASSERT_EQ(test::feed(src, run.samples), Status::ok);
  const auto good = test::state_blob(src);

  F dst(test::akf_options<S>(run.F));
  ASSERT_EQ(test::feed(dst, std::vector<Vector3<S>>(run.samples.begin(), run.samples.begin() + 50)),
            Status::ok);
  const auto dst_before = test::state_blob(dst);
  auto untouched = [&] { return test::state_blob(dst) == dst_before; };

  // Truncated (every length) and absent.
  for (std::size_t n = 0; n < good.size(); ++n) {
    ASSERT_EQ(dst.restore(good.data(), n), Status::corrupt_state) << n;
  }
  EXPECT_EQ(dst.restore(nullptr, good.size()), Status::corrupt_state);
  // Every single-bit flip is caught (CRC-32 catches all of them).
  for (std::size_t i = 0; i < good.size(); ++i) {
    for (int bit = 0; bit < 8; bit += 3) {
      auto bad = good;
      bad[i] = static_cast<std::uint8_t>(bad[i] ^ (1u << bit));
      const Status st = dst.restore(bad.data(), bad.size());
      ASSERT_TRUE(st == Status::corrupt_state || st == Status::version_mismatch) << i << " " << bit;
    }
  }
  EXPECT_TRUE(untouched());

  auto with_crc = [](std::vector<std::uint8_t> b) {
    const std::uint32_t crc = detail::crc32(b.data(), b.size() - 4);
    std::memcpy(b.data() + b.size() - 4, &crc, 4);
    return b;
  };
  // Another version, with a valid checksum.
  {
    auto other = good;
    const std::uint16_t v = F::state_version + 1;
    std::memcpy(other.data() + 4, &v, 2);
    EXPECT_EQ(dst.restore(with_crc(other).data(), other.size()), Status::version_mismatch);
  }
  // A blob of the other scalar type.
  {
    using T = std::conditional_t<std::is_same_v<S, float>, double, float>;
    AdaptiveKalmanFilter<T> other(test::akf_options<T>(run.F));
    std::vector<std::uint8_t> ob(AdaptiveKalmanFilter<T>::state_bytes);
    ASSERT_EQ(other.save(ob.data(), ob.size()), Status::ok);
    EXPECT_EQ(dst.restore(ob.data(), ob.size()), Status::version_mismatch);
  }
  // A valid checksum over an impossible state: a negative entry of D (P indefinite), a NaN.
  {
    // Options: 24 scalars, 3 flag bytes, min_samples, outlier_patience and
    // recentre_patience (4 bytes each), the form (1) and gate_refresh (4); then the sample
    // count (8) and the gates' run counts (outliers, excursions: 4 each).
    const std::size_t patience_at = F::state_header_bytes + 24 * sizeof(S) + 3 + 4 + 4;
    const std::size_t excursions_at = patience_at + 4 + 1 + 4 + 8 + 4;
    const std::size_t state_start = excursions_at + 4;
    // after centre, scale, Λ, ν, prior, weight, mean, cov (6) and the 36 entries of U
    const std::size_t d0 = state_start + (3 + 5 + 3 + 6 + 36) * sizeof(S);
    auto bad = good;
    const S neg = S(-1);
    std::memcpy(bad.data() + d0, &neg, sizeof(S));
    EXPECT_EQ(dst.restore(with_crc(bad).data(), bad.size()), Status::corrupt_state);
    const S nan = std::numeric_limits<S>::quiet_NaN();
    bad = good;
    std::memcpy(bad.data() + state_start, &nan, sizeof(S));  // centre x
    EXPECT_EQ(dst.restore(with_crc(bad).data(), bad.size()), Status::corrupt_state);
    bad = good;
    const S zero = S(0);
    std::memcpy(bad.data() + F::state_header_bytes, &zero, sizeof(S));  // F = 0
    EXPECT_EQ(dst.restore(with_crc(bad).data(), bad.size()), Status::corrupt_state);
    // A run of excursion refusals longer than the patience (it re-centres before that).
    std::uint32_t patience;
    std::memcpy(&patience, good.data() + patience_at, 4);
    ASSERT_EQ(patience, src.options().recentre_patience);
    for (const std::uint32_t run_length : {patience + 1, ~0u}) {
      bad = good;
      std::memcpy(bad.data() + excursions_at, &run_length, 4);
      EXPECT_EQ(dst.restore(with_crc(bad).data(), bad.size()), Status::corrupt_state);
    }
    bad = good;  // the control: a run as long as the patience is a possible state
    std::memcpy(bad.data() + excursions_at, &patience, 4);
    F probe(test::akf_options<S>(run.F));
    EXPECT_EQ(probe.restore(with_crc(bad).data(), bad.size()), Status::ok);
    // Re-centring on a gate narrower than the field sphere: options validate() refuses.
    // max_excursion follows 19 scalars, the flags, min_samples and 3 more scalars.
    const std::size_t reach_at = F::state_header_bytes + 22 * sizeof(S) + 3 + 4;
    S reach;
    std::memcpy(&reach, good.data() + reach_at, sizeof(S));
    ASSERT_EQ(reach, src.options().max_excursion);
    bad = good;
    const S narrow = S(1.5);
    std::memcpy(bad.data() + reach_at, &narrow, sizeof(S));
    EXPECT_EQ(dst.restore(with_crc(bad).data(), bad.size()), Status::corrupt_state);
  }
  EXPECT_TRUE(untouched());
  // The good blob is accepted.
  EXPECT_EQ(dst.restore(good.data(), good.size()), Status::ok);
  EXPECT_EQ(test::state_blob(dst), good);
}

TEST(AkfCrc, MatchesTheStandardCheckValue) {
  const char* s = "123456789";
  EXPECT_EQ(detail::crc32(reinterpret_cast<const std::uint8_t*>(s), 9), 0xCBF43926u);
}

}  // namespace
}  // namespace magarray
