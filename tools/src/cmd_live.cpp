// `magarray live`: a stream of readings in, a live view on the terminal, the calibration JSON out
// once it meets the criteria (docs/cli.md, "live").
#include "atomic_file.hpp"
#include "commands.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "export.hpp"
#include "json_io.hpp"
#include "live.hpp"
#include "stream.hpp"

#include <signal.h>
#include <sys/ioctl.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstring>

namespace magarray::tool {

namespace {

using Clock = std::chrono::steady_clock;

/// How often the fit is solved (and the view redrawn), and the least time between writes.
constexpr auto solve_interval = std::chrono::milliseconds(250);
constexpr auto write_interval = std::chrono::seconds(1);
constexpr auto status_interval = std::chrono::seconds(1);
/// Damaged lines listed on stderr; the rest are counted.
constexpr std::uint64_t max_listed_damaged = 100;
/// Damaged lines the view shows (the latest).
constexpr std::size_t view_messages = 3;

volatile std::sig_atomic_t interrupted = 0;

extern "C" void on_sigint(int sig) { interrupted = sig; }

/// SIGINT, SIGTERM and SIGHUP set `interrupted` to their number (no SA_RESTART, so that a
/// wait returns) while the object lives, so that the run ends as at the end of the stream: the
/// final write, and a serial port's settings put back. A signal ignored when the program
/// started (nohup, a background job) stays so. The handlers it replaces
/// (install_signal_cleanup()'s) are put back on release(), before the last write, so that a
/// second signal then removes the temporary file and ends the program.
class SigintFlag {
 public:
  SigintFlag() {
    for (std::size_t i = 0; i < signals.size(); ++i) {
      if (::sigaction(signals[i], nullptr, &old_[i]) != 0 || old_[i].sa_handler == SIG_IGN)
        continue;
      struct sigaction sa {};
      sa.sa_handler = on_sigint;
      sigemptyset(&sa.sa_mask);
      installed_[i] = ::sigaction(signals[i], &sa, nullptr) == 0;
    }
  }
  SigintFlag(const SigintFlag&) = delete;
  SigintFlag& operator=(const SigintFlag&) = delete;
  ~SigintFlag() { release(); }
  void release() {
    for (std::size_t i = 0; i < signals.size(); ++i) {
      if (installed_[i]) ::sigaction(signals[i], &old_[i], nullptr);
      installed_[i] = false;
    }
  }

 private:
  static constexpr std::array<int, 3> signals{{SIGINT, SIGTERM, SIGHUP}};
  std::array<struct sigaction, 3> old_{};
  std::array<bool, 3> installed_{{false, false, false}};
};

std::optional<StreamFormat> parse_format(const std::string& f) {
  if (f == "auto") return StreamFormat::automatic;
  if (f == "csv") return StreamFormat::csv;
  if (f == "motioncal") return StreamFormat::motioncal;
  return std::nullopt;
}

void terminal_size(int& width, int& height) {
  struct winsize ws {};
  width = 100;
  height = 40;
  if (::ioctl(STDOUT_FILENO, TIOCGWINSZ, &ws) == 0 && ws.ws_col > 0 && ws.ws_row > 0) {
    width = ws.ws_col;
    height = ws.ws_row;
  }
}

/// Writes all of `s` to fd 1 or 2, again after a Ctrl-C (EINTR: the handler is installed
/// without SA_RESTART, so that a wait for input returns). A write error on standard output is
/// a failure; on stderr the message is lost, as with fprintf.
void put(int fd, const std::string& s) {
  std::size_t done = 0;
  while (done < s.size()) {
    const ssize_t n = ::write(fd, s.data() + done, s.size() - done);
    if (n >= 0) {
      done += static_cast<std::size_t>(n);
      continue;
    }
    if (errno == EINTR) continue;
    if (fd == STDOUT_FILENO)
      throw SystemError(std::string("standard output: write failed: ") + std::strerror(errno));
    return;
  }
}

class Run {
 public:
  explicit Run(const LiveOptions& o)
      : o_(o),
        name_(display_name(o.source)),
        fit_(calibrate_options(o), o.unit, LiveCriteria{o.min_coverage, o.max_fitness}),
        decoder_(*parse_format(o.format), name_, o.columns, o.mounting, axes_of(o.frame, o.axes)),
        tty_(::isatty(STDOUT_FILENO) == 1),
        // With the view on the terminal, messages on the same terminal would be drawn over:
        // they are kept for the view and listed after its last frame.
        hold_messages_(tty_ && ::isatty(STDERR_FILENO) == 1),
        start_(Clock::now()) {
    view_.source = name_;
    view_.output = o.output;
  }

