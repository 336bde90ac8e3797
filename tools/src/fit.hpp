// The estimators behind one adapter: the library's batch entry point (LS, AKF, consistent) and ML.
#pragma once

#include "json_io.hpp"
#include "log.hpp"
#include "progress.hpp"
#include "spool.hpp"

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

/// The epochs of a log, kept in a Spool for the passes of a fit (constant memory): each
/// record is the sample (the unified average of an array), then ax,ay,az when the log has
/// them, then gx,gy,gz (rad/s) when it has both, then every sensor's own reading when kept
/// (joint solvers).
class EpochStore {
 public:
  /// The gyroscope is kept only with the accelerometer: the rest detector needs both.
  EpochStore(bool with_acc, bool with_gyro, int kept_sensors);
  void append(const Epoch& e);
  std::uint64_t size() const { return spool_.size(); }
  int kept_sensors() const { return kept_; }
  bool has_acc() const { return acc_; }
  bool has_gyro() const { return gyro_; }
  void rewind() { spool_.rewind(); }
  /// The next record, or nullptr after the last; sample(), acc(), sensor() read it.
  const double* next() { return spool_.next(); }
  static Eigen::Vector3d sample(const double* r) { return {r[0], r[1], r[2]}; }
  Eigen::Vector3d acc(const double* r) const;   ///< NaN without ax,ay,az
  Eigen::Vector3d gyro(const double* r) const;  ///< rad/s; NaN without gx,gy,gz
  Eigen::Vector3d sensor(const double* r, int i) const;

 private:
  bool acc_, gyro_;
  int kept_;
  Spool spool_;
  std::vector<double> rec_;
};

struct FitInput {
  explicit FitInput(EpochStore& s) : epochs(s) {}
  EpochStore& epochs;  ///< the samples fitted (array: unified average), rewound per pass
  /// Nominal mounting rotations C_b^{b_i} of those sensors (empty: identity).
  std::vector<Eigen::Matrix3d> mounting;
  /// The library's options: F (0: unknown), σ² of `samples` when the user gave σ, and the
  /// library's defaults for the rest. fit() sets the method.
  magarray::CalibrateOptions<double> options;
  /// ML: the most epochs it fits (the store is thinned evenly to that many).
  std::uint64_t max_samples = 0;
  Progress* progress = nullptr;
};

struct FitResult {
  /// What the batch entry point found (for ML: the same steps around the ML solve):
  /// status, calibration (the given F, or det C̄⁻¹ = 1), σ², counts, excitation, quality.
  magarray::CalibrateSummary<double> summary;
  std::string solver;  ///< what ran, for messages ("the consistent estimator")
  std::vector<SensorCalibration>
      per_sensor;            ///< joint solution of an array (ML), at the solver's F
  std::uint64_t fitted = 0;  ///< ML: epochs fitted after thinning (0: not thinned)
  std::uint64_t stride = 1;  ///< ML: every stride-th epoch was fitted
};

/// ML's memory per fitted epoch (bytes) of an array of n sensors (1: a single sensor),
/// measured with the solver's problem built (docs/cli.md).
double ml_bytes_per_epoch(int n);
/// The default of --max-samples: the epochs that keep an ML solve of n sensors under 1 GB.
std::uint64_t default_ml_max_samples(int n);
/// The default epochs of calibrate's joint ML of the alignment (--max-samples): under 1 GB
/// were every one of them at rest.
std::uint64_t default_alignment_ml_max_samples();

/// Runs `m` on the samples (require_available(m) first).
FitResult fit(Method m, const FitInput& in);

}  // namespace magarray::tool
