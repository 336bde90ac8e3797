// Cramér-Rao bounds on (R, b) for the latent-direction magnetometer model (DESIGN.md §4.4).
#pragma once

#include <magarray/factorization.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include <array>
#include <cmath>
#include <cstddef>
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

/// Symmetric gauge of a full C: G = (C Cᵀ)^½ (C = G Q, Q orthogonal). Empty if C is singular.
template <class S>
std::optional<Matrix3<S>> symmetric_gauge(const Matrix3<S>& C) {
  if (!all_finite(C)) return std::nullopt;
  return symmetric_root(Matrix3<S>(C * C.transpose()));
}

}  // namespace detail

namespace detail {

/// Adds one sample's information a aᵀ (lower triangle) for direction u (unit, symmetric
/// gauge frame): a = [nᵀ E_j u (j < 6), n], n = G⁻¹u / |G⁻¹u| the ellipsoid's unit normal.
template <class S>
void add_direction_information(Matrix9<S>& info, const Matrix3<S>& G_inv, const Vector3<S>& u) {
  const Vector3<S> n = (G_inv * u).normalized();
  Vector9<S> a;
  a << n(0) * u(0), n(1) * u(1), n(2) * u(2), n(0) * u(1) + n(1) * u(0),
      n(0) * u(2) + n(2) * u(0), n(1) * u(2) + n(2) * u(1), n;
  info.template selfadjointView<Eigen::Lower>().rankUpdate(a);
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

/// Cramér-Rao covariance of (R, b) for one sensor (DESIGN.md §4.4):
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
  if (!(std::isfinite(field_norm) && field_norm > S(0))) return std::nullopt;
  if (!(std::isfinite(sigma) && sigma > S(0))) return std::nullopt;
  const auto G = detail::symmetric_gauge(C);
  if (!G) return std::nullopt;
  const Matrix3<S> G_inv = G->inverse();  // 3x3 SPD with a checked eigenvalue ratio
  // Directions in the symmetric gauge frame: u' = Q u = G⁻¹ C u.
  const Matrix3<S> Q = G_inv * C;
  Matrix9<S> info = Matrix9<S>::Zero();
  std::size_t count = 0;
  for (const auto& d : directions) {
    const Vector3<S> v(d);
    if (!detail::all_finite(v) || !(v.norm() > S(0))) return std::nullopt;
    detail::add_direction_information(info, G_inv, Vector3<S>(Q * v.normalized()));
    ++count;
  }
  if (count < 9) return std::nullopt;
  const Eigen::LLT<Matrix9<S>, Eigen::Lower> llt(info);  // reads the lower triangle only
  if (llt.info() != Eigen::Success) return std::nullopt;
  // D: ∂(vec R, b)/∂(g, β) with R = G⁻², b = F β.
  const Matrix3<S> R = G_inv * G_inv;
  Eigen::Matrix<S, 9, 12> Dt = Eigen::Matrix<S, 9, 12>::Zero();
  for (int j = 0; j < 6; ++j) {
    const Matrix3<S> E = detail::symmetric_basis<S>(j);
    const Matrix3<S> dR = -(R * E * G_inv + G_inv * E * R);
    Dt.row(j).template head<9>() = Eigen::Map<const RowVector9<S>>(dR.data());
  }
  Dt.template block<3, 3>(6, 9) = field_norm * Matrix3<S>::Identity();
  // Cov = (σ/F)² D info⁻¹ Dᵀ = (σ/F)² Xᵀ X with X = L⁻¹ Dᵀ.
  const Eigen::Matrix<S, 9, 12> X = llt.matrixL().solve(Dt);
  const S s = sigma / field_norm;
  CalibrationCovariance<S> out;
  out.covariance = (s * s) * (X.transpose() * X);
  out.field_norm = field_norm;
  if (!detail::all_finite(out.covariance)) return std::nullopt;
  return out;
}

/// Cramér-Rao covariance of the unified calibration (R̄, b̄) of an array of N sensors
/// with equal independent noise σ (eqs. 6-10): the average m̄ = C̄ m^b + b̄ + η̄ is a
/// single sensor with noise σ/√N.
template <class S, class Range>
std::optional<CalibrationCovariance<S>> crlb_unified(const Matrix3<S>& C_bar, S field_norm,
                                                     S sigma, int n_sensors,
                                                     const Range& directions) {
  if (n_sensors < 1) return std::nullopt;
  return crlb(C_bar, field_norm, sigma / std::sqrt(static_cast<S>(n_sensors)), directions);
}

/// Cramér-Rao bounds of the joint array model (DESIGN.md §4.3-4.4). Unlike the rest of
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
  using MatX = Eigen::Matrix<S, Eigen::Dynamic, Eigen::Dynamic>;
  const int N = static_cast<int>(C.size());
  if (N < 1 || sigma.size() != C.size()) return std::nullopt;
  if (!nominal_mounting.empty() && nominal_mounting.size() != C.size()) return std::nullopt;
  if (!(std::isfinite(field_norm) && field_norm > S(0))) return std::nullopt;
  for (S s : sigma)
    if (!(std::isfinite(s) && s > S(0))) return std::nullopt;
  const auto T = [&](int i) -> Matrix3<S> {
    return nominal_mounting.empty() ? Matrix3<S>::Identity()
                                    : nominal_mounting[static_cast<std::size_t>(i)];
  };

