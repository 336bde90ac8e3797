// Tests of the paper's scenario generator: geometry, truth, unified model, determinism.
#include <magarray/metrics.hpp>
#include <magarray/sim/dataset.hpp>
#include <magarray/sim/scenario.hpp>

#include "test_util.hpp"

#include <cmath>
#include <cstring>

namespace magarray {
namespace {

using test::Scalars;

TEST(Scenario, FieldUnitVectorMatchesPaper) {
  const Eigen::Vector3d u = sim::field_direction(-5.9, 47.5);
  EXPECT_NEAR(u(0), -0.0695, 1e-4);
  EXPECT_NEAR(u(1), 0.6720, 1e-4);
  EXPECT_NEAR(u(2), -0.7373, 1e-4);
  EXPECT_NEAR(u.norm(), 1.0, 1e-15);
}

TEST(Scenario, TruthROfEq30MatchesDesign) {
  const sim::ScenarioParams p;
  const Eigen::Matrix3d R = (p.C * p.C.transpose()).inverse();
  Eigen::Matrix3d expected;
  expected << 1.0124, -0.3170, 0.3674, -0.3170, 0.8938, 0.0709, 0.3674, 0.0709, 1.2407;
  EXPECT_LE((R - expected).cwiseAbs().maxCoeff(), 1e-4) << R;
}

TEST(Scenario, NoiseFloorOfEq30) {
  // docs/design.md §5: about 1.083 σ/F for C of eq. (30) along the paper's trajectory.
  sim::ScenarioParams p;
  p.mounting_std_deg = 0.0;
  const auto d = sim::generate<double, 1>(p);
  const double floor =
      magnitude_noise_floor(Eigen::Matrix3d(d.truth.C_bar.inverse()), 1.0, 1.0, d.field_body);
  EXPECT_NEAR(floor, 1.083, 0.01);
}

template <class S>
class ScenarioTyped : public ::testing::Test {};
TYPED_TEST_SUITE(ScenarioTyped, Scalars);

TYPED_TEST(ScenarioTyped, ZeroNoiseAverageObeysUnifiedModel) {
  using S = TypeParam;
  sim::ScenarioParams p;
  p.noise_std = 0.0;
  p.samples = 500;
  sim::Scenario<double, 32> sc(p);
  const auto truth = sc.truth();
  sim::Epoch<double, 32> e;
  double worst = 0;
  while (sc.next(e)) {
    const Eigen::Vector3d avg = *unified_average(e.readings);
    const Eigen::Vector3d model = truth.C_bar * e.field_body + truth.b_bar;
    worst = std::max(worst, (avg - model).norm() / model.norm());
    // |m^b| = F for every attitude.
    ASSERT_NEAR(e.field_body.norm(), p.field_norm, 1e-9);
  }
  EXPECT_LE(worst, 1e-12);
  // The float stream is the double stream rounded.
  sim::Scenario<S, 32> sf(p);
  sim::Scenario<double, 32> sd(p);
  sim::Epoch<S, 32> ef;
  sim::Epoch<double, 32> ed;
  while (sf.next(ef) && sd.next(ed)) ASSERT_EQ(ef.readings, ed.readings.cast<S>());
}

TEST(Scenario, UnifiedTruthIsMeanOfMountedSensors) {
  const auto d = sim::generate<double, 32>(sim::ScenarioParams{});
  Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
  Eigen::Vector3d b = Eigen::Vector3d::Zero();
  for (int i = 0; i < 32; ++i) {
    C += d.truth.C_sensor(i);
    b += d.truth.b_sensor(i);
  }
  EXPECT_LE((C / 32 - d.truth.C_bar).norm(), 1e-14);
  EXPECT_LE((b / 32 - d.truth.b_bar).norm(), 1e-10);
  EXPECT_LE((d.truth.R_bar - (d.truth.C_bar * d.truth.C_bar.transpose()).inverse()).norm(), 1e-12);
  // Mountings are small rotations (0.1° std): orthogonal, close to I.
  for (int i = 0; i < 32; ++i) {
    const Eigen::Matrix3d& M = d.truth.sensors[static_cast<std::size_t>(i)].mounting;
    EXPECT_LE((M * M.transpose() - Eigen::Matrix3d::Identity()).norm(), 1e-14);
    EXPECT_LE((M - Eigen::Matrix3d::Identity()).norm(), 0.02);
    EXPECT_GT((M - Eigen::Matrix3d::Identity()).norm(), 0.0);
  }
  // The array truth R̄ is the R of eq. (30) moved only by the small mountings.
  EXPECT_LE((d.truth.R_bar - d.truth.R_sensor(0)).norm(), 0.02);
  // Biases: 32 x 3 draws of std 490 mG.
  double ss = 0;
  for (int i = 0; i < 32; ++i) ss += d.truth.b_sensor(i).squaredNorm();
  EXPECT_NEAR(std::sqrt(ss / 96), 490.0, 100.0);
}

TEST(Scenario, SameSeedIsBitIdenticalOtherSeedDiffers) {
  sim::ScenarioParams p;
  p.samples = 200;
  const auto a = sim::generate<double, 32>(p);
  const auto b = sim::generate<double, 32>(p);
  ASSERT_EQ(a.readings.size(), 200u);
  for (std::size_t k = 0; k < a.readings.size(); ++k)
    ASSERT_EQ(0, std::memcmp(a.readings[k].data(), b.readings[k].data(), sizeof(double) * 96));
  p.seed = 2;
  const auto c = sim::generate<double, 32>(p);
  EXPECT_NE(a.readings[0], c.readings[0]);
}

TEST(Scenario, GoldenFirstSamplesSeed1) {
  // Pins the generator: a change of engine, sampler or draw order shows here.
  // Values printed by this generator at the time it was written (mG).
  sim::ScenarioParams p;
  p.samples = 3000;
  sim::Scenario<double, 32> sc(p);
  sim::Epoch<double, 32> e;
  ASSERT_TRUE(sc.next(e));
  const Eigen::Matrix<double, 3, 2> first = e.readings.leftCols<2>();
  ASSERT_TRUE(sc.next(e));
  const Eigen::Vector3d second = e.readings.col(0);
  const auto truth = sc.truth();
  // clang-format off
  const double golden_b0[3] = {-242.73502772835269, -746.79164435323025, -307.32363229237779};
  const double golden_first[6] = {-584.18461023915893, -511.90071346203479, -383.56606658657023,
                                   -575.06106106481741, 582.25802745166334, -1250.9426659177573};
  const double golden_second[3] = {-581.75542072443216, -509.72408045869997, -388.58400645898058};
  // clang-format on
  for (int a = 0; a < 3; ++a) EXPECT_DOUBLE_EQ(truth.b_sensor(0)(a), golden_b0[a]);
  for (int j = 0; j < 6; ++j) EXPECT_DOUBLE_EQ(first(j % 3, j / 3), golden_first[j]);
  for (int a = 0; a < 3; ++a) EXPECT_DOUBLE_EQ(second(a), golden_second[a]);
}

// Per-axis noise: σ on each axis of the raw frame, from the same draws; equal σ are the
// isotropic scenario bit for bit.
TEST(Scenario, PerAxisNoise) {
  sim::ScenarioParams p = sim::full_sphere_params(20000, 3);
  p.noise_std = 1.5;
  const auto iso = sim::generate<double, 2>(p);
  p.noise_std_axes = Eigen::Vector3d::Constant(1.5);
  const auto same = sim::generate<double, 2>(p);
  for (std::size_t k = 0; k < iso.readings.size(); ++k)
    ASSERT_EQ(0, std::memcmp(iso.readings[k].data(), same.readings[k].data(), sizeof(double) * 6));
  EXPECT_EQ(same.truth.sensors[0].sigma, 1.5);
  const Eigen::Vector3d sigma(2.0, 0.5, 1.0);
  p.noise_std_axes = sigma;
  const auto d = sim::generate<double, 2>(p);
  EXPECT_EQ(d.truth.noise_std_axes, sigma);
  EXPECT_DOUBLE_EQ(d.truth.sensors[1].sigma, std::sqrt(sigma.squaredNorm() / 3));
  for (int i = 0; i < 2; ++i) {
    Eigen::Vector3d ss = Eigen::Vector3d::Zero();
    for (std::size_t k = 0; k < d.readings.size(); ++k) {
      const auto& s = d.truth.sensors[static_cast<std::size_t>(i)];
      const Eigen::Vector3d noise = d.readings[k].col(i) - s.measure(d.field_body[k]);
      ss += noise.cwiseAbs2();
      // The draws are those of the isotropic run, scaled per axis.
      const Eigen::Vector3d iso_noise = iso.readings[k].col(i) - s.measure(iso.field_body[k]);
      ASSERT_LT((noise - sigma.cwiseProduct(iso_noise / 1.5)).norm(), 1e-9);
    }
    // 20000 draws: the sample std within 3% (6 standard errors).
    const Eigen::Vector3d sd = (ss / static_cast<double>(d.readings.size())).cwiseSqrt();
    for (int a = 0; a < 3; ++a) EXPECT_NEAR(sd(a), sigma(a), 0.03 * sigma(a)) << i << " " << a;
  }
}

TEST(Scenario, FullSphereCoversAllOctants) {
  const auto d = sim::generate<double, 1>(sim::full_sphere_params(3000));
  int seen[8] = {0};
  for (const auto& m : d.field_body) seen[(m.x() > 0) + 2 * (m.y() > 0) + 4 * (m.z() > 0)]++;
  for (int o = 0; o < 8; ++o) EXPECT_GT(seen[o], 3000 / 40) << "octant " << o;
  // The paper's tilt scenario does not: |tilt| <= 20° keeps m^b_z away from +.
  const auto p = sim::generate<double, 1>(sim::ScenarioParams{});
  int up = 0;
  for (const auto& m : p.field_body) up += m.z() > 0;
  EXPECT_EQ(up, 0);
}

}  // namespace
}  // namespace magarray
