// Joint maximum-likelihood calibration of a magnetometer array with Ceres (docs/design.md §4.3).
#pragma once

#include <magarray/ceres/ml.hpp>
#include <magarray/crlb.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/factorization.hpp>
#include <magarray/status.hpp>

#include <ceres/ordered_groups.h>
#include <ceres/problem.h>
#include <ceres/sized_cost_function.h>
#include <ceres/solver.h>
#include <ceres/sphere_manifold.h>

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <memory>
#include <optional>
#include <utility>
#include <vector>

namespace magarray {

/// Options of the joint array ML solve.
struct MLArrayOptions {
  double field_norm = 0.0;  ///< F, in the raw units; required
  /// Nominal mounting rotations T_i = C_b^{b_i} used to form the unified average
  /// (1/N) Σ T_iᵀ m̃_i, as SensorArray does; empty for identity.
  std::vector<Eigen::Matrix3d> nominal_mounting;
  /// Known per-sensor noise σ_i: residuals are weighted by 1/σ_i. Empty: equal weights.
  std::vector<double> noise_std;
  /// Estimate σ_i from the residuals and re-solve with weights 1/σ̂_i (iteratively
  /// reweighted ML), up to `reweight_passes` extra solves or until σ̂ changes < 0.1%.
  bool estimate_sensor_noise = false;
  int reweight_passes = 5;
  MLStart start = MLStart::ellipsoid_fit;  ///< start of the unified solve (see below)
  bool compute_covariance = true;
  MLSolverOptions solver;
};

/// Result of the joint array ML solve; the per-sensor fields have N entries and are filled
/// only when `status == Status::ok`.
///
/// Gauge: the common frame is chosen so that the unified C̄ = (1/N) Σ T_iᵀ Ĉ_i is
/// symmetric. Then `unified` is exactly the library's default calibration of the averaged
/// data (Cinv = symmetric root of R̄), and sensor i's `Cinv = Ĉ_i⁻¹` maps its own readings
/// into that same frame: it includes the sensor's rotation, so it is *not* the symmetric
/// root of R_i. Every sensor's R_i = (Ĉ_i Ĉ_iᵀ)⁻¹ and b_i are gauge free.
struct MLArrayResult {
  Status status = Status::not_converged;
  std::vector<Calibration<double>> sensors;  ///< per sensor, in the common frame
  std::vector<Eigen::Matrix3d> C;            ///< Ĉ_i in the common frame
  /// polar(Ĉ₀⁻¹Ĉ_i): sensor i's rotation relative to sensor 0 (observable only up to
  /// conjugation by the common gauge rotation); entry 0 is I.
  std::vector<Eigen::Matrix3d> relative_rotation;
  std::optional<Calibration<double>> unified;  ///< (R̄, b̄) of the unified average, eq. (10)
  /// σ_i: given, estimated per sensor (estimate_sensor_noise), or one common estimate
  /// √(Σ‖r‖² / (3NM − 2M − 12N + 3)).
  std::vector<double> noise_std;
  std::optional<JointCovariance<double>> covariance;  ///< joint_crlb() at the estimate
  std::vector<Eigen::Vector3d> directions;            ///< û_k in the common frame
  MLReport report;                                    ///< of the last Ceres solve
  int solves = 0;                                     ///< Ceres solves run (1 + reweighting passes)