  // Gauge: C₀ = G₀ Q₀ → C_i' = C_i Q₀ᵀ, u' = Q₀ u, so that C₀' = G₀ is symmetric.
  const auto G0 = detail::symmetric_gauge(C[0]);
  if (!G0) return std::nullopt;
  const Matrix3<S> G0_inv = G0->inverse();
  const Matrix3<S> Q0 = G0_inv * C[0];
  std::vector<Matrix3<S>> Cg(C.size());
  for (int i = 0; i < N; ++i) {
    if (!detail::symmetric_gauge(C[static_cast<std::size_t>(i)])) return std::nullopt;  // singular
    Cg[static_cast<std::size_t>(i)] = C[static_cast<std::size_t>(i)] * Q0.transpose();
  }
  Cg[0] = *G0;
  std::vector<Vector3<S>> u;
  for (const auto& d : directions) {
    const Vector3<S> v(d);
    if (!detail::all_finite(v) || !(v.norm() > S(0))) return std::nullopt;
    u.push_back(Q0 * v.normalized());
  }
  if (u.size() < 12) return std::nullopt;

  // θ = [g₀ (6), β₀ (3), then per sensor i ≥ 1: vec C_i (9), β_i (3)], β = b / F.
  const int p = 12 * N - 3;
  const auto offset = [](int i) { return i == 0 ? 0 : 12 * i - 3; };
  std::vector<S> w(C.size());
  for (std::size_t i = 0; i < C.size(); ++i) w[i] = S(1) / (sigma[i] * sigma[i]);

