// The pieces of `magarray live` that do no I/O: the line decoder (CSV or MotionCal's Raw:
// lines), the bounded reservoir of samples, the streaming fit with its criteria, and the text
// of the terminal view and of the status lines.
#pragma once

#include "csv.hpp"
#include "json_io.hpp"
#include "layout.hpp"
#include "log.hpp"
#include "quality.hpp"

#include <magarray/calibrate.hpp>
#include <magarray/consistent.hpp>
#include <magarray/excitation.hpp>
#include <magarray/metrics.hpp>

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <string_view>
#include <vector>

namespace magarray::tool {

enum class StreamFormat { automatic, csv, motioncal };

/// MotionCal's scales (PaulStoffregen/MotionCal, imuread.h): UT_PER_COUNT 0.1 for the
/// magnetometer, G_PER_COUNT 1/8192 for the accelerometer.
inline constexpr double motioncal_counts_per_uT = 10;
inline constexpr double motioncal_counts_per_g = 8192;

/// The nine integers of a MotionCal "Raw:ax,ay,az,gx,gy,gz,mx,my,mz" line (the text after
/// "Raw:", which starts at 1-based column `first_column`). Returns an empty string, or what is
/// wrong, starting with the column: "12: ..." (MotionCal keeps each value as an int16).
std::string parse_motioncal_raw(std::string_view fields, std::size_t first_column,
                                std::array<int, 9>& out);

/// One line of a stream, decoded.
struct DecodedLine {
  enum Kind {
    sample,   ///< a reading: m (array: the unified average) and acc (NaN when there is none)
    skipped,  ///< a line of another kind (`what`: "blank", "comment", "Uni:", "header", ...)
    refused,  ///< a record with no reading (`what`: "empty cell", "non-finite cell", ...)
    damaged,  ///< a malformed record (`what`: "FILE:LINE:COL: ...")
  };
  Kind kind = skipped;
  Eigen::Vector3d m = Eigen::Vector3d::Zero(), acc = Eigen::Vector3d::Zero();
  std::string what;
};

/// Decodes the lines of a stream. The format is `format`, or with StreamFormat::automatic
/// that of the first line that is neither blank nor a comment ('#'): MotionCal's when it
/// starts with "Raw:", "Uni:", "Cal1:" or "Cal2:", CSV otherwise. A CSV stream's first such
/// line is its header (headerless with a positional --columns), read with the column rules
/// of calibrate (detect_layout); a header that cannot be read throws InputError. Then:
/// In automatic mode a line that is neither (a board's banner, half a line) is skipped, up to
/// max_undetected_lines of them; then the first one's error is thrown.
///  - CSV: blank lines, comments and a repeat of the header are skipped; a record is read as
///    calibrate reads one (EpochParser): empty and NaN/Inf magnetometer cells refuse it, a
///    malformed number or a wrong column count makes it damaged;
///  - MotionCal: a Raw: line gives mx,my,mz / 10 in uT and ax,ay,az / 8192 in g; Uni:, Cal1:,
///    Cal2:, blank, comment and any other text lines are skipped (MotionCal ignores them);
///    a Raw: line that is not nine integers in int16 range is damaged.
class LineDecoder {
 public:
  /// Lines skipped, in automatic mode, before one tells the format.
  static constexpr std::size_t max_undetected_lines = 50;
  /// `columns` and `mounting` as calibrate's --columns and --mounting (CSV only); `axes`,
  /// the stream's axes, turn every reading and the accelerometer into the board frame.
  LineDecoder(StreamFormat format, std::string name, std::optional<std::string> columns,
              std::optional<std::string> mounting, std::optional<Axes> axes = std::nullopt);
  ~LineDecoder();
  DecodedLine decode(std::string_view line, std::size_t number);
  /// automatic until the first meaningful line.
  StreamFormat format() const { return format_; }
  /// "MotionCal Raw: lines" or "CSV mx,my,mz", for messages and the view.
  std::string describe() const;
  /// The columns as the calibration's input.columns names them.
  std::string columns() const;
  int sensors() const { return layout_.sensors() > 0 ? layout_.sensors() : 1; }
  /// Automatic, when no line has told the format yet: why the first line that could have is
  /// no CSV header (empty when there was none).
  const std::string& undetected_error() const { return first_error_; }

