// The plain reference AKF (reference_akf.hpp) in the speed suite, in a translation unit of
// its own: GCC's inliner shares one growth budget over a unit, so in bench_speed.cpp the
// yardstick's code depended on the size of the library code around it (a Matrix9 kernel of
// its P update left out of line cost it 20% in double). Here it depends on itself alone.
#include <benchmark/benchmark.h>

#include <cstddef>

#include "bench_data.hpp"
#include "reference_akf.hpp"

namespace {

using namespace magarray;
using bench::samples;

// The plain transcription of eqs. 20-24, same data, same restarts.
template <class S>
void BM_ReferenceAkfUpdate(benchmark::State& state) {
  const auto& s = samples<S>();
  bench::ReferenceAkf<S> akf;
  std::size_t k = 0;
  for (auto _ : state) {
    akf.update(s[k]);
    benchmark::DoNotOptimize(akf.x().data());
    if (++k == s.size()) {
      k = 0;
      akf = bench::ReferenceAkf<S>();
    }
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()));
  // Whether the plain filter still holds finite numbers at the end (NaN arithmetic
  // would make its timing meaningless).
  state.counters["finite"] = detail::all_finite(akf.x()) ? 1.0 : 0.0;
}

// The whole run: 3000 updates, then its x read (the reference's estimate is always
// current), beside the library's 3000 updates and calibration() (BM_AkfWholeRun).
template <class S>
void BM_ReferenceAkfWholeRun(benchmark::State& state) {
  const auto& s = samples<S>();
  for (auto _ : state) {
    bench::ReferenceAkf<S> akf;
    for (const auto& m : s) akf.update(m);
    Vector9<S> x = akf.x();
    benchmark::DoNotOptimize(x.data());
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * s.size()));
}

BENCHMARK_TEMPLATE(BM_ReferenceAkfWholeRun, float);
BENCHMARK_TEMPLATE(BM_ReferenceAkfWholeRun, double);
BENCHMARK_TEMPLATE(BM_ReferenceAkfUpdate, float);
BENCHMARK_TEMPLATE(BM_ReferenceAkfUpdate, double);

}  // namespace
