// `magarray calibrate`: CSV log in, calibration JSON out.
#include "atomic_file.hpp"
#include "commands.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "export.hpp"
#include "fit.hpp"
#include "imu.hpp"
#include "json_io.hpp"
#include "layout.hpp"
#include "log.hpp"
#include "progress.hpp"
#include "quality.hpp"
#include "wmm.hpp"

#include <magarray/array_model.hpp>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <map>
#include <utility>

namespace magarray::tool {

namespace {

std::string vec_text(const Eigen::Vector3d& v) {
  char buf[128];
  std::snprintf(buf, sizeof buf, "[%.6g, %.6g, %.6g]", v(0), v(1), v(2));
  return buf;
}

/// --location LAT,LON[,ALT_M] and --date: the field model's values there (docs/cli.md, "The
/// Earth field model"). InputError for a malformed location or date, or one outside the model.
FieldModelAt field_model_at(const std::string& location, const std::optional<std::string>& date) {
  std::vector<double> v;
  std::size_t start = 0;
  while (true) {
    const std::size_t comma = location.find(',', start);
    const std::string cell =
        location.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    double x = 0;
    const char* end = cell.data() + cell.size();
    const auto r = std::from_chars(cell.data(), end, x);
    if (cell.empty() || r.ec != std::errc() || r.ptr != end || !std::isfinite(x))
      throw InputError("--location: " + quote(location) +
                       " is not LAT,LON or LAT,LON,ALT_M (decimal degrees, metres)");
    v.push_back(x);
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  if (v.size() < 2 || v.size() > 3)
    throw InputError("--location: " + quote(location) +
                     " is not LAT,LON or LAT,LON,ALT_M (decimal degrees, metres)");
  FieldModelAt l;
  const MagneticModel& model = MagneticModel::wmm2025();
  l.model = model.name();
  l.latitude_deg = v[0];
  l.longitude_deg = v[1];
  l.altitude_m = v.size() == 3 ? v[2] : 0.0;
  l.date = date.value_or(today_utc());
  const double year = decimal_year(l.date, "--date");
  GeomagneticField f;
  try {
    f = model.at(l.latitude_deg, l.longitude_deg, l.altitude_m, year);
  } catch (const InputError& e) {
    const bool out_of_date = year < model.epoch() || year >= model.valid_until();
    throw InputError((out_of_date ? "--date " + l.date : "--location " + location) + ": " +
                     e.what());
  }
  l.field_norm_nT = f.f;
  l.inclination_deg = f.inclination_deg;
  l.declination_deg = f.declination_deg;
  return l;
}

}  // namespace

void run_calibrate(const CalibrateOptions& o) {
  const std::string& log = o.input.log;
  const auto method = parse_method(o.method);
  if (!method)
    throw InputError("--method: unknown method " + quote(o.method) + " (akf, consistent, ml, ls)");
  require_available(*method);  // before any file is read
  if (o.alignment_method == std::optional<std::string>("ml") && !have_alignment_ml())
    throw InputError(
        "--alignment-method ml is not available in this build (it was built without Ceres, "
        "magarray/ceres/); use --alignment-method streaming");
  if (o.field_norm && !(std::isfinite(*o.field_norm) && *o.field_norm > 0))
    throw InputError("--field-norm must be a positive number");
  if (o.noise_sigma && !(std::isfinite(*o.noise_sigma) && *o.noise_sigma >= 0))
    throw InputError("--noise-sigma must be a non-negative number");
  const bool per_axis = o.noise_model == "per-axis";
  if (!per_axis && o.noise_model != "isotropic")
    throw InputError("--noise-model: unknown model " + quote(o.noise_model) +
                     " (isotropic, per-axis)");
  if (per_axis && *method != Method::consistent && *method != Method::ml)
    throw InputError("--noise-model per-axis: only the consistent and ml methods model it");
  if (per_axis && o.noise_sigma)
    throw InputError(
        "--noise-sigma is one sigma for every axis: it cannot be given with "
        "--noise-model per-axis");
  // Checked here, not at export: a typo would otherwise surface only when the file is used.
  if (!o.unit.empty() && !gauss_per_unit(o.unit))
    throw InputError("--unit: " + quote(o.unit) + " is not a known magnetic unit; accepted: " +
                     known_units() + " (or leave it out and give --gauss-per-unit at export)");

  // The Earth field model: F in nT, converted to the data's unit.
  if (o.date && !o.location) throw InputError("--date is the field model's date: give --location");
  std::optional<FieldModelAt> location;
  std::optional<double> field_norm = o.field_norm;
  if (o.location) {
    if (o.field_norm) throw InputError("--field-norm and --location both set F: give one of them");
    if (o.unit.empty())
      throw InputError(
          "--location: the field model gives F in nT; give the data's --unit to convert it");
    location = field_model_at(*o.location, o.date);
    field_norm = location->field_norm_nT * 1e-5 / *gauss_per_unit(o.unit);  // nT → G → unit
  }

  check_outputs({log, o.input.mounting.value_or("")}, {o.output});

  OpenedLog in(o.input);
  const Layout& layout = in.layout;
  check_gyro_options(o.rest, layout, display_name(log));
  in.read.gyro_scale = gyro_scale(o.rest.gyro_unit);
  if (o.alignment_method && !layout.acc)
    throw InputError("--alignment-method: " + display_name(log) +
                     " has no accelerometer columns (ax,ay,az): there is no alignment to fit");
  const bool long_work = *method == Method::ml || estimate_rows(log) > progress_rows_threshold;
  Progress progress("reading " + display_name(log), long_work && stderr_is_tty());
  in.read.progress = &progress;
  // One pass over the log into a spool file: the fit's passes read it back, so memory
  // stays flat however long the log is, and a pipe or standard input will do.
  const bool joint = *method == Method::ml && layout.array;
  EpochStore epochs(layout.acc.has_value(), layout.gyro.has_value(), joint ? layout.sensors() : 0);
  const ReadCounts read =
      read_epochs(in.csv, layout, in.read, [&](const Epoch& e) { epochs.append(e); });
  if (read.rows == 0) throw InputError(display_name(log) + ": no data rows after the header");

  const double N = static_cast<double>(layout.sensors());
  if (per_axis && joint)
    throw InputError(
        "--noise-model per-axis: the joint ml of an array models one sigma per "
        "sensor; use --method consistent, or a single sensor");
  FitInput fin(epochs);
  fin.mounting = in.read.mounting;
  fin.max_samples = o.max_samples.value_or(default_ml_max_samples(layout.sensors()));
  if (o.sensor_range) fin.options.sensor_range = *o.sensor_range;
  // F: the user's, or unknown (the library fits with a provisional F of the data's scale
  // and keeps the raw scale, det C̄⁻¹ = 1).
  fin.options.field_norm = field_norm.value_or(0.0);
  // σ is per sensor; the unified average of N equal sensors has σ²/N (docs/design.md §2).
  if (o.noise_sigma) fin.options.noise_variance = (*o.noise_sigma) * (*o.noise_sigma) / N;
  if (per_axis) fin.options.noise_model = magarray::NoiseModel::per_axis;
  // Sensors mounted at other than 90° to each other mix their axes' noise: the average's
  // covariance is then full in the board frame (docs/design.md §4.5).
  const bool mixed_axes =
      per_axis && layout.array &&
      std::any_of(fin.mounting.begin(), fin.mounting.end(),
                  [](const Eigen::Matrix3d& M) { return !magarray::mounting_keeps_axes(M); });
  if (mixed_axes) fin.options.noise_model = magarray::NoiseModel::full;
  progress.relabel(std::string("fitting (") + method_name(*method) + ")");
  fin.progress = &progress;
  const FitResult fr = fit(*method, fin);
  progress.finish();
  const magarray::CalibrateSummary<double>& fs = fr.summary;
  if (fs.status != Status::ok)
    throw RefusedError(display_name(log) + ": " + refusal_message(fr.solver, fin.options, fs));

  CalibrationFile out;
  out.method = method_name(*method);
  out.unit = o.unit;
  out.cal = fs.calibration;
  out.log_axes = in.read.axes;
  out.field_norm_source = location ? location->model : o.field_norm ? "given" : "unit determinant";
  out.location = location;
  for (auto& sc : fr.per_sensor) {
    const auto cal = sc.cal.with_field_norm(out.cal.field_norm);
    if (!cal)
      throw RefusedError(display_name(log) + ": sensor " + std::to_string(sc.index) +
                         "'s calibration cannot be rescaled to the unified field norm");
    out.per_sensor.push_back({sc.index, *cal});
  }
  out.quality = quality_of(fs.quality, out.cal, epochs);
  const Fitness fitness = fitness_of(fs.quality, out.cal.field_norm, o.unit);
  out.quality->fitness = fitness.value;
  out.quality->fitness_unit = fitness.unit;
  std::string warnings = coverage_warning(o.min_coverage, fs.quality, fs.excitation);
  if (location) {
    // The model's F in the --unit against the data's own scale: far apart, the unit is wrong
    // (raw-to-field gains of real parts are within a factor of 2 of 1 when the unit is right).
    const double gain = std::cbrt(std::abs(out.cal.Cinv.determinant()));
    if (!(gain >= 1.0 / 3.0 && gain <= 3.0)) {
      char buf[320];
      std::snprintf(buf, sizeof buf,
                    "the field model's F is %.3g times the data's own scale: is --unit %s the "
                    "data's unit?",
                    gain, o.unit.c_str());
      warnings += (warnings.empty() ? "" : "\nmagarray calibrate: warning: ") + std::string(buf);
    }
  }
  // The accelerometer and the alignment, from the samples at rest (docs/cli.md).
  std::optional<ImuFit> imu;
  if (layout.acc) {
    ImuOptions io;
    io.rest = static_options(o.rest);
    io.ml = o.alignment_method ? *o.alignment_method == "ml" : have_alignment_ml();
    // σ of the samples fitted (the unified average for an array); isotropic: the RMS of the
    // axes for a per-axis fit.
    io.mag_noise_std = fs.noise_variance ? std::sqrt(std::max(0.0, *fs.noise_variance))
                                         : fs.quality.residual_sigma;
    io.max_samples = o.max_samples.value_or(default_alignment_ml_max_samples());
    io.mag_stride = fr.fitted > 0 ? fr.stride : 1;
    imu = fit_imu(epochs, out.cal, io);
    out.accelerometer = imu->accelerometer;
    out.alignment = imu->alignment;
    const auto add_warning = [&](const std::string& w) {
      warnings += (warnings.empty() ? "" : "\nmagarray calibrate: warning: ") + w;
    };
    if (!imu->gyro_warning.empty()) add_warning(imu->gyro_warning);
    if (out.alignment && out.alignment->ambiguous)
      add_warning(
          "the alignment is ambiguous: the board's verticals at rest all lie in one plane "
          "(tilted about one axis only), which leaves a half turn open; add rests tilted "
          "about another axis");
    if (out.alignment && location) {
      // The estimated dip against the model's: beyond 3 sigma (the estimate's and about 0.3
      // deg for the model and the crust), a local disturbance; of the other sign, a frame.
      const double I = location->inclination_deg, d = out.alignment->dip_deg;
      const double sigma = std::hypot(out.alignment->dip_std_deg, 0.3);
      char buf[400];
      if (d * I < 0 && std::abs(I) > 3 * sigma) {
        std::snprintf(buf, sizeof buf,
                      "the dip is %.2f deg but the field model gives %.2f deg there: the sign "
                      "is reversed. Does the accelerometer report gravity instead of the "
                      "specific force (+1 g up at rest), or is a magnetometer axis inverted?",
                      d, I);
        add_warning(buf);
      } else if (std::abs(d - I) > 3 * sigma) {
        std::snprintf(buf, sizeof buf,
                      "the dip is %.2f deg but the field model gives %.2f deg there (%.1f "
                      "sigma): a local disturbance (iron, a vehicle, a building)?",
                      d, I, std::abs(d - I) / sigma);
        add_warning(buf);
      }
    }
  }
  const std::string& coverage = warnings;
  if (o.noise_sigma) {
    out.noise_sigma = *o.noise_sigma;
    out.noise_sigma_source = "given";
  } else if (fs.noise_variance) {
    out.noise_sigma = std::sqrt(std::max(0.0, *fs.noise_variance) * N);
    out.noise_sigma_source = "estimated";
    // The average of N sensors has Σ/N (its axes those of the board frame: docs/cli.md).
    if (per_axis && fs.noise_variance_axes)
      out.noise_sigma_axes = (fs.noise_variance_axes->cwiseMax(0.0) * N).cwiseSqrt();
    if (mixed_axes && fs.noise_covariance) out.noise_covariance = *fs.noise_covariance * N;
  } else {
    out.noise_sigma = fs.quality.residual_sigma * std::sqrt(N);
    out.noise_sigma_source = "residual";
  }
  out.sensors = layout.sensors();
  out.rows = read.rows;
  out.rejected_by_reason = read.rejected;
  count_rejections(fs, out.rejected_by_reason);
  out.rejected = read.rejected_total() + fs.rejected();
  out.used = fs.count;
  if (fr.fitted > 0) {
    out.extra["thinned"] = {{"fitted", fr.fitted}, {"stride", fr.stride}, {"of", epochs.size()}};
    if (!o.quiet)
      std::fprintf(stderr,
                   "magarray calibrate: ml fits every %llu-th of %llu epochs (%llu; "
                   "--max-samples %llu)\n",
                   static_cast<unsigned long long>(fr.stride),
                   static_cast<unsigned long long>(epochs.size()),
                   static_cast<unsigned long long>(fr.fitted),
                   static_cast<unsigned long long>(fin.max_samples));
  }
  out.input["file"] = log;
  out.input["columns"] = layout.describe(in.csv.header());
  if (o.input.mounting) out.input["mounting"] = *o.input.mounting;

  write_file_atomic(o.output, pretty_json(to_json(out)));

  const std::string mirror = in.read.axes ? mirror_warning(*in.read.axes) : std::string();
  if (!mirror.empty()) std::fprintf(stderr, "magarray calibrate: warning: %s\n", mirror.c_str());
  if (!o.quiet) {
    const std::string u = o.unit.empty() ? "" : " " + o.unit;
    std::fprintf(
        stderr, "magarray calibrate: %s: %llu rows, %llu used, %llu rejected; method %s, %s\n",
        log.c_str(), static_cast<unsigned long long>(out.rows),
        static_cast<unsigned long long>(out.used), static_cast<unsigned long long>(out.rejected),
        out.method.c_str(), layout.describe(in.csv.header()).c_str());
    if (in.read.axes)
      std::fprintf(stderr,
                   "  axes: the log's %s, turned into the board frame (x right, y forward, z "
                   "up); the figures below are in it\n",
                   describe(*in.read.axes).c_str());
    for (const auto& [k, v] : out.rejected_by_reason)
      std::fprintf(stderr, "  rejected: %llu %s\n", static_cast<unsigned long long>(v), k.c_str());
    for (int a = 0; a < 3; ++a) {
      const char axis = static_cast<char>('x' + a);
      if (fs.limits.low[static_cast<std::size_t>(a)])
        std::fprintf(stderr, "  converter limit: %c pinned at %.9g%s\n", axis,
                     fs.limits.low_value(a), u.c_str());
      if (fs.limits.high[static_cast<std::size_t>(a)])
        std::fprintf(stderr, "  converter limit: %c pinned at %.9g%s\n", axis,
                     fs.limits.high_value(a), u.c_str());
    }
    if (fs.robust)
      std::fprintf(stderr, "  robust pass: sigma %.4g%s, cut at %.3g sigma\n", fs.robust_sigma,
                   u.c_str(), fin.options.robust_threshold);
    std::fprintf(stderr, "  b = %s%s, F = %.6g%s (%s)\n", vec_text(out.cal.b).c_str(), u.c_str(),
                 out.cal.field_norm, u.c_str(), out.field_norm_source.c_str());
    if (location)
      std::fprintf(stderr,
                   "  field model %s at %.6g, %.6g, %.6g m on %s: F %.1f nT, inclination %.2f "
                   "deg, declination %.2f deg (east of true north)\n",
                   location->model.c_str(), location->latitude_deg, location->longitude_deg,
                   location->altitude_m, location->date.c_str(), location->field_norm_nT,
                   location->inclination_deg, location->declination_deg);
    const Quality& q = *out.quality;
    std::fprintf(stderr, "  fitness: %.3g %s (RMS of |m| - F; |m| relative std %.3f%%): %s\n",
                 fitness.value, fitness.unit.empty() ? "data units" : fitness.unit.c_str(),
                 100 * q.magnitude_rel_std, fitness_verdict(fitness).c_str());
    std::fprintf(stderr,
                 "  direction coverage %.1f%% of %d bins; fit condition %.3g (how firmly the "
                 "motion fixes the ellipsoid: 37 for a full sphere, refused above %.3g)\n",
                 100 * q.direction_coverage, q.direction_bins, q.fit_condition,
                 fin.options.max_fit_condition);
    std::fprintf(stderr, "  noise sigma %.4g%s per sensor (%s)\n", *out.noise_sigma, u.c_str(),
                 out.noise_sigma_source.c_str());
    if (out.noise_sigma_axes)
      std::fprintf(stderr, "  noise sigma per axis x %.4g, y %.4g, z %.4g%s per sensor (%s)\n",
                   (*out.noise_sigma_axes)(0), (*out.noise_sigma_axes)(1),
                   (*out.noise_sigma_axes)(2), u.c_str(), out.noise_sigma_source.c_str());
    if (out.noise_covariance) {
      // The correlations: how far the mountings mix the axes' noise.
      const Eigen::Matrix3d& c = *out.noise_covariance;
      // An axis without noise has no correlation: 0 rather than nan.
      const auto r = [&](int i, int j) {
        const double v = c(i, i) * c(j, j);
        return v > 0 ? c(i, j) / std::sqrt(v) : 0.0;
      };
      std::fprintf(stderr,
                   "  noise correlation (board frame; the mountings mix the sensors' axes) "
                   "xy %.3f, xz %.3f, yz %.3f\n",
                   r(0, 1), r(0, 2), r(1, 2));
    }
    if (q.field_gravity_cos_std) {
      const double dip = dip_angle_deg(*q.field_gravity_cos_mean);
      std::fprintf(stderr,
                   "  dip angle %.2f deg (inclination, positive below the horizontal as WMM's "
                   "I); cos(field, accelerometer) std %.5f over %llu samples\n",
                   dip, *q.field_gravity_cos_std,
                   static_cast<unsigned long long>(q.field_gravity_samples));
      if (location)
        std::fprintf(stderr, "  dip angle: the field model gives %.2f deg there\n",
                     location->inclination_deg);
    }
    if (imu && imu->gyro)
      std::fprintf(stderr,
                   "  at rest: %llu of %llu samples with accelerometer and gyroscope readings\n",
                   static_cast<unsigned long long>(imu->at_rest),
                   static_cast<unsigned long long>(imu->with_gyro));
    else if (imu)
      std::fprintf(stderr, "  at rest: %llu of %llu samples with an accelerometer reading\n",
                   static_cast<unsigned long long>(imu->at_rest),
                   static_cast<unsigned long long>(imu->with_acc));
    // Not a warning: the magnetometer's calibration stands; the blocks are extras a log
    // without rests on several sides does not give.
    if (imu && !imu->why_not.empty())
      std::fprintf(stderr, "  no %s block: %s\n",
                   imu->accelerometer ? "alignment" : "accelerometer or alignment",
                   imu->why_not.c_str());
    if (imu && !imu->ml_note.empty())
      std::fprintf(stderr, "  alignment: %s\n", imu->ml_note.c_str());
    if (imu && !imu->covariance_note.empty())
      std::fprintf(stderr, "  alignment: %s\n", imu->covariance_note.c_str());
    if (imu && imu->ml_stride > 1)
      std::fprintf(stderr,
                   "  alignment: the joint ML fitted every %llu-th epoch (--max-samples %llu)\n",
                   static_cast<unsigned long long>(imu->ml_stride),
                   static_cast<unsigned long long>(
                       o.max_samples.value_or(default_alignment_ml_max_samples())));
    if (out.accelerometer)
      std::fprintf(stderr,
                   "  accelerometer: b = %s (raw units), noise sigma %.3g raw units, from %llu "
                   "samples at rest\n",
                   vec_text(out.accelerometer->cal.b).c_str(), out.accelerometer->noise_sigma,
                   static_cast<unsigned long long>(out.accelerometer->samples));
    if (out.alignment)
      std::fprintf(stderr,
                   "  alignment (%s): %.3f +- %.3f deg between the magnetometer's and the "
                   "accelerometer's calibrated frames; dip %.3f +- %.3f deg (1 sigma, from %llu "
                   "pairs at rest)\n",
                   out.alignment->method.c_str(), out.alignment->angle_deg,
                   out.alignment->angle_std_deg, out.alignment->dip_deg, out.alignment->dip_std_deg,
                   static_cast<unsigned long long>(out.alignment->pairs));
    if (o.unit.empty())
      std::fprintf(stderr,
                   "  unit: none given; export will need one (--unit at calibrate or "
                   "--gauss-per-unit at export)\n");
    if (!coverage.empty())
      std::fprintf(stderr, "magarray calibrate: warning: %s\n", coverage.c_str());
    std::fprintf(stderr, "  wrote %s\n",
                 is_standard_output(o.output) ? "standard output" : o.output.c_str());
  } else if (!coverage.empty()) {
    std::fprintf(stderr, "magarray calibrate: warning: %s\n", coverage.c_str());
  }
}

}  // namespace magarray::tool
