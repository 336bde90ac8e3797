// Shared helpers for magarray's tests: scalar tolerances and random SPD matrices.
#pragma once

#include <magarray/sim/random.hpp>
#include <magarray/types.hpp>

#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include <cmath>

namespace magarray::test {

using Scalars = ::testing::Types<float, double>;

/// Per-type tolerances: `rel` is the round-trip tolerance the foundation promises.
template <class S>
struct Tol;
template <>
struct Tol<float> {
  static constexpr float rel = 1e-4f;
  static constexpr float loose = 1e-3f;
};
template <>
struct Tol<double> {
  static constexpr double rel = 1e-10;
  static constexpr double loose = 1e-8;
};

/// Uniformly distributed rotation (from a normalized Gaussian quaternion).
inline Eigen::Matrix3d random_rotation(sim::NormalSampler& rng) {
  Eigen::Quaterniond q(rng(), rng(), rng(), rng());
  q.normalize();
  return q.toRotationMatrix();
}

/// Random SPD matrix with eigenvalues log-uniform in [scale, scale·cond].
inline Eigen::Matrix3d random_spd(sim::NormalSampler& rng, double cond, double scale = 1.0) {
  const Eigen::Matrix3d Q = random_rotation(rng);
  Eigen::Vector3d l;
  l(0) = 1.0;
  l(1) = cond;
  l(2) = std::pow(cond, rng.uniform());
  l *= scale;
  return Q * l.asDiagonal() * Q.transpose();
}

/// A point on the unit sphere.
inline Eigen::Vector3d random_unit(sim::NormalSampler& rng) {
  return Eigen::Vector3d(rng(), rng(), rng()).normalized();
}

template <class A, class B>
double rel_err(const A& est, const B& truth) {
  return static_cast<double>((est - truth).norm()) / static_cast<double>(truth.norm());
}

}  // namespace magarray::test