  void run() {
    LineStream in(o_.source, o_.baud, &interrupted);
    if (!in.is_open())
      throw RefusedError(name_ + ": interrupted while waiting for the stream to open; " +
                         "nothing written");
    if (tty_) put(STDOUT_FILENO, "\x1b[2J\x1b[H");
    auto next_solve = start_ + solve_interval;
    next_status_ = start_ + status_interval;
    std::string line;
    bool ended = false;
    while (!interrupted) {
      const LineStream::Result r = in.next(line, next_solve);
      if (r == LineStream::Result::line || r == LineStream::Result::overlong) {
        ++view_.counts.lines;
        if (r == LineStream::Result::overlong) {
          ++view_.counts.records;  // a damaged record, as a malformed one is
          damaged(name_ + ":" + std::to_string(in.line_number()) + ":1: line longer than " +
                  std::to_string(max_line_bytes >> 20) + " MiB");
        } else {
          take(decoder_.decode(line, in.line_number()));
        }
      } else if (r == LineStream::Result::end) {
        ended = true;
        break;
      }
      const auto now = Clock::now();
      if (now >= next_solve) {
        tick(now, false);
        next_solve = now + solve_interval;
      }
    }
    if (!in.ended().empty()) ended_why_ = in.ended();
    finish(ended);
  }

 private:
  static magarray::CalibrateOptions<double> calibrate_options(const LiveOptions& o) {
    magarray::CalibrateOptions<double> co;  // the defaults of calibrate --method consistent
    co.method = magarray::Method::consistent;
    co.field_norm = o.field_norm.value_or(0.0);
    return co;
  }

  void take(const DecodedLine& d) {
    if (decoder_.format() == StreamFormat::motioncal && !motioncal_checked_) {
      motioncal_checked_ = true;
      // Raw: counts are MotionCal's: 0.1 uT each.
      if (!o_.unit.empty() && gauss_per_unit(o_.unit) != gauss_per_unit("uT"))
        throw InputError("--unit " + quote(o_.unit) + ": " + name_ +
                         " holds MotionCal's Raw: lines, whose magnetometer counts are 0.1 uT; "
                         "leave --unit out (or give uT)");
      fit_.set_unit("uT");
    }
    view_.format = decoder_.describe();
    LiveCounts& c = view_.counts;
    switch (d.kind) {
      case DecodedLine::sample:
        ++c.records;
        fit_.add(d.m, d.acc);
        break;
      case DecodedLine::skipped:
        ++c.skipped;
        ++c.skipped_by_kind[d.what];
        break;
      case DecodedLine::refused:
        ++c.records;
        ++c.refused;
        ++c.refused_by_reason[d.what];
        break;
      case DecodedLine::damaged:
        ++c.records;
        damaged(d.what);
        break;
    }
  }

  void damaged(const std::string& message) {
    const std::uint64_t n = ++view_.counts.damaged;
    const std::string m = message + "; line skipped";
    view_.messages.push_back(m);
    if (view_.messages.size() > view_messages) view_.messages.erase(view_.messages.begin());
    if (n > max_listed_damaged) return;
    const std::string text =
        "magarray live: " + m + "\n" +
        (n == max_listed_damaged ? "magarray live: further damaged lines are counted, not listed\n"
                                 : "");
    if (hold_messages_)
      held_ += text;
    else
      put(STDERR_FILENO, text);
  }

  double seconds(Clock::time_point t) const {
    return std::chrono::duration<double>(t - start_).count();
  }

