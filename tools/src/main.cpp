// The `magarray` command-line program: calibrate, apply, simulate, report, export.
#include "commands.hpp"
#include "errors.hpp"

#include <magarray/config.hpp>

#include <CLI/CLI.hpp>

#include <cstdio>
#include <exception>

using namespace magarray::tool;

namespace {

/// The log positional argument and the options that say how to read it (LogInput),
/// registered alike on calibrate, apply and report.
void add_log_input(CLI::App* command, LogInput& in) {
  command
      ->add_option("log", in.log,
                   "CSV log (header mx,my,mz or m<i>_x,m<i>_y,m<i>_z; optional t, ax,ay,az)")
      ->required();
  command->add_option("--columns", in.columns,
                      "explicit columns, role=name,... (roles mx my mz t ax ay az m<i>_x ...)");
  command->add_option("--mounting", in.mounting,
                      "JSON with each array sensor's nominal mounting rotation");
  command->add_flag("--strict", in.strict,
                    "NaN/Inf/empty magnetometer cells are errors instead of skipped");
}

/// A log and the calibration to use on it (apply, report).
void add_calibrated_log(CLI::App* command, LogInput& in, std::string& calibration) {
  add_log_input(command, in);
  command->add_option("-c,--calibration", calibration, "calibration JSON")->required();
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"magarray " MAGARRAY_VERSION_STRING
               ": calibrate MEMS magnetometers and magnetometer arrays"};
  app.set_version_flag("--version", MAGARRAY_VERSION_STRING);
  app.require_subcommand(1);

  CalibrateOptions co;
  auto* cal =
      app.add_subcommand("calibrate", "Fit a calibration to a CSV log and write it as JSON");
  add_log_input(cal, co.input);
  cal->add_option("-o,--output", co.output, "calibration JSON to write")->required();
  cal->add_option("--method", co.method,
                  "estimator: consistent (default), akf, ml, or ls (plain least squares)");
  cal->add_option("--field-norm", co.field_norm,
                  "field norm F in the data's units (default: keep the raw scale, det(Cinv) = 1)");
  cal->add_option("--noise-sigma", co.noise_sigma,
                  "per-axis noise sigma of each sensor, data units (default: estimated)");
  cal->add_option("--unit", co.unit, "unit label carried into the output (e.g. G, mG, uT)");
  cal->add_flag("-q,--quiet", co.quiet, "no summary on stderr");

  ApplyOptions ao;
  auto* apply = app.add_subcommand("apply", "Append calibrated columns cal_x,cal_y,cal_z to a log");
  add_calibrated_log(apply, ao.input, ao.calibration);
  apply->add_option("-o,--output", ao.output, "CSV to write")->required();

  SimulateOptions so;
  auto* simc = app.add_subcommand(
      "simulate", "Write the paper's scenario (or full-sphere motion) as a CSV log");
  simc->add_option("--scenario", so.scenario, "paper (eq. 31, +-20 deg tilt) or full-sphere");
  simc->add_option("--sensors", so.sensors, "number of sensors N (1..64)");
  simc->add_option("--samples", so.samples, "number of epochs M");
  simc->add_option("--seed", so.seed, "random seed");
  simc->add_option("--noise-sigma", so.noise_sigma, "per-axis noise sigma, mG");
  simc->add_option("--bias-std", so.bias_std, "per-axis std of each sensor's bias, mG");
  simc->add_option("--field-norm", so.field_norm, "field norm F, mG");
  simc->add_option("--tilt-amplitude", so.tilt_amplitude_deg,
                   "tilt amplitude of the paper's motion, degrees");
  simc->add_option("--mounting-std", so.mounting_std_deg,
                   "std of each mounting Euler angle, degrees");
  simc->add_option("--soft-iron-std", so.soft_iron_std,
                   "per-entry std of each C_i around eq. (30)");
  simc->add_option("--rate", so.rate_hz, "sampling rate, Hz");
  simc->add_flag("--accelerometer", so.accelerometer, "add ax,ay,az (specific force at rest, g)");
  simc->add_option("-o,--output", so.output, "CSV to write")->required();
  simc->add_option("--truth", so.truth, "truth JSON to write (calibration layout)");

  ReportOptions ro;
  auto* rep = app.add_subcommand(
      "report", "Plot raw vs calibrated samples, magnitude and coverage (gnuplot)");
  add_calibrated_log(rep, ro.input, ro.calibration);
  rep->add_option("-o,--output", ro.output_dir, "directory to write (created)")->required();
  rep->add_option("--format", ro.format, "png (default) or svg");
  rep->add_option("--max-points", ro.max_points, "points per scatter plot");

  ExportOptions eo;
  auto* exp = app.add_subcommand(
      "export", "Print a calibration as ArduPilot or PX4 parameters or a C header");
  exp->add_option("-c,--calibration", eo.calibration, "calibration JSON")->required();
  exp->add_option("--format", eo.format, "ardupilot, px4 or c-header")->required();
  exp->add_option("-o,--output", eo.output, "file to write (default: stdout)");
  exp->add_option("--gauss-per-unit", eo.gauss_per_unit,
                  "gauss per data unit when the unit label is not known");
  exp->add_option("--instance", eo.instance,
                  "compass index: ArduPilot 1..3 (default 1), PX4 0..3 (default 0)");
  exp->add_option("--name", eo.name, "C identifier prefix for c-header (default magarray)");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::fprintf(stderr, "magarray: error: %s\nRun 'magarray --help' for usage.\n", e.what());
    return exit_bad_input;
  }
  try {
    if (*cal)
      run_calibrate(co);
    else if (*apply)
      run_apply(ao);
    else if (*simc)
      run_simulate(so);
    else if (*rep)
      run_report(ro);
    else if (*exp)
      run_export(eo);
    return exit_ok;
  } catch (const InputError& e) {
    std::fprintf(stderr, "magarray: error: %s\n", e.what());
    return exit_bad_input;
  } catch (const RefusedError& e) {
    std::fprintf(stderr, "magarray: refused: %s\n", e.what());
    return exit_refused;
  } catch (const SystemError& e) {
    std::fprintf(stderr, "magarray: failure: %s\n", e.what());
    return exit_failure;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "magarray: failure: %s\n", e.what());
    return exit_failure;
  }
}
