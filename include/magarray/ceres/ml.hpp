// Maximum-likelihood calibration of one magnetometer with Ceres (Wu & Shi 2015; docs/design.md
// §4.3).
#pragma once

#include <magarray/consistent.hpp>
#include <magarray/crlb.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/factorization.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <ceres/manifold.h>
#include <ceres/ordered_groups.h>
#include <ceres/problem.h>
#include <ceres/sized_cost_function.h>
#include <ceres/solver.h>
#include <ceres/sphere_manifold.h>
#include <ceres/types.h>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace magarray {

/// How the ML solve starts when no starting Calibration is given.
enum class MLStart : std::uint8_t {
  /// Plain least-squares fit of the linear ellipsoid model y = h x (eq. 16) on centred,
  /// scaled data (ConsistentEstimator with σ² = 0); falls back to sphere_fit when the fit
  /// is no ellipsoid. The default.
  ellipsoid_fit,
  /// Least-squares sphere |m̃ − b|² = r²: b its centre, C = (r/F) I.
  sphere_fit,
  /// b at the mean of the data, C = (ρ/F) I with ρ the RMS distance to the mean
  /// (the identity start, scaled to the data). Only sensible for data all around the sphere.
  data_mean,
};

/// Ceres settings shared by the single-sensor and the joint array solvers. The
/// tolerances are tighter than Ceres' defaults: this is the reference estimator.
struct MLSolverOptions {
  int max_iterations = 200;
  double function_tolerance = 1e-12;   ///< relative cost decrease to stop
  double parameter_tolerance = 1e-12;  ///< relative step size to stop
  double gradient_tolerance = 1e-16;   ///< projected gradient max-norm to stop
  /// A Schur-type solver (DENSE_SCHUR, SPARSE_SCHUR, ITERATIVE_SCHUR) eliminates the
  /// directions, so one iteration costs O(M); any other type is refused.
  ceres::LinearSolverType linear_solver = ceres::DENSE_SCHUR;
  int num_threads = 1;
};

/// What the solver did, filled whether or not it converged.
struct MLReport {
  double initial_cost = 0.0;  ///< ½ Σ ‖r_k‖² at the start (weighted residuals for arrays)
  double final_cost = 0.0;    ///< ½ Σ ‖r_k‖² at the end
  int iterations = 0;         ///< Levenberg-Marquardt iterations (steps tried, accepted or not)
  int successful_steps = 0;  ///< iterations whose step was accepted (Ceres counts the start as one)
  ceres::TerminationType termination = ceres::FAILURE;
  std::string message;  ///< Ceres' explanation of the termination
};

/// Options of the single-sensor ML solve.
struct MLOptions {
  double field_norm = 0.0;          ///< F, in the raw units; required
  std::optional<double> noise_std;  ///< isotropic: σ per axis if known; otherwise estimated
  NoiseModel noise_model = NoiseModel::isotropic;
  /// per_axis: (σx, σy, σz), raw units, if known; otherwise estimated (see MLResult).
  std::optional<Eigen::Vector3d> noise_std_axes;
  /// per_axis with σ estimated: at most this many weighted solves after the isotropic one
  /// (≥ 1); they stop when no σ² changes by more than 1e-4 relative. Default 8.
  int max_noise_iterations = 8;
  MLStart start = MLStart::ellipsoid_fit;
  bool compute_covariance = true;
  MLSolverOptions solver;
};

/// Result of a single-sensor ML solve. `calibration` (and `covariance`) are present only
/// when `status == Status::ok`; a solve that did not converge is reported as
/// Status::not_converged with `report` filled and no calibration.
struct MLResult {
  Status status = Status::not_converged;
  std::optional<Calibration<double>> calibration;  ///< symmetric gauge: Cinv = symmetric root of R
  /// Cov of [vec R; b] at the solution: the Schur-complement information of the model
  /// at the estimate, with noise_std (the same formula as crlb()).
  std::optional<CalibrationCovariance<double>> covariance;
  double noise_std = 0.0;  ///< σ given, or estimated √(Σ‖r_k‖² / (M − 9)) (3M residuals, 2M + 9
                           ///< unknowns); per_axis: the RMS of noise_std_axes
  /// (σx, σy, σz) given or estimated (per_axis); isotropic: σ on each axis.
  Eigen::Vector3d noise_std_axes = Eigen::Vector3d::Zero();
  int noise_iterations = 0;  ///< per_axis with σ estimated: the weighted solves made
  Eigen::Matrix3d C = Eigen::Matrix3d::Zero();  ///< Ĉ = Cinv⁻¹ (symmetric)
  std::vector<Eigen::Vector3d> directions;      ///< û_k, in the frame of the calibrated output
  MLReport report;

