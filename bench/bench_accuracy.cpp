// Monte Carlo accuracy study on the paper's scenario (docs/design.md §6): AKF, plain LS,
// the consistent estimator and ML, on sensor #1 and on N-sensor averages, against the
// Cramér-Rao bound and the magnitude noise floor. Writes one JSON file; with --check it
// fails (exit 1) when an estimator is more than 2x worse than its accuracy threshold.
//
// Usage: bench_accuracy [--quick] [--seeds K] [--ml-seeds K] [--threads T]
//                       [--M 300,1000,...] [--sweep-M M] [--N 1,2,...] [--check] --out file.json
// Seeds are 1..K (1..K_ml for ML, the costly one). Every run is in double; results do not
// depend on the number of threads (each seed is computed alone, then aggregated in order).
#include <magarray/calibrate.hpp>
#include <magarray/crlb.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dataset.hpp>

#ifdef MAGARRAY_BENCH_HAVE_ML
#include <magarray/ceres/ml.hpp>
#endif

#include <nlohmann/json.hpp>

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

namespace {

using namespace magarray;
using Eigen::Matrix3d;
using Eigen::Vector3d;
using json = nlohmann::json;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

enum Estimator : int { kAkf = 0, kLs, kConsistent, kMl, kEstimators };
constexpr std::array<const char*, kEstimators> kNames = {"AKF", "LS", "consistent", "ML"};

bool available(int e) {
#ifndef MAGARRAY_BENCH_HAVE_ML
  if (e == kMl) return false;
#endif
  (void)e;
  return true;
}

struct Config {
  int seeds = 200;
  int ml_seeds = 50;
  int threads = 2;
  std::vector<std::uint64_t> Ms = {300, 1000, 3000, 10000, 30000};
  std::uint64_t sweep_M = 3000;
  std::vector<int> Ns = {1, 2, 4, 8, 16, 32};
  std::uint64_t figure_seed = 1;  ///< seed whose magnitude time series is written (Fig. 2)
  bool quick = false;
  bool check = false;
  std::string out;
};

constexpr int kArray = 32;  // sensors in the paper's board

/// One estimator on one data set of one seed.
struct Run {
  bool attempted = false;
  bool ok = false;
  Matrix3d dR = Matrix3d::Zero();  ///< R̂ − R
  Vector3d db = Vector3d::Zero();  ///< (b̂ − b)/F
  double e_R = kNaN, e_b = kNaN;
  double mag_std = kNaN;    ///< std of the normalized calibrated magnitude over the run
  double sigma_hat = kNaN;  ///< noise std estimated by the estimator, if it estimates one
};

/// One data set (M, N) of one seed: the truth-derived yardsticks and every estimator's run.
struct Case {
  std::uint64_t M = 0;
  int N = 0;
  double crlb_R = kNaN, crlb_b = kNaN;  ///< RMS bounds on e_R, e_b
  double floor = kNaN;                  ///< magnitude std noise floor
  double true_std = kNaN;               ///< magnitude std with the true calibration
  std::array<Run, kEstimators> runs;
  /// Fig. 2: normalized magnitude per sample, per estimator (+ truth last); figure seed only.
  std::vector<std::vector<double>> series;
};

struct SeedResult {
  std::vector<Case> cases;  // in the order of case_keys()
};

std::vector<std::pair<std::uint64_t, int>> case_keys(const Config& c) {
  std::vector<std::pair<std::uint64_t, int>> k;
  std::vector<std::uint64_t> Ms = c.Ms;
  if (std::find(Ms.begin(), Ms.end(), c.sweep_M) == Ms.end()) Ms.push_back(c.sweep_M);
  for (auto M : Ms) {
    if (M == c.sweep_M) {
      for (int N : c.Ns) k.emplace_back(M, N);
      if (std::find(c.Ns.begin(), c.Ns.end(), 1) == c.Ns.end()) k.emplace_back(M, 1);
      if (std::find(c.Ns.begin(), c.Ns.end(), kArray) == c.Ns.end()) k.emplace_back(M, kArray);
    } else {
      k.emplace_back(M, 1);
      k.emplace_back(M, kArray);
    }
  }
  return k;
}

Run evaluate(const std::optional<Calibration<double>>& cal, const Matrix3d& R, const Vector3d& b,
             const std::vector<Vector3d>& samples) {
  Run r;
  r.attempted = true;
  if (!cal) return r;
  r.ok = true;
  r.dR = cal->R - R;
  r.db = (cal->b - b) / cal->field_norm;
  const auto e = calibration_error(*cal, R, b);
  r.e_R = e.e_R;
  r.e_b = e.e_b;
  r.mag_std = magnitude_statistics(*cal, samples).std();
  return r;
}

std::vector<double> magnitude_series(const std::optional<Calibration<double>>& cal,
                                     const std::vector<Vector3d>& samples) {
  std::vector<double> s;
  if (!cal) return s;
  s.reserve(samples.size());
  for (const auto& m : samples) s.push_back(normalized_magnitude(*cal, m));
  return s;
}

SeedResult run_seed(int seed, const Config& cfg) {
  SeedResult out;
  const auto keys = case_keys(cfg);
  std::map<std::uint64_t, sim::Dataset<double, kArray>> data;  // one run per M
  for (const auto& [M, N] : keys) {
    if (!data.count(M)) {
      data.clear();  // keys are grouped by M: keep one run in memory
      sim::ScenarioParams p;
      p.samples = M;
      p.seed = static_cast<std::uint64_t>(seed);
      data.emplace(M, sim::generate<double, kArray>(p));
    }
    const auto& d = data.at(M);
    const sim::ScenarioParams p;  // the paper's F and σ (defaults)
    const double F = p.field_norm;
    const double sigma = p.noise_std;

    // The data set: sensor #1 alone (N = 1) or the average of the first N sensors.
    std::vector<Vector3d> samples;
    samples.reserve(d.readings.size());
    for (const auto& r : d.readings) {
      if (N == kArray)
        samples.push_back(*unified_average(r));  // the library's path for the full board
      else
        samples.push_back(r.leftCols(N).rowwise().sum() / N);
    }
    // Truth of that set (eq. 10 with identity nominal mounting): mean of C_i C_b^{b_i}, b_i.
    Matrix3d C = Matrix3d::Zero();
    Vector3d b = Vector3d::Zero();
    for (int i = 0; i < N; ++i) {
      C += d.truth.C_sensor(i);
      b += d.truth.b_sensor(i);
    }
    C /= N;
    b /= N;
    const Matrix3d R = (C * C.transpose()).llt().solve(Matrix3d::Identity());
    const Matrix3d Cinv = C.inverse();  // 3x3, well conditioned (eq. 30)

    Case cs;
    cs.M = M;
    cs.N = N;
    const auto bound =
        N == 1 ? crlb(C, F, sigma, d.field_body) : crlb_unified(C, F, sigma, N, d.field_body);
    if (bound) {
      cs.crlb_R = bound->rms_R();
      cs.crlb_b = bound->rms_b();
    }
    cs.floor = magnitude_noise_floor(Cinv, sigma / std::sqrt(double(N)), F, d.field_body);
    const Calibration<double> truth{R, b, Cinv, F};
    cs.true_std = magnitude_statistics(truth, samples).std();

    const bool figure = static_cast<std::uint64_t>(seed) == cfg.figure_seed && M == cfg.sweep_M &&
                        (N == 1 || N == kArray);
    if (figure) cs.series.resize(kEstimators + 1);

    // AKF (the filter's own defaults and frame), plain batch LS (σ² = 0) and the consistent
    // fit, through the library's batch entry point with F given: the estimators alone, so no
    // second pass (this study computes its own figures). A run with a refused sample counts
    // as a failure.
    for (const int e : {kAkf, kLs, kConsistent}) {
      CalibrateOptions<double> o;
      o.method = e == kAkf ? Method::akf : (e == kLs ? Method::least_squares : Method::consistent);
      o.field_norm = F;
      o.akf_frame_from_data = false;
      o.assess = false;
      CalibrateSummary<double> s;
      const bool ok = calibrate(o, samples.begin(), samples.end(), &s) == Status::ok &&
                      s.rejections.total() == 0;
      const auto cal = ok ? std::optional<Calibration<double>>(s.calibration) : std::nullopt;
      cs.runs[e] = evaluate(cal, R, b, samples);
      if (e == kConsistent && cal && s.noise_variance)
        cs.runs[e].sigma_hat = std::sqrt(*s.noise_variance);
      if (figure) cs.series[e] = magnitude_series(cal, samples);
    }
#ifdef MAGARRAY_BENCH_HAVE_ML
    if (seed <= cfg.ml_seeds) {
      MLOptions o;
      o.field_norm = F;
      o.compute_covariance = false;
      const MLResult r = ml_calibrate(samples, o);
      cs.runs[kMl] = evaluate(r.ok() ? r.calibration : std::nullopt, R, b, samples);
      if (r.ok()) cs.runs[kMl].sigma_hat = r.noise_std;
      if (figure) cs.series[kMl] = magnitude_series(r.ok() ? r.calibration : std::nullopt, samples);
    }
#endif
    if (figure) cs.series[kEstimators] = magnitude_series(truth, samples);
    out.cases.push_back(std::move(cs));
  }
  return out;
}

// --- statistics -------------------------------------------------------------------

double median(std::vector<double> v) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}
double rms(const std::vector<double>& v) {
  if (v.empty()) return kNaN;
  double s = 0;
  for (double x : v) s += x * x;
  return std::sqrt(s / double(v.size()));
}

