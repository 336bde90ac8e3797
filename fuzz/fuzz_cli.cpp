// libFuzzer target: the command line of `magarray` (every command's options and the checks
// on their values), without running the command.
//
// Input: the arguments after the program name, one per line ('\n'; "\\n" stays literal).
#include "fuzz_util.hpp"

#include "cli.hpp"
#include "errors.hpp"
#include "layout.hpp"

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

namespace {

using namespace magarray::tool;

bool positive(double v) { return std::isfinite(v) && v > 0; }
bool non_negative(double v) { return std::isfinite(v) && v >= 0; }

/// What parse_command_line() accepts is in the documented ranges: no NaN, Inf, zero or
/// negative value reaches a command that needs a positive one.
void check_accepted(const CommandLine& cl) {
  switch (cl.command) {
    case Command::calibrate: {
      const CalibrateOptions& o = cl.calibrate;
      MAGARRAY_FUZZ_CHECK(!o.field_norm || positive(*o.field_norm));
      MAGARRAY_FUZZ_CHECK(!o.noise_sigma || non_negative(*o.noise_sigma));
      MAGARRAY_FUZZ_CHECK(!o.sensor_range || positive(*o.sensor_range));
      MAGARRAY_FUZZ_CHECK(!o.max_samples || *o.max_samples >= 20);
      MAGARRAY_FUZZ_CHECK(o.min_coverage >= 0 && o.min_coverage <= 1);
      MAGARRAY_FUZZ_CHECK(!o.input.log.empty() && !o.output.empty());
      MAGARRAY_FUZZ_CHECK(!o.rest.norm_spread ||
                          (*o.rest.norm_spread >= 0 && *o.rest.norm_spread <= 1));
      MAGARRAY_FUZZ_CHECK(!o.rest.direction_rms ||
                          (*o.rest.direction_rms >= 0 && *o.rest.direction_rms <= 2));
      MAGARRAY_FUZZ_CHECK(!o.rest.max_rate || (*o.rest.max_rate >= 0 && *o.rest.max_rate <= 1e6));
      MAGARRAY_FUZZ_CHECK(!o.rest.gyro_unit || *o.rest.gyro_unit == "rad/s" ||
                          *o.rest.gyro_unit == "deg/s");
      break;
    }
    case Command::heading: {
      const HeadingOptions& o = cl.heading;
      MAGARRAY_FUZZ_CHECK(!o.input.log.empty() && !o.output.empty() && !o.calibration.empty());
      MAGARRAY_FUZZ_CHECK(!o.declination_deg ||
                          (*o.declination_deg >= -180 && *o.declination_deg <= 180));
      MAGARRAY_FUZZ_CHECK(!(o.declination_deg && o.magnetic));
      MAGARRAY_FUZZ_CHECK(!o.rest.norm_spread ||
                          (*o.rest.norm_spread >= 0 && *o.rest.norm_spread <= 1));
      MAGARRAY_FUZZ_CHECK(!o.rest.direction_rms ||
                          (*o.rest.direction_rms >= 0 && *o.rest.direction_rms <= 2));
      MAGARRAY_FUZZ_CHECK(!o.rest.max_rate || (*o.rest.max_rate >= 0 && *o.rest.max_rate <= 1e6));
      MAGARRAY_FUZZ_CHECK(!o.rest.gyro_unit || *o.rest.gyro_unit == "rad/s" ||
                          *o.rest.gyro_unit == "deg/s");
      break;
    }
    case Command::simulate: {
      const SimulateOptions& o = cl.simulate;
      MAGARRAY_FUZZ_CHECK(o.sensors >= 1 && o.sensors <= max_sensors);
      MAGARRAY_FUZZ_CHECK(!o.samples || *o.samples >= 1);
      MAGARRAY_FUZZ_CHECK((!o.noise_sigma || non_negative(*o.noise_sigma)) &&
                          non_negative(o.bias_std));
      MAGARRAY_FUZZ_CHECK(positive(o.field_norm) && positive(o.rate_hz));
      MAGARRAY_FUZZ_CHECK(!o.tilt_amplitude_deg ||
                          (*o.tilt_amplitude_deg >= 0 && *o.tilt_amplitude_deg <= 90));
      MAGARRAY_FUZZ_CHECK(!o.mounting_std_deg ||
                          (*o.mounting_std_deg >= 0 && *o.mounting_std_deg <= 90));
      MAGARRAY_FUZZ_CHECK(!o.dwells || (*o.dwells >= 1 && *o.dwells <= 100000000));
      MAGARRAY_FUZZ_CHECK(!o.misalignment_deg ||
                          (*o.misalignment_deg >= 0 && *o.misalignment_deg <= 180));
      MAGARRAY_FUZZ_CHECK(!o.soft_iron_std || (*o.soft_iron_std >= 0 && *o.soft_iron_std <= 1));
      MAGARRAY_FUZZ_CHECK(!o.output.empty() && (!o.truth || !o.truth->empty()));
      break;
    }
    case Command::report:
      MAGARRAY_FUZZ_CHECK(cl.report.max_points >= 1);
      // The calibration is optional (coverage only without it); a given one has a name.
      MAGARRAY_FUZZ_CHECK(!cl.report.output_dir.empty() && !cl.report.input.log.empty());
      break;
    case Command::export_:
      MAGARRAY_FUZZ_CHECK(!cl.export_.gauss_per_unit || positive(*cl.export_.gauss_per_unit));
      MAGARRAY_FUZZ_CHECK(cl.export_.instance >= -1 && cl.export_.instance <= 3);
      MAGARRAY_FUZZ_CHECK(!cl.export_.calibration.empty());
      MAGARRAY_FUZZ_CHECK(!cl.export_.output || !cl.export_.output->empty());
      break;
    case Command::apply:
      MAGARRAY_FUZZ_CHECK(!cl.apply.output.empty() && !cl.apply.input.log.empty());
      break;
    case Command::live: {
      const LiveOptions& o = cl.live;
      MAGARRAY_FUZZ_CHECK(!o.field_norm || positive(*o.field_norm));
      MAGARRAY_FUZZ_CHECK(!o.max_fitness || non_negative(*o.max_fitness));
      MAGARRAY_FUZZ_CHECK(o.min_coverage >= 0 && o.min_coverage <= 1);
      MAGARRAY_FUZZ_CHECK(o.baud >= 50 && o.baud <= 4000000);
      MAGARRAY_FUZZ_CHECK(!o.source.empty() && !o.output.empty());
      break;
    }
    case Command::none: MAGARRAY_FUZZ_CHECK(false);  // accepted, yet no command
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size > 4096) return 0;
  std::vector<std::string> args{"magarray"};
  std::string cur;
  for (std::size_t i = 0; i < size; ++i) {
    if (data[i] == '\n') {
      args.push_back(cur);
      cur.clear();
    } else {
      cur += static_cast<char>(data[i]);
    }
  }
  if (!cur.empty()) args.push_back(cur);
  std::vector<const char*> argv;
  for (const auto& a : args) argv.push_back(a.c_str());
  magarray::fuzz::expect_only_input_errors([&] {
    CommandLine cl;
    std::string message;
    bool to_stdout = false;
    const int code =
        parse_command_line(static_cast<int>(argv.size()), argv.data(), cl, message, to_stdout);
    if (code < 0)
      check_accepted(cl);
    else
      MAGARRAY_FUZZ_CHECK(code == exit_ok || code == exit_bad_input);
    MAGARRAY_FUZZ_CHECK(code < 0 || !message.empty());
  });
  return 0;
}