  bool ok() const { return status == Status::ok; }
};

namespace detail {

/// Residual W (m̃_k − F (G u_k + β)) for θ = [g (6, symmetric G as in symmetric_basis),
/// β (3)], β = b/F, W = diag(w) the per-axis weights, with analytic Jacobians (row-major,
/// as Ceres wants):
///   ∂r/∂g_j = −W F E_j u,  ∂r/∂β = −W F I,  ∂r/∂u = −W F G.
/// The model is bilinear, so these are exact (tests compare them with finite differences).
/// Ceres applies the sphere's tangent map to ∂r/∂u itself.
class SymmetricSensorResidual final : public ceres::SizedCostFunction<3, 9, 3> {
 public:
  /// `w`: three weights, x, y, z (owned by the caller, may change between solves).
  SymmetricSensorResidual(const Eigen::Vector3d& m, double F, const double* w)
      : m_(m), F_(F), w_(w) {}
  bool Evaluate(double const* const* p, double* r, double** J) const override {
    const double* t = p[0];
    const double* u = p[1];
    const double wF[3] = {w_[0] * F_, w_[1] * F_, w_[2] * F_};
    const double Gu[3] = {t[0] * u[0] + t[3] * u[1] + t[4] * u[2],
                          t[3] * u[0] + t[1] * u[1] + t[5] * u[2],
                          t[4] * u[0] + t[5] * u[1] + t[2] * u[2]};
    for (int a = 0; a < 3; ++a) r[a] = w_[a] * m_(a) - wF[a] * (Gu[a] + t[6 + a]);
    if (J == nullptr) return true;
    if (J[0] != nullptr) {
      Eigen::Map<Eigen::Matrix<double, 3, 9, Eigen::RowMajor>> Jt(J[0]);
      Jt.setZero();
      // g = [G00, G11, G22, G01, G02, G12]: (E_j u) for each parameter.
      Jt(0, 0) = -wF[0] * u[0];
      Jt(1, 1) = -wF[1] * u[1];
      Jt(2, 2) = -wF[2] * u[2];
      Jt(0, 3) = -wF[0] * u[1];
      Jt(1, 3) = -wF[1] * u[0];
      Jt(0, 4) = -wF[0] * u[2];
      Jt(2, 4) = -wF[2] * u[0];
      Jt(1, 5) = -wF[1] * u[2];
      Jt(2, 5) = -wF[2] * u[1];
      Jt(0, 6) = -wF[0];
      Jt(1, 7) = -wF[1];
      Jt(2, 8) = -wF[2];
    }
    if (J[1] != nullptr) {
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> Ju(J[1]);
      Ju << t[0], t[3], t[4], t[3], t[1], t[5], t[4], t[5], t[2];
      for (int a = 0; a < 3; ++a) Ju.row(a) *= -wF[a];
    }
    return true;
  }

