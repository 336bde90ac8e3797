// The estimator adapter (see fit.hpp): magarray::calibrate() for LS, AKF, consistent; ML by Ceres.
#include "fit.hpp"

#include "errors.hpp"

#ifdef MAGARRAY_TOOL_HAVE_CERES
#include <magarray/ceres/ml.hpp>
#include <magarray/ceres/ml_array.hpp>
#endif

#include <cmath>
#include <limits>

namespace magarray::tool {

namespace {

// Peak RSS per fitted epoch of an ML solve, measured as the slope of peak RSS between two
// runs (docs/cli.md, "Input, limits and memory"): 5·10⁴ and 2·10⁵ epochs of one sensor
// (82 and 295 MiB), 5,000 and 15,000 epochs of 32 sensors (145 and 413 MiB).
constexpr double ml_single_bytes_per_epoch = 1500;
constexpr double ml_array_bytes_per_reading = 880;
// The joint ML of the alignment (imu.cpp): a moving epoch costs what one of the single
// sensor's does, an epoch at rest 2.8 kB. Solved from two runs of the dwell simulation,
// 98,000 epochs (23,684 at rest: 176 MiB above the streaming run) and 61,600 (22,406 at
// rest: 121 MiB); the default assumes every epoch at rest.
constexpr double ml_alignment_bytes_per_pair = 2800;
// What the fitted epochs may take of the 1 GB a default run stays under (the rest: the
// program, the solver's fixed costs).
constexpr double ml_memory_budget = 0.9e9;

}  // namespace

std::optional<Method> parse_method(const std::string& name) {
  if (name == "consistent") return Method::consistent;
  if (name == "akf") return Method::akf;
  if (name == "ml") return Method::ml;
  if (name == "ls") return Method::ls;
  return std::nullopt;
}

const char* method_name(Method m) {
  switch (m) {
    case Method::consistent: return "consistent";
    case Method::akf: return "akf";
    case Method::ml: return "ml";
    case Method::ls: return "ls";
  }
  return "?";
}

bool method_available(Method m) {
#ifdef MAGARRAY_TOOL_HAVE_CERES
  (void)m;
  return true;
#else
  return m != Method::ml;
#endif
}

void require_available(Method m) {
  if (!method_available(m))
    throw InputError(
        std::string("method '") + method_name(m) +
        "' is not available in this build (it was built without Ceres, magarray/ceres/); "
        "available: consistent, akf, ls");
}

EpochStore::EpochStore(bool with_acc, bool with_gyro, int kept_sensors)
    : acc_(with_acc),
      gyro_(with_acc && with_gyro),
      kept_(kept_sensors),
      spool_(3 + (acc_ ? 3 : 0) + (gyro_ ? 3 : 0) + 3 * static_cast<std::size_t>(kept_sensors)),
      rec_(spool_.width()) {}

void EpochStore::append(const Epoch& e) {
  std::size_t k = 0;
  for (int a = 0; a < 3; ++a) rec_[k++] = e.sample(a);
  if (acc_)
    for (int a = 0; a < 3; ++a) rec_[k++] = e.acc(a);
  if (gyro_)
    for (int a = 0; a < 3; ++a) rec_[k++] = e.gyro(a);
  for (int i = 0; i < kept_; ++i)
    for (int a = 0; a < 3; ++a) rec_[k++] = e.sensors[i](a);
  spool_.append(rec_.data());
}

Eigen::Vector3d EpochStore::acc(const double* r) const {
  if (!acc_) return Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  return {r[3], r[4], r[5]};
}

Eigen::Vector3d EpochStore::gyro(const double* r) const {
  if (!gyro_) return Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  return {r[6], r[7], r[8]};
}

Eigen::Vector3d EpochStore::sensor(const double* r, int i) const {
  const double* p = r + 3 + (acc_ ? 3 : 0) + (gyro_ ? 3 : 0) + 3 * i;
  return {p[0], p[1], p[2]};
}

// Measured peak RSS of `magarray calibrate --method ml` over epochs fitted (docs/cli.md):
// a single sensor, and the joint solve of N sensors (its residuals per sensor reading).
double ml_bytes_per_epoch(int n) {
  return n <= 1 ? ml_single_bytes_per_epoch : ml_array_bytes_per_reading * n;
}

std::uint64_t default_ml_max_samples(int n) {
  return static_cast<std::uint64_t>(ml_memory_budget / ml_bytes_per_epoch(n));
}

std::uint64_t default_alignment_ml_max_samples() {
  return static_cast<std::uint64_t>(ml_memory_budget / ml_alignment_bytes_per_pair);
}

namespace {

/// LS, AKF and consistent: the library's batch entry point over the stored epochs (one
/// pass of the store per pass of calibrate()), drawing the progress bar over all passes.
FitResult fit_library(Method m, const FitInput& in) {
  FitResult r;
  magarray::CalibrateOptions<double> o = in.options;
  o.method = m == Method::ls
                 ? magarray::Method::least_squares
                 : (m == Method::akf ? magarray::Method::akf : magarray::Method::consistent);
  r.solver = m == Method::ls
                 ? "the least-squares fit"
                 : (m == Method::akf ? "the adaptive Kalman filter" : "the consistent estimator");
  EpochStore& store = in.epochs;
  const std::uint64_t n = store.size();
  const double total = static_cast<double>(n) * o.passes();
  std::uint64_t k = 0, before = 0;  // position in this pass; samples of the passes before
  store.rewind();
  auto source = magarray::rewindable_source(
      [&](Eigen::Vector3d& sample) {
        const double* rec = store.next();
        if (!rec) return false;
        if (in.progress && (k & 4095u) == 0)
          in.progress->update(static_cast<double>(before + k) / total);
        ++k;
        sample = EpochStore::sample(rec);
        return true;
      },
      [&] {
        before += k;
        k = 0;
        store.rewind();
      });
  (void)magarray::calibrate(o, source, &r.summary);
  return r;
}

#ifdef MAGARRAY_TOOL_HAVE_CERES
/// ML: the solver needs every sample in memory, so it runs beside calibrate() with the same
/// steps: the provisional F and the excitation threshold before, the rescaling and the
/// second pass with its limits after.
FitResult fit_ml(const FitInput& fin) {
  FitResult r;
  // The solver holds every epoch it fits: the store, thinned evenly to max_samples.
  struct InMemory {
    std::vector<Eigen::Vector3d> samples;
    std::vector<std::vector<Eigen::Vector3d>> sensor_readings;
    const std::vector<std::vector<Eigen::Vector3d>>* sensors = nullptr;
    std::vector<Eigen::Matrix3d> mounting;
    magarray::CalibrateOptions<double> options;
    Progress* progress = nullptr;
  } in;
  {
    EpochStore& store = fin.epochs;
    const std::uint64_t total = store.size();
    const std::uint64_t cap = fin.max_samples > 0 ? fin.max_samples : total;
    r.stride = total > cap ? (total + cap - 1) / cap : 1;
    store.rewind();
    std::uint64_t k = 0;
    while (const double* rec = store.next()) {
      if (k++ % r.stride != 0) continue;
      in.samples.push_back(EpochStore::sample(rec));
      if (store.kept_sensors() > 0) {
        std::vector<Eigen::Vector3d> e(static_cast<std::size_t>(store.kept_sensors()));
        for (int i = 0; i < store.kept_sensors(); ++i)
          e[static_cast<std::size_t>(i)] = store.sensor(rec, i);
        in.sensor_readings.push_back(std::move(e));
      }
    }
    if (r.stride > 1) r.fitted = in.samples.size();
    in.sensors = store.kept_sensors() > 0 ? &in.sensor_readings : nullptr;
    in.mounting = fin.mounting;
    in.options = fin.options;
    in.progress = fin.progress;
  }
  magarray::CalibrateSummary<double>& s = r.summary;
  const magarray::CalibrateOptions<double>& o = in.options;
  const bool array = in.sensors && !in.sensors->empty() && in.sensors->front().size() > 1;
  r.solver = array ? "the joint maximum-likelihood solve" : "the maximum-likelihood solve";
  const auto stats = sample_statistics(in.samples.begin(), in.samples.end(), o.sensor_range);
  const bool given = o.field_norm > 0;
  const double F = given ? o.field_norm : stats.spread;
  s.fit_field_norm = F;
  s.samples = in.samples.size();
  s.count = stats.count;
  s.excitation = stats.excitation(F);
  if (stats.count < o.min_samples) {
    s.status = Status::too_few_samples;
    return r;
  }
  if ((s.status = o.excitation.check(s.excitation)) != Status::ok) return r;

  if (in.progress) in.progress->update(0.0);
  std::optional<Calibration<double>> cal;
  if (array) {
    // An array is solved jointly: every sensor gets its own C_i, b_i (docs/design.md §4.3).
    const std::size_t N = in.sensors->front().size();
    std::vector<Eigen::Matrix<double, 3, Eigen::Dynamic>> readings;
    readings.reserve(in.sensors->size());
    for (const auto& epoch : *in.sensors) {
      Eigen::Matrix<double, 3, Eigen::Dynamic> m(3, static_cast<Eigen::Index>(N));
      for (std::size_t i = 0; i < N; ++i) m.col(static_cast<Eigen::Index>(i)) = epoch[i];
      readings.push_back(std::move(m));
    }
    MLArrayOptions ao;
    ao.field_norm = F;
    ao.nominal_mounting = in.mounting;
    if (o.noise_variance)
      ao.noise_std.assign(N, std::sqrt(*o.noise_variance * static_cast<double>(N)));
    ao.compute_covariance = false;
    const MLArrayResult a = ml_calibrate_array(readings, ao);
    s.status = a.status;
    if (a.ok() && a.unified) {
      cal = a.unified;
      double v = 0;
      for (double sd : a.noise_std) v += sd * sd;
      s.noise_variance = v / static_cast<double>(a.noise_std.size()) / static_cast<double>(N);
      for (std::size_t i = 0; i < a.sensors.size(); ++i)
        r.per_sensor.push_back({static_cast<int>(i), a.sensors[i]});
    }
  } else {
    MLOptions mo;
    mo.field_norm = F;
    if (o.noise_variance) mo.noise_std = std::sqrt(*o.noise_variance);
    mo.noise_model = o.noise_model;
    mo.compute_covariance = false;
    const MLResult m = ml_calibrate(in.samples, mo);
    s.status = m.status;
    if (m.ok() && m.calibration) {
      cal = m.calibration;
      s.noise_variance = m.noise_std * m.noise_std;
      if (o.noise_model == NoiseModel::per_axis) {
        s.noise_variance_axes = m.noise_std_axes.cwiseAbs2();
        s.noise_variance = s.noise_variance_axes->mean();
      }
    }
  }
  if (in.progress) in.progress->update(1.0);
  if (!cal) {
    if (s.status == Status::ok) s.status = Status::not_positive_definite;
    return r;
  }
  if (!given && (s.status = cal->with_unit_determinant(*cal)) != Status::ok) return r;
  s.calibration = *cal;
  s.quality =
      calibration_quality(s.calibration, in.samples.begin(), in.samples.end(), o.sensor_range);
  s.assessed = true;
  s.status = o.check(s.quality);
  return r;
}
#endif

}  // namespace

FitResult fit(Method m, const FitInput& in) {
  require_available(m);
#ifdef MAGARRAY_TOOL_HAVE_CERES
  if (m == Method::ml) return fit_ml(in);
#endif
  return fit_library(m, in);
}

}  // namespace magarray::tool
