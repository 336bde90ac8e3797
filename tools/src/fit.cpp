// The estimator adapter (see fit.hpp). Each estimator is wired where its header exists.
#include "fit.hpp"

#include "errors.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#if __has_include(<magarray/consistent.hpp>)
#include <magarray/consistent.hpp>
#define MAGARRAY_TOOL_HAVE_CONSISTENT 1
#endif
#if __has_include(<magarray/akf.hpp>)
#include <magarray/akf.hpp>
#define MAGARRAY_TOOL_HAVE_AKF 1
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

[[noreturn]] void unavailable(Method m, const char* what) {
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
  if (!r.cal) r.failure = "the consistent estimator found no valid ellipsoid";
  else r.noise_variance = static_cast<double>(est.noise_variance());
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
#error "wire the ML solver here"
#else
  (void)in;
  unavailable(Method::ml, "the Ceres maximum-likelihood solver (magarray/ceres/) is not part of it yet");
#endif
}

}  // namespace magarray::tool
