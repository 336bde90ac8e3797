// `magarray report`: plots (gnuplot), an index.md and an interactive index.html for a log and a
// calibration, or the coverage of a log alone.
// GCC 12 at -O1 with the sanitizers and Eigen's debug checks (scripts/test's second pass) warns
// that the AKF's State "may be used uninitialized" inside Eigen's check_for_aliasing where this
// file instantiates magarray::calibrate; every member of State has an initializer. A false
// positive of this compiler in this file only.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include "atomic_file.hpp"
#include "commands.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "json_io.hpp"
#include "layout.hpp"
#include "log.hpp"
#include "quality.hpp"
#include "report_html.hpp"

#include <magarray/calibrate.hpp>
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
#include <map>
#include <memory>
#include <optional>
#include <sstream>

extern char** environ;

namespace magarray::tool {

namespace {

constexpr double pi = 3.14159265358979323846;

std::string gp_quote(const std::string& s) {
  std::string out = "'";
  for (char c : s) out += c == '\'' ? std::string("''") : std::string(1, c);
  return out + "'";
}

/// A label from the files (the unit) as a gnuplot string: gp_quote() with control characters
/// made '?', so that it can neither end the string nor the script's line.
std::string gp_text(std::string s) {
  for (char& c : s)
    if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) c = '?';
  return gp_quote(s);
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

/// Runs gnuplot on `script`, its output to `log` (a file made already).
void run_gnuplot(const std::string& log, const std::string& script) {
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_TRUNC, 0666);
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
    throw SystemError("gnuplot failed:\n" + ss.str());
  }
}

/// Every file report writes under `dir`, for check_outputs() before anything is read. Without
/// a calibration only the coverage plot and its data.
std::vector<std::string> report_files(const std::string& dir, const std::string& ext,
                                      bool calibrated) {
  std::vector<std::string> f{dir + "/index.md", dir + "/index.html"};
  for (const char* name : {"projections", "magnitude", "coverage"})
    if (calibrated || std::string(name) == "coverage") f.push_back(dir + "/" + name + "." + ext);
  for (const char* name :
       {"samples.dat", "magnitude.dat", "ellipse_xy.dat", "ellipse_xz.dat", "ellipse_yz.dat",
        "circle.dat", "coverage.dat", "plots.gp", "gnuplot.log"}) {
    const std::string n = name;
    if (calibrated || n == "coverage.dat" || n == "plots.gp" || n == "gnuplot.log")
      f.push_back(dir + "/plot-data/" + n);
  }
  return f;
}

/// The outputs of one report, written in full before any appears: every file is an
/// AtomicFile committed only after gnuplot succeeded, the plots are temporaries renamed then,
/// and the directories this run made are removed again when it fails (or is killed), so a
/// failed run leaves no output directory and changes no file of an existing one.
class ReportOutputs {
 public:
  ReportOutputs(const std::string& dir, const std::string& ext)
      : dir_(dir),
        pdir_(dir + "/plot-data"),
        ext_(ext),
        out_dir_(make_temporary_directory(dir_)),
        plot_dir_(make_temporary_directory(pdir_)) {}

  const std::string& plot_dir() const { return pdir_; }

  /// A data file for gnuplot: plot-data/`name` on commit(); gnuplot reads the returned path
  /// (the temporary, or a scratch copy when the output is a device or FIFO written through).
  std::string data(const std::string& name, const std::string& content) {
    files_.push_back(std::make_unique<AtomicFile>(pdir_ + "/" + name));
    files_.back()->write(content);
    files_.back()->close();
    if (!files_.back()->temp_path().empty()) return files_.back()->temp_path();
    return scratch(name, content);
  }

  /// A file no output becomes: removed when the run ends, whatever the outcome.
  std::string scratch(const std::string& name, const std::string& content) {
    scratch_.push_back(std::make_unique<AtomicFile>(pdir_ + "/." + name + ".scratch"));
    scratch_.back()->write(content);
    scratch_.back()->close();
    return scratch_.back()->temp_path();
  }

  /// A plot gnuplot writes: the temporary it writes to.
  std::string plot(const std::string& name) {
    plots_.push_back(std::make_unique<TemporaryPath>(pdir_ + "/" + name + "." + ext_ + ".tmp"));
    plot_names_.push_back(name);
    return plots_.back()->path();
  }

