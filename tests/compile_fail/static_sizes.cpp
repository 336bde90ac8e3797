// Each MAGARRAY_CASE must fail to compile: sizes are checked statically.
// MAGARRAY_CASE 0 is the control that must compile, so the failures are not
// caused by anything else in this file.
#include <magarray/array_model.hpp>
#include <magarray/ellipsoid.hpp>

int main() {
#if MAGARRAY_CASE == 0
  Eigen::Matrix<double, 3, 4> r = Eigen::Matrix<double, 3, 4>::Zero();
  magarray::SensorArray<double, 4> a;
  auto avg = a.average(r);
  auto u = magarray::unified_average(r);
  auto h = magarray::regressor(Eigen::Vector3d(1, 2, 3));
  return (avg && u && h(8) == 1.0) ? 0 : 1;
#elif MAGARRAY_CASE == 1
  // A 3x31 block for a 32-sensor array.
  Eigen::Matrix<double, 3, 31> r = Eigen::Matrix<double, 3, 31>::Zero();
  magarray::SensorArray<double, 32> a;
  return a.average(r).has_value();
#elif MAGARRAY_CASE == 2
  // Readings with 4 rows are not magnetometer triples.
  Eigen::Matrix<double, 4, 8> r = Eigen::Matrix<double, 4, 8>::Zero();
  return magarray::unified_average(r).has_value();
#elif MAGARRAY_CASE == 3
  // A 2-vector is not a sample.
  return magarray::regressor(Eigen::Vector2d(1, 2))(0) > 0;
#elif MAGARRAY_CASE == 4
  // An array of zero sensors.
  magarray::SensorArray<double, 0> a;
  return static_cast<int>(a.set_size());
#elif MAGARRAY_CASE == 5
  // A float sample for a double array.
  Eigen::Matrix<float, 3, 4> r = Eigen::Matrix<float, 3, 4>::Zero();
  magarray::SensorArray<double, 4> a;
  return a.average(r).has_value();
#endif
}
