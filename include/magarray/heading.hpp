// Tilt-compensated heading of the board's forward axis, with its 1σ (docs/design.md §4.7).
#pragma once

#include <magarray/alignment.hpp>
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
  if (!detail::all_finite(a) || !detail::all_finite(m) || !detail::all_finite(R) ||
      !std::isfinite(declination))
    return Status::non_finite_sample;
  // Each vector divided by its largest |component| first: any scale, subnormal or near the
  // largest, then normalizes without overflow or loss (the covariances scale alike).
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
  // Through the normalizations of the scaled vectors: du/das = (I − u uᵀ)/|as| (and as = a/ba:
  // Cov(as) = Cov(a)/ba²); dw/dms = R (I − m̂ m̂ᵀ)/|ms|; and the alignment's error,
  // w → exp([φ]×) w ≈ w − [w]× φ.
  const Vector3<S> g_a = (g_u - u * u.dot(g_u)) / na;
  const Vector3<S> Rt_gw = R.transpose() * g_w;
  const Vector3<S> g_m = (Rt_gw - mh * mh.dot(Rt_gw)) / nm;
  const Vector3<S> g_phi = w.cross(g_w);
  const Matrix3<S> cov_a = uncertainty.accel / ba / ba, cov_m = uncertainty.mag / bm / bm;
  const S var = g_a.dot(cov_a * g_a) + g_m.dot(cov_m * g_m) +
                g_phi.dot(uncertainty.rotation * g_phi) + uncertainty.declination;
  // A variance beyond the scalar's range: a covariance far larger than its vector.
  if (!std::isfinite(var)) return Status::out_of_range;
  const S two_pi = S(2) * S(EIGEN_PI);
  S psi = std::atan2(y, x) + declination;
  psi = std::fmod(psi, two_pi);
  if (psi < S(0)) psi += two_pi;
  if (psi >= two_pi) psi -= two_pi;  // fmod rounding of a value just below 0
  out.heading = psi;
  out.std = std::sqrt(std::max(var, S(0)));
  return Status::ok;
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
