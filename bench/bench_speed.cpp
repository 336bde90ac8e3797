// Google Benchmark speed suite: AKF update (beside the plain reference AKF of
// bench_reference.cpp), consistent add, calibration(), and the 32-sensor unified average;
// float and double.
//
// Every streaming benchmark cycles over one paper-scenario run of kRun samples and
// restarts its estimator at the end of each cycle (amortized over kRun updates), so
// every filter always sees the data it was built for and never runs away numerically.
// Run with --benchmark_repetitions and --benchmark_enable_random_interleaving: the
// report compares medians measured side by side in the same run.
#include <magarray/akf.hpp>
#include <magarray/array_model.hpp>
#include <magarray/consistent.hpp>

#include <benchmark/benchmark.h>

#include <cstddef>
#include <vector>

#include "bench_data.hpp"

namespace {

using namespace magarray;
using bench::epochs;
using bench::kF;
using bench::samples;

template <class S>
typename AdaptiveKalmanFilter<S>::Options akf_options() {
  typename AdaptiveKalmanFilter<S>::Options o;
  o.field_norm = static_cast<S>(kF);
  return o;
}

/// update() over the samples, one per iteration (latency bound: each step needs the last x̂,
/// P), restarting the filter at the end of each cycle.
template <class S>
void akf_update_loop(benchmark::State& state, const typename AdaptiveKalmanFilter<S>::Options& o) {
  const auto& s = samples<S>();
  AdaptiveKalmanFilter<S> akf(o);
  std::size_t k = 0;
  std::size_t refused = 0;
  for (auto _ : state) {
    const Status st = akf.update(s[k]);
    benchmark::DoNotOptimize(st);
    refused += st != Status::ok;
    if (++k == s.size()) {
      k = 0;
      akf.reset();
    }
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()));
  state.counters["refused"] = static_cast<double>(refused);
}

// Library AKF with default options.
template <class S>
void BM_AkfUpdate(benchmark::State& state) {
  akf_update_loop<S>(state, akf_options<S>());
}

/// update() under forgetting (λ_f = 0.999) in either form: the information form's weighted
/// sums against the U-D recursion's P ← P/λ_f.
template <class S, AkfForm Form>
void BM_AkfUpdateForgetting(benchmark::State& state) {
  auto o = akf_options<S>();
  o.forgetting = S(0.999);
  o.form = Form;
  akf_update_loop<S>(state, o);
}

template <class S>
void BM_AkfCalibration(benchmark::State& state) {
  AdaptiveKalmanFilter<S> akf(akf_options<S>());
  for (const auto& m : samples<S>()) (void)akf.update(m);
  for (auto _ : state) {
    auto cal = akf.calibration();
    benchmark::DoNotOptimize(cal);
  }
}

// Deferred work counts: one whole run, 3000 updates and then calibration() (which the
// information form's lazy solve makes the costly part), beside the reference's 3000
// updates and a read of its x (BM_ReferenceAkfWholeRun, bench_reference.cpp).
template <class S>
void BM_AkfWholeRun(benchmark::State& state) {
  const auto& s = samples<S>();
  AdaptiveKalmanFilter<S> akf(akf_options<S>());
  std::size_t refused = 0, failed = 0;
  for (auto _ : state) {
    akf.reset();
    for (const auto& m : s) refused += akf.update(m) != Status::ok;
    auto cal = akf.calibration();
    failed += !cal;
    benchmark::DoNotOptimize(cal);
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * s.size()));
  state.counters["refused"] = static_cast<double>(refused);
  state.counters["failed"] = static_cast<double>(failed);
}

template <class S>
typename ConsistentEstimator<S>::Options consistent_options(bool least_squares) {
  typename ConsistentEstimator<S>::Options o;
  o.field_norm = static_cast<S>(kF);
  if (least_squares) o.noise_variance = S(0);
  return o;
}

