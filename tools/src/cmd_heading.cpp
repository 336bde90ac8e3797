// `magarray heading`: the tilt-compensated heading of each row of a log, with its 1σ.
#include "atomic_file.hpp"
#include "commands.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "imu.hpp"
#include "json_io.hpp"
#include "layout.hpp"
#include "log.hpp"

#include <magarray/heading.hpp>

#include <cmath>
#include <cstdio>
#include <optional>
#include <vector>

namespace magarray::tool {

namespace {
constexpr double kDeg = 3.14159265358979323846 / 180.0;

/// The covariance of the calibrated field of one sample: the sensors' noise (per sensor; the
/// average of N has 1/N of it) through C̄⁻¹.
Eigen::Matrix3d field_covariance(const CalibrationFile& c) {
  Eigen::Matrix3d raw = Eigen::Matrix3d::Zero();
  if (c.noise_covariance)
    raw = *c.noise_covariance;
  else if (c.noise_sigma_axes)
    raw = c.noise_sigma_axes->cwiseAbs2().asDiagonal();
  else if (c.noise_sigma)
    raw = Eigen::Matrix3d::Identity() * (*c.noise_sigma) * (*c.noise_sigma);
  raw /= static_cast<double>(c.sensors);
  return c.cal.Cinv * raw * c.cal.Cinv.transpose();
}
}  // namespace

void run_heading(const HeadingOptions& o) {
  check_outputs({o.input.log, o.calibration, o.input.mounting.value_or("")}, {o.output});
  const CalibrationFile calib = read_calibration(o.calibration);
  if (!calib.accelerometer || !calib.alignment)
    throw InputError(o.calibration +
                     ": no accelerometer and alignment blocks; calibrate a log with ax,ay,az "
                     "columns and samples at rest on several sides to get them");
  OpenedLog in(o.input);
  CsvReader& csv = in.csv;
  const Layout& layout = in.layout;
  if (!layout.acc)
    throw InputError(o.input.log + ": no accelerometer columns (ax,ay,az): a heading needs them");
  check_gyro_options(o.rest, layout, o.input.log);
  in.read.gyro_scale = gyro_scale(o.rest.gyro_unit);
  if (layout.sensors() != calib.sensors)
    throw InputError(o.input.log + ": the log has " + std::to_string(layout.sensors()) +
                     " sensor(s) but " + o.calibration + " calibrates the average of " +
                     std::to_string(calib.sensors));
  // The calibration is in the board frame when the log's axes were given: read the same way.
  axes_with_calibration(in.read, calib, o.calibration);

  // Every row, in order: its epoch where one can be read.
  struct Row {
    bool epoch = false;
    Eigen::Vector3d m, a;
  };
  std::vector<Row> rows;
  std::vector<Eigen::Vector3d> acc, gyro;  // gyro: empty without gx,gy,gz
  EpochParser parser(layout, in.read);
  const Eigen::Vector3d nan = Eigen::Vector3d::Constant(std::nan(""));
  while (csv.next()) {
    const char* why = nullptr;
    const Epoch* e = parser.parse(csv, why);
    Row r;
    if (e && e->acc.allFinite()) {
      r.epoch = true;
      r.m = e->sample;
      r.a = e->acc;
    }
    rows.push_back(r);
    acc.push_back(r.epoch ? r.a : nan);
    if (layout.gyro) gyro.push_back(r.epoch ? e->gyro : nan);
  }
  const StaticOptions<double> rest = static_options(o.rest);
  const std::vector<bool> at_rest = rest_flags(acc, gyro, rest);
  if (const std::string w = gyro_warning(acc, gyro, at_rest, rest); !w.empty())
    std::fprintf(stderr, "magarray heading: warning: %s\n", w.c_str());

  // True north with a declination (given, or the calibration's location), else magnetic.
  double D = 0;
  std::string north = "magnetic north";
  if (o.declination_deg) {
    D = *o.declination_deg;
    north = "true north (--declination)";
  } else if (calib.location && !o.magnetic) {
    D = calib.location->declination_deg;
    north = "true north (" + calib.location->model + " declination)";
  }
  const AccelerometerBlock& ab = *calib.accelerometer;
  const AlignmentBlock& al = *calib.alignment;
  HeadingUncertainty<double> u;
  u.accel = ab.noise_sigma * ab.noise_sigma * ab.cal.Cinv * ab.cal.Cinv.transpose();
  u.mag = field_covariance(calib);
  u.rotation = al.rotation_covariance;
  // With the joint parameter covariance, the 1σ holds the calibrations' own errors too (and
  // it replaces the rotation's covariance): docs/design.md §4.7.
  std::optional<HeadingParameters<double>> parameters;
  if (al.parameter_covariance) {
    HeadingParameters<double> hp;
    hp.mag_Cinv = calib.cal.Cinv;
    hp.field_norm = calib.cal.field_norm;
    hp.accel_Cinv = ab.cal.Cinv;
    hp.covariance = *al.parameter_covariance;
    parameters = hp;
  }

  AtomicFile out(o.output);
  out.write("heading_deg,heading_std_deg\n");
  std::uint64_t headings = 0, rest_rows = 0;
  char buf[64];
  for (std::size_t k = 0; k < rows.size(); ++k) {
    Heading<double> h;
    if (rows[k].epoch && at_rest[k]) {
      ++rest_rows;
      const Eigen::Vector3d a = ab.cal.apply(rows[k].a), m = calib.cal.apply(rows[k].m);
      const Status st =
          parameters
              ? tilt_compensated_heading<double>(a, m, al.rotation, D * kDeg, u, *parameters, h)
              : tilt_compensated_heading<double>(a, m, al.rotation, D * kDeg, u, h);
      if (st == Status::ok) {
        std::snprintf(buf, sizeof buf, "%.4f,%.4f\n", h.heading / kDeg, h.std / kDeg);
        out.write(buf);
        ++headings;
        continue;
      }
    }
    out.write(",\n");
  }
  out.commit();
  std::fprintf(stderr,
               "magarray heading: %s: %llu rows, %llu at rest%s, %llu headings (%s; the "
               "board's forward axis y, clockwise)\n",
               o.input.log.c_str(), static_cast<unsigned long long>(rows.size()),
               static_cast<unsigned long long>(rest_rows),
               layout.gyro ? " (accelerometer and gyroscope)" : "",
               static_cast<unsigned long long>(headings), north.c_str());
}

}  // namespace magarray::tool