  /// A file committed last of all (index.md, index.html, plots.gp, gnuplot.log).
  void text(const std::string& path, const std::string& content) {
    last_.push_back(std::make_unique<AtomicFile>(path));
    last_.back()->write(content);
    last_.back()->close();
  }

  /// Puts everything in place: plots, data, then the files written by text().
  void commit() {
    for (std::size_t i = 0; i < plots_.size(); ++i) place_plot(*plots_[i], plot_names_[i]);
    for (auto& f : files_) f->commit();
    for (auto& f : last_) f->commit();
    if (plot_dir_) plot_dir_->release();
    if (out_dir_) out_dir_->release();
  }

 private:
  void place_plot(TemporaryPath& tmp, const std::string& name) {
    const std::string to = dir_ + "/" + name + "." + ext_;
    // As every output: a symlink's target is replaced (keeping its mode), a device or FIFO
    // written through.
    const OutputTarget t = resolve_output(to);
    if ((t.kind == OutputTarget::create || t.kind == OutputTarget::replace) &&
        std::rename(tmp.path().c_str(), t.file.c_str()) == 0) {
      tmp.release();
      if (t.kind == OutputTarget::replace) ::chmod(t.file.c_str(), t.mode);
      return;
    }
    std::ifstream plot(tmp.path(), std::ios::binary);
    std::stringstream ss;
    ss << plot.rdbuf();
    write_file_atomic(to, ss.str());  // through, or another file system
    tmp.remove();
  }

  std::string dir_, pdir_, ext_;
  // Declared first: destroyed last, after the files in them are gone.
  std::unique_ptr<TemporaryPath> out_dir_, plot_dir_;  // null: there already
  std::vector<std::unique_ptr<AtomicFile>> files_, scratch_, last_;
  std::vector<std::unique_ptr<TemporaryPath>> plots_;
  std::vector<std::string> plot_names_;
};

/// The calibration whose directions the coverage map shows when none is given: the library's
/// default fit (consistent, F unknown), or, when the motion is too weak for one, a sphere
/// about the middle of each axis's range. `how` says which, for index.md.
Calibration<double> provisional_calibration(const std::vector<Eigen::Vector3d>& samples,
                                            std::string& how) {
  CalibrateSummary<double> summary;
  if (magarray::calibrate(magarray::CalibrateOptions<double>{}, samples.begin(), samples.end(),
                          &summary) == Status::ok) {
    how = "a provisional fit (the consistent estimator, F unknown)";
    return summary.calibration;
  }
  Eigen::Vector3d lo = samples.front(), hi = samples.front();
  for (const auto& m : samples) {
    lo = lo.cwiseMin(m);
    hi = hi.cwiseMax(m);
  }
  const Eigen::Vector3d c = 0.5 * (lo + hi);
  const double r = std::max(0.5 * (hi - lo).maxCoeff(), 1e-300);
  how = std::string("directions from the middle of each axis's range (no fit: ") +
        magarray::to_string(summary.status) + ")";
  return Calibration<double>{Eigen::Matrix3d::Identity(), c, Eigen::Matrix3d::Identity(), r};
}

std::string coverage_data(const CoverageMap& map) {
  std::string m = "# azimuth_deg z category count (category 0: never, 1: one sample, 2: more)\n";
  constexpr int bands = DirectionCoverage::bands, sectors = DirectionCoverage::sectors;
  for (int b = 0; b < bands; ++b) {
    for (int sct = 0; sct < sectors; ++sct) {
      const double az = -180.0 + (sct + 0.5) * 360.0 / sectors;
      const double z = -1.0 + (b + 0.5) * 2.0 / bands;
      const auto cnt = map[static_cast<std::size_t>(b * sectors + sct)];
      const int cat = cnt == 0 ? 0 : cnt == 1 ? 1 : 2;
      m += number_text(az) + " " + number_text(z) + " " + std::to_string(cat) + " " +
           std::to_string(cnt) + "\n";
    }
    m += "\n";
  }
  return m;
}