  bool ok() const { return status == Status::ok; }
};

namespace detail {

/// Residual W (m̃_ik − F (C_i u_k + β_i)) for θ_i = [vec C_i (9, column-major), β_i (3)],
/// W = diag(w) the per-axis weights (three doubles, as SymmetricSensorResidual's), with
/// analytic Jacobians: ∂r/∂vec C = −W F (uᵀ ⊗ I₃), ∂r/∂β = −W F I, ∂r/∂u = −W F C_i.
class FullSensorResidual final : public ceres::SizedCostFunction<3, 12, 3> {
 public:
  FullSensorResidual(const Eigen::Vector3d& m, double F, const double* w) : m_(m), F_(F), w_(w) {}
  bool Evaluate(double const* const* p, double* r, double** J) const override {
    const double* t = p[0];
    const double* u = p[1];
    const double wF[3] = {w_[0] * F_, w_[1] * F_, w_[2] * F_};
    for (int a = 0; a < 3; ++a)
      r[a] = w_[a] * m_(a) - wF[a] * (t[a] * u[0] + t[3 + a] * u[1] + t[6 + a] * u[2] + t[9 + a]);
    if (J == nullptr) return true;
    if (J[0] != nullptr) {
      Eigen::Map<Eigen::Matrix<double, 3, 12, Eigen::RowMajor>> Jt(J[0]);
      Jt.setZero();
      for (int a = 0; a < 3; ++a) {
        Jt(a, a) = -wF[a] * u[0];
        Jt(a, 3 + a) = -wF[a] * u[1];
        Jt(a, 6 + a) = -wF[a] * u[2];
        Jt(a, 9 + a) = -wF[a];
      }
    }
    if (J[1] != nullptr) {
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> Ju(J[1]);
      Ju = Eigen::Map<const Eigen::Matrix3d>(t);  // column-major vec C
      for (int a = 0; a < 3; ++a) Ju.row(a) *= -wF[a];
    }
    return true;
  }