/// Least-squares slope of log y on log x over the finite positive points: y ∝ x^slope.
json fit_exponent(const std::vector<double>& x, const std::vector<double>& y) {
  double sx = 0, sy = 0, sxx = 0, sxy = 0;
  int n = 0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    if (!(std::isfinite(y[i]) && y[i] > 0 && x[i] > 0)) continue;
    const double lx = std::log(x[i]), ly = std::log(y[i]);
    sx += lx;
    sy += ly;
    sxx += lx * lx;
    sxy += lx * ly;
    ++n;
  }
  if (n < 2) return nullptr;
  const double den = n * sxx - sx * sx;
  if (!(std::abs(den) > 0)) return nullptr;
  return (n * sxy - sx * sy) / den;
}

json num(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

/// Summary of one (M, N, estimator) cell over the seeds.
struct Cell {
  std::uint64_t M;
  int N;
  int estimator;
  int attempted = 0, valid = 0;
  double bias_R = kNaN, bias_b = kNaN;
  double median_e_R = kNaN, rms_e_R = kNaN, median_e_b = kNaN, rms_e_b = kNaN;
  double crlb_R = kNaN, crlb_b = kNaN;  ///< RMS of the per-seed bounds over the same seeds
  double ratio_R = kNaN, ratio_b = kNaN;
  double median_mag_std = kNaN, mag_over_floor = kNaN, mag_over_true = kNaN;
  double median_sigma_hat = kNaN;
};

Cell summarize(const std::vector<SeedResult>& res, std::size_t case_index, int e) {
  const Case& c0 = res.front().cases[case_index];
  Cell cell{c0.M, c0.N, e};
  std::vector<double> eR, eb, cR, cb, mag, over_floor, over_true, sig;
  Matrix3d sum_dR = Matrix3d::Zero();
  Vector3d sum_db = Vector3d::Zero();
  for (const auto& sr : res) {
    const Case& c = sr.cases[case_index];
    const Run& r = c.runs[static_cast<std::size_t>(e)];
    if (!r.attempted) continue;
    ++cell.attempted;
    if (!r.ok) continue;
    ++cell.valid;
    sum_dR += r.dR;
    sum_db += r.db;
    eR.push_back(r.e_R);
    eb.push_back(r.e_b);
    cR.push_back(c.crlb_R);
    cb.push_back(c.crlb_b);
    mag.push_back(r.mag_std);
    over_floor.push_back(r.mag_std / c.floor);
    over_true.push_back(r.mag_std / c.true_std);
    if (std::isfinite(r.sigma_hat)) sig.push_back(r.sigma_hat);
  }
  if (cell.valid == 0) return cell;
  cell.bias_R = (sum_dR / cell.valid).norm();
  cell.bias_b = (sum_db / cell.valid).norm();
  cell.median_e_R = median(eR);
  cell.rms_e_R = rms(eR);
  cell.median_e_b = median(eb);
  cell.rms_e_b = rms(eb);
  cell.crlb_R = rms(cR);
  cell.crlb_b = rms(cb);
  cell.ratio_R = cell.rms_e_R / cell.crlb_R;
  cell.ratio_b = cell.rms_e_b / cell.crlb_b;
  cell.median_mag_std = median(mag);
  cell.mag_over_floor = median(over_floor);
  cell.mag_over_true = median(over_true);
  cell.median_sigma_hat = median(sig);
  return cell;
}

json to_json(const Cell& c) {
  return json{{"M", c.M},
              {"N", c.N},
              {"set", c.N == 1 ? "sensor1" : (c.N == kArray ? "array" : "average")},
              {"estimator", kNames[static_cast<std::size_t>(c.estimator)]},
              {"runs", c.attempted},
              {"valid", c.valid},
              {"bias_R", num(c.bias_R)},
              {"bias_b", num(c.bias_b)},
              {"median_e_R", num(c.median_e_R)},
              {"rms_e_R", num(c.rms_e_R)},
              {"median_e_b", num(c.median_e_b)},
              {"rms_e_b", num(c.rms_e_b)},
              {"crlb_R", num(c.crlb_R)},
              {"crlb_b", num(c.crlb_b)},
              {"rms_over_crlb_R", num(c.ratio_R)},
              {"rms_over_crlb_b", num(c.ratio_b)},
              {"median_mag_std", num(c.median_mag_std)},
              {"mag_std_over_floor", num(c.mag_over_floor)},
              {"mag_std_over_true_calibration", num(c.mag_over_true)},
              {"median_sigma_hat", num(c.median_sigma_hat)}};
}

// --- command line ---------------------------------------------------------------------

template <class T>
std::vector<T> parse_list(const std::string& s) {
  std::vector<T> v;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) v.push_back(static_cast<T>(std::stoll(item)));
  return v;
}

