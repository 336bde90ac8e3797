// `magarray simulate`: the paper's scenario, full-sphere motion or dwells, as a CSV log plus its
// truth.
#include "atomic_file.hpp"
#include "commands.hpp"
#include "errors.hpp"
#include "json_io.hpp"
#include "quality.hpp"
#include "sensor_count.hpp"

#include <magarray/factorization.hpp>
#include <magarray/sim/dwells.hpp>
#include <magarray/sim/scenario.hpp>

#include <cmath>

namespace magarray::tool {

namespace {

Calibration<double> truth_calibration(const Eigen::Matrix3d& R, const Eigen::Vector3d& b,
                                      double F) {
  const auto c = Calibration<double>::from_ellipsoid(R, b, F);
  if (!c) throw InputError("the scenario's truth is not a valid ellipsoid (check --soft-iron-std)");
  return *c;
}

/// The paper's scenario or its full-sphere variant (sim/scenario.hpp).
void simulate_scenario(const SimulateOptions& o) {
  sim::ScenarioParams p;
  p.motion = o.scenario == "paper" ? sim::Motion::paper_tilt : sim::Motion::full_sphere;
  if (o.dwells || o.misalignment_deg)
    throw InputError(std::string(o.dwells ? "--dwells" : "--misalignment") +
                     ": an option of the dwell scenarios; --scenario " + o.scenario + " has none");
  const double noise_sigma = o.noise_sigma.value_or(1.0);
  const double soft_iron_std = o.soft_iron_std.value_or(0.0);
  const std::uint64_t samples = o.samples.value_or(3000);
  if (samples < 1) throw InputError("--samples must be at least 1");
  if (!(noise_sigma >= 0) || !(soft_iron_std >= 0))
    throw InputError("standard deviations must be non-negative");
  if (!o.noise_sigma_axes.empty() && o.noise_sigma_axes.size() != 3)
    throw InputError("--noise-sigma-axes takes three numbers, X,Y,Z");
  p.samples = samples;
  p.seed = o.seed;
  p.noise_std = noise_sigma;
  if (!o.noise_sigma_axes.empty())
    p.noise_std_axes =
        Eigen::Vector3d(o.noise_sigma_axes[0], o.noise_sigma_axes[1], o.noise_sigma_axes[2]);
  p.bias_std = o.bias_std;
  p.field_norm = o.field_norm;
  p.tilt_amplitude_deg = o.tilt_amplitude_deg.value_or(20.0);
  p.mounting_std_deg = o.mounting_std_deg.value_or(0.1);
  p.soft_iron_std = soft_iron_std;
  p.rate_hz = o.rate_hz;
  check_outputs({}, {o.output, o.truth.value_or("")});

  CalibrationFile truth;
  AtomicFile csv(o.output);
  with_sensor_count(o.sensors, [&](auto N_) {
    constexpr int N = decltype(N_)::value;
    sim::Scenario<double, N> sc(p);
    const auto t = sc.truth();
    std::string line = "t";
    if (N == 1) {
      line += ",mx,my,mz";
    } else {
      for (int i = 0; i < N; ++i)
        for (char a : {'x', 'y', 'z'}) line += ",m" + std::to_string(i) + "_" + a;
    }
    if (o.accelerometer) line += ",ax,ay,az";
    csv.write(line + "\n");
    std::vector<Eigen::Vector3d> avg;
    avg.reserve(samples);
    sim::Epoch<double, N> e;
    while (sc.next(e)) {
      line = number_text(e.t);
      for (int i = 0; i < N; ++i)
        for (int a = 0; a < 3; ++a) line += "," + number_text(e.readings(a, i));
      if (o.accelerometer) {
        // Specific force at rest, in g: C_n^b applied to the ENU up vector.
        const Eigen::Vector3d f = sc.attitude(e.k).transpose() * Eigen::Vector3d::UnitZ();
        for (int a = 0; a < 3; ++a) line += "," + number_text(f(a));
      }
      csv.write(line + "\n");
      avg.push_back(e.readings.rowwise().sum() / double(N));
    }
    truth.method = "truth";
    truth.unit = "mG";
    truth.field_norm_source = "given";
    truth.cal = truth_calibration(t.R_bar, t.b_bar, t.field_norm);
    truth.noise_sigma =
        p.noise_std_axes ? std::sqrt(p.noise_std_axes->squaredNorm() / 3) : noise_sigma;
    truth.noise_sigma_axes = p.noise_std_axes;
    truth.noise_sigma_source = "given";
    truth.sensors = N;
    truth.rows = truth.used = samples;
    truth.quality = compute_quality(truth.cal, avg, {});
    for (int i = 0; i < N; ++i)
      truth.per_sensor.push_back(
          {i, truth_calibration(t.R_sensor(i), t.b_sensor(i), t.field_norm)});
    Json s;
    s["name"] = o.scenario;
    s["sensors"] = N;
    s["samples"] = samples;
    s["seed"] = o.seed;
    s["field_norm"] = p.field_norm;
    s["declination_deg"] = p.declination_deg;
    s["inclination_deg"] = p.inclination_deg;
    s["C"] = json_of(Eigen::Matrix3d(p.C));
    s["soft_iron_std"] = p.soft_iron_std;
    s["mounting_std_deg"] = p.mounting_std_deg;
    s["bias_std"] = p.bias_std;
    s["noise_std"] = p.noise_std;
    if (p.noise_std_axes) s["noise_std_axes"] = json_of(Eigen::Vector3d(*p.noise_std_axes));
    s["rate_hz"] = p.rate_hz;
    s["tilt_amplitude_deg"] = p.tilt_amplitude_deg;
    truth.extra["scenario"] = s;
    truth.extra["C_bar"] = json_of(Eigen::Matrix3d(t.C_bar));
    truth.input["file"] = o.output;
  });
  // Both files or neither: the log is written out (a write error shows here), then the
  // truth is written, and the log is committed last.
  csv.close();
  if (o.truth) write_file_atomic(*o.truth, pretty_json(to_json(truth)));
  csv.commit();
}

/// The dwell scenario (sim/dwells.hpp): a magnetometer (or an array), an accelerometer and a
/// gyroscope held still at random attitudes and moved between them, with the truth's attitude
/// and heading in columns of their own.
void simulate_dwells(const SimulateOptions& o) {
  if (o.samples || o.tilt_amplitude_deg || o.soft_iron_std || !o.noise_sigma_axes.empty() ||
      o.accelerometer)
    throw InputError(std::string(o.samples              ? "--samples"
                                 : o.tilt_amplitude_deg ? "--tilt-amplitude"
                                 : o.soft_iron_std      ? "--soft-iron-std"
                                 : o.accelerometer      ? "--accelerometer"
                                                        : "--noise-sigma-axes") +
                     ": not an option of --scenario " + o.scenario +
                     " (its length is --dwells; dwells-tilt is within +-20 deg of level; "
                     "ax,ay,az are always written)");
  if (o.mounting_std_deg && o.sensors == 1)
    throw InputError("--mounting-std: the mountings of an array's sensors; --scenario " +
                     o.scenario + " with --sensors 1 turns its one magnetometer by --misalignment");
  sim::DwellParams p;
  p.attitudes =
      o.scenario == "dwells" ? sim::DwellAttitudes::full_sphere : sim::DwellAttitudes::tilt20;
  p.field_norm = o.field_norm;
  if (o.noise_sigma) p.mag_noise = *o.noise_sigma / o.field_norm;
  p.mag_bias_std = o.bias_std;
  p.sensors = o.sensors;
  if (o.mounting_std_deg) p.mounting_std_deg = *o.mounting_std_deg;
  p.rate_hz = o.rate_hz;
  p.seed = o.seed;
  if (o.dwells) p.dwells = *o.dwells;
  if (o.misalignment_deg) p.misalignment_deg = *o.misalignment_deg;
  check_outputs({}, {o.output, o.truth.value_or("")});

  sim::DwellScenario sc(p);
  const sim::DwellTruth& t = sc.truth();
  // The accelerometer's calibrated frame (the symmetric root of its ellipsoid) is the frame
  // `heading` reports in: the truth's attitude and heading are that frame's.
  const Eigen::Matrix3d P_a = sim::symmetric_root_rotation(t.C_a);
  AtomicFile csv(o.output);
  std::string line = "t";
  if (p.sensors == 1) {
    line += ",mx,my,mz";
  } else {
    for (int i = 0; i < p.sensors; ++i)
      for (char a : {'x', 'y', 'z'}) line += ",m" + std::to_string(i) + "_" + a;
  }
  csv.write(line +
            ",ax,ay,az,gx,gy,gz,true_at_rest,true_qw,true_qx,true_qy,true_qz,true_heading_deg\n");
  std::uint64_t k = 0, at_rest = 0;
  sim::DwellSample s;
  while (sc.next(s)) {
    line = number_text(static_cast<double>(k++) / p.rate_hz);
    if (p.sensors == 1) {
      for (int a = 0; a < 3; ++a) line += "," + number_text(s.mag(a));
    } else {
      for (const Eigen::Vector3d& m : s.readings)
        for (int a = 0; a < 3; ++a) line += "," + number_text(m(a));
    }
    for (int a = 0; a < 3; ++a) line += "," + number_text(s.accel(a));
    for (int a = 0; a < 3; ++a) line += "," + number_text(s.gyro(a));
    const Eigen::Matrix3d C = s.attitude * P_a.transpose();  // that frame -> ENU
    const Eigen::Quaterniond q(C);
    const Eigen::Vector3d fwd = C * Eigen::Vector3d::UnitY();
    line += std::string(",") + (s.at_rest ? "1" : "0") + "," + number_text(q.w()) + "," +
            number_text(q.x()) + "," + number_text(q.y()) + "," + number_text(q.z()) + "," +
            number_text(std::atan2(fwd(0), fwd(1)) * 180 / 3.14159265358979323846);
    csv.write(line + "\n");
    at_rest += s.at_rest;
  }

  CalibrationFile truth;
  truth.method = "truth";
  truth.unit = "mG";
  truth.field_norm_source = "given";
  truth.cal = truth_calibration((t.C_m * t.C_m.transpose()).inverse(), t.b_m, p.field_norm);
  truth.noise_sigma = p.mag_noise * p.field_norm;
  truth.noise_sigma_source = "given";
  truth.sensors = p.sensors;
  truth.rows = truth.used = sc.size();
  AccelerometerBlock acc;
  acc.cal = truth_calibration((t.C_a * t.C_a.transpose()).inverse(), t.b_a, 1.0);
  acc.noise_sigma = p.accel_noise;
  acc.samples = at_rest;
  truth.accelerometer = acc;
  AlignmentBlock al;
  al.method = "truth";
  al.rotation = t.alignment;
  al.angle_deg = Eigen::AngleAxisd(t.alignment).angle() * 180 / 3.14159265358979323846;
  al.dip_deg = p.inclination_deg;
  al.pairs = at_rest;
  truth.alignment = al;
  Json sj;
  sj["name"] = o.scenario;
  sj["sensors"] = p.sensors;
  sj["dwells"] = p.dwells;
  sj["dwell_samples"] = p.dwell_samples;
  sj["move_samples"] = p.move_samples;
  sj["seed"] = p.seed;
  sj["field_norm"] = p.field_norm;
  sj["declination_deg"] = p.declination_deg;
  sj["inclination_deg"] = p.inclination_deg;
  sj["misalignment_deg"] = p.misalignment_deg;
  sj["mag_noise_std"] = p.mag_noise * p.field_norm;
  sj["mag_bias_std"] = p.mag_bias_std;
  sj["mounting_std_deg"] = p.mounting_std_deg;
  sj["accel_noise_std"] = p.accel_noise;
  sj["gyro_noise_std"] = p.gyro_noise;
  sj["gyro_bias"] = json_of(Eigen::Vector3d(t.b_g));
  sj["rate_hz"] = p.rate_hz;
  truth.extra["scenario"] = sj;
  truth.input["file"] = o.output;
  // Both files or neither, as for the other scenarios.
  csv.close();
  if (o.truth) write_file_atomic(*o.truth, pretty_json(to_json(truth)));
  csv.commit();
}

}  // namespace

void run_simulate(const SimulateOptions& o) {
  if (o.scenario != "paper" && o.scenario != "full-sphere" && o.scenario != "dwells" &&
      o.scenario != "dwells-tilt")
    throw InputError("--scenario: unknown scenario " + quote(o.scenario) +
                     " (paper, full-sphere, dwells, dwells-tilt)");
  if (o.sensors < 1 || o.sensors > max_sensors)
    throw InputError("--sensors must be 1.." + std::to_string(max_sensors));
  if (!(o.field_norm > 0)) throw InputError("--field-norm must be positive");
  if (!(o.bias_std >= 0) || (o.mounting_std_deg && !(*o.mounting_std_deg >= 0)) ||
      (o.noise_sigma && !(*o.noise_sigma >= 0)))
    throw InputError("standard deviations must be non-negative");
  if (!(o.rate_hz > 0)) throw InputError("--rate must be positive");
  if (o.scenario == "dwells" || o.scenario == "dwells-tilt")
    simulate_dwells(o);
  else
    simulate_scenario(o);
}

}  // namespace magarray::tool