  void tick(Clock::time_point now, bool last) {
    if (fit_.count() != solved_count_ || !solved_ || last) {
      fit_.solve();
      solved_ = true;
      solved_count_ = fit_.count();
    }
    const double t = seconds(now);
    view_.elapsed = t;
    const double dt = t - rate_time_;
    if (dt >= 1.0 || last) {
      if (dt > 0)
        view_.lines_per_second = static_cast<double>(view_.counts.lines - rate_lines_) / dt;
      rate_time_ = t;
      rate_lines_ = view_.counts.lines;
    }
    if (fit_.state().met && fit_.count() != view_.written_count &&
        (view_.writes == 0 || last || now - last_write_ >= write_interval)) {
      write();
      last_write_ = now;
      view_.last_write = t;
    }
    if (tty_) {
      int width = 0, height = 0;
      terminal_size(width, height);
      std::string frame = live_screen(fit_, view_, width - 1);
      // At most the terminal's height less one line: a longer frame would scroll, and the next
      // one would no longer start at the top.
      std::string out = "\x1b[H";
      std::size_t pos = 0;
      for (int row = 0; row < height - 1 && pos < frame.size(); ++row) {
        const std::size_t nl = frame.find('\n', pos);
        out += frame.substr(pos, nl - pos) + "\x1b[K\n";
        pos = nl + 1;
      }
      put(STDOUT_FILENO, out + "\x1b[J");
    } else if (now >= next_status_ || last) {
      put(STDOUT_FILENO, live_status_line(fit_, view_) + "\n");
      next_status_ = std::max(next_status_ + status_interval, now);
    }
  }

  void write() {
    CalibrationFile f = fit_.file(decoder_.sensors());
    const LiveCounts& c = view_.counts;
    f.rows = c.records;
    f.rejected_by_reason = c.refused_by_reason;
    if (c.damaged > 0) f.rejected_by_reason["damaged line (skipped)"] = c.damaged;
    const Rejections& r = fit_.rejections();
    if (r.non_finite > 0) f.rejected_by_reason["estimator: non-finite sample"] += r.non_finite;
    if (r.out_of_range > 0)
      f.rejected_by_reason["estimator: sample out of sensor range"] += r.out_of_range;
    f.rejected = c.refused + c.damaged + r.total();
    f.log_axes = axes_of(o_.frame, o_.axes);
    f.input["file"] = o_.source;
    f.input["format"] = decoder_.describe();
    f.input["columns"] = decoder_.columns();
    if (o_.mounting) f.input["mounting"] = *o_.mounting;
    f.extra["live"] = {{"lines", c.lines},
                       {"skipped_lines", c.skipped},
                       {"quality_samples", fit_.state().reservoir_samples},
                       {"quality_over", "the reservoir: up to 8 samples per direction bin"}};
    write_file_atomic(o_.output, pretty_json(to_json(f)));
    ++view_.writes;
    view_.written_count = fit_.count();
  }

