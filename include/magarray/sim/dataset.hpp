// A whole scenario run collected in memory, for tests, studies and tools (allocates).
#pragma once

#include <magarray/sim/scenario.hpp>

#include <vector>

namespace magarray::sim {

/// Every epoch of a scenario run plus its truth. Unlike the rest of magarray
/// this allocates (std::vector): it is for offline studies, not for a device.
template <class S, int N>
struct Dataset {
  std::vector<Eigen::Matrix<S, 3, N>> readings;  ///< per epoch, column i = sensor i, mG
  std::vector<Vector3<S>> field_body;            ///< per epoch, noise-free m^b, mG
  ScenarioTruth<S, N> truth;

  /// Sensor i's readings alone (i = 0 is the paper's sensor #1).
  std::vector<Vector3<S>> sensor(int i) const {
    std::vector<Vector3<S>> out;
    out.reserve(readings.size());
    for (const auto& r : readings) out.push_back(r.col(i));
    return out;
  }
  /// Unified average over all N sensors, identity nominal mounting (eqs. 6-7).
  std::vector<Vector3<S>> average() const {
    std::vector<Vector3<S>> out;
    out.reserve(readings.size());
    for (const auto& r : readings) out.push_back(*unified_average(r));  // sim data are finite
    return out;
  }
};

template <class S, int N>
Dataset<S, N> generate(const ScenarioParams& p) {
  Scenario<S, N> sc(p);
  Dataset<S, N> d;
  d.truth = sc.truth();
  d.readings.reserve(static_cast<std::size_t>(p.samples));
  d.field_body.reserve(static_cast<std::size_t>(p.samples));
  Epoch<S, N> e;
  while (sc.next(e)) {
    d.readings.push_back(e.readings);
    d.field_body.push_back(e.field_body);
  }
  return d;
}

}  // namespace magarray::sim
