// `magarray calibrate`: CSV log in, calibration JSON out.
#include "atomic_file.hpp"
#include "commands.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "fit.hpp"
#include "json_io.hpp"
#include "layout.hpp"
#include "log.hpp"
#include "progress.hpp"
#include "quality.hpp"

#include <charconv>
#include <cmath>
#include <cstdio>

namespace magarray::tool {

std::string number_text(double v) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, r.ptr);
}

namespace {

std::string vec_text(const Eigen::Vector3d& v) {
  char buf[128];
  std::snprintf(buf, sizeof buf, "[%.6g, %.6g, %.6g]", v(0), v(1), v(2));
  return buf;
}

}  // namespace

void run_calibrate(const CalibrateOptions& o) {
  const auto method = parse_method(o.method);
  if (!method) throw InputError("--method: unknown method " + quote(o.method) + " (akf, consistent, ml, ls)");
  if (!method_available(*method)) {
    // Fails with the reason before any file is read.
    const std::vector<Eigen::Vector3d> none;
    (void)fit(*method, FitInput(none));
  }
  if (o.field_norm && !(std::isfinite(*o.field_norm) && *o.field_norm > 0))
    throw InputError("--field-norm must be a positive number");
  if (o.noise_sigma && !(std::isfinite(*o.noise_sigma) && *o.noise_sigma >= 0))
    throw InputError("--noise-sigma must be a non-negative number");

  CsvReader csv(o.log);
  const Layout layout = detect_layout(csv, o.columns);
  const bool long_work = *method == Method::ml || estimate_rows(o.log) > progress_rows_threshold;
  Progress progress("reading " + o.log, long_work && stderr_is_tty());
  ReadOptions ro;
  ro.strict = o.strict;
  if (o.mounting) ro.mounting = read_mounting(*o.mounting, layout.sensors());
  ro.keep_sensors = *method == Method::ml && layout.array;
  ro.progress = &progress;
  LogData data = read_log(csv, layout, ro);
  if (data.rows == 0) throw InputError(o.log + ": no data rows after the header");

  const Excitation ex = analyse_excitation(data.samples);
  if (const std::string problem = excitation_problem(ex, data.samples.size()); !problem.empty())
    throw RefusedError(o.log + ": " + problem);

  // F inside the estimator: the user's, or a provisional one of the data's scale
  // (R and F² trade freely; the result is rescaled below).
  double F0 = 0;
  if (o.field_norm) {
    F0 = *o.field_norm;
  } else {
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (const auto& m : data.samples) mean += m;
    mean /= static_cast<double>(data.samples.size());
    for (const auto& m : data.samples) F0 += (m - mean).squaredNorm();
    F0 = std::sqrt(F0 / static_cast<double>(data.samples.size()));
  }
  const double N = static_cast<double>(layout.sensors());
  FitInput in(data.samples);
  in.sensors = ro.keep_sensors ? &data.sensors : nullptr;
  in.field_norm = F0;
  // σ is per sensor; the unified average of N equal sensors has σ²/N (DESIGN.md §2).
  if (o.noise_sigma) in.noise_variance = (*o.noise_sigma) * (*o.noise_sigma) / N;
  progress.relabel(std::string("fitting (") + method_name(*method) + ")");
  in.progress = &progress;
  FitResult fr = fit(*method, in);
  progress.finish();
  if (!fr.cal)
    throw RefusedError(o.log + ": cannot calibrate: " + fr.failure + "; " + missing_rotation_advice(ex));

  CalibrationFile out;
  out.method = method_name(*method);
  out.unit = o.unit;
  if (o.field_norm) {
    out.cal = fr.cal->with_field_norm(*o.field_norm);
    out.field_norm_source = "given";
  } else {
    out.cal = fr.cal->with_unit_determinant();
    out.field_norm_source = "unit determinant";
  }
  for (auto& s : fr.per_sensor)
    out.per_sensor.push_back({s.index, o.field_norm ? s.cal.with_field_norm(*o.field_norm)
                                                    : s.cal.with_field_norm(out.cal.field_norm)});
  const Quality q = compute_quality(out.cal, data.samples, data.acc);
  if (q.fit_condition > max_fit_condition) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.3g", q.fit_condition);
    throw RefusedError(o.log + ": too little motion to calibrate: the fit is ill-conditioned (condition " +
                       buf + ", limit 1e6); " + missing_rotation_advice(ex));
  }
  out.quality = q;
  if (o.noise_sigma) {
    out.noise_sigma = *o.noise_sigma;
    out.noise_sigma_source = "given";
  } else if (fr.noise_variance) {
    out.noise_sigma = std::sqrt(std::max(0.0, *fr.noise_variance) * N);
    out.noise_sigma_source = "estimated";
  } else {
    out.noise_sigma = residual_sigma(out.cal, data.samples) * std::sqrt(N);
    out.noise_sigma_source = "residual";
  }
  out.sensors = layout.sensors();
  out.rows = data.rows;
  out.rejected_by_reason = data.rejected;
  for (const auto& [k, v] : fr.rejected) out.rejected_by_reason["estimator: " + k] += v;
  std::uint64_t est_rejected = 0;
  for (const auto& [k, v] : fr.rejected) est_rejected += v;
  out.rejected = data.rejected_total() + est_rejected;
  out.used = data.samples.size() - est_rejected;
  out.input["file"] = o.log;
  out.input["columns"] = layout.describe(csv.header());
  if (o.mounting) out.input["mounting"] = *o.mounting;

  write_file_atomic(o.output, pretty_json(to_json(out)));

  if (!o.quiet) {
    const std::string u = o.unit.empty() ? "" : " " + o.unit;
    std::fprintf(stderr, "magarray calibrate: %s: %llu rows, %llu used, %llu rejected; method %s, %s\n",
                 o.log.c_str(), static_cast<unsigned long long>(out.rows),
                 static_cast<unsigned long long>(out.used), static_cast<unsigned long long>(out.rejected),
                 out.method.c_str(), layout.describe(csv.header()).c_str());
    for (const auto& [k, v] : out.rejected_by_reason)
      std::fprintf(stderr, "  rejected: %llu %s\n", static_cast<unsigned long long>(v), k.c_str());
    std::fprintf(stderr, "  b = %s%s, F = %.6g%s (%s)\n", vec_text(out.cal.b).c_str(), u.c_str(),
                 out.cal.field_norm, u.c_str(), out.field_norm_source.c_str());
    std::fprintf(stderr, "  |m| relative std %.3f%%, direction coverage %.1f%% of %d bins, fit condition %.3g\n",
                 100 * q.magnitude_rel_std, 100 * q.direction_coverage, q.direction_bins, q.fit_condition);
    std::fprintf(stderr, "  noise sigma %.4g%s per sensor (%s)\n", *out.noise_sigma, u.c_str(),
                 out.noise_sigma_source.c_str());
    if (q.field_gravity_cos_std)
      std::fprintf(stderr, "  field/gravity angle: cos mean %.5f, std %.5f over %llu samples\n",
                   *q.field_gravity_cos_mean, *q.field_gravity_cos_std,
                   static_cast<unsigned long long>(q.field_gravity_samples));
    std::fprintf(stderr, "  wrote %s\n", o.output.c_str());
  }
}

}  // namespace magarray::tool
