// Cramér-Rao bound of the joint model: both ellipsoids, the alignment R and the dip δ
// (docs/design.md §4.9).
#pragma once

#include <magarray/alignment.hpp>
#include <magarray/crlb.hpp>
#include <magarray/factorization.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/QR>

#include <cmath>
#include <cstddef>
#include <limits>
#include <optional>

namespace magarray {

/// The joint model the bound is taken at (the truth, or an estimate). The magnetometer
/// m̃ = F (G_m u + β_m) + η_m and the accelerometer ã = G_a â + β_a + η_a (F = 1 g), G the
/// symmetric roots (docs/design.md §4.3), u and â unit vectors in the calibrated frames;
/// at rest R u · â = −sin δ (A1). Noise: isotropic, σ per axis in each sensor's raw units.
template <class S>
struct JointAlignmentModel {
  Matrix3<S> C_m = Matrix3<S>::Identity();       ///< magnetometer's C, any gauge (its G is used)
  S field_norm = S(1);                           ///< F, raw units
  S sigma_m = S(0);                              ///< magnetometer noise per axis, raw units
  Matrix3<S> C_a = Matrix3<S>::Identity();       ///< accelerometer's C (its F is 1 g)
  S sigma_a = S(0);                              ///< accelerometer noise per axis, g
  Matrix3<S> rotation = Matrix3<S>::Identity();  ///< R, calibrated magnetometer → accelerometer
  S dip = S(0);                                  ///< δ, radians
};

/// One sample at rest: the calibrated field direction u (magnetometer frame) and the
/// calibrated specific force direction â (accelerometer frame); any lengths.
template <class S>
struct StaticPair {
  Vector3<S> m;
  Vector3<S> a;
};

/// The joint bound. Parameters θ = [g_m (6), β_m (3), g_a (6), β_a (3), φ (3), δ (1)]:
/// g the symmetric G's entries (symmetric_basis), β_m = b_m/F, β_a = b_a, φ the rotation
/// error of R on the left (R_true = exp([φ]×) R, accelerometer frame), δ in radians.
template <class S>
struct JointAlignmentCovariance {
  static constexpr int size = 22;
  static constexpr int alignment_index = 18;  ///< first of (φ, δ) in θ
  Eigen::Matrix<S, 22, 22> covariance = Eigen::Matrix<S, 22, 22>::Zero();  ///< of θ
  CalibrationCovariance<S> magnetometer{};                                 ///< of (vec R_m, b_m)
  CalibrationCovariance<S> accelerometer{};  ///< of (vec R_a, b_a), F = 1
  /// Cov of (φ, δ), radians²: the form of Alignment::covariance.
  Matrix4<S> alignment() const {
    return covariance.template block<4, 4>(alignment_index, alignment_index);
  }
};

namespace detail {

/// Adds one static pair's information, its attitude eliminated (Schur complement), to the
/// 22x22 `info`. The pair's attitude Q (world → accelerometer frame, world x the field's
/// horizontal, z up) is perturbed on the left by ψ: â = Q e_z, ĥ = Q f_W = R u with
/// f_W = (cos δ, 0, −sin δ). Means and their derivatives:
///   F (G_m u + β_m):  ∂g_j = F E_j u, ∂β_m = F I, ∂φ = F G_m Rᵀ[ĥ]×, ∂δ = F G_m Rᵀ ∂ĥ/∂δ,
///                     ∂ψ = −F G_m Rᵀ[ĥ]×, with ∂ĥ/∂δ = −(sin δ ĥ + â)/cos δ;
///   G_a â + β_a:      ∂g_j = E_j â, ∂β_a = I, ∂ψ = −G_a [â]×.
/// The Schur complement is Aᵀ(I − P_B)A for the whitened Jacobians A (θ) and B (ψ): A is
/// projected onto the complement of B's columns (QR), which needs no inverse.
template <class S>
void add_static_pair_information(Eigen::Matrix<S, 22, 22>& info, const Matrix3<S>& G_m,
                                 const Matrix3<S>& G_a, const Matrix3<S>& R, S F, S sin_dip,
                                 S cos_dip, S w_m, S w_a, const Vector3<S>& u,
                                 const Vector3<S>& a) {
  const Vector3<S> h = R * u;
  Eigen::Matrix<S, 6, 22> A = Eigen::Matrix<S, 6, 22>::Zero();
  Eigen::Matrix<S, 6, 3> B;
  const Matrix3<S> GmRt = G_m * R.transpose();
  for (int j = 0; j < 6; ++j) {
    const Matrix3<S> E = symmetric_basis<S>(j);
    A.template block<3, 1>(0, j) = (w_m * F) * (E * u);
    A.template block<3, 1>(3, 9 + j) = w_a * (E * a);
  }
  A.template block<3, 3>(0, 6) = (w_m * F) * Matrix3<S>::Identity();
  A.template block<3, 3>(3, 15) = w_a * Matrix3<S>::Identity();
  A.template block<3, 3>(0, 18) = (w_m * F) * (GmRt * skew<S>(h));
  A.template block<3, 1>(0, 21) = (w_m * F) * (GmRt * (-(sin_dip * h + a) / cos_dip));
  B.template topRows<3>() = -(w_m * F) * (GmRt * skew<S>(h));
  B.template bottomRows<3>() = -w_a * (G_a * skew<S>(a));
  const Eigen::HouseholderQR<Eigen::Matrix<S, 6, 3>> qr(B);
  const Eigen::Matrix<S, 6, 6> Q = qr.householderQ();
  const Eigen::Matrix<S, 3, 22> Aperp = Q.template rightCols<3>().transpose() * A;
  info.noalias() += Aperp.transpose() * Aperp;
}

}  // namespace detail

/// Fisher information of θ for the joint model (docs/design.md §4.9) from `pairs` (samples
/// at rest: both sensors) and `moving` (magnetometer samples in motion: its field direction
/// u only, eliminated as in crlb()). Directions are those of the calibrated frames, the
/// symmetric roots of the model's C (any length: they are normalized). A pair is first
/// projected onto (A1): R u turned within its plane with â until R u·â = −sin δ, so noisy
/// directions may be given. Informations of disjoint sets of samples add (the program sums
/// them over chunks of a log). Empty when a σ, F or C is not usable, |δ| ≥ 90° (to rounding),
/// or a direction is zero or not finite. No heap.
template <class S, class PairRange, class DirectionRange>
std::optional<Eigen::Matrix<S, 22, 22>> joint_alignment_information(
    const JointAlignmentModel<S>& model, const PairRange& pairs, const DirectionRange& moving) {
  const S F = model.field_norm;
  if (!(std::isfinite(F) && F > S(0))) return std::nullopt;
  if (!(std::isfinite(model.sigma_m) && model.sigma_m > S(0))) return std::nullopt;
  if (!(std::isfinite(model.sigma_a) && model.sigma_a > S(0))) return std::nullopt;
  const S cos_dip = std::cos(model.dip), sin_dip = std::sin(model.dip);
  // A field vertical to rounding (δ = ±90° rounds to a cos δ of either sign) has no bound.
  if (!(std::isfinite(model.dip) && cos_dip > std::sqrt(std::numeric_limits<S>::epsilon())))
    return std::nullopt;
  if (!detail::all_finite(model.rotation)) return std::nullopt;
  const auto gm = detail::symmetric_gauge_fix(model.C_m);
  const auto ga = detail::symmetric_gauge_fix(model.C_a);
  if (!gm || !ga) return std::nullopt;
  const S w_m = S(1) / model.sigma_m, w_a = S(1) / model.sigma_a;
  Eigen::Matrix<S, 22, 22> info = Eigen::Matrix<S, 22, 22>::Zero();
  const auto unit = [](const Vector3<S>& v) -> std::optional<Vector3<S>> {
    if (!detail::all_finite(v) || !(v.norm() > S(0))) return std::nullopt;
    return Vector3<S>(v.normalized());
  };
  for (const auto& p : pairs) {
    const auto u = unit(Vector3<S>(p.m)), a = unit(Vector3<S>(p.a));
    if (!u || !a) return std::nullopt;
    // Onto (A1): h = R u keeps its direction about â, at the elevation the dip gives.
    const Vector3<S> h = model.rotation * *u;
    Vector3<S> across = h - h.dot(*a) * *a;
    if (!(across.norm() > S(0))) across = a->unitOrthogonal();
    const Vector3<S> h1 = cos_dip * across.normalized() - sin_dip * *a;
    detail::add_static_pair_information<S>(info, gm->G, ga->G, model.rotation, F, sin_dip, cos_dip,
                                           w_m, w_a, model.rotation.transpose() * h1, *a);
  }
  Matrix9<S> info_m = Matrix9<S>::Zero();  // lower triangle, in units of F²/σ_m²
  for (const auto& d : moving) {
    const auto u = unit(Vector3<S>(d));
    if (!u) return std::nullopt;
    detail::add_direction_information(info_m, gm->G_inv, *u);
  }
  info.template topLeftCorner<9, 9>() +=
      (F * F * w_m * w_m) * Matrix9<S>(info_m.template selfadjointView<Eigen::Lower>());
  return info;
}

/// The covariance from the information `info` of joint_alignment_information() (the bound
/// is its inverse, factored by Cholesky), and each sensor's Cov(vec R, b) by the delta
/// method. Empty when `info` is not positive definite (the data do not determine θ: the
/// verticals too few or alike) or `model` is not usable.
template <class S>
std::optional<JointAlignmentCovariance<S>> joint_alignment_covariance(
    const JointAlignmentModel<S>& model, const Eigen::Matrix<S, 22, 22>& info) {
  const auto gm = detail::symmetric_gauge_fix(model.C_m);
  const auto ga = detail::symmetric_gauge_fix(model.C_a);
  if (!gm || !ga || !(std::isfinite(model.field_norm) && model.field_norm > S(0)))
    return std::nullopt;
  const Eigen::LLT<Eigen::Matrix<S, 22, 22>> llt(info);
  if (llt.info() != Eigen::Success) return std::nullopt;
  JointAlignmentCovariance<S> out;
  out.covariance = llt.solve(Eigen::Matrix<S, 22, 22>::Identity());
  out.covariance = detail::symmetrized(out.covariance);
  if (!detail::all_finite(out.covariance)) return std::nullopt;
  const Eigen::Matrix<S, 9, 12> Dm =
      detail::calibration_jacobian_transpose(gm->G_inv, model.field_norm);
  const Eigen::Matrix<S, 9, 12> Da = detail::calibration_jacobian_transpose(ga->G_inv, S(1));
  out.magnetometer.covariance = Dm.transpose() * out.covariance.template topLeftCorner<9, 9>() * Dm;
  out.magnetometer.field_norm = model.field_norm;
  out.accelerometer.covariance = Da.transpose() * out.covariance.template block<9, 9>(9, 9) * Da;
  out.accelerometer.field_norm = S(1);
  return out;
}

/// Cramér-Rao covariance of the joint model (docs/design.md §4.9): the magnetometer's and
/// the accelerometer's ellipsoids, the alignment R and the dip δ. Unlike
/// alignment_information(), which takes the calibrations as known, this bound carries their
/// uncertainty into R and δ. joint_alignment_information() then joint_alignment_covariance();
/// empty when either is.
template <class S, class PairRange, class DirectionRange>
std::optional<JointAlignmentCovariance<S>> joint_alignment_crlb(const JointAlignmentModel<S>& model,
                                                                const PairRange& pairs,
                                                                const DirectionRange& moving) {
  const auto info = joint_alignment_information(model, pairs, moving);
  if (!info) return std::nullopt;
  return joint_alignment_covariance(model, *info);
}

}  // namespace magarray
