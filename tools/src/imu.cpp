// The accelerometer's calibration and the alignment of a log (docs/cli.md, "Accelerometer and
// alignment"): the library's StaticDetector, ConsistentEstimator and AlignmentEstimator.
#include "imu.hpp"

#include "errors.hpp"
#include "fit.hpp"

#include <magarray/alignment.hpp>
#include <magarray/alignment_crlb.hpp>
#include <magarray/consistent.hpp>
#include <magarray/factorization.hpp>
#ifdef MAGARRAY_TOOL_HAVE_CERES
#include <magarray/ceres/ml_alignment.hpp>
#endif

#include <algorithm>
#include <cmath>

namespace magarray::tool {

namespace {
constexpr double kDeg = 3.14159265358979323846 / 180.0;

AlignmentBlock block_of(const Alignment<double>& al, const char* method, std::uint64_t pairs) {
  AlignmentBlock b;
  b.rotation = al.rotation;
  b.rotation_covariance = al.covariance.topLeftCorner<3, 3>();
  b.angle_deg = al.angle() / kDeg;
  b.angle_std_deg = al.angle_std() / kDeg;
  b.dip_deg = al.dip / kDeg;
  b.dip_std_deg = al.dip_std() / kDeg;
  b.method = method;
  b.pairs = pairs;
  return b;
}

/// The joint bound of both calibrations and the alignment at the file's values (docs/design.md
/// §4.9), summed over the store in chunks (the informations of disjoint samples add). Empty
/// where it does not exist (a σ zero, a calibration not in the symmetric gauge, or data that
/// do not determine it).
std::optional<Eigen::Matrix<double, 22, 22>> parameter_covariance(
    EpochStore& epochs, const std::vector<Eigen::Vector3d>& acc, const std::vector<bool>& flags,
    const Calibration<double>& mag, const Calibration<double>& accel, const AlignmentBlock& al,
    double sigma_m, double sigma_a, std::uint64_t stride) {
  const auto symmetric = [](const Eigen::Matrix3d& M) {
    return (M - M.transpose()).cwiseAbs().maxCoeff() <= 1e-12 * M.cwiseAbs().maxCoeff();
  };
  if (!symmetric(mag.Cinv) || !symmetric(accel.Cinv)) return std::nullopt;
  JointAlignmentModel<double> model;
  model.C_m = mag.Cinv.inverse();
  model.field_norm = mag.field_norm;
  model.sigma_m = sigma_m;
  model.C_a = accel.Cinv.inverse();
  model.sigma_a = sigma_a;
  model.rotation = al.rotation;
  model.dip = al.dip_deg * kDeg;
  Eigen::Matrix<double, 22, 22> info = Eigen::Matrix<double, 22, 22>::Zero();
  std::vector<StaticPair<double>> pairs;
  std::vector<Eigen::Vector3d> moving;
  const auto flush = [&]() {
    const auto part = joint_alignment_information(model, pairs, moving);
    pairs.clear();
    moving.clear();
    if (!part) return false;
    info += *part;
    return true;
  };
  // The epochs the fits took (every stride-th when they thinned the log); a direction of zero
  // length or not finite tells nothing and is left out.
  const auto usable = [](const Eigen::Vector3d& v) { return v.allFinite() && v.norm() > 0; };
  std::uint64_t k = 0;
  epochs.rewind();
  while (const double* r = epochs.next()) {
    const std::uint64_t i = k++;
    if (i % stride != 0) continue;
    const Eigen::Vector3d m = mag.apply(EpochStore::sample(r));
    if (!usable(m)) continue;
    if (flags[i]) {
      const Eigen::Vector3d a = accel.apply(acc[i]);
      if (usable(a)) pairs.push_back({m, a});
    } else {
      moving.push_back(m);
    }
    if (pairs.size() + moving.size() == 4096 && !flush()) return std::nullopt;
  }
  if (!flush()) return std::nullopt;
  const auto cov = joint_alignment_covariance(model, info);
  if (!cov) return std::nullopt;
  return cov->covariance;
}

#ifdef MAGARRAY_TOOL_HAVE_CERES
/// The joint ML from the streaming estimates, on the store thinned to max_samples epochs.
/// Empty, with the reason in `note`, when it is refused.
std::optional<AlignmentMLResult> refine(EpochStore& epochs, const std::vector<Eigen::Vector3d>& acc,
                                        const std::vector<bool>& flags,
                                        const AlignmentMLStart& start, double accel_sigma,
                                        const ImuOptions& o, std::string& note,
                                        std::uint64_t& stride_out) {
  if (!(o.mag_noise_std > 0) || !(accel_sigma > 0)) {
    note =
        "the joint maximum-likelihood refinement needs the noise of both sensors, and one "
        "is estimated at zero";
    return std::nullopt;
  }
  const std::uint64_t total = epochs.size();
  const std::uint64_t cap = o.max_samples > 0 ? o.max_samples : total;
  const std::uint64_t stride = total > cap ? (total + cap - 1) / cap : 1;
  stride_out = stride;
  std::vector<Eigen::Vector3d> m, a;
  std::vector<bool> rest;
  std::uint64_t k = 0;
  epochs.rewind();
  while (const double* r = epochs.next()) {
    if (k % stride == 0) {
      m.push_back(EpochStore::sample(r));
      a.push_back(acc[k]);
      rest.push_back(flags[k]);
    }
    ++k;
  }
  AlignmentMLOptions mo;
  mo.field_norm = start.magnetometer.field_norm;
  mo.mag_noise_std = o.mag_noise_std;
  mo.accel_noise_std = accel_sigma;
  AlignmentMLResult res = ml_calibrate_alignment(m, a, rest, start, mo);
  if (res.status != Status::ok) {
    note = std::string("the joint maximum-likelihood refinement was refused (") +
           to_string(res.status) + "): the streaming estimate is kept";
    return std::nullopt;
  }
  return res;
}
#endif

}  // namespace

bool have_alignment_ml() {
#ifdef MAGARRAY_TOOL_HAVE_CERES
  return true;
#else
  return false;
#endif
}

StaticOptions<double> static_options(const RestOptions& rest) {
  StaticOptions<double> s;
  if (rest.norm_spread) s.max_norm_spread = *rest.norm_spread;
  if (rest.direction_rms) s.max_direction_rms = *rest.direction_rms;
  if (rest.max_rate) s.max_rate_rms = *rest.max_rate;
  return s;
}

void check_gyro_options(const RestOptions& rest, const Layout& layout, const std::string& log) {
  if (layout.gyro_incomplete) throw InputError(*layout.gyro_incomplete);
  const bool given = rest.max_rate || rest.gyro_unit;
  if (given && !layout.gyro)
    throw InputError(std::string(rest.max_rate ? "--rest-max-rate" : "--gyro-unit") + ": " + log +
                     " has no gyroscope columns (gx,gy,gz)");
  if (given && !layout.acc)
    throw InputError(std::string(rest.max_rate ? "--rest-max-rate" : "--gyro-unit") + ": " + log +
                     " has no accelerometer columns (ax,ay,az): the gyroscope only helps find "
                     "the accelerometer's samples at rest");
}

double gyro_scale(const std::optional<std::string>& unit) {
  if (!unit || *unit == "rad/s") return 1;
  if (*unit == "deg/s") return 3.14159265358979323846 / 180;
  throw InputError("--gyro-unit: unknown unit " + quote(*unit) + " (rad/s, deg/s)");
}

std::string gyro_warning(const std::vector<Eigen::Vector3d>& acc,
                         const std::vector<Eigen::Vector3d>& gyro, const std::vector<bool>& flags,
                         const StaticOptions<double>& rest) {
  if (gyro.empty()) return {};
  std::uint64_t with_acc = 0, with_both = 0, at_rest = 0, acc_rest = 0;
  for (std::size_t k = 0; k < acc.size(); ++k) {
    const bool a = acc[k].allFinite();
    with_acc += a;
    with_both += a && gyro[k].allFinite();
    at_rest += flags[k];
  }
  char buf[400];
  if (with_both < with_acc / 2) {
    std::snprintf(buf, sizeof buf,
                  "only %llu of the %llu rows with an accelerometer reading have a gyroscope "
                  "reading (gx,gy,gz), and a row without one is not at rest: give them on "
                  "every row, or leave them out with --columns",
                  static_cast<unsigned long long>(with_both),
                  static_cast<unsigned long long>(with_acc));
    return buf;
  }
  for (bool b : rest_flags(acc, {}, rest)) acc_rest += b;
  if (acc_rest >= 100 && at_rest < acc_rest / 2) {
    std::snprintf(buf, sizeof buf,
                  "the gyroscope leaves %llu of the %llu samples the accelerometer finds at "
                  "rest: is it in rad/s (--gyro-unit deg/s for deg/s), and is --rest-max-rate "
                  "(default 0.05 rad/s) above its bias?",
                  static_cast<unsigned long long>(at_rest),
                  static_cast<unsigned long long>(acc_rest));
    return buf;
  }
  return {};
}

std::vector<bool> rest_flags(const std::vector<Eigen::Vector3d>& acc,
                             const std::vector<Eigen::Vector3d>& gyro,
                             const StaticOptions<double>& rest) {
  std::vector<bool> flags(acc.size(), false);
  StaticDetector<double, 256> det(rest);
  std::vector<std::size_t> index;  // detector sample -> epoch
  index.reserve(acc.size());
  const bool with_gyro = !gyro.empty();
  for (std::size_t k = 0; k < acc.size(); ++k) {
    // Refused: NaN (no reading) or a zero vector; the window stays as it was.
    const Status st = with_gyro ? det.add(acc[k], gyro[k]) : det.add(acc[k]);
    if (st != Status::ok) continue;
    index.push_back(k);
    if (det.at_rest()) flags[index[det.centre()]] = true;
  }
  return flags;
}

ImuFit fit_imu(EpochStore& epochs, const Calibration<double>& mag, const ImuOptions& options) {
  const StaticOptions<double>& rest = options.rest;
  ImuFit f;
  std::vector<Eigen::Vector3d> acc, gyro;
  acc.reserve(epochs.size());
  if (epochs.has_gyro()) gyro.reserve(epochs.size());
  epochs.rewind();
  while (const double* r = epochs.next()) {
    acc.push_back(epochs.acc(r));
    if (acc.back().allFinite()) ++f.with_acc;
    if (epochs.has_gyro()) {
      gyro.push_back(epochs.gyro(r));
      if (acc.back().allFinite() && gyro.back().allFinite()) ++f.with_gyro;
    }
  }
  f.gyro = epochs.has_gyro();
  const std::vector<bool> flags = rest_flags(acc, gyro, rest);
  for (bool b : flags) f.at_rest += b;
  f.gyro_warning = gyro_warning(acc, gyro, flags, rest);
  if (f.at_rest == 0) {
    f.why_not = std::string("no samples at rest (see --rest-norm-spread and --rest-direction-rms") +
                (f.gyro ? "; with the gyroscope, --rest-max-rate and --gyro-unit)" : ")");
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
  AlignmentBlock b = block_of(s.alignment, "streaming", al.count());
  b.ambiguous = s.ambiguous;
#ifdef MAGARRAY_TOOL_HAVE_CERES
  if (options.ml) {
    if (const auto res = refine(epochs, acc, flags, AlignmentMLStart{mag, a.cal, s.alignment},
                                a.noise_sigma, options, f.ml_note, f.ml_stride)) {
      // The ML's R maps its own calibrated magnetometer frame; the file's calibration is
      // `mag`'s: R Q, Q the rotation between the two calibrated frames (Q m = the ML's
      // calibrated vector for `mag`'s m, to the calibrations' difference). φ is on the left:
      // its covariance stays.
      Alignment<double> al_ml = *res->alignment;
      al_ml.rotation = polar_rotation<double>(
          Eigen::Matrix3d(al_ml.rotation * res->magnetometer->Cinv * mag.Cinv.inverse()));
      b = block_of(al_ml, "ml", res->pairs);
      b.ambiguous = s.ambiguous;
      f.accelerometer->cal = *res->accelerometer;
    }
  }
#endif
  b.parameter_covariance = parameter_covariance(
      epochs, acc, flags, mag, f.accelerometer->cal, b, options.mag_noise_std,
      f.accelerometer->noise_sigma, std::max<std::uint64_t>({1, options.mag_stride, f.ml_stride}));
  if (!b.parameter_covariance)
    f.covariance_note =
        "no parameter_covariance: the joint bound does not exist at these values (a noise "
        "estimated at zero, or rests that do not determine it); heading's 1 sigma leaves the "
        "calibrations' errors out";
  f.alignment = b;
  return f;
}

}  // namespace magarray::tool