 private:
  Eigen::Vector3d m_;
  double F_;
  const double* w_;  ///< residual weights per axis
};

template <class S, int N>
using ArrayReadings = std::vector<Eigen::Matrix<S, 3, N>>;

/// Sensor i's reading at epoch k, in double.
template <class S, int N>
Eigen::Vector3d array_reading(const ArrayReadings<S, N>& readings, int k, int i) {
  return readings[static_cast<std::size_t>(k)].col(i).template cast<double>();
}

/// Degrees of freedom of the joint solve: 3NM residuals, 2M + 12N − 3 unknowns.
inline double array_dof(int M, int n) { return 3.0 * n * M - 2.0 * M - 12.0 * n + 3.0; }

/// The refusals of ml_calibrate_array that need no solve (see there).
template <class S, int N>
Status check_array_input(const ArrayReadings<S, N>& readings, const MLArrayOptions& options) {
  const double F = options.field_norm;
  if (!(std::isfinite(F) && F > 0.0)) return Status::invalid_field_norm;
  const int M = static_cast<int>(readings.size());
  if (M < 10) return Status::too_few_samples;
  const int n = static_cast<int>(readings[0].cols());
  if (n < 1) return Status::size_mismatch;
  const std::size_t nn = static_cast<std::size_t>(n);
  for (const auto& r : readings) {
    if (r.cols() != n) return Status::size_mismatch;
    if (!all_finite(r)) return Status::non_finite_sample;
  }
  if (!options.nominal_mounting.empty() && options.nominal_mounting.size() != nn)
    return Status::size_mismatch;
  if (!options.noise_std.empty() && options.noise_std.size() != nn) return Status::size_mismatch;
  for (double s : options.noise_std)
    if (!(std::isfinite(s) && s > 0.0)) return Status::invalid_argument;
  if (!valid_solver_options(options.solver) || options.reweight_passes < 0)
    return Status::invalid_argument;
  if (!(array_dof(M, n) > 0.0)) return Status::too_few_samples;
  return Status::ok;
}

/// The nominal mountings T_i, identity when none are given.
inline std::vector<Eigen::Matrix3d> array_mountings(const MLArrayOptions& options, std::size_t n) {
  if (options.nominal_mounting.empty())
    return std::vector<Eigen::Matrix3d>(n, Eigen::Matrix3d::Identity());
  return options.nominal_mounting;
}

/// ML on the unified average (1/N) Σ T_iᵀ m̃_ik of each epoch (eq. 10): its directions
/// start the joint solve.
template <class S, int N>
MLResult unified_solve(const ArrayReadings<S, N>& readings, const std::vector<Eigen::Matrix3d>& T,
                       const MLArrayOptions& options,
                       const std::optional<Calibration<double>>& unified_start) {
  const int M = static_cast<int>(readings.size());
  const int n = static_cast<int>(T.size());
  std::vector<Eigen::Vector3d> avg(static_cast<std::size_t>(M), Eigen::Vector3d::Zero());
  for (int k = 0; k < M; ++k) {
    for (int i = 0; i < n; ++i)
      avg[static_cast<std::size_t>(k)] +=
          T[static_cast<std::size_t>(i)].transpose() * array_reading(readings, k, i);
    avg[static_cast<std::size_t>(k)] /= static_cast<double>(n);
  }
  MLOptions uo;
  uo.field_norm = options.field_norm;
  uo.start = options.start;
  uo.compute_covariance = false;
  uo.solver = options.solver;
  return ml_calibrate(avg, uo, unified_start);
}

/// Each sensor by linear least squares given the directions, m̃_ik = [C_i b_i] [F u_k; 1]:
/// the start of the joint solve. False when the directions do not determine it.
template <class S, int N>
bool sensors_given_directions(const ArrayReadings<S, N>& readings,
                              const std::vector<Eigen::Vector3d>& dir, double F,
                              std::vector<Eigen::Matrix3d>& C, std::vector<Eigen::Vector3d>& b) {
  const int n = static_cast<int>(readings[0].cols());
  Eigen::Matrix4d A = Eigen::Matrix4d::Zero();
  for (const auto& u : dir) {
    const Eigen::Vector4d x(F * u(0), F * u(1), F * u(2), 1.0);
    A += x * x.transpose();
  }
  const Eigen::LDLT<Eigen::Matrix4d> lA(A);
  if (lA.info() != Eigen::Success || !(lA.vectorD().minCoeff() > 1e-12 * lA.vectorD().maxCoeff()))
    return false;
  C.resize(static_cast<std::size_t>(n));
  b.resize(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    Eigen::Matrix<double, 3, 4> B = Eigen::Matrix<double, 3, 4>::Zero();
    for (std::size_t k = 0; k < dir.size(); ++k) {
      const Eigen::Vector3d& u = dir[k];
      B += array_reading(readings, static_cast<int>(k), i) *
           Eigen::Vector4d(F * u(0), F * u(1), F * u(2), 1.0).transpose();
    }
    const Eigen::Matrix<double, 3, 4> Cb = lA.solve(B.transpose()).transpose();
    C[static_cast<std::size_t>(i)] = Cb.leftCols<3>();
    b[static_cast<std::size_t>(i)] = Cb.col(3);
  }
  return true;
}

/// Residual weights 1/σ_i of the first solve: the σ_i given, else equal weights.
inline std::vector<double> initial_weights(const MLArrayOptions& options, std::size_t n) {
  std::vector<double> w(n, 1.0);
  if (!options.noise_std.empty())
    for (std::size_t i = 0; i < n; ++i) w[i] = 1.0 / options.noise_std[i];
  return w;
}

/// The joint solve's unknowns and its Ceres problem: θ₀ = [g₀, β₀] (C₀ symmetric, the
/// gauge of the solve), θ_i = [vec C_i, β_i] for i ≥ 1, β = b/F, the shared directions
/// u_k, and the residual weights 1/σ_i, which may change between solves (reweighting).
template <class S, int N>
class ArrayProblem {
 public:
  /// Starts from C_i, b_i and the directions in the gauge of the solve (C₀ ≈ G₀), with
  /// θ₀ from G₀ itself.
  ArrayProblem(const ArrayReadings<S, N>& readings, double F, const Eigen::Matrix3d& G0,
               const std::vector<Eigen::Matrix3d>& C, const std::vector<Eigen::Vector3d>& b,
               const std::vector<Eigen::Vector3d>& dir, std::vector<double> weights)
      : readings_(readings), F_(F), w_(weights.size()) {
    for (std::size_t i = 0; i < weights.size(); ++i) set_weight(i, weights[i]);
    set_start(G0, C, b, dir);
    add_residuals();
  }

