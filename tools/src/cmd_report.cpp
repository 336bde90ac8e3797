// `magarray report`: plots (gnuplot) and an index.md for a log and a calibration.
#include "atomic_file.hpp"
#include "commands.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "json_io.hpp"
#include "layout.hpp"
#include "log.hpp"
#include "quality.hpp"

#include <magarray/metrics.hpp>

#include <Eigen/Cholesky>

#include <fcntl.h>
#include <spawn.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <sstream>

extern char** environ;

namespace magarray::tool {

namespace {

constexpr double pi = 3.14159265358979323846;

void make_dir(const std::string& d) {
  if (::mkdir(d.c_str(), 0777) != 0 && errno != EEXIST)
    throw SystemError(d + ": cannot create directory: " + std::strerror(errno));
  struct stat st {};
  if (::stat(d.c_str(), &st) != 0 || !S_ISDIR(st.st_mode))
    throw SystemError(d + ": not a directory");
}

std::string gp_quote(const std::string& s) {
  std::string out = "'";
  for (char c : s) out += c == '\'' ? std::string("''") : std::string(1, c);
  return out + "'";
}

std::string fmt(const char* f, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, v);
  return buf;
}

/// Outline of the ellipsoid (m̃ − b)ᵀR(m̃ − b) = F² projected on axes (i, j):
/// the ellipse b_ij + L [cos t, sin t], L Lᵀ = F² (R⁻¹)_ij.
std::string ellipse_outline(const Calibration<double>& cal, int i, int j) {
  const Eigen::Matrix3d Rinv = cal.R.llt().solve(Eigen::Matrix3d::Identity());
  Eigen::Matrix2d P;
  P << Rinv(i, i), Rinv(i, j), Rinv(j, i), Rinv(j, j);
  const Eigen::Matrix2d L =
      Eigen::LLT<Eigen::Matrix2d>(P * cal.field_norm * cal.field_norm).matrixL();
  std::string s;
  for (int k = 0; k <= 360; ++k) {
    const double t = 2 * pi * k / 360.0;
    const Eigen::Vector2d p =
        Eigen::Vector2d(cal.b(i), cal.b(j)) + L * Eigen::Vector2d(std::cos(t), std::sin(t));
    s += number_text(p(0)) + " " + number_text(p(1)) + "\n";
  }
  return s;
}

void run_gnuplot(const std::string& dir, const std::string& script) {
  const std::string log = dir + "/gnuplot.log";
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0666);
  posix_spawn_file_actions_adddup2(&fa, 1, 2);
  std::string prog = "gnuplot";
  std::vector<char*> argv{prog.data(), const_cast<char*>(script.c_str()), nullptr};
  pid_t pid = 0;
  const int rc = ::posix_spawnp(&pid, "gnuplot", &fa, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&fa);
  if (rc != 0)
    throw SystemError("cannot run gnuplot (" + std::string(std::strerror(rc)) +
                      "); install it (Debian: gnuplot-nox)");
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {}
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    std::ifstream in(log);
    std::stringstream ss;
    ss << in.rdbuf();
    throw SystemError("gnuplot failed on " + script + ":\n" + ss.str());
  }
}

/// Every file report writes under `dir`, for check_outputs() before anything is read.
std::vector<std::string> report_files(const std::string& dir, const std::string& ext) {
  std::vector<std::string> f{dir + "/index.md"};
  for (const char* name : {"projections", "magnitude", "coverage"})
    f.push_back(dir + "/" + name + "." + ext);
  for (const char* name :
       {"samples.dat", "magnitude.dat", "ellipse_xy.dat", "ellipse_xz.dat", "ellipse_yz.dat",
        "circle.dat", "coverage.dat", "plots.gp", "gnuplot.log"})
    f.push_back(dir + "/plot-data/" + name);
  return f;
}

}  // namespace

