// The simulator's scenarios from Python (sim/scenario.hpp), as `magarray simulate` runs them.
#include "binding.hpp"

#include <magarray/sim/scenario.hpp>

#include <nanobind/eigen/dense.h>
#include <nanobind/stl/string.h>

#include <Eigen/Core>

#include <cmath>
#include <initializer_list>
#include <vector>

namespace magarray::python {

namespace {

/// `v` as a float64 numpy array of `shape` that owns it.
nb::ndarray<nb::numpy, double> owned(std::vector<double>&& v,
                                     std::initializer_list<std::size_t> shape) {
  auto* heap = new std::vector<double>(std::move(v));
  nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<double>*>(p); });
  return nb::ndarray<nb::numpy, double>(heap->data(), shape, owner);
}

}  // namespace

/// The paper's scenario or its full-sphere variant (sim/scenario.hpp), as `magarray simulate`
/// runs it: every epoch's readings (N, S, 3), the noise-free board-frame field (N, 3), the
/// times, and the truth (per sensor C_i, b_i, the true mounting; the unified C̄, b̄, R̄).
nb::dict simulate(const std::string& scenario, int sensors, std::uint64_t samples,
                  std::uint64_t seed, double noise_sigma, double soft_iron_std,
                  double mounting_std_deg, double tilt_amplitude_deg, double field_norm,
                  double bias_std, double rate_hz) {
  namespace sim = magarray::sim;
  sim::ScenarioParams p;
  if (scenario == "paper")
    p.motion = sim::Motion::paper_tilt;
  else if (scenario == "full-sphere")
    p.motion = sim::Motion::full_sphere;
  else
    throw nb::value_error(
        ("scenario: unknown scenario '" + scenario + "' (paper, full-sphere)").c_str());
  const auto finite_non_negative = [](double v) { return std::isfinite(v) && v >= 0; };
  if (samples < 1) throw nb::value_error("samples: at least 1");
  if (!finite_non_negative(noise_sigma) || !finite_non_negative(soft_iron_std) ||
      !finite_non_negative(mounting_std_deg) || !finite_non_negative(bias_std))
    throw nb::value_error("standard deviations must be finite and non-negative");
  if (!(std::isfinite(field_norm) && field_norm > 0)) throw nb::value_error("field_norm: positive");
  if (!(std::isfinite(rate_hz) && rate_hz > 0)) throw nb::value_error("rate_hz: positive");
  if (!std::isfinite(tilt_amplitude_deg)) throw nb::value_error("tilt_amplitude_deg: finite");
  p.samples = samples;
  p.seed = seed;
  p.noise_std = noise_sigma;
  p.soft_iron_std = soft_iron_std;
  p.mounting_std_deg = mounting_std_deg;
  p.tilt_amplitude_deg = tilt_amplitude_deg;
  p.field_norm = field_norm;
  p.bias_std = bias_std;
  p.rate_hz = rate_hz;
  nb::dict d;
  with_sensor_count(sensors, [&](auto N_) {
    constexpr int N = decltype(N_)::value;
    sim::Scenario<double, N> sc(p);
    const auto truth = sc.truth();
    const std::size_t n = samples, S = static_cast<std::size_t>(N);
    std::vector<double> readings(n * S * 3), field(n * 3), t(n);
    {
      nb::gil_scoped_release release;
      sim::Epoch<double, N> e;
      for (std::size_t k = 0; sc.next(e); ++k) {
        Eigen::Map<Eigen::Matrix<double, 3, N>>(readings.data() + 3 * S * k) = e.readings;
        Eigen::Map<Eigen::Vector3d>(field.data() + 3 * k) = e.field_body;
        t[k] = e.t;
      }
    }
    std::vector<double> C(S * 9), b(S * 3), mount(S * 9);
    for (std::size_t i = 0; i < S; ++i) {
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(C.data() + 9 * i) =
          truth.sensors[i].C;
      Eigen::Map<Eigen::Vector3d>(b.data() + 3 * i) = truth.sensors[i].b;
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(mount.data() + 9 * i) =
          truth.sensors[i].mounting;
    }
    d["readings"] = owned(std::move(readings), {n, S, 3});
    d["field_body"] = owned(std::move(field), {n, 3});
    d["t"] = owned(std::move(t), {n});
    d["C"] = owned(std::move(C), {S, 3, 3});
    d["b"] = owned(std::move(b), {S, 3});
    d["mounting"] = owned(std::move(mount), {S, 3, 3});
    d["C_bar"] = Eigen::Matrix3d(truth.C_bar);
    d["b_bar"] = Eigen::Vector3d(truth.b_bar);
    d["R_bar"] = Eigen::Matrix3d(truth.R_bar);
    d["field_nav"] = Eigen::Vector3d(truth.field_nav);
    d["field_norm"] = truth.field_norm;
  });
  return d;
}

}  // namespace magarray::python
