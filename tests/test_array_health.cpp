// Tests of the array health bank: per-sensor fits, the fault named for each injected fault,
// refusals, and the unified calibration over the sensors kept (the paper's scenario); and what
// the estimator contract asks beyond tests/test_conformance.cpp: the summary and the consensus
// calibration, weak motion, mountings, saturation, save/restore across both passes.
//
// Heap use is checked as in test_akf_heap: Eigen's runtime no-malloc check routed to a counter
// (before Eigen is included) and a global operator new that counts while asked to.
#include "heap_counter.hpp"  // first: before Eigen

#include <magarray/magarray.hpp>  // umbrella only: it must provide array_health.hpp
#include <magarray/sim/dataset.hpp>

#include "test_util.hpp"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <type_traits>
#include <vector>

namespace magarray {
namespace {

using test::Scalars;

constexpr double kF = 491.682;
constexpr double kPi = 3.14159265358979323846;

// --- Fault injection -------------------------------------------------------------------

enum class Inject { none, dead_zero, dead_constant, stuck, noisy, disturbed };

const char* name(Inject f) {
  switch (f) {
    case Inject::none: return "none";
    case Inject::dead_zero: return "dead (zeros)";
    case Inject::dead_constant: return "dead (constant)";
    case Inject::stuck: return "stuck (y frozen)";
    case Inject::noisy: return "noisy (10 sigma)";
    case Inject::disturbed: return "disturbed (30 mG)";
  }
  return "?";
}

Fault expected_fault(Inject f) {
  switch (f) {
    case Inject::none: return Fault::ok;
    case Inject::dead_zero:
    case Inject::dead_constant: return Fault::dead;
    case Inject::stuck: return Fault::stuck;
    case Inject::noisy: return Fault::noisy;
    case Inject::disturbed: return Fault::disturbed;
  }
  return Fault::ok;
}

/// Inject a fault into sensor `s` of a dataset (raw readings, sensor frame).
/// - dead: the sensor reports zeros, or one constant vector;
/// - stuck: its y axis freezes at its first reading, x and z keep working;
/// - noisy: extra white noise of √99 σ per axis, 10 σ in all;
/// - disturbed: a current I in a trace beside the sensor, in the board plane at distance r,
///   adds B = μ0 I / (2π r) perpendicular to the board (board z) at that sensor only. It is
///   sensed through the sensor's own C_i C_b^{b_i}. amplitude 30 mG = 3 µT is I ≈ 0.15 A at
///   r = 1 cm; the current swings sinusoidally with period M/5 epochs (12 s at 50 Hz for
///   M = 3000): a load switched on and off.
template <int N>
void inject(sim::Dataset<double, N>& d, int s, Inject f, std::uint64_t seed,
            double amplitude = 30.0) {
  if (f == Inject::none) return;
  const double M = static_cast<double>(d.readings.size());
  const Eigen::Vector3d first = d.readings.front().col(s);
  const double sigma = static_cast<double>(d.truth.sensors[static_cast<std::size_t>(s)].sigma);
  const Eigen::Matrix3d C = d.truth.C_sensor(s);
  sim::NormalSampler rng(0x5eed0000u + seed);
  for (std::size_t k = 0; k < d.readings.size(); ++k) {
    auto col = d.readings[k].col(s);
    switch (f) {
      case Inject::dead_zero: col.setZero(); break;
      case Inject::dead_constant: col = Eigen::Vector3d(123.4, -56.7, 489.0); break;
      case Inject::stuck: col(1) = first(1); break;
      case Inject::noisy:
        for (int a = 0; a < 3; ++a) col(a) += std::sqrt(99.0) * sigma * rng();
        break;
      case Inject::disturbed: {
        const double B = amplitude * std::sin(2.0 * kPi * static_cast<double>(k) / (M / 5.0));
        col += C * Eigen::Vector3d(0.0, 0.0, B);
        break;
      }
      case Inject::none: break;
    }
  }
}

// --- Helpers -----------------------------------------------------------------------------

template <int N>
sim::Dataset<double, N> dataset(std::uint64_t seed, std::uint64_t M = 3000, double soft_iron = 0.0,
                                sim::Motion motion = sim::Motion::paper_tilt) {
  sim::ScenarioParams p;
  p.samples = M;
  p.seed = seed;
  p.soft_iron_std = soft_iron;
  p.motion = motion;
  return sim::generate<double, N>(p);
}

template <class S, int N>
std::vector<Eigen::Matrix<S, 3, N>> readings_as(const sim::Dataset<double, N>& d) {
  std::vector<Eigen::Matrix<S, 3, N>> out;
  out.reserve(d.readings.size());
  for (const auto& r : d.readings) out.push_back(r.template cast<S>());
  return out;
}

template <class S>
HealthOptions<S> health_options() {
  HealthOptions<S> o;
  o.field_norm = static_cast<S>(kF);
  return o;
}

/// solve() into a summary of its own; its status.
template <class S, int N>
Status solve(SensorBank<S, N>& bank) {
  typename SensorBank<S, N>::Summary summary;
  return bank.solve(summary);
}

/// Both passes: add every epoch, solve, check every epoch, evaluate.
template <class S, int N>
HealthReport<S, N> judge(SensorBank<S, N>& bank, const std::vector<Eigen::Matrix<S, 3, N>>& r) {
  for (const auto& e : r) EXPECT_EQ(bank.add(e), Status::ok);
  EXPECT_EQ(solve(bank), Status::ok);
  for (const auto& e : r) EXPECT_EQ(bank.check(e), Status::ok);
  return bank.evaluate();
}

/// Truth of the unified calibration over `kept` (identity nominal mounting, as the scenario):
/// C̄ = mean_{i∈kept} C_i C_b^{b_i}, R̄ = (C̄ C̄ᵀ)⁻¹, b̄ = mean_{i∈kept} b_i.
template <int N>
void kept_truth(const sim::ScenarioTruth<double, N>& t,
                const std::bitset<static_cast<std::size_t>(N)>& kept, Eigen::Matrix3d& R,
                Eigen::Vector3d& b) {
  Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
  b.setZero();
  for (int i = 0; i < N; ++i)
    if (kept[static_cast<std::size_t>(i)]) {
      C += t.C_sensor(i);
      b += t.b_sensor(i);
    }
  const double n = static_cast<double>(kept.count());
  C /= n;
  b /= n;
  R = (C * C.transpose()).llt().solve(Eigen::Matrix3d::Identity());
}

struct Errors {
  double e_R = 0, e_b = 0;
};

/// Unified calibration over `kept` by the bank, judged against the kept sensors' truth.
template <class S, int N>
Errors unified_errors(const SensorBank<S, N>& bank, const std::vector<Eigen::Matrix<S, 3, N>>& r,
                      const std::bitset<static_cast<std::size_t>(N)>& kept,
                      const sim::ScenarioTruth<double, N>& truth) {
  typename ConsistentEstimator<S>::Summary sol;
  EXPECT_EQ(bank.unified_calibration(r, kept, sol), Status::ok);
  Eigen::Matrix3d R;
  Eigen::Vector3d b;
  kept_truth(truth, kept, R, b);
  return {error_R(Eigen::Matrix3d(sol.calibration.R.template cast<double>()), R),
          error_b(Eigen::Vector3d(sol.calibration.b.template cast<double>()), b, kF)};
}

template <int N>
std::bitset<N> all_but(int s) {
  std::bitset<N> m;
  m.set();
  m.reset(static_cast<std::size_t>(s));
  return m;
}

template <int N>
std::bitset<N> only(int s) {
  std::bitset<N> m;
  m.set(static_cast<std::size_t>(s));
  return m;
}

std::string describe(Fault f) { return to_string(f); }

// --- Names -------------------------------------------------------------------------------

TEST(ArrayHealthNames, FaultNamesAreDistinct) {
  const Fault all[] = {Fault::ok,    Fault::not_enough_data, Fault::dead,          Fault::stuck,
                       Fault::noisy, Fault::disturbed,       Fault::no_calibration};
  for (const Fault a : all)
    for (const Fault b : all)
      if (a != b) {
        EXPECT_NE(std::string(to_string(a)), std::string(to_string(b)));
      }
  EXPECT_STREQ(to_string(Fault::disturbed), "disturbed");
}

// --- Typed unit tests (float and double), an 8-sensor array on the paper's scenario -------

template <class S>
class ArrayHealthTest : public ::testing::Test {};
TYPED_TEST_SUITE(ArrayHealthTest, Scalars);

constexpr int kN = 8;
constexpr int kFaulty = 3;

TYPED_TEST(ArrayHealthTest, HealthyArrayFlagsNobody) {
  using S = TypeParam;
  for (std::uint64_t seed = 1; seed <= 3; ++seed) {
    SCOPED_TRACE(seed);
    const auto d = dataset<kN>(seed);
    SensorBank<S, kN> bank(health_options<S>());
    const auto rep = judge(bank, readings_as<S>(d));
    EXPECT_TRUE(rep.kept().all());
    EXPECT_TRUE(rep.flagged().none());
    EXPECT_EQ(rep.epochs, 3000u);
    EXPECT_EQ(rep.windows, 60u);
    EXPECT_NEAR(static_cast<double>(rep.median_noise_std), 1.0, 0.05);  // σ = 1 mG
    for (int i = 0; i < kN; ++i) {
      const auto& h = rep.sensors[static_cast<std::size_t>(i)];
      EXPECT_EQ(h.fault, Fault::ok) << "sensor " << i << ": " << describe(h.fault);
      EXPECT_EQ(h.fit, Status::ok);
      EXPECT_TRUE(h.in_consensus && h.checked);
      EXPECT_NEAR(static_cast<double>(h.noise_std), 1.0, 0.1);
      // T_i ~ χ²_ν/ν, ν = 168: 1 ± 0.11.
      EXPECT_GT(h.disturbance, S(0.5));
      EXPECT_LT(h.disturbance, S(2));
      // Per-epoch noise of d: about σ √(tr R / 3) / F (plus the consensus's), ≈ 2e-3.
      EXPECT_GT(h.disagreement_noise, S(1.5e-3));
      EXPECT_LT(h.disagreement_noise, S(3e-3));
    }
  }
}

TYPED_TEST(ArrayHealthTest, NamesEachInjectedFault) {
  using S = TypeParam;
  const Inject faults[] = {Inject::dead_zero, Inject::dead_constant, Inject::stuck, Inject::noisy,
                           Inject::disturbed};
  for (const Inject f : faults) {
    SCOPED_TRACE(name(f));
    auto d = dataset<kN>(2);
    inject(d, kFaulty, f, 2);
    SensorBank<S, kN> bank(health_options<S>());
    const auto rep = judge(bank, readings_as<S>(d));
    const auto& h = rep.sensors[kFaulty];
    EXPECT_EQ(h.fault, expected_fault(f)) << describe(h.fault);
    EXPECT_EQ(rep.flagged(), only<kN>(kFaulty));
    EXPECT_EQ(rep.kept(), all_but<kN>(kFaulty));
    switch (f) {
      case Inject::dead_zero:
      case Inject::dead_constant:
        EXPECT_EQ(h.axis_std, Vector3<S>::Zero());
        EXPECT_NE(h.fit, Status::ok);
        break;
      case Inject::stuck:
        EXPECT_EQ(h.axis_std(1), S(0));
        EXPECT_GT(h.axis_std(0), S(100));
        EXPECT_GT(h.axis_std(2), S(100));
        break;
      case Inject::noisy:
        EXPECT_GT(h.noise_ratio, S(7));
        EXPECT_LT(h.noise_ratio, S(13));
        EXPECT_LT(h.disturbance, S(2));  // noise averages down: not disturbed
        break;
      case Inject::disturbed:
        EXPECT_GT(h.disturbance, S(1000));
        EXPECT_GT(h.noise_ratio, S(3));  // the local field also inflates σ̂: named disturbed first
        break;
      case Inject::none: break;
    }
    for (int i = 0; i < kN; ++i)
      if (i != kFaulty) {
        EXPECT_LT(rep.sensors[static_cast<std::size_t>(i)].disturbance, S(2)) << "sensor " << i;
      }
  }
}

TYPED_TEST(ArrayHealthTest, SmallDisturbanceIsStillNamed) {
  // 2 mG, twice the per-sensor noise σ: T ≈ 30 (threshold 4).
  using S = TypeParam;
  auto d = dataset<kN>(4);
  inject(d, kFaulty, Inject::disturbed, 4, 2.0);
  SensorBank<S, kN> bank(health_options<S>());
  const auto rep = judge(bank, readings_as<S>(d));
  EXPECT_EQ(rep.sensors[kFaulty].fault, Fault::disturbed);
  EXPECT_EQ(rep.flagged(), only<kN>(kFaulty));
  EXPECT_GT(rep.sensors[kFaulty].disturbance, S(10));
  std::printf("2 mG local field, 8 sensors, seed 4: T = %.1f (threshold 4)\n",
              static_cast<double>(rep.sensors[kFaulty].disturbance));
}

/// Sensor 2 soldered turned 90° about z, sensor 5 upside down; the readings of `d` (board
/// frame) rotated into each sensor's own frame, m̃ = C_b^{b_i} m̃'.
template <class S>
typename SensorBank<S, kN>::Mountings turn_sensors(sim::Dataset<double, kN>& d) {
  typename SensorBank<S, kN>::Mountings mount;
  mount.fill(Matrix3<S>::Identity());
  mount[2] = sim::rot_z(0.5 * kPi).template cast<S>();
  mount[5] = sim::rot_x(kPi).template cast<S>();
  for (auto& r : d.readings)
    for (int i = 0; i < kN; ++i)
      r.col(i) = mount[static_cast<std::size_t>(i)].template cast<double>() * r.col(i);
  return mount;
}

TYPED_TEST(ArrayHealthTest, DifferentSensorsAndMountingsAreNotFaults) {
  // Each sensor its own soft iron (per-entry std 0.2 around eq. 30) and gauge; sensor 2
  // soldered turned 90° about z, sensor 5 upside down. The gauge alignment Q̂_i must bring
  // every calibrated reading into one frame, and the nominal mountings must be undone.
  using S = TypeParam;
  auto d = dataset<kN>(5, 3000, 0.2);
  const auto mount = turn_sensors<S>(d);
  {
    SensorBank<S, kN> bank(health_options<S>(), mount);
    const auto rep = judge(bank, readings_as<S>(d));
    EXPECT_TRUE(rep.kept().all());
    for (int i = 0; i < kN; ++i)
      EXPECT_EQ(rep.sensors[static_cast<std::size_t>(i)].fault, Fault::ok) << "sensor " << i;
    // The unified calibration undoes the mountings: its truth is the scenario's.
    const auto e = unified_errors(bank, readings_as<S>(d), rep.kept(), d.truth);
    EXPECT_LT(e.e_R, 0.02);
    EXPECT_LT(e.e_b, 0.005);
  }
  // A stuck axis of the upside-down sensor, in its own frame: still named.
  const double frozen = d.readings.front()(2, 5);
  for (auto& r : d.readings) r(2, 5) = frozen;
  SensorBank<S, kN> bank(health_options<S>(), mount);
  const auto rep = judge(bank, readings_as<S>(d));
  EXPECT_EQ(rep.sensors[5].fault, Fault::stuck);
  EXPECT_EQ(rep.sensors[5].axis_std(2), S(0));
  EXPECT_EQ(rep.flagged(), only<kN>(5));
}

TEST(ArrayHealthHeap, CountersCatchAllocations) {
  heap_test::NoHeapWindow w;
  Eigen::MatrixXd m(12, 12);  // Eigen's aligned_malloc
  m.setZero();
  auto* v = new std::vector<int>(100);
  w.stop();
  delete v;
  EXPECT_GE(w.eigen_mallocs(), 1);
  EXPECT_GE(w.allocations(), 2);
}

TYPED_TEST(ArrayHealthTest, NoHeapInAddSolveCheckEvaluate) {
  using S = TypeParam;
  using Bank = SensorBank<S, kN>;
  auto d = dataset<kN>(7);
  inject(d, kFaulty, Inject::disturbed, 7);
  const auto r = readings_as<S>(d);
  typename Bank::Readings nan = r[0];
  nan(0, 0) = std::numeric_limits<S>::quiet_NaN();
  Bank bank(health_options<S>()), copy(health_options<S>());
  std::vector<std::uint8_t> blob(Bank::state_bytes);  // outside the window
  typename ConsistentEstimator<S>::Summary sol;
  Fault named = Fault::ok, restored = Fault::ok;
  Status unified = Status::ok;
  bool calibrated = false;
  {
    heap_test::NoHeapWindow w;
    int failures = 0;
    for (const auto& e : r) failures += bank.add(e) != Status::ok;
    failures += bank.add(nan) == Status::ok;
    typename Bank::Summary summary;
    failures += bank.solve(summary) != Status::ok;
    calibrated = bank.calibration().has_value();
    for (const auto& e : r) failures += bank.check(e) != Status::ok;
    failures += bank.check(nan) == Status::ok;
    const auto rep = bank.evaluate();
    named = rep.sensors[kFaulty].fault;
    unified = bank.unified_calibration(r, rep.kept(), sol);
    failures += bank.save(blob.data(), blob.size()) != Status::ok;
    failures += copy.restore(blob.data(), blob.size()) != Status::ok;
    restored = copy.evaluate().sensors[kFaulty].fault;
    w.stop();
    EXPECT_EQ(failures, 0);
    EXPECT_EQ(w.allocations(), 0);
    EXPECT_EQ(w.eigen_mallocs(), 0);
  }
  EXPECT_EQ(named, Fault::disturbed);  // the work really ran
  EXPECT_EQ(restored, Fault::disturbed);
  EXPECT_TRUE(calibrated);
  EXPECT_EQ(unified, Status::ok);
}

template <class S, int N>
void expect_same_report(const HealthReport<S, N>& a, const HealthReport<S, N>& b) {
  EXPECT_EQ(a.median_noise_std, b.median_noise_std);
  EXPECT_EQ(a.epochs, b.epochs);
  EXPECT_EQ(a.check_epochs, b.check_epochs);
  EXPECT_EQ(a.windows, b.windows);
  for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
    const auto& x = a.sensors[i];
    const auto& y = b.sensors[i];
    EXPECT_EQ(x.fault, y.fault);
    EXPECT_EQ(x.fit, y.fit);
    EXPECT_EQ(x.axis_std, y.axis_std);
    EXPECT_EQ(x.axis_mean, y.axis_mean);
    EXPECT_EQ(x.noise_std, y.noise_std);
    EXPECT_EQ(x.disturbance, y.disturbance);
    EXPECT_EQ(x.disagreement_noise, y.disagreement_noise);
    EXPECT_EQ(x.disagreement_rms, y.disagreement_rms);
  }
}

TYPED_TEST(ArrayHealthTest, RefusedEpochsLeaveTheStateUnchanged) {
  using S = TypeParam;
  auto d = dataset<kN>(3, 1000);
  inject(d, kFaulty, Inject::disturbed, 3);
  const auto r = readings_as<S>(d);
  using Readings = typename SensorBank<S, kN>::Readings;
  Readings nan = r[10];
  nan(1, 4) = std::numeric_limits<S>::quiet_NaN();
  Readings inf = r[10];
  inf(2, 0) = std::numeric_limits<S>::infinity();
  Readings big = r[10];
  big(0, 6) = S(1e20);

  SensorBank<S, kN> a(health_options<S>()), b(health_options<S>());
  for (std::size_t k = 0; k < r.size(); ++k) {
    ASSERT_EQ(a.add(r[k]), Status::ok);
    ASSERT_EQ(b.add(r[k]), Status::ok);
    if (k == 500) {
      EXPECT_EQ(b.add(nan), Status::non_finite_sample);
      EXPECT_EQ(b.add(inf), Status::non_finite_sample);
      EXPECT_EQ(b.add(big), Status::out_of_range);
      EXPECT_EQ(b.rejections().non_finite, 2u);
      EXPECT_EQ(b.rejections().out_of_range, 1u);
      EXPECT_EQ(b.rejections().total(), 3u);
      EXPECT_EQ(b.count(), a.count());
      for (int i = 0; i < kN; ++i) {
        const auto ma = a.estimator(i).moments(), mb = b.estimator(i).moments();
        EXPECT_EQ(ma.count, mb.count);
        EXPECT_TRUE((ma.sums == mb.sums).all()) << "sensor " << i;
        EXPECT_EQ(ma.centre, mb.centre);
      }
    }
  }
  ASSERT_EQ(solve(a), Status::ok);
  ASSERT_EQ(solve(b), Status::ok);
  expect_same_report(a.evaluate(), b.evaluate());
  for (std::size_t k = 0; k < r.size(); ++k) {
    ASSERT_EQ(a.check(r[k]), Status::ok);
    ASSERT_EQ(b.check(r[k]), Status::ok);
    if (k == 333) {  // mid-window
      EXPECT_EQ(b.check(nan), Status::non_finite_sample);
      EXPECT_EQ(b.check(big), Status::out_of_range);
      EXPECT_EQ(b.check_refused(), 2u);
    }
  }
  const auto ra = a.evaluate(), rb = b.evaluate();
  expect_same_report(ra, rb);
  EXPECT_EQ(ra.sensors[kFaulty].fault, Fault::disturbed);
}

TYPED_TEST(ArrayHealthTest, NotEnoughDataAndOrder) {
  using S = TypeParam;
  const auto r = readings_as<S>(dataset<kN>(1, 1000));
  SensorBank<S, kN> bank(health_options<S>());
  // Nothing solved: every sensor not_enough_data, check() refused.
  EXPECT_EQ(bank.check(r[0]), Status::too_few_samples);
  EXPECT_EQ(bank.check_refused(), 1u);
  for (const auto& h : bank.evaluate().sensors) EXPECT_EQ(h.fault, Fault::not_enough_data);
  for (int k = 0; k < 50; ++k) ASSERT_EQ(bank.add(r[static_cast<std::size_t>(k)]), Status::ok);
  EXPECT_EQ(solve(bank), Status::too_few_samples);  // min_samples = 100
  EXPECT_FALSE(bank.solved());
  EXPECT_EQ(bank.check(r[0]), Status::too_few_samples);
  for (const auto& h : bank.evaluate().sensors) EXPECT_EQ(h.fault, Fault::not_enough_data);
  for (std::size_t k = 50; k < r.size(); ++k) ASSERT_EQ(bank.add(r[k]), Status::ok);
  ASSERT_EQ(solve(bank), Status::ok);
  // Solved, but the consensus check has not judged yet: nobody is kept.
  auto rep = bank.evaluate();
  EXPECT_TRUE(rep.kept().none());
  EXPECT_TRUE(rep.flagged().none());
  for (const auto& h : rep.sensors) {
    EXPECT_EQ(h.fault, Fault::not_enough_data);
    EXPECT_EQ(h.fit, Status::ok);
  }
  // 11 windows (min_windows = 12): still not judged; the 12th window decides.
  for (std::size_t k = 0; k < 11 * 50; ++k) ASSERT_EQ(bank.check(r[k]), Status::ok);
  EXPECT_TRUE(bank.evaluate().kept().none());
  for (std::size_t k = 550; k < 600; ++k) ASSERT_EQ(bank.check(r[k]), Status::ok);
  rep = bank.evaluate();
  EXPECT_EQ(rep.windows, 12u);
  EXPECT_TRUE(rep.kept().all());
  // A new solve() starts the check over.
  ASSERT_EQ(solve(bank), Status::ok);
  EXPECT_EQ(bank.check_epochs(), 0u);
  EXPECT_TRUE(bank.evaluate().kept().none());
  // A pass-1 fault is reported even before the check runs.
  auto d = dataset<kN>(1, 1000);
  inject(d, kFaulty, Inject::dead_zero, 1);
  SensorBank<S, kN> bank2(health_options<S>());
  for (const auto& e : readings_as<S>(d)) ASSERT_EQ(bank2.add(e), Status::ok);
  ASSERT_EQ(solve(bank2), Status::ok);
  EXPECT_EQ(bank2.evaluate().sensors[kFaulty].fault, Fault::dead);
  EXPECT_EQ(bank2.evaluate().flagged(), only<kN>(kFaulty));
}

TYPED_TEST(ArrayHealthTest, OptionsAreValidated) {
  using S = TypeParam;
  const auto r = readings_as<S>(dataset<kN>(1, 300));
  auto try_options = [&](HealthOptions<S> o) {
    SensorBank<S, kN> bank(o);
    const Status refusal = bank.options_status();
    EXPECT_EQ(refusal, o.validate());
    for (const auto& e : r) EXPECT_EQ(bank.add(e), refusal);  // unusable options: every epoch
    EXPECT_EQ(bank.count(), 0u);
    const Status st = solve(bank);
    EXPECT_EQ(st, refusal);
    EXPECT_FALSE(bank.solved());
    EXPECT_EQ(bank.check(r[0]), Status::too_few_samples);
    return st;
  };
  HealthOptions<S> o = health_options<S>();
  o.field_norm = S(0);
  EXPECT_EQ(try_options(o), Status::invalid_field_norm);
  o.field_norm = std::numeric_limits<S>::quiet_NaN();
  EXPECT_EQ(try_options(o), Status::invalid_field_norm);
  o = health_options<S>();
  o.window = 1;
  EXPECT_EQ(try_options(o), Status::invalid_argument);
  o = health_options<S>();
  o.min_windows = 4;
  EXPECT_EQ(try_options(o), Status::invalid_argument);
  o = health_options<S>();
  o.noisy_ratio = S(1);
  EXPECT_EQ(try_options(o), Status::invalid_argument);
  o = health_options<S>();
  o.disturbed_ratio = -S(1);
  EXPECT_EQ(try_options(o), Status::invalid_argument);
  o = health_options<S>();
  o.constant_ratio = std::numeric_limits<S>::quiet_NaN();
  EXPECT_EQ(try_options(o), Status::invalid_argument);
  o = health_options<S>();
  o.sensor_range = -S(1);
  EXPECT_EQ(try_options(o), Status::invalid_argument);
  o.sensor_range = std::numeric_limits<S>::infinity();
  EXPECT_EQ(try_options(o), Status::invalid_argument);
  o = health_options<S>();
  o.excitation.min_least_spread = -S(0.1);
  EXPECT_EQ(try_options(o), Status::invalid_argument);
  EXPECT_EQ(health_options<S>().validate(), Status::ok);
}

TYPED_TEST(ArrayHealthTest, TooFewHealthySensorsForAConsensus) {
  // 3 sensors, two of them dead: no consensus, check() cannot run; the pass-1 verdicts stand.
  using S = TypeParam;
  auto d = dataset<3>(1, 500);
  inject(d, 0, Inject::dead_zero, 1);
  inject(d, 2, Inject::dead_constant, 1);
  SensorBank<S, 3> bank(health_options<S>());
  for (const auto& e : readings_as<S>(d)) ASSERT_EQ(bank.add(e), Status::ok);
  EXPECT_EQ(solve(bank), Status::too_few_samples);
  const auto rep = bank.evaluate();
  EXPECT_EQ(rep.sensors[0].fault, Fault::dead);
  EXPECT_EQ(rep.sensors[1].fault, Fault::not_enough_data);
  EXPECT_EQ(rep.sensors[2].fault, Fault::dead);
}

TYPED_TEST(ArrayHealthTest, UnifiedCalibrationBelongsToTheSensorsKept) {
  using S = TypeParam;
  const auto d = dataset<kN>(6);
  const auto r = readings_as<S>(d);
  SensorBank<S, kN> bank(health_options<S>());
  const auto kept = all_but<kN>(kFaulty);
  typename ConsistentEstimator<S>::Summary sol;
  EXPECT_EQ(bank.unified_calibration(r, std::bitset<kN>(), sol), Status::empty_epoch);
  EXPECT_FALSE(bank.kept_array(std::bitset<kN>()).has_value());
  ASSERT_EQ(bank.unified_calibration(r, kept, sol), Status::ok);
  // The same as a SensorArray over the set feeding a ConsistentEstimator by hand.
  auto array = bank.kept_array(kept);
  ASSERT_TRUE(array.has_value());
  EXPECT_EQ(array->calibration_set(), kept);
  typename ConsistentEstimator<S>::Options eo;
  eo.field_norm = static_cast<S>(kF);
  eo.min_samples = bank.options().min_samples;
  ConsistentEstimator<S> est(eo);
  for (const auto& e : r) ASSERT_EQ(est.add(*array->average(e)), Status::ok);
  typename ConsistentEstimator<S>::Summary ref;
  ASSERT_EQ(est.solve(ref), Status::ok);
  EXPECT_EQ(sol.calibration.R, ref.calibration.R);
  EXPECT_EQ(sol.calibration.b, ref.calibration.b);
  // Judged against the kept sensors' truth it is accurate; against all sensors' truth it is
  // off by the bias shift of leaving one out (|Δb̄| ~ 490/8 mG per axis).
  Eigen::Matrix3d R_all;
  Eigen::Vector3d b_all;
  std::bitset<kN> all;
  all.set();
  kept_truth(d.truth, all, R_all, b_all);
  const auto e = unified_errors(bank, r, kept, d.truth);
  const double e_b_all =
      error_b(Eigen::Vector3d(sol.calibration.b.template cast<double>()), b_all, kF);
  EXPECT_LT(e.e_R, 0.02);
  EXPECT_LT(e.e_b, 0.005);
  EXPECT_GT(e_b_all, 20 * e.e_b);
}

// --- The estimator contract (docs/design.md §8) beyond the conformance suite ------------

/// A bank's whole state as bytes (its save()), to compare states bit for bit.
template <class Bank>
std::vector<std::uint8_t> blob_of(const Bank& bank) {
  std::vector<std::uint8_t> blob(Bank::state_bytes);
  EXPECT_EQ(bank.save(blob.data(), blob.size()), Status::ok);
  return blob;
}

TYPED_TEST(ArrayHealthTest, SolveFixesEachSensorAndGivesTheConsensusCalibration) {
  // Unequal soft iron (per-entry std 0.2) and two sensors turned: the consensus calibration
  // comes from pass 1 alone, so it matches the truth of the consensus sensors only if the
  // gauge alignment brings every sensor into one frame. The noisy sensor is judged (and
  // checked later) but left out of it.
  using S = TypeParam;
  using Bank = SensorBank<S, kN>;
  auto d = dataset<kN>(5, 3000, 0.2);
  inject(d, kFaulty, Inject::noisy, 5);
  const auto mount = turn_sensors<S>(d);
  const auto r = readings_as<S>(d);
  Bank bank(health_options<S>(), mount);
  for (const auto& e : r) ASSERT_EQ(bank.add(e), Status::ok);
  typename Bank::Summary s;
  ASSERT_EQ(bank.solve(s), Status::ok);
  EXPECT_EQ(s.status, Status::ok);
  EXPECT_TRUE(bank.solved());
  EXPECT_EQ(s.count, 3000u);
  EXPECT_EQ(s.rejections.total(), 0u);
  // The motion figure is the best-moved sensor's.
  S best = S(0);
  for (int i = 0; i < kN; ++i) best = std::max(best, bank.estimator(i).excitation().least_spread());
  EXPECT_EQ(s.excitation.least_spread(), best);
  EXPECT_EQ(s.excitation.samples, 3000u);
  EXPECT_GT(best, S(0.05));
  // Per sensor: what evaluate() and calibration(i) report afterwards.
  const auto rep = bank.evaluate();
  EXPECT_EQ(s.median_noise_std, rep.median_noise_std);
  EXPECT_EQ(s.consensus, all_but<kN>(kFaulty));
  for (int i = 0; i < kN; ++i) {
    SCOPED_TRACE(i);
    const std::size_t k = static_cast<std::size_t>(i);
    EXPECT_EQ(s.fit[k], Status::ok);
    EXPECT_EQ(s.fit[k], rep.sensors[k].fit);
    EXPECT_EQ(s.noise_std[k], rep.sensors[k].noise_std);
    EXPECT_EQ(s.fault[k], i == kFaulty ? Fault::noisy : Fault::ok);
    const auto cal = bank.calibration(i);
    ASSERT_TRUE(cal.has_value());
    EXPECT_EQ(cal->R, s.sensor_calibration[k].R);
    EXPECT_EQ(cal->b, s.sensor_calibration[k].b);
  }
  // The consensus calibration against its truth, and against the fit of the consensus's
  // average (unified_calibration: a second pass over the epochs).
  Eigen::Matrix3d R;
  Eigen::Vector3d b;
  kept_truth(d.truth, s.consensus, R, b);
  const double e_R = error_R(Eigen::Matrix3d(s.calibration.R.template cast<double>()), R);
  const double e_b = error_b(Eigen::Vector3d(s.calibration.b.template cast<double>()), b, kF);
  const auto u = unified_errors(bank, r, s.consensus, d.truth);
  std::printf("consensus calibration: e_R %.3g, e_b %.3g; unified fit: e_R %.3g, e_b %.3g\n", e_R,
              e_b, u.e_R, u.e_b);
  EXPECT_LT(e_R, 0.02);
  EXPECT_LT(e_b, 0.005);
  // Cov(b̄) = Σ Cov(b̂_i)/n² over the consensus; b̄ lies within 5 of its standard deviations.
  Eigen::Matrix3d cov_b = Eigen::Matrix3d::Zero();
  Eigen::Matrix<double, 9, 9> cov_R = Eigen::Matrix<double, 9, 9>::Zero();
  for (int i = 0; i < kN; ++i) {
    if (!s.consensus[static_cast<std::size_t>(i)]) continue;
    typename ConsistentEstimator<S>::Summary sol;
    ASSERT_EQ(bank.estimator(i).solve(sol), Status::ok);
    cov_b += sol.covariance_b.template cast<double>();
    cov_R += sol.covariance_R.template cast<double>();
  }
  const double n2 = static_cast<double>((kN - 1) * (kN - 1));
  EXPECT_LT(test::rel_err(s.covariance_b.template cast<double>(), cov_b / n2), test::Tol<S>::rel);
  EXPECT_LT(test::rel_err(s.covariance_R.template cast<double>(), cov_R / n2), test::Tol<S>::rel);
  for (int a = 0; a < 3; ++a) {
    const double sd = std::sqrt(static_cast<double>(s.covariance_b(a, a)));
    EXPECT_GT(sd, 0.0);
    EXPECT_LT(std::abs(static_cast<double>(s.calibration.b(a)) - b(a)), 5 * sd) << a;
  }
  // calibration() is the optional form: the same calibration, and the bank unchanged.
  const auto before = blob_of(bank);
  const auto cal = bank.calibration();
  ASSERT_TRUE(cal.has_value());
  EXPECT_EQ(std::memcmp(cal->R.data(), s.calibration.R.data(), 9 * sizeof(S)), 0);
  EXPECT_EQ(std::memcmp(cal->b.data(), s.calibration.b.data(), 3 * sizeof(S)), 0);
  EXPECT_EQ(blob_of(bank), before);
}

TYPED_TEST(ArrayHealthTest, WeakMotionIsRefusedAndNobodyIsJudged) {
  using S = TypeParam;
  using Bank = SensorBank<S, kN>;
  sim::ScenarioParams p;
  p.samples = 3000;
  p.seed = 8;
  p.tilt_amplitude_deg = 0;  // flat on a table, one turn of yaw
  auto flat = sim::generate<double, kN>(p);
  inject(flat, kFaulty, Inject::dead_zero, 8);
  const auto r = readings_as<S>(flat);
  Bank bank(health_options<S>());
  for (const auto& e : r) ASSERT_EQ(bank.add(e), Status::ok);
  typename Bank::Summary s;
  EXPECT_EQ(bank.solve(s), Status::weak_excitation);
  EXPECT_EQ(s.status, Status::weak_excitation);
  EXPECT_FALSE(bank.solved());
  EXPECT_FALSE(bank.calibration().has_value());
  EXPECT_EQ(s.count, 3000u);
  EXPECT_LT(s.excitation.least_spread(), S(0.05));
  const auto rep = bank.evaluate();
  EXPECT_TRUE(rep.kept().none());
  EXPECT_TRUE(rep.flagged().none());
  for (int i = 0; i < kN; ++i) {
    const std::size_t k = static_cast<std::size_t>(i);
    EXPECT_EQ(s.fault[k], Fault::not_enough_data) << i;
    EXPECT_EQ(rep.sensors[k].fault, Fault::not_enough_data) << i;
    // Each live sensor's own fit refuses the motion too.
    if (i != kFaulty) {
      EXPECT_EQ(s.fit[k], Status::weak_excitation) << i;
    }
  }
  EXPECT_EQ(bank.check(r[0]), Status::too_few_samples);
  // A dead sensor sees no motion at all, yet does not hide the others' (the figure is the
  // best-moved sensor's): with the paper's tilt the bank solves and names it.
  auto tilt = dataset<kN>(8);
  inject(tilt, kFaulty, Inject::dead_zero, 8);
  Bank moved(health_options<S>());
  for (const auto& e : readings_as<S>(tilt)) ASSERT_EQ(moved.add(e), Status::ok);
  ASSERT_EQ(moved.solve(s), Status::ok);
  EXPECT_GT(s.excitation.least_spread(), S(0.1));
  EXPECT_EQ(moved.estimator(kFaulty).excitation().least_spread(), S(0));
  EXPECT_EQ(s.fault[kFaulty], Fault::dead);
  EXPECT_NE(s.fit[kFaulty], Status::ok);
  EXPECT_EQ(s.consensus, all_but<kN>(kFaulty));
}

TYPED_TEST(ArrayHealthTest, MountingsMustBeRotations) {
  using S = TypeParam;
  using Bank = SensorBank<S, kN>;
  using Mountings = typename Bank::Mountings;
  const auto r = readings_as<S>(dataset<kN>(1, 300));
  auto refused = [&](const HealthOptions<S>& o, const Mountings& m, Status expected) {
    Bank bank(o, m);
    EXPECT_EQ(bank.options_status(), expected);
    for (const auto& e : r) EXPECT_EQ(bank.add(e), expected);
    EXPECT_EQ(bank.count(), 0u);
    EXPECT_EQ(bank.rejections().total(), 0u);
    typename Bank::Summary s;
    EXPECT_EQ(bank.solve(s), expected);
    EXPECT_EQ(s.status, expected);
    EXPECT_FALSE(bank.solved());
    EXPECT_FALSE(bank.calibration().has_value());
    typename ConsistentEstimator<S>::Summary sol;
    EXPECT_EQ(bank.unified_calibration(r, typename Bank::Mask().set(), sol), expected);
  };
  Mountings good;
  good.fill(Matrix3<S>::Identity());
  good[2] = sim::rot_z(0.5 * kPi).template cast<S>();
  good[5] = sim::rot_x(kPi).template cast<S>();
  // A rotation written with four decimals is a rotation.
  const Eigen::Matrix3d turned =
      Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  good[4] = ((turned * 1e4).array().round() / 1e4).matrix().template cast<S>();
  EXPECT_EQ(Bank(health_options<S>(), good).options_status(), Status::ok);
  Mountings bad = good;
  bad[6] *= S(1.01);  // a scale
  refused(health_options<S>(), bad, Status::invalid_argument);
  bad = good;
  bad[0](2, 2) = S(-1);  // a reflection: det −1
  refused(health_options<S>(), bad, Status::invalid_argument);
  bad = good;
  bad[7](0, 1) = S(0.01);  // a shear
  refused(health_options<S>(), bad, Status::invalid_argument);
  bad = good;
  bad[1](1, 0) = std::numeric_limits<S>::quiet_NaN();
  refused(health_options<S>(), bad, Status::invalid_argument);
  // The options come first.
  HealthOptions<S> o = health_options<S>();
  o.field_norm = S(0);
  refused(o, bad, Status::invalid_field_norm);
}

TYPED_TEST(ArrayHealthTest, SaturatedEpochsAreRefusedInBothPasses) {
  using S = TypeParam;
  using Bank = SensorBank<S, kN>;
  const auto r = readings_as<S>(dataset<kN>(2, 1000));
  S peak = S(0);
  for (const auto& e : r) peak = std::max(peak, e.cwiseAbs().maxCoeff());
  HealthOptions<S> o = health_options<S>();
  o.sensor_range = std::ceil(peak) + S(1);
  const S range = o.sensor_range;
  Bank a(o), clean(o);
  typename Bank::Readings high = r[400], low = r[400], inside = r[400];
  high(2, 5) = range;  // at the rail
  low(0, 1) = -range;
  inside(2, 5) = S(0.999) * range;
  for (std::size_t k = 0; k < r.size(); ++k) {
    ASSERT_EQ(a.add(r[k]), Status::ok);
    ASSERT_EQ(clean.add(r[k]), Status::ok);
    if (k == 400) {
      const auto blob = blob_of(a);
      EXPECT_EQ(a.add(high), Status::out_of_range);
      EXPECT_EQ(a.add(low), Status::out_of_range);
      EXPECT_EQ(blob_of(a), blob);
    }
  }
  EXPECT_EQ(a.rejections().out_of_range, 2u);
  EXPECT_EQ(a.rejections().total(), 2u);
  EXPECT_EQ(a.count(), r.size());
  EXPECT_EQ(blob_of(a), blob_of(clean));
  ASSERT_EQ(solve(a), Status::ok);
  ASSERT_EQ(solve(clean), Status::ok);
  for (std::size_t k = 0; k < r.size(); ++k) {
    ASSERT_EQ(a.check(r[k]), Status::ok);
    ASSERT_EQ(clean.check(r[k]), Status::ok);
    if (k == 220) {
      EXPECT_EQ(a.check(high), Status::out_of_range);
    }
  }
  EXPECT_EQ(a.check_refused(), 1u);
  expect_same_report(a.evaluate(), clean.evaluate());
  EXPECT_EQ(blob_of(a), blob_of(clean));
  // Just inside the range is a reading.
  Bank b(o);
  EXPECT_EQ(b.add(inside), Status::ok);
  EXPECT_EQ(b.rejections().total(), 0u);
  // Without a sensor range: every sensor's estimator takes a reading at reading_limit, and
  // beyond it the epoch is refused.
  Bank c(health_options<S>());
  ASSERT_EQ(c.add(r[0]), Status::ok);
  typename Bank::Readings big = r[1];
  big(1, 2) = Bank::reading_limit;
  EXPECT_EQ(c.add(big), Status::ok);
  big(1, 2) = S(2) * Bank::reading_limit;
  EXPECT_EQ(c.add(big), Status::out_of_range);
  EXPECT_EQ(c.count(), 2u);
  for (int i = 0; i < kN; ++i) EXPECT_EQ(c.estimator(i).count(), 2u) << i;
}

TYPED_TEST(ArrayHealthTest, SaveRestoreAcrossBothPasses) {
  using S = TypeParam;
  using Bank = SensorBank<S, kN>;
  using Other = std::conditional_t<std::is_same_v<S, float>, double, float>;
  auto d = dataset<kN>(3, 1000);
  inject(d, kFaulty, Inject::disturbed, 3);
  const auto r = readings_as<S>(d);
  HealthOptions<S> other = health_options<S>();
  other.field_norm *= S(2);
  other.window = 10;
  other.sensor_range = S(5000);
  // Pass 1, half way; the refusal is counted, not saved.
  Bank a(health_options<S>());
  for (std::size_t k = 0; k < 600; ++k) ASSERT_EQ(a.add(r[k]), Status::ok);
  typename Bank::Readings nan = r[600];
  nan(1, 1) = std::numeric_limits<S>::quiet_NaN();
  EXPECT_EQ(a.add(nan), Status::non_finite_sample);
  auto blob = blob_of(a);
  Bank b(other);
  ASSERT_EQ(b.restore(blob.data(), blob.size()), Status::ok);
  EXPECT_EQ(blob_of(b), blob);
  EXPECT_EQ(b.count(), 600u);
  EXPECT_EQ(b.options().window, 50u);
  EXPECT_EQ(b.options().field_norm, a.options().field_norm);
  EXPECT_EQ(b.rejections().total(), 0u);
  EXPECT_EQ(a.rejections().total(), 1u);
  for (std::size_t k = 600; k < r.size(); ++k) {
    ASSERT_EQ(a.add(r[k]), Status::ok);
    ASSERT_EQ(b.add(r[k]), Status::ok);
  }
  typename Bank::Summary sa, sb;
  ASSERT_EQ(a.solve(sa), Status::ok);
  ASSERT_EQ(b.solve(sb), Status::ok);
  EXPECT_EQ(std::memcmp(sa.calibration.R.data(), sb.calibration.R.data(), 9 * sizeof(S)), 0);
  EXPECT_EQ(std::memcmp(sa.calibration.b.data(), sb.calibration.b.data(), 3 * sizeof(S)), 0);
  EXPECT_EQ(sa.fault, sb.fault);
  EXPECT_EQ(blob_of(b), blob_of(a));
  // Pass 2, stopped mid-window: a bank with invalid options takes the whole state.
  for (std::size_t k = 0; k < 333; ++k) ASSERT_EQ(a.check(r[k]), Status::ok);
  blob = blob_of(a);
  Bank c;
  EXPECT_EQ(c.options_status(), Status::invalid_field_norm);
  ASSERT_EQ(c.restore(blob.data(), blob.size()), Status::ok);
  EXPECT_EQ(c.options_status(), Status::ok);
  EXPECT_TRUE(c.solved());
  EXPECT_EQ(c.check_epochs(), 333u);
  expect_same_report(c.evaluate(), a.evaluate());
  for (std::size_t k = 333; k < r.size(); ++k) {
    ASSERT_EQ(a.check(r[k]), Status::ok);
    ASSERT_EQ(c.check(r[k]), Status::ok);
  }
  const auto rep = c.evaluate();
  expect_same_report(rep, a.evaluate());
  EXPECT_EQ(rep.sensors[kFaulty].fault, Fault::disturbed);
  EXPECT_EQ(blob_of(c), blob_of(a));
  // Refused, the bank untouched: damage, truncation, a bank of another N or scalar type.
  Bank e(other);
  const auto untouched = blob_of(e);
  for (const std::size_t at : {std::size_t{20}, blob.size() / 2, blob.size() - 10}) {
    auto bad = blob;
    bad[at] ^= 0x04;
    EXPECT_EQ(e.restore(bad.data(), bad.size()), Status::corrupt_state) << at;
  }
  EXPECT_EQ(e.restore(blob.data(), blob.size() - 1), Status::corrupt_state);
  SensorBank<S, 4> four(health_options<S>());
  for (std::size_t k = 0; k < 200; ++k)
    ASSERT_EQ(four.add(Eigen::Matrix<S, 3, 4>(r[k].template leftCols<4>())), Status::ok);
  auto foreign = blob_of(four);
  foreign.resize(blob.size());
  EXPECT_EQ(e.restore(foreign.data(), foreign.size()), Status::corrupt_state);
  SensorBank<Other, kN> wide(health_options<Other>());
  for (std::size_t k = 0; k < 200; ++k)
    ASSERT_EQ(wide.add(r[k].template cast<Other>()), Status::ok);
  foreign = blob_of(wide);
  foreign.resize(std::max(foreign.size(), blob.size()));
  EXPECT_EQ(e.restore(foreign.data(), foreign.size()), Status::version_mismatch);
  EXPECT_EQ(blob_of(e), untouched);
}

// --- The paper's scenario: 32 sensors, each fault in sensor 7, seeds 1..K ----------------

std::uint64_t seeds() {
  // MAGARRAY_HEALTH_SEEDS=K widens the study (default 5: seconds in the sanitizer pass).
  const char* s = std::getenv("MAGARRAY_HEALTH_SEEDS");
  const long k = s ? std::strtol(s, nullptr, 10) : 5;
  return k >= 1 ? static_cast<std::uint64_t>(k) : 5u;
}

TEST(ArrayHealthPaper, FaultFreeArrayFlagsNobody) {
  constexpr int N = 32;
  const std::uint64_t K = seeds();
  double worst_T = 0, worst_ratio = 0;
  for (std::uint64_t seed = 1; seed <= K; ++seed) {
    SCOPED_TRACE(seed);
    const auto d = dataset<N>(seed);
    SensorBank<double, N> bank(health_options<double>());
    const auto rep = judge(bank, d.readings);
    EXPECT_TRUE(rep.kept().all());
    EXPECT_TRUE(rep.flagged().none());
    for (const auto& h : rep.sensors) {
      worst_T = std::max(worst_T, h.disturbance);
      worst_ratio = std::max(worst_ratio, h.noise_ratio);
    }
  }
  std::printf(
      "fault-free, seeds 1..%llu: nobody flagged; largest T_i %.3f (threshold 4), "
      "largest sigma_i/sigma_ref %.3f (threshold 3)\n",
      static_cast<unsigned long long>(K), worst_T, worst_ratio);
}

TEST(ArrayHealthPaper, SeveralFaultsAtOnceAreEachNamed) {
  constexpr int N = 32;
  auto d = dataset<N>(1);
  inject(d, 3, Inject::dead_zero, 1);
  inject(d, 7, Inject::disturbed, 1);
  inject(d, 20, Inject::noisy, 1);
  inject(d, 29, Inject::stuck, 1);
  SensorBank<double, N> bank(health_options<double>());
  const auto rep = judge(bank, d.readings);
  EXPECT_EQ(rep.sensors[3].fault, Fault::dead);
  EXPECT_EQ(rep.sensors[7].fault, Fault::disturbed);
  EXPECT_EQ(rep.sensors[20].fault, Fault::noisy);
  EXPECT_EQ(rep.sensors[29].fault, Fault::stuck);
  std::bitset<N> flagged;
  for (const int i : {3, 7, 20, 29}) flagged.set(static_cast<std::size_t>(i));
  EXPECT_EQ(rep.flagged(), flagged);
  EXPECT_EQ(rep.kept(), ~flagged);
  const auto e = unified_errors(bank, d.readings, rep.kept(), d.truth);
  EXPECT_LT(e.e_R, 0.01);
  EXPECT_LT(e.e_b, 0.002);
}

TEST(ArrayHealthPaper, EachFaultIsNamedAndExcluded) {
  // Paper tilt motion (eq. 31), M = 3000: each sensor's own fit is good enough.
  constexpr int N = 32;
  constexpr int faulty = 7;
  constexpr int F = 5;
  const std::uint64_t K = seeds();
  const Inject faults[F] = {Inject::dead_zero, Inject::dead_constant, Inject::stuck, Inject::noisy,
                            Inject::disturbed};
  const auto kept = all_but<N>(faulty);
  std::bitset<N> all;
  all.set();
  double worst_R[F] = {}, worst_b[F] = {}, worst_R_all[F] = {}, worst_b_all[F] = {};
  std::printf("%-18s %-5s %-10s %9s %9s %9s %9s %12s\n", "fault", "seed", "named", "T_7",
              "sig7/ref", "eR ratio", "eb ratio", "eR ratio all");
  for (std::uint64_t seed = 1; seed <= K; ++seed) {
    const auto clean = dataset<N>(seed);
    SensorBank<double, N> bank(health_options<double>());
    // The fault-free runs: over the kept sensors (sensor 7 left out), and over all 32.
    const auto e0 = unified_errors(bank, clean.readings, kept, clean.truth);
    const auto ea0 = unified_errors(bank, clean.readings, all, clean.truth);
    for (int fi = 0; fi < F; ++fi) {
      const Inject f = faults[fi];
      SCOPED_TRACE(std::string(name(f)) + ", seed " + std::to_string(seed));
      auto d = clean;
      inject(d, faulty, f, seed);
      bank.reset();
      const auto rep = judge(bank, d.readings);
      const auto& h = rep.sensors[faulty];
      // (1) exactly sensor 7 is named, with the right reason.
      EXPECT_EQ(h.fault, expected_fault(f)) << describe(h.fault);
      EXPECT_EQ(rep.flagged(), only<N>(faulty));
      EXPECT_EQ(rep.kept(), kept);
      // (2) the unified calibration over the kept sensors against the fault-free run over the
      // same sensors (same seed), both judged against the kept sensors' truth.
      const auto e = unified_errors(bank, d.readings, rep.kept(), d.truth);
      const double rR = e.e_R / e0.e_R, rb = e.e_b / e0.e_b;
      EXPECT_LE(rR, 1.5);
      EXPECT_LE(rb, 1.5);
      worst_R[fi] = std::max(worst_R[fi], rR);
      worst_b[fi] = std::max(worst_b[fi], rb);
      // What exclusion buys: all 32 averaged, faulty data vs fault-free data (all-32 truth).
      const auto ea = unified_errors(bank, d.readings, all, d.truth);
      worst_R_all[fi] = std::max(worst_R_all[fi], ea.e_R / ea0.e_R);
      worst_b_all[fi] = std::max(worst_b_all[fi], ea.e_b / ea0.e_b);
      std::printf("%-18s %-5llu %-10s %9.3g %9.3f %9.3f %9.3f %12.3g\n", name(f),
                  static_cast<unsigned long long>(seed), to_string(h.fault),
                  static_cast<double>(h.disturbance), static_cast<double>(h.noise_ratio), rR, rb,
                  ea.e_R / ea0.e_R);
    }
  }
  for (int fi = 0; fi < F; ++fi) {
    const Inject f = faults[fi];
    std::printf(
        "%-18s worst over seeds 1..%llu: e_R ratio %.3f, e_b ratio %.3f (kept sensors); "
        "without exclusion %.3g, %.3g\n",
        name(f), static_cast<unsigned long long>(K), worst_R[fi], worst_b[fi], worst_R_all[fi],
        worst_b_all[fi]);
    // A dead or stuck sensor kept in the average breaks the unified model outright. Extra
    // white noise, or a zero-mean local field uncorrelated with the motion, mostly averages
    // out over 32 sensors (printed above, not asserted): the health check names them anyway.
    if (f != Inject::noisy && f != Inject::disturbed) {
      EXPECT_GT(worst_R_all[fi], 10.0) << name(f) << ": keeping it should break the calibration";
    }
  }
}

}  // namespace
}  // namespace magarray
