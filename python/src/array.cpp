// The unified model of an array from Python: SensorArray over each epoch, then the batch fit.
#include "binding.hpp"

#include <magarray/array_model.hpp>

#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>

#include <Eigen/Core>

#include <limits>
#include <vector>

namespace magarray::python {

/// The unified model of an array (docs/design.md §2), as the program fits it: each epoch's
/// S readings averaged by SensorArray (turned into the board frame by the nominal mountings,
/// board → sensor, when given), the averages calibrated. An epoch the array refuses (a
/// non-finite reading) goes on as a non-finite sample, so the fit counts and skips it.
/// σ is per sensor: the average has σ²/S.
nb::dict calibrate_array(const ArraySamples& samples, std::optional<Mountings> mounting,
                         const std::string& method, double field_norm,
                         std::optional<double> noise_sigma, double sensor_range) {
  const std::size_t n = samples.shape(0);
  const int sensors = static_cast<int>(samples.shape(1));
  if (sensors < 1) throw nb::value_error("samples: an array needs at least one sensor (S >= 1)");
  if (mounting && mounting->shape(0) != samples.shape(1))
    throw nb::value_error(("mounting: " + std::to_string(mounting->shape(0)) + " rotations for " +
                           std::to_string(sensors) + " sensors")
                              .c_str());
  std::optional<double> var;
  if (noise_sigma) var = *noise_sigma * *noise_sigma / sensors;
  const auto o = options_of(method, field_norm, var, sensor_range);
  std::vector<double> average(3 * n);
  with_sensor_count(sensors, [&](auto N_) {
    constexpr int N = decltype(N_)::value;
    using Array = magarray::SensorArray<double, N>;
    typename Array::Mountings mounts;
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i)
      mounts[i] =
          mounting ? Eigen::Matrix3d(Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(
                         mounting->data() + 9 * i))
                   : Eigen::Matrix3d::Identity();
    Array array(mounts);
    if (array.validate() != magarray::Status::ok)
      throw nb::value_error(
          "mounting: every nominal mounting must be a proper rotation (board -> sensor; "
          "orthonormal to 1e-3, determinant +1)");
    const double* data = samples.data();
    nb::gil_scoped_release release;
    const typename Array::Mask all = typename Array::Mask().set();
    Eigen::Vector3d m;
    for (std::size_t k = 0; k < n; ++k) {
      const typename Array::Readings readings =
          Eigen::Map<const typename Array::Readings>(data + 3 * N * k);
      if (array.average(readings, all, m) != magarray::Status::ok)
        m.setConstant(std::numeric_limits<double>::quiet_NaN());
      Eigen::Map<Eigen::Vector3d>(average.data() + 3 * k) = m;
    }
  });
  return summary_of(calibrate_rows(o, average.data(), n), method, sensors);
}

}  // namespace magarray::python
