// Quality figures and refusal messages (see quality.hpp).
#include "quality.hpp"

#include "export.hpp"

#include <magarray/metrics.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

namespace magarray::tool {

CoverageMap coverage_map(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw) {
  CoverageMap map{};
  for (const auto& m : raw) {
    const int bin = DirectionCoverage::bin(Eigen::Vector3d(cal.apply(m)));
    if (bin >= 0) ++map[static_cast<std::size_t>(bin)];
  }
  return map;
}

ResidualMap residual_map(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw) {
  std::array<RunningStats<double>, DirectionCoverage::bins> stats;
  for (const auto& r : raw) {
    const Eigen::Vector3d m = cal.apply(r);
    const int bin = DirectionCoverage::bin(m);
    if (bin >= 0) stats[static_cast<std::size_t>(bin)].add(m.norm() - cal.field_norm);
  }
  ResidualMap map{};
  for (std::size_t k = 0; k < map.size(); ++k)
    map[k] = stats[k].count() > 0 ? stats[k].mean() : std::numeric_limits<double>::quiet_NaN();
  return map;
}

double dip_angle_deg(double field_gravity_cos_mean) {
  const double pi = 3.14159265358979323846;
  return std::asin(std::clamp(-field_gravity_cos_mean, -1.0, 1.0)) * 180 / pi;
}

namespace {

/// The cosine of the angle between the calibrated field and the accelerometer vector.
void add_field_gravity(RunningStats<double>& cosine, const Calibration<double>& cal,
                       const Eigen::Vector3d& raw, const Eigen::Vector3d& acc) {
  if (!acc.allFinite()) return;
  const Eigen::Vector3d m = cal.apply(raw);
  const double d = m.norm() * acc.norm();
  if (d > 0 && std::isfinite(d)) cosine.add(m.dot(acc) / d);
}

Quality quality_with(const CalibrationQuality<double>& lib, const RunningStats<double>& cosine) {
  Quality q;
  q.magnitude_rel_std = lib.magnitude_rel_std;
  q.direction_coverage = lib.coverage.share();
  q.direction_bins = DirectionCoverage::bins;
  q.fit_condition = lib.fit_condition;
  if (cosine.count() > 0) {
    q.field_gravity_cos_mean = cosine.mean();
    q.field_gravity_cos_std = cosine.std();
    q.field_gravity_samples = cosine.count();
  }
  return q;
}

}  // namespace

Quality quality_of(const CalibrationQuality<double>& lib, const Calibration<double>& cal,
                   const std::vector<Eigen::Vector3d>& raw,
                   const std::vector<Eigen::Vector3d>& acc) {
  RunningStats<double> cosine;
  for (std::size_t k = 0; k < raw.size() && k < acc.size(); ++k)
    add_field_gravity(cosine, cal, raw[k], acc[k]);
  return quality_with(lib, cosine);
}

Quality quality_of(const CalibrationQuality<double>& lib, const Calibration<double>& cal,
                   EpochStore& epochs) {
  RunningStats<double> cosine;
  if (epochs.has_acc()) {
    epochs.rewind();
    while (const double* r = epochs.next())
      add_field_gravity(cosine, cal, EpochStore::sample(r), epochs.acc(r));
  }
  return quality_with(lib, cosine);
}

Quality compute_quality(const Calibration<double>& cal, const std::vector<Eigen::Vector3d>& raw,
                        const std::vector<Eigen::Vector3d>& acc) {
  return quality_of(calibration_quality(cal, raw.begin(), raw.end()), cal, raw, acc);
}

namespace {

std::string format(const char* f, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, v);
  return buf;
}

std::string percent(double v) { return format("%.3g%%", 100 * v); }

/// The rotations to add, from the principal axis along which the samples vary least (the
/// library's Excitation): turning about that axis alone is what leaves them flat. When no
/// axis stands out (the samples spread about as much every way), all three.
std::string missing_rotation_advice(const Excitation<double>& e) {
  if (!(e.spread(2) < 0.5 * e.spread(1))) return "rotate the board about the x, y and z axes";
  int a = 0;
  e.least_axis.cwiseAbs().maxCoeff(&a);
  const char* names[3] = {"x", "y", "z"};
  const int b = (a + 1) % 3, c = (a + 2) % 3;
  const int lo = std::min(b, c), hi = std::max(b, c);
  return std::string("rotate about the ") + names[lo] + " axis and the " + names[hi] +
         " axis too (the samples vary least along the sensor's " + names[a] +
         " axis, as when the board turns about its " + names[a] + " axis only)";
}

}  // namespace

