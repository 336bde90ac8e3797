// Helpers for the adaptive Kalman filter's tests: scenario runs and their errors against the truth.
#pragma once

#include <magarray/akf.hpp>
#include <magarray/array_model.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/scenario.hpp>

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <optional>
#include <vector>

namespace magarray::test {

template <class S>
using Filter = AdaptiveKalmanFilter<S>;

/// x̂, P, Λ and the count bit for bit: the filter's estimate, whatever its options.
template <class S>
bool same_estimate(const Filter<S>& a, const Filter<S>& b) {
  const Matrix9<S> Pa = a.normalized_P(), Pb = b.normalized_P();
  return std::memcmp(a.normalized_x().data(), b.normalized_x().data(), 9 * sizeof(S)) == 0 &&
         std::memcmp(Pa.data(), Pb.data(), 81 * sizeof(S)) == 0 &&
         a.normalized_lambda() == b.normalized_lambda() && a.count() == b.count() &&
         a.centre() == b.centre();
}

/// Which stream of the 32-sensor scenario the filter sees.
enum class Source { sensor1, array };

/// One run of the paper's scenario, as the samples the filter gets (in S) and the truth (double).
template <class S>
struct Run {
  std::vector<Vector3<S>> samples;
  std::vector<Eigen::Vector3d> field_body;
  Eigen::Matrix3d R;  ///< R_sensor(0) or R_bar
  Eigen::Vector3d b;  ///< b_sensor(0) or b_bar
  double F = 0;
};

/// Sensor #1 is column 0; the array is the unified average computed in S (as a device would).
template <class S>
Run<S> scenario_run(const sim::ScenarioParams& p, Source src) {
  Run<S> run;
  const auto truth = sim::Scenario<double, 32>(p).truth();  // double truth, same draws
  run.R = src == Source::sensor1 ? truth.R_sensor(0) : truth.R_bar;
  run.b = src == Source::sensor1 ? truth.b_sensor(0) : truth.b_bar;
  run.F = p.field_norm;
  sim::Scenario<S, 32> sc(p);
  sim::Epoch<S, 32> e;
  run.samples.reserve(static_cast<std::size_t>(p.samples));
  while (sc.next(e)) {
    run.samples.push_back(src == Source::sensor1 ? Vector3<S>(e.readings.col(0))
                                                 : *unified_average(e.readings));
    run.field_body.push_back(e.field_body.template cast<double>());
  }
  return run;
}

template <class S>
Run<S> paper_run(std::uint64_t seed, std::uint64_t M, Source src) {
  sim::ScenarioParams p;
  p.seed = seed;
  p.samples = M;
  return scenario_run<S>(p, src);
}

/// 3000 samples of the paper's motion (the array's average) with a given tilt amplitude
/// and yaw sweep.
template <class S>
Run<S> motion_run(double tilt_deg, double yaw_turns, std::uint64_t seed = 1) {
  sim::ScenarioParams p;
  p.seed = seed;
  p.samples = 3000;
  p.tilt_amplitude_deg = tilt_deg;
  p.yaw_turns = yaw_turns;
  return scenario_run<S>(p, Source::array);
}

template <class S>
typename AdaptiveKalmanFilter<S>::Options akf_options(double F, AkfForm form = AkfForm::automatic) {
  typename AdaptiveKalmanFilter<S>::Options o;
  o.field_norm = static_cast<S>(F);
  o.form = form;
  return o;
}

/// Feeds every sample; the first refusal, or ok.
template <class Estimator, class S>
Status feed(Estimator& f, const std::vector<Vector3<S>>& samples) {
  for (const auto& m : samples) {
    const Status s = f.add(m);
    if (s != Status::ok) return s;
  }
  return Status::ok;
}

/// e_R and e_b (eqs. 32-33) in double against the run's truth.
struct Errors {
  double e_R;
  double e_b;
};
template <class S>
Errors errors(const Calibration<S>& cal, const Run<S>& run) {
  const Calibration<double> c = cal.template cast<double>();
  return {error_R(c.R, run.R), error_b(c.b, run.b, run.F)};
}

/// Std of the normalized calibrated magnitude over the run's samples (in double).
template <class S>
double magnitude_std(const Calibration<double>& cal, const Run<S>& run) {
  RunningStats<double> st;
  for (const auto& m : run.samples)
    st.add(normalized_magnitude(cal, Eigen::Vector3d(m.template cast<double>())));
  return st.std();
}

inline double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n == 0 ? 0.0 : 0.5 * (v[(n - 1) / 2] + v[n / 2]);
}

/// An estimator's whole state as bytes (its save()), to compare states bit for bit.
template <class Estimator>
std::vector<std::uint8_t> state_blob(const Estimator& f) {
  std::vector<std::uint8_t> blob(Estimator::state_bytes);
  EXPECT_EQ(f.save(blob.data(), blob.size()), Status::ok);
  return blob;
}

}  // namespace magarray::test
