// libFuzzer target: the command-line program's CSV log reader, column detection, and the
// calibrate -> JSON -> apply pipeline on the log.
//
// Input: the CSV file itself, optionally preceded by a byte 0x01 and one line of
// command-line options separated by ';' (method=akf, columns=mx=A,my=B,mz=C,
// field-norm=1.5, noise-sigma=0.01, unit=uT, strict).
#include "fuzz_util.hpp"
#include "invariants.hpp"

#include "commands.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "json_io.hpp"
#include "layout.hpp"
#include "log.hpp"

#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace {

using namespace magarray;
using namespace magarray::tool;
namespace fs = std::filesystem;

/// A private directory for the program's output files, on tmpfs when there is one.
struct OutputDir {
  fs::path path;
  OutputDir() {
    std::error_code ec;
    fs::path base = fs::exists("/dev/shm", ec) ? fs::path("/dev/shm") : fs::temp_directory_path();
    std::string t = (base / "magarray-fuzz-csv-XXXXXX").string();
    if (!::mkdtemp(t.data())) {
      std::perror("mkdtemp");
      std::abort();
    }
    path = t;
  }
  ~OutputDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
};

struct CliOptions {
  std::string method = "consistent";
  std::optional<std::string> columns;
  std::optional<double> field_norm, noise_sigma;
  std::string unit;
  bool strict = false;
};

/// Splits off the optional option line; returns where the CSV starts.
std::size_t parse_prefix(const std::uint8_t* data, std::size_t size, CliOptions& o) {
  if (size == 0 || data[0] != 0x01) return 0;
  std::size_t nl = 1;
  while (nl < size && data[nl] != '\n') ++nl;
  const std::string line(reinterpret_cast<const char*>(data) + 1, nl - 1);
  std::size_t pos = 0;
  while (pos <= line.size()) {
    const std::size_t semi = std::min(line.find(';', pos), line.size());
    const std::string item = line.substr(pos, semi - pos);
    pos = semi + 1;
    const std::size_t eq = item.find('=');
    const std::string key = item.substr(0, eq);
    const std::string value = eq == std::string::npos ? "" : item.substr(eq + 1);
    double v = 0;
    if (key == "method")
      o.method = value;
    else if (key == "columns")
      o.columns = value;
    else if (key == "unit")
      o.unit = value;
    else if (key == "strict")
      o.strict = true;
    else if (key == "field-norm" && parse_double(value, v))
      o.field_norm = v;
    else if (key == "noise-sigma" && parse_double(value, v))
      o.noise_sigma = v;
    if (semi >= line.size()) break;
  }
  return nl < size ? nl + 1 : size;
}

