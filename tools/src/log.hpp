// Reading a magnetometer log (one sensor or an array) into samples for the estimators.
#pragma once

#include "axes_text.hpp"
#include "commands.hpp"
#include "csv.hpp"
#include "json_io.hpp"
#include "layout.hpp"
#include "progress.hpp"

#include <Eigen/Core>

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace magarray::tool {

struct ReadOptions {
  bool strict = false;  ///< NaN/Inf or empty magnetometer cells are errors, not skipped
  /// Nominal mounting rotations C_b^{b_i} of an array (identity when empty).
  std::vector<Eigen::Matrix3d> mounting;
  /// The log's axes (--frame, --axes): each reading and the accelerometer are turned into the
  /// board frame as they are read, and `mounting` is expressed in the board frame too.
  std::optional<Axes> axes;
  /// The gyroscope's unit in radians per second (1 for rad/s, π/180 for deg/s): its cells are
  /// read in rad/s.
  double gyro_scale = 1;
  bool keep_sensors = false;  ///< also keep every sensor's reading (joint solvers)
  Progress* progress = nullptr;
};

/// One epoch that can be calibrated: the sample (the unified average for an
/// array, eqs. 6-10), its source line, time and accelerometer reading.
struct LogData {
  Layout layout;
  std::vector<Eigen::Vector3d> samples;
  std::vector<std::size_t> line;
  std::vector<double> t;              ///< NaN when the log has no t or the cell is empty
  std::vector<Eigen::Vector3d> acc;   ///< NaN when the log has no ax,ay,az or a cell is bad
  std::vector<Eigen::Vector3d> gyro;  ///< rad/s; NaN when the log has no gx,gy,gz or a cell is bad
  /// With keep_sensors: sensor i's own reading (its frame) at sample k, sensors[k][i].
  std::vector<std::vector<Eigen::Vector3d>> sensors;
  std::uint64_t rows = 0;  ///< data records read
  /// Refused epochs by reason ("non-finite cell", "empty cell"), never averaged.
  std::map<std::string, std::uint64_t> rejected;
  std::uint64_t rejected_total() const;
  bool has_acc() const { return layout.acc.has_value(); }
  bool has_gyro() const { return layout.gyro.has_value(); }
};

/// One epoch that can be calibrated, as read_epochs() hands it on.
struct Epoch {
  Eigen::Vector3d sample;  ///< the unified average of the array (eqs. 6-10), or the reading
  Eigen::Vector3d acc;     ///< NaN when the log has no ax,ay,az or a cell is bad
  Eigen::Vector3d gyro;    ///< rad/s; NaN when the log has no gx,gy,gz or a cell is bad
  double t = 0;            ///< NaN when the log has no t or the cell is empty
  std::size_t line = 0;    ///< source line
  const Eigen::Vector3d* sensors = nullptr;  ///< every sensor's own reading (its frame)
  int n_sensors = 0;
};

/// What read_epochs() counted: records, and refused epochs by reason.
struct ReadCounts {
  std::uint64_t rows = 0;  ///< data records read
  std::map<std::string, std::uint64_t> rejected;
  std::uint64_t rejected_total() const;
};

/// A command's log opened for reading: the reader past its header, the layout of its
/// columns (LogInput::columns) and the read options (strict; the mounting read and checked
/// against the sensors of the layout).
struct OpenedLog {
  explicit OpenedLog(const LogInput& input);
  CsvReader csv;
  Layout layout;
  ReadOptions read;
};

/// Sets `options.axes` to `axes` and turns its mounting rotations into the board frame:
/// C' = A C Aᵀ for the map A, so that the unified average of the turned readings is the turned
/// average. Call it once, with the mountings read.
void set_axes(ReadOptions& options, const Axes& axes);

/// The axes of a log read with a calibration: the command line's (already in `options`), else
/// the calibration's own log axes, which are then set. Throws InputError when the command line
/// gives axes for a calibration that has none: it is in the axes of some log, which no map names.
void axes_with_calibration(ReadOptions& options, const CalibrationFile& calib,
                           const std::string& calibration_path);

/// Reads every record of `csv` with `layout`. Malformed numbers (and, with
/// strict, NaN/Inf/empty magnetometer cells) throw InputError naming the place.
/// An array epoch lacking a sensor of the set (empty or NaN cell) is refused and
/// counted, never averaged over fewer sensors (SensorArray, docs/design.md §2).
LogData read_log(CsvReader& csv, const Layout& layout, const ReadOptions& options);

/// read_log() in streaming form: each epoch that can be calibrated goes to `each`, in the
/// log's order, and nothing is kept (ReadOptions::keep_sensors is ignored: Epoch::sensors
/// is always set).
ReadCounts read_epochs(CsvReader& csv, const Layout& layout, const ReadOptions& options,
                       const std::function<void(const Epoch&)>& each);

/// Turns a record of a CsvReader into an Epoch as read_epochs() does (the reading of one
/// sensor, or the unified average of an array), for a reader that gets its records one at a
/// time (live). The layout must outlive the parser.
class EpochParser {
 public:
  /// Throws InputError when `options` gives a mounting for another number of sensors.
  EpochParser(const Layout& layout, const ReadOptions& options);
  EpochParser(const EpochParser&) = delete;
  EpochParser& operator=(const EpochParser&) = delete;
  ~EpochParser();
  /// The epoch of csv's current record (valid until the next call), or nullptr when it is
  /// refused (an empty or NaN/Inf magnetometer cell; an array epoch lacking a sensor), with
  /// the reason read_epochs() counts in `why`. Throws InputError for a malformed number
  /// (and, strict, for an empty or NaN/Inf magnetometer cell).
  const Epoch* parse(const CsvReader& csv, const char*& why) { return impl_->parse(csv, why); }

  /// Every sensor of the record parse() read last, also of one it refused: its reading (in
  /// the board frame with axes; not finite where a cell is empty or NaN/Inf). whole(i): its
  /// three cells are all numbers (apply calibrates each whole sensor of any epoch). After a
  /// parse() that threw, no sensor is whole.
  struct Record {
    const Eigen::Vector3d* sensors = nullptr;
    int n_sensors = 0;
  };
  Record record() const { return impl_->record(); }
  bool whole(int i) const { return impl_->whole(i); }

  struct Impl {
    virtual ~Impl() = default;
    virtual const Epoch* parse(const CsvReader& csv, const char*& why) = 0;
    virtual Record record() const = 0;
    virtual bool whole(int i) const = 0;
  };

 private:
  std::unique_ptr<Impl> impl_;
};

/// Per-sensor nominal mounting rotations from a JSON file
/// {"mounting": [[[r00,r01,r02],[r10,..],[r20,..]], ...]} (one 3x3 per sensor, row-major).
std::vector<Eigen::Matrix3d> read_mounting(const std::string& path, int sensors);

/// Estimated number of data rows from the first lines and the file size.
double estimate_rows(const std::string& path);

}  // namespace magarray::tool