  std::size_t sensors() const { return w_.size(); }
  int epochs() const { return static_cast<int>(readings_.size()); }
  Eigen::Matrix3d C(std::size_t i) const {
    return i == 0 ? symmetric_from_theta(theta(0))
                  : Eigen::Matrix3d(Eigen::Map<const Eigen::Matrix3d>(theta(i)));
  }
  Eigen::Vector3d b(std::size_t i) const {
    const std::size_t o = i == 0 ? 6 : 9;
    const double* t = theta(i);
    return F_ * Eigen::Vector3d(t[o], t[o + 1], t[o + 2]);
  }
  Eigen::Vector3d u(int k) const {
    return Eigen::Map<const Eigen::Vector3d>(&u_[3 * static_cast<std::size_t>(k)]);
  }
  double weight(std::size_t i) const { return w_[i][0]; }
  void set_weight(std::size_t i, double w) { w_[i] = {w, w, w}; }

  /// Levenberg-Marquardt from the current values, which it overwrites.
  ceres::Solver::Summary solve(const MLSolverOptions& o) { return problem_.solve(o); }

  /// Per-sensor noise from the residuals, each with its own degrees of freedom
  /// 3M − (12 − 3/N) − Σ_k h_ik, where h_ik (Σ_i h_ik = 2) is sensor i's share of
  /// direction u_k: its leverage w_i² tr(K_i W_k⁻¹ K_iᵀ), K_i = F C_i P_k.
  std::vector<double> sensor_noise() const {
    const std::size_t nn = sensors();
    const int M = epochs();
    std::vector<double> ss(nn, 0.0), lev(nn, 0.0);
    std::vector<Eigen::Matrix3d> Cc(nn);
    std::vector<Eigen::Vector3d> bc(nn);
    for (std::size_t i = 0; i < nn; ++i) {
      Cc[i] = C(i);
      bc[i] = b(i);
    }
    std::vector<Eigen::Matrix<double, 3, 2>> K(nn);
    for (int k = 0; k < M; ++k) {
      const Eigen::Vector3d uk = u(k);
      const Eigen::Matrix<double, 3, 2> P = tangent_basis<double>(uk);
      Eigen::Matrix2d W = Eigen::Matrix2d::Zero();
      for (std::size_t i = 0; i < nn; ++i) {
        const Eigen::Vector3d m = array_reading(readings_, k, static_cast<int>(i));
        ss[i] += (m - F_ * Cc[i] * uk - bc[i]).squaredNorm();
        K[i] = (weight(i) * F_) * Cc[i] * P;
        W += K[i].transpose() * K[i];
      }
      const Eigen::Matrix2d Wi = W.inverse();
      for (std::size_t i = 0; i < nn; ++i) lev[i] += (K[i] * Wi * K[i].transpose()).trace();
    }
    for (std::size_t i = 0; i < nn; ++i) {
      const double d = 3.0 * M - (12.0 - 3.0 / static_cast<double>(nn)) - lev[i];
      ss[i] = d > 0.0 ? std::sqrt(ss[i] / d) : 0.0;
    }
    return ss;
  }

 private:
  double* theta(std::size_t i) { return theta_.data() + (i == 0 ? 0 : 12 * i - 3); }
  const double* theta(std::size_t i) const { return theta_.data() + (i == 0 ? 0 : 12 * i - 3); }