Fitness fitness_of(const CalibrationQuality<double>& q, double field_norm,
                   const std::string& unit) {
  Fitness f;
  f.relative = field_norm > 0 ? q.magnitude_rms_error / field_norm : 0;
  if (const auto g = gauss_per_unit(unit)) {
    f.value = q.magnitude_rms_error * 1000 * *g;
    f.unit = "mG";
    f.level = f.value <= fitness_pass_mgauss   ? Fitness::Level::pass
              : f.value <= fitness_warn_mgauss ? Fitness::Level::warn
                                               : Fitness::Level::fail;
  } else {
    f.value = q.magnitude_rms_error;
    const double pass = fitness_pass_mgauss / fitness_reference_field_mgauss;
    const double warn = fitness_warn_mgauss / fitness_reference_field_mgauss;
    f.level = f.relative <= pass   ? Fitness::Level::pass
              : f.relative <= warn ? Fitness::Level::warn
                                   : Fitness::Level::fail;
  }
  return f;
}

std::string fitness_verdict(const Fitness& f) {
  const std::string pass = format("%g", fitness_pass_mgauss),
                    warn = format("%g", fitness_warn_mgauss);
  if (f.unit == "mG") {
    if (f.level == Fitness::Level::pass)
      return "pass, within ArduPilot's default COMPASS_CAL_FIT of " + pass + " mG";
    if (f.level == Fitness::Level::warn)
      return "warn, above ArduPilot's default COMPASS_CAL_FIT of " + pass + " mG, within " + warn +
             " mG";
    return "fail, above " + warn + " mG, the most relaxed COMPASS_CAL_FIT";
  }
  const std::string rel = percent(f.relative) + " of F";
  const double ref = fitness_reference_field_mgauss;
  if (f.level == Fitness::Level::pass)
    return "pass, " + rel + ", within " + percent(fitness_pass_mgauss / ref);
  if (f.level == Fitness::Level::warn)
    return "warn, " + rel + ", above " + percent(fitness_pass_mgauss / ref) + ", within " +
           percent(fitness_warn_mgauss / ref);
  return "fail, " + rel + ", above " + percent(fitness_warn_mgauss / ref);
}

std::string coverage_warning(double min_coverage, const CalibrationQuality<double>& q,
                             const Excitation<double>& e) {
  const DirectionCoverage& c = q.coverage;
  if (!(c.share() < min_coverage)) return "";
  // Each bin of the library's coverage belongs to the side (±x, ±y, ±z) its centre lies
  // nearest to; a side with under a quarter of its bins visited was never seen.
  constexpr int bands = DirectionCoverage::bands, sectors = DirectionCoverage::sectors;
  const double pi = 3.14159265358979323846;
  int visited[3][2] = {}, total[3][2] = {};
  for (int b = 0; b < bands; ++b)
    for (int s = 0; s < sectors; ++s) {
      const double z = -1.0 + (b + 0.5) * 2.0 / bands, r = std::sqrt(1 - z * z);
      const double az = -pi + (s + 0.5) * 2 * pi / sectors;
      const Eigen::Vector3d d(r * std::cos(az), r * std::sin(az), z);
      int a = 0;
      d.cwiseAbs().maxCoeff(&a);
      const int side = d(a) > 0 ? 0 : 1;
      ++total[a][side];
      if (c.visited(b * sectors + s)) ++visited[a][side];
    }
  // A side unseen opposite a seen one takes a half turn; the rotations that reach sides unseen
  // on both ends are those a refusal names (missing_rotation_advice).
  const char* axis[3] = {"x", "y", "z"};
  std::vector<std::string> sides;
  bool flip[3] = {};  // the axis was seen from one end only
  for (int a = 0; a < 3; ++a) {
    bool unseen[2];
    for (int side = 0; side < 2; ++side) {
      unseen[side] = 4 * visited[a][side] < total[a][side];
      if (unseen[side]) sides.push_back(std::string(side == 0 ? "+" : "-") + axis[a]);
    }
    flip[a] = unseen[0] != unseen[1];
  }
  std::string moves = flip[2] ? "turn the board upside down" : "";
  if (flip[0] || flip[1])
    moves += std::string(moves.empty() ? "turn the board" : ", and") + " so that its " +
             (flip[0] && flip[1] ? "x and y axes point"
              : flip[0]          ? "x axis points"
                                 : "y axis points") +
             " the other way";
  std::string w = "direction coverage " + format("%.1f%%", 100 * c.share()) + " of " +
                  std::to_string(DirectionCoverage::bins) + " bins is below --min-coverage " +
                  format("%g%%", 100 * min_coverage) + ": ";
  if (!sides.empty()) {
    w += "the calibrated field never came from the sensor's ";
    for (std::size_t k = 0; k < sides.size(); ++k)
      w += (k == 0 ? "" : k + 1 == sides.size() ? " or " : ", ") + sides[k];
    w += sides.size() > 1 ? " sides, and " : " side, and ";
  }
  w += "the offset along the directions missing is poorly determined; ";
  return w + (moves.empty() ? "" : moves + "; ") + missing_rotation_advice(e);
}