/// The gnuplot script. `file` maps a data file's name to the path gnuplot reads, `out` a
/// plot's name to the file it writes: the temporaries for the run, the final names for the
/// plots.gp kept beside the data (run from plot-data/).
template <class File, class Out>
std::string plot_script(bool calibrated, const std::string& ext, const std::string& unit,
                        bool have_t, const Quality& q, File file, Out out) {
  const std::string term = ext == "png" ? "pngcairo size 1500,1040 font 'sans,11'"
                                        : "svg size 1500,1040 dynamic font 'sans,11'";
  const std::string term_small = ext == "png" ? "pngcairo size 1200,600 font 'sans,11'"
                                              : "svg size 1200,600 dynamic font 'sans,11'";
  std::string gp;
  if (calibrated) {
    gp += "set terminal " + term + "\nset output " + gp_quote(out("projections")) + "\n";
    // One legend for the six panels (the multiplot title), and six panels of one size: the
    // same square window in every raw panel and in every calibrated one, fixed margins.
    gp +=
        "set multiplot layout 2,3 title 'top: raw samples (blue) and the outline of the "
        "fitted ellipsoid (red);  bottom: calibrated samples / F (green) and the unit circle "
        "(red)'\n";
    gp += "set size ratio -1\nset grid\nunset key\n";
    gp += "set lmargin 9\nset rmargin 2\nset tmargin 1.5\nset bmargin 3.5\n";
    const char* ax[3] = {"x", "y", "z"};
    const int pairs[3][2] = {{0, 1}, {0, 2}, {1, 2}};
    const char* names[3] = {"xy", "xz", "yz"};
    for (int p = 0; p < 3; ++p) {
      const int i = pairs[p][0], j = pairs[p][1];
      gp += "set xrange [raw_lo" + std::to_string(i) + ":raw_hi" + std::to_string(i) +
            "]\nset yrange [raw_lo" + std::to_string(j) + ":raw_hi" + std::to_string(j) + "]\n";
      gp += "set xlabel " + gp_text("raw " + std::string(ax[i]) + " (" + unit + ")") +
            "\nset ylabel " + gp_text("raw " + std::string(ax[j]) + " (" + unit + ")") + "\n";
      gp += "plot " + gp_quote(file("samples.dat")) + " using " + std::to_string(i + 1) + ":" +
            std::to_string(j + 1) + " with points pt 7 ps 0.25 lc rgb '#1f77b4', " +
            gp_quote(file(std::string("ellipse_") + names[p] + ".dat")) +
            " using 1:2 with lines lw 2 lc rgb '#d62728'\n";
    }
    gp += "set xrange [-1.3:1.3]\nset yrange [-1.3:1.3]\n";
    for (int p = 0; p < 3; ++p) {
      const int i = pairs[p][0], j = pairs[p][1];
      gp += "set xlabel 'calibrated " + std::string(ax[i]) + " / F'\nset ylabel 'calibrated " +
            ax[j] + " / F'\n";
      gp += "plot " + gp_quote(file("samples.dat")) + " using " + std::to_string(i + 4) + ":" +
            std::to_string(j + 4) + " with points pt 7 ps 0.25 lc rgb '#2ca02c', " +
            gp_quote(file("circle.dat")) + " using 1:2 with lines lw 2 lc rgb '#d62728'\n";
    }
    gp += "unset multiplot\nset output\nreset\n";
    gp += "set terminal " + term_small + "\nset output " + gp_quote(out("magnitude")) + "\n";
    gp += "set title 'Calibrated magnitude |m|/F over " +
          std::string(have_t ? "time" : "the samples") + " (relative std " +
          fmt("%.3f", 100 * q.magnitude_rel_std) + " %)'\n";
    gp += "set grid\nset xlabel '" + std::string(have_t ? "t" : "sample") +
          "'\nset ylabel 'magnitude / reference'\n";
    gp += "set key top right box opaque\n";
    gp += "plot " + gp_quote(file("magnitude.dat")) +
          " using 1:3 with lines lc rgb '#aaaaaa' title 'raw |m - b| / its mean', " +
          gp_quote(file("magnitude.dat")) +
          " using 1:2 with lines lw 1.5 lc rgb '#1f77b4' title 'calibrated |m| / F', "
          "1 with lines dt 2 lc rgb '#d62728' title '1'\n";
    gp += "set output\nreset\n";
  }
  gp += "set terminal " + term_small + "\nset output " + gp_quote(out("coverage")) + "\n";
  gp += "set title 'Direction coverage of the " +
        std::string(calibrated ? "calibrated" : "provisionally calibrated") +
        " field: " + fmt("%.1f", 100 * q.direction_coverage) +
        " % of 288 equal-area bins visited (white: never; orange: one sample; blue: more)'\n";
  gp += "set xlabel 'azimuth atan2(y, x) (deg)'\nset ylabel 'z = sin(elevation)'\n";
  gp += "set xrange [-180:180]\nset yrange [-1:1]\nset xtics 45\nset ytics 0.5\nunset key\n";
  gp += "unset colorbox\nset cbrange [0:2]\n";
  gp +=
      "set palette defined (0 'white', 0.999 'white', 1 '#fdae6b', 1.999 '#fdae6b', 2 "
      "'#3182bd')\n";
  gp += "plot " + gp_quote(file("coverage.dat")) + " using 1:2:3 with image\nset output\n";
  return gp;
}

