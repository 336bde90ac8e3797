// The estimator adapter (see fit.hpp). Each estimator is wired where its header exists.
#include "fit.hpp"

#include "errors.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

// CMake sets MAGARRAY_TOOL_HAVE_<METHOD> for each estimator header present (and Ceres
// for ML), so a header that appears later rebuilds this file.
#ifdef MAGARRAY_TOOL_HAVE_CONSISTENT
#include <magarray/consistent.hpp>
#endif
#ifdef MAGARRAY_TOOL_HAVE_AKF
#include <magarray/akf.hpp>
#endif
#ifdef MAGARRAY_TOOL_HAVE_ML
#include <magarray/ceres/ml.hpp>
#include <magarray/ceres/ml_array.hpp>
#endif

#include <cmath>

namespace magarray::tool {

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
  switch (m) {
    case Method::consistent:
#ifdef MAGARRAY_TOOL_HAVE_CONSISTENT
      return true;
#else
      return false;
#endif
    case Method::akf:
#ifdef MAGARRAY_TOOL_HAVE_AKF
      return true;
#else
      return false;
#endif
    case Method::ml:
#ifdef MAGARRAY_TOOL_HAVE_ML
      return true;
#else
      return false;
#endif
    case Method::ls: return true;
  }
  return false;
}

namespace {

[[noreturn, maybe_unused]] void unavailable(Method m, const char* what) {
  throw InputError(std::string("method '") + method_name(m) + "' is not available in this build (" +
                   what + "); available: " +
                   (method_available(Method::consistent) ? "consistent " : "") +
                   (method_available(Method::akf) ? "akf " : "") +
                   (method_available(Method::ml) ? "ml " : "") + "ls");
}

}  // namespace

FitResult fit(Method m, const FitInput& in) {
  switch (m) {
    case Method::consistent: return fit_consistent(in);
    case Method::akf: return fit_akf(in);
    case Method::ml: return fit_ml(in);
    case Method::ls: return fit_ls(in);
  }
  throw InputError("unknown method");
}

std::optional<Calibration<double>> least_squares_fit(const std::vector<Eigen::Vector3d>& samples,
                                                     double field_norm) {
  if (samples.size() < 9) return std::nullopt;
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const auto& m : samples) c += m;
  c /= static_cast<double>(samples.size());
  double s2 = 0;
  for (const auto& m : samples) s2 += (m - c).squaredNorm();
  const double s = std::sqrt(s2 / static_cast<double>(samples.size()));
  if (!(s > 0)) return std::nullopt;
  // Centring and scaling keep the 9x9 normal matrix well conditioned (x9 would
  // otherwise cancel by bᵀRb/F², ellipsoid.hpp).
  Matrix9<double> N = Matrix9<double>::Zero();
  Vector9<double> r = Vector9<double>::Zero();
  for (const auto& m : samples) {
    const Eigen::Vector3d z = (m - c) / s;
    const RowVector9<double> h = regressor(z);
    N.noalias() += h.transpose() * h;
    r.noalias() += h.transpose() * target(z);
  }
  const Eigen::SelfAdjointEigenSolver<Matrix9<double>> es(N, Eigen::EigenvaluesOnly);
  if (!(es.eigenvalues()(0) > 1e-14 * es.eigenvalues()(8))) return std::nullopt;
  const Eigen::LLT<Matrix9<double>> llt(N);
  if (llt.info() != Eigen::Success) return std::nullopt;
  const Vector9<double> x = llt.solve(r);
  const auto e = ellipsoid_from_parameters(x, 1.0);
  if (!e) return std::nullopt;
  // (z − b_z)ᵀ R_z (z − b_z) = 1 with z − b_z = (m̃ − b)/s:  b = c + s b_z, R = F² R_z / s².
  return Calibration<double>::from_ellipsoid(Eigen::Matrix3d(e->R * (field_norm * field_norm / (s * s))),
                                             Eigen::Vector3d(c + s * e->b), field_norm);
}

FitResult fit_ls(const FitInput& in) {
  FitResult r;
  r.cal = least_squares_fit(in.samples, in.field_norm);
  if (!r.cal) r.failure = "the least-squares fit is singular or not an ellipsoid";
  return r;
}

