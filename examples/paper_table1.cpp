// The paper's Table I (sensor #1 against the 32-sensor array) computed by magarray, beside the
// paper's numbers.
//
// Usage: paper_table1 [seed = 1] [seeds for the medians = 10] [M for the table = 300]
// Each estimator is one row of `estimators` below: another estimator (one that returns a
// magarray::Calibration from samples, as magarray::calibrate does) is one more line there.
#include <magarray/calibrate.hpp>
#include <magarray/magarray.hpp>
#include <magarray/sim/dataset.hpp>
#if MAGARRAY_EXAMPLE_HAVE_CERES
#include <magarray/ceres/ml.hpp>
#endif

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <optional>
#include <vector>

namespace {

using magarray::Calibration;
using Samples = std::vector<Eigen::Vector3d>;

/// An estimator under comparison: samples (raw, mG) and F in, a calibration (or none) out.
struct Estimator {
  const char* name;
  std::optional<Calibration<double>> (*calibrate)(const Samples& samples, double field_norm);
};

/// One of the library's estimators through its batch entry point, F given. The AKF runs in
/// its own frame (first sample and F), as the paper's; eq. (21) on request. A run with a
/// refused sample counts as no calibration.
template <magarray::Method method, bool paper_eq21 = false>
std::optional<Calibration<double>> batch(const Samples& samples, double field_norm) {
  magarray::CalibrateOptions<double> o;
  o.method = method;
  o.field_norm = field_norm;
  o.akf_frame_from_data = false;
  if (paper_eq21) o.akf.lambda_recursion = magarray::LambdaRecursion::paper_eq21;
  magarray::CalibrateSummary<double> s;
  if (magarray::calibrate(o, samples.begin(), samples.end(), &s) != magarray::Status::ok ||
      s.rejections.total() > 0)
    return std::nullopt;
  return s.calibration;
}

#if MAGARRAY_EXAMPLE_HAVE_CERES
/// The maximum-likelihood reference (Ceres), σ estimated from the residuals.
std::optional<Calibration<double>> ml(const Samples& samples, double field_norm) {
  magarray::MLOptions o;
  o.field_norm = field_norm;
  auto result = magarray::ml_calibrate(samples, o);
  if (!result.ok()) return std::nullopt;
  return result.calibration;
}
#endif

const Estimator estimators[] = {
    {"AKF", batch<magarray::Method::akf>},
    {"AKF, eq. (21)", batch<magarray::Method::akf, true>},
    {"LS, eq. (16)", batch<magarray::Method::least_squares>},  // σ² = 0: the plain LS fit
    {"consistent", batch<magarray::Method::consistent>},
#if MAGARRAY_EXAMPLE_HAVE_CERES
    {"ML (Ceres)", ml},
#endif
};

/// The paper's Table I and Sec. IV.A text (its own random draw, M = 300 by its subscripts).
struct PaperRow {
  const char* name;
  double R[9];
  double b[3];
  double e_R, e_b, std;  // < 0: not given
};
const PaperRow paper_sensor[] = {
    {"paper: reference",
     {1.0124, -0.3170, 0.3674, -0.3170, 0.8938, 0.0709, 0.3674, 0.0709, 1.2407},
     {0.4311, 0.5419, -3.4},
     -1,
     -1,
     -1},
    {"paper: AKF",
     {4.0613, -1.0250, 3.9474, -1.0250, 1.3378, -0.6636, 3.9474, -0.6636, 6.1941},
     {0.1949, 0.5882, -3.7665},
     7.8578,
     0.4385,
     0.0774},
};
const PaperRow paper_array[] = {
    {"paper: reference",
     {1.0124, -0.3170, 0.3674, -0.3170, 0.8938, 0.0709, 0.3674, 0.0709, 1.2407},
     {-0.1281, -0.5878, 0.5096},
     -1,
     -1,
     -1},
    {"paper: AKF",
     {1.1653, -0.3572, 0.5085, -0.3572, 0.9568, 0.0509, 0.5085, 0.0509, 1.4734},
     {-0.1707, -0.5806, 0.4485},
     0.354,
     0.0748,
     0.0065},
};

/// One table row: R over three lines, b/F and the metrics on the first.
void print_row(const char* name, const Eigen::Matrix3d& R, const Eigen::Vector3d& bF, double e_R,
               double e_b, double std) {
  for (int r = 0; r < 3; ++r) {
    std::printf("  %-18s [% 8.4f % 8.4f % 8.4f]", r == 0 ? name : "", R(r, 0), R(r, 1), R(r, 2));
    if (r == 0) {
      std::printf("  [% 8.4f % 8.4f % 8.4f]", bF(0), bF(1), bF(2));
      auto num = [](double v, const char* fmt) {
        if (v < 0)
          std::printf("%10s", "-");
        else
          std::printf(fmt, v);
      };
      num(e_R, "%10.4f");
      num(e_b, "%10.5f");
      num(std, "%10.5f");
    }
    std::printf("\n");
  }
}

void print_paper_row(const PaperRow& p) {
  print_row(p.name, Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(p.R),
            Eigen::Map<const Eigen::Vector3d>(p.b), p.e_R, p.e_b, p.std);
}

double magnitude_std(const Calibration<double>& cal, const Samples& samples) {
  return magarray::magnitude_statistics(cal, samples).std();
}

struct Source {
  const char* title;
  Samples samples;
  Eigen::Matrix3d R;
  Eigen::Vector3d b;
  std::optional<magarray::CalibrationCovariance<double>> bound;  ///< CRLB of (R, b) on this run
};

std::vector<Source> sources(std::uint64_t seed, std::uint64_t M) {
  magarray::sim::ScenarioParams p;  // the paper's Sec. IV.A defaults
  p.seed = seed;
  p.samples = M;
  const auto d = magarray::sim::generate<double, 32>(p);
  // The bound for this run's own trajectory of body-frame field directions.
  const auto bound_sensor =
      magarray::crlb(d.truth.C_sensor(0), p.field_norm, p.noise_std, d.field_body);
  const auto bound_array =
      magarray::crlb_unified(d.truth.C_bar, p.field_norm, p.noise_std, 32, d.field_body);
  return {{"Sensor #1", d.sensor(0), d.truth.R_sensor(0), d.truth.b_sensor(0), bound_sensor},
          {"Magnetometer array (32)", d.average(), d.truth.R_bar, d.truth.b_bar, bound_array}};
}

double median(std::vector<double> v) {
  if (v.empty()) return -1;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return 0.5 * (v[(n - 1) / 2] + v[n / 2]);
}

}  // namespace

