// Quality figures and the excitation check (see quality.hpp).
#include "quality.hpp"

#include <magarray/metrics.hpp>

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace magarray::tool {

namespace {
constexpr double pi = 3.14159265358979323846;
}

CoverageMap coverage_map(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw) {
  CoverageMap map{};
  for (const auto& m : raw) {
    const Eigen::Vector3d v = cal.apply(m);
    const double n = v.norm();
    if (!(n > 0)) continue;
    const Eigen::Vector3d u = v / n;
    int band = static_cast<int>(std::floor((u.z() + 1.0) * 0.5 * coverage_bands));
    int sector = static_cast<int>(std::floor((std::atan2(u.y(), u.x()) + pi) / (2 * pi) * coverage_sectors));
    band = std::clamp(band, 0, coverage_bands - 1);
    sector = std::clamp(sector, 0, coverage_sectors - 1);
    ++map[static_cast<std::size_t>(band)][static_cast<std::size_t>(sector)];
  }
  return map;
}

double coverage(const CoverageMap& map) {
  int visited = 0;
  for (const auto& band : map)
    for (auto c : band) visited += c > 0;
  return static_cast<double>(visited) / coverage_bins;
}

double fit_condition(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw) {
  Eigen::Matrix<double, 9, 9> G = Eigen::Matrix<double, 9, 9>::Zero();
  for (const auto& m : raw) {
    const Eigen::Vector3d z = cal.apply(m) / cal.field_norm;
    const RowVector9<double> h = regressor(z);
    G.noalias() += h.transpose() * h;
  }
  if (raw.empty()) return std::numeric_limits<double>::infinity();
  G /= static_cast<double>(raw.size());
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 9, 9>> es(G, Eigen::EigenvaluesOnly);
  const double lo = es.eigenvalues()(0), hi = es.eigenvalues()(8);
  if (!(lo > 0)) return std::numeric_limits<double>::infinity();
  return hi / lo;
}

Quality compute_quality(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw,
                        const std::vector<Eigen::Vector3d>& acc) {
  Quality q;
  RunningStats<double> mag;
  RunningStats<double> cosine;
  for (std::size_t k = 0; k < raw.size(); ++k) {
    const Eigen::Vector3d m = cal.apply(raw[k]);
    mag.add(m.norm());
    if (k < acc.size() && acc[k].allFinite()) {
      const double d = m.norm() * acc[k].norm();
      if (d > 0) cosine.add(m.dot(acc[k]) / d);
    }
  }
  q.magnitude_rel_std = mag.mean() > 0 ? mag.std() / mag.mean() : 0.0;
  q.direction_coverage = coverage(coverage_map(cal, raw));
  q.direction_bins = coverage_bins;
  q.fit_condition = fit_condition(cal, raw);
  if (cosine.count() > 0) {
    q.field_gravity_cos_mean = cosine.mean();
    q.field_gravity_cos_std = cosine.std();
    q.field_gravity_samples = cosine.count();
  }
  return q;
}

double residual_sigma(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw) {
  RunningStats<double> mag;
  double gain = 0;
  for (const auto& r : raw) {
    const Eigen::Vector3d m = cal.apply(r);
    mag.add(m.norm());
    const Eigen::Vector3d u = m.normalized();
    gain += (cal.Cinv.transpose() * u).squaredNorm();
  }
  if (raw.empty() || !(gain > 0)) return 0.0;
  return mag.std() / std::sqrt(gain / static_cast<double>(raw.size()));
}

Excitation analyse_excitation(const std::vector<Eigen::Vector3d>& raw) {
  Excitation e{};
  e.step_ratio = 1.0;
  if (raw.size() < 2) {
    e.spread.setZero();
    e.normal = Eigen::Vector3d::UnitZ();
    return e;
  }
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& m : raw) mean += m;
  mean /= static_cast<double>(raw.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& m : raw) cov.noalias() += (m - mean) * (m - mean).transpose();
  cov /= static_cast<double>(raw.size());
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
  const Eigen::Vector3d l = es.eigenvalues().cwiseMax(0.0);  // ascending
  e.spread = Eigen::Vector3d(std::sqrt(l(2)), std::sqrt(l(1)), std::sqrt(l(0)));
  e.normal = es.eigenvectors().col(0);
  e.planarity = e.spread(0) > 0 ? e.spread(2) / e.spread(0) : 0.0;
  e.linearity = e.spread(0) > 0 ? e.spread(1) / e.spread(0) : 0.0;
  std::vector<double> steps;
  steps.reserve(raw.size() - 1);
  for (std::size_t k = 1; k < raw.size(); ++k) steps.push_back((raw[k] - raw[k - 1]).norm());
  std::nth_element(steps.begin(), steps.begin() + static_cast<std::ptrdiff_t>(steps.size() / 2), steps.end());
  const double median_step = steps[steps.size() / 2];
  e.step_ratio = e.spread(0) > 0 ? median_step / e.spread(0) : 1.0;
  return e;
}

std::string missing_rotation_advice(const Excitation& e) {
  int a = 0;
  e.normal.cwiseAbs().maxCoeff(&a);
  const char* names[3] = {"x", "y", "z"};
  const int b = (a + 1) % 3, c = (a + 2) % 3;
  const int lo = std::min(b, c), hi = std::max(b, c);
  return std::string("rotate about the ") + names[lo] + " axis and the " + names[hi] +
         " axis too (the samples vary least along the sensor's " + names[a] +
         " axis, as when the board turns about its " + names[a] + " axis only)";
}

std::string excitation_problem(const Excitation& e, std::size_t samples) {
  char buf[160];
  if (samples < min_samples)
    return "too few samples to calibrate (" + std::to_string(samples) + "; at least " +
           std::to_string(min_samples) + " needed): record while rotating the board about the x, y and z axes";
  if (e.linearity < min_linearity || e.step_ratio > max_step_ratio) {
    return "too little motion to calibrate: the samples barely move (consecutive samples differ as much as "
           "the whole log spreads, or it spreads along one line only); rotate the board about the x, y and z axes";
  }
  if (e.planarity < min_planarity) {
    std::snprintf(buf, sizeof buf, "%.2g%%", 100 * e.planarity);
    return std::string("too little motion to calibrate: the samples lie in one plane (spread out of "
                       "the plane ") + buf + " of the spread in it); " + missing_rotation_advice(e);
  }
  return {};
}

}  // namespace magarray::tool