 private:
  void start(std::string_view line, std::size_t number);
  DecodedLine csv_record(std::string_view line, std::size_t number);
  DecodedLine motioncal_line(std::string_view line, std::size_t number);

  StreamFormat format_;
  std::string name_;
  std::optional<std::string> columns_, mounting_;
  std::optional<Axes> axes_;
  std::unique_ptr<CsvReader> csv_;
  Layout layout_;
  std::unique_ptr<EpochParser> parser_;
  std::string header_text_;
  std::size_t undetected_ = 0;  // lines that told no format (automatic)
  std::string first_error_;     // why the first of them is no CSV header
};

/// A bounded, direction-balanced sample of the stream for the figures that need samples (the
/// fitness, the coverage, the fit condition): up to per_bin samples in each of the library's
/// DirectionCoverage bins, by the direction a calibration gives them (before the first fit, a
/// provisional one: the samples' mean as the offset). A full bin keeps a uniform random choice
/// of the samples that fell in it (reservoir sampling). Each bin also counts the samples that
/// fell in it (its weight); rebin() moves the kept samples, with their share of the weights,
/// to the bins of a new calibration. capacity samples at most (108 KiB), whatever the stream's
/// length.
class Reservoir {
 public:
  static constexpr int per_bin = 8;
  static constexpr std::size_t capacity =
      static_cast<std::size_t>(per_bin) * DirectionCoverage::bins;

  explicit Reservoir(std::uint64_t seed = 1);
  void add(const Eigen::Vector3d& m, const Eigen::Vector3d& acc);
  /// Sorts the kept samples into the bins of `cal`'s calibrated directions.
  void rebin(const Calibration<double>& cal);
  const Calibration<double>& frame() const { return frame_; }
  std::size_t size() const;
  /// The kept samples (raw) and their accelerometer readings (NaN when none), in bin order.
  void samples(std::vector<Eigen::Vector3d>& raw, std::vector<Eigen::Vector3d>& acc) const;
  /// Samples that fell in each bin (band · sectors + sector), shared out by rebin().
  const std::array<double, DirectionCoverage::bins>& weights() const { return weight_; }

