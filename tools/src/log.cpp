// Reading logs into samples (see log.hpp).
#include "log.hpp"

#include "errors.hpp"
#include "json_io.hpp"
#include "sensor_count.hpp"

#include <magarray/array_model.hpp>

#include <sys/stat.h>

#include <array>
#include <cmath>
#include <fstream>
#include <limits>

namespace magarray::tool {

namespace {

std::uint64_t total(const std::map<std::string, std::uint64_t>& by_reason) {
  std::uint64_t n = 0;
  for (const auto& [k, v] : by_reason) n += v;
  return n;
}

}  // namespace

std::uint64_t LogData::rejected_total() const { return total(rejected); }
std::uint64_t ReadCounts::rejected_total() const { return total(rejected); }

namespace {

constexpr double nan = std::numeric_limits<double>::quiet_NaN();

/// Parses one magnetometer triple. Returns false (and counts why in `reason`)
/// when a cell is empty or NaN/Inf; under strict that is an error.
bool read_triple(const CsvReader& csv, const std::array<std::size_t, 3>& f, bool strict,
                 Eigen::Vector3d& out, const char*& reason) {
  bool ok = true;
  for (int a = 0; a < 3; ++a) {
    const std::size_t i = f[static_cast<std::size_t>(a)];
    const Cell c = csv.number(i);  // throws on a malformed number
    if (c.kind == Cell::number) {
      out(a) = c.value;
      continue;
    }
    if (strict)
      throw InputError(csv.where(i) +
                       (c.kind == Cell::empty
                            ? "empty cell"
                            : "non-finite value " + quote(std::string(csv.field(i)))) +
                       " in column " + quote(csv.header()[i]) + " (--strict)");
    if (c.kind == Cell::non_finite || reason == nullptr)
      reason = c.kind == Cell::empty ? "empty cell" : "non-finite cell";
    ok = false;
  }
  return ok;
}

ReadOptions read_options(const LogInput& input, const Layout& layout) {
  ReadOptions ro;
  ro.strict = input.strict;
  if (input.mounting) ro.mounting = read_mounting(*input.mounting, layout.sensors());
  if (const auto axes = axes_of(input.frame, input.axes)) set_axes(ro, *axes);
  return ro;
}

}  // namespace

void set_axes(ReadOptions& options, const Axes& axes) {
  const Eigen::Matrix3d A = axes.map.matrix<double>();
  for (Eigen::Matrix3d& C : options.mounting) C = A * C * A.transpose();
  options.axes = axes;
}

void axes_with_calibration(ReadOptions& options, const CalibrationFile& calib,
                           const std::string& calibration_path) {
  if (options.axes && !calib.log_axes)
    throw InputError(calibration_path +
                     " has no log_axes: it is in the axes of the log it was fitted to, which "
                     "--frame and --axes cannot name; calibrate with --frame or --axes, or "
                     "leave them out here");
  if (!options.axes && calib.log_axes) set_axes(options, *calib.log_axes);
}

OpenedLog::OpenedLog(const LogInput& input)
    : csv(input.log, positional_columns(input.columns)),
      layout(detect_layout(csv, input.columns)),
      read(read_options(input, layout)) {}

namespace {

/// EpochParser for N sensors: the SensorArray built once, its buffers reused per record.
template <int N>
class ArrayEpochParser final : public EpochParser::Impl {
 public:
  ArrayEpochParser(const Layout& layout, const ReadOptions& opt)
      : layout_(layout),
        strict_(opt.strict),
        turn_(opt.axes.has_value()),
        gyro_scale_(opt.gyro_scale),
        A_(turn_ ? opt.axes->map.matrix<double>() : Eigen::Matrix3d::Identity()),
        array_(mountings(opt)) {
    e_.sensors = sensors_.data();
    e_.n_sensors = N;
  }

  const Epoch* parse(const CsvReader& csv, const char*& why) override {
    const char* reason = nullptr;
    valid_.reset();  // a record that throws part-way leaves no sensor of the last one whole
    for (int i = 0; i < N; ++i) {
      Eigen::Vector3d m = Eigen::Vector3d::Constant(nan);
      const bool ok =
          read_triple(csv, layout_.mag[static_cast<std::size_t>(i)], strict_, m, reason);
      readings_.col(i) = turn_ ? Eigen::Vector3d(A_ * m) : m;  // into the board frame
      sensors_[static_cast<std::size_t>(i)] = readings_.col(i);
      valid_[static_cast<std::size_t>(i)] = ok;
    }
    e_.t = nan;
    if (layout_.t) {
      const Cell c = csv.number(*layout_.t);
      if (c.finite()) e_.t = c.value;
    }
    e_.acc.setConstant(nan);
    if (layout_.acc) {
      for (int a = 0; a < 3; ++a) {
        const Cell c = csv.number((*layout_.acc)[static_cast<std::size_t>(a)]);
        if (c.finite()) e_.acc(a) = c.value;
      }
      if (!e_.acc.allFinite()) e_.acc.setConstant(nan);
      if (turn_) e_.acc = A_ * e_.acc;
    }
    e_.gyro.setConstant(nan);
    if (layout_.gyro) {
      for (int a = 0; a < 3; ++a) {
        const Cell c = csv.number((*layout_.gyro)[static_cast<std::size_t>(a)]);
        if (c.finite()) e_.gyro(a) = c.value * gyro_scale_;
      }
      if (!e_.gyro.allFinite()) e_.gyro.setConstant(nan);
      if (turn_) e_.gyro = A_ * e_.gyro;
    }
    const Status st = array_.average(readings_, valid_, e_.sample);
    if (st != Status::ok) {
      why = reason ? reason : to_string(st);
      return nullptr;
    }
    e_.line = csv.line();
    return &e_;
  }

