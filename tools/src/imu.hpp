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
  /// Why the joint ML refinement was wanted but not used (empty when it was, or not wanted).
  std::string ml_note;
  /// The joint ML thinned the log: it fitted every ml_stride-th epoch (1: every one).
  std::uint64_t ml_stride = 1;
  /// Why the alignment block has no parameter_covariance (empty when it has).
  std::string covariance_note;
};

/// How fit_imu() works.
struct ImuOptions {
  StaticOptions<double> rest;
  /// Refine the alignment (and the accelerometer) by the joint maximum-likelihood solve of
  /// both ellipsoids, R and δ (magarray/ceres/ml_alignment.hpp); needs a build with Ceres.
  bool ml = false;
  double mag_noise_std = 0;       ///< ml: σ per axis of the magnetometer samples fitted, raw units
  std::uint64_t max_samples = 0;  ///< ml: epochs it holds at most, evenly thinned (0: all)
  /// The magnetometer's fit took every mag_stride-th epoch (calibrate --method ml, thinned):
  /// the parameters' bound counts the epochs fitted, no more.
  std::uint64_t mag_stride = 1;
};

/// True when this build has the joint ML (Ceres).
bool have_alignment_ml();

/// The rest flag of each epoch in `acc` (NaN entries: not at rest, and not fed): the
/// detector's centred verdicts (docs/design.md §4.8).
std::vector<bool> rest_flags(const std::vector<Eigen::Vector3d>& acc,
                             const StaticOptions<double>& rest);

/// The accelerometer's calibration (the consistent estimator, F = 1 g, on the epochs at
/// rest) and the alignment of `mag`'s calibrated frame to it (AlignmentEstimator on the same
/// epochs), refined with options.ml by the joint ML: its accelerometer, and its alignment
/// turned into `mag`'s calibrated frame (docs/cli.md, "Accelerometer and alignment"). Reads
/// the store two or three times; the blocks are empty, with `why_not`, when the log does not
/// determine them.
ImuFit fit_imu(EpochStore& epochs, const Calibration<double>& mag, const ImuOptions& options);

}  // namespace magarray::tool