bool parse(int argc, char** argv, Config& c) {
  bool seeds_given = false, ml_given = false, M_given = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw std::invalid_argument("missing value after " + a);
      return argv[++i];
    };
    if (a == "--quick")
      c.quick = true;
    else if (a == "--check")
      c.check = true;
    else if (a == "--seeds")
      c.seeds = std::stoi(value()), seeds_given = true;
    else if (a == "--ml-seeds")
      c.ml_seeds = std::stoi(value()), ml_given = true;
    else if (a == "--threads")
      c.threads = std::stoi(value());
    else if (a == "--M")
      c.Ms = parse_list<std::uint64_t>(value()), M_given = true;
    else if (a == "--sweep-M")
      c.sweep_M = static_cast<std::uint64_t>(std::stoll(value()));
    else if (a == "--N")
      c.Ns = parse_list<int>(value());
    else if (a == "--figure-seed")
      c.figure_seed = static_cast<std::uint64_t>(std::stoll(value()));
    else if (a == "--out")
      c.out = value();
    else {
      std::fprintf(stderr, "bench_accuracy: unknown argument %s\n", a.c_str());
      return false;
    }
  }
  if (c.quick) {  // the CI smoke run: few seeds, the M the thresholds are stated at
    if (!seeds_given) c.seeds = 30;
    if (!ml_given) c.ml_seeds = 8;
    if (!M_given) c.Ms = {300, 3000};
  }
  for (int N : c.Ns)
    if (N < 1 || N > kArray) throw std::invalid_argument("--N values must be in 1..32");
  if (c.seeds < 1 || c.threads < 1 || c.ml_seeds < 0)
    throw std::invalid_argument("--seeds and --threads must be >= 1, --ml-seeds >= 0");
  c.ml_seeds = std::min(c.ml_seeds, c.seeds);
  if (c.out.empty()) throw std::invalid_argument("--out file.json is required");
  return true;
}