FitResult fit_consistent(const FitInput& in) {
#ifdef MAGARRAY_TOOL_HAVE_CONSISTENT
  typename ConsistentEstimator<double>::Options o;
  o.field_norm = in.field_norm;
  if (in.noise_variance) o.noise_variance = *in.noise_variance;
  ConsistentEstimator<double> est(o);
  FitResult r;
  const std::size_t n = in.samples.size();
  for (std::size_t k = 0; k < n; ++k) {
    const Status st = est.add(in.samples[k]);
    if (st != Status::ok) r.rejected[to_string(st)]++;
    if (in.progress && (k & 4095u) == 0) in.progress->update(static_cast<double>(k) / static_cast<double>(n));
  }
  r.cal = est.calibration();
  if (!r.cal) {
    r.failure = "the consistent estimator found no valid ellipsoid";
    return r;
  }
  if (const auto v = est.noise_variance()) r.noise_variance = static_cast<double>(*v);
  return r;
#else
  (void)in;
  unavailable(Method::consistent, "magarray/consistent.hpp is not part of it yet");
#endif
}

FitResult fit_akf(const FitInput& in) {
#ifdef MAGARRAY_TOOL_HAVE_AKF
  typename AdaptiveKalmanFilter<double>::Options o;
  o.field_norm = in.field_norm;
  // Precondition on the data's own centre and spread (the filter's default is the
  // first sample and F): it conditions the problem best.
  if (!in.samples.empty()) {
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (const auto& m : in.samples) c += m;
    c /= static_cast<double>(in.samples.size());
    double s2 = 0;
    for (const auto& m : in.samples) s2 += (m - c).squaredNorm();
    o.centre = c;
    o.scale = std::sqrt(s2 / static_cast<double>(in.samples.size()));
  }
  AdaptiveKalmanFilter<double> akf(o);
  FitResult r;
  const std::size_t n = in.samples.size();
  for (std::size_t k = 0; k < n; ++k) {
    const Status st = akf.update(in.samples[k]);
    if (st != Status::ok) r.rejected[to_string(st)]++;
    if (in.progress && (k & 4095u) == 0) in.progress->update(static_cast<double>(k) / static_cast<double>(n));
  }
  r.cal = akf.calibration();
  if (!r.cal) r.failure = "the adaptive Kalman filter has no valid ellipsoid";
  return r;
#else
  (void)in;
  unavailable(Method::akf, "magarray/akf.hpp is not part of it yet");
#endif
}

FitResult fit_ml(const FitInput& in) {
#ifdef MAGARRAY_TOOL_HAVE_ML
  FitResult r;
  if (in.progress) in.progress->update(0.0);
  if (in.sensors && !in.sensors->empty() && in.sensors->front().size() > 1) {
    // An array is solved jointly: every sensor gets its own C_i, b_i (DESIGN.md §4.3).
    const std::size_t N = in.sensors->front().size();
    std::vector<Eigen::Matrix<double, 3, Eigen::Dynamic>> readings;
    readings.reserve(in.sensors->size());
    for (const auto& epoch : *in.sensors) {
      Eigen::Matrix<double, 3, Eigen::Dynamic> m(3, static_cast<Eigen::Index>(N));
      for (std::size_t i = 0; i < N; ++i) m.col(static_cast<Eigen::Index>(i)) = epoch[i];
      readings.push_back(std::move(m));
    }
    MLArrayOptions o;
    o.field_norm = in.field_norm;
    o.nominal_mounting = in.mounting;
    if (in.noise_variance) o.noise_std.assign(N, std::sqrt(*in.noise_variance * static_cast<double>(N)));
    o.compute_covariance = false;
    const MLArrayResult a = ml_calibrate_array(readings, o);
    if (in.progress) in.progress->update(1.0);
    if (!a.ok() || !a.unified) {
      r.failure = std::string("the joint maximum-likelihood solve failed (") + to_string(a.status) + ")";
      return r;
    }
    r.cal = a.unified;
    double v = 0;
    for (double s : a.noise_std) v += s * s;
    r.noise_variance = v / static_cast<double>(a.noise_std.size()) / static_cast<double>(N);
    for (std::size_t i = 0; i < a.sensors.size(); ++i) r.per_sensor.push_back({static_cast<int>(i), a.sensors[i]});
    return r;
  }
  MLOptions o;
  o.field_norm = in.field_norm;
  if (in.noise_variance) o.noise_std = std::sqrt(*in.noise_variance);
  o.compute_covariance = false;
  const MLResult m = ml_calibrate(in.samples, o);
  if (in.progress) in.progress->update(1.0);
  if (!m.ok() || !m.calibration) {
    r.failure = std::string("the maximum-likelihood solve failed (") + to_string(m.status) + ")";
    return r;
  }
  r.cal = m.calibration;
  r.noise_variance = m.noise_std * m.noise_std;
  return r;
#else
  (void)in;
  unavailable(Method::ml, "it was built without Ceres (magarray/ceres/)");
#endif
}

}  // namespace magarray::tool
