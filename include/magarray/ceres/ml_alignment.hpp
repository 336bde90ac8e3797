// Maximum-likelihood alignment and dip, jointly with both ellipsoids, by Ceres (docs/design.md
// §4.9).
#pragma once

#include <magarray/alignment.hpp>
#include <magarray/alignment_crlb.hpp>
#include <magarray/ceres/ml.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/factorization.hpp>
#include <magarray/status.hpp>

#include <ceres/autodiff_cost_function.h>
#include <ceres/manifold.h>
#include <ceres/ordered_groups.h>
#include <ceres/problem.h>
#include <ceres/solver.h>
#include <ceres/sphere_manifold.h>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <cmath>
#include <cstddef>
#include <memory>
#include <optional>
#include <vector>

namespace magarray {

/// Options of ml_calibrate_alignment().
struct AlignmentMLOptions {
  double field_norm = 0.0;       ///< F of the magnetometer, raw units; required
  double mag_noise_std = 0.0;    ///< σ per axis of the raw magnetometer, raw units; required
  double accel_noise_std = 0.0;  ///< σ per axis of the raw accelerometer, g; required
  /// At least this many samples at rest (pairs); five unknowns of the alignment and dip,
  /// and 18 of the accelerometer's ellipsoid, are fitted on them.
  std::size_t min_pairs = 20;
  bool compute_covariance = true;
  MLSolverOptions solver;

  /// ok, invalid_field_norm, or invalid_argument (a σ not positive and finite, min_pairs < 20,
  /// solver options that are not a Schur solver's).
  Status validate() const {
    if (!(std::isfinite(field_norm) && field_norm > 0.0)) return Status::invalid_field_norm;
    if (!(std::isfinite(mag_noise_std) && mag_noise_std > 0.0)) return Status::invalid_argument;
    if (!(std::isfinite(accel_noise_std) && accel_noise_std > 0.0)) return Status::invalid_argument;
    if (min_pairs < 20 || !detail::valid_solver_options(solver)) return Status::invalid_argument;
    return Status::ok;
  }
};

/// Where the solve starts: the streaming estimates (ConsistentEstimator for each sensor,
/// AlignmentEstimator for R and δ), in any gauge and field norm.
struct AlignmentMLStart {
  Calibration<double> magnetometer;
  Calibration<double> accelerometer;
  Alignment<double> alignment;
};

/// Result of ml_calibrate_alignment(). The calibrations, the alignment and the covariance are
/// present only when status is ok.
struct AlignmentMLResult {
  Status status = Status::not_converged;
  std::optional<Calibration<double>> magnetometer;   ///< symmetric gauge, F = options' F
  std::optional<Calibration<double>> accelerometer;  ///< symmetric gauge, F = 1 g
  /// R and δ; its covariance is the joint bound's (φ, δ) block at the estimate, so it holds
  /// the ellipsoids' uncertainty too (zero when compute_covariance is false).
  std::optional<Alignment<double>> alignment;
  std::optional<JointAlignmentCovariance<double>> covariance;  ///< at the estimate
  std::size_t pairs = 0;                                       ///< samples at rest fitted as pairs
  std::size_t moving = 0;  ///< magnetometer samples fitted alone
  MLReport report;

  bool ok() const { return status == Status::ok; }
};

namespace detail {

/// One sample at rest, whitened: [w_m (m̃ − F (G_m Rᵀ Q f_W + β_m)); w_a (ã − (G_a Q e_z + β_a))]
/// with f_W = (cos δ, 0, −sin δ), over θ_m = [g_m, β_m], θ_a = [g_a, β_a], R and the pair's
/// attitude Q (world → accelerometer frame; Eigen quaternions, x y z w) and δ. Differentiated
/// by Ceres' automatic differentiation.
struct StaticPairCost {
  Eigen::Vector3d m, a;
  double F, w_m, w_a;