// --- regression checks (--check) ---------------------------------------------------------

struct Check {
  std::string name;
  double value;
  double limit;
  bool pass;
};

json checks_json(const std::vector<Check>& checks) {
  json a = json::array();
  for (const auto& c : checks)
    a.push_back({{"name", c.name}, {"value", num(c.value)}, {"limit", c.limit}, {"pass", c.pass}});
  return a;
}

/// The estimators' accuracy thresholds (their acceptance criteria at M = 3000), each
/// relaxed 2x: the smoke run fails only on a clear regression, not on seed noise.
std::vector<Check> regression_checks(const std::vector<Cell>& cells, const Config& cfg) {
  std::vector<Check> out;
  const auto find = [&](int e, std::uint64_t M, int N) -> const Cell* {
    for (const auto& c : cells)
      if (c.estimator == e && c.M == M && c.N == N) return &c;
    return nullptr;
  };
  const auto add = [&](const std::string& name, int e, int N, double Cell::*field, double limit) {
    if (!available(e)) return;
    if (e == kMl && cfg.ml_seeds == 0) return;
    const Cell* c = find(e, 3000, N);
    const double v = c ? c->*field : kNaN;
    out.push_back({name, v, 2.0 * limit, std::isfinite(v) && v <= 2.0 * limit});
  };
  add("AKF array median e_R (M=3000) <= 2 x 0.004", kAkf, kArray, &Cell::median_e_R, 0.004);
  add("AKF array median e_b (M=3000) <= 2 x 0.001", kAkf, kArray, &Cell::median_e_b, 0.001);
  add("AKF sensor #1 median e_R (M=3000) <= 2 x 0.09", kAkf, 1, &Cell::median_e_R, 0.09);
  // AKF magnitude: within 10% of the true calibration's std (array); 2x the excess is 20%.
  {
    const Cell* c = find(kAkf, 3000, kArray);
    const double v = c ? c->mag_over_true : kNaN;
    out.push_back({"AKF array magnitude std / true-calibration std (M=3000) <= 1 + 2 x 0.1", v, 1.2,
                   std::isfinite(v) && v <= 1.2});
  }
  add("consistent sensor #1 median e_R (M=3000) <= 2 x 0.012", kConsistent, 1, &Cell::median_e_R,
      0.012);
  add("consistent array median e_R (M=3000) <= 2 x 0.0015", kConsistent, kArray, &Cell::median_e_R,
      0.0015);
  add("ML sensor #1 RMS e_R / CRLB (M=3000) <= 2 x 1.15", kMl, 1, &Cell::ratio_R, 1.15);
  add("ML sensor #1 RMS e_b / CRLB (M=3000) <= 2 x 1.15", kMl, 1, &Cell::ratio_b, 1.15);
  add("ML array RMS e_R / CRLB (M=3000) <= 2 x 1.15", kMl, kArray, &Cell::ratio_R, 1.15);
  add("ML array RMS e_b / CRLB (M=3000) <= 2 x 1.15", kMl, kArray, &Cell::ratio_b, 1.15);
  // No divergence: every AKF run returns a calibration, at every M and N; the consistent
  // estimator and ML on every run at M = 3000 (a median over the valid runs alone would
  // hide refusals).
  double akf_failed = 0;
  int akf_runs = 0;
  for (const auto& c : cells)
    if (c.estimator == kAkf) {
      akf_failed += c.attempted - c.valid;
      akf_runs += c.attempted;
    }
  out.push_back({"AKF failed runs (every M and N, " + std::to_string(akf_runs) + " runs) == 0",
                 akf_failed, 0.0, akf_failed == 0});
  for (const int e : {kConsistent, kMl}) {
    if (!available(e) || (e == kMl && cfg.ml_seeds == 0)) continue;
    double failed = 0;
    int runs = 0;
    for (const auto& c : cells)
      if (c.estimator == e && c.M == 3000) {
        failed += c.attempted - c.valid;
        runs += c.attempted;
      }
    out.push_back({std::string(kNames[static_cast<std::size_t>(e)]) + " failed runs (M=3000, " +
                       std::to_string(runs) + " runs) == 0",
                   failed, 0.0, runs > 0 && failed == 0});
  }
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  Config cfg;
  try {
    if (!parse(argc, argv, cfg)) return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_accuracy: %s\n", e.what());
    return 2;
  }
  const auto t0 = std::chrono::steady_clock::now();

  // Seeds 1..K over a pool of threads; ML seeds (1..K_ml, the slow ones) come first.
  std::vector<SeedResult> results(static_cast<std::size_t>(cfg.seeds));
  std::atomic<int> next{0};
  std::atomic<int> done{0};
  const auto worker = [&] {
    for (int i = next++; i < cfg.seeds; i = next++) {
      results[static_cast<std::size_t>(i)] = run_seed(i + 1, cfg);
      const int n = ++done;
      if (n % 10 == 0 || n == cfg.seeds)
        std::fprintf(stderr, "bench_accuracy: %d/%d seeds\n", n, cfg.seeds);
    }
  };
  std::vector<std::thread> pool;
  for (int t = 0; t < std::min(cfg.threads, cfg.seeds); ++t) pool.emplace_back(worker);
  for (auto& t : pool) t.join();
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

  // Aggregate.
  const auto keys = case_keys(cfg);
  std::vector<Cell> cells;
  for (std::size_t k = 0; k < keys.size(); ++k)
    for (int e = 0; e < kEstimators; ++e)
      if (available(e)) cells.push_back(summarize(results, k, e));

  json j;
  j["config"] = {
      {"seeds", cfg.seeds},
      {"ml_seeds", cfg.ml_seeds},
      {"threads", cfg.threads},
      {"M", cfg.Ms},
      {"sweep_M", cfg.sweep_M},
      {"N", cfg.Ns},
      {"quick", cfg.quick},
      {"scalar", "double"},
      {"scenario", "paper (docs/design.md §6): F = 491.682 mG, sigma = 1 mG, +-20 deg tilt"}};
  json est = json::array();
  for (int e = 0; e < kEstimators; ++e)
    if (available(e)) est.push_back(kNames[static_cast<std::size_t>(e)]);
  j["estimators"] = est;
  j["wall_seconds"] = seconds;
  j["cells"] = json::array();
  for (const auto& c : cells) j["cells"].push_back(to_json(c));

  // Yardsticks per (M, N): RMS of the per-seed CRLB over all seeds, median noise floor.
  j["bounds"] = json::array();
  for (std::size_t k = 0; k < keys.size(); ++k) {
    std::vector<double> cR, cb, fl, ts;
    for (const auto& sr : results) {
      cR.push_back(sr.cases[k].crlb_R);
      cb.push_back(sr.cases[k].crlb_b);
      fl.push_back(sr.cases[k].floor);
      ts.push_back(sr.cases[k].true_std);
    }
    j["bounds"].push_back({{"M", keys[k].first},
                           {"N", keys[k].second},
                           {"crlb_R", num(rms(cR))},
                           {"crlb_b", num(rms(cb))},
                           {"median_floor", num(median(fl))},
                           {"median_true_calibration_std", num(median(ts))}});
  }

  // Fitted exponents: vs M (sensor #1 and array) and vs N (at sweep_M).
  json fits = json::object();
  fits["vs_M"] = json::array();
  fits["vs_N"] = json::array();
  for (int e = 0; e < kEstimators; ++e) {
    if (!available(e)) continue;
    for (const int N : {1, kArray}) {
      std::vector<double> x, med, rm, bias, medb;
      for (const auto& c : cells)
        if (c.estimator == e && c.N == N &&
            std::find(cfg.Ms.begin(), cfg.Ms.end(), c.M) != cfg.Ms.end()) {
          x.push_back(double(c.M));
          med.push_back(c.median_e_R);
          rm.push_back(c.rms_e_R);
          bias.push_back(c.bias_R);
          medb.push_back(c.median_e_b);
        }
      fits["vs_M"].push_back({{"estimator", kNames[static_cast<std::size_t>(e)]},
                              {"N", N},
                              {"median_e_R", fit_exponent(x, med)},
                              {"rms_e_R", fit_exponent(x, rm)},
                              {"bias_R", fit_exponent(x, bias)},
                              {"median_e_b", fit_exponent(x, medb)}});
    }
    std::vector<double> x, med, rm, bias, medb, biasb;
    for (const auto& c : cells)
      if (c.estimator == e && c.M == cfg.sweep_M &&
          std::find(cfg.Ns.begin(), cfg.Ns.end(), c.N) != cfg.Ns.end()) {
        x.push_back(double(c.N));
        med.push_back(c.median_e_R);
        rm.push_back(c.rms_e_R);
        bias.push_back(c.bias_R);
        medb.push_back(c.median_e_b);
        biasb.push_back(c.bias_b);
      }
    fits["vs_N"].push_back({{"estimator", kNames[static_cast<std::size_t>(e)]},
                            {"M", cfg.sweep_M},
                            {"median_e_R", fit_exponent(x, med)},
                            {"rms_e_R", fit_exponent(x, rm)},
                            {"bias_R", fit_exponent(x, bias)},
                            {"median_e_b", fit_exponent(x, medb)},
                            {"bias_b", fit_exponent(x, biasb)}});
  }
  {  // the bound itself
    std::vector<double> x, y;
    for (std::size_t k = 0; k < keys.size(); ++k)
      if (keys[k].first == cfg.sweep_M) {
        x.push_back(double(keys[k].second));
        y.push_back(j["bounds"][k]["crlb_R"].is_number() ? j["bounds"][k]["crlb_R"].get<double>()
                                                         : kNaN);
      }
    fits["crlb_R_vs_N"] = fit_exponent(x, y);
  }
  j["fits"] = fits;

  // Fig. 2: normalized calibrated magnitude over time, figure seed, M = sweep_M.
  json fig = json::object();
  if (cfg.figure_seed >= 1 && cfg.figure_seed <= static_cast<std::uint64_t>(cfg.seeds)) {
    const auto& sr = results[static_cast<std::size_t>(cfg.figure_seed - 1)];
    fig["seed"] = cfg.figure_seed;
    fig["M"] = cfg.sweep_M;
    fig["rate_hz"] = sim::ScenarioParams{}.rate_hz;
    for (const auto& c : sr.cases) {
      if (c.series.empty()) continue;
      json s = json::object();
      for (int e = 0; e < kEstimators; ++e)
        if (!c.series[static_cast<std::size_t>(e)].empty())
          s[kNames[static_cast<std::size_t>(e)]] = c.series[static_cast<std::size_t>(e)];
      s["truth"] = c.series[kEstimators];
      fig[c.N == 1 ? "sensor1" : "array"] = s;
    }
  }
  j["magnitude_series"] = fig;

  // The paper's Table I (its simulation; M is not stated there).
  j["paper_table1"] = {{"sensor1", {{"e_R", 7.8578}, {"e_b", 0.4385}, {"mag_std", 0.0774}}},
                       {"array", {{"e_R", 0.354}, {"e_b", 0.0748}, {"mag_std", 0.0065}}},
                       {"experiment_mag_std", {{"sensor1", 0.02762}, {"array", 0.00745}}}};

  bool ok = true;
  if (cfg.check) {
    const auto checks = regression_checks(cells, cfg);
    for (const auto& c : checks) {
      std::printf("%s  %s: %.6g (limit %.6g)\n", c.pass ? "PASS" : "FAIL", c.name.c_str(), c.value,
                  c.limit);
      ok = ok && c.pass;
    }
    j["checks"] = checks_json(checks);
  }

  std::ofstream f(cfg.out);
  f << j.dump(1) << '\n';
  if (!f) {
    std::fprintf(stderr, "bench_accuracy: cannot write %s\n", cfg.out.c_str());
    return 2;
  }
  // A compact table on stdout for humans and CI logs.
  std::printf("%-11s %-8s %6s %5s %11s %11s %11s %11s %9s %9s\n", "estimator", "set", "M", "ok",
              "bias_R", "median_e_R", "rms_e_R", "median_e_b", "RMS/CRLB", "mag/floor");
  for (const auto& c : cells)
    std::printf("%-11s %-8s %6llu %2d/%-2d %11.3e %11.3e %11.3e %11.3e %9.3f %9.3f\n",
                kNames[static_cast<std::size_t>(c.estimator)],
                c.N == 1 ? "#1" : ("N=" + std::to_string(c.N)).c_str(),
                static_cast<unsigned long long>(c.M), c.valid, c.attempted, c.bias_R, c.median_e_R,
                c.rms_e_R, c.median_e_b, c.ratio_R, c.mag_over_floor);
  std::printf("wall time %.1f s (%d seeds, %d ML seeds, %d threads)\n", seconds, cfg.seeds,
              cfg.ml_seeds, cfg.threads);
  if (cfg.check) std::printf(ok ? "accuracy check: PASS\n" : "accuracy check: FAIL\n");
  return ok ? 0 : 1;
}