  /// θ and u from the start (β = b/F keeps every block O(1) for Ceres' relative tolerances).
  void set_start(const Eigen::Matrix3d& G0, const std::vector<Eigen::Matrix3d>& C,
                 const std::vector<Eigen::Vector3d>& b, const std::vector<Eigen::Vector3d>& dir) {
    theta_.resize(12 * C.size() - 3);
    theta_from_symmetric(G0, theta(0));
    for (int a = 0; a < 3; ++a) theta(0)[6 + a] = b[0](a) / F_;
    for (std::size_t i = 1; i < C.size(); ++i) {
      Eigen::Map<Eigen::Matrix3d>(theta(i)) = C[i];
      for (int a = 0; a < 3; ++a) theta(i)[9 + a] = b[i](a) / F_;
    }
    u_.resize(3 * dir.size());
    for (std::size_t k = 0; k < dir.size(); ++k) {
      Eigen::Map<Eigen::Vector3d> uk(&u_[3 * k]);
      uk = dir[k];
    }
  }

  /// Sensor 0 in the symmetric parametrization, the others full; every epoch shares u_k.
  void add_residuals() {
    for (int k = 0; k < epochs(); ++k) {
      double* uk = &u_[3 * static_cast<std::size_t>(k)];
      for (std::size_t i = 0; i < sensors(); ++i) {
        const Eigen::Vector3d m = array_reading(readings_, k, static_cast<int>(i));
        if (i == 0)
          problem_.add_residual(new SymmetricSensorResidual(m, F_, w_[i].data()), theta(i), uk);
        else
          problem_.add_residual(new FullSensorResidual(m, F_, w_[i].data()), theta(i), uk);
      }
      problem_.add_direction(uk);
    }
    for (std::size_t i = 0; i < sensors(); ++i) problem_.add_parameters(theta(i));
  }

