// Cramér-Rao bounds on (R, b) for the latent-direction magnetometer model (docs/design.md §4.4).
#pragma once

#include <magarray/factorization.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include <array>
#include <cmath>
#include <cstddef>
#include <limits>
#include <optional>
#include <vector>

namespace magarray {

/// Covariance of an estimate of (R, b), ordered [vec R (column-major, 9); b (3)].
/// R is dimensionless when F is in the raw units; b is in raw units. The RMS bounds
/// are on the paper's metrics (eqs. 32-33): e_R = ‖vec(R̂ − R)‖, e_b = ‖b̂ − b‖ / F.
template <class S>
struct CalibrationCovariance {
  Eigen::Matrix<S, 12, 12> covariance;
  S field_norm;  ///< F, to normalize e_b

  Matrix9<S> cov_R() const { return covariance.template topLeftCorner<9, 9>(); }
  Matrix3<S> cov_b() const { return covariance.template bottomRightCorner<3, 3>(); }
  /// √tr Cov(vec R): the RMS of e_R an estimator with this covariance attains.
  S rms_R() const { return std::sqrt(covariance.template topLeftCorner<9, 9>().trace()); }
  /// √tr Cov(b) / F: the RMS of e_b (normalized data).
  S rms_b() const {
    return std::sqrt(covariance.template bottomRightCorner<3, 3>().trace()) / field_norm;
  }
};

namespace detail {

/// ∂G/∂g_j for the symmetric parametrization g = [G00, G11, G22, G01, G02, G12].
template <class S>
Matrix3<S> symmetric_basis(int j) {
  static constexpr int r[6] = {0, 1, 2, 0, 0, 1};
  static constexpr int c[6] = {0, 1, 2, 1, 2, 2};
  Matrix3<S> E = Matrix3<S>::Zero();
  E(r[j], c[j]) = S(1);
  E(c[j], r[j]) = S(1);
  return E;
}

/// Orthonormal basis (3x2) of the plane orthogonal to the unit vector u.
template <class S>
Eigen::Matrix<S, 3, 2> tangent_basis(const Vector3<S>& u) {
  int i = 0;
  u.cwiseAbs().minCoeff(&i);  // the axis least aligned with u
  const Vector3<S> t1 = u.cross(Vector3<S>::Unit(i)).normalized();
  Eigen::Matrix<S, 3, 2> P;
  P.col(0) = t1;
  P.col(1) = u.cross(t1);
  return P;
}

/// vee of the antisymmetric part of A: [A21, A02, A10] (for A = [ω]×, returns ω).
template <class S>
Vector3<S> vee(const Matrix3<S>& A) {
  return Vector3<S>(A(2, 1), A(0, 2), A(1, 0));
}

/// ∂ vec R for R = (C Cᵀ)⁻¹ and a change dC: dR = −R (dC Cᵀ + C dCᵀ) R.
template <class S>
Vector9<S> d_vec_R(const Matrix3<S>& R, const Matrix3<S>& C, const Matrix3<S>& dC) {
  const Matrix3<S> dR = -R * (dC * C.transpose() + C * dC.transpose()) * R;
  return Eigen::Map<const Vector9<S>>(dR.data());
}

/// Adds one sample's information a aᵀ (lower triangle) for direction u (unit, symmetric
/// gauge frame): a = [nᵀ E_j u (j < 6), n], n = G⁻¹u / |G⁻¹u| the ellipsoid's unit normal.
/// With a noise covariance Σ̃ (relative to the σ² of the units) the term is a aᵀ/(nᵀΣ̃n):
/// the noise along the normal is all the sample tells about θ (docs/design.md §4.4).
template <class S>
void add_direction_information(Matrix9<S>& info, const Matrix3<S>& G_inv, const Vector3<S>& u,
                               const Matrix3<S>* noise = nullptr) {
  const Vector3<S> n = (G_inv * u).normalized();
  Vector9<S> a;
  a << n(0) * u(0), n(1) * u(1), n(2) * u(2), n(0) * u(1) + n(1) * u(0), n(0) * u(2) + n(2) * u(0),
      n(1) * u(2) + n(2) * u(1), n;
  const S weight = noise ? S(1) / n.dot(*noise * n) : S(1);
  info.template selfadjointView<Eigen::Lower>().rankUpdate(a, weight);
}

/// A direction (any length) moved to the gauge frame, Q d/|d|; empty for a zero or
/// non-finite d.
template <class S, class D>
std::optional<Vector3<S>> gauge_direction(const Matrix3<S>& Q, const D& d) {
  const Vector3<S> v(d);
  if (!all_finite(v) || !(v.norm() > S(0))) return std::nullopt;
  return Vector3<S>(Q * v.normalized());
}

}  // namespace detail

/// Fisher information of θ = (g, β) in the symmetric gauge, after the directions are
/// eliminated (Schur complement), in units of F²/σ²: the model is
///   m̃_k = F (G u_k + β) + η_k,   G = Gᵀ (6 parameters g),  β = b / F,  |u_k| = 1,
/// and for one sample the Schur complement over u_k is the rank-one n nᵀ, n the unit
/// normal of the ellipsoid at the sample (n ∥ G⁻¹u_k), so the information is a sum of
/// rank-one terms Σ a_k a_kᵀ with a_k = [nᵀ E_j u_k (j < 6), n]: no cancellation, which
/// keeps it accurate in float. `directions` are the u_k in the symmetric gauge frame.
template <class S, class Range>
Matrix9<S> symmetric_gauge_information(const Matrix3<S>& G_inv, const Range& directions) {
  Matrix9<S> info = Matrix9<S>::Zero();
  for (const auto& d : directions)
    detail::add_direction_information(info, G_inv, Vector3<S>(Vector3<S>(d).normalized()));
  return info.template selfadjointView<Eigen::Lower>();
}

namespace detail {

/// Dᵀ, D = ∂(vec R, b)/∂(g, β) for the symmetric parametrization (R = G⁻², b = F β): the
/// delta method's map from Cov(g, β) to Cov(vec R, b) (also used by the joint alignment
/// bound, alignment_crlb.hpp).
template <class S>
Eigen::Matrix<S, 9, 12> calibration_jacobian_transpose(const Matrix3<S>& G_inv, S field_norm) {
  const Matrix3<S> R = G_inv * G_inv;
  Eigen::Matrix<S, 9, 12> Dt = Eigen::Matrix<S, 9, 12>::Zero();
  for (int j = 0; j < 6; ++j) {
    const Matrix3<S> E = symmetric_basis<S>(j);
    const Matrix3<S> dR = -(R * E * G_inv + G_inv * E * R);
    Dt.row(j).template head<9>() = Eigen::Map<const RowVector9<S>>(dR.data());
  }
  Dt.template block<3, 3>(6, 9) = field_norm * Matrix3<S>::Identity();
  return Dt;
}

/// crlb() for noise σ² Σ̃ (Σ̃ = I when `noise` is null): Cov = (σ/F)² D info⁻¹ Dᵀ.
template <class S, class Range>
std::optional<CalibrationCovariance<S>> crlb_scaled(const Matrix3<S>& C, S field_norm, S sigma,
                                                    const Matrix3<S>* noise,
                                                    const Range& directions) {
  if (!(std::isfinite(field_norm) && field_norm > S(0))) return std::nullopt;
  if (!(std::isfinite(sigma) && sigma > S(0))) return std::nullopt;
  const auto gauge = symmetric_gauge_fix(C);  // C = G Q
  if (!gauge) return std::nullopt;
  const Matrix3<S>& G_inv = gauge->G_inv;
  // Directions in the symmetric gauge frame: u' = Q u = G⁻¹ C u.
  Matrix9<S> info = Matrix9<S>::Zero();
  std::size_t count = 0;
  for (const auto& d : directions) {
    const auto u = gauge_direction(gauge->Q, d);
    if (!u) return std::nullopt;
    add_direction_information(info, G_inv, *u, noise);
    ++count;
  }
  if (count < 9) return std::nullopt;
  const Eigen::LLT<Matrix9<S>, Eigen::Lower> llt(info);  // reads the lower triangle only
  if (llt.info() != Eigen::Success) return std::nullopt;
  const Eigen::Matrix<S, 9, 12> Dt = calibration_jacobian_transpose(G_inv, field_norm);
  // Cov = (σ/F)² D info⁻¹ Dᵀ = (σ/F)² Xᵀ X with X = L⁻¹ Dᵀ.
  const Eigen::Matrix<S, 9, 12> X = llt.matrixL().solve(Dt);
  const S s = sigma / field_norm;
  CalibrationCovariance<S> out;
  out.covariance = (s * s) * (X.transpose() * X);
  out.field_norm = field_norm;
  if (!all_finite(out.covariance)) return std::nullopt;
  return out;
}

}  // namespace detail

/// Cramér-Rao covariance of (R, b) for one sensor (docs/design.md §4.4):
///   m̃_k = C m^b_k + b + η_k = C F u_k + b + η_k,   η_k ~ N(0, σ² I)   (eq. 3),
/// with the body-frame field directions u_k = m^b_k / |m^b_k| given (`directions`, any
/// length: they are normalized) and C full (any gauge). The gauge is fixed by the
/// symmetric parametrization G = (C Cᵀ)^½ with directions Q u_k (C = G Q); R = G⁻²
/// and b do not depend on that choice. The delta method maps Cov(g, b) to Cov(vec R, b).
/// b does not enter: the model is translation invariant. Empty when F or σ is not a
/// positive finite number, C is singular or not finite, or the directions do not
/// determine the ellipsoid (information not positive definite: too few or too
/// clustered directions). No allocation: usable wherever Eigen is.
template <class S, class Range>
std::optional<CalibrationCovariance<S>> crlb(const Matrix3<S>& C, S field_norm, S sigma,
                                             const Range& directions) {
  return detail::crlb_scaled<S>(C, field_norm, sigma, nullptr, directions);
}

/// crlb() for noise of any covariance Σ in the sensor's raw frame (the frame of m̃, where
/// the noise is added), η_k ~ N(0, Σ): per-axis noise is Σ = diag(σx², σy², σz²), and the
/// unified average of sensors with mountings gives a full Σ. Each sample's information is
/// the isotropic one divided by nᵀΣn, the noise variance along the ellipsoid's normal n
/// there (docs/design.md §4.4). Σ = σ² I gives crlb(C, F, σ, directions). Empty as crlb(),
/// and when Σ is not finite, not symmetric (beyond rounding) or not positive definite.
template <class S, class Range>
std::optional<CalibrationCovariance<S>> crlb(const Matrix3<S>& C, S field_norm,
                                             const Matrix3<S>& noise_covariance,
                                             const Range& directions) {
  // Symmetric to rounding (C Σ Cᵀ products are not exactly), then its symmetric part.
  const Matrix3<S>& A = noise_covariance;
  if (!detail::all_finite(A)) return std::nullopt;
  if (!((A - A.transpose()).norm() <= std::sqrt(std::numeric_limits<S>::epsilon()) * A.norm()))
    return std::nullopt;
  const Matrix3<S> N = S(0.5) * (A + A.transpose());
  if (Eigen::LLT<Matrix3<S>>(N).info() != Eigen::Success) return std::nullopt;
  // Σ = σ² Σ̃ with σ² the mean variance, so that Σ̃ is O(1) in float too.
  const S var = N.trace() / S(3);
  if (!(std::isfinite(var) && var > S(0))) return std::nullopt;
  const Matrix3<S> rel = N / var;
  return detail::crlb_scaled<S>(C, field_norm, std::sqrt(var), &rel, directions);
}

/// crlb() for per-axis noise σ = (σx, σy, σz) in the sensor's raw frame: Σ = diag(σ²).
template <class S, class Range>
std::optional<CalibrationCovariance<S>> crlb_per_axis(const Matrix3<S>& C, S field_norm,
                                                      const Vector3<S>& sigma,
                                                      const Range& directions) {
  if (!detail::all_finite(sigma) || !(sigma.minCoeff() > S(0))) return std::nullopt;
  const Matrix3<S> N = sigma.cwiseProduct(sigma).asDiagonal();
  return crlb(C, field_norm, N, directions);
}

/// Cramér-Rao covariance of the unified calibration (R̄, b̄) of an array of N sensors
/// with equal independent noise σ (eqs. 6-10): the average m̄ = C̄ m^b + b̄ + η̄ is a
/// single sensor with noise σ/√N.
template <class S, class Range>
std::optional<CalibrationCovariance<S>> crlb_unified(const Matrix3<S>& C_bar, S field_norm, S sigma,
                                                     int n_sensors, const Range& directions) {
  if (n_sensors < 1) return std::nullopt;
  return crlb(C_bar, field_norm, sigma / std::sqrt(static_cast<S>(n_sensors)), directions);
}

/// Cramér-Rao bounds of the joint array model (docs/design.md §4.3-4.4). Unlike the rest of
/// magarray this allocates (dynamic matrices of size 12N − 3): it is for offline studies.
template <class S>
struct JointCovariance {
  std::vector<CalibrationCovariance<S>> sensors;  ///< sensor i's (R_i, b_i)
  CalibrationCovariance<S> unified;               ///< (R̄, b̄) of the unified average
  /// Covariance of the rotation-vector error of polar(Ĉ₀⁻¹Ĉ_i) after gauge alignment
  /// (see joint_crlb); entry 0 is zero. Radians².
  std::vector<Matrix3<S>> relative_rotation;

