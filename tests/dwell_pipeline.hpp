// The dwell simulation run through the streaming pipeline: rest detection, both ellipsoids by
// the consistent estimator, the alignment from the calibrated pairs (shared by the tests).
#pragma once

#include <magarray/alignment.hpp>
#include <magarray/consistent.hpp>
#include <magarray/sim/dwells.hpp>
#include <magarray/static_detector.hpp>

#include <gtest/gtest.h>

#include <cstdint>
#include <optional>
#include <vector>

namespace magarray::test {

inline std::vector<sim::DwellSample> run_of(const sim::DwellParams& p, sim::DwellTruth& truth) {
  sim::DwellScenario sc(p);
  truth = sc.truth();
  std::vector<sim::DwellSample> out;
  sim::DwellSample s;
  while (sc.next(s)) out.push_back(s);
  return out;
}

/// The samples the detector calls at rest (each the centre of a window at rest).
inline std::vector<bool> detect(const std::vector<sim::DwellSample>& run) {
  StaticDetector<double> det;
  std::vector<bool> rest(run.size(), false);
  for (const auto& s : run) {
    EXPECT_EQ(det.add(s.accel), Status::ok);
    if (det.at_rest()) rest[det.centre()] = true;
  }
  return rest;
}

struct Pipeline {
  Calibration<double> mag, accel;
  Alignment<double> alignment;
  std::uint64_t static_pairs = 0;
};

/// Magnetometer: the consistent estimator on every sample. Accelerometer: the consistent
/// estimator with F = 1 g on the samples at rest, unless `accel` is given. Alignment: from
/// the calibrated pairs at rest. The first refusal, or ok.
inline Status calibrate(const std::vector<sim::DwellSample>& run, const std::vector<bool>& rest,
                        double F, const std::optional<Calibration<double>>& accel, Pipeline& out) {
  ConsistentEstimator<double>::Options om, oa;
  om.field_norm = F;
  oa.field_norm = 1.0;
  ConsistentEstimator<double> em(om), ea(oa);
  for (std::size_t k = 0; k < run.size(); ++k) {
    if (const Status st = em.add(run[k].mag); st != Status::ok) return st;
    if (rest[k])
      if (const Status st = ea.add(run[k].accel); st != Status::ok) return st;
  }
  ConsistentEstimator<double>::Summary sm, sa;
  if (const Status st = em.solve(sm); st != Status::ok) return st;
  out.mag = sm.calibration;
  if (accel) {
    out.accel = *accel;
  } else {
    if (const Status st = ea.solve(sa); st != Status::ok) return st;
    out.accel = sa.calibration;
  }
  AlignmentEstimator<double> al;
  for (std::size_t k = 0; k < run.size(); ++k)
    if (rest[k])
      if (const Status st = al.add(out.mag.apply(run[k].mag), out.accel.apply(run[k].accel));
          st != Status::ok)
        return st;
  AlignmentSummary<double> s;
  if (const Status st = al.solve(s); st != Status::ok) return st;
  out.alignment = s.alignment;
  out.static_pairs = al.count();
  return Status::ok;
}

}  // namespace magarray::test
