// Joint maximum-likelihood calibration of a magnetometer array with Ceres (DESIGN.md §4.3).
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
#include <cmath>
#include <cstddef>
#include <memory>
#include <optional>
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
  MLReport report;  ///< of the last Ceres solve
  int solves = 0;   ///< Ceres solves run (1 + reweighting passes)

  bool ok() const { return status == Status::ok; }
};

namespace detail {

/// Residual w (m̃_ik − F (C_i u_k + β_i)) for θ_i = [vec C_i (9, column-major), β_i (3)],
/// with analytic Jacobians: ∂r/∂vec C = −w F (uᵀ ⊗ I₃), ∂r/∂β = −w F I, ∂r/∂u = −w F C_i.
class FullSensorResidual final : public ceres::SizedCostFunction<3, 12, 3> {
 public:
  FullSensorResidual(const Eigen::Vector3d& m, double F, const double* w) : m_(m), F_(F), w_(w) {}
  bool Evaluate(double const* const* p, double* r, double** J) const override {
    const double* t = p[0];
    const double* u = p[1];
    const double wF = *w_ * F_;
    for (int a = 0; a < 3; ++a)
      r[a] = *w_ * m_(a) - wF * (t[a] * u[0] + t[3 + a] * u[1] + t[6 + a] * u[2] + t[9 + a]);
    if (J == nullptr) return true;
    if (J[0] != nullptr) {
      Eigen::Map<Eigen::Matrix<double, 3, 12, Eigen::RowMajor>> Jt(J[0]);
      Jt.setZero();
      for (int a = 0; a < 3; ++a) {
        Jt(a, a) = -wF * u[0];
        Jt(a, 3 + a) = -wF * u[1];
        Jt(a, 6 + a) = -wF * u[2];
        Jt(a, 9 + a) = -wF;
      }
    }
    if (J[1] != nullptr) {
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> Ju(J[1]);
      Ju = -wF * Eigen::Map<const Eigen::Matrix3d>(t);  // column-major vec C
    }
    return true;
  }