  /// √(mean over i ≥ 1 of tr Cov): the RMS angle error (rad) of the relative rotations.
  S rms_relative_angle() const {
    if (relative_rotation.size() < 2) return S(0);
    S sum = S(0);
    for (std::size_t i = 1; i < relative_rotation.size(); ++i) sum += relative_rotation[i].trace();
    return std::sqrt(sum / static_cast<S>(relative_rotation.size() - 1));
  }
};

namespace detail {

template <class S>
using DynamicMatrix = Eigen::Matrix<S, Eigen::Dynamic, Eigen::Dynamic>;

/// Where sensor i's parameters start in θ = [g₀ (6), β₀ (3), then per sensor i ≥ 1:
/// vec C_i (9), β_i (3)], β = b / F: 12N − 3 unknowns in all.
inline int joint_offset(int i) { return i == 0 ? 0 : 12 * i - 3; }

/// Columns of the joint outputs in Dt: [vec R_i, b_i] per sensor, [vec R̄, b̄], then the
/// rotation vector e_i per sensor.
struct JointColumns {
  int n;  ///< sensors

  int sensor(int i) const { return 12 * i; }
  int unified() const { return 12 * n; }
  int rotation(int i) const { return 12 * n + 12 + 3 * i; }
  int count() const { return 12 * n + 12 + 3 * n; }
};

/// The joint model in the gauge where C₀ is symmetric (C₀ = G₀ Q₀ → C_i' = C_i Q₀ᵀ,
/// u' = Q₀ u), with what the stages of joint_crlb share.
template <class S>
struct JointFrame {
  Matrix3<S> G0_inv;
  Matrix3<S> Q0;
  std::vector<Matrix3<S>> C;    ///< C_i' (C₀' = G₀)
  std::vector<Matrix3<S>> T;    ///< nominal mountings T_i (identity when none are given)
  std::vector<Vector3<S>> u;    ///< unit directions u_k'
  std::vector<S> w;             ///< 1/σ_i²
  std::array<Matrix3<S>, 6> E;  ///< symmetric_basis, ∂G₀/∂g_j

