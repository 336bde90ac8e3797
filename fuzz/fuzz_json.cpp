// libFuzzer target: the command-line program's calibration JSON reader, the mounting
// reader and the exports that read a calibration.
//
// Input: the JSON file itself.
#include "fuzz_util.hpp"
#include "invariants.hpp"

#include "errors.hpp"
#include "export.hpp"
#include "json_io.hpp"
#include "log.hpp"

#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>

namespace {

using namespace magarray;
using namespace magarray::tool;

bool bit_equal(const Calibration<double>& a, const Calibration<double>& b) {
  return std::memcmp(a.R.data(), b.R.data(), 9 * sizeof(double)) == 0 &&
         std::memcmp(a.Cinv.data(), b.Cinv.data(), 9 * sizeof(double)) == 0 &&
         std::memcmp(a.b.data(), b.b.data(), 3 * sizeof(double)) == 0 &&
         std::memcmp(&a.field_norm, &b.field_norm, sizeof(double)) == 0;
}

/// What read_calibration accepts is what the file says, and survives a write/read
/// round trip bit for bit with stable text.
void check_calibration_file(const Json& j, const CalibrationFile& c) {
  MAGARRAY_FUZZ_CHECK(j.is_object());
  MAGARRAY_FUZZ_CHECK(j["format"] == calibration_format_name);
  MAGARRAY_FUZZ_CHECK(j["version"] == calibration_format_version);
  MAGARRAY_FUZZ_CHECK(c.version == calibration_format_version);
  if (j.contains("sensors")) MAGARRAY_FUZZ_CHECK(j["sensors"] == c.sensors);
  MAGARRAY_FUZZ_CHECK(c.sensors >= 1);
  MAGARRAY_FUZZ_CHECK(std::isfinite(c.cal.field_norm) && c.cal.field_norm > 0);
  MAGARRAY_FUZZ_CHECK(c.cal.R.allFinite() && c.cal.Cinv.allFinite() && c.cal.b.allFinite());
  MAGARRAY_FUZZ_CHECK(c.cal.Cinv.determinant() > 0);
  for (const auto& s : c.per_sensor) {
    MAGARRAY_FUZZ_CHECK(std::isfinite(s.cal.field_norm) && s.cal.field_norm > 0);
    MAGARRAY_FUZZ_CHECK(s.cal.R.allFinite() && s.cal.Cinv.allFinite() && s.cal.b.allFinite());
  }

  const std::string text = pretty_json(to_json(c));
  CalibrationFile d;
  try {
    d = calibration_from_json(Json::parse(text), "round-trip.json");
  } catch (const std::exception& e) {
    fuzz::finding(
        (std::string("a calibration read cannot be read back once written: ") + e.what()).c_str(),
        __FILE__, __LINE__);
  }
  MAGARRAY_FUZZ_CHECK(bit_equal(d.cal, c.cal));
  MAGARRAY_FUZZ_CHECK(d.method == c.method && d.unit == c.unit && d.sensors == c.sensors);
  MAGARRAY_FUZZ_CHECK(d.log_axes.has_value() == c.log_axes.has_value());
  if (d.log_axes) {
    MAGARRAY_FUZZ_CHECK(d.log_axes->map == c.log_axes->map && d.log_axes->name == c.log_axes->name);
    // A log_axes read is a signed permutation: matrix() is orthogonal, with an inverse.
    MAGARRAY_FUZZ_CHECK(d.log_axes->map.after(d.log_axes->map.inverse()).is_identity());
  }
  MAGARRAY_FUZZ_CHECK(d.per_sensor.size() == c.per_sensor.size());
  for (std::size_t i = 0; i < d.per_sensor.size(); ++i)
    MAGARRAY_FUZZ_CHECK(bit_equal(d.per_sensor[i].cal, c.per_sensor[i].cal));
  MAGARRAY_FUZZ_CHECK(pretty_json(to_json(d)) == text);
}

/// The exports of `magarray export` (without printing their warnings).
void exports(const CalibrationFile& c) {
  Calibration<double> cal = c.cal;
  if (c.log_axes) {
    // export's default for ArduPilot: the board frame turned into FRD. A change of axes only
    // moves entries, so a readable calibration stays representable.
    const Status st =
        c.cal.in_frame(AxisMap::of(AxisConvention::frd).inverse().matrix<double>(), cal);
    MAGARRAY_FUZZ_CHECK(st == Status::ok);
  }
  const std::string comment = "magarray " + c.method + " calibration (unit " + c.unit + ")";
  (void)format_c_header(cal, "magarray", comment);
  if (!symmetric_cinv(cal)) return;
  const double g = gauss_per_unit(c.unit).value_or(1.0);
  const ArduPilotParams ap = to_ardupilot(cal, 1000.0 * g, field_norm_known(c.field_norm_source));
  (void)format_ardupilot(ap, 1, comment);
  (void)ardupilot_warnings(ap, 1000.0 * g * cal.field_norm);
  (void)ardupilot_correct(ap, Eigen::Vector3f(100.0f, -200.0f, 300.0f));
  const Px4Params px = to_px4(cal, g);
  (void)format_px4(px, 0, comment);
  (void)format_qgc(px, 0, comment);
  (void)px4_warnings(px);
  (void)px4_correct(px, Eigen::Vector3f(0.1f, -0.2f, 0.3f));
}

void one_input(const std::uint8_t* data, std::size_t size) {
  static fuzz::MemFile file("calibration.json");
  file.write(data, size);
  Json j;
  try {
    j = parse_json_file(file.path());
  } catch (const InputError&) {
    return;
  }
  try {
    const CalibrationFile c = calibration_from_json(j, file.path());
    check_calibration_file(j, c);
    exports(c);
    if (fuzz::verbose())
      std::fprintf(stderr, "calibration: %s, %d sensor(s)\n", c.method.c_str(), c.sensors);
  } catch (const InputError& e) {
    if (fuzz::verbose()) std::fprintf(stderr, "calibration: %s\n", e.what());
  }
  // The same document as a --mounting file.
  try {
    const int n = j.is_object() && j.contains("mounting") && j["mounting"].is_array()
                      ? static_cast<int>(j["mounting"].size())
                      : 1;
    const auto m = read_mounting(file.path(), n);
    MAGARRAY_FUZZ_CHECK(static_cast<int>(m.size()) == n);
    for (const auto& M : m) {
      MAGARRAY_FUZZ_CHECK(M.allFinite());
      MAGARRAY_FUZZ_CHECK(M.determinant() > 0.5);
    }
    if (fuzz::verbose()) std::fprintf(stderr, "mounting: %zu rotations\n", m.size());
  } catch (const InputError& e) {
    if (fuzz::verbose()) std::fprintf(stderr, "mounting: %s\n", e.what());
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  fuzz::expect_only_input_errors([&] { one_input(data, size); });
  return 0;
}