  const ArrayReadings<S, N>& readings_;
  double F_;
  /// Sensor i's block θ_i at offset 0 (i = 0) or 12i − 3, in one allocation: Ceres orders
  /// the blocks of a group by address, so the reduced system keeps the sensor order.
  std::vector<double> theta_;
  std::vector<double> u_;
  /// Residual weights 1/σ_i (the same on each axis), read by the residuals through pointers.
  std::vector<std::array<double, 3>> w_;
  DirectionProblem problem_;
};

/// Iteratively reweighted ML: σ̂_i from the residuals, weights 1/σ̂_i, solve again, up to
/// reweight_passes times or until σ̂ changes < 0.1%. Fills res.noise_std.
template <class S, int N>
Status reweight_by_sensor_noise(ArrayProblem<S, N>& p, const MLArrayOptions& options,
                                MLArrayResult& res) {
  std::vector<double> sig = p.sensor_noise();
  for (int pass = 0; pass < options.reweight_passes; ++pass) {
    double change = 0.0;
    for (std::size_t i = 0; i < p.sensors(); ++i) {
      if (!(sig[i] > 0.0)) return Status::weak_excitation;
      change = std::max(change, std::abs(sig[i] * p.weight(i) - 1.0));  // w = 1/σ of the last solve
      p.set_weight(i, 1.0 / sig[i]);
    }
    if (pass > 0 && change < 1e-3) break;
    const ceres::Solver::Summary summary = p.solve(options.solver);
    ++res.solves;
    res.report = report_from(summary);
    if (summary.termination_type != ceres::CONVERGENCE) return Status::not_converged;
    sig = p.sensor_noise();
  }
  res.noise_std = sig;
  return Status::ok;
}

/// The joint solve, reweighted when the sensors' noise is to be estimated; fills
/// res.solves, res.report and res.noise_std.
template <class S, int N>
Status solve_array(ArrayProblem<S, N>& p, const MLArrayOptions& options, MLArrayResult& res) {
  const ceres::Solver::Summary summary = p.solve(options.solver);
  res.solves = 1;
  res.report = report_from(summary);
  if (summary.termination_type != ceres::CONVERGENCE) return Status::not_converged;
  if (options.estimate_sensor_noise) return reweight_by_sensor_noise(p, options, res);
  const double dof = array_dof(p.epochs(), static_cast<int>(p.sensors()));
  if (!options.noise_std.empty())
    res.noise_std = options.noise_std;
  else
    res.noise_std.assign(p.sensors(), std::sqrt(2.0 * summary.final_cost / dof));
  return Status::ok;
}

/// Each sensor's calibration and relative rotation polar(Ĉ₀⁻¹Ĉ_i), in the output gauge.
inline Status sensor_calibrations(const std::vector<Eigen::Matrix3d>& C,
                                  const std::vector<Eigen::Vector3d>& b, double F,
                                  MLArrayResult& res) {
  const Eigen::Matrix3d C0_inv = C[0].inverse();
  for (std::size_t i = 0; i < C.size(); ++i) {
    const Eigen::Matrix3d Ri = symmetrized(
        Eigen::Matrix3d((C[i] * C[i].transpose()).llt().solve(Eigen::Matrix3d::Identity())));
    if (!spd_eigen(Ri)) return Status::not_positive_definite;
    res.sensors.push_back(Calibration<double>{Ri, b[i], C[i].inverse(), F});
    res.relative_rotation.push_back(i == 0 ? Eigen::Matrix3d::Identity()
                                           : polar_rotation(Eigen::Matrix3d(C0_inv * C[i])));
  }
  res.C = C;
  return Status::ok;
}

/// Moves the solution to the output gauge, C̄ = (1/N) Σ T_iᵀ C_i = G Q → C_i Qᵀ, Q u, so
/// that C̄ is symmetric, and fills res: directions, unified, sensors, relative rotations, C.
template <class S, int N>
Status to_output_gauge(const ArrayProblem<S, N>& p, const std::vector<Eigen::Matrix3d>& T, double F,
                       MLArrayResult& res) {
  const std::size_t nn = p.sensors();
  std::vector<Eigen::Matrix3d> C(nn);
  std::vector<Eigen::Vector3d> b(nn);
  for (std::size_t i = 0; i < nn; ++i) {
    C[i] = p.C(i);
    b[i] = p.b(i);
    if (!all_finite(C[i]) || !all_finite(b[i])) return Status::not_converged;
  }
  Eigen::Matrix3d C_bar = Eigen::Matrix3d::Zero();
  Eigen::Vector3d b_bar = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < nn; ++i) {
    C_bar += T[i].transpose() * C[i];
    b_bar += T[i].transpose() * b[i];
  }
  C_bar /= static_cast<double>(nn);
  b_bar /= static_cast<double>(nn);
  const Eigen::Matrix3d Q = polar_rotation(C_bar);
  for (auto& c : C) c = c * Q.transpose();
  C_bar = C_bar * Q.transpose();
  res.directions.resize(static_cast<std::size_t>(p.epochs()));
  for (int k = 0; k < p.epochs(); ++k)
    res.directions[static_cast<std::size_t>(k)] = (Q * p.u(k)).normalized();
  const Eigen::Matrix3d R_bar =
      (C_bar * C_bar.transpose()).llt().solve(Eigen::Matrix3d::Identity());
  res.unified = Calibration<double>::from_ellipsoid(R_bar, b_bar, F);
  if (!res.unified) return Status::not_positive_definite;
  return sensor_calibrations(C, b, F, res);
}

/// joint_crlb() at the estimate. With one common σ̂ it is computed for σ = 1 and scaled
/// (zero for noise-free data). False when the information there is singular.
inline bool array_covariance(const MLArrayOptions& options, const std::vector<Eigen::Matrix3d>& T,
                             MLArrayResult& res) {
  const double F = options.field_norm;
  const std::size_t nn = res.C.size();
  if (!options.estimate_sensor_noise && options.noise_std.empty()) {
    res.covariance = joint_crlb(res.C, std::vector<double>(nn, 1.0), F, res.directions, T);
    if (res.covariance) {
      const double s2 = res.noise_std[0] * res.noise_std[0];
      for (auto& c : res.covariance->sensors) c.covariance *= s2;
      for (auto& c : res.covariance->relative_rotation) c *= s2;
      res.covariance->unified.covariance *= s2;
    }
  } else {
    res.covariance = joint_crlb(res.C, res.noise_std, F, res.directions, T);
  }
  return res.covariance.has_value();
}

}  // namespace detail

