// Accuracy through the command line: simulate -> calibrate round trips over seeds
// 1..20, and the shipped real recording (data/ckexplorer-accmag).
#include "cli_util.hpp"
#include "fit.hpp"
#include "json_io.hpp"

#include <magarray/metrics.hpp>

#include <algorithm>
#include <cstdio>

namespace magarray::tool::test {
namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

std::vector<Method> available_methods() {
  std::vector<Method> m;
  for (Method x : {Method::consistent, Method::akf, Method::ml, Method::ls})
    if (method_available(x)) m.push_back(x);
  return m;
}

struct RoundTrip {
  std::vector<double> e_R_sensor1, e_R_array, e_b_sensor1, e_b_array;
};

/// simulate (paper scenario, 32 sensors, M = 3000) -> calibrate sensor #1 alone
/// and the unified array, F given, σ estimated by the method; seeds 1..20.
RoundTrip round_trip(Method method, const TempDir& dir) {
  RoundTrip rt;
  const std::string m = method_name(method);
  for (int seed = 1; seed <= 20; ++seed) {
    const std::string sim = (dir / "sim.csv").string(), truth = (dir / "truth.json").string();
    const RunResult s =
        run_magarray({"simulate", "--scenario", "paper", "--sensors", "32", "--samples", "3000",
                      "--seed", std::to_string(seed), "-o", sim, "--truth", truth});
    EXPECT_EQ(s.code, 0) << s.err;
    const CalibrationFile t = read_calibration(truth);
    const std::string c1 = (dir / "c1.json").string(), ca = (dir / "ca.json").string();
    const RunResult r1 = run_magarray({"calibrate", sim, "-o", c1, "--method", m, "--field-norm",
                                       "491.682", "-q", "--columns", "mx=m0_x,my=m0_y,mz=m0_z"});
    const RunResult ra =
        run_magarray({"calibrate", sim, "-o", ca, "--method", m, "--field-norm", "491.682", "-q"});
    EXPECT_EQ(r1.code, 0) << m << " seed " << seed << ": " << r1.err;
    EXPECT_EQ(ra.code, 0) << m << " seed " << seed << ": " << ra.err;
    if (r1.code != 0 || ra.code != 0) continue;
    const CalibrationFile e1 = read_calibration(c1), ea = read_calibration(ca);
    rt.e_R_sensor1.push_back(error_R(e1.cal.R, t.per_sensor.at(0).cal.R));
    rt.e_b_sensor1.push_back(error_b(e1.cal.b, t.per_sensor.at(0).cal.b, 491.682));
    rt.e_R_array.push_back(error_R(ea.cal.R, t.cal.R));
    rt.e_b_array.push_back(error_b(ea.cal.b, t.cal.b, 491.682));
  }
  std::printf(
      "round trip %-10s seeds 1..20: median e_R sensor #1 %.5f, array %.6f; median e_b sensor #1 %.5f, array %.6f\n",
      m.c_str(), median(rt.e_R_sensor1), median(rt.e_R_array), median(rt.e_b_sensor1),
      median(rt.e_b_array));
  return rt;
}

TEST(CliAccuracy, RoundTripConsistentMeetsItsThresholds) {
  TempDir dir;
  const RoundTrip rt = round_trip(Method::consistent, dir);
  ASSERT_EQ(rt.e_R_sensor1.size(), 20u);
  EXPECT_LE(median(rt.e_R_sensor1), 0.012);
  EXPECT_LE(median(rt.e_R_array), 0.0015);
}

TEST(CliAccuracy, RoundTripOtherMethodsReported) {
  TempDir dir;
  for (Method m : available_methods()) {
    if (m == Method::consistent) continue;
    const RoundTrip rt = round_trip(m, dir);
    EXPECT_EQ(rt.e_R_array.size(), 20u) << method_name(m);
  }
}

struct RealFigures {
  double magnitude_rel_std, cos_std;
};

RealFigures calibrate_real(Method m, const TempDir& dir) {
  const std::string log = std::string(MAGARRAY_DATA_DIR) + "/ckexplorer-accmag/acc_mag_log.csv";
  const std::string out = (dir / (std::string(method_name(m)) + ".json")).string();
  const RunResult r =
      run_magarray({"calibrate", log, "-o", out, "--method", method_name(m), "--unit", "G", "-q"});
  EXPECT_EQ(r.code, 0) << r.err;
  if (r.code != 0) return {1, 1};
  const CalibrationFile c = read_calibration(out);
  EXPECT_EQ(c.used, 12000u);
  EXPECT_TRUE(c.quality && c.quality->field_gravity_cos_std);
  const RealFigures f{c.quality->magnitude_rel_std, *c.quality->field_gravity_cos_std};
  std::printf(
      "real data ckexplorer-accmag, %-10s: magnitude relative std %.4f %%, cos(field, acc) std %.5f, coverage %.1f %%\n",
      method_name(m), 100 * f.magnitude_rel_std, f.cos_std, 100 * c.quality->direction_coverage);
  return f;
}

TEST(CliAccuracy, RealDataConsistentVersusPlainLeastSquares) {
  TempDir dir;
  const RealFigures ls = calibrate_real(Method::ls, dir);
  for (Method m : available_methods())
    if (m != Method::ls && m != Method::consistent) (void)calibrate_real(m, dir);
  const RealFigures c = calibrate_real(Method::consistent, dir);
  EXPECT_LE(c.magnitude_rel_std, 0.013);
  EXPECT_LE(c.cos_std, 1.02 * ls.cos_std);
}

}  // namespace
}  // namespace magarray::tool::test