  int n() const { return static_cast<int>(C.size()); }
  const Matrix3<S>& C_at(int i) const { return C[static_cast<std::size_t>(i)]; }
  const Matrix3<S>& T_at(int i) const { return T[static_cast<std::size_t>(i)]; }
  S w_at(int i) const { return w[static_cast<std::size_t>(i)]; }
};

/// The refusals of joint_crlb that need no computation: sizes, F and the σ_i.
template <class S>
bool joint_inputs_valid(const std::vector<Matrix3<S>>& C, const std::vector<S>& sigma, S field_norm,
                        const std::vector<Matrix3<S>>& nominal_mounting) {
  if (C.empty() || sigma.size() != C.size()) return false;
  if (!nominal_mounting.empty() && nominal_mounting.size() != C.size()) return false;
  if (!(std::isfinite(field_norm) && field_norm > S(0))) return false;
  for (S s : sigma)
    if (!(std::isfinite(s) && s > S(0))) return false;
  return true;
}

/// Moves the model to the gauge C₀ = G₀ (fixing the rotation the data cannot see). Empty
/// for a singular C_i, a zero or non-finite direction, or fewer than 12 directions.
template <class S, class Range>
std::optional<JointFrame<S>> joint_frame(const std::vector<Matrix3<S>>& C,
                                         const std::vector<S>& sigma, const Range& directions,
                                         const std::vector<Matrix3<S>>& nominal_mounting) {
  const auto gauge = symmetric_gauge_fix(C[0]);
  if (!gauge) return std::nullopt;
  JointFrame<S> f;
  f.G0_inv = gauge->G_inv;
  f.Q0 = gauge->Q;
  f.C.resize(C.size());
  for (std::size_t i = 0; i < C.size(); ++i) {
    if (!symmetric_gauge(C[i])) return std::nullopt;  // singular
    f.C[i] = C[i] * f.Q0.transpose();
  }
  f.C[0] = gauge->G;
  f.T = nominal_mounting.empty() ? std::vector<Matrix3<S>>(C.size(), Matrix3<S>::Identity())
                                 : nominal_mounting;
  for (const auto& d : directions) {
    const auto u = gauge_direction(f.Q0, d);
    if (!u) return std::nullopt;
    f.u.push_back(*u);
  }
  if (f.u.size() < 12) return std::nullopt;
  f.w.resize(C.size());
  for (std::size_t i = 0; i < C.size(); ++i) f.w[i] = S(1) / (sigma[i] * sigma[i]);
  for (int j = 0; j < 6; ++j) f.E[static_cast<std::size_t>(j)] = symmetric_basis<S>(j);
  return f;
}

/// Sensor 0's Jacobian ∂(G₀u + β₀)/∂(g₀, β₀) = [E_j u (j < 6), I₃] at direction u.
template <class S>
Eigen::Matrix<S, 3, 9> symmetric_sensor_jacobian(const std::array<Matrix3<S>, 6>& E,
                                                 const Vector3<S>& u) {
  Eigen::Matrix<S, 3, 9> J0;
  for (int j = 0; j < 6; ++j) J0.col(j) = E[static_cast<std::size_t>(j)] * u;
  J0.template rightCols<3>().setIdentity();
  return J0;
}

/// ū = [u; 1]: sensor i ≥ 1 has J̃_i = ūᵀ ⊗ I₃.
template <class S>
Eigen::Matrix<S, 4, 1> homogeneous(const Vector3<S>& u) {
  Eigen::Matrix<S, 4, 1> ub;
  ub << u, S(1);
  return ub;
}

/// One sample's information (units of F²) between θ and its direction's tangent plane,
/// B = Σ_i w_i J̃_iᵀ K_i (written into B, p x 2), and of the direction alone,
/// W = Σ_i w_i K_iᵀ K_i (returned), with K_i = C_i P, P the tangent basis at u.
template <class S>
Eigen::Matrix<S, 2, 2> direction_coupling(const JointFrame<S>& f, const Vector3<S>& uk,
                                          DynamicMatrix<S>& B) {
  const Eigen::Matrix<S, 3, 9> J0 = symmetric_sensor_jacobian(f.E, uk);
  const Eigen::Matrix<S, 4, 1> ub = homogeneous(uk);
  const Eigen::Matrix<S, 3, 2> P = tangent_basis(uk);
  Eigen::Matrix<S, 2, 2> W = Eigen::Matrix<S, 2, 2>::Zero();
  for (int i = 0; i < f.n(); ++i) {
    const S wi = f.w_at(i);
    const Eigen::Matrix<S, 3, 2> K = f.C_at(i) * P;
    W.noalias() += wi * K.transpose() * K;
    if (i == 0) {
      B.template block<9, 2>(0, 0) = wi * J0.transpose() * K;
    } else {
      // J̃_i = ūᵀ ⊗ I₃, so J̃_iᵀ K = ū ⊗ K.
      for (int c = 0; c < 4; ++c)
        B.template block<3, 2>(joint_offset(i) + 3 * c, 0) = (wi * ub(c)) * K;
    }
  }
  return W;
}

/// Subtracts Σ_k B_k W_k⁻¹ B_kᵀ from info (lower triangle): the directions eliminated by
/// the Schur complement, as rank-2 downdates gathered 128 samples at a time (one
/// rank-256 update costs far less than 128 rank-2 ones). False if some W_k is singular.
template <class S>
bool eliminate_directions(const JointFrame<S>& f, DynamicMatrix<S>& info) {
  using MatX = DynamicMatrix<S>;
  constexpr int chunk = 128;
  MatX Z = MatX::Zero(info.rows(), 2 * chunk);
  int filled = 0;
  MatX B(info.rows(), 2);  // every row is rewritten for each sample
  for (const Vector3<S>& uk : f.u) {
    const Eigen::LLT<Eigen::Matrix<S, 2, 2>> lw(direction_coupling(f, uk, B));
    if (lw.info() != Eigen::Success) return false;
    // B W⁻¹ Bᵀ = Z Zᵀ with Zᵀ = L_W⁻¹ Bᵀ.
    Z.middleCols(2 * filled, 2) = lw.matrixL().solve(B.transpose()).transpose();
    if (++filled == chunk) {
      info.template selfadjointView<Eigen::Lower>().rankUpdate(Z, S(-1));
      filled = 0;
    }
  }
  if (filled > 0)
    info.template selfadjointView<Eigen::Lower>().rankUpdate(Z.leftCols(2 * filled), S(-1));
  return true;
}

/// Adds the block-diagonal part Σ_k w_i J̃_iᵀ J̃_i (units of F²): sensor 0's over (g₀, β₀),
/// and (Σ_k ū ūᵀ) ⊗ w_i I₃ for every other sensor.
template <class S>
void add_parameter_information(const JointFrame<S>& f, DynamicMatrix<S>& info) {
  Matrix9<S> A0 = Matrix9<S>::Zero();
  Eigen::Matrix<S, 4, 4> moments = Eigen::Matrix<S, 4, 4>::Zero();  // Σ ū ūᵀ
  for (const Vector3<S>& uk : f.u) {
    const Eigen::Matrix<S, 3, 9> J0 = symmetric_sensor_jacobian(f.E, uk);
    A0.noalias() += f.w_at(0) * J0.transpose() * J0;
    const Eigen::Matrix<S, 4, 1> ub = homogeneous(uk);
    moments.noalias() += ub * ub.transpose();
  }
  info.template block<9, 9>(0, 0) += A0;
  for (int i = 1; i < f.n(); ++i)
    for (int a = 0; a < 4; ++a)
      for (int c = 0; c < 4; ++c)
        info.template block<3, 3>(joint_offset(i) + 3 * a, joint_offset(i) + 3 * c) +=
            (f.w_at(i) * moments(a, c)) * Matrix3<S>::Identity();
}

/// Cholesky factor of the information of θ after the directions are eliminated, in
/// units of F²: Σ_k w_i J̃ᵀJ̃ minus Σ_k Z_k Z_kᵀ. Empty if it is not positive definite.
template <class S>
std::optional<Eigen::LLT<DynamicMatrix<S>, Eigen::Lower>> joint_information(
    const JointFrame<S>& f) {
  const int p = joint_offset(f.n());
  DynamicMatrix<S> info = DynamicMatrix<S>::Zero(p, p);
  if (!eliminate_directions(f, info)) return std::nullopt;
  add_parameter_information(f, info);
  Eigen::LLT<DynamicMatrix<S>, Eigen::Lower> llt(info);  // reads the lower triangle only
  if (llt.info() != Eigen::Success) return std::nullopt;
  return llt;
}

/// The outputs at the truth that their Jacobians need: R_i = (C_i C_iᵀ)⁻¹, C̄ and R̄, and
/// the polar factors of M_i = G₀⁻¹ C_i' = P_i H_i with K_i⁻¹ = (tr H_i·I − H_i)⁻¹.
template <class S>
struct JointOutputs {
  std::vector<Matrix3<S>> R;
  Matrix3<S> C_bar;
  Matrix3<S> R_bar;
  std::vector<Matrix3<S>> P;
  std::vector<Matrix3<S>> Kinv;
};

/// The outputs of the truth in the gauge frame; empty when C̄ is singular.
template <class S>
std::optional<JointOutputs<S>> joint_outputs(const JointFrame<S>& f) {
  const std::size_t n = f.C.size();
  JointOutputs<S> o;
  o.R.resize(n);
  for (std::size_t i = 0; i < n; ++i)
    o.R[i] = (f.C[i] * f.C[i].transpose()).llt().solve(Matrix3<S>::Identity());
  o.C_bar = Matrix3<S>::Zero();
  for (std::size_t i = 0; i < n; ++i) o.C_bar += f.T[i].transpose() * f.C[i];
  o.C_bar /= static_cast<S>(n);
  const Eigen::LLT<Matrix3<S>> lbar(o.C_bar * o.C_bar.transpose());
  if (lbar.info() != Eigen::Success) return std::nullopt;
  o.R_bar = lbar.solve(Matrix3<S>::Identity());
  o.P.resize(n);
  o.Kinv.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    const Matrix3<S> Mi = f.G0_inv * f.C[i];
    o.P[i] = polar_rotation(Mi);
    const Matrix3<S> H = symmetrized(Matrix3<S>(o.P[i].transpose() * Mi));
    o.Kinv[i] = (H.trace() * Matrix3<S>::Identity() - H).inverse();  // SPD 3x3 for H > 0
  }
  return o;
}

/// ω of a change dM of M = P H (polar): (tr H·I − H)⁻¹ vee(Pᵀ dM − dMᵀ P).
template <class S>
Vector3<S> polar_rotation_change(const Matrix3<S>& P, const Matrix3<S>& Kinv,
                                 const Matrix3<S>& dM) {
  return Kinv * vee(Matrix3<S>(P.transpose() * dM - dM.transpose() * P));
}

/// Rows of Dt for g₀: dG₀ = E_j moves R₀, R̄ and, through G₀⁻¹, every relative rotation:
/// e_i = ω_i − (I − P_iᵀ) ω₀.
template <class S>
void symmetric_sensor_rows(const JointFrame<S>& f, const JointOutputs<S>& o, DynamicMatrix<S>& Dt) {
  const JointColumns col{f.n()};
  const S invN = S(1) / static_cast<S>(f.n());
  for (int j = 0; j < 6; ++j) {
    const Matrix3<S>& Ej = f.E[static_cast<std::size_t>(j)];
    Dt.row(j).segment(col.sensor(0), 9) = d_vec_R(o.R[0], f.C[0], Ej).transpose();
    Dt.row(j).segment(col.unified(), 9) =
        d_vec_R(o.R_bar, o.C_bar, Matrix3<S>(invN * f.T[0].transpose() * Ej)).transpose();
    const Vector3<S> w0 = S(0.5) * vee(Matrix3<S>(f.G0_inv * Ej - Ej * f.G0_inv));
    for (int i = 1; i < f.n(); ++i) {
      const std::size_t si = static_cast<std::size_t>(i);
      const Matrix3<S> dM = -f.G0_inv * Ej * (f.G0_inv * f.C[si]);
      const Vector3<S> wi = polar_rotation_change(o.P[si], o.Kinv[si], dM);
      Dt.row(j).segment(col.rotation(i), 3) =
          (wi - (Matrix3<S>::Identity() - o.P[si].transpose()) * w0).transpose();
    }
  }
}

/// Rows of Dt for every β_i (b_i = F β_i, b̄ = (1/N) Σ T_iᵀ b_i) and for vec C_i, i ≥ 1.
template <class S>
void full_sensor_rows(const JointFrame<S>& f, const JointOutputs<S>& o, S field_norm,
                      DynamicMatrix<S>& Dt) {
  const JointColumns col{f.n()};
  const S invN = S(1) / static_cast<S>(f.n());
  for (int i = 0; i < f.n(); ++i) {
    const std::size_t si = static_cast<std::size_t>(i);
    const int rb = joint_offset(i) + (i == 0 ? 6 : 9);
    Dt.block(rb, col.sensor(i) + 9, 3, 3) = field_norm * Matrix3<S>::Identity();
    Dt.block(rb, col.unified() + 9, 3, 3) = (field_norm * invN) * f.T[si];
    if (i == 0) continue;
    for (int c = 0; c < 3; ++c)
      for (int r = 0; r < 3; ++r) {
        const int row = joint_offset(i) + 3 * c + r;  // vec C_i, column-major
        Matrix3<S> dC = Matrix3<S>::Zero();
        dC(r, c) = S(1);
        Dt.row(row).segment(col.sensor(i), 9) = d_vec_R(o.R[si], f.C[si], dC).transpose();
        Dt.row(row).segment(col.unified(), 9) =
            d_vec_R(o.R_bar, o.C_bar, Matrix3<S>(invN * f.T[si].transpose() * dC)).transpose();
        Dt.row(row).segment(col.rotation(i), 3) =
            polar_rotation_change(o.P[si], o.Kinv[si], Matrix3<S>(f.G0_inv * dC)).transpose();
      }
  }
}

/// Jacobians of the outputs with respect to θ, as the columns of Dt (p x JointColumns::count).
template <class S>
DynamicMatrix<S> joint_output_jacobian(const JointFrame<S>& f, const JointOutputs<S>& o,
                                       S field_norm) {
  DynamicMatrix<S> Dt = DynamicMatrix<S>::Zero(joint_offset(f.n()), JointColumns{f.n()}.count());
  symmetric_sensor_rows(f, o, Dt);
  full_sensor_rows(f, o, field_norm, Dt);
  return Dt;
}

/// Cov = F⁻² Dtᵀ info⁻¹ Dt = F⁻² Xᵀ X, X = L⁻¹ Dt; only the diagonal blocks are kept.
template <class S>
JointCovariance<S> joint_covariance(const Eigen::LLT<DynamicMatrix<S>, Eigen::Lower>& llt,
                                    const DynamicMatrix<S>& Dt, const JointFrame<S>& f,
                                    S field_norm) {
  using MatX = DynamicMatrix<S>;
  const JointColumns col{f.n()};
  const MatX X = llt.matrixL().solve(Dt);
  const S s2 = S(1) / (field_norm * field_norm);
  const auto block = [&](int c0, int n) {
    return MatX(s2 * X.middleCols(c0, n).transpose() * X.middleCols(c0, n));
  };
  JointCovariance<S> out;
  out.sensors.resize(f.C.size());
  out.relative_rotation.resize(f.C.size());
  for (int i = 0; i < f.n(); ++i) {
    const std::size_t si = static_cast<std::size_t>(i);
    out.sensors[si].covariance = block(col.sensor(i), 12);
    out.sensors[si].field_norm = field_norm;
    // e_i was built in the frame where C₀ is symmetric; in the caller's gauge it is Q₀ᵀ e_i.
    out.relative_rotation[si] =
        i == 0 ? Matrix3<S>::Zero()
               : Matrix3<S>(f.Q0.transpose() * block(col.rotation(i), 3) * f.Q0);
  }
  out.unified.covariance = block(col.unified(), 12);
  out.unified.field_norm = field_norm;
  return out;
}

}  // namespace detail