/// Joint maximum-likelihood calibration of N sensors that see the same field directions:
///   m̃_ik = C_i F u_k + b_i + η_ik,   |u_k| = 1,   η_ik ~ N(0, σ_i² I)   (eqs. 5, 8),
/// minimizing Σ_ik ‖m̃_ik − (C_i F u_k + b_i)‖² / σ_i² over every full C_i, b_i and the
/// shared u_k (ceres::SphereManifold<3>, eliminated by a Schur solver). C_i includes
/// sensor i's mounting rotation. Inside the solve the gauge is fixed by C₀ symmetric; the
/// result is then rotated to the documented output gauge (MLArrayResult).
/// Start: ML on the unified average (from `unified_start`, else options.start) gives the
/// directions; each sensor's C_i, b_i then follow by linear least squares.
/// `readings[k]` holds epoch k, column i = sensor i (as sim::Dataset::readings).
/// Refusals: non_finite_sample, invalid_field_norm, too_few_samples (M < 10),
/// size_mismatch (epochs of different N, mounting or σ lists not of size N),
/// invalid_argument (σ_i ≤ 0, bad solver options or start), weak_excitation; after a
/// solve not_converged or not_positive_definite. The unified solve's status is passed on.
template <class S, int N>
MLArrayResult ml_calibrate_array(
    const std::vector<Eigen::Matrix<S, 3, N>>& readings, const MLArrayOptions& options,
    const std::optional<Calibration<double>>& unified_start = std::nullopt) {
  MLArrayResult res;
  const auto fail = [&res](Status st) {
    res.status = st;
    return res;
  };
  Status st = detail::check_array_input(readings, options);
  if (st != Status::ok) return fail(st);
  const double F = options.field_norm;
  const std::vector<Eigen::Matrix3d> T =
      detail::array_mountings(options, static_cast<std::size_t>(readings[0].cols()));

  // 1. ML on the unified average: the shared directions.
  const MLResult uni = detail::unified_solve(readings, T, options, unified_start);
  res.report = uni.report;
  if (!uni.ok()) return fail(uni.status);
  std::vector<Eigen::Vector3d> dir = uni.directions;

  // 2. Each sensor by linear least squares given the directions.
  std::vector<Eigen::Matrix3d> C;
  std::vector<Eigen::Vector3d> b;
  if (!detail::sensors_given_directions(readings, dir, F, C, b))
    return fail(Status::weak_excitation);

  // 3. Gauge of the solve: C₀ = G₀ Q₀ → C_i Q₀ᵀ, Q₀ u, so C₀ is symmetric (6 unknowns).
  const auto gauge = detail::symmetric_gauge_fix(C[0]);
  if (!gauge) return fail(Status::weak_excitation);
  for (auto& c : C) c = c * gauge->Q.transpose();
  for (auto& u : dir) u = (gauge->Q * u).normalized();

  // 4. The joint solve, reweighted by each sensor's estimated noise when asked.
  detail::ArrayProblem<S, N> problem(readings, F, gauge->G, C, b, dir,
                                     detail::initial_weights(options, C.size()));
  st = detail::solve_array(problem, options, res);
  if (st != Status::ok) return fail(st);

  // 5. Output gauge (C̄ symmetric), then the bounds at the estimate.
  st = detail::to_output_gauge(problem, T, F, res);
  if (st != Status::ok) return fail(st);
  if (options.compute_covariance && !detail::array_covariance(options, T, res))
    return fail(Status::weak_excitation);
  res.status = Status::ok;
  return res;
}

}  // namespace magarray
