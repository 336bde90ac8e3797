// The accelerometer's calibration and the alignment of a log (docs/cli.md, "Accelerometer and
// alignment"): the library's StaticDetector, ConsistentEstimator and AlignmentEstimator.
#include "imu.hpp"

#include "fit.hpp"

#include <magarray/alignment.hpp>
#include <magarray/consistent.hpp>

#include <cmath>

namespace magarray::tool {

namespace {
constexpr double kDeg = 3.14159265358979323846 / 180.0;
}

std::vector<bool> rest_flags(const std::vector<Eigen::Vector3d>& acc,
                             const StaticOptions<double>& rest) {
  std::vector<bool> flags(acc.size(), false);
  StaticDetector<double, 256> det(rest);
  std::vector<std::size_t> index;  // detector sample -> epoch
  index.reserve(acc.size());
  for (std::size_t k = 0; k < acc.size(); ++k) {
    if (det.add(acc[k]) != Status::ok) continue;  // NaN (no reading) or a zero vector
    index.push_back(k);
    if (det.at_rest()) flags[index[det.centre()]] = true;
  }
  return flags;
}

ImuFit fit_imu(EpochStore& epochs, const Calibration<double>& mag,
               const StaticOptions<double>& rest) {
  ImuFit f;
  std::vector<Eigen::Vector3d> acc;
  acc.reserve(epochs.size());
  epochs.rewind();
  while (const double* r = epochs.next()) {
    acc.push_back(epochs.acc(r));
    if (acc.back().allFinite()) ++f.with_acc;
  }
  const std::vector<bool> flags = rest_flags(acc, rest);
  for (bool b : flags) f.at_rest += b;
  if (f.at_rest == 0) {
    f.why_not = "no samples at rest (see --rest-norm-spread and --rest-direction-rms)";
    return f;
  }
  // The accelerometer: the same ellipsoid with F = 1 g, on the samples at rest only.
  ConsistentEstimator<double>::Options ao;
  ao.field_norm = 1.0;
  ConsistentEstimator<double> ea(ao);
  for (std::size_t k = 0; k < acc.size(); ++k)
    if (flags[k]) (void)ea.add(acc[k]);  // a refusal is counted by the estimator
  ConsistentEstimator<double>::Summary sa;
  if (const Status st = ea.solve(sa); st != Status::ok) {
    f.why_not = std::string("the accelerometer's calibration is refused: ") + to_string(st) +
                (st == Status::weak_excitation
                     ? " (its samples at rest must point in many directions: turn the board "
                       "over, onto each side)"
                     : "");
    return f;
  }
  AccelerometerBlock a;
  a.cal = sa.calibration;
  double var = 0;
  if (ea.noise_variance(var) == Status::ok) a.noise_sigma = std::sqrt(std::max(var, 0.0));
  a.samples = ea.count();
  f.accelerometer = a;
  // The alignment, on the calibrated pairs at rest.
  AlignmentEstimator<double> al;
  std::size_t k = 0;
  epochs.rewind();
  while (const double* r = epochs.next()) {
    if (flags[k]) (void)al.add(mag.apply(EpochStore::sample(r)), a.cal.apply(acc[k]));
    ++k;
  }
  AlignmentSummary<double> s;
  if (const Status st = al.solve(s); st != Status::ok) {
    f.why_not = std::string("the alignment is refused: ") + to_string(st) +
                (st == Status::weak_excitation
                     ? " (the samples at rest share one vertical: tilt the board onto other "
                       "sides)"
                     : "");
    return f;
  }
  AlignmentBlock b;
  b.rotation = s.alignment.rotation;
  b.rotation_covariance = s.alignment.covariance.topLeftCorner<3, 3>();
  b.angle_deg = s.alignment.angle() / kDeg;
  b.angle_std_deg = s.alignment.angle_std() / kDeg;
  b.dip_deg = s.alignment.dip / kDeg;
  b.dip_std_deg = s.alignment.dip_std() / kDeg;
  b.pairs = al.count();
  b.ambiguous = s.ambiguous;
  f.alignment = b;
  return f;
}

}  // namespace magarray::tool