 private:
  Eigen::Vector3d m_;
  double F_;
  const double* w_;  ///< residual weights per axis (1/σ, up to a common factor)
};

inline Eigen::Matrix3d symmetric_from_theta(const double* t) {
  Eigen::Matrix3d G;
  G << t[0], t[3], t[4], t[3], t[1], t[5], t[4], t[5], t[2];
  return G;
}

inline void theta_from_symmetric(const Eigen::Matrix3d& G, double* t) {
  t[0] = G(0, 0);
  t[1] = G(1, 1);
  t[2] = G(2, 2);
  t[3] = 0.5 * (G(0, 1) + G(1, 0));
  t[4] = 0.5 * (G(0, 2) + G(2, 0));
  t[5] = 0.5 * (G(1, 2) + G(2, 1));
}

inline bool is_schur_solver(ceres::LinearSolverType t) {
  return t == ceres::DENSE_SCHUR || t == ceres::SPARSE_SCHUR || t == ceres::ITERATIVE_SCHUR;
}

inline ceres::Solver::Options ceres_options(const MLSolverOptions& o) {
  ceres::Solver::Options s;
  s.linear_solver_type = o.linear_solver;
  if (o.linear_solver == ceres::ITERATIVE_SCHUR) s.preconditioner_type = ceres::SCHUR_JACOBI;
  s.max_num_iterations = o.max_iterations;
  s.function_tolerance = o.function_tolerance;
  s.parameter_tolerance = o.parameter_tolerance;
  s.gradient_tolerance = o.gradient_tolerance;
  s.num_threads = o.num_threads;
  s.logging_type = ceres::SILENT;
  s.minimizer_progress_to_stdout = false;
  return s;
}

inline bool valid_solver_options(const MLSolverOptions& o) {
  return is_schur_solver(o.linear_solver) && o.max_iterations >= 1 && o.num_threads >= 1 &&
         o.function_tolerance >= 0.0 && o.parameter_tolerance >= 0.0 && o.gradient_tolerance >= 0.0;
}

inline MLReport report_from(const ceres::Solver::Summary& s) {
  MLReport r;
  r.initial_cost = s.initial_cost;
  r.final_cost = s.final_cost;
  r.iterations = static_cast<int>(s.iterations.size()) - 1;  // entry 0 is the start
  r.successful_steps = s.num_successful_steps;
  r.termination = s.termination_type;
  r.message = s.message;
  return r;
}

/// Unit direction of the calibrated sample Cinv (m̃ − b); a sample at the centre gets x̂.
inline Eigen::Vector3d start_direction(const Eigen::Matrix3d& Cinv, const Eigen::Vector3d& b,
                                       const Eigen::Vector3d& m) {
  const Eigen::Vector3d v = Cinv * (m - b);
  const double n = v.norm();
  return n > 0.0 && std::isfinite(n) ? Eigen::Vector3d(v / n) : Eigen::Vector3d::UnitX();
}

/// A Ceres problem over parameter blocks θ and one unit direction per sample, kept on the
/// sphere by ceres::SphereManifold<3> and eliminated first by the Schur solver, like the
/// points of bundle adjustment. Shared by the single-sensor and the joint array solvers.
/// Not copyable: Ceres keeps pointers to the blocks, which the caller owns.
class DirectionProblem {
 public:
  DirectionProblem()
      : problem_(problem_options()), ordering_(std::make_shared<ceres::ParameterBlockOrdering>()) {}
  DirectionProblem(const DirectionProblem&) = delete;
  DirectionProblem& operator=(const DirectionProblem&) = delete;

  /// One sample's residual `cost` (the problem takes ownership) over θ and direction u.
  void add_residual(ceres::CostFunction* cost, double* theta, double* u) {
    problem_.AddResidualBlock(cost, nullptr, theta, u);
  }
  /// Puts direction u (3 doubles, already in a residual) on the sphere.
  void add_direction(double* u) {
    problem_.SetManifold(u, &sphere_);
    ordering_->AddElementToGroup(u, 0);  // eliminated first (Schur)
  }
  /// Keeps θ (already in a residual) in the reduced system.
  void add_parameters(double* theta) { ordering_->AddElementToGroup(theta, 1); }
  /// Levenberg-Marquardt from the current values of the blocks, which it overwrites.
  ceres::Solver::Summary solve(const MLSolverOptions& o) {
    ceres::Solver::Options so = ceres_options(o);
    so.linear_solver_ordering = ordering_;
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem_, &summary);
    return summary;
  }

 private:
  static ceres::Problem::Options problem_options() {
    ceres::Problem::Options po;
    po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    return po;
  }

  ceres::SphereManifold<3> sphere_;  // declared first: outlives problem_, which does not own it
  ceres::Problem problem_;
  std::shared_ptr<ceres::ParameterBlockOrdering> ordering_;
};