void run_report(const ReportOptions& o) {
  if (o.format != "png" && o.format != "svg")
    throw InputError("--format: " + quote(o.format) + " is not png or svg");
  if (is_standard_output(o.output_dir))
    throw InputError("-o: report writes a directory of files, not standard output ('-')");
  check_outputs({o.input.log, o.calibration, o.input.mounting.value_or("")},
                report_files(o.output_dir, o.format), {o.output_dir, o.output_dir + "/plot-data"});
  const CalibrationFile calib = read_calibration(o.calibration);
  OpenedLog in(o.input);
  if (in.layout.sensors() != calib.sensors)
    throw InputError(o.input.log + ": the log has " + std::to_string(in.layout.sensors()) +
                     " sensor(s) but " + o.calibration + " calibrates the average of " +
                     std::to_string(calib.sensors));
  const LogData data = read_log(in.csv, in.layout, in.read);
  if (data.samples.empty()) throw InputError(o.input.log + ": no usable samples");
  const Calibration<double>& cal = calib.cal;
  const Quality q = compute_quality(cal, data.samples, data.acc);

  make_dir(o.output_dir);
  const std::string pdir = o.output_dir + "/plot-data";
  make_dir(pdir);

  // Samples: decimated for the scatter plots, denser for the time series.
  const std::size_t n = data.samples.size();
  const std::size_t stride = std::max<std::size_t>(1, (n + o.max_points - 1) / o.max_points);
  const std::size_t stride_t = std::max<std::size_t>(1, (n + 20000 - 1) / 20000);
  bool have_t = false;
  for (double t : data.t) have_t = have_t || std::isfinite(t);
  RunningStats<double> raw_radius;
  for (const auto& m : data.samples) raw_radius.add((m - cal.b).norm());
  {
    std::string s = "# raw_x raw_y raw_z cal_x/F cal_y/F cal_z/F\n";
    for (std::size_t k = 0; k < n; k += stride) {
      const Eigen::Vector3d& r = data.samples[k];
      const Eigen::Vector3d c = cal.apply(r) / cal.field_norm;
      s += number_text(r(0)) + " " + number_text(r(1)) + " " + number_text(r(2)) + " " +
           number_text(c(0)) + " " + number_text(c(1)) + " " + number_text(c(2)) + "\n";
    }
    write_file_atomic(pdir + "/samples.dat", s);
    s = "# time |m|/F |raw-b|/mean\n";
    for (std::size_t k = 0; k < n; k += stride_t) {
      const double x = have_t ? data.t[k] : static_cast<double>(k);
      s += number_text(x) + " " + number_text(cal.apply(data.samples[k]).norm() / cal.field_norm) +
           " " + number_text((data.samples[k] - cal.b).norm() / raw_radius.mean()) + "\n";
    }
    write_file_atomic(pdir + "/magnitude.dat", s);
    const int pairs[3][2] = {{0, 1}, {0, 2}, {1, 2}};
    const char* names[3] = {"xy", "xz", "yz"};
    for (int p = 0; p < 3; ++p)
      write_file_atomic(pdir + "/ellipse_" + names[p] + ".dat",
                        ellipse_outline(cal, pairs[p][0], pairs[p][1]));
    std::string c;
    for (int k = 0; k <= 360; ++k)
      c += number_text(std::cos(2 * pi * k / 360.0)) + " " +
           number_text(std::sin(2 * pi * k / 360.0)) + "\n";
    write_file_atomic(pdir + "/circle.dat", c);
    const CoverageMap map = coverage_map(cal, data.samples);
    std::string m = "# azimuth_deg z log10(1+count)\n";
    constexpr int bands = DirectionCoverage::bands, sectors = DirectionCoverage::sectors;
    for (int b = 0; b < bands; ++b) {
      for (int sct = 0; sct < sectors; ++sct) {
        const double az = -180.0 + (sct + 0.5) * 360.0 / sectors;
        const double z = -1.0 + (b + 0.5) * 2.0 / bands;
        const auto cnt = map[static_cast<std::size_t>(b * sectors + sct)];
        m += number_text(az) + " " + number_text(z) + " " +
             number_text(std::log10(1.0 + static_cast<double>(cnt))) + "\n";
      }
      m += "\n";
    }
    write_file_atomic(pdir + "/coverage.dat", m);
  }

  const std::string ext = o.format;
  const std::string term = o.format == "png" ? "pngcairo size 1500,1000 font 'sans,11'"
                                             : "svg size 1500,1000 dynamic font 'sans,11'";
  const std::string term_small = o.format == "png" ? "pngcairo size 1200,600 font 'sans,11'"
                                                   : "svg size 1200,600 dynamic font 'sans,11'";
  const std::string u = calib.unit.empty() ? "raw units" : calib.unit;
  std::string gp;
  gp += "cd " + gp_quote(pdir) + "\n";
  gp += "set terminal " + term + "\nset output 'projections." + ext + ".tmp'\n";
  // No overall title: each panel's key says what it shows (raw + fit, calibrated + unit circle).
  gp += "set multiplot layout 2,3\n";
  gp += "set size ratio -1\nset grid\nset key above horizontal maxrows 1\n";
  const char* ax[3] = {"x", "y", "z"};
  const int pairs[3][2] = {{0, 1}, {0, 2}, {1, 2}};
  const char* names[3] = {"xy", "xz", "yz"};
  for (int p = 0; p < 3; ++p) {
    const int i = pairs[p][0], j = pairs[p][1];
    gp += "set xlabel 'raw " + std::string(ax[i]) + " (" + u + ")'\nset ylabel 'raw " + ax[j] +
          " (" + u + ")'\n";
    gp += "plot 'samples.dat' using " + std::to_string(i + 1) + ":" + std::to_string(j + 1) +
          " with points pt 7 ps 0.25 lc rgb '#1f77b4' title 'raw', 'ellipse_" + names[p] +
          ".dat' using 1:2 with lines lw 2 lc rgb '#d62728' title 'fitted ellipsoid (outline)'\n";
  }
  for (int p = 0; p < 3; ++p) {
    const int i = pairs[p][0], j = pairs[p][1];
    gp += "set xlabel 'calibrated " + std::string(ax[i]) + " / F'\nset ylabel 'calibrated " +
          ax[j] + " / F'\n";
    gp +=
        "plot 'samples.dat' using " + std::to_string(i + 4) + ":" + std::to_string(j + 4) +
        " with points pt 7 ps 0.25 lc rgb '#2ca02c' title 'calibrated', 'circle.dat' using 1:2 with lines "
        "lw 2 lc rgb '#d62728' title 'unit circle'\n";
  }
  gp += "unset multiplot\nset output\n";
  gp +=
      "set size noratio\nset terminal " + term_small + "\nset output 'magnitude." + ext + ".tmp'\n";
  gp += "set title 'Calibrated magnitude |m|/F over " +
        std::string(have_t ? "time" : "the samples") + " (relative std " +
        fmt("%.3f", 100 * q.magnitude_rel_std) + " %)'\n";
  gp += "set xlabel '" + std::string(have_t ? "t" : "sample") +
        "'\nset ylabel 'magnitude / reference'\n";
  gp += "set key top right box opaque\n";
  gp +=
      "plot 'magnitude.dat' using 1:3 with lines lc rgb '#aaaaaa' title 'raw |m - b| / its mean', "
      "'magnitude.dat' using 1:2 with lines lw 1.5 lc rgb '#1f77b4' title 'calibrated |m| / F', "
      "1 with lines dt 2 lc rgb '#d62728' title '1'\n";
  gp += "set output\n";
  gp += "set terminal " + term_small + "\nset output 'coverage." + ext + ".tmp'\n";
  gp += "set title 'Direction coverage of the calibrated field: " +
        fmt("%.1f", 100 * q.direction_coverage) +
        " % of 288 equal-area bins visited (white: never)'\n";
  gp += "set xlabel 'azimuth atan2(y, x) (deg)'\nset ylabel 'z = sin(elevation)'\n";
  gp += "set xrange [-180:180]\nset yrange [-1:1]\nset xtics 45\nset ytics 0.5\nunset key\n";
  gp += "set palette defined (0 'white', 0.0001 '#deebf7', 1 '#6baed6', 2 '#08306b')\n";
  gp += "set cblabel 'log10(1 + samples)'\nset cbrange [0:*]\n";
  gp += "plot 'coverage.dat' using 1:2:3 with image\nset output\n";
  write_file_atomic(pdir + "/plots.gp", gp);
  // gnuplot's outputs are temporaries until renamed into place: removed on a failure or a
  // fatal signal.
  std::vector<std::unique_ptr<TemporaryPath>> plots;
  for (const char* f : {"projections", "magnitude", "coverage"})
    plots.push_back(std::make_unique<TemporaryPath>(pdir + "/" + f + "." + ext + ".tmp"));
  run_gnuplot(pdir, pdir + "/plots.gp");
  for (std::size_t i = 0; i < plots.size(); ++i) {
    const char* f[] = {"projections", "magnitude", "coverage"};
    const std::string to = o.output_dir + "/" + f[i] + "." + ext;
    // As every output: a symlink's target is replaced (keeping its mode), a device or FIFO
    // written through.
    const OutputTarget t = resolve_output(to);
    if (t.kind == OutputTarget::create || t.kind == OutputTarget::replace) {
      if (std::rename(plots[i]->path().c_str(), t.file.c_str()) != 0)
        throw SystemError(to + ": cannot write: " + std::strerror(errno));
      plots[i]->release();
      if (t.kind == OutputTarget::replace) ::chmod(t.file.c_str(), t.mode);
    } else {
      std::ifstream plot(plots[i]->path(), std::ios::binary);
      std::stringstream ss;
      ss << plot.rdbuf();
      write_file_atomic(to, ss.str());
      plots[i]->remove();
    }
  }

  std::string md = "# magarray calibration report\n\n";
  md += "Log `" + o.input.log + "`: " + std::to_string(data.rows) + " rows, " + std::to_string(n) +
        " samples used, " + std::to_string(data.rejected_total()) + " rejected; " +
        in.layout.describe(in.csv.header()) + ".\n";
  md += "Calibration `" + o.calibration + "`: method " + calib.method + ", unit " +
        (calib.unit.empty() ? "not given" : calib.unit) +
        ", field norm F = " + fmt("%.6g", cal.field_norm) +
        (calib.field_norm_source.empty() ? "" : " (" + calib.field_norm_source + ")") + ".\n\n";
  md += "| figure (on this log) | value |\n| --- | --- |\n";
  md += "| relative std of the calibrated magnitude | " + fmt("%.3f", 100 * q.magnitude_rel_std) +
        " % |\n";
  md += "| relative std of the raw distance to b | " +
        fmt("%.3f", 100 * raw_radius.std() / raw_radius.mean()) + " % |\n";
  md += "| direction coverage | " + fmt("%.1f", 100 * q.direction_coverage) + " % of 288 bins |\n";
  md += "| fit condition | " + fmt("%.3g", q.fit_condition) + " |\n";
  if (calib.noise_sigma)
    md += "| noise σ per sensor (" + calib.noise_sigma_source + ") | " +
          fmt("%.4g", *calib.noise_sigma) + " " + (calib.unit.empty() ? "" : calib.unit) + " |\n";
  if (q.field_gravity_cos_std)
    md += "| cos(field, accelerometer): mean, std | " + fmt("%.5f", *q.field_gravity_cos_mean) +
          ", " + fmt("%.5f", *q.field_gravity_cos_std) + " |\n";
  md += "\nb = [" + fmt("%.6g", cal.b(0)) + ", " + fmt("%.6g", cal.b(1)) + ", " +
        fmt("%.6g", cal.b(2)) + "]\n\n";
  md +=
      "## Raw and calibrated samples\n\nRaw samples in the three axis-pair projections with the outline of the "
      "fitted ellipsoid, and the calibrated samples (divided by F) with the unit circle.\n\n";
  md += "![projections](projections." + ext + ")\n\n";
  md += "## Calibrated magnitude\n\n![magnitude](magnitude." + ext + ")\n\n";
  md +=
      "## Direction coverage\n\nEach cell is one of 288 equal-area bins of the calibrated field direction; "
      "white cells were never visited: turn the board so the field passes through them.\n\n";
  md += "![coverage](coverage." + ext + ")\n\n";
  md += "Plot data and the gnuplot script are in `plot-data/`.\n";
  write_file_atomic(o.output_dir + "/index.md", md);
}

}  // namespace magarray::tool
