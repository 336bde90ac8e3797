// `magarray simulate`: the paper's scenario (or full-sphere motion) as a CSV log plus its truth.
#include "atomic_file.hpp"
#include "commands.hpp"
#include "errors.hpp"
#include "json_io.hpp"
#include "quality.hpp"
#include "sensor_count.hpp"

#include <magarray/factorization.hpp>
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

}  // namespace

void run_simulate(const SimulateOptions& o) {
  sim::ScenarioParams p;
  if (o.scenario == "paper") {
    p.motion = sim::Motion::paper_tilt;
  } else if (o.scenario == "full-sphere") {
    p.motion = sim::Motion::full_sphere;
  } else {
    throw InputError("--scenario: unknown scenario " + quote(o.scenario) + " (paper, full-sphere)");
  }
  if (o.sensors < 1 || o.sensors > max_sensors)
    throw InputError("--sensors must be 1.." + std::to_string(max_sensors));
  if (o.samples < 1) throw InputError("--samples must be at least 1");
  if (!(o.field_norm > 0)) throw InputError("--field-norm must be positive");
  if (!(o.noise_sigma >= 0) || !(o.bias_std >= 0) || !(o.mounting_std_deg >= 0) ||
      !(o.soft_iron_std >= 0))
    throw InputError("standard deviations must be non-negative");
  if (!(o.rate_hz > 0)) throw InputError("--rate must be positive");
  if (!o.noise_sigma_axes.empty() && o.noise_sigma_axes.size() != 3)
    throw InputError("--noise-sigma-axes takes three numbers, X,Y,Z");
  p.samples = o.samples;
  p.seed = o.seed;
  p.noise_std = o.noise_sigma;
  if (!o.noise_sigma_axes.empty())
    p.noise_std_axes =
        Eigen::Vector3d(o.noise_sigma_axes[0], o.noise_sigma_axes[1], o.noise_sigma_axes[2]);
  p.bias_std = o.bias_std;
  p.field_norm = o.field_norm;
  p.tilt_amplitude_deg = o.tilt_amplitude_deg;
  p.mounting_std_deg = o.mounting_std_deg;
  p.soft_iron_std = o.soft_iron_std;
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
    avg.reserve(o.samples);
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
        p.noise_std_axes ? std::sqrt(p.noise_std_axes->squaredNorm() / 3) : o.noise_sigma;
    truth.noise_sigma_axes = p.noise_std_axes;
    truth.noise_sigma_source = "given";
    truth.sensors = N;
    truth.rows = truth.used = o.samples;
    truth.quality = compute_quality(truth.cal, avg, {});
    for (int i = 0; i < N; ++i)
      truth.per_sensor.push_back(
          {i, truth_calibration(t.R_sensor(i), t.b_sensor(i), t.field_norm)});
    Json s;
    s["name"] = o.scenario;
    s["sensors"] = N;
    s["samples"] = o.samples;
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

}  // namespace magarray::tool