/// The ellipsoid_fit start: plain least squares of eq. (16), i.e. the ConsistentEstimator
/// with σ² = 0, which fits in its own centred, scaled frame. No excitation threshold: the
/// start is tried on any data (the caller falls back to the sphere fit).
inline std::optional<Calibration<double>> least_squares_start(
    const std::vector<Eigen::Vector3d>& samples, double field_norm) {
  auto options = ConsistentEstimator<double>::Options::least_squares(field_norm);
  options.excitation.min_least_spread = 0.0;
  ConsistentEstimator<double> fit(options);
  for (const auto& m : samples)
    if (fit.add(m) != Status::ok) return std::nullopt;
  return fit.calibration();
}

/// Per-axis residual weights for noise variances v (> 0 on some axis): √(v̄/v_a), v̄ the
/// mean, so that they are O(1); an axis estimated at zero is weighed as 10⁶ v̄'s σ⁻¹ at most.
inline Eigen::Vector3d axis_weights(const Eigen::Vector3d& v) {
  const double mean = v.sum() / 3.0;
  const Eigen::Vector3d floored = v.cwiseMax(1e-12 * mean);
  return (mean * floored.cwiseInverse()).cwiseSqrt();
}

/// The per-axis noise variances v = (σx², σy², σz²) from the residuals of a solve at θ and
/// the directions u (docs/design.md §4.3). Whatever the weights, the fitted point moves
/// only along the ellipsoid, so the residual's component along the unit normal n_k is
/// the noise's there, s_k = n_kᵀ r_k = n_kᵀ η_k to first order, with E s_k² = Σ_a n_ka² v_a:
/// v is the maximum-likelihood fit of that linear model to the s_k² (Gaussian s_k,
/// iteratively reweighted least squares), times M/(M − 9) for the 9 fitted parameters.
/// Empty when the normals do not determine three variances (they stay near a plane or a
/// cone: the smallest eigenvalue of Σ q qᵀ, q = (n_x², n_y², n_z²), below 10⁻³ of the largest)
/// or G is singular.
inline std::optional<Eigen::Vector3d> normal_noise_variances(const std::vector<Eigen::Vector3d>& m,
                                                             double F, const double* theta,
                                                             const std::vector<double>& u) {
  const Eigen::Matrix3d G = symmetric_from_theta(theta);
  const Eigen::Vector3d beta(theta[6], theta[7], theta[8]);
  const Eigen::FullPivLU<Eigen::Matrix3d> lu(G);
  if (!lu.isInvertible()) return std::nullopt;
  const Eigen::Matrix3d G_inv = lu.inverse();
  const std::size_t M = m.size();
  std::vector<Eigen::Vector3d> q(M);
  std::vector<double> s2(M);
  Eigen::Matrix3d QtQ = Eigen::Matrix3d::Zero();
  double mean_s2 = 0.0;
  for (std::size_t k = 0; k < M; ++k) {
    const Eigen::Vector3d uk = Eigen::Map<const Eigen::Vector3d>(&u[3 * k]);
    const Eigen::Vector3d n = (G_inv * uk).normalized();
    const double sk = n.dot(m[k] - F * (G * uk + beta));
    q[k] = n.cwiseAbs2();
    s2[k] = sk * sk;
    QtQ += q[k] * q[k].transpose();
    mean_s2 += s2[k];
  }
  mean_s2 /= static_cast<double>(M);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(QtQ, Eigen::EigenvaluesOnly);
  if (!(eig.eigenvalues()(0) >= 1e-3 * eig.eigenvalues()(2))) return std::nullopt;
  Eigen::Vector3d v = Eigen::Vector3d::Constant(mean_s2);
  if (!(mean_s2 > 0.0)) return v;    // noise-free: nothing to fit
  for (int it = 0; it < 10; ++it) {  // Var s_k² = 2 (qᵀv)²: weights 1/(qᵀv)²
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
    Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
    for (std::size_t k = 0; k < M; ++k) {
      const double e = q[k].dot(v);
      const double w = 1.0 / (e * e);
      A += w * q[k] * q[k].transpose();
      rhs += (w * s2[k]) * q[k];
    }
    const Eigen::Vector3d next = A.ldlt().solve(rhs).cwiseMax(1e-12 * mean_s2);
    if (!all_finite(next)) return std::nullopt;
    const double change = ((next - v).cwiseAbs().cwiseQuotient(v)).maxCoeff();
    v = next;
    if (change < 1e-10) break;
  }
  return v * (static_cast<double>(M) / static_cast<double>(M - 9));
}

}  // namespace detail

