// Quality figures of a calibration as the program writes them, and the messages of a refusal.
#pragma once

#include "fit.hpp"
#include "json_io.hpp"

#include <magarray/calibrate.hpp>
#include <magarray/ellipsoid.hpp>

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace magarray::tool {

/// Samples per direction bin of the library's DirectionCoverage (index band·sectors + sector;
/// band 0 is z = −1, sector 0 starts at −180°), for the report's coverage map.
using CoverageMap = std::array<std::uint64_t, DirectionCoverage::bins>;
CoverageMap coverage_map(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw);
/// Mean of |m| − F per bin of coverage_map() (NaN where no sample fell), for the report's
/// residual map.
using ResidualMap = std::array<double, DirectionCoverage::bins>;
ResidualMap residual_map(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw);

/// The dip angle (inclination) in degrees from Quality::field_gravity_cos_mean, positive below
/// the horizontal as WMM's I: the accelerometer reads the specific force, up at rest, so
/// cos(field, up) = −sin I.
double dip_angle_deg(double field_gravity_cos_mean);

/// The library's figures (magarray::calibration_quality) as the calibration file holds them,
/// with the field/gravity cosine figures where `acc` holds finite vectors.
Quality quality_of(const CalibrationQuality<double>& q, const Calibration<double>& cal,
                   const std::vector<Eigen::Vector3d>& raw,
                   const std::vector<Eigen::Vector3d>& acc);
/// quality_of() with the field/gravity figures from one pass over the stored epochs.
Quality quality_of(const CalibrationQuality<double>& q, const Calibration<double>& cal,
                   EpochStore& epochs);
/// quality_of() of the library's second pass of `cal` over `raw`.
Quality compute_quality(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw,
                        const std::vector<Eigen::Vector3d>& acc);

/// The fitness of a calibration as ArduPilot's compass calibrator states it: the library's
/// RMS of |m| − F (CalibrationQuality::magnitude_rms_error) in milligauss when the data unit
/// is known (gauss_per_unit), else in the data unit. Levels (docs/cli.md, "Fitness"): in mG,
/// pass up to ArduPilot's default COMPASS_CAL_FIT, warn up to its most relaxed setting, fail
/// beyond; without a unit the same levels relative to F, taken at a 500 mG field.
struct Fitness {
  enum class Level { pass, warn, fail };
  double value = 0;     ///< in `unit`
  std::string unit;     ///< "mG", or "" (the data's own unit)
  double relative = 0;  ///< RMS of |m| − F over F
  Level level = Level::pass;
};
inline constexpr double fitness_pass_mgauss = 16;  ///< COMPASS_CAL_FIT default (primary compass)
inline constexpr double fitness_warn_mgauss = 32;  ///< its "Relaxed" value, its range's top
inline constexpr double fitness_reference_field_mgauss = 500;  ///< for the relative levels
Fitness fitness_of(const CalibrationQuality<double>& q, double field_norm, const std::string& unit);
/// "pass, within ArduPilot's default COMPASS_CAL_FIT of 16 mG", "warn, ...", "fail, ...".
std::string fitness_verdict(const Fitness& f);

/// Empty when the direction coverage reaches `min_coverage`; otherwise the warning: the share,
/// the sides of the sphere the calibrated field never came from, and the motion that adds them
/// ("turn the board upside down", then the rotations refusal_message() names).
std::string coverage_warning(double min_coverage, const CalibrationQuality<double>& q,
                             const Excitation<double>& e);

/// Why a calibration was refused, as a sentence for the user: the reason in the summary
/// (too few samples, too little motion, the fit ill-conditioned or no ellipsoid at all)
/// and the motion to add ("rotate about the x axis and the y axis too"). `solver` names
/// what failed when the estimator found no ellipsoid ("the consistent estimator").
std::string refusal_message(const std::string& solver,
                            const magarray::CalibrateOptions<double>& options,
                            const magarray::CalibrateSummary<double>& summary);

}  // namespace magarray::tool
