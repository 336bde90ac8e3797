// The decoder, reservoir, fit and view text of `magarray live` (see live.hpp).
#include "live.hpp"

#include "commands.hpp"
#include "errors.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdarg>
#include <cstdio>

namespace magarray::tool {

namespace {

std::string format(const char* f, ...) __attribute__((format(printf, 1, 2)));
std::string format(const char* f, ...) {
  char buf[512];
  va_list ap;
  va_start(ap, f);
  std::vsnprintf(buf, sizeof buf, f, ap);
  va_end(ap);
  return buf;
}

bool starts_with(std::string_view s, std::string_view prefix) {
  return s.substr(0, prefix.size()) == prefix;
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

/// MotionCal's line tags: Raw: is the reading; Cal1:, Cal2: echo a calibration the board
/// holds; Uni: (Adafruit's sketches) holds the same reading in SI units, which MotionCal skips.
const char* motioncal_tag(std::string_view line) {
  for (const char* tag : {"Raw:", "Uni:", "Cal1:", "Cal2:"})
    if (starts_with(line, tag)) return tag;
  return nullptr;
}

constexpr const char* raw_names[9] = {"ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz"};

}  // namespace

std::string parse_motioncal_raw(std::string_view fields, std::size_t first_column,
                                std::array<int, 9>& out) {
  std::size_t n = 0, pos = 0;
  while (true) {
    const std::size_t comma = std::min(fields.find(',', pos), fields.size());
    const std::size_t column = first_column + pos;
    if (n == 9)
      return std::to_string(column - 1) + ": more than the 9 fields of a Raw: line (" +
             "ax,ay,az,gx,gy,gz,mx,my,mz)";
    const std::string_view cell = trim(fields.substr(pos, comma - pos));
    if (cell.empty())
      return std::to_string(column) + ": field " + raw_names[n] +
             " is empty (a Raw: line holds 9 "
             "integers: ax,ay,az,gx,gy,gz,mx,my,mz)";
    long long v = 0;
    const char* first = cell.data();
    const char* last = cell.data() + cell.size();
    const auto r = std::from_chars(first, last, v);
    if (r.ptr != last || r.ec == std::errc::invalid_argument)
      return std::to_string(column) + ": field " + raw_names[n] + " " + quote(std::string(cell)) +
             " is not an integer";
    if (r.ec == std::errc::result_out_of_range || v < -32768 || v > 32767)
      return std::to_string(column) + ": field " + raw_names[n] + " " + quote(std::string(cell)) +
             " is outside MotionCal's int16 range (-32768..32767)";
    out[n++] = static_cast<int>(v);
    if (comma >= fields.size()) break;
    pos = comma + 1;
  }
  if (n != 9)
    return std::to_string(first_column + fields.size()) + ": " + std::to_string(n) +
           " fields where a Raw: line has 9 (ax,ay,az,gx,gy,gz,mx,my,mz)";
  return "";
}

// ---- LineDecoder ----------------------------------------------------------------------

LineDecoder::LineDecoder(StreamFormat format, std::string name, std::optional<std::string> columns,
                         std::optional<std::string> mounting, std::optional<Axes> axes)
    : format_(format),
      name_(std::move(name)),
      columns_(std::move(columns)),
      mounting_(std::move(mounting)),
      axes_(std::move(axes)) {}

LineDecoder::~LineDecoder() = default;

std::string LineDecoder::describe() const {
  switch (format_) {
    case StreamFormat::motioncal: return "MotionCal Raw: lines";
    case StreamFormat::csv:
      return csv_ ? "CSV " + layout_.describe(csv_->header()) : std::string("CSV");
    case StreamFormat::automatic: break;
  }
  return "format not known yet";
}

std::string LineDecoder::columns() const {
  if (format_ == StreamFormat::motioncal)
    return "Raw: mx,my,mz (counts / 10: uT), ax,ay,az (counts / 8192: g)";
  return csv_ ? layout_.describe(csv_->header()) : std::string();
}

void LineDecoder::start(std::string_view line, std::size_t number) {
  const StreamFormat f = format_ != StreamFormat::automatic ? format_
                         : motioncal_tag(line)              ? StreamFormat::motioncal
                                                            : StreamFormat::csv;
  if (f == StreamFormat::motioncal) {
    if (columns_ || mounting_)
      throw InputError(std::string(columns_ ? "--columns" : "--mounting") +
                       " is for a CSV stream; " + name_ + ":" + std::to_string(number) +
                       " is MotionCal's (Raw: lines are ax,ay,az,gx,gy,gz,mx,my,mz)");
    format_ = f;
    return;
  }
  const bool headerless = positional_columns(columns_);
  auto csv = std::make_unique<CsvReader>(name_, line, number, headerless);
  Layout layout = detect_layout(*csv, columns_);
  ReadOptions ro;
  if (mounting_) ro.mounting = read_mounting(*mounting_, layout.sensors());
  if (axes_) set_axes(ro, *axes_);
  layout_ = std::move(layout);
  parser_ = std::make_unique<EpochParser>(layout_, ro);
  csv_ = std::move(csv);
  format_ = f;
  if (!headerless) header_text_ = std::string(line);
}

DecodedLine LineDecoder::decode(std::string_view line, std::size_t number) {
  DecodedLine d;
  if (number == 1 && starts_with(line, "\xEF\xBB\xBF")) line.remove_prefix(3);
  const std::string_view t = trim(line);
  if (t.empty()) {
    d.what = "blank";
    return d;
  }
  if (t.front() == '#') {
    d.what = "comment";
    return d;
  }
  if (format_ == StreamFormat::automatic) {
    // A board's banner, or half a line when the stream was joined mid-line: skipped until
    // a line tells the format, for a while.
    try {
      start(line, number);
    } catch (const InputError& e) {
      if (motioncal_tag(line)) throw;
      if (undetected_++ == 0) first_error_ = e.what();
      if (undetected_ > max_undetected_lines)
        throw InputError(first_error_ + "; and none of the " + std::to_string(undetected_) +
                         " lines up to line " + std::to_string(number) +
                         " is a CSV header or MotionCal's (give --format, or --columns for a "
                         "stream without a header)");
      d.what = "format unknown";
      return d;
    }
    if (format_ == StreamFormat::csv && !csv_->headerless()) {
      d.what = "header";
      return d;
    }
  } else if (format_ == StreamFormat::csv && !csv_) {
    start(line, number);  // --format csv: this line is the header
    if (!csv_->headerless()) {
      d.what = "header";
      return d;
    }
  }
  if (format_ == StreamFormat::motioncal) return motioncal_line(line, number);
  if (line == header_text_) {
    d.what = "header repeated";
    return d;
  }
  return csv_record(line, number);
}

DecodedLine LineDecoder::csv_record(std::string_view line, std::size_t number) {
  DecodedLine d;
  try {
    csv_->parse(line, number);
    const char* why = nullptr;
    const Epoch* e = parser_->parse(*csv_, why);
    if (!e) {
      d.kind = DecodedLine::refused;
      d.what = why;
      return d;
    }
    d.kind = DecodedLine::sample;
    d.m = e->sample;
    d.acc = e->acc;
  } catch (const InputError& err) {
    d.kind = DecodedLine::damaged;
    d.what = err.what();
  }
  return d;
}

DecodedLine LineDecoder::motioncal_line(std::string_view line, std::size_t number) {
  DecodedLine d;
  const char* tag = motioncal_tag(line);
  if (!tag || std::string_view(tag) != "Raw:") {
    d.what = tag ? tag : "other text";
    return d;
  }
  std::array<int, 9> v{};
  const std::string why = parse_motioncal_raw(line.substr(4), 5, v);
  if (!why.empty()) {
    d.kind = DecodedLine::damaged;
    d.what =
        name_ + ":" + std::to_string(number) + ":" + why + " in " + quote(std::string(line), 60);
    return d;
  }
  d.kind = DecodedLine::sample;
  for (int a = 0; a < 3; ++a) {
    d.acc(a) = v[static_cast<std::size_t>(a)] / motioncal_counts_per_g;
    d.m(a) = v[static_cast<std::size_t>(6 + a)] / motioncal_counts_per_uT;
  }
  if (axes_) {
    const Eigen::Matrix3d A = axes_->map.matrix<double>();
    d.m = A * d.m;
    d.acc = A * d.acc;
  }
  return d;
}

// ---- Reservoir ------------------------------------------------------------------------

Reservoir::Reservoir(std::uint64_t seed)
    : frame_{Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero(), Eigen::Matrix3d::Identity(),
             1.0},
      rng_(seed) {}

void Reservoir::insert(int bin, const Slot& s, double weight) {
  const auto b = static_cast<std::size_t>(bin);
  weight_[b] += weight;
  if (fill_[b] < per_bin) {
    slots_[b][fill_[b]++] = s;
    return;
  }
  // Reservoir sampling: each of the bin's samples is kept with probability per_bin / weight.
  std::uniform_real_distribution<double> u(0.0, 1.0);
  if (u(rng_) * weight_[b] < per_bin * weight)
    slots_[b][std::uniform_int_distribution<int>(0, per_bin - 1)(rng_)] = s;
}

void Reservoir::add(const Eigen::Vector3d& m, const Eigen::Vector3d& acc) {
  const int bin = DirectionCoverage::bin(Eigen::Vector3d(frame_.apply(m)));
  if (bin >= 0) insert(bin, {m, acc}, 1.0);
}

void Reservoir::rebin(const Calibration<double>& cal) {
  std::vector<std::pair<Slot, double>> kept;
  kept.reserve(size());
  for (std::size_t b = 0; b < slots_.size(); ++b)
    for (std::size_t k = 0; k < fill_[b]; ++k)
      kept.emplace_back(slots_[b][k], weight_[b] / fill_[b]);
  // A random order: when more samples land in a bin than it keeps, a random choice stays.
  std::shuffle(kept.begin(), kept.end(), rng_);
  fill_.fill(0);
  weight_.fill(0.0);
  frame_ = cal;
  for (const auto& [s, w] : kept) {
    const int bin = DirectionCoverage::bin(Eigen::Vector3d(frame_.apply(s.m)));
    if (bin >= 0) insert(bin, s, w);
  }
}

std::size_t Reservoir::size() const {
  std::size_t n = 0;
  for (auto f : fill_) n += f;
  return n;
}

void Reservoir::samples(std::vector<Eigen::Vector3d>& raw,
                        std::vector<Eigen::Vector3d>& acc) const {
  raw.clear();
  acc.clear();
  for (std::size_t b = 0; b < slots_.size(); ++b)
    for (std::size_t k = 0; k < fill_[b]; ++k) {
      raw.push_back(slots_[b][k].m);
      acc.push_back(slots_[b][k].acc);
    }
}

// ---- LiveFit --------------------------------------------------------------------------

LiveFit::LiveFit(const magarray::CalibrateOptions<double>& options, std::string unit,
                 LiveCriteria criteria)
    : options_(options),
      unit_(std::move(unit)),
      criteria_(criteria),
      // The sums do not depend on F (it enters only the solve): any F will do until then.
      est_(options.consistent_options(options.field_norm > 0 ? options.field_norm : 1.0)) {}

void LiveFit::add(const Eigen::Vector3d& m, const Eigen::Vector3d& acc) {
  if (est_.add(m) != Status::ok) return;
  for (int a = 0; a < 3; ++a) axis_[static_cast<std::size_t>(a)].add(m(a));
  reservoir_.add(m, acc);
  // The reservoir bins by the last fit: solving as the count doubles gives it one early
  // however fast the samples come (a file read at full speed), at log2(n) solves in all.
  const std::uint64_t n = est_.count();
  if (n >= 32 && (n & (n - 1)) == 0) solve();
}

const LiveState& LiveFit::solve() {
  LiveState s;
  magarray::CalibrateSummary<double>& out = s.summary;
  out.method = magarray::Method::consistent;
  // F as calibrate() takes it: the given one, or the RMS spread of the samples used.
  const bool given = options_.field_norm > 0;
  double spread2 = 0;
  for (const auto& a : axis_) spread2 += a.variance();
  const double spread = std::sqrt(spread2);
  const double F =
      given ? options_.field_norm : (spread > 0 && std::isfinite(spread) ? spread : 1.0);
  ConsistentEstimator<double> est(options_.consistent_options(F));
  (void)est.merge(est_);  // into an empty estimator: a copy of the sums, exact
  ConsistentEstimator<double>::Summary cs;
  out.status = est.solve(cs);
  out.fit_field_norm = F;
  out.count = cs.count;
  out.samples = cs.count + est_.rejections().total();
  out.rejections = est_.rejections();
  out.excitation = cs.excitation;
  if (out.status == Status::ok) {
    out.calibration = cs.calibration;
    out.covariance_b = cs.covariance_b;
    out.covariance_R = cs.covariance_R;
    out.condition = cs.condition;
    out.noise_variance = cs.noise_variance;
    if (!given) out.status = out.calibration.with_unit_determinant(out.calibration);
  }
  if (out.status == Status::ok) {
    reservoir_.rebin(out.calibration);
    have_fit_ = true;
    reservoir_.samples(raw_, acc_);
    out.quality = calibration_quality(out.calibration, raw_.begin(), raw_.end());
    out.assessed = true;
    out.status = options_.check(out.quality);
  } else if (!have_fit_ && axis_[0].count() > 0) {
    // No fit yet: directions about the samples' mean, for the view alone.
    const Eigen::Vector3d mean(axis_[0].mean(), axis_[1].mean(), axis_[2].mean());
    reservoir_.rebin({Eigen::Matrix3d::Identity(), mean, Eigen::Matrix3d::Identity(), 1.0});
  }
  s.reservoir_samples = reservoir_.size();
  s.fitted = out.status == Status::ok;
  std::vector<std::string> why;
  if (s.fitted) {
    s.fitness = fitness_of(out.quality, out.calibration.field_norm, unit_);
    s.coverage_warning = coverage_warning(criteria_.min_coverage, out.quality, out.excitation);
    s.coverage_ok = s.coverage_warning.empty();
    s.fitness_ok = criteria_.max_fitness ? s.fitness.value <= *criteria_.max_fitness
                                         : s.fitness.level == Fitness::Level::pass;
    if (!s.coverage_ok) why.push_back(s.coverage_warning);
    if (!s.fitness_ok) {
      const std::string u = s.fitness.unit.empty() ? " data units" : " " + s.fitness.unit;
      s.fitness_reason =
          format("the fitness %.3g", s.fitness.value) + u + " (" + fitness_verdict(s.fitness) +
          ") is " +
          (criteria_.max_fitness ? format("above --max-fitness %g", *criteria_.max_fitness)
                                 : std::string("not a pass")) +
          ": look for metal or current near the sensor, or rotate more slowly";
      why.push_back(s.fitness_reason);
    }
  } else {
    why.push_back(refusal_message("the consistent estimator", options_, out));
  }
  s.met = s.fitted && s.coverage_ok && s.fitness_ok;
  for (std::size_t k = 0; k < why.size(); ++k) s.why_not += (k ? "; and " : "") + why[k];
  state_ = s;
  return state_;
}

CalibrationFile LiveFit::file(int sensors) const {
  const magarray::CalibrateSummary<double>& fs = state_.summary;
  CalibrationFile out;
  out.method = "consistent";
  out.unit = unit_;
  out.cal = fs.calibration;
  out.field_norm_source = options_.field_norm > 0 ? "given" : "unit determinant";
  out.quality = quality_of(fs.quality, out.cal, raw_, acc_);
  out.quality->fitness = state_.fitness.value;
  out.quality->fitness_unit = state_.fitness.unit;
  const double N = sensors;
  if (fs.noise_variance) {
    out.noise_sigma = std::sqrt(std::max(0.0, *fs.noise_variance) * N);
    out.noise_sigma_source = "estimated";
  } else {
    out.noise_sigma = fs.quality.residual_sigma * std::sqrt(N);
    out.noise_sigma_source = "residual";
  }
  out.sensors = sensors;
  out.used = fs.count;
  return out;
}

// ---- the view -------------------------------------------------------------------------

char coverage_char(bool visited, double samples) {
  if (!visited) return '.';
  return samples < 9.5 ? '+' : samples < 99.5 ? '*' : '#';
}

namespace {

/// `text` broken at spaces into lines of at most `width` characters, the first after `first`,
/// the others indented as far; at most `max_lines`, the last one cut with "..." when more
/// text is left.
void wrap(std::vector<std::string>& lines, const std::string& first, const std::string& text,
          std::size_t width, std::size_t max_lines) {
  std::string prefix = first, line;
  std::size_t pushed = 0, pos = 0;
  while (pos < text.size()) {
    const std::size_t end = std::min(text.find(' ', pos), text.size());
    const std::string word = text.substr(pos, end - pos);
    pos = end + 1;
    if (!line.empty() && prefix.size() + line.size() + 1 + word.size() > width) {
      if (pushed + 1 == max_lines) {
        const std::string full = prefix + line + " " + word;
        lines.push_back(full.substr(0, width > 3 ? width - 3 : width) + "...");
        return;
      }
      lines.push_back(prefix + line);
      ++pushed;
      prefix.assign(first.size(), ' ');
      line.clear();
    }
    line += (line.empty() ? "" : " ") + word;
  }
  if (!line.empty()) lines.push_back(prefix + line);
}

std::string vec3(const Eigen::Vector3d& v) {
  return format("[%11.6g, %11.6g, %11.6g]", v(0), v(1), v(2));
}

std::string count_text(std::uint64_t n) { return std::to_string(n); }

std::string kinds(const std::map<std::string, std::uint64_t>& by_kind) {
  std::string s;
  for (const auto& [k, v] : by_kind) s += (s.empty() ? "" : ", ") + k + " " + count_text(v);
  return s;
}

std::string unit_suffix(const std::string& unit) { return unit.empty() ? "" : " " + unit; }

}  // namespace

std::string live_screen(const LiveFit& fit, const LiveView& v, int width_in) {
  const std::size_t width = static_cast<std::size_t>(std::max(40, width_in));
  const LiveState& st = fit.state();
  const magarray::CalibrateSummary<double>& s = st.summary;
  std::vector<std::string> L;
  L.push_back("magarray live: " + v.source + " (" + v.format + ") -> " + v.output +
              format("   %.1f s", v.elapsed));
  const LiveCounts& c = v.counts;
  L.push_back(
      "samples " + count_text(fit.count()) + " used of " + count_text(c.records) + " records, " +
      format("%.0f lines/s", v.lines_per_second) + "; skipped " + count_text(c.skipped) + " lines" +
      (c.skipped ? " (" + kinds(c.skipped_by_kind) + ")" : "") + "; damaged " +
      count_text(c.damaged) + "; refused " + count_text(c.refused + fit.rejections().total()));
  L.emplace_back();

  // The coverage map: the calibrated field's directions (DirectionCoverage's bins).
  constexpr int bands = DirectionCoverage::bands, sectors = DirectionCoverage::sectors;
  const bool assessed = s.assessed;
  if (assessed)
    L.push_back(
        format("Direction coverage of the calibrated field: %.1f%% of %d bins "
               "(criterion: at least %g%%)",
               100 * s.quality.coverage.share(), DirectionCoverage::bins,
               100 * fit.criteria().min_coverage));
  else
    L.push_back("Directions of the samples about their mean (provisional: no calibration yet)");
  const std::size_t left = 8;  // "+0.92  |"
  std::string axis(left + 2 * sectors + 1, ' ');
  const std::pair<int, const char*> marks[] = {{0, "-x"},
                                               {sectors / 4, "-y"},
                                               {sectors / 2, "+x"},
                                               {3 * sectors / 4, "+y"},
                                               {sectors, "-x"}};
  for (const auto& [sector, name] : marks) {
    const std::size_t at =
        left + 2 * static_cast<std::size_t>(sector) - (sector == sectors ? 1 : 0);
    axis.replace(at, 2, name);
  }
  L.push_back(axis + "   (azimuth atan2(y, x))");
  const auto& w = fit.reservoir().weights();
  for (int b = bands - 1; b >= 0; --b) {
    std::string row = format("%+5.2f  |", -1.0 + (b + 0.5) * 2.0 / bands);
    for (int sct = 0; sct < sectors; ++sct) {
      const int bin = b * sectors + sct;
      const double n = w[static_cast<std::size_t>(bin)];
      const bool visited = assessed ? s.quality.coverage.visited(bin) : n > 0;
      row.append(2, coverage_char(visited, n));
    }
    row += "|";
    if (b == bands - 1) row += " +z";
    if (b == 0) row += " -z";
    L.push_back(row);
  }
  L.push_back(std::string(left - 1, ' ') +
              "'.' never visited   '+' 1-9 samples   '*' 10-99   '#' 100 or more");
  L.emplace_back();

  const std::string u = unit_suffix(fit.unit());
  if (st.fitted) {
    if (st.coverage_warning.empty())
      L.push_back("Coverage: enough (every side the criterion needs has been seen)");
    else
      wrap(L, "Missing: ", st.coverage_warning, width, 4);
    wrap(L, "Fitness: ",
         format("%.3g", st.fitness.value) +
             (st.fitness.unit.empty() ? " data units" : " " + st.fitness.unit) +
             " (RMS of |m| - F over " + count_text(st.reservoir_samples) +
             " kept samples): " + fitness_verdict(st.fitness),
         width, 2);
    L.push_back(std::string("Calibration (consistent, ") +
                (fit.options().field_norm > 0 ? "F given" : "det Cinv = 1: F keeps the raw scale") +
                format("; fit condition %.3g", s.quality.fit_condition) +
                (s.noise_variance ? format("; noise sigma %.3g", std::sqrt(*s.noise_variance)) + u
                                  : std::string()) +
                "):");
    const Calibration<double>& cal = s.calibration;
    L.push_back("  b    = " + vec3(cal.b) + u);
    for (int r = 0; r < 3; ++r)
      L.push_back(std::string(r == 0 ? "  Cinv = " : "         ") +
                  vec3(Eigen::Vector3d(cal.Cinv.row(r).transpose())));
    L.push_back(format("  F    = %.6g", cal.field_norm) + u);
  } else {
    wrap(L, "No calibration yet: ", st.why_not, width, 5);
  }
  const bool cov_known = st.fitted;
  L.push_back(std::string("Criteria: coverage ") +
              (cov_known ? format("%.1f%%", 100 * s.quality.coverage.share()) : std::string("-")) +
              format(" >= %g%%: ", 100 * fit.criteria().min_coverage) +
              (cov_known ? (st.coverage_ok ? "yes" : "no") : "-") + "; fitness " +
              (fit.criteria().max_fitness ? format("<= %g: ", *fit.criteria().max_fitness)
                                          : std::string("pass: ")) +
              (cov_known ? (st.fitness_ok ? "yes" : "no") : "-") +
              (st.met ? "  => MET" : "  => not met"));
  if (v.writes > 0)
    L.push_back("Output: wrote " + v.output + " " + count_text(v.writes) +
                (v.writes == 1 ? " time" : " times") + format(", last at %.1f s", v.last_write) +
                " (" + count_text(v.written_count) + " samples)");
  else
    L.push_back("Output: nothing written yet (" + v.output +
                " is written once the criteria are met)");
  if (!st.fitness_reason.empty()) wrap(L, "Not yet: ", st.fitness_reason, width, 3);
  if (!v.messages.empty()) {
    L.push_back("Damaged lines (latest):");
    for (const auto& m : v.messages) L.push_back("  " + m);
  }
  L.push_back(!v.end.empty() ? v.end
                             : "Ctrl-C ends the run: the calibration is written if the criteria "
                               "are met.");
  std::string out;
  for (auto& line : L) {
    if (line.size() > width) line.resize(width);
    out += line + "\n";
  }
  return out;
}

std::string live_status_line(const LiveFit& fit, const LiveView& v) {
  const LiveState& st = fit.state();
  std::string line = format("magarray live %.1f s: ", v.elapsed) + count_text(fit.count()) +
                     " samples, " + count_text(v.counts.damaged) + " damaged, " +
                     count_text(v.counts.skipped) + " skipped; ";
  if (st.fitted) {
    line += format("coverage %.1f%%, fitness %.3g", 100 * st.summary.quality.coverage.share(),
                   st.fitness.value) +
            (st.fitness.unit.empty() ? " data units" : " " + st.fitness.unit) + " " +
            (st.fitness.level == Fitness::Level::pass   ? "pass"
             : st.fitness.level == Fitness::Level::warn ? "warn"
                                                        : "fail");
  } else {
    line += std::string("no fit (") + to_string(st.summary.status) + ")";
  }
  line += st.met ? "; criteria met" : "; criteria not met";
  if (v.writes > 0) line += "; wrote " + v.output + " (" + count_text(v.writes) + "x)";
  return line;
}

}  // namespace magarray::tool