/// A built-in starting calibration for field norm F (see MLStart). Empty when the data
/// do not define one (fewer than 10 samples, non-finite samples, or all at one point).
inline std::optional<Calibration<double>> ml_start(const std::vector<Eigen::Vector3d>& samples,
                                                   double field_norm, MLStart how) {
  const Eigen::Index M = static_cast<Eigen::Index>(samples.size());
  if (M < 10 || !(std::isfinite(field_norm) && field_norm > 0.0)) return std::nullopt;
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const auto& m : samples) {
    if (!detail::all_finite(m)) return std::nullopt;
    c += m;
  }
  c /= static_cast<double>(M);
  double rho2 = 0.0;
  for (const auto& m : samples) rho2 += (m - c).squaredNorm();
  const double rho = std::sqrt(rho2 / static_cast<double>(M));
  if (!(rho > 0.0)) return std::nullopt;
  if (how == MLStart::ellipsoid_fit) {
    if (auto cal = detail::least_squares_start(samples, field_norm)) return cal;
    how = MLStart::sphere_fit;
  }
  // Centred, scaled data z = (m̃ − c)/ρ keep the fit well conditioned (ellipsoid.hpp).
  const auto z = [&](Eigen::Index k) -> Eigen::Vector3d {
    return (samples[static_cast<std::size_t>(k)] - c) / rho;
  };
  if (how == MLStart::sphere_fit) {
    // |z|² = 2 zᵀ c_z + d, r_z² = d + |c_z|².
    Eigen::Matrix4d AtA = Eigen::Matrix4d::Zero();
    Eigen::Vector4d Aty = Eigen::Vector4d::Zero();
    for (Eigen::Index k = 0; k < M; ++k) {
      const Eigen::Vector3d zk = z(k);
      const Eigen::Vector4d a(2.0 * zk(0), 2.0 * zk(1), 2.0 * zk(2), 1.0);
      AtA += a * a.transpose();
      Aty += zk.squaredNorm() * a;
    }
    const Eigen::Vector4d s = AtA.ldlt().solve(Aty);
    const double r2 = s(3) + s.head<3>().squaredNorm();
    if (std::isfinite(r2) && r2 > 0.0) {
      const double r = rho * std::sqrt(r2);
      const Eigen::Matrix3d R = (field_norm * field_norm / (r * r)) * Eigen::Matrix3d::Identity();
      return Calibration<double>::from_ellipsoid(R, c + rho * s.head<3>(), field_norm);
    }
  }
  const Eigen::Matrix3d R = (field_norm * field_norm / (rho * rho)) * Eigen::Matrix3d::Identity();
  return Calibration<double>::from_ellipsoid(R, c, field_norm);
}

