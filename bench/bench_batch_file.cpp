// The batch entry point magarray::calibrate() over samples read from a file of raw float64
// (x, y, z per sample, native byte order): the C++ side of python/bench/speed.py, which times
// the Python package on the same samples. Prints the calibrate() seconds of each repeat
// (the file's reading left out) and b, so that both sides can be checked to agree.
#include <magarray/calibrate.hpp>

#include <Eigen/Core>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: bench_batch_file FILE.f64 FIELD_NORM [REPEATS] [METHOD]\n");
    return 2;
  }
  std::ifstream in(argv[1], std::ios::binary | std::ios::ate);
  if (!in) {
    std::fprintf(stderr, "bench_batch_file: cannot open %s\n", argv[1]);
    return 2;
  }
  const auto bytes = static_cast<std::size_t>(in.tellg());
  if (bytes == 0 || bytes % (3 * sizeof(double)) != 0) {
    std::fprintf(stderr, "bench_batch_file: %s is not N x 3 float64\n", argv[1]);
    return 2;
  }
  std::vector<double> data(bytes / sizeof(double));
  in.seekg(0);
  in.read(reinterpret_cast<char*>(data.data()), static_cast<std::streamsize>(bytes));
  const std::size_t n = data.size() / 3;
  const int repeats = argc > 3 ? std::atoi(argv[3]) : 1;
  const std::string method = argc > 4 ? argv[4] : "consistent";

  magarray::CalibrateOptions<double> o;  // the program's defaults, as the Python package's
  o.field_norm = std::atof(argv[2]);
  o.method = method == "ls"    ? magarray::Method::least_squares
             : method == "akf" ? magarray::Method::akf
                               : magarray::Method::consistent;
  magarray::CalibrateSummary<double> s;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    std::size_t k = 0;
    auto source = magarray::rewindable_source(
        [&](Eigen::Vector3d& m) {
          if (k == n) return false;
          m = Eigen::Map<const Eigen::Vector3d>(data.data() + 3 * k);
          ++k;
          return true;
        },
        [&] { k = 0; });
    (void)magarray::calibrate(o, source, &s);
    const auto t1 = std::chrono::steady_clock::now();
    std::printf("seconds %.6f\n", std::chrono::duration<double>(t1 - t0).count());
  }
  std::printf("status %s\nb %.17g %.17g %.17g\n", magarray::to_string(s.status), s.calibration.b(0),
              s.calibration.b(1), s.calibration.b(2));
  return s.status == magarray::Status::ok ? 0 : 1;
}
