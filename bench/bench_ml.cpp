// Speed of the Ceres maximum-likelihood solvers on the paper's scenario (sensor #1, and the joint array).
#include <magarray/ceres/ml.hpp>
#include <magarray/ceres/ml_array.hpp>
#include <magarray/sim/dataset.hpp>

#include <benchmark/benchmark.h>

#include <cstdint>

namespace {

constexpr int kN = 32;

magarray::sim::Dataset<double, kN> paper_data(std::int64_t M) {
  magarray::sim::ScenarioParams p;
  p.samples = static_cast<std::uint64_t>(M);
  p.seed = 1;
  return magarray::sim::generate<double, kN>(p);
}

// Single-sensor ML of sensor #1, built-in start, covariance included: the whole call.
void BM_ml_single(benchmark::State& state) {
  const auto d = paper_data(state.range(0));
  const auto m = d.sensor(0);
  magarray::MLOptions o;
  o.field_norm = d.truth.field_norm;
  int iterations = 0;
  for (auto _ : state) {
    const magarray::MLResult r = magarray::ml_calibrate(m, o);
    if (!r.ok()) state.SkipWithError("ML did not converge");
    iterations = r.report.iterations;
    benchmark::DoNotOptimize(r.calibration);
  }
  state.counters["lm_iterations"] = iterations;
}
BENCHMARK(BM_ml_single)->Arg(300)->Arg(3000)->Arg(30000)->Unit(benchmark::kMillisecond);

// Joint ML of the 32-sensor array (unified start, joint solve, joint covariance).
void BM_ml_array(benchmark::State& state) {
  const auto d = paper_data(state.range(0));
  magarray::MLArrayOptions o;
  o.field_norm = d.truth.field_norm;
  for (auto _ : state) {
    const magarray::MLArrayResult r = magarray::ml_calibrate_array(d.readings, o);
    if (!r.ok()) state.SkipWithError("joint ML did not converge");
    benchmark::DoNotOptimize(r.unified);
  }
}
BENCHMARK(BM_ml_array)->Arg(3000)->Unit(benchmark::kMillisecond)->Iterations(3);

}  // namespace