std::string lower(std::string s) {
  for (auto& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

/// Column roles found without --columns name the columns they came from.
void check_layout(const CsvReader& csv, const Layout& L, bool explicit_columns) {
  const auto& h = csv.header();
  MAGARRAY_FUZZ_CHECK(L.sensors() >= 1 && L.sensors() <= max_sensors);
  MAGARRAY_FUZZ_CHECK(L.array || L.sensors() == 1);
  for (const auto& t : L.mag)
    for (auto i : t) MAGARRAY_FUZZ_CHECK(i < h.size());
  if (L.t) MAGARRAY_FUZZ_CHECK(*L.t < h.size());
  if (L.acc)
    for (auto i : *L.acc) MAGARRAY_FUZZ_CHECK(i < h.size());
  (void)L.describe(h);
  if (explicit_columns) return;
  for (int s = 0; s < L.sensors(); ++s)
    for (int a = 0; a < 3; ++a) {
      const std::string n =
          lower(h[L.mag[static_cast<std::size_t>(s)][static_cast<std::size_t>(a)]]);
      const char axis = static_cast<char>('x' + a);
      if (!L.array) {
        MAGARRAY_FUZZ_CHECK(n == std::string("m") + axis);
      } else {
        // m<digits>_<axis>, the digits naming sensor s (leading zeros allowed)
        MAGARRAY_FUZZ_CHECK(n.size() >= 4 && n[0] == 'm' && n[n.size() - 2] == '_' &&
                            n.back() == axis);
        MAGARRAY_FUZZ_CHECK(std::atoi(n.substr(1, n.size() - 3).c_str()) == s);
      }
    }
}

bool same_double(double a, double b) { return a == b || (std::isnan(a) && std::isnan(b)); }

/// read_log against a plain re-reading of the file: the same rows, the epochs with an
/// empty or non-finite magnetometer cell refused and counted by reason, every other
/// epoch kept with its line, t, accelerometer, per-sensor readings and their average.
void check_log(const std::string& path, const Layout& L, const LogData& d) {
  CsvReader csv(path);
  const int N = L.sensors();
  const std::size_t n = d.samples.size();
  MAGARRAY_FUZZ_CHECK(d.line.size() == n && d.t.size() == n && d.acc.size() == n &&
                      d.sensors.size() == n);
  std::uint64_t rows = 0;
  std::size_t k = 0;
  std::map<std::string, std::uint64_t> rejected;
  while (csv.next()) {
    ++rows;
    bool all = true, non_finite = false;
    std::vector<Eigen::Vector3d> cells(static_cast<std::size_t>(N));
    for (int i = 0; i < N; ++i)
      for (int a = 0; a < 3; ++a) {
        const Cell c = csv.number(L.mag[static_cast<std::size_t>(i)][static_cast<std::size_t>(a)]);
        cells[static_cast<std::size_t>(i)](a) = c.value;
        if (c.kind != Cell::number) all = false;
        if (c.kind == Cell::non_finite) non_finite = true;
      }
    if (!all) {
      ++rejected[non_finite ? "non-finite cell" : "empty cell"];
      continue;
    }
    MAGARRAY_FUZZ_CHECK(k < n);
    MAGARRAY_FUZZ_CHECK(d.line[k] == csv.line());
    MAGARRAY_FUZZ_CHECK(d.sensors[k].size() == static_cast<std::size_t>(N));
    for (int i = 0; i < N; ++i)
      MAGARRAY_FUZZ_CHECK(d.sensors[k][static_cast<std::size_t>(i)] ==
                          cells[static_cast<std::size_t>(i)]);
    for (int a = 0; a < 3; ++a) {
      long double sum = 0, bound = 0;
      for (const auto& c : cells) {
        sum += c(a);
        bound += std::fabs(static_cast<long double>(c(a)));
      }
      const double got = d.samples[k](a);
      if (N == 1) {
        MAGARRAY_FUZZ_CHECK(got == cells[0](a));
      } else if (bound <= std::numeric_limits<double>::max() / 2) {
        // The unified average (eq. 10): finite, and exact to a few roundings.
        MAGARRAY_FUZZ_CHECK(std::isfinite(got));
        const long double tol = (2 * N + 8) * std::numeric_limits<double>::epsilon() * bound / N +
                                (4 * N + 4) * std::numeric_limits<double>::min();
        MAGARRAY_FUZZ_CHECK(std::fabs(got - sum / N) <= tol);
      }
    }
    double t = std::numeric_limits<double>::quiet_NaN();
    if (L.t) {
      const Cell c = csv.number(*L.t);
      if (c.finite()) t = c.value;
    }
    MAGARRAY_FUZZ_CHECK(same_double(d.t[k], t));
    Eigen::Vector3d acc = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
    if (L.acc) {
      bool ok = true;
      for (int a = 0; a < 3; ++a) {
        const Cell c = csv.number((*L.acc)[static_cast<std::size_t>(a)]);
        ok = ok && c.finite();
        acc(a) = c.value;
      }
      if (!ok) acc.setConstant(std::numeric_limits<double>::quiet_NaN());
    }
    for (int a = 0; a < 3; ++a) MAGARRAY_FUZZ_CHECK(same_double(d.acc[k](a), acc(a)));
    ++k;
  }
  MAGARRAY_FUZZ_CHECK(rows == d.rows);
  MAGARRAY_FUZZ_CHECK(k == n);
  MAGARRAY_FUZZ_CHECK(rejected == d.rejected);
  MAGARRAY_FUZZ_CHECK(d.rejected_total() + n == d.rows);
}

/// The reader, the layout and read_log, plain and --strict.
void check_reading(const std::string& path, const CliOptions& o) {
  std::optional<LogData> plain;
  Layout layout;
  try {
    CsvReader csv(path);
    MAGARRAY_FUZZ_CHECK(!csv.header().empty() && csv.header_line() >= 1);
    for (std::size_t i = 0; i < csv.header().size(); ++i) {
      MAGARRAY_FUZZ_CHECK(!csv.header()[i].empty());
      MAGARRAY_FUZZ_CHECK(csv.header_column(i) >= 1);
      if (i) MAGARRAY_FUZZ_CHECK(csv.header_column(i) > csv.header_column(i - 1));
    }
    layout = detect_layout(csv, o.columns);
    check_layout(csv, layout, o.columns.has_value());
    ReadOptions ro;
    ro.keep_sensors = true;
    plain = read_log(csv, layout, ro);
    MAGARRAY_FUZZ_CHECK(csv.bytes_read() <= csv.file_size() + 1);
  } catch (const InputError& e) {
    if (fuzz::verbose()) std::fprintf(stderr, "read: %s\n", e.what());
    return;
  }
  if (fuzz::verbose())
    std::fprintf(stderr, "read: %d sensor(s), %llu rows, %zu samples, %llu rejected\n",
                 layout.sensors(), static_cast<unsigned long long>(plain->rows),
                 plain->samples.size(), static_cast<unsigned long long>(plain->rejected_total()));
  check_log(path, layout, *plain);
  // --strict refuses exactly the logs in which read_log refused an epoch, and reads
  // the others the same.
  try {
    CsvReader csv(path);
    ReadOptions ro;
    ro.strict = true;
    const LogData s = read_log(csv, detect_layout(csv, o.columns), ro);
    MAGARRAY_FUZZ_CHECK(plain->rejected_total() == 0);
    MAGARRAY_FUZZ_CHECK(s.rows == plain->rows && s.line == plain->line);
    MAGARRAY_FUZZ_CHECK(s.samples.size() == plain->samples.size());
    for (std::size_t k = 0; k < s.samples.size(); ++k)
      MAGARRAY_FUZZ_CHECK(
          std::memcmp(s.samples[k].data(), plain->samples[k].data(), 3 * sizeof(double)) == 0);
  } catch (const InputError&) {
    MAGARRAY_FUZZ_CHECK(plain->rejected_total() > 0);
  }
}

/// `magarray calibrate` on the log; when it writes a calibration, the program must read
/// that file back.
void check_calibrate(const std::string& path, const CliOptions& o, const fs::path& dir) {
  CalibrateOptions co;
  co.input.log = path;
  co.output = (dir / "cal.json").string();
  co.method = o.method;
  co.field_norm = o.field_norm;
  co.noise_sigma = o.noise_sigma;
  co.unit = o.unit;
  co.input.columns = o.columns;
  co.input.strict = o.strict;
  co.quiet = true;
  try {
    run_calibrate(co);
  } catch (const InputError& e) {
    if (fuzz::verbose()) std::fprintf(stderr, "calibrate: error: %s\n", e.what());
    return;
  } catch (const RefusedError& e) {
    if (fuzz::verbose()) std::fprintf(stderr, "calibrate: refused: %s\n", e.what());
    return;
  }
  if (fuzz::verbose()) std::fprintf(stderr, "calibrate (%s): ok\n", o.method.c_str());
  CalibrationFile c;
  try {
    c = read_calibration(co.output);
  } catch (const InputError& e) {
    fuzz::finding(
        (std::string("calibrate writes a file that read_calibration refuses: ") + e.what()).c_str(),
        __FILE__, __LINE__);
  }
  fuzz::check_calibration(c.cal, c.cal.field_norm);
  if (o.field_norm) MAGARRAY_FUZZ_CHECK(c.cal.field_norm == *o.field_norm);
  MAGARRAY_FUZZ_CHECK(c.used + c.rejected == c.rows);
  MAGARRAY_FUZZ_CHECK(c.used >= 1);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static fuzz::MemFile file("log.csv");
  static OutputDir dir;
  fuzz::expect_only_input_errors([&] {
    CliOptions o;
    const std::size_t start = parse_prefix(data, size, o);
    file.write(data + start, size - start);
    check_reading(file.path(), o);
    check_calibrate(file.path(), o, dir.path);
  });
  return 0;
}
