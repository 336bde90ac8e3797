// The data of the speed suites (bench_speed.cpp, bench_reference.cpp): one paper-scenario
// run, shared by every benchmark of the executable.
#pragma once

#include <magarray/sim/dataset.hpp>

#include <cstdint>
#include <vector>

namespace magarray::bench {

inline constexpr double kF = 491.682;
inline constexpr std::uint64_t kRun = 3000;  // the paper's M: one cycle of the streaming benchmarks

// One paper-scenario run (32-sensor average), reused cyclically by every benchmark.
template <class S>
const std::vector<Vector3<S>>& samples() {
  static const std::vector<Vector3<S>> s = [] {
    sim::ScenarioParams p;
    p.samples = kRun;
    return sim::generate<S, 32>(p).average();
  }();
  return s;
}

template <class S>
const std::vector<Eigen::Matrix<S, 3, 32>>& epochs() {
  static const std::vector<Eigen::Matrix<S, 3, 32>> e = [] {
    sim::ScenarioParams p;
    p.samples = 1024;
    return sim::generate<S, 32>(p).readings;
  }();
  return e;
}

}  // namespace magarray::bench
