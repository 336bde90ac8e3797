// Invariants every calibration an estimator returns must satisfy, checked by the fuzz targets.
#pragma once

#include "fuzz_util.hpp"

#include <magarray/ellipsoid.hpp>

#include <Eigen/Eigenvalues>

#include <limits>

namespace magarray::fuzz {

/// A returned calibration is finite, carries the field norm it was asked for, has
/// R and C̄⁻¹ exactly symmetric and positive definite, and C̄⁻¹C̄⁻¹ = R to rounding
/// (C̄⁻¹ is the symmetric root, eq. 29).
template <class S>
void check_calibration(const Calibration<S>& c, S field_norm) {
  MAGARRAY_FUZZ_CHECK(c.field_norm == field_norm);
  MAGARRAY_FUZZ_CHECK(c.R.allFinite() && c.b.allFinite() && c.Cinv.allFinite());
  MAGARRAY_FUZZ_CHECK(c.R == c.R.transpose());
  MAGARRAY_FUZZ_CHECK(c.Cinv == c.Cinv.transpose());
  const Eigen::SelfAdjointEigenSolver<Matrix3<S>> er(c.R, Eigen::EigenvaluesOnly);
  MAGARRAY_FUZZ_CHECK(er.info() == Eigen::Success && er.eigenvalues()(0) > S(0));
  const Eigen::SelfAdjointEigenSolver<Matrix3<S>> ec(c.Cinv, Eigen::EigenvaluesOnly);
  MAGARRAY_FUZZ_CHECK(ec.info() == Eigen::Success && ec.eigenvalues()(0) > S(0));
  // In long double, so that the check itself cannot overflow or round.
  using L = long double;
  const Matrix3<L> Ci = c.Cinv.template cast<L>(), R = c.R.template cast<L>();
  const L tol = L(1000) * static_cast<L>(std::numeric_limits<S>::epsilon());
  MAGARRAY_FUZZ_CHECK((Ci * Ci - R).norm() <= tol * R.norm());
}

}  // namespace magarray::fuzz