int main(int argc, char** argv) {
  const std::uint64_t seed = argc > 1 ? std::strtoull(argv[1], nullptr, 10) : 1;
  const std::uint64_t seeds = argc > 2 ? std::strtoull(argv[2], nullptr, 10) : 10;
  const std::uint64_t M = argc > 3 ? std::strtoull(argv[3], nullptr, 10) : 300;
  const double F = magarray::sim::ScenarioParams{}.field_norm;
  int failures = 0;

  std::printf(
      "magarray %s: the paper's Table I, scenario of Sec. IV.A (N = 32, M = %llu, seed %llu)\n",
      MAGARRAY_VERSION_STRING, static_cast<unsigned long long>(M),
      static_cast<unsigned long long>(seed));
  std::printf(
      "e_R = |vec(R^ - R)|, e_b = |b^ - b|/F (eqs. 32-33); std: of |C^-1 (m - b)|/F over the run.\n");
  std::printf("The paper's rows are its own random draw: compare errors, not entries.\n\n");
  std::printf("  %-18s %-28s  %-28s%10s%10s%10s\n", "", "R", "b / F", "e_R", "e_b", "std");
  const auto src = sources(seed, M);
  for (std::size_t s = 0; s < src.size(); ++s) {
    const Source& x = src[s];
    std::printf("%s\n", x.title);
    const auto truth = Calibration<double>::from_ellipsoid(x.R, x.b, F);
    print_row("truth", x.R, x.b / F, -1, -1, magnitude_std(*truth, x.samples));
    for (const auto& p : s == 0 ? paper_sensor : paper_array) print_paper_row(p);
    if (x.bound)  // an RMS over noise draws, not one draw's error
      std::printf("  %-18s %-28s  %-28s%10.4f%10.5f%10s\n", "CRLB (RMS)", "", "", x.bound->rms_R(),
                  x.bound->rms_b(), "-");
    else
      ++failures;
    for (const auto& est : estimators) {
      const auto cal = est.calibrate(x.samples, F);
      if (!cal) {
        std::printf("  %-18s no calibration\n", est.name);
        ++failures;
        continue;
      }
      print_row(est.name, cal->R, cal->b / F, magarray::error_R(cal->R, x.R),
                magarray::error_b(cal->b, x.b, F), magnitude_std(*cal, x.samples));
    }
  }

  // Medians over seeds 1..K, for the paper's M = 300 and for M = 3000.
  std::printf("\nMedians over seeds 1..%llu%28s%10s%10s%10s\n",
              static_cast<unsigned long long>(seeds), "", "e_R", "e_b", "std");
  for (std::uint64_t m : {std::uint64_t{300}, std::uint64_t{3000}}) {
    const std::size_t n_est = sizeof estimators / sizeof estimators[0];
    std::vector<std::vector<double>> eR(2 * n_est), eb(2 * n_est), sd(2 * n_est), sd_truth(2);
    double bound_R2[2] = {0, 0}, bound_b2[2] = {0, 0};
    for (std::uint64_t k = 1; k <= seeds; ++k) {
      const auto src_k = sources(k, m);
      for (std::size_t s = 0; s < 2; ++s) {
        const auto truth = Calibration<double>::from_ellipsoid(src_k[s].R, src_k[s].b, F);
        sd_truth[s].push_back(magnitude_std(*truth, src_k[s].samples));
        if (src_k[s].bound) {
          bound_R2[s] += src_k[s].bound->rms_R() * src_k[s].bound->rms_R();
          bound_b2[s] += src_k[s].bound->rms_b() * src_k[s].bound->rms_b();
        } else {
          ++failures;
        }
        for (std::size_t e = 0; e < n_est; ++e) {
          const auto cal = estimators[e].calibrate(src_k[s].samples, F);
          if (!cal) {
            ++failures;
            continue;
          }
          eR[s * n_est + e].push_back(magarray::error_R(cal->R, src_k[s].R));
          eb[s * n_est + e].push_back(magarray::error_b(cal->b, src_k[s].b, F));
          sd[s * n_est + e].push_back(magnitude_std(*cal, src_k[s].samples));
        }
      }
    }
    for (std::size_t s = 0; s < 2; ++s) {
      const PaperRow& paper = (s == 0 ? paper_sensor : paper_array)[1];
      std::printf("  M = %-5llu %-24s %-18s%10s%10s%10.5f\n", static_cast<unsigned long long>(m),
                  src[s].title, "truth", "-", "-", median(sd_truth[s]));
      std::printf("  M = %-5llu %-24s %-18s%10.4f%10.5f%10.5f\n",
                  static_cast<unsigned long long>(m), src[s].title, "paper (its run)", paper.e_R,
                  paper.e_b, paper.std);
      // The bound is on the RMS error; for these near-Gaussian errors the median of e_R
      // lies a little below the RMS.
      std::printf("  M = %-5llu %-24s %-18s%10.4f%10.5f%10s\n", static_cast<unsigned long long>(m),
                  src[s].title, "CRLB (RMS)", std::sqrt(bound_R2[s] / static_cast<double>(seeds)),
                  std::sqrt(bound_b2[s] / static_cast<double>(seeds)), "-");
      for (std::size_t e = 0; e < n_est; ++e)
        std::printf("  M = %-5llu %-24s %-18s%10.4f%10.5f%10.5f\n",
                    static_cast<unsigned long long>(m), src[s].title, estimators[e].name,
                    median(eR[s * n_est + e]), median(eb[s * n_est + e]),
                    median(sd[s * n_est + e]));
    }
  }
  return failures == 0 ? 0 : 1;
}
