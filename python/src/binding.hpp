// What the extension module's translation units share: the array types the Python layer
// hands over, the sensor-count dispatch, and the functions defined apart from _magarray.cpp
// (the 64 fixed-size instantiations of the array and the simulator compile in parallel).
#pragma once

#include "sensor_count.hpp"

#include <magarray/calibrate.hpp>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <cstddef>
#include <optional>
#include <string>
#include <type_traits>
#include <utility>

namespace magarray::python {

namespace nb = nanobind;

/// Samples as the Python layer hands them on: float64, C-contiguous, N rows of x, y, z.
using Samples = nb::ndarray<const double, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;
using Output = nb::ndarray<nb::numpy, double, nb::shape<-1, 3>>;
/// An array's epochs, (N, S, 3), and its sensors' nominal mountings, (S, 3, 3).
using ArraySamples = nb::ndarray<const double, nb::shape<-1, -1, 3>, nb::c_contig, nb::device::cpu>;
using Mountings = nb::ndarray<const double, nb::shape<-1, 3, 3>, nb::c_contig, nb::device::cpu>;

/// The program's sensor-count dispatch (tools/src/sensor_count.hpp): calls
/// f(std::integral_constant<int, N>{}) with N == n; a count beyond the program's (1 to
/// tool::max_sensors) is a ValueError.
template <class F>
void with_sensor_count(int n, F&& f) {
  if (n < 1 || n > tool::max_sensors)
    throw nb::value_error(("samples: " + std::to_string(n) + " sensors; at most " +
                           std::to_string(tool::max_sensors) + " are supported")
                              .c_str());
  tool::with_sensor_count(n, std::forward<F>(f));
}

/// The program's options for calibrate(): the defaults of CalibrateOptions, F (0: unknown),
/// σ² (raw units², of the samples fitted) if known, the sensor's full scale (0: none).
magarray::CalibrateOptions<double> options_of(const std::string& method, double field_norm,
                                              std::optional<double> noise_variance,
                                              double sensor_range);
/// The summary as the Python layer reads it; σ is per sensor (see the definition).
nb::dict summary_of(const magarray::CalibrateSummary<double>& s, const std::string& method,
                    int sensors);
/// magarray::calibrate() over n rows of x, y, z at `data`, with the GIL released.
magarray::CalibrateSummary<double> calibrate_rows(const magarray::CalibrateOptions<double>& o,
                                                  const double* data, std::size_t n);

/// The unified model of an array's (N, S, 3) epochs (array.cpp).
nb::dict calibrate_array(const ArraySamples& samples, std::optional<Mountings> mounting,
                         const std::string& method, double field_norm,
                         std::optional<double> noise_sigma, double sensor_range);
/// The paper's scenario or its full-sphere variant (simulate.cpp).
nb::dict simulate(const std::string& scenario, int sensors, std::uint64_t samples,
                  std::uint64_t seed, double noise_sigma, double soft_iron_std,
                  double mounting_std_deg, double tilt_amplitude_deg, double field_norm,
                  double bias_std, double rate_hz);

}  // namespace magarray::python