  void finish(bool ended) {
    // A Ctrl-C from here on ends the program as in every command (removing the temporary).
    sigint_.release();
    const std::string how = ended ? (ended_why_.empty() ? "end of stream" : ended_why_)
                                  : std::string(interrupted == SIGTERM  ? "interrupted (SIGTERM)"
                                                : interrupted == SIGHUP ? "interrupted (SIGHUP)"
                                                                        : "interrupted (SIGINT)");
    view_.end = "The run has ended: " + how + ".";
    if (decoder_.format() == StreamFormat::automatic && !decoder_.undetected_error().empty())
      throw InputError(decoder_.undetected_error() +
                       "; no line of the stream is a CSV header or MotionCal's (give --format, "
                       "or --columns for a stream without a header); nothing written");
    view_.format = decoder_.describe();
    tick(Clock::now(), true);
    if (!held_.empty()) put(STDERR_FILENO, held_);
    const LiveState& st = fit_.state();
    const LiveCounts& c = view_.counts;
    std::fprintf(
        stderr,
        "magarray live: %s: %s; %llu lines, %llu records, %llu used, %llu skipped, "
        "%llu damaged, %llu refused\n",
        name_.c_str(), how.c_str(), static_cast<unsigned long long>(c.lines),
        static_cast<unsigned long long>(c.records), static_cast<unsigned long long>(fit_.count()),
        static_cast<unsigned long long>(c.skipped), static_cast<unsigned long long>(c.damaged),
        static_cast<unsigned long long>(c.refused + fit_.rejections().total()));
    if (st.fitted) {
      const std::string u = fit_.unit().empty() ? "" : " " + fit_.unit();
      const Calibration<double>& cal = st.summary.calibration;
      std::fprintf(stderr, "  b = [%.6g, %.6g, %.6g]%s, F = %.6g%s (%s)\n", cal.b(0), cal.b(1),
                   cal.b(2), u.c_str(), cal.field_norm, u.c_str(),
                   o_.field_norm ? "given" : "unit determinant");
      std::fprintf(stderr, "  fitness: %.3g %s (RMS of |m| - F over %llu kept samples): %s\n",
                   st.fitness.value,
                   st.fitness.unit.empty() ? "data units" : st.fitness.unit.c_str(),
                   static_cast<unsigned long long>(st.reservoir_samples),
                   fitness_verdict(st.fitness).c_str());
      std::fprintf(stderr, "  direction coverage %.1f%% of %d bins (criterion: at least %g%%)\n",
                   100 * st.summary.quality.coverage.share(), DirectionCoverage::bins,
                   100 * o_.min_coverage);
    }
    if (st.met) {
      std::fprintf(stderr, "  wrote %s (%llu samples)\n", o_.output.c_str(),
                   static_cast<unsigned long long>(view_.written_count));
      return;
    }
    if (view_.writes > 0) {
      std::fprintf(stderr,
                   "magarray live: warning: the criteria are no longer met (%s); %s holds the "
                   "calibration of %llu samples written at %.1f s\n",
                   st.why_not.c_str(), o_.output.c_str(),
                   static_cast<unsigned long long>(view_.written_count), view_.last_write);
      return;
    }
    throw RefusedError(name_ + ": the criteria were never met, nothing written: " + st.why_not);
  }

  const LiveOptions& o_;
  std::string name_;
  LiveFit fit_;
  LineDecoder decoder_;
  bool tty_, hold_messages_;
  Clock::time_point start_, next_status_{}, last_write_{};
  SigintFlag sigint_;
  LiveView view_;
  std::string held_, ended_why_;
  bool motioncal_checked_ = false, solved_ = false;
  std::uint64_t solved_count_ = 0, rate_lines_ = 0;
  double rate_time_ = 0;
};

}  // namespace

void run_live(const LiveOptions& o) {
  if (!parse_format(o.format))
    throw InputError("--format: unknown format " + quote(o.format) + " (auto, csv, motioncal)");
  if (!o.unit.empty() && !gauss_per_unit(o.unit))
    throw InputError("--unit: " + quote(o.unit) +
                     " is not a known magnetic unit; accepted: " + known_units());
  if (o.format == "motioncal" && !o.unit.empty() && gauss_per_unit(o.unit) != gauss_per_unit("uT"))
    throw InputError("--unit " + quote(o.unit) +
                     ": MotionCal's Raw: counts are 0.1 uT; leave --unit out (or give uT)");
  if (o.format == "motioncal" && (o.columns || o.mounting))
    throw InputError("--columns and --mounting are for a CSV stream, not --format motioncal");
  if (o.columns) (void)parse_column_map(*o.columns);  // a bad map before anything is read
  if (is_standard_output(o.output))
    throw InputError(
        "-o -: live draws its view (or status lines) on standard output; give the "
        "calibration a file");
  if (!known_baud(o.baud))
    throw InputError("--baud: " + std::to_string(o.baud) +
                     " is not a serial speed (e.g. 9600, 57600, 115200, 230400, 921600)");
  check_outputs({o.source, o.mounting.value_or("")}, {o.output});
  interrupted = 0;
  Run(o).run();
}

}  // namespace magarray::tool
