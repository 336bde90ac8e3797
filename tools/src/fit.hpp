// The estimators behind one adapter: the library's batch entry point (LS, AKF, consistent) and ML.
#pragma once

#include "json_io.hpp"
#include "progress.hpp"

#include <magarray/calibrate.hpp>

#include <Eigen/Core>

#include <optional>
#include <string>
#include <vector>

namespace magarray::tool {

enum class Method { consistent, akf, ml, ls };

/// "consistent", "akf", "ml", "ls" -> Method.
std::optional<Method> parse_method(const std::string& name);
const char* method_name(Method m);
/// False when this build lacks the method: ML needs Ceres (magarray::ceres).
bool method_available(Method m);
/// Throws InputError, naming the methods this build has, when `m` is not available.
void require_available(Method m);

struct FitInput {
  explicit FitInput(const std::vector<Eigen::Vector3d>& s) : samples(s) {}
  const std::vector<Eigen::Vector3d>& samples;  ///< the samples fitted (array: unified average)
  /// Every sensor's own reading per sample (sensor frame), for joint solvers; may be null.
  const std::vector<std::vector<Eigen::Vector3d>>* sensors = nullptr;
  /// Nominal mounting rotations C_b^{b_i} of those sensors (empty: identity).
  std::vector<Eigen::Matrix3d> mounting;
  /// The library's options: F (0: unknown), σ² of `samples` when the user gave σ, and the
  /// library's defaults for the rest. fit() sets the method.
  magarray::CalibrateOptions<double> options;
  Progress* progress = nullptr;
};

struct FitResult {
  /// What the batch entry point found (for ML: the same steps around the ML solve):
  /// status, calibration (the given F, or det C̄⁻¹ = 1), σ², counts, excitation, quality.
  magarray::CalibrateSummary<double> summary;
  std::string solver;  ///< what ran, for messages ("the consistent estimator")
  std::vector<SensorCalibration>
      per_sensor;  ///< joint solution of an array (ML), at the solver's F
};

/// Runs `m` on the samples (require_available(m) first).
FitResult fit(Method m, const FitInput& in);

}  // namespace magarray::tool
