// Consumer of the installed magarray: builds and checks one calibration round trip.
#include <magarray/magarray.hpp>

#include <cstdio>

int main() {
  static_assert(MAGARRAY_VERSION_MAJOR == 0, "unexpected magarray version");
  Eigen::Matrix3d R;
  R << 1.0124, -0.3170, 0.3674, -0.3170, 0.8938, 0.0709, 0.3674, 0.0709, 1.2407;
  const Eigen::Vector3d b(0.4, 0.5, -3.4);
  const auto cal = magarray::Calibration<double>::from_parameters(
      magarray::ellipsoid_parameters(R, b, 1.0), 1.0);
  if (!cal || (cal->R - R).norm() > 1e-10) {
    std::puts("consumer: round trip failed");
    return 1;
  }
  std::printf("consumer: magarray %s ok\n", MAGARRAY_VERSION_STRING);
  return 0;
}
