// The accelerometer's calibration and the magnetometer-to-accelerometer alignment of a log.
#pragma once

#include "commands.hpp"
#include "json_io.hpp"
#include "layout.hpp"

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
  std::uint64_t at_rest = 0;    ///< epochs the detector found at rest
  std::uint64_t with_acc = 0;   ///< epochs with a finite accelerometer reading
  bool gyro = false;            ///< the rest detector used the gyroscope (gx,gy,gz)
  std::uint64_t with_gyro = 0;  ///< gyro: epochs with finite accelerometer and gyro readings
  std::string gyro_warning;     ///< gyro_warning() of the log (empty: none)
  std::string why_not;          ///< why a block is missing (empty when both are there)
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

/// The library's rest thresholds with the command line's (RestOptions) in place of its defaults.
StaticOptions<double> static_options(const RestOptions& rest);

/// Throws InputError for a header with an incomplete gx,gy,gz triple, and when --rest-max-rate
/// or --gyro-unit is given for a log without gx,gy,gz, or without ax,ay,az: options that
/// would do nothing are refused, not ignored.
void check_gyro_options(const RestOptions& rest, const Layout& layout, const std::string& log);

/// The gyroscope's unit in rad/s: 1 for "rad/s" (the default), π/180 for "deg/s".
double gyro_scale(const std::optional<std::string>& unit);

/// A warning when the gyroscope takes most of the rests the accelerometer alone finds, or
/// has readings on few of the rows with an accelerometer reading: the signs of a gyroscope in
/// deg/s read as rad/s, or logged at a lower rate than the accelerometer. Empty otherwise.
std::string gyro_warning(const std::vector<Eigen::Vector3d>& acc,
                         const std::vector<Eigen::Vector3d>& gyro, const std::vector<bool>& flags,
                         const StaticOptions<double>& rest);

/// True when this build has the joint ML (Ceres).
bool have_alignment_ml();

/// The rest flag of each epoch in `acc` (NaN entries: not at rest, and not fed): the
/// detector's centred verdicts (docs/design.md §4.8). With `gyro` (empty: no gyroscope; else
/// one rate per epoch, rad/s), the rate is checked too, and an epoch whose rate is NaN is
/// neither at rest nor fed.
std::vector<bool> rest_flags(const std::vector<Eigen::Vector3d>& acc,
                             const std::vector<Eigen::Vector3d>& gyro,
                             const StaticOptions<double>& rest);

/// The accelerometer's calibration (the consistent estimator, F = 1 g, on the epochs at
/// rest) and the alignment of `mag`'s calibrated frame to it (AlignmentEstimator on the same
/// epochs), refined with options.ml by the joint ML: its accelerometer, and its alignment
/// turned into `mag`'s calibrated frame (docs/cli.md, "Accelerometer and alignment"). Reads
/// the store two or three times; the blocks are empty, with `why_not`, when the log does not
/// determine them.
ImuFit fit_imu(EpochStore& epochs, const Calibration<double>& mag, const ImuOptions& options);

}  // namespace magarray::tool
