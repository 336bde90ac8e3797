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

/// Why a calibration was refused, as a sentence for the user: the reason in the summary
/// (too few samples, too little motion, the fit ill-conditioned or no ellipsoid at all)
/// and the motion to add ("rotate about the x axis and the y axis too"). `solver` names
/// what failed when the estimator found no ellipsoid ("the consistent estimator").
std::string refusal_message(const std::string& solver,
                            const magarray::CalibrateOptions<double>& options,
                            const magarray::CalibrateSummary<double>& summary);

}  // namespace magarray::tool
