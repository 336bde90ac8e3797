// Google Benchmark speed suite of the Ceres ML reference solver: single sensor at
// M = 300, 3000, 30000 and the joint 32-sensor solve at M = 3000, beside a full AKF run
// (M updates and the solve, by magarray::calibrate) on the same data, so the report can
// give ML / AKF ratios measured side by side. The growth exponent of time vs M is fitted
// by the report.
#include <magarray/calibrate.hpp>
#include <magarray/ceres/ml.hpp>
#include <magarray/ceres/ml_array.hpp>
#include <magarray/sim/dataset.hpp>

#include <benchmark/benchmark.h>

#include <map>
#include <vector>

namespace {

using namespace magarray;

// One paper-scenario run per M (seed 1), generated once.
const sim::Dataset<double, 32>& dataset(std::uint64_t M) {
  static std::map<std::uint64_t, sim::Dataset<double, 32>> cache;
  auto it = cache.find(M);
  if (it == cache.end()) {
    sim::ScenarioParams p;
    p.samples = M;
    it = cache.emplace(M, sim::generate<double, 32>(p)).first;
  }
  return it->second;
}

const std::vector<Eigen::Vector3d>& sensor1(std::uint64_t M) {
  static std::map<std::uint64_t, std::vector<Eigen::Vector3d>> cache;
  auto it = cache.find(M);
  if (it == cache.end()) it = cache.emplace(M, dataset(M).sensor(0)).first;
  return it->second;
}

MLOptions ml_options() {
  MLOptions o;
  o.field_norm = sim::ScenarioParams{}.field_norm;
  o.compute_covariance = false;  // the solve alone
  return o;
}

// Single-sensor ML (sensor #1), one full solve per iteration.
void BM_MLSensor(benchmark::State& state) {
  const auto M = static_cast<std::uint64_t>(state.range(0));
  const auto& s = sensor1(M);
  const MLOptions o = ml_options();
  int failed = 0, iterations = 0;
  for (auto _ : state) {
    const MLResult r = ml_calibrate(s, o);
    failed += r.status != Status::ok;
    iterations = r.report.iterations;
    benchmark::DoNotOptimize(r.calibration);
  }
  state.counters["M"] = static_cast<double>(M);
  state.counters["failed"] = failed;
  state.counters["lm_iterations"] = iterations;
}

// Joint ML of the 32 sensors (shared directions, per-sensor C_i, b_i).
void BM_MLArray32(benchmark::State& state) {
  const auto M = static_cast<std::uint64_t>(state.range(0));
  const auto& d = dataset(M);
  MLArrayOptions o;
  o.field_norm = sim::ScenarioParams{}.field_norm;
  o.compute_covariance = false;
  int failed = 0, iterations = 0;
  for (auto _ : state) {
    const MLArrayResult r = ml_calibrate_array(d.readings, o);
    failed += r.status != Status::ok;
    iterations = r.report.iterations;
    benchmark::DoNotOptimize(r.unified);
  }
  state.counters["M"] = static_cast<double>(M);
  state.counters["failed"] = failed;
  state.counters["lm_iterations"] = iterations;
}

// The library AKF over the same sensor #1 run through the batch entry point: one pass of M
// updates in the filter's own frame, then its solve (no second pass).
void BM_AkfRun(benchmark::State& state) {
  const auto M = static_cast<std::uint64_t>(state.range(0));
  const auto& s = sensor1(M);
  CalibrateOptions<double> o;
  o.method = Method::akf;
  o.field_norm = sim::ScenarioParams{}.field_norm;
  o.akf_frame_from_data = false;
  o.assess = false;
  int failed = 0;
  for (auto _ : state) {
    CalibrateSummary<double> summary;
    failed +=
        calibrate(o, s.begin(), s.end(), &summary) != Status::ok || summary.rejections.total() > 0;
    benchmark::DoNotOptimize(summary.calibration);
  }
  state.counters["M"] = static_cast<double>(M);
  state.counters["failed"] = failed;
}

BENCHMARK(BM_MLSensor)->Arg(300)->Arg(3000)->Arg(30000)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_MLArray32)->Arg(3000)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_AkfRun)->Arg(300)->Arg(3000)->Arg(30000)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