/// Cramér-Rao bounds for the joint array model: N sensors see the same directions,
///   m̃_ik = C_i F u_k + b_i + η_ik,   η_ik ~ N(0, σ_i² I)   (eqs. 5, 8),
/// C_i full (mounting rotation included, any common gauge). The common gauge (C_i → C_i Qᵀ,
/// u → Q u) is fixed by making C₀ symmetric; every quantity returned is gauge invariant:
///  - (R_i, b_i) of each sensor, R_i = (C_i C_iᵀ)⁻¹;
///  - the unified (R̄, b̄), C̄ = (1/N) Σ T_iᵀ C_i, b̄ = (1/N) Σ T_iᵀ b_i with the nominal
///    mountings T_i (`nominal_mounting`, empty for identity), as SensorArray averages;
///  - the relative rotation P̂_i = polar(Ĉ₀⁻¹Ĉ_i), compared with the truth after aligning
///    the gauge by Q̂ = polar(C₀⁻¹Ĉ₀): error rotation (Q̂ᵀ P_i Q̂)ᵀ P̂_i. To first order its
///    rotation vector is e_i = ω_i − (I − P_iᵀ) ω₀, where P̂_i = P_i (I + [ω_i]×) and
///    Q̂ = I + [ω₀]×; with M = P H (polar), ω = (tr H·I − H)⁻¹ vee(Pᵀ dM − dMᵀ P).
/// The rotation vectors are expressed in the frame of the C_i given (their common gauge).
/// Directions are eliminated per sample by the Schur complement (rank-2 updates).
/// Empty on a size mismatch, a σ_i or F that is not positive and finite, a singular C_i,
/// or information that is not positive definite.
template <class S, class Range>
std::optional<JointCovariance<S>> joint_crlb(const std::vector<Matrix3<S>>& C,
                                             const std::vector<S>& sigma, S field_norm,
                                             const Range& directions,
                                             const std::vector<Matrix3<S>>& nominal_mounting = {}) {
  if (!detail::joint_inputs_valid(C, sigma, field_norm, nominal_mounting)) return std::nullopt;
  const auto frame = detail::joint_frame(C, sigma, directions, nominal_mounting);
  if (!frame) return std::nullopt;
  const auto information = detail::joint_information(*frame);
  if (!information) return std::nullopt;
  const auto truth = detail::joint_outputs(*frame);
  if (!truth) return std::nullopt;
  const auto Dt = detail::joint_output_jacobian(*frame, *truth, field_norm);
  return detail::joint_covariance(*information, Dt, *frame, field_norm);
}

}  // namespace magarray
