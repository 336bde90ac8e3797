// The estimators behind one adapter: each method is one function of the same shape.
#pragma once

#include "json_io.hpp"
#include "progress.hpp"

#include <magarray/ellipsoid.hpp>

#include <Eigen/Core>

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace magarray::tool {

enum class Method { consistent, akf, ml, ls };

/// "consistent", "akf", "ml", "ls" -> Method.
std::optional<Method> parse_method(const std::string& name);
const char* method_name(Method m);
/// False when this build lacks the method's estimator (its header or Ceres).
bool method_available(Method m);

struct FitInput {
  explicit FitInput(const std::vector<Eigen::Vector3d>& s) : samples(s) {}
  const std::vector<Eigen::Vector3d>& samples;  ///< the samples fitted (array: unified average)
  /// Every sensor's reading per sample (board frame), for joint solvers; may be null.
  const std::vector<std::vector<Eigen::Vector3d>>* sensors = nullptr;
  double field_norm = 1.0;                      ///< F handed to the estimator
  std::optional<double> noise_variance;         ///< σ² of `samples`, when the user gave σ
  Progress* progress = nullptr;
};

struct FitResult {
  std::optional<Calibration<double>> cal;  ///< empty: the estimator gave no calibration
  std::string failure;                     ///< why `cal` is empty
  std::optional<double> noise_variance;    ///< the estimator's own σ² of `samples`
  std::map<std::string, std::uint64_t> rejected;  ///< samples the estimator refused, by status
  std::vector<SensorCalibration> per_sensor;      ///< joint solution of an array
};

/// Runs `m`. Throws InputError when the method is not available in this build
/// (never a substitute result).
FitResult fit(Method m, const FitInput& in);

FitResult fit_consistent(const FitInput& in);
FitResult fit_akf(const FitInput& in);
FitResult fit_ml(const FitInput& in);
/// Plain batch least squares of eq. (16): the baseline (biased by σ², DESIGN.md §4.2).
FitResult fit_ls(const FitInput& in);

/// The LS fit itself: centred and scaled samples z = (m̃ − c)/s, normal equations
/// of y = h x solved by Cholesky (LLT), mapped back to raw units. Empty when the normal
/// matrix is singular or the fit is not an ellipsoid.
std::optional<Calibration<double>> least_squares_fit(const std::vector<Eigen::Vector3d>& samples,
                                                     double field_norm);

}  // namespace magarray::tool
