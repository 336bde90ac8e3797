// Platform-independent seeded random numbers for magarray's simulations.
#pragma once

#include <cmath>
#include <cstdint>
#include <random>

namespace magarray::sim {

/// Standard normal draws from std::mt19937_64 (whose output the C++ standard
/// fixes bit for bit) by the Marsaglia polar method. std::normal_distribution
/// is implementation-defined, so it is not used: the same seed gives the same
/// numbers with every standard library. Only +, *, sqrt (IEEE exact) and log
/// are involved.
class NormalSampler {
 public:
  explicit NormalSampler(std::uint64_t seed) : engine_(seed) {}

  /// Uniform on [0, 1) from the top 53 bits of one engine output.
  double uniform() { return static_cast<double>(engine_() >> 11) * 0x1.0p-53; }

  /// One N(0, 1) draw.
  double operator()() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    double u, v, s;
    do {
      u = 2.0 * uniform() - 1.0;
      v = 2.0 * uniform() - 1.0;
      s = u * u + v * v;
    } while (s >= 1.0 || s == 0.0);
    const double f = std::sqrt(-2.0 * std::log(s) / s);
    spare_ = v * f;
    has_spare_ = true;
    return u * f;
  }

 private:
  std::mt19937_64 engine_;
  double spare_ = 0.0;
  bool has_spare_ = false;
};

}  // namespace magarray::sim