std::string refusal_message(const std::string& solver, const magarray::CalibrateOptions<double>& o,
                            const magarray::CalibrateSummary<double>& s) {
  const Excitation<double>& e = s.excitation;
  const std::string need = percent(o.excitation.min_least_spread);
  const std::string of_F = o.field_norm > 0 ? " of the field norm" : " of the samples' RMS spread";
  if (s.status == Status::too_few_samples)
    return "too few samples to calibrate (" + std::to_string(s.count) + "; at least " +
           std::to_string(o.min_samples) +
           " needed): record while rotating the board about the x, y and z axes";
  if (s.status == Status::weak_excitation && !s.assessed && o.excitation.check(e) != Status::ok) {
    const std::string spreads = percent(e.spread(0)) + ", " + percent(e.spread(1)) + " and " +
                                percent(e.spread(2)) + of_F + ", " + need;
    if (e.spread(1) < o.excitation.min_least_spread)
      return "too little motion to calibrate: the samples barely move, or spread along one line "
             "only (principal spreads " +
             spreads + " needed in every direction); rotate the board about the x, y and z axes";
    return "too little motion to calibrate: the samples lie close to one plane (their spread out "
           "of it is " +
           percent(e.least_spread()) + of_F + ", at least " + need + " needed); " +
           missing_rotation_advice(e);
  }
  if (s.status == Status::weak_excitation && s.assessed) {
    if (o.max_fit_condition > 0 && !(s.quality.fit_condition <= o.max_fit_condition))
      return "too little motion to calibrate: the fit is ill-conditioned (condition " +
             format("%.3g", s.quality.fit_condition) + ", limit " +
             format("%.3g", o.max_fit_condition) + "); " + missing_rotation_advice(e);
    return "the samples lie on no ellipsoid: their calibrated magnitude varies by " +
           percent(s.quality.magnitude_rel_std) + " (limit " + percent(o.max_magnitude_spread) +
           "), as when the board does not move; rotate the board about the x, y and z axes";
  }
  if (s.status == Status::rough_motion)
    return std::string(
               "cannot estimate per-axis noise: consecutive samples differ by more than "
               "noise and a continuous motion explain (") +
           to_string(s.status) +
           "); the log must be one recording in time order, not shuffled, thinned or spliced; "
           "or use --noise-model isotropic";
  // No ellipsoid at all: with F unknown a ball of noise (a board that never moved) has as
  // much spread relative to its own RMS radius as a sphere of motion, and only the fit tells.
  if (s.status == Status::not_positive_definite || s.status == Status::singular)
    return "cannot calibrate: " + solver + " found no valid ellipsoid (" + to_string(s.status) +
           "): the samples lie on no ellipsoid, as when the board does not move; " +
           missing_rotation_advice(e);
  return "cannot calibrate: " + solver + " found no valid ellipsoid (" + to_string(s.status) +
         "); " + missing_rotation_advice(e);
}

}  // namespace magarray::tool