 private:
  Eigen::Vector3d m_;
  double F_;
  const double* w_;
};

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
MLArrayResult ml_calibrate_array(const std::vector<Eigen::Matrix<S, 3, N>>& readings,
                                 const MLArrayOptions& options,
                                 const std::optional<Calibration<double>>& unified_start = std::nullopt) {
  MLArrayResult res;
  const auto fail = [&res](Status st) {
    res.status = st;
    return res;
  };
  const double F = options.field_norm;
  if (!(std::isfinite(F) && F > 0.0)) return fail(Status::invalid_field_norm);
  const int M = static_cast<int>(readings.size());
  if (M < 10) return fail(Status::too_few_samples);
  const int n = static_cast<int>(readings[0].cols());
  if (n < 1) return fail(Status::size_mismatch);
  const std::size_t nn = static_cast<std::size_t>(n);
  for (const auto& r : readings) {
    if (r.cols() != n) return fail(Status::size_mismatch);
    if (!detail::all_finite(r)) return fail(Status::non_finite_sample);
  }
  if (!options.nominal_mounting.empty() && options.nominal_mounting.size() != nn)
    return fail(Status::size_mismatch);
  if (!options.noise_std.empty() && options.noise_std.size() != nn) return fail(Status::size_mismatch);
  for (double s : options.noise_std)
    if (!(std::isfinite(s) && s > 0.0)) return fail(Status::invalid_argument);
  if (!detail::valid_solver_options(options.solver) || options.reweight_passes < 0)
    return fail(Status::invalid_argument);
  // Degrees of freedom: 3NM residuals, 2M + 12N − 3 unknowns.
  const double dof = 3.0 * n * M - 2.0 * M - 12.0 * n + 3.0;
  if (!(dof > 0.0)) return fail(Status::too_few_samples);
  std::vector<Eigen::Matrix3d> T(nn, Eigen::Matrix3d::Identity());
  if (!options.nominal_mounting.empty()) T = options.nominal_mounting;
  const auto reading = [&](int k, int i) -> Eigen::Vector3d {
    return readings[static_cast<std::size_t>(k)].col(i).template cast<double>();
  };

  // 1. Unified average and its ML solve: the shared directions.
  std::vector<Eigen::Vector3d> avg(static_cast<std::size_t>(M), Eigen::Vector3d::Zero());
  for (int k = 0; k < M; ++k) {
    for (int i = 0; i < n; ++i) avg[static_cast<std::size_t>(k)] += T[static_cast<std::size_t>(i)].transpose() * reading(k, i);
    avg[static_cast<std::size_t>(k)] /= static_cast<double>(n);
  }
  MLOptions uo;
  uo.field_norm = F;
  uo.start = options.start;
  uo.compute_covariance = false;
  uo.solver = options.solver;
  const MLResult uni = ml_calibrate(avg, uo, unified_start);
  res.report = uni.report;
  if (!uni.ok()) return fail(uni.status);
  std::vector<Eigen::Vector3d> dir = uni.directions;

  // 2. Each sensor by linear least squares given the directions: m̃_ik = [C_i b_i] [F u_k; 1].
  Eigen::Matrix4d A = Eigen::Matrix4d::Zero();
  for (const auto& u : dir) {
    const Eigen::Vector4d x(F * u(0), F * u(1), F * u(2), 1.0);
    A += x * x.transpose();
  }
  const Eigen::LDLT<Eigen::Matrix4d> lA(A);
  if (lA.info() != Eigen::Success || !(lA.vectorD().minCoeff() > 1e-12 * lA.vectorD().maxCoeff()))
    return fail(Status::weak_excitation);
  std::vector<Eigen::Matrix3d> C(nn);
  std::vector<Eigen::Vector3d> b(nn);
  for (int i = 0; i < n; ++i) {
    Eigen::Matrix<double, 3, 4> B = Eigen::Matrix<double, 3, 4>::Zero();
    for (int k = 0; k < M; ++k) {
      const Eigen::Vector3d& u = dir[static_cast<std::size_t>(k)];
      B += reading(k, i) * Eigen::Vector4d(F * u(0), F * u(1), F * u(2), 1.0).transpose();
    }
    const Eigen::Matrix<double, 3, 4> Cb = lA.solve(B.transpose()).transpose();
    C[static_cast<std::size_t>(i)] = Cb.leftCols<3>();
    b[static_cast<std::size_t>(i)] = Cb.col(3);
  }

  // 3. Gauge of the solve: C₀ = G₀ Q₀ → C_i Q₀ᵀ, Q₀ u, so C₀ is symmetric (6 unknowns).
  const auto G0 = detail::symmetric_gauge(C[0]);
  if (!G0) return fail(Status::weak_excitation);
  const Eigen::Matrix3d Q0 = G0->inverse() * C[0];
  for (auto& c : C) c = c * Q0.transpose();
  for (auto& u : dir) u = (Q0 * u).normalized();

  std::vector<std::vector<double>> theta(nn);
  theta[0].resize(9);
  detail::theta_from_symmetric(*G0, theta[0].data());
  for (int a = 0; a < 3; ++a) theta[0][6 + static_cast<std::size_t>(a)] = b[0](a) / F;
  for (std::size_t i = 1; i < nn; ++i) {
    theta[i].resize(12);
    Eigen::Map<Eigen::Matrix3d>(theta[i].data()) = C[i];
    for (int a = 0; a < 3; ++a) theta[i][9 + static_cast<std::size_t>(a)] = b[i](a) / F;
  }
  std::vector<double> u(3 * static_cast<std::size_t>(M));
  for (std::size_t k = 0; k < dir.size(); ++k) {
    Eigen::Map<Eigen::Vector3d> uk(&u[3 * k]);
    uk = dir[k];
  }
  std::vector<double> w(nn, 1.0);  // residual weights 1/σ_i
  if (!options.noise_std.empty())
    for (std::size_t i = 0; i < nn; ++i) w[i] = 1.0 / options.noise_std[i];

  ceres::SphereManifold<3> sphere;  // outlives the problem, which does not own it
  ceres::Problem::Options po;
  po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(po);
  auto ordering = std::make_shared<ceres::ParameterBlockOrdering>();
  for (int k = 0; k < M; ++k) {
    double* uk = &u[3 * static_cast<std::size_t>(k)];
    for (int i = 0; i < n; ++i) {
      const std::size_t si = static_cast<std::size_t>(i);
      if (i == 0)
        problem.AddResidualBlock(new detail::SymmetricSensorResidual(reading(k, i), F, &w[si]),
                                 nullptr, theta[si].data(), uk);
      else
        problem.AddResidualBlock(new detail::FullSensorResidual(reading(k, i), F, &w[si]),
                                 nullptr, theta[si].data(), uk);
    }
    problem.SetManifold(uk, &sphere);
    ordering->AddElementToGroup(uk, 0);  // eliminated first (Schur)
  }
  for (auto& t : theta) ordering->AddElementToGroup(t.data(), 1);
  ceres::Solver::Options so = detail::ceres_options(options.solver);
  so.linear_solver_ordering = ordering;

  const auto current_C = [&](std::size_t i) -> Eigen::Matrix3d {
    return i == 0 ? detail::symmetric_from_theta(theta[0].data())
                  : Eigen::Matrix3d(Eigen::Map<const Eigen::Matrix3d>(theta[i].data()));
  };
  const auto current_b = [&](std::size_t i) -> Eigen::Vector3d {
    const std::size_t o = i == 0 ? 6 : 9;
    return F * Eigen::Vector3d(theta[i][o], theta[i][o + 1], theta[i][o + 2]);
  };
  const auto current_u = [&](int k) -> Eigen::Vector3d {
    return Eigen::Map<const Eigen::Vector3d>(&u[3 * static_cast<std::size_t>(k)]);
  };
  // Per-sensor noise from the residuals, each with its own degrees of freedom
  // 3M − (12 − 3/N) − Σ_k h_ik, where h_ik (Σ_i h_ik = 2) is sensor i's share of
  // direction u_k: its leverage w_i² tr(K_i W_k⁻¹ K_iᵀ), K_i = F C_i P_k.
  const auto sensor_noise = [&]() {
    std::vector<double> ss(nn, 0.0), lev(nn, 0.0);
    std::vector<Eigen::Matrix3d> Cc(nn);
    std::vector<Eigen::Vector3d> bc(nn);
    for (std::size_t i = 0; i < nn; ++i) {
      Cc[i] = current_C(i);
      bc[i] = current_b(i);
    }
    std::vector<Eigen::Matrix<double, 3, 2>> K(nn);
    for (int k = 0; k < M; ++k) {
      const Eigen::Vector3d uk = current_u(k);
      const Eigen::Matrix<double, 3, 2> P = detail::tangent_basis<double>(uk);
      Eigen::Matrix2d W = Eigen::Matrix2d::Zero();
      for (std::size_t i = 0; i < nn; ++i) {
        ss[i] += (reading(k, static_cast<int>(i)) - F * Cc[i] * uk - bc[i]).squaredNorm();
        K[i] = (w[i] * F) * Cc[i] * P;
        W += K[i].transpose() * K[i];
      }
      const Eigen::Matrix2d Wi = W.inverse();
      for (std::size_t i = 0; i < nn; ++i) lev[i] += (K[i] * Wi * K[i].transpose()).trace();
    }
    for (std::size_t i = 0; i < nn; ++i) {
      const double d = 3.0 * M - (12.0 - 3.0 / n) - lev[i];
      ss[i] = d > 0.0 ? std::sqrt(ss[i] / d) : 0.0;
    }
    return ss;
  };

  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  res.solves = 1;
  res.report = detail::report_from(summary);
  if (summary.termination_type != ceres::CONVERGENCE) return fail(Status::not_converged);
  if (options.estimate_sensor_noise) {
    std::vector<double> sig = sensor_noise();
    for (int pass = 0; pass < options.reweight_passes; ++pass) {
      double change = 0.0;
      for (std::size_t i = 0; i < nn; ++i) {
        if (!(sig[i] > 0.0)) return fail(Status::weak_excitation);
        change = std::max(change, std::abs(sig[i] * w[i] - 1.0));  // w = 1/σ of the last solve
        w[i] = 1.0 / sig[i];
      }
      if (pass > 0 && change < 1e-3) break;
      ceres::Solve(so, &problem, &summary);
      ++res.solves;
      res.report = detail::report_from(summary);
      if (summary.termination_type != ceres::CONVERGENCE) return fail(Status::not_converged);
      sig = sensor_noise();
    }
    res.noise_std = sig;
  } else if (!options.noise_std.empty()) {
    res.noise_std = options.noise_std;
  } else {
    res.noise_std.assign(nn, std::sqrt(2.0 * summary.final_cost / dof));
  }

  // 4. Output gauge: C̄ = (1/N) Σ T_iᵀ C_i = G Q → C_i Qᵀ, Q u, so that C̄ is symmetric.
  for (std::size_t i = 0; i < nn; ++i) {
    C[i] = current_C(i);
    b[i] = current_b(i);
    if (!detail::all_finite(C[i]) || !detail::all_finite(b[i])) return fail(Status::not_converged);
  }
  Eigen::Matrix3d C_bar = Eigen::Matrix3d::Zero();
  Eigen::Vector3d b_bar = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < nn; ++i) {
    C_bar += T[i].transpose() * C[i];
    b_bar += T[i].transpose() * b[i];
  }
  C_bar /= static_cast<double>(n);
  b_bar /= static_cast<double>(n);
  const Eigen::Matrix3d Q = polar_rotation(C_bar);
  for (auto& c : C) c = c * Q.transpose();
  C_bar = C_bar * Q.transpose();
  res.directions.resize(static_cast<std::size_t>(M));
  for (int k = 0; k < M; ++k) res.directions[static_cast<std::size_t>(k)] = (Q * current_u(k)).normalized();

