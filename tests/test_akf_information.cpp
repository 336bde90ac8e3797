// The AKF's information form (AkfForm::information) against its U-D form: Λ and P, a
// refusal that changes nothing, restore, old blobs, the path each option selects. The
// comparisons over many seeds are in test_akf_information_mc.cpp (label long).
#include <magarray/akf.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <cstdint>
#include <cstring>
#include <vector>

namespace magarray {
namespace {

using test::Source;

using test::Filter;

// Λ and P follow from the same sums (the noise-variance recursion in closed form): they
// match the U-D form's to rounding in double.
TEST(AkfInformation, LambdaAndPMatchTheUdForm) {
  const auto run = test::paper_run<double>(3, 3000, Source::sensor1);
  Filter<double> info(test::akf_options<double>(run.F, AkfForm::information));
  Filter<double> ud(test::akf_options<double>(run.F, AkfForm::ud));
  for (std::size_t k = 0; k < run.samples.size(); ++k) {
    ASSERT_EQ(info.add(run.samples[k]), Status::ok);
    ASSERT_EQ(ud.add(run.samples[k]), Status::ok);
    if ((k + 1) % 500 == 0) {
      EXPECT_NEAR(info.normalized_lambda() / ud.normalized_lambda(), 1.0, 1e-9) << k;
      const Matrix9<double> Pi = info.normalized_P(), Pu = ud.normalized_P();
      EXPECT_LE((Pi - Pu).norm() / Pu.norm(), 1e-7) << k;
    }
  }
  const auto ci = info.calibration(), cu = ud.calibration();
  ASSERT_TRUE(ci && cu);
  EXPECT_LE((ci->R - cu->R).norm(), 1e-9);
  EXPECT_LE((ci->b - cu->b).norm() / run.F, 1e-9);
  Filter<double>::Summary si, su;
  ASSERT_EQ(info.solve(si), Status::ok);
  ASSERT_EQ(ud.solve(su), Status::ok);
  EXPECT_LE((si.covariance_R - su.covariance_R).norm() / su.covariance_R.norm(), 1e-6);
  EXPECT_LE((si.covariance_b - su.covariance_b).norm() / su.covariance_b.norm(), 1e-6);
}

template <class S>
class AkfInformationTyped : public ::testing::Test {};
TYPED_TEST_SUITE(AkfInformationTyped, test::Scalars);

/// ARefusalLeavesTheStateAsItWas at forgetting factor lf.
template <class S>
void refusal_leaves_the_state(S lf) {
  const auto run = test::paper_run<S>(2, 1000, Source::array);
  auto o = test::akf_options<S>(run.F);
  o.forgetting = lf;
  Filter<S> f(o);
  ASSERT_TRUE(f.information_form());
  ASSERT_EQ(test::feed(f, run.samples), Status::ok);
  const auto before = test::state_blob(f);
  const Vector3<S> near_spike = S(1.5) * run.samples.back();  // the χ² gate's
  const Vector3<S> far_spike = S(100) * run.samples.back();   // the excursion gate's
  EXPECT_EQ(f.add(near_spike), Status::outlier);
  EXPECT_EQ(f.add(far_spike), Status::outlier);
  auto after = test::state_blob(f);
  // Only the gates' run counters move (as in the U-D form): compare a filter that has
  // accepted one good sample after the refusals with one that never saw them.
  Filter<S> clean(o);
  ASSERT_EQ(test::feed(clean, run.samples), Status::ok);
  ASSERT_EQ(f.add(run.samples.front()), Status::ok);
  ASSERT_EQ(clean.add(run.samples.front()), Status::ok);
  EXPECT_EQ(test::state_blob(f), test::state_blob(clean));
  EXPECT_NE(after, before);  // the run counter of the two refusals is state
}

// A refused sample leaves the information form bit-identical, gate estimate included, without
// and with forgetting.
TYPED_TEST(AkfInformationTyped, ARefusalLeavesTheStateAsItWas) {
  using S = TypeParam;
  for (const double lf : {1.0, 0.99}) {
    SCOPED_TRACE(lf);
    refusal_leaves_the_state<S>(static_cast<S>(lf));
  }
}

// Save and restore mid-run: the restored filter continues bit for bit, through gate refreshes
// and refusals.
TYPED_TEST(AkfInformationTyped, RestoredFilterContinuesBitForBit) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(5, 3000, Source::sensor1);
  // λ_f = 0.99: the weights' scale is renormalized every ~1100 samples, before and after the
  // restore.
  for (const double lf : {1.0, 0.99}) {
    SCOPED_TRACE(lf);
    auto o = test::akf_options<S>(run.F);
    o.forgetting = static_cast<S>(lf);
    Filter<S> a(o);
    for (std::size_t k = 0; k < 1234; ++k) (void)a.add(run.samples[k]);
    const auto blob = test::state_blob(a);
    Filter<S> b(test::akf_options<S>(1.0));
    ASSERT_EQ(b.restore(blob.data(), blob.size()), Status::ok);
    ASSERT_TRUE(b.information_form());
    for (std::size_t k = 1234; k < run.samples.size(); ++k) {
      const Vector3<S> m = k % 97 == 0 ? Vector3<S>(S(1.5) * run.samples[k]) : run.samples[k];
      ASSERT_EQ(a.add(m), b.add(m)) << k;
    }
    EXPECT_EQ(test::state_blob(a), test::state_blob(b));
    EXPECT_GT(a.rejections().outlier, 0u);
  }
}

// A blob of an earlier format (version 3, the U-D form alone; version 4, the sums before
// per-axis noise; version 5, before a full noise covariance) is refused, not migrated.
TYPED_TEST(AkfInformationTyped, ABlobOfAnEarlierVersionIsRefused) {
  using S = TypeParam;
  const auto run = test::paper_run<S>(1, 300, Source::array);
  Filter<S> f(test::akf_options<S>(run.F));
  ASSERT_EQ(test::feed(f, run.samples), Status::ok);
  for (const std::uint16_t v : {std::uint16_t{3}, std::uint16_t{4}, std::uint16_t{5}}) {
    auto blob = test::state_blob(f);
    std::memcpy(blob.data() + 4, &v, sizeof v);  // the version follows the 4-byte magic
    const std::uint32_t crc = detail::crc32(blob.data(), blob.size() - 4);
    std::memcpy(blob.data() + blob.size() - 4, &crc, 4);
    Filter<S> g(test::akf_options<S>(run.F));
    EXPECT_EQ(g.restore(blob.data(), blob.size()), Status::version_mismatch) << v;
  }
  EXPECT_EQ(Filter<S>::state_version, 6);
}

// Which form the options select, and the combinations refused.
TYPED_TEST(AkfInformationTyped, OptionsSelectTheForm) {
  using S = TypeParam;
  auto o = test::akf_options<S>(50.0);
  EXPECT_TRUE(Filter<S>(o).information_form());  // the default
  o.lambda_recursion = LambdaRecursion::paper_eq21;
  EXPECT_FALSE(Filter<S>(o).information_form());
  EXPECT_EQ(o.validate(), Status::ok);
  o.form = AkfForm::information;  // eq. (21) weighs each innovation: no information form
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  o = test::akf_options<S>(50.0);
  o.forgetting = S(0.999);  // forgetting weighs the sums
  EXPECT_TRUE(Filter<S>(o).information_form());
  o.forgetting = S(0.5);
  EXPECT_TRUE(Filter<S>(o).information_form());
  o.form = AkfForm::information;
  EXPECT_EQ(o.validate(), Status::ok);
  o.forgetting = S(0.49);  // below min_information_forgetting()
  EXPECT_EQ(o.validate(), Status::invalid_argument);
  o.form = AkfForm::automatic;
  EXPECT_EQ(o.validate(), Status::ok);
  EXPECT_FALSE(Filter<S>(o).information_form());
  o = test::akf_options<S>(50.0);
  o.form = AkfForm::ud;
  EXPECT_FALSE(Filter<S>(o).information_form());
  for (std::uint32_t k : {0u, 65u}) {
    o = test::akf_options<S>(50.0);
    o.gate_refresh = k;
    EXPECT_EQ(o.validate(), Status::invalid_argument) << k;
  }
  o.gate_refresh = 1;
  EXPECT_EQ(o.validate(), Status::ok);
  o.form = static_cast<AkfForm>(3);
  EXPECT_EQ(o.validate(), Status::invalid_argument);
}

}  // namespace
}  // namespace magarray