  EpochParser::Record record() const override { return EpochParser::Record{sensors_.data(), N}; }
  bool whole(int i) const override { return valid_[static_cast<std::size_t>(i)]; }

 private:
  using Array = SensorArray<double, N>;
  static typename Array::Mountings mountings(const ReadOptions& opt) {
    typename Array::Mountings mounts;
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i)
      mounts[i] = opt.mounting.empty() ? Eigen::Matrix3d::Identity() : opt.mounting[i];
    return mounts;
  }

  const Layout& layout_;
  bool strict_;
  bool turn_;          ///< the log's axes were given (ReadOptions::axes)
  double gyro_scale_;  ///< the gyroscope cells to rad/s
  Eigen::Matrix3d A_;  ///< their map to the board frame
  Array array_;
  typename Array::Readings readings_;
  typename Array::Mask valid_;
  std::array<Eigen::Vector3d, static_cast<std::size_t>(N)> sensors_;
  Epoch e_;
};

}  // namespace

EpochParser::EpochParser(const Layout& layout, const ReadOptions& opt) {
  const int n = layout.sensors();
  if (!opt.mounting.empty() && static_cast<int>(opt.mounting.size()) != n)
    throw InputError("--mounting gives " + std::to_string(opt.mounting.size()) + " rotations for " +
                     std::to_string(n) + " sensors");
  with_sensor_count(n, [&](auto N_) {
    impl_ = std::make_unique<ArrayEpochParser<decltype(N_)::value>>(layout, opt);
  });
}

EpochParser::~EpochParser() = default;

ReadCounts read_epochs(CsvReader& csv, const Layout& layout, const ReadOptions& opt,
                       const std::function<void(const Epoch&)>& each) {
  ReadCounts counts;
  EpochParser parser(layout, opt);
  std::uint64_t row = 0;
  while (csv.next()) {
    ++row;
    const char* why = nullptr;
    if (const Epoch* e = parser.parse(csv, why))
      each(*e);
    else
      counts.rejected[why]++;
    if (opt.progress && (row & 1023u) == 0)
      opt.progress->update(static_cast<double>(csv.bytes_read()) /
                           static_cast<double>(std::max<std::uint64_t>(csv.file_size(), 1)));
  }
  counts.rows = row;
  if (opt.progress) opt.progress->update(1.0);
  return counts;
}

LogData read_log(CsvReader& csv, const Layout& layout, const ReadOptions& opt) {
  LogData d;
  d.layout = layout;
  ReadCounts counts = read_epochs(csv, layout, opt, [&](const Epoch& e) {
    d.samples.push_back(e.sample);
    d.line.push_back(e.line);
    d.t.push_back(e.t);
    d.acc.push_back(e.acc);
    d.gyro.push_back(e.gyro);
    if (opt.keep_sensors) d.sensors.emplace_back(e.sensors, e.sensors + e.n_sensors);
  });
  d.rows = counts.rows;
  d.rejected = std::move(counts.rejected);
  return d;
}

std::vector<Eigen::Matrix3d> read_mounting(const std::string& path, int sensors) {
  const nlohmann::json j = parse_json_file(path);
  if (!j.is_object() || !j.contains("mounting") || !j["mounting"].is_array())
    throw InputError(path + ": expected an object with a \"mounting\" array of 3x3 rotations");
  const auto& a = j["mounting"];
  if (static_cast<int>(a.size()) != sensors)
    throw InputError(path + ": \"mounting\" has " + std::to_string(a.size()) +
                     " rotations; the log has " + std::to_string(sensors) + " sensors");
  std::vector<Eigen::Matrix3d> out;
  for (std::size_t i = 0; i < a.size(); ++i) {
    const Eigen::Matrix3d M = json_matrix3(a[i], path, "/mounting/" + std::to_string(i));
    if ((M.transpose() * M - Eigen::Matrix3d::Identity()).norm() > 1e-6 || M.determinant() < 0)
      throw InputError(path + ": /mounting/" + std::to_string(i) + " is not a rotation matrix");
    out.push_back(M);
  }
  return out;
}

double estimate_rows(const std::string& path) {
  // Only a regular file can be looked at twice: a pipe's lines would be consumed here.
  struct stat st {};
  if (path == "-" || ::stat(path.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) return 0;
  std::ifstream in(path, std::ios::binary);
  if (!in) return 0;
  in.seekg(0, std::ios::end);
  const double size = static_cast<double>(in.tellg());
  in.seekg(0, std::ios::beg);
  std::string line;
  double bytes = 0;
  int lines = 0;
  while (lines < 1000 && std::getline(in, line)) {
    bytes += static_cast<double>(line.size() + 1);
    ++lines;
  }
  if (lines < 2 || bytes <= 0) return lines;
  return size / (bytes / lines);
}

}  // namespace magarray::tool
