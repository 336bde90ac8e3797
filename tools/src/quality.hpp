// Quality figures of a calibration and the motion (excitation) check of a log.
#pragma once

#include "json_io.hpp"

#include <magarray/ellipsoid.hpp>

#include <Eigen/Core>

#include <array>
#include <optional>
#include <string>
#include <vector>

namespace magarray::tool {

/// Equal-area direction bins: 12 bands of equal height in z (equal area on the
/// unit sphere, Archimedes) times 24 azimuth sectors = 288 bins.
inline constexpr int coverage_bands = 12;
inline constexpr int coverage_sectors = 24;
inline constexpr int coverage_bins = coverage_bands * coverage_sectors;

/// Samples per bin, [band][sector]; band 0 is z = −1 (bottom), sector 0 starts at −180°.
using CoverageMap = std::array<std::array<std::uint64_t, coverage_sectors>, coverage_bands>;
CoverageMap coverage_map(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw);
/// Share of bins holding at least one calibrated direction.
double coverage(const CoverageMap& map);

/// Condition number λmax/λmin of the normal matrix (1/n) Σ hᵀh of eq. (16),
/// computed on the calibrated samples scaled to the unit sphere, z = C̄⁻¹(m̃ − b)/F,
/// so it measures the motion, not the sensor. A uniformly covered sphere gives 37;
/// it grows without bound as the motion degenerates to a plane.
double fit_condition(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw);

/// Every figure of Quality; the cosine figures only where `acc` holds finite vectors.
Quality compute_quality(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw,
                        const std::vector<Eigen::Vector3d>& acc);

/// Per-axis noise σ implied by the spread of the calibrated magnitude (DESIGN.md §5):
/// σ ≈ std(|m|) / √(mean_k |C̄⁻ᵀ u_k|²). It includes any model misfit.
double residual_sigma(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw);

/// The motion a log shows, from the principal axes of its raw samples. A board
/// turned about one axis only leaves its samples on a circle in a plane normal to
/// that axis (raw frame): the ellipsoid is then not determined.
struct Excitation {
  Eigen::Vector3d spread;  ///< principal standard deviations, descending
  Eigen::Vector3d normal;  ///< principal axis of least spread (raw frame)
  double planarity;        ///< spread(2) / spread(0): 0 for a plane
  double linearity;        ///< spread(1) / spread(0): 0 for a line
  /// Median distance between consecutive samples / spread(0): about 2.2 when the
  /// board does not move (consecutive samples differ by noise only), well below 1
  /// for a log recorded in time order while turning. Logs must be in time order.
  double step_ratio;
};
Excitation analyse_excitation(const std::vector<Eigen::Vector3d>& raw);

/// Below these the log is refused as too little motion.
inline constexpr double min_planarity = 0.03;   ///< out-of-plane / in-plane spread
inline constexpr double min_linearity = 0.03;
inline constexpr double max_step_ratio = 1.0;  // noise alone gives about 2.2
inline constexpr double max_fit_condition = 1e6;
inline constexpr std::size_t min_samples = 20;

/// An empty string when the motion suffices; otherwise a sentence saying what
/// motion is missing ("rotate about the x axis and the y axis too").
std::string excitation_problem(const Excitation& e, std::size_t samples);
/// The advice part alone (which rotations to add), from the least-spread axis.
std::string missing_rotation_advice(const Excitation& e);

}  // namespace magarray::tool