/// The page's summary table: the figures index.md gives, the fitness with its verdict and the
/// coverage warning as calibrate states them, the calibration's own members.
std::vector<HtmlReport::Row> summary_rows(const ReportOptions& o, const std::string& columns,
                                          const LogData& data,
                                          const std::optional<CalibrationFile>& calib,
                                          const Calibration<double>& cal,
                                          const CalibrationQuality<double>& lib, const Quality& q,
                                          const RunningStats<double>& raw_radius,
                                          std::size_t stride) {
  std::vector<HtmlReport::Row> rows;
  const std::string u = calib && !calib->unit.empty() ? " " + calib->unit : "";
  auto vec = [](const Eigen::Vector3d& v) {
    return "[" + fmt("%.6g", v(0)) + ", " + fmt("%.6g", v(1)) + ", " + fmt("%.6g", v(2)) + "]";
  };
  const std::size_t n = data.samples.size();
  rows.push_back({"samples",
                  std::to_string(n) + " used of " + std::to_string(data.rows) + " rows, " +
                      std::to_string(data.rejected_total()) + " rejected",
                  ""});
  rows.push_back({"columns", columns, ""});
  if (calib) {
    rows.push_back({"method", calib->method, ""});
    rows.push_back({"unit", calib->unit.empty() ? "not given" : calib->unit, ""});
    const Fitness f = fitness_of(lib, cal.field_norm, calib->unit);
    rows.push_back({"fitness (RMS of |m| − F)",
                    fmt("%.3g", f.value) + " " + (f.unit.empty() ? "data units" : f.unit) + ": " +
                        fitness_verdict(f),
                    f.level == Fitness::Level::pass   ? "pass"
                    : f.level == Fitness::Level::warn ? "warn"
                                                      : "fail"});
    rows.push_back({"|m| relative std", fmt("%.3f", 100 * q.magnitude_rel_std) + " %", ""});
    rows.push_back({"raw |m̃ − b| relative std",
                    fmt("%.3f", 100 * raw_radius.std() / raw_radius.mean()) + " %", ""});
  }
  const std::string warning =
      coverage_warning(default_min_coverage, lib,
                       magarray::sample_statistics(data.samples.begin(), data.samples.end())
                           .excitation(cal.field_norm));
  rows.push_back({"direction coverage",
                  fmt("%.1f", 100 * q.direction_coverage) + " % of " +
                      std::to_string(DirectionCoverage::bins) + " bins" +
                      (warning.empty() ? "" : "\nwarning: " + warning),
                  warning.empty() ? "" : "warn"});
  if (calib) {
    rows.push_back({"fit condition", fmt("%.3g", q.fit_condition), ""});
    if (q.field_gravity_cos_mean)
      rows.push_back({"dip angle",
                      fmt("%.2f", dip_angle_deg(*q.field_gravity_cos_mean)) +
                          "° (cos(field, accelerometer) std " +
                          fmt("%.5f", *q.field_gravity_cos_std) + " over " +
                          std::to_string(q.field_gravity_samples) + " samples)",
                      ""});
    if (calib->noise_sigma)
      rows.push_back({"noise σ per sensor",
                      fmt("%.4g", *calib->noise_sigma) + u + " (" + calib->noise_sigma_source + ")",
                      ""});
    if (const auto& a = calib->noise_sigma_axes)
      rows.push_back({"noise σ per axis (x, y, z)",
                      fmt("%.4g", (*a)(0)) + ", " + fmt("%.4g", (*a)(1)) + ", " +
                          fmt("%.4g", (*a)(2)) + u + " (" + calib->noise_sigma_source + ")",
                      ""});
    rows.push_back(
        {"F (field norm)",
         fmt("%.6g", cal.field_norm) + u +
             (calib->field_norm_source.empty() ? "" : " (" + calib->field_norm_source + ")"),
         ""});
    rows.push_back({"b", vec(cal.b) + u, "mono"});
    std::string c;
    for (int r = 0; r < 3; ++r)
      c += (r ? "\n" : "") + vec(Eigen::Vector3d(cal.Cinv.row(r).transpose()));
    rows.push_back({"Cinv", c, "mono"});
  }
  rows.push_back({"shown",
                  std::to_string((n + stride - 1) / stride) + " of " + std::to_string(n) +
                      " samples" + (stride > 1 ? " (one in " + std::to_string(stride) + ")" : "") +
                      ", --max-points " + std::to_string(o.max_points),
                  ""});
  return rows;
}

}  // namespace

