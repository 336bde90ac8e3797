// The AKF's information form against its U-D form over many seeds (label long): the same
// x̂ to 1e-9 in double, the same gate decisions within the stated margin, forgetting.
#include <magarray/akf.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <vector>

namespace magarray {
namespace {

using test::Source;

template <class S>
using Filter = AdaptiveKalmanFilter<S>;

template <class S>
double rel_diff(const Vector9<S>& a, const Vector9<S>& b) {
  const Vector9<double> ad = a.template cast<double>(), bd = b.template cast<double>();
  return (ad - bd).norm() / bd.norm();
}

/// Largest relative difference of x̂' between the two forms, read every 100 samples from
/// sample 100 on, over the paper's runs of seeds 1..seeds; every sample accepted by both.
template <class S>
double largest_x_difference(Source src, std::uint64_t seeds, std::uint64_t M) {
  double worst = 0;
  for (std::uint64_t seed = 1; seed <= seeds; ++seed) {
    const auto run = test::paper_run<S>(seed, M, src);
    Filter<S> info(test::akf_options<S>(run.F, AkfForm::information));
    Filter<S> ud(test::akf_options<S>(run.F, AkfForm::ud));
    EXPECT_TRUE(info.information_form());
    EXPECT_FALSE(ud.information_form());
    for (std::size_t k = 0; k < run.samples.size(); ++k) {
      EXPECT_EQ(info.add(run.samples[k]), Status::ok) << seed << " " << k;
      EXPECT_EQ(ud.add(run.samples[k]), Status::ok) << seed << " " << k;
      if ((k + 1) % 100 == 0) {
        worst = std::max(worst, rel_diff(info.normalized_x(), ud.normalized_x()));
      }
    }
  }
  return worst;
}

// x̂ of the information form is the U-D form's x̂ to 1e-9 relative in double: the same
// ridge least-squares fit (docs/design.md §4.1.1), on seeds 1..50, single sensor and array.
TEST(AkfInformation, EqualsTheUdFormInDouble) {
  for (Source src : {Source::sensor1, Source::array}) {
    const double worst = largest_x_difference<double>(src, 50, 3000);
    std::printf("double, %s: largest relative difference of x̂ %.3g\n",
                src == Source::sensor1 ? "sensor #1" : "array", worst);
    EXPECT_LE(worst, 1e-9);
  }
}

// In float both forms round differently: the U-D recursion in float; the information form's
// monomials in float (their sums compensated) and its solve in double. The normal equations
// resolve the direction of the noise floor only to ε/σ² a sample (the U-D form to ε/σ), so
// the forms differ most early on the array, whose averaged noise is smallest. Measured over
// seeds 1..20: largest relative difference 6.7e-4 (sensor #1) and 1.4e-2 (array, below
// sample 1000; 0.38 of the posterior standard deviation), 1.4e-5 at sample 3000; the median
// e_R and e_b of both agree to three digits (AkfMonteCarlo). The bounds are 1.5x those.
TEST(AkfInformation, AgreesWithTheUdFormInFloat) {
  const double sensor1 = largest_x_difference<float>(Source::sensor1, 20, 3000);
  const double array = largest_x_difference<float>(Source::array, 20, 3000);
  std::printf("float: largest relative difference of x̂: sensor #1 %.3g, array %.3g\n", sensor1,
              array);
  EXPECT_LE(sensor1, 1e-3);
  EXPECT_LE(array, 2e-2);
}

/// Largest differences between the two forms under forgetting λ_f, read every 100 samples
/// from sample 500 on, over full-sphere runs of seeds 1..seeds, every sample accepted by both:
/// of x̂' relative, of x̂' in posterior standard deviations (the Mahalanobis distance under the
/// U-D form's P'), and of Λ' relative.
struct ForgettingDifferences {
  double x = 0, x_sigma = 0, lambda = 0;
};
template <class S>
ForgettingDifferences forgetting_differences(double lf, std::uint64_t seeds, std::uint64_t M) {
  ForgettingDifferences worst;
  for (std::uint64_t seed = 1; seed <= seeds; ++seed) {
    const auto run = test::scenario_run<S>(sim::full_sphere_params(M, seed), Source::sensor1);
    auto oi = test::akf_options<S>(run.F, AkfForm::information);
    auto ou = test::akf_options<S>(run.F, AkfForm::ud);
    oi.forgetting = ou.forgetting = static_cast<S>(lf);
    Filter<S> info(oi), ud(ou);
    for (std::size_t k = 0; k < run.samples.size(); ++k) {
      EXPECT_EQ(info.add(run.samples[k]), Status::ok) << seed << " " << k;
      EXPECT_EQ(ud.add(run.samples[k]), Status::ok) << seed << " " << k;
      if ((k + 1) % 100 == 0 && k + 1 >= 500) {
        const Vector9<S> xi = info.normalized_x(), xu = ud.normalized_x();
        worst.x = std::max(worst.x, rel_diff(xi, xu));
        const Vector9<double> d = (xi - xu).template cast<double>();
        const Eigen::LDLT<Matrix9<double>> P(ud.normalized_P().template cast<double>());
        worst.x_sigma = std::max(worst.x_sigma, std::sqrt(d.dot(P.solve(d))));
        const double li = static_cast<double>(info.normalized_lambda());
        const double lu = static_cast<double>(ud.normalized_lambda());
        worst.lambda = std::max(worst.lambda, std::abs(li - lu) / lu);
      }
    }
  }
  return worst;
}

template <class S>
void count_spike_refusals(double factor, double max_excursion, std::uint64_t seed,
                          std::uint64_t& info_refused, std::uint64_t& ud_refused,
                          std::uint64_t& spikes, std::uint64_t& samples) {
  const auto run = test::paper_run<S>(seed, 3000, Source::array);
  auto oi = test::akf_options<S>(run.F, AkfForm::information);
  auto ou = test::akf_options<S>(run.F, AkfForm::ud);
  oi.max_excursion = ou.max_excursion = static_cast<S>(max_excursion);
  Filter<S> info(oi), ud(ou);
  for (std::size_t k = 0; k < run.samples.size(); ++k) {
    const bool spike = k >= 50 && k % 100 == 50;
    const Vector3<S> m =
        spike ? Vector3<S>(static_cast<S>(factor) * run.samples[k]) : run.samples[k];
    (void)info.add(m);
    (void)ud.add(m);
    spikes += spike;
  }
  info_refused += info.rejections().total();
  ud_refused += ud.rejections().total();
  samples += run.samples.size();
}

// The gate of the information form passes a sample against an estimate refreshed every 64
// accepted samples (fewer early on), and refuses one only against the estimate of every
// sample accepted so far, as the per-sample gate does. On the paper's scenario with 1% spikes
// (every 100th sample from sample 50 on, seeds 1..20) its refusals equal the U-D form's or
// differ by at most 0.1% of the samples:
// - 100x spikes with the default excursion gate: both refuse every spike;
// - 100x spikes with the excursion gate off (the χ² gate alone), double only: while the
//   estimate is young its uncertainty lets a far spike through in both forms; in float, the
//   monomial sums of an accepted 100x spike swamp the clean samples' and the information form
//   then refuses clean samples (measured: 986 refusals against 533, 0.76% of the samples),
//   which is why the excursion gate is on by default (docs/akf.md, "Two forms");
// - 1.5x spikes, inside the excursion gate's reach: the χ² gate decides; both forms let the
//   same spikes through once accepted spikes have raised Λ.
template <class S>
class AkfInformationTyped : public ::testing::Test {};
TYPED_TEST_SUITE(AkfInformationTyped, test::Scalars);

TYPED_TEST(AkfInformationTyped, GateRefusesAsThePerSampleGate) {
  using S = TypeParam;
  struct Case {
    double factor, max_excursion;
    bool all_refused;
  };
  for (const Case c : {Case{100, 8, true}, Case{100, 0, false}, Case{1.5, 8, false}}) {
    if (c.max_excursion == 0 && sizeof(S) == 4) continue;  // see above
    std::uint64_t info = 0, ud = 0, spikes = 0, samples = 0;
    for (std::uint64_t seed = 1; seed <= 20; ++seed)
      count_spike_refusals<S>(c.factor, c.max_excursion, seed, info, ud, spikes, samples);
    const double diff = std::abs(static_cast<double>(info) - static_cast<double>(ud));
    std::printf(
        "%s, spikes %gx, max_excursion %g: %llu spikes in %llu samples; refused: "
        "information %llu, U-D %llu (difference %.3g%% of the samples)\n",
        sizeof(S) == 4 ? "float" : "double", c.factor, c.max_excursion,
        static_cast<unsigned long long>(spikes), static_cast<unsigned long long>(samples),
        static_cast<unsigned long long>(info), static_cast<unsigned long long>(ud),
        100.0 * diff / static_cast<double>(samples));
    EXPECT_LE(diff, 0.001 * static_cast<double>(samples));
    EXPECT_GT(info, spikes / 4);  // the gate is at work in both
    EXPECT_GT(ud, spikes / 4);
    if (c.all_refused) {
      EXPECT_GE(info, spikes);
      EXPECT_GE(ud, spikes);
    }
  }
}

// With gate_refresh = 1 the gate's estimate is current at every sample: the information form
// then decides every sample as the per-sample gate of the U-D form (a run with a 5x spike,
// the χ² gate's, every 50 samples). With the default 64 a stale estimate may let in a spike
// that a current one would refuse (a refusal is always made against a current one): over
// seeds 1..20 the decisions differ on at most 0.1% of the samples.
TYPED_TEST(AkfInformationTyped, RefusalsRestOnTheCurrentEstimate) {
  using S = TypeParam;
  for (const std::uint32_t refresh : {1u, 64u}) {
    std::uint64_t differ = 0, spikes = 0, samples = 0, refused = 0;
    for (std::uint64_t seed = 1; seed <= (refresh == 1 ? 5u : 20u); ++seed) {
      const auto run = test::paper_run<S>(seed, 3000, Source::array);
      auto oi = test::akf_options<S>(run.F, AkfForm::information);
      oi.gate_refresh = refresh;
      Filter<S> info(oi), ud(test::akf_options<S>(run.F, AkfForm::ud));
      for (std::size_t k = 0; k < run.samples.size(); ++k) {
        const bool spike = k >= 50 && k % 50 == 0;
        spikes += spike;
        const Vector3<S> m = spike ? Vector3<S>(S(5) * run.samples[k]) : run.samples[k];
        differ += info.add(m) != ud.add(m);
      }
      samples += run.samples.size();
      refused += info.rejections().outlier;
    }
    std::printf(
        "%s, gate_refresh %u: %llu decisions of %llu differ from the U-D form's "
        "(%llu spikes, %llu refused)\n",
        sizeof(S) == 4 ? "float" : "double", refresh, static_cast<unsigned long long>(differ),
        static_cast<unsigned long long>(samples), static_cast<unsigned long long>(spikes),
        static_cast<unsigned long long>(refused));
    if (refresh == 1) {
      EXPECT_EQ(differ, 0u);
    }
    EXPECT_LE(static_cast<double>(differ), 0.001 * static_cast<double>(samples)) << refresh;
    EXPECT_GT(refused, spikes * 3 / 4) << refresh;
  }
}

// Forgetting: the information form weighs sample j by λ_f^(k−j) and the prior by λ_f^(k−1),
// as the U-D form's P ← P/λ_f does, so x̂ is the same fit. Full-sphere runs of 12,000 samples,
// seeds 1..10; the weights' scale is renormalized every ln(2^16)/(1 − λ_f) samples, about ten
// times at λ_f = 0.99 and once at 0.999. Λ differs by the leverage memory that the closed-form
// ν leaves out (docs/design.md §4.1.1). Measured (λ_f = 0.99, 0.995, 0.999):
// - double: x̂ 1.2e-10, 2.8e-11, 1.2e-11 relative; Λ 7.4e-5, 2.3e-4, 1.5e-4;
// - float: x̂ 0.019, 0.0077, 0.0013 relative, at most 0.14 posterior standard deviations; Λ
//   0.028, 0.012, 0.0040. The float sums resolve a short memory's fit less finely than the
//   U-D recursion (0.003 standard deviations from double), as they do early in a run without
//   forgetting (AgreesWithTheUdFormInFloat). The bounds are about 1.5x the largest figures.
TYPED_TEST(AkfInformationTyped, ForgettingEqualsTheUdForm) {
  using S = TypeParam;
  const bool single = sizeof(S) == 4;
  for (const double lf : {0.99, 0.995, 0.999}) {
    const ForgettingDifferences d = forgetting_differences<S>(lf, 10, 12000);
    std::printf(
        "%s, forgetting %g: largest difference of x̂ %.3g relative, %.3g standard deviations; "
        "of Λ %.3g relative\n",
        single ? "float" : "double", lf, d.x, d.x_sigma, d.lambda);
    EXPECT_LE(d.x, single ? 0.03 : 2e-10) << lf;
    EXPECT_LE(d.x_sigma, single ? 0.2 : 1e-8) << lf;
    EXPECT_LE(d.lambda, single ? 0.04 : 4e-4) << lf;
  }
}

}  // namespace
}  // namespace magarray