/// Maximum-likelihood calibration of one sensor (Wu & Shi 2015; docs/design.md §4.3):
///   m̃_k = C F u_k + b + η_k,   |u_k| = 1,   η_k ~ N(0, σ² I)   (eq. 3, m^b = F u),
/// minimizing Σ_k ‖m̃_k − (C F u_k + b)‖² over C, b and one direction u_k per sample,
/// kept on the sphere by ceres::SphereManifold<3>. The gauge (C → C Qᵀ, u → Q u) is fixed
/// by C symmetric (6 unknowns), so Ĉ⁻¹ is the symmetric root of R̂ = (Ĉ Ĉᵀ)⁻¹ — the
/// library's default gauge (eq. 29). The directions are eliminated by a Schur solver
/// like the points of bundle adjustment. Starts from `start` when given (any gauge and
/// field norm: it is rescaled to options.field_norm), else from options.start.
/// NoiseModel::per_axis: η_k ~ N(0, diag(σx², σy², σz²)), and the residuals are weighed
/// per axis by 1/σ_a: given, or estimated from the noise along the normals and the solve
/// weighed again until σ̂ settles (docs/design.md §4.3).
/// Refusals (nothing solved): non_finite_sample, invalid_field_norm, too_few_samples
/// (M < 10), invalid_argument (bad start, σ or solver options, the σ of the other noise
/// model), weak_excitation (no built-in start, the information at the solution is
/// singular, or per-axis σ to estimate from normals that cannot tell the axes apart).
/// After a solve: not_converged (Ceres stopped without convergence), not_positive_definite
/// (R̂ not SPD).
template <class Range>
MLResult ml_calibrate(const Range& samples, const MLOptions& options,
                      const std::optional<Calibration<double>>& start = std::nullopt) {
  MLResult res;
  const auto fail = [&res](Status st) {
    res.status = st;
    return res;
  };
  const double F = options.field_norm;
  if (!(std::isfinite(F) && F > 0.0)) return fail(Status::invalid_field_norm);
  std::vector<Eigen::Vector3d> m;
  for (const auto& s : samples) {
    const Eigen::Vector3d v = s.template cast<double>();
    if (!detail::all_finite(v)) return fail(Status::non_finite_sample);
    m.push_back(v);
  }
  const int M = static_cast<int>(m.size());
  if (M < 10) return fail(Status::too_few_samples);
  if (options.noise_std && !(std::isfinite(*options.noise_std) && *options.noise_std > 0.0))
    return fail(Status::invalid_argument);
  const bool per_axis = options.noise_model == NoiseModel::per_axis;
  if (!per_axis && options.noise_model != NoiseModel::isotropic)
    return fail(Status::invalid_argument);
  // Each noise model reads its own σ: the other's is a mistake, not a hint.
  if ((per_axis && options.noise_std) || (!per_axis && options.noise_std_axes))
    return fail(Status::invalid_argument);
  if (options.noise_std_axes &&
      !(detail::all_finite(*options.noise_std_axes) && options.noise_std_axes->minCoeff() > 0.0))
    return fail(Status::invalid_argument);
  if (per_axis && !options.noise_std_axes && options.max_noise_iterations < 1)
    return fail(Status::invalid_argument);
  if (!detail::valid_solver_options(options.solver)) return fail(Status::invalid_argument);

  std::optional<Calibration<double>> init;
  if (start) {
    if (!(std::isfinite(start->field_norm) && start->field_norm > 0.0))
      return fail(Status::invalid_argument);
    init = Calibration<double>::from_ellipsoid(start->R, start->b, start->field_norm);
    if (!init) return fail(Status::invalid_argument);
    init = init->with_field_norm(F);
    if (!init) return fail(Status::invalid_argument);
  } else {
    init = ml_start(m, F, options.start);
    if (!init) return fail(Status::weak_excitation);
  }

  // Unknowns: θ = [g, β] and the directions, all O(1) (β = b/F) so that Ceres'
  // relative tolerances mean the same thing for every block.
  double theta[9];
  const auto G0 = symmetric_root_inverse(init->R);  // C of the start in the symmetric gauge
  if (!G0) return fail(Status::invalid_argument);
  detail::theta_from_symmetric(*G0, theta);
  for (int a = 0; a < 3; ++a) theta[6 + a] = init->b(a) / F;
  std::vector<double> u(3 * static_cast<std::size_t>(M));
  for (int k = 0; k < M; ++k) {
    Eigen::Map<Eigen::Vector3d> uk(&u[3 * static_cast<std::size_t>(k)]);
    uk = detail::start_direction(init->Cinv, init->b, m[static_cast<std::size_t>(k)]);
  }

  // Per-axis weights 1/σ_a up to a common factor (1 for isotropic noise).
  Eigen::Vector3d weight = Eigen::Vector3d::Ones();
  if (options.noise_std_axes) weight = detail::axis_weights(options.noise_std_axes->cwiseAbs2());
  detail::DirectionProblem problem;
  for (int k = 0; k < M; ++k) {
    double* uk = &u[3 * static_cast<std::size_t>(k)];
    problem.add_residual(
        new detail::SymmetricSensorResidual(m[static_cast<std::size_t>(k)], F, weight.data()),
        theta, uk);
    problem.add_direction(uk);
  }
  problem.add_parameters(theta);
  ceres::Solver::Summary summary = problem.solve(options.solver);
  res.report = detail::report_from(summary);
  if (summary.termination_type != ceres::CONVERGENCE) return fail(Status::not_converged);

  // Per-axis σ estimated: from the noise along the normals, then the solve weighted by it,
  // until σ̂ settles (docs/design.md §4.3).
  std::optional<Eigen::Vector3d> var;
  if (per_axis && !options.noise_std_axes) {
    var = detail::normal_noise_variances(m, F, theta, u);
    for (int it = 0; it < options.max_noise_iterations; ++it) {
      if (!var) return fail(Status::weak_excitation);
      if (!(var->maxCoeff() > 0.0)) break;  // noise-free data: nothing to weigh
      weight = detail::axis_weights(*var);
      summary = problem.solve(options.solver);
      res.report = detail::report_from(summary);
      ++res.noise_iterations;
      if (summary.termination_type != ceres::CONVERGENCE) return fail(Status::not_converged);
      const auto next = detail::normal_noise_variances(m, F, theta, u);
      if (!next) return fail(Status::weak_excitation);
      const double change = ((*next - *var).cwiseAbs().cwiseQuotient(*var)).maxCoeff();
      var = next;
      if (change < 1e-4) break;
    }
  }

  const Eigen::Matrix3d G = detail::symmetric_from_theta(theta);
  const Eigen::Vector3d b = F * Eigen::Vector3d(theta[6], theta[7], theta[8]);
  if (!detail::all_finite(G) || !detail::all_finite(b)) return fail(Status::not_converged);
  // G = G₊ Q with G₊ = (G Gᵀ)^½: G₊ equals G unless G is indefinite.
  const auto gauge = detail::symmetric_gauge_fix(G);
  if (!gauge) return fail(Status::not_positive_definite);
  const Eigen::Matrix3d R = (G * G.transpose()).llt().solve(Eigen::Matrix3d::Identity());
  auto cal = Calibration<double>::from_ellipsoid(R, b, F);
  if (!cal) return fail(Status::not_positive_definite);
  // Directions in the frame of the calibrated output: Cinv (C u) = (G₊⁻¹ G) u = Q u.
  const Eigen::Matrix3d& to_output = gauge->Q;
  res.directions.resize(static_cast<std::size_t>(M));
  for (int k = 0; k < M; ++k)
    res.directions[static_cast<std::size_t>(k)] =
        (to_output * Eigen::Map<const Eigen::Vector3d>(&u[3 * static_cast<std::size_t>(k)]))
            .normalized();
  if (per_axis) {
    res.noise_std_axes = options.noise_std_axes ? *options.noise_std_axes : var->cwiseSqrt();
    res.noise_std = std::sqrt(res.noise_std_axes.squaredNorm() / 3.0);
  } else {
    // 3M residuals, 2M + 9 unknowns: M − 9 degrees of freedom.
    res.noise_std = options.noise_std
                        ? *options.noise_std
                        : std::sqrt(2.0 * summary.final_cost / static_cast<double>(M - 9));
    res.noise_std_axes.setConstant(res.noise_std);
  }
  if (options.compute_covariance) {
    std::optional<CalibrationCovariance<double>> cov;
    if (per_axis && res.noise_std_axes.minCoeff() > 0.0) {
      cov = crlb_per_axis(gauge->G, F, res.noise_std_axes, res.directions);
    } else {
      // crlb() needs σ > 0: compute for σ = 1, scale by σ² (zero for noise-free data).
      cov = crlb(gauge->G, F, 1.0, res.directions);
      if (cov) cov->covariance *= res.noise_std * res.noise_std;
    }
    if (!cov) return fail(Status::weak_excitation);
    res.covariance = cov;
  }
  res.C = gauge->G;
  res.calibration = cal;
  res.status = Status::ok;
  return res;
}

}  // namespace magarray