  template <class T>
  bool operator()(const T* tm, const T* ta, const T* qR, const T* dip, const T* qk, T* r) const {
    using V = Eigen::Matrix<T, 3, 1>;
    const Eigen::Map<const Eigen::Quaternion<T>> R(qR), Q(qk);
    const V f_world(cos(dip[0]), T(0), -sin(dip[0]));
    const V up = Q * V(T(0), T(0), T(1));
    const V u = R.conjugate() * (Q * f_world);
    const auto sym = [](const T* t, const V& v) {
      return V(t[0] * v(0) + t[3] * v(1) + t[4] * v(2), t[3] * v(0) + t[1] * v(1) + t[5] * v(2),
               t[4] * v(0) + t[5] * v(1) + t[2] * v(2));
    };
    const V gm = sym(tm, u), ga = sym(ta, up);
    for (int i = 0; i < 3; ++i) {
      r[i] = w_m * (T(m(i)) - T(F) * (gm(i) + tm[6 + i]));
      r[3 + i] = w_a * (T(a(i)) - (ga(i) + ta[6 + i]));
    }
    return true;
  }
};

/// The attitude of a pair from its calibrated directions: z the vertical â, x the field's
/// horizontal part (any horizontal for a vertical field).
inline Eigen::Quaterniond pair_attitude(const Eigen::Vector3d& h, const Eigen::Vector3d& a) {
  const Eigen::Vector3d z = a.normalized();
  Eigen::Vector3d x = h - h.dot(z) * z;
  if (!(x.norm() > 1e-9)) x = z.unitOrthogonal();
  x.normalize();
  Eigen::Matrix3d Q;
  Q << x, z.cross(x), z;
  return Eigen::Quaterniond(Q).normalized();
}

}  // namespace detail

/// Maximum-likelihood calibration of a magnetometer and an accelerometer together with the
/// alignment R between their calibrated frames and the dip δ (docs/design.md §4.9):
///   every sample:  m̃_k = F (G_m u_k + β_m) + η_m,   |u_k| = 1,
///   at rest also:  ã_k = G_a â_k + β_a + η_a,   â_k = Q_k e_z,   R u_k = Q_k f_W(δ),
/// Q_k the attitude of sample k (one per sample at rest), η isotropic Gaussian with the
/// options' σ. G_m and G_a are symmetric (each calibration in its symmetric-root gauge, as
/// AlignmentEstimator's R is defined). The moving samples' directions and the attitudes are
/// eliminated by the Schur solver. `mag` and `accel` are the raw samples, one per epoch;
/// `at_rest` says which epochs are static (the accelerometer of the others is not read).
/// Refusals (nothing solved): options.validate()'s, size_mismatch (the three lengths
/// differ), non_finite_sample, too_few_samples (fewer pairs than options.min_pairs, or under
/// 10 samples), invalid_argument (a start that is no ellipsoid, or a start dip at ±90°).
/// After the solve: not_converged, not_positive_definite (a G not positive definite),
/// weak_excitation (the bound at the estimate is singular: the data do not determine θ).
inline AlignmentMLResult ml_calibrate_alignment(const std::vector<Eigen::Vector3d>& mag,
                                                const std::vector<Eigen::Vector3d>& accel,
                                                const std::vector<bool>& at_rest,
                                                const AlignmentMLStart& start,
                                                const AlignmentMLOptions& options) {
  AlignmentMLResult res;
  const auto fail = [&res](Status st) {
    res.status = st;
    return res;
  };
  if (const Status st = options.validate(); st != Status::ok) return fail(st);
  if (mag.size() != accel.size() || mag.size() != at_rest.size())
    return fail(Status::size_mismatch);
  const double F = options.field_norm;
  std::size_t n_pairs = 0;
  for (std::size_t k = 0; k < mag.size(); ++k) {
    if (!detail::all_finite(mag[k])) return fail(Status::non_finite_sample);
    if (at_rest[k]) {
      if (!detail::all_finite(accel[k])) return fail(Status::non_finite_sample);
      ++n_pairs;
    }
  }
  if (mag.size() < 10 || n_pairs < options.min_pairs) return fail(Status::too_few_samples);

  // The starts, in the symmetric gauge at the options' F (β_m = b/F; the accelerometer's F is
  // 1 g).
  const auto init_m = Calibration<double>::from_ellipsoid(
      start.magnetometer.R, start.magnetometer.b, start.magnetometer.field_norm);
  const auto init_a = Calibration<double>::from_ellipsoid(
      start.accelerometer.R, start.accelerometer.b, start.accelerometer.field_norm);
  if (!init_m || !init_a) return fail(Status::invalid_argument);
  const auto cal_m = init_m->with_field_norm(F);
  const auto cal_a = init_a->with_field_norm(1.0);
  if (!cal_m || !cal_a) return fail(Status::invalid_argument);
  const auto Gm0 = symmetric_root_inverse(cal_m->R);
  const auto Ga0 = symmetric_root_inverse(cal_a->R);
  if (!Gm0 || !Ga0) return fail(Status::invalid_argument);
  if (!(std::isfinite(start.alignment.dip) && std::cos(start.alignment.dip) > 1e-6) ||
      !detail::all_finite(start.alignment.rotation))
    return fail(Status::invalid_argument);
  double theta_m[9], theta_a[9];
  detail::theta_from_symmetric(*Gm0, theta_m);
  detail::theta_from_symmetric(*Ga0, theta_a);
  for (int i = 0; i < 3; ++i) {
    theta_m[6 + i] = cal_m->b(i) / F;
    theta_a[6 + i] = cal_a->b(i);
  }
  // The start rotation's gauge: the start calibrations in the symmetric gauge give the same
  // calibrated frames as their own Cinv only when those were symmetric roots; fold the
  // difference into R (R maps the start's calibrated magnetometer frame into the
  // accelerometer's).
  const auto rotation_of = [](const Calibration<double>& given, const Calibration<double>& sym) {
    // m_sym = Q m_given for the same raw sample: Q = Cinv_sym Cinv_given⁻¹ (a rotation, times the
    // ratio of the F's).
    return Eigen::Matrix3d(
        polar_rotation<double>(Eigen::Matrix3d(sym.Cinv * given.Cinv.inverse())));
  };
  const Eigen::Matrix3d Qm = rotation_of(start.magnetometer, *cal_m);
  const Eigen::Matrix3d Qa = rotation_of(start.accelerometer, *cal_a);
  const Eigen::Matrix3d R0 = polar_rotation<double>(Qa * start.alignment.rotation * Qm.transpose());
  Eigen::Quaterniond qR(R0);
  qR.normalize();
  double dip = start.alignment.dip;

  // Blocks: the attitudes (4 each) and the moving directions (3 each) live in vectors sized
  // once, so that Ceres' pointers into them stay valid.
  std::vector<double> attitudes(4 * n_pairs), directions(3 * (mag.size() - n_pairs));
  ceres::Problem::Options po;
  po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::EigenQuaternionManifold quaternion;
  ceres::SphereManifold<3> sphere;
  ceres::Problem problem(po);
  auto ordering = std::make_shared<ceres::ParameterBlockOrdering>();
  const double w_m = 1.0 / options.mag_noise_std, w_a = 1.0 / options.accel_noise_std;
  const Eigen::Vector3d weights = Eigen::Vector3d::Constant(w_m);
  std::size_t ip = 0, id = 0;
  for (std::size_t k = 0; k < mag.size(); ++k) {
    const Eigen::Vector3d u = detail::start_direction(cal_m->Cinv, cal_m->b, mag[k]);
    if (at_rest[k]) {
      const Eigen::Vector3d a = detail::start_direction(cal_a->Cinv, cal_a->b, accel[k]);
      double* q = &attitudes[4 * ip++];
      Eigen::Map<Eigen::Quaterniond>{q} = detail::pair_attitude(R0 * u, a);
      auto* cost = new ceres::AutoDiffCostFunction<detail::StaticPairCost, 6, 9, 9, 4, 1, 4>(
          new detail::StaticPairCost{mag[k], accel[k], F, w_m, w_a});
      problem.AddResidualBlock(cost, nullptr, theta_m, theta_a, qR.coeffs().data(), &dip, q);
      problem.SetManifold(q, &quaternion);
      ordering->AddElementToGroup(q, 0);
    } else {
      double* d = &directions[3 * id++];
      Eigen::Map<Eigen::Vector3d>{d} = u;
      // SymmetricSensorResidual weighs each axis by the given weights: here w_m = 1/σ_m.
      problem.AddResidualBlock(new detail::SymmetricSensorResidual(mag[k], F, weights.data()),
                               nullptr, theta_m, d);
      problem.SetManifold(d, &sphere);
      ordering->AddElementToGroup(d, 0);
    }
  }
  problem.SetManifold(qR.coeffs().data(), &quaternion);
  for (double* p : {theta_m, theta_a, qR.coeffs().data(), &dip}) ordering->AddElementToGroup(p, 1);
  ceres::Solver::Options so = detail::ceres_options(options.solver);
  so.linear_solver_ordering = ordering;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  res.report = detail::report_from(summary);
  res.pairs = n_pairs;
  res.moving = mag.size() - n_pairs;
  if (summary.termination_type != ceres::CONVERGENCE) return fail(Status::not_converged);

  // δ and π − δ describe one field (the attitudes turn by a half turn about the vertical):
  // δ is given in [−90°, 90°].
  const double dip_solved = dip;  // the attitudes were solved with it
  dip = std::remainder(dip, 2.0 * 3.14159265358979323846);
  if (std::cos(dip) < 0.0)
    dip = std::remainder(3.14159265358979323846 - dip, 2.0 * 3.14159265358979323846);
  const Eigen::Matrix3d Gm = detail::symmetric_from_theta(theta_m);
  const Eigen::Matrix3d Ga = detail::symmetric_from_theta(theta_a);
  const Eigen::Vector3d bm = F * Eigen::Vector3d(theta_m[6], theta_m[7], theta_m[8]);
  const Eigen::Vector3d ba(theta_a[6], theta_a[7], theta_a[8]);
  if (!detail::all_finite(Gm) || !detail::all_finite(Ga) || !std::isfinite(dip))
    return fail(Status::not_converged);
  // Positive definite G: the symmetric root is G itself (an indefinite one would move the
  // calibrated frame by a rotation R does not include).
  const Eigen::LLT<Eigen::Matrix3d> llt_m(Gm), llt_a(Ga);
  if (llt_m.info() != Eigen::Success || llt_a.info() != Eigen::Success)
    return fail(Status::not_positive_definite);
  const auto to_R = [](const Eigen::Matrix3d& G) {
    return Eigen::Matrix3d((G * G).llt().solve(Eigen::Matrix3d::Identity()));
  };
  const auto mag_cal = Calibration<double>::from_ellipsoid(to_R(Gm), bm, F);
  const auto acc_cal = Calibration<double>::from_ellipsoid(to_R(Ga), ba, 1.0);
  if (!mag_cal || !acc_cal) return fail(Status::not_positive_definite);
  Alignment<double> al;
  al.rotation = polar_rotation<double>(qR.normalized().toRotationMatrix());
  al.dip = dip;
  if (options.compute_covariance) {
    // The bound at the estimate: the pairs' directions from their attitudes, the moving
    // samples' from their solved directions.
    std::vector<StaticPair<double>> pairs(n_pairs);
    // The attitudes belong to the dip as solved (before the fold to [−90°, 90°], which turns
    // them by a half turn about the vertical): the directions are those of the solve.
    const Eigen::Vector3d f_world(std::cos(dip_solved), 0.0, -std::sin(dip_solved));
    for (std::size_t i = 0; i < n_pairs; ++i) {
      const Eigen::Quaterniond q =
          Eigen::Map<const Eigen::Quaterniond>(&attitudes[4 * i]).normalized();
      pairs[i].a = q * Eigen::Vector3d::UnitZ();
      pairs[i].m = al.rotation.transpose() * (q * f_world);
    }
    std::vector<Eigen::Vector3d> moving(res.moving);
    for (std::size_t i = 0; i < res.moving; ++i)
      moving[i] = Eigen::Map<const Eigen::Vector3d>(&directions[3 * i]);
    JointAlignmentModel<double> model;
    model.C_m = Gm;
    model.field_norm = F;
    model.sigma_m = options.mag_noise_std;
    model.C_a = Ga;
    model.sigma_a = options.accel_noise_std;
    model.rotation = al.rotation;
    model.dip = dip;
    const auto cov = joint_alignment_crlb(model, pairs, moving);
    if (!cov) return fail(Status::weak_excitation);
    al.covariance = cov->alignment();
    res.covariance = cov;
  }
  res.magnetometer = mag_cal;
  res.accelerometer = acc_cal;
  res.alignment = al;
  res.status = Status::ok;
  return res;
}

}  // namespace magarray