template <class S>
void BM_ConsistentAdd(benchmark::State& state) {
  const auto& s = samples<S>();
  ConsistentEstimator<S> est(consistent_options<S>(false));
  std::size_t k = 0;
  std::size_t refused = 0;
  for (auto _ : state) {
    const Status st = est.add(s[k]);
    benchmark::DoNotOptimize(st);
    refused += st != Status::ok;
    if (++k == s.size()) {
      k = 0;
      est.reset();
    }
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()));
  state.counters["refused"] = static_cast<double>(refused);
}

// calibration() with σ² estimated (the default: root search + solve), and with σ² = 0 (LS).
template <class S>
void BM_ConsistentCalibration(benchmark::State& state) {
  ConsistentEstimator<S> est(consistent_options<S>(false));
  for (const auto& m : samples<S>()) (void)est.add(m);
  for (auto _ : state) {
    auto cal = est.calibration();
    benchmark::DoNotOptimize(cal);
  }
}

template <class S>
void BM_LeastSquaresCalibration(benchmark::State& state) {
  ConsistentEstimator<S> est(consistent_options<S>(true));
  for (const auto& m : samples<S>()) (void)est.add(m);
  for (auto _ : state) {
    auto cal = est.calibration();
    benchmark::DoNotOptimize(cal);
  }
}

// unified_average: identity mounting, all sensors valid (ns per epoch of 32 sensors).
template <class S>
void BM_UnifiedAverage32(benchmark::State& state) {
  const auto& e = epochs<S>();
  std::size_t k = 0;
  for (auto _ : state) {
    auto avg = unified_average(e[k]);
    benchmark::DoNotOptimize(avg);
    if (++k == e.size()) k = 0;
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()));
}

// SensorArray::average: nominal mounting rotations applied, validity mask checked.
template <class S>
void BM_SensorArrayAverage32(benchmark::State& state) {
  const auto& e = epochs<S>();
  SensorArray<S, 32> array;
  std::size_t k = 0;
  for (auto _ : state) {
    auto avg = array.average(e[k]);
    benchmark::DoNotOptimize(avg);
    if (++k == e.size()) k = 0;
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()));
}

BENCHMARK_TEMPLATE(BM_AkfUpdate, float);
BENCHMARK_TEMPLATE(BM_AkfUpdate, double);
BENCHMARK_TEMPLATE(BM_AkfUpdateForgetting, float, AkfForm::information);
BENCHMARK_TEMPLATE(BM_AkfUpdateForgetting, float, AkfForm::ud);
BENCHMARK_TEMPLATE(BM_AkfUpdateForgetting, double, AkfForm::information);
BENCHMARK_TEMPLATE(BM_AkfUpdateForgetting, double, AkfForm::ud);
BENCHMARK_TEMPLATE(BM_AkfWholeRun, float);
BENCHMARK_TEMPLATE(BM_AkfWholeRun, double);
BENCHMARK_TEMPLATE(BM_AkfCalibration, float);
BENCHMARK_TEMPLATE(BM_AkfCalibration, double);
BENCHMARK_TEMPLATE(BM_ConsistentAdd, float);
BENCHMARK_TEMPLATE(BM_ConsistentAdd, double);
BENCHMARK_TEMPLATE(BM_ConsistentCalibration, float);
BENCHMARK_TEMPLATE(BM_ConsistentCalibration, double);
BENCHMARK_TEMPLATE(BM_LeastSquaresCalibration, float);
BENCHMARK_TEMPLATE(BM_LeastSquaresCalibration, double);
BENCHMARK_TEMPLATE(BM_UnifiedAverage32, float);
BENCHMARK_TEMPLATE(BM_UnifiedAverage32, double);
BENCHMARK_TEMPLATE(BM_SensorArrayAverage32, float);
BENCHMARK_TEMPLATE(BM_SensorArrayAverage32, double);

}  // namespace

BENCHMARK_MAIN();
