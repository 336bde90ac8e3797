// The heading pipeline on real recordings of a magnetometer beside an accelerometer: fit on
// the first half, score on the second. data/ckexplorer-accmag ships with the repository;
// sunsided-hmc5883l (EUPL-1.2) is read from ../shared/data/real beside the checkout, never
// copied: the test is skipped without it, and fails without it under CI=true.
#include <magarray/alignment.hpp>
#include <magarray/consistent.hpp>
#include <magarray/static_detector.hpp>

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace magarray {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;

/// Rows of numbers of a CSV file with one header line; empty when the file cannot be read.
std::vector<std::vector<double>> read_rows(const std::string& path) {
  std::vector<std::vector<double>> rows;
  std::ifstream in(path);
  std::string line;
  if (!std::getline(in, line)) return rows;
  while (std::getline(in, line)) {
    std::vector<double> row;
    std::stringstream ss(line);
    std::string cell;
    while (std::getline(ss, cell, ',')) row.push_back(std::stod(cell));
    rows.push_back(row);
  }
  return rows;
}

struct Pair {
  Eigen::Vector3d m, a;
};

double std_of(const std::vector<double>& v) {
  double mean = 0;
  for (double x : v) mean += x / static_cast<double>(v.size());
  double s = 0;
  for (double x : v) s += (x - mean) * (x - mean);
  return std::sqrt(s / static_cast<double>(v.size() - 1));
}

/// The pairs at rest (each the centre of a window at rest).
std::vector<bool> at_rest(const std::vector<Pair>& pairs, std::size_t from, std::size_t to) {
  // Both recordings turn by hand without a pause: no 25-sample window holds still (the
  // quietest 1% turn by 0.8° to 1.4° RMS). Turning alone does not break (A1) when both
  // sensors are read together, motion acceleration does: the direction check is off (an RMS
  // angle never exceeds √2) and |a| may spread by 3% (the recordings' median window spreads
  // by 3.1% and 3.3%: these parts are noisy, 10–20 mg).
  StaticOptions<double> o;
  o.max_norm_spread = 0.03;
  o.max_direction_rms = 2;
  StaticDetector<double> det(o);
  std::vector<bool> rest(pairs.size(), false);
  for (std::size_t k = from; k < to; ++k) {
    EXPECT_EQ(det.add(pairs[k].a), Status::ok);
    if (det.at_rest()) rest[from + det.centre()] = true;
  }
  return rest;
}

struct Figures {
  double cos_std_mag_only = 0, cos_std_accel = 0, cos_std_aligned = 0, angle_deg = 0, dip_deg = 0,
         dip_std_deg = 0;
  std::uint64_t fit_pairs = 0, score_pairs = 0;
};

/// Fits on the first half, scores on the second: the spread of cos(field, gravity) over the
/// second half's pairs at rest, with the magnetometer-only calibration (the raw accelerometer)
/// and with both calibrations and the alignment.
Figures evaluate(const std::vector<Pair>& pairs) {
  Figures f;
  const std::size_t half = pairs.size() / 2;
  const auto rest = at_rest(pairs, 0, half);
  double F = 0;
  for (std::size_t k = 0; k < half; ++k) F += pairs[k].m.norm() / static_cast<double>(half);
  ConsistentEstimator<double>::Options om, oa;
  om.field_norm = F;  // directions are all that matter here
  oa.field_norm = 1;  // g
  ConsistentEstimator<double> em(om), ea(oa);
  for (std::size_t k = 0; k < half; ++k) {
    EXPECT_EQ(em.add(pairs[k].m), Status::ok);
    if (rest[k]) {
      EXPECT_EQ(ea.add(pairs[k].a), Status::ok);
    }
  }
  const auto cm = em.calibration(), ca = ea.calibration();
  EXPECT_TRUE(cm && ca) << ea.count() << " accelerometer samples at rest";
  if (!cm || !ca) return f;
  AlignmentEstimator<double> al;
  for (std::size_t k = 0; k < half; ++k)
    if (rest[k]) {
      EXPECT_EQ(al.add(cm->apply(pairs[k].m), ca->apply(pairs[k].a)), Status::ok);
    }
  AlignmentSummary<double> s;
  EXPECT_EQ(al.solve(s), Status::ok);
  if (s.status != Status::ok) return f;
  f.fit_pairs = al.count();
  f.angle_deg = s.alignment.angle() / kDeg;
  f.dip_deg = s.alignment.dip / kDeg;
  f.dip_std_deg = s.alignment.dip_std() / kDeg;
  const auto score = at_rest(pairs, half, pairs.size());
  std::vector<double> plain, accel, aligned;
  for (std::size_t k = half; k < pairs.size(); ++k) {
    if (!score[k]) continue;
    const Eigen::Vector3d m = cm->apply(pairs[k].m).normalized();
    plain.push_back(m.dot(pairs[k].a.normalized()));
    accel.push_back(m.dot(ca->apply(pairs[k].a).normalized()));
    aligned.push_back(s.alignment.apply(m).dot(ca->apply(pairs[k].a).normalized()));
  }
  f.score_pairs = aligned.size();
  if (aligned.size() < 10) return f;
  f.cos_std_mag_only = std_of(plain);
  f.cos_std_accel = std_of(accel);
  f.cos_std_aligned = std_of(aligned);
  return f;
}

void report(const char* name, const Figures& f) {
  std::printf(
      "%s: cos(field, gravity) std on the second half: magnetometer-only %.5f, "
      "both calibrated %.5f, and aligned %.5f; alignment angle %.3f deg, dip %.3f deg (1 sigma %.3f); pairs at rest "
      "%llu (fit), %llu (score)\n",
      name, f.cos_std_mag_only, f.cos_std_accel, f.cos_std_aligned, f.angle_deg, f.dip_deg,
      f.dip_std_deg, static_cast<unsigned long long>(f.fit_pairs),
      static_cast<unsigned long long>(f.score_pairs));
}

TEST(RealAlignment, CkExplorer) {
  const auto rows =
      read_rows(std::string(MAGARRAY_DATA_DIR) + "/ckexplorer-accmag/acc_mag_log.csv");
  ASSERT_EQ(rows.size(), 12000u);
  std::vector<Pair> pairs;
  for (const auto& r : rows)
    pairs.push_back({Eigen::Vector3d(r[3], r[4], r[5]), Eigen::Vector3d(r[0], r[1], r[2])});
  const Figures f = evaluate(pairs);
  report("ckexplorer-accmag", f);
  EXPECT_GT(f.score_pairs, 100u);
  EXPECT_LT(f.cos_std_aligned, f.cos_std_mag_only);
  EXPECT_LT(f.cos_std_aligned, f.cos_std_accel);
}

TEST(RealAlignment, SunsidedHmc5883l) {
  const std::filesystem::path dir = MAGARRAY_SHARED_REAL_DIR "/sunsided-hmc5883l";
  if (!std::filesystem::exists(dir)) {
    const char* ci = std::getenv("CI");
    if (ci && std::string(ci) == "true") FAIL() << dir << " is missing (CI=true)";
    GTEST_SKIP() << dir << " not found: the EUPL-1.2 recording is read from ../shared only";
  }
  const auto mag = read_rows((dir / "derived_hmc5883l_compass.csv").string());
  const auto acc = read_rows((dir / "derived_mpu6050_accelerometer.csv").string());
  ASSERT_GT(mag.size(), 1000u);
  ASSERT_GT(acc.size(), 1000u);
  // Each magnetometer sample with the accelerometer interpolated linearly to its time.
  std::vector<Pair> pairs;
  std::size_t j = 0;
  for (const auto& r : mag) {
    const double t = r[0];
    while (j + 1 < acc.size() && acc[j + 1][0] < t) ++j;
    if (j + 1 >= acc.size() || acc[j][0] > t) continue;
    const double w = (t - acc[j][0]) / (acc[j + 1][0] - acc[j][0]);
    const Eigen::Vector3d a0(acc[j][1], acc[j][2], acc[j][3]),
        a1(acc[j + 1][1], acc[j + 1][2], acc[j + 1][3]);
    pairs.push_back({Eigen::Vector3d(r[1], r[2], r[3]), (1 - w) * a0 + w * a1});
  }
  const Figures f = evaluate(pairs);
  report("sunsided-hmc5883l", f);
  EXPECT_GT(f.score_pairs, 100u);
  EXPECT_LT(f.cos_std_aligned, f.cos_std_mag_only);
  EXPECT_LT(f.cos_std_aligned, f.cos_std_accel);
}

}  // namespace
}  // namespace magarray
