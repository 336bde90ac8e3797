// `magarray apply`: append calibrated columns to a log.
#include "atomic_file.hpp"
#include "commands.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "json_io.hpp"
#include "layout.hpp"
#include "log.hpp"

namespace magarray::tool {

void run_apply(const ApplyOptions& o) {
  check_outputs({o.input.log, o.calibration, o.input.mounting.value_or("")}, {o.output});
  const CalibrationFile calib = read_calibration(o.calibration);
  OpenedLog in(o.input);
  CsvReader& csv = in.csv;
  const Layout& layout = in.layout;
  if (layout.sensors() != calib.sensors)
    throw InputError(o.input.log + ": the log has " + std::to_string(layout.sensors()) +
                     " sensor(s) but " + o.calibration + " calibrates the average of " +
                     std::to_string(calib.sensors) +
                     " (the unified calibration belongs to its sensor set)");
  // With axes, the readings turn into the board frame, where the calibration is, and the
  // calibrated field turns back into the log's axes: cal_x is the calibrated mx.
  axes_with_calibration(in.read, calib, o.calibration);
  const Eigen::Matrix3d A =
      in.read.axes ? in.read.axes->map.matrix<double>() : Eigen::Matrix3d::Identity();
  const bool per_sensor = !calib.per_sensor.empty();
  if (per_sensor && static_cast<int>(calib.per_sensor.size()) != layout.sensors())
    throw InputError(o.calibration + ": /per_sensor has " +
                     std::to_string(calib.per_sensor.size()) + " entries for " +
                     std::to_string(layout.sensors()) + " sensors");

  AtomicFile out(o.output);
  std::string line;
  // The output keeps the log's delimiter, and a headerless log stays headerless, so that
  // the same --columns reads it.
  const std::string sep(1, csv.delimiter());
  // Runs of spaces are one delimiter: an empty cell cannot be written there.
  const std::string none = csv.delimiter() == ' ' ? sep + "nan" : sep;
  const std::string no_reading = none + none + none;
  if (!csv.headerless()) {
    std::string h;
    for (std::size_t i = 0; i < csv.header().size(); ++i) {
      const std::string& name = csv.header()[i];
      // Any delimiter in a name is quoted: unquoted, it would change what is detected.
      const bool needs_quotes = name.find_first_of(sep + ",;\t\"") != std::string::npos;
      std::string q = name;
      if (needs_quotes) {
        q = "\"";
        for (char c : name) q += c == '"' ? std::string("\"\"") : std::string(1, c);
        q += "\"";
      }
      h += (i ? sep : "") + q;
    }
    for (char a : {'x', 'y', 'z'}) h += sep + "cal_" + a;
    if (per_sensor)
      for (int i = 0; i < layout.sensors(); ++i)
        for (char a : {'x', 'y', 'z'}) h += sep + "m" + std::to_string(i) + "_cal_" + a;
    out.write(h + "\n");
  }
  // Each record is read as calibrate reads it (EpochParser): the fused field where the
  // epoch can be calibrated, and each whole sensor by its own calibration.
  EpochParser parser(layout, in.read);
  while (csv.next()) {
    const char* why = nullptr;
    const Epoch* e = parser.parse(csv, why);
    line.assign(csv.text());
    if (e) {
      const Eigen::Vector3d m = A.transpose() * calib.cal.apply(e->sample);
      for (int a = 0; a < 3; ++a) line += sep + number_text(m(a));
    } else {
      line += no_reading;
    }
    if (per_sensor) {
      const EpochParser::Record r = parser.record();
      for (int i = 0; i < r.n_sensors; ++i) {
        if (parser.whole(i)) {
          // Sensor i's own calibration maps its raw reading into the common frame.
          const Eigen::Vector3d m =
              A.transpose() * calib.per_sensor[static_cast<std::size_t>(i)].cal.apply(r.sensors[i]);
          for (int a = 0; a < 3; ++a) line += sep + number_text(m(a));
        } else {
          line += no_reading;
        }
      }
    }
    line += "\n";
    out.write(line);
  }
  out.commit();
}

}  // namespace magarray::tool