  // Information in units of F²: block diagonal part Σ_k w_i J̃ᵀJ̃ minus Σ_k Z_k Z_kᵀ.
  MatX info = MatX::Zero(p, p);
  Eigen::Matrix<S, 9, 9> A0 = Eigen::Matrix<S, 9, 9>::Zero();
  Eigen::Matrix<S, 4, 4> moments = Eigen::Matrix<S, 4, 4>::Zero();  // Σ ū ūᵀ, ū = [u; 1]
  constexpr int chunk = 128;
  MatX Z = MatX::Zero(p, 2 * chunk);
  int filled = 0;
  std::array<Matrix3<S>, 6> E;
  for (int j = 0; j < 6; ++j) E[static_cast<std::size_t>(j)] = detail::symmetric_basis<S>(j);
  MatX B(p, 2);  // every row is rewritten for each sample
  for (const Vector3<S>& uk : u) {
    Eigen::Matrix<S, 3, 9> J0;
    for (int j = 0; j < 6; ++j) J0.col(j) = E[static_cast<std::size_t>(j)] * uk;
    J0.template rightCols<3>().setIdentity();
    A0.noalias() += w[0] * J0.transpose() * J0;
    Eigen::Matrix<S, 4, 1> ub;
    ub << uk, S(1);
    moments.noalias() += ub * ub.transpose();
    const Eigen::Matrix<S, 3, 2> P = detail::tangent_basis(uk);
    Eigen::Matrix<S, 2, 2> W = Eigen::Matrix<S, 2, 2>::Zero();
    for (int i = 0; i < N; ++i) {
      const S wi = w[static_cast<std::size_t>(i)];
      const Eigen::Matrix<S, 3, 2> K = Cg[static_cast<std::size_t>(i)] * P;
      W.noalias() += wi * K.transpose() * K;
      if (i == 0) {
        B.template block<9, 2>(0, 0) = wi * J0.transpose() * K;
      } else {
        // J̃_i = ūᵀ ⊗ I₃, so J̃_iᵀ K = ū ⊗ K.
        for (int c = 0; c < 4; ++c) B.template block<3, 2>(offset(i) + 3 * c, 0) = (wi * ub(c)) * K;
      }
    }
    const Eigen::LLT<Eigen::Matrix<S, 2, 2>> lw(W);
    if (lw.info() != Eigen::Success) return std::nullopt;
    // B W⁻¹ Bᵀ = Z Zᵀ with Zᵀ = L_W⁻¹ Bᵀ.
    Z.middleCols(2 * filled, 2) = lw.matrixL().solve(B.transpose()).transpose();
    if (++filled == chunk) {
      info.template selfadjointView<Eigen::Lower>().rankUpdate(Z, S(-1));
      filled = 0;
    }
  }
  if (filled > 0)
    info.template selfadjointView<Eigen::Lower>().rankUpdate(Z.leftCols(2 * filled), S(-1));
  // Add the block-diagonal part.
  info.template block<9, 9>(0, 0) += A0;
  for (int i = 1; i < N; ++i) {
    const S wi = w[static_cast<std::size_t>(i)];
    for (int a = 0; a < 4; ++a)
      for (int c = 0; c < 4; ++c)
        info.template block<3, 3>(offset(i) + 3 * a, offset(i) + 3 * c) +=
            (wi * moments(a, c)) * Matrix3<S>::Identity();
  }
  const Eigen::LLT<MatX, Eigen::Lower> llt(info);  // reads the lower triangle only
  if (llt.info() != Eigen::Success) return std::nullopt;