  const Eigen::Matrix3d R_bar = (C_bar * C_bar.transpose()).llt().solve(Eigen::Matrix3d::Identity());
  res.unified = Calibration<double>::from_ellipsoid(R_bar, b_bar, F);
  if (!res.unified) return fail(Status::not_positive_definite);
  const Eigen::Matrix3d C0_inv = C[0].inverse();
  for (std::size_t i = 0; i < nn; ++i) {
    const Eigen::Matrix3d Ri = (C[i] * C[i].transpose()).llt().solve(Eigen::Matrix3d::Identity());
    if (!spd_eigen(Eigen::Matrix3d(0.5 * (Ri + Ri.transpose())))) return fail(Status::not_positive_definite);
    res.sensors.push_back(Calibration<double>{0.5 * (Ri + Ri.transpose()), b[i], C[i].inverse(), F});
    res.relative_rotation.push_back(i == 0 ? Eigen::Matrix3d::Identity() : polar_rotation(Eigen::Matrix3d(C0_inv * C[i])));
  }
  res.C = C;
  if (options.compute_covariance) {
    const bool common = !options.estimate_sensor_noise && options.noise_std.empty();
    if (common) {
      // One σ for all: compute for σ = 1 and scale (zero for noise-free data).
      res.covariance = joint_crlb(C, std::vector<double>(nn, 1.0), F, res.directions, T);
      if (res.covariance) {
        const double s2 = res.noise_std[0] * res.noise_std[0];
        for (auto& c : res.covariance->sensors) c.covariance *= s2;
        for (auto& c : res.covariance->relative_rotation) c *= s2;
        res.covariance->unified.covariance *= s2;
      }
    } else {
      res.covariance = joint_crlb(C, res.noise_std, F, res.directions, T);
    }
    if (!res.covariance) return fail(Status::weak_excitation);
  }
  res.status = Status::ok;
  return res;
}

}  // namespace magarray