void run_report(const ReportOptions& o) {
  if (o.format != "png" && o.format != "svg")
    throw InputError("--format: " + quote(o.format) + " is not png or svg");
  if (is_standard_output(o.output_dir))
    throw InputError("-o: report writes a directory of files, not standard output ('-')");
  const bool calibrated = !o.calibration.empty();
  const std::string ext = o.format;
  check_outputs({o.input.log, o.calibration, o.input.mounting.value_or("")},
                report_files(o.output_dir, ext, calibrated),
                {o.output_dir, o.output_dir + "/plot-data"});
  std::optional<CalibrationFile> calib;
  if (calibrated) calib = read_calibration(o.calibration);
  OpenedLog in(o.input);
  if (calib && in.layout.sensors() != calib->sensors)
    throw InputError(o.input.log + ": the log has " + std::to_string(in.layout.sensors()) +
                     " sensor(s) but " + o.calibration + " calibrates the average of " +
                     std::to_string(calib->sensors));
  // The log turned into the board frame, where the calibration is (docs/cli.md, "Frames").
  if (calib) axes_with_calibration(in.read, *calib, o.calibration);
  const LogData data = read_log(in.csv, in.layout, in.read);
  if (data.samples.empty()) throw InputError(o.input.log + ": no usable samples");
  std::string provisional;
  const Calibration<double> cal =
      calib ? calib->cal : provisional_calibration(data.samples, provisional);
  const CalibrationQuality<double> lib =
      calibration_quality(cal, data.samples.begin(), data.samples.end());
  const Quality q = quality_of(lib, cal, data.samples, data.acc);
  const CoverageMap coverage = coverage_map(cal, data.samples);

  ReportOutputs outs(o.output_dir, ext);
  std::map<std::string, std::string> run_path;  // data file -> what gnuplot reads
  const std::size_t n = data.samples.size();
  bool have_t = false;
  for (double t : data.t) have_t = have_t || std::isfinite(t);
  RunningStats<double> raw_radius;
  for (const auto& m : data.samples) raw_radius.add((m - cal.b).norm());
  std::string windows;  // the raw panels' common square window, as gnuplot variables
  // Samples: decimated for the scatter plots and the page, denser for the time series plot.
  const std::size_t stride = std::max<std::size_t>(1, (n + o.max_points - 1) / o.max_points);
  if (calibrated) {
    const std::size_t stride_t = std::max<std::size_t>(1, (n + 20000 - 1) / 20000);
    double half = 0;
    for (const auto& m : data.samples) half = std::max(half, (m - cal.b).cwiseAbs().maxCoeff());
    for (int a = 0; a < 3; ++a) {
      windows += "raw_lo" + std::to_string(a) + " = " + number_text(cal.b(a) - 1.05 * half) +
                 "\nraw_hi" + std::to_string(a) + " = " + number_text(cal.b(a) + 1.05 * half) +
                 "\n";
    }
    std::string s = "# raw_x raw_y raw_z cal_x/F cal_y/F cal_z/F\n";
    for (std::size_t k = 0; k < n; k += stride) {
      const Eigen::Vector3d& r = data.samples[k];
      const Eigen::Vector3d c = cal.apply(r) / cal.field_norm;
      s += number_text(r(0)) + " " + number_text(r(1)) + " " + number_text(r(2)) + " " +
           number_text(c(0)) + " " + number_text(c(1)) + " " + number_text(c(2)) + "\n";
    }
    run_path["samples.dat"] = outs.data("samples.dat", s);
    s = "# time |m|/F |raw-b|/mean\n";
    for (std::size_t k = 0; k < n; k += stride_t) {
      const double x = have_t ? data.t[k] : static_cast<double>(k);
      s += number_text(x) + " " + number_text(cal.apply(data.samples[k]).norm() / cal.field_norm) +
           " " + number_text((data.samples[k] - cal.b).norm() / raw_radius.mean()) + "\n";
    }
    run_path["magnitude.dat"] = outs.data("magnitude.dat", s);
    const int pairs[3][2] = {{0, 1}, {0, 2}, {1, 2}};
    const char* names[3] = {"xy", "xz", "yz"};
    for (int p = 0; p < 3; ++p) {
      const std::string name = std::string("ellipse_") + names[p] + ".dat";
      run_path[name] = outs.data(name, ellipse_outline(cal, pairs[p][0], pairs[p][1]));
    }
    std::string c;
    for (int k = 0; k <= 360; ++k)
      c += number_text(std::cos(2 * pi * k / 360.0)) + " " +
           number_text(std::sin(2 * pi * k / 360.0)) + "\n";
    run_path["circle.dat"] = outs.data("circle.dat", c);
  }
  run_path["coverage.dat"] = outs.data("coverage.dat", coverage_data(coverage));

  const std::string u =
      calib ? (calib->unit.empty() ? "raw units" : calib->unit) : std::string("raw units");
  std::map<std::string, std::string> run_plot;
  for (const char* f : {"projections", "magnitude", "coverage"})
    if (calibrated || std::string(f) == "coverage") run_plot[f] = outs.plot(f);
  const std::string run_gp = windows + plot_script(
                                           calibrated, ext, u, have_t, q,
                                           [&](const std::string& f) { return run_path.at(f); },
                                           [&](const std::string& f) { return run_plot.at(f); });
  const std::string kept_gp =
      "# Run from this directory: gnuplot plots.gp\n" + windows +
      plot_script(
          calibrated, ext, u, have_t, q, [](const std::string& f) { return f; },
          [&](const std::string& f) { return "../" + f + "." + ext; });
  const std::string log_path = outs.scratch("gnuplot.log", "");
  run_gnuplot(log_path, outs.scratch("plots.gp", run_gp));
  std::string gnuplot_log;
  {
    std::ifstream in_log(log_path);
    std::stringstream ss;
    ss << in_log.rdbuf();
    gnuplot_log = ss.str();
  }
  outs.text(outs.plot_dir() + "/plots.gp", kept_gp);
  outs.text(outs.plot_dir() + "/gnuplot.log", gnuplot_log);

  std::string md = "# magarray calibration report\n\n";
  md += "Log `" + o.input.log + "`: " + std::to_string(data.rows) + " rows, " + std::to_string(n) +
        " samples used, " + std::to_string(data.rejected_total()) + " rejected; " +
        in.layout.describe(in.csv.header()) + ".\n";
  if (calib) {
    md += "Calibration `" + o.calibration + "`: method " + calib->method + ", unit " +
          (calib->unit.empty() ? "not given" : calib->unit) +
          ", field norm F = " + fmt("%.6g", cal.field_norm) +
          (calib->field_norm_source.empty() ? "" : " (" + calib->field_norm_source + ")") + ".\n\n";
  } else {
    md += "No calibration given: the motion only, the field's directions taken from " +
          provisional + ". Check the coverage before calibrating.\n\n";
  }
  md += "| figure (on this log) | value |\n| --- | --- |\n";
  if (calib) {
    md += "| relative std of the calibrated magnitude | " + fmt("%.3f", 100 * q.magnitude_rel_std) +
          " % |\n";
    md += "| relative std of the raw distance to b | " +
          fmt("%.3f", 100 * raw_radius.std() / raw_radius.mean()) + " % |\n";
  }
  md += "| direction coverage | " + fmt("%.1f", 100 * q.direction_coverage) + " % of 288 bins |\n";
  if (calib) {
    md += "| fit condition | " + fmt("%.3g", q.fit_condition) + " |\n";
    if (calib->noise_sigma)
      md += "| noise σ per sensor (" + calib->noise_sigma_source + ") | " +
            fmt("%.4g", *calib->noise_sigma) + " " + (calib->unit.empty() ? "" : calib->unit) +
            " |\n";
    if (const auto& a = calib->noise_sigma_axes)
      md += "| noise σ per axis x, y, z (" + calib->noise_sigma_source + ") | " +
            fmt("%.4g", (*a)(0)) + ", " + fmt("%.4g", (*a)(1)) + ", " + fmt("%.4g", (*a)(2)) + " " +
            (calib->unit.empty() ? "" : calib->unit) + " |\n";
    if (q.field_gravity_cos_std)
      md += "| cos(field, accelerometer): mean, std | " + fmt("%.5f", *q.field_gravity_cos_mean) +
            ", " + fmt("%.5f", *q.field_gravity_cos_std) + " |\n";
    md += "\nb = [" + fmt("%.6g", cal.b(0)) + ", " + fmt("%.6g", cal.b(1)) + ", " +
          fmt("%.6g", cal.b(2)) + "]\n\n";
    md +=
        "## Raw and calibrated samples\n\nRaw samples in the three axis-pair projections with "
        "the outline of the fitted ellipsoid, and the calibrated samples (divided by F) with the "
        "unit circle.\n\n";
    md += "![projections](projections." + ext + ")\n\n";
    md += "## Calibrated magnitude\n\n![magnitude](magnitude." + ext + ")\n\n";
  } else {
    md += "\n";
  }
  md +=
      "## Direction coverage\n\nEach cell is one of 288 equal-area bins of the field direction: "
      "white cells were never visited, orange ones once; turn the board so the field passes "
      "through them.\n\n";
  md += "![coverage](coverage." + ext + ")\n\n";
  md += "Plot data and the gnuplot script are in `plot-data/`.\n";
  outs.text(o.output_dir + "/index.md", md);

  HtmlReport page;
  page.log = o.input.log;
  page.calibration = o.calibration;
  if (calib) {
    page.method = calib->method;
    page.unit = calib->unit;
  } else {
    page.note = "The field's directions are taken from " + provisional +
                "; check the coverage before calibrating";
  }
  page.calibrated = calibrated;
  page.field_norm = cal.field_norm;
  page.b = cal.b;
  // A map of the unit sphere onto the ellipsoid (m̃ − b)ᵀR(m̃ − b) = F²: L Lᵀ = F² R⁻¹, from R,
  // whatever the gauge of C̄⁻¹ (Cholesky factors, as ellipse_outline's).
  page.ellipsoid = Eigen::LLT<Eigen::Matrix3d>(cal.field_norm * cal.field_norm *
                                               cal.R.llt().solve(Eigen::Matrix3d::Identity()))
                       .matrixL();
  page.samples = n;
  page.stride = stride;
  for (std::size_t k = 0; k < n; k += stride) {
    page.raw.push_back(data.samples[k]);
    if (calibrated) page.cal.push_back(cal.apply(data.samples[k]));
    if (have_t) page.t.push_back(data.t[k]);
  }
  page.coverage = coverage;
  page.coverage_share = q.direction_coverage;
  if (calibrated) page.residual = residual_map(cal, data.samples);
  for (const char* f : {"projections", "magnitude", "coverage"})
    if (calibrated || std::string(f) == "coverage")
      page.plots.push_back(std::string(f) + "." + ext);
  page.summary = summary_rows(o, in.layout.describe(in.csv.header()), data, calib, cal, lib, q,
                              raw_radius, stride);
  outs.text(o.output_dir + "/index.html", html_report(page));
  outs.commit();
}

}  // namespace magarray::tool