 private:
  struct Slot {
    Eigen::Vector3d m, acc;
  };
  void insert(int bin, const Slot& s, double weight);
  Calibration<double> frame_;
  std::array<std::array<Slot, per_bin>, DirectionCoverage::bins> slots_;
  std::array<std::uint8_t, DirectionCoverage::bins> fill_{};
  std::array<double, DirectionCoverage::bins> weight_{};
  std::mt19937_64 rng_;
};

/// When a calibration is good enough to write: the fit is the library's (status ok, with its
/// limits on the kept samples), its direction coverage reaches min_coverage, and its fitness
/// passes (Fitness::Level::pass), or with max_fitness is at most that (in the fitness's unit).
struct LiveCriteria {
  double min_coverage = 0.4;
  std::optional<double> max_fitness;
};

/// The fit's state after a solve.
struct LiveState {
  /// As calibrate's: status, count, rejections, excitation, fit_field_norm; on ok the
  /// calibration (the given F, or det Cinv = 1), noise_variance and, assessed, the quality
  /// over the reservoir's samples.
  magarray::CalibrateSummary<double> summary;
  bool fitted = false;  ///< a calibration the library accepts (status ok)
  Fitness fitness;
  bool coverage_ok = false, fitness_ok = false, met = false;
  std::string coverage_warning;  ///< coverage_warning() of the fit: empty when enough
  std::string fitness_reason;    ///< why the fitness does not pass: empty when it does
  std::string why_not;           ///< when not met: every reason, as sentences
  std::uint64_t reservoir_samples = 0;
};

/// The streaming fit of `magarray live`: the library's consistent estimator with the options
/// calibrate --method consistent gives it (CalibrateOptions::consistent_options), fed one
/// sample at a time; memory O(1) in the stream's length (the estimator's sums, the running
/// mean and spread for the provisional F, the Reservoir). solve() is the fit pass's end of
/// calibrate(): F (given, or the samples' RMS spread), the solve, det Cinv = 1 when F is not
/// given, the figures over the reservoir and the limits on them (CalibrateOptions::check).
/// calibrate's robust pass and converter-limit scan need passes over the whole log, which a
/// stream does not have: live has neither.
class LiveFit {
 public:
  LiveFit(const magarray::CalibrateOptions<double>& options, std::string unit,
          LiveCriteria criteria);
  /// One sample; the estimator counts what it refuses (non-finite, out of range). Solves
  /// when the count reaches a power of two from 32 on, so that the reservoir is soon binned by
  /// a fit.
  void add(const Eigen::Vector3d& m, const Eigen::Vector3d& acc);
  const LiveState& solve();
  const LiveState& state() const { return state_; }
  const Reservoir& reservoir() const { return reservoir_; }
  const magarray::CalibrateOptions<double>& options() const { return options_; }
  const std::string& unit() const { return unit_; }
  void set_unit(std::string unit) { unit_ = std::move(unit); }
  const LiveCriteria& criteria() const { return criteria_; }
  std::uint64_t count() const { return est_.count(); }
  const Rejections& rejections() const { return est_.rejections(); }
  /// The calibration file of the last solve (fitted): calibrate's layout, method consistent,
  /// the quality figures over the reservoir.
  CalibrationFile file(int sensors) const;

 private:
  magarray::CalibrateOptions<double> options_;
  std::string unit_;
  LiveCriteria criteria_;
  ConsistentEstimator<double> est_;
  std::array<RunningStats<double>, 3> axis_;  // of the accepted samples: mean, spread
  Reservoir reservoir_;
  bool have_fit_ = false;  // the reservoir is binned by a fit (not the provisional frame)
  LiveState state_;
  std::vector<Eigen::Vector3d> raw_, acc_;  // the reservoir's samples at the last solve
};

/// Counts of the lines of a stream, for the view and the status lines.
struct LiveCounts {
  std::uint64_t lines = 0;    ///< lines read
  std::uint64_t records = 0;  ///< data lines: samples, refused and damaged records
  std::uint64_t skipped = 0;  ///< lines of other kinds
  std::uint64_t refused = 0;  ///< records without a reading (empty, NaN cells)
  std::uint64_t damaged = 0;  ///< malformed records
  std::map<std::string, std::uint64_t> skipped_by_kind, refused_by_reason;
};

/// What the view shows besides the fit.
struct LiveView {
  std::string source, format, output;
  double elapsed = 0;  ///< seconds since the start
  double lines_per_second = 0;
  LiveCounts counts;
  std::uint64_t writes = 0;           ///< times the output was written
  double last_write = -1;             ///< elapsed at the last write (-1: never)
  std::uint64_t written_count = 0;    ///< samples of the calibration last written
  std::vector<std::string> messages;  ///< the latest damaged-line messages
  std::string end;                    ///< how the run ended, for the last frame ("" while it runs)
};

/// The terminal view: `width` columns, lines separated by '\n' (no escapes). The coverage map
/// is DirectionCoverage's 12 bands (rows, +z at the top) by 24 sectors (columns, azimuth
/// atan2(y, x) from -180 degrees, two characters each): '.' a bin never visited, '+' 1 to 9
/// samples, '*' 10 to 99, '#' 100 or more.
std::string live_screen(const LiveFit& fit, const LiveView& view, int width);

/// The one-line status of a run without a terminal.
std::string live_status_line(const LiveFit& fit, const LiveView& view);

/// The map's character for a bin: never visited, or the samples that fell in it.
char coverage_char(bool visited, double samples);

}  // namespace magarray::tool