  // Jacobians of the outputs, as columns of Dt (p x q).
  const int q = 12 * N + 12 + 3 * N;
  MatX Dt = MatX::Zero(p, q);
  const auto col_sensor = [](int i) { return 12 * i; };
  const int col_unified = 12 * N;
  const auto col_rot = [N](int i) { return 12 * N + 12 + 3 * i; };
  std::vector<Matrix3<S>> R(C.size());
  for (std::size_t i = 0; i < C.size(); ++i)
    R[i] = (Cg[i] * Cg[i].transpose()).llt().solve(Matrix3<S>::Identity());
  Matrix3<S> C_bar = Matrix3<S>::Zero();
  for (int i = 0; i < N; ++i) C_bar += T(i).transpose() * Cg[static_cast<std::size_t>(i)];
  C_bar /= static_cast<S>(N);
  const Eigen::LLT<Matrix3<S>> lbar(C_bar * C_bar.transpose());
  if (lbar.info() != Eigen::Success) return std::nullopt;
  const Matrix3<S> R_bar = lbar.solve(Matrix3<S>::Identity());
  // Relative rotations of the truth: M_i = G₀⁻¹ C_i' = P_i H_i.
  std::vector<Matrix3<S>> Prel(C.size()), Kinv(C.size());
  for (std::size_t i = 0; i < C.size(); ++i) {
    const Matrix3<S> Mi = G0_inv * Cg[i];
    Prel[i] = polar_rotation(Mi);
    Matrix3<S> H = Prel[i].transpose() * Mi;
    H = S(0.5) * (H + H.transpose());
    Kinv[i] = (H.trace() * Matrix3<S>::Identity() - H).inverse();  // SPD 3x3 for H > 0
  }
  const S invN = S(1) / static_cast<S>(N);
  // Sensor 0: dG₀ = E_j.
  for (int j = 0; j < 6; ++j) {
    const Matrix3<S>& Ej = E[static_cast<std::size_t>(j)];
    Dt.row(j).segment(col_sensor(0), 9) = detail::d_vec_R(R[0], Cg[0], Ej).transpose();
    Dt.row(j).segment(col_unified, 9) =
        detail::d_vec_R(R_bar, C_bar, Matrix3<S>(invN * T(0).transpose() * Ej)).transpose();
    const Vector3<S> w0 = S(0.5) * detail::vee(Matrix3<S>(G0_inv * Ej - Ej * G0_inv));
    for (int i = 1; i < N; ++i) {
      const std::size_t si = static_cast<std::size_t>(i);
      const Matrix3<S> dM = -G0_inv * Ej * (G0_inv * Cg[si]);
      const Vector3<S> wi =
          Kinv[si] * detail::vee(Matrix3<S>(Prel[si].transpose() * dM - dM.transpose() * Prel[si]));
      Dt.row(j).segment(col_rot(i), 3) =
          (wi - (Matrix3<S>::Identity() - Prel[si].transpose()) * w0).transpose();
    }
  }
  for (int i = 0; i < N; ++i) {
    const std::size_t si = static_cast<std::size_t>(i);
    // β_i: b_i = F β_i, b̄ = (1/N) Σ T_iᵀ b_i.
    const int rb = offset(i) + (i == 0 ? 6 : 9);
    Dt.block(rb, col_sensor(i) + 9, 3, 3) = field_norm * Matrix3<S>::Identity();
    Dt.block(rb, col_unified + 9, 3, 3) = (field_norm * invN) * T(i);
    if (i == 0) continue;
    for (int c = 0; c < 3; ++c)
      for (int r = 0; r < 3; ++r) {
        const int row = offset(i) + 3 * c + r;  // vec C_i, column-major
        Matrix3<S> dC = Matrix3<S>::Zero();
        dC(r, c) = S(1);
        Dt.row(row).segment(col_sensor(i), 9) = detail::d_vec_R(R[si], Cg[si], dC).transpose();
        Dt.row(row).segment(col_unified, 9) =
            detail::d_vec_R(R_bar, C_bar, Matrix3<S>(invN * T(i).transpose() * dC)).transpose();
        const Matrix3<S> dM = G0_inv * dC;
        Dt.row(row).segment(col_rot(i), 3) =
            (Kinv[si] * detail::vee(Matrix3<S>(Prel[si].transpose() * dM - dM.transpose() * Prel[si])))
                .transpose();
      }
  }
  // Cov = F⁻² Dtᵀ info⁻¹ Dt = F⁻² Xᵀ X, X = L⁻¹ Dt; only the diagonal blocks are kept.
  const MatX X = llt.matrixL().solve(Dt);
  const S s2 = S(1) / (field_norm * field_norm);
  const auto block = [&](int c0, int n) { return MatX(s2 * X.middleCols(c0, n).transpose() * X.middleCols(c0, n)); };
  JointCovariance<S> out;
  out.sensors.resize(C.size());
  out.relative_rotation.resize(C.size());
  for (int i = 0; i < N; ++i) {
    const std::size_t si = static_cast<std::size_t>(i);
    out.sensors[si].covariance = block(col_sensor(i), 12);
    out.sensors[si].field_norm = field_norm;
    // e_i was built in the frame where C₀ is symmetric; in the caller's gauge it is Q₀ᵀ e_i.
    out.relative_rotation[si] =
        i == 0 ? Matrix3<S>::Zero()
               : Matrix3<S>(Q0.transpose() * block(col_rot(i), 3) * Q0);
  }
  out.unified.covariance = block(col_unified, 12);
  out.unified.field_norm = field_norm;
  return out;
}

}  // namespace magarray
