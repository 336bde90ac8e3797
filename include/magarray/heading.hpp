// Tilt-compensated heading of the board's forward axis, with its 1σ (docs/design.md §4.7).
#pragma once

#include <magarray/alignment.hpp>
#include <magarray/crlb.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Core>

#include <algorithm>
#include <cmath>

namespace magarray {

/// A heading and its standard deviation, radians. `heading` is the board's forward axis
/// (y of the board frame x right, y forward, z up; docs/design.md §1) measured clockwise
/// from north, in [0, 2π): magnetic north, or true north when a declination was given.
template <class S>
struct Heading {
  S heading = S(0);
  S std = S(0);
};

/// What the heading's 1σ is propagated from. Every term is optional (zero by default).
template <class S>
struct HeadingUncertainty {
  /// Covariance of the calibrated specific force a, board frame, a's units².
  Matrix3<S> accel = Matrix3<S>::Zero();
  /// Covariance of the calibrated field m, in the magnetometer's calibrated frame (before
  /// the alignment), m's units². The sensor noise through C̄⁻¹, plus the calibration's own
  /// uncertainty at this sample where known.
  Matrix3<S> mag = Matrix3<S>::Zero();
  /// Covariance of the alignment's rotation error φ (Alignment::covariance's top-left
  /// block), rad².
  Matrix3<S> rotation = Matrix3<S>::Zero();
  /// Variance of the declination, rad² (a field model's error, say).
  S declination = S(0);
};

/// The joint model's parameter covariance (alignment_crlb.hpp: θ = [g_m, β_m, g_a, β_a, φ, δ])
/// and the calibrations it is about, for a heading's 1σ that holds the calibrations' own
/// errors. The calibrated vectors given to the heading must be these calibrations':
/// m = C̄⁻¹_m (m̃ − b_m), a = C̄⁻¹_a (ã − b_a), each C̄⁻¹ a symmetric root (G⁻¹).
template <class S>
struct HeadingParameters {
  Matrix3<S> mag_Cinv = Matrix3<S>::Identity();    ///< C̄⁻¹ of the magnetometer (symmetric)
  S field_norm = S(1);                             ///< its F
  Matrix3<S> accel_Cinv = Matrix3<S>::Identity();  ///< C̄⁻¹ of the accelerometer (F = 1)
  Eigen::Matrix<S, 22, 22> covariance = Eigen::Matrix<S, 22, 22>::Zero();  ///< Cov θ
};

namespace detail {

/// The heading ψ (before the declination, unwrapped) and its gradients in a, in m
/// (magnetometer frame) and in the alignment's left error φ; see tilt_compensated_heading.
template <class S>
struct HeadingTerms {
  S psi = S(0);
  Vector3<S> g_a, g_m, g_phi;
};

template <class S>
Status heading_terms(const Vector3<S>& a, const Vector3<S>& m, const Matrix3<S>& R,
                     HeadingTerms<S>& t) {
  if (!all_finite(a) || !all_finite(m) || !all_finite(R)) return Status::non_finite_sample;
  // Each vector divided by its largest |component| first: any scale, subnormal or near the
  // largest, then normalizes without overflow or loss.
  const S ba = a.cwiseAbs().maxCoeff();
  const S bm = m.cwiseAbs().maxCoeff();
  if (!(ba > S(0) && bm > S(0))) return Status::out_of_range;
  const Vector3<S> as = a / ba, ms = m / bm;
  const S na = as.norm(), nm = ms.norm();  // in [1, √3]
  const Vector3<S> u = as / na;
  const Vector3<S> mh = ms / nm;
  const Vector3<S> w = R * mh;  // unit: the heading does not depend on |m|
  const Vector3<S> E = w.cross(u);
  const Vector3<S> N = u.cross(E);
  const S y = E(1), x = N(1);
  const S r2 = x * x + y * y;
  // The forward axis' horizontal part and the field's: both must be clear of zero. r2 is
  // |horizontal field|² · |horizontal forward|² (E, N span the horizontal plane).
  const S eps = std::is_same_v<S, float> ? S(1e-6) : S(1e-12);
  if (!(r2 > eps)) return Status::singular;
  // dψ = (x dy − y dx)/r2, with y = w·(u × e_y), x = w_y − (w·u) u_y.
  const Vector3<S> ey = Vector3<S>::UnitY();
  const Vector3<S> dy_dw = u.cross(ey), dy_du = ey.cross(w);
  const Vector3<S> dx_dw = ey - u(1) * u, dx_du = -(u(1) * w + w.dot(u) * ey);
  const Vector3<S> g_w = (x * dy_dw - y * dx_dw) / r2;
  const Vector3<S> g_u = (x * dy_du - y * dx_du) / r2;
  // Through the normalizations: du/da = (I − u uᵀ)/|a| (|a| = ba·na), dw/dm = R (I − m̂ m̂ᵀ)/|m|;
  // and the alignment's error, w → exp([φ]×) w ≈ w − [w]× φ.
  t.g_a = (g_u - u * u.dot(g_u)) / na / ba;
  const Vector3<S> Rt_gw = R.transpose() * g_w;
  t.g_m = (Rt_gw - mh * mh.dot(Rt_gw)) / nm / bm;
  t.g_phi = w.cross(g_w);
  t.psi = std::atan2(y, x);
  return Status::ok;
}

/// ψ + D in [0, 2π) and the 1σ of `var` into `out`; out_of_range for a variance beyond the
/// scalar's range (a covariance far larger than its vector).
template <class S>
Status finish_heading(S psi, S declination, S var, Heading<S>& out) {
  if (!std::isfinite(var)) return Status::out_of_range;
  const S two_pi = S(2) * S(EIGEN_PI);
  psi = std::fmod(psi + declination, two_pi);
  if (psi < S(0)) psi += two_pi;
  if (psi >= two_pi) psi -= two_pi;  // fmod rounding of a value just below 0
  out.heading = psi;
  out.std = std::sqrt(std::max(var, S(0)));
  return Status::ok;
}

/// Gradient of a calibrated vector's heading term in the symmetric parametrization
/// (g, β) of its calibration: v = G⁻¹(ṽ − F β), so ∂v/∂g_j = −G⁻¹ E_j v, ∂v/∂β = −F G⁻¹;
/// returns (∂v/∂θ)ᵀ g for the heading's gradient g in v.
template <class S>
Vector9<S> calibration_gradient(const Matrix3<S>& G_inv, S F, const Vector3<S>& v,
                                const Vector3<S>& g) {
  const Vector3<S> h = G_inv.transpose() * g;  // G⁻¹ is symmetric; kept general
  Vector9<S> out;
  for (int j = 0; j < 6; ++j) out(j) = -h.dot(symmetric_basis<S>(j) * v);
  out.template tail<3>() = -F * h;
  return out;
}

}  // namespace detail

/// The heading from one calibrated accelerometer sample a (specific force at rest: it
/// points up; board frame) and one calibrated magnetometer sample m (magnetometer frame),
/// with R the alignment (magnetometer → board frame) and D the declination (radians, east
/// of north positive; 0 for magnetic heading). With u = a/|a| and w = R m:
///   E = w × u (east, of length cos δ),  N = u × E (north),  ψ = atan2(E_y, N_y) + D.
/// No Euler angles: the result holds at any roll and pitch short of the forward axis
/// pointing straight up or down. The 1σ is first-order propagation of `uncertainty`.
/// Refused (out left untouched): non_finite_sample; out_of_range (a or m of zero length, or
/// a 1σ beyond the scalar's range); singular (the field is vertical, or the forward axis
/// is: no heading exists).
/// No heap; float and double.
template <class S>
Status tilt_compensated_heading(const Vector3<S>& a, const Vector3<S>& m, const Matrix3<S>& R,
                                S declination, const HeadingUncertainty<S>& uncertainty,
                                Heading<S>& out) {
  if (!std::isfinite(declination)) return Status::non_finite_sample;
  detail::HeadingTerms<S> t;
  if (const Status st = detail::heading_terms(a, m, R, t); st != Status::ok) return st;
  const S var = t.g_a.dot(uncertainty.accel * t.g_a) + t.g_m.dot(uncertainty.mag * t.g_m) +
                t.g_phi.dot(uncertainty.rotation * t.g_phi) + uncertainty.declination;
  return detail::finish_heading(t.psi, declination, var, out);
}

/// The same, with the calibrations' and the alignment's joint parameter covariance in the
/// 1σ (docs/design.md §4.7): var = gᵀ Cov θ g for the heading's gradient g in θ, plus the
/// sensor noise (uncertainty.accel, .mag) and the declination's variance.
/// uncertainty.rotation is not used: the parameters' φ block takes its place. Refused as
/// the other overload, and: non_finite_sample (a parameter not finite), invalid_field_norm.
template <class S>
Status tilt_compensated_heading(const Vector3<S>& a, const Vector3<S>& m, const Matrix3<S>& R,
                                S declination, const HeadingUncertainty<S>& uncertainty,
                                const HeadingParameters<S>& parameters, Heading<S>& out) {
  if (!std::isfinite(declination)) return Status::non_finite_sample;
  if (!detail::all_finite(parameters.covariance) || !detail::all_finite(parameters.mag_Cinv) ||
      !detail::all_finite(parameters.accel_Cinv) || !std::isfinite(parameters.field_norm))
    return Status::non_finite_sample;
  if (!(parameters.field_norm > S(0))) return Status::invalid_field_norm;
  detail::HeadingTerms<S> t;
  if (const Status st = detail::heading_terms(a, m, R, t); st != Status::ok) return st;
  Eigen::Matrix<S, 22, 1> g = Eigen::Matrix<S, 22, 1>::Zero();
  g.template head<9>() =
      detail::calibration_gradient<S>(parameters.mag_Cinv, parameters.field_norm, m, t.g_m);
  g.template segment<9>(9) = detail::calibration_gradient<S>(parameters.accel_Cinv, S(1), a, t.g_a);
  g.template segment<3>(18) = t.g_phi;
  const S var = t.g_a.dot(uncertainty.accel * t.g_a) + t.g_m.dot(uncertainty.mag * t.g_m) +
                g.dot(parameters.covariance * g) + uncertainty.declination;
  return detail::finish_heading(t.psi, declination, var, out);
}

/// The same with an Alignment: its rotation, and its covariance as the rotation term.
template <class S>
Status tilt_compensated_heading(const Vector3<S>& a, const Vector3<S>& m,
                                const Alignment<S>& alignment, S declination,
                                HeadingUncertainty<S> uncertainty, Heading<S>& out) {
  uncertainty.rotation = alignment.covariance.template topLeftCorner<3, 3>();
  return tilt_compensated_heading(a, m, alignment.rotation, declination, uncertainty, out);
}

}  // namespace magarray
