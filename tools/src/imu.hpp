// The accelerometer's calibration and the magnetometer-to-accelerometer alignment of a log.
#pragma once

#include "json_io.hpp"

#include <magarray/ellipsoid.hpp>
#include <magarray/static_detector.hpp>

#include <Eigen/Core>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace magarray::tool {

class EpochStore;

/// Which samples are at rest, and the accelerometer and alignment fitted on them.
struct ImuFit {
  std::optional<AccelerometerBlock> accelerometer;
  std::optional<AlignmentBlock> alignment;
  std::uint64_t at_rest = 0;   ///< epochs the detector found at rest
  std::uint64_t with_acc = 0;  ///< epochs with a finite accelerometer reading
  std::string why_not;         ///< why a block is missing (empty when both are there)
};

/// The rest flag of each epoch in `acc` (NaN entries: not at rest, and not fed): the
/// detector's centred verdicts (docs/design.md §4.8).
std::vector<bool> rest_flags(const std::vector<Eigen::Vector3d>& acc,
                             const StaticOptions<double>& rest);

/// The accelerometer's calibration (the consistent estimator, F = 1 g, on the epochs at
/// rest) and the alignment of `mag`'s calibrated frame to it (AlignmentEstimator on the same
/// epochs). Reads the store twice; the blocks are empty, with `why_not`, when the log does
/// not determine them.
ImuFit fit_imu(EpochStore& epochs, const Calibration<double>& mag,
               const StaticOptions<double>& rest);

}  // namespace magarray::tool
