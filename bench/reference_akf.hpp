// A deliberately plain AKF (eqs. 20-24): the fixed-size Eigen transcription a user would write.
// It is the speed yardstick for magarray::AdaptiveKalmanFilter: no preconditioning,
// no symmetrization, no checks. It is not robust and is not part of the library.
#pragma once

#include <magarray/ellipsoid.hpp>

namespace magarray::bench {

template <class S>
class ReferenceAkf {
 public:
  ReferenceAkf(S p0 = S(1e4), S lambda0 = S(1)) : lambda_(lambda0) {
    x_.setZero();
    P_ = Matrix9<S>::Identity() * p0;
  }

  void update(const Vector3<S>& m) {
    const RowVector9<S> h = regressor(m);
    const S e = target(m) - h.dot(x_.transpose());     // (20)
    ++k_;
    lambda_ += (e * e - lambda_) / static_cast<S>(k_);  // (21)
    const Vector9<S> Ph = P_ * h.transpose();
    const S s = h.dot(Ph.transpose()) + lambda_;
    const Vector9<S> K = Ph / s;                        // (22)
    x_ += K * e;                                        // (23)
    P_ -= K * s * K.transpose();                        // (24)
  }

  const Vector9<S>& x() const { return x_; }

 private:
  Vector9<S> x_;
  Matrix9<S> P_;
  S lambda_;
  long k_ = 0;
};

}  // namespace magarray::bench
