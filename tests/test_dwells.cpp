// The heading pipeline on the dwell simulation (sim/dwells.hpp): rest detection, the
// accelerometer's calibration against its bound, the alignment and dip from calibrated
// static pairs, and the heading against the truth.
#include <magarray/alignment.hpp>
#include <magarray/alignment_crlb.hpp>
#include <magarray/consistent.hpp>
#include <magarray/crlb.hpp>
#include <magarray/heading.hpp>
#include <magarray/metrics.hpp>
#include <magarray/sim/dwells.hpp>
#include <magarray/static_detector.hpp>

#include "dwell_pipeline.hpp"
#include "test_util.hpp"

#include <cmath>
#include <cstdio>
#include <limits>
#include <optional>
#include <vector>

namespace magarray {
namespace {

using sim::deg;
using test::calibrate;
using test::detect;
using test::Pipeline;
using test::run_of;

double wrapped(double a) { return std::remainder(a, 2 * 3.14159265358979323846); }

// The detector finds the dwells and not the moves: of the dwell samples a whole window
// inside their dwell, at least 95% are at rest; of the moving samples, none.
TEST(Dwells, DetectorFindsTheDwells) {
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    sim::DwellParams p;
    p.seed = seed;
    sim::DwellTruth truth;
    const auto run = run_of(p, truth);
    const auto rest = detect(run);
    const int per = p.dwell_samples + p.move_samples;
    const int window = static_cast<int>(StaticOptions<double>().window);
    std::uint64_t dwell = 0, found = 0, moving = 0, false_rest = 0;
    for (std::size_t k = 0; k < run.size(); ++k) {
      const int j = static_cast<int>(k % static_cast<std::size_t>(per));
      // Dwell samples with a whole window of the dwell around them.
      const int half = (window - 1) / 2;
      if (run[k].at_rest && j >= half && j + half < p.dwell_samples) {
        ++dwell;
        found += rest[k];
      }
      if (!run[k].at_rest) {
        ++moving;
        false_rest += rest[k];
      }
    }
    EXPECT_GE(static_cast<double>(found), 0.95 * static_cast<double>(dwell)) << seed;
    EXPECT_EQ(false_rest, 0u) << seed << " of " << moving;
  }
}

// The simulated gyroscope reads the attitude's own rate: over a move, consecutive attitudes
// differ by Exp(ω^b / rate_hz) in the body frame; at rest the rate is zero; and the reading's
// error has the bias and σ of the parameters. The magnetometer and accelerometer samples of a
// seed do not depend on the gyroscope's parameters.
TEST(Dwells, GyroscopeReadsTheAttitudesRate) {
  sim::DwellParams p;
  p.seed = 3;
  p.dwells = 20;
  sim::DwellScenario sc(p);
  sim::DwellSample prev, s;
  ASSERT_TRUE(sc.next(prev));
  double worst = 0, sum2 = 0;
  Eigen::Vector3d err_sum = Eigen::Vector3d::Zero();
  std::uint64_t n = 0, moving = 0;
  while (sc.next(s)) {
    if (!s.at_rest) {
      const Eigen::Vector3d w = s.rate / p.rate_hz;  // the turn of one sample interval
      const Eigen::Matrix3d step =
          w.norm() > 0 ? Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix()
                       : Eigen::Matrix3d::Identity();
      worst = std::max(worst, (prev.attitude * step - s.attitude).cwiseAbs().maxCoeff());
      ++moving;
    } else {
      EXPECT_EQ(s.rate, Eigen::Vector3d::Zero());
    }
    const Eigen::Vector3d e = s.gyro - s.rate - sc.truth().b_g;
    err_sum += e;
    sum2 += e.squaredNorm();
    n += 3;
    prev = s;
  }
  ASSERT_GT(moving, 500u);
  EXPECT_LT(worst, 1e-12);
  const double per_axis = static_cast<double>(n) / 3;
  EXPECT_LT(err_sum.cwiseAbs().maxCoeff() / per_axis, 4 * p.gyro_noise / std::sqrt(per_axis));
  EXPECT_NEAR(std::sqrt(sum2 / static_cast<double>(n)), p.gyro_noise, 0.05 * p.gyro_noise);
  EXPECT_GT(sc.truth().b_g.norm(), 0.0);

  sim::DwellParams q = p;
  q.gyro_noise = 0.1;
  q.gyro_bias_std = 1;
  sim::DwellScenario a(p), b(q);
  sim::DwellSample sa, sb;
  while (a.next(sa)) {
    ASSERT_TRUE(b.next(sb));
    ASSERT_EQ(sa.mag, sb.mag);
    ASSERT_EQ(sa.accel, sb.accel);
  }
}

// The refusals leave the window as it was; invalid options refuse everything.
TEST(Dwells, DetectorRefusals) {
  StaticDetector<float, 8> det;
  EXPECT_EQ(det.options_status(), Status::invalid_argument);  // window 25 > capacity 8
  StaticOptions<float> o;
  o.window = 4;
  StaticDetector<float, 8> d(o);
  ASSERT_EQ(d.options_status(), Status::ok);
  for (int i = 0; i < 4; ++i) ASSERT_EQ(d.add(Vector3<float>(0, 0, 1)), Status::ok);
  EXPECT_TRUE(d.at_rest());
  EXPECT_EQ(d.add(Vector3<float>(std::numeric_limits<float>::quiet_NaN(), 0, 1)),
            Status::non_finite_sample);
  EXPECT_EQ(d.add(Vector3<float>::Zero()), Status::out_of_range);
  EXPECT_TRUE(d.at_rest());
  EXPECT_EQ(d.add(Vector3<float>(0, 1, 0)), Status::ok);  // turned: no longer at rest
  EXPECT_FALSE(d.at_rest());
  EXPECT_GT(d.figures().direction_rms, 0.5f);
  // A gyroscope over its threshold makes a still accelerometer not at rest.
  StaticDetector<float, 8> g(o);
  for (int i = 0; i < 4; ++i)
    ASSERT_EQ(g.add(Vector3<float>(0, 0, 1), Vector3<float>(0, 0.2f, 0)), Status::ok);
  EXPECT_FALSE(g.at_rest());
  EXPECT_NEAR(g.figures().rate_rms, 0.2f, 1e-6f);
  for (float bad : {-1.0f, std::numeric_limits<float>::infinity()}) {
    StaticOptions<float> b = o;
    b.max_direction_rms = bad;
    EXPECT_EQ(b.validate(8), Status::invalid_argument);
  }
}

// Monte Carlo, seeds 1..50 of the full-sphere dwells (70 dwells of 40 samples at rest,
// σm = 0.4% of F, σa = 2 mg, a 2° misalignment), for one magnetometer and for the unified
// average of the paper's 32:
//  - the accelerometer's e_R and e_b RMS are within 1.2× their Cramér–Rao bound;
//  - the alignment is within 0.1° and the dip within 0.05° (RMS);
//  - the RMS heading over the samples at rest is within 1.15× that of the same formula with
//    the true calibrations and alignment.
TEST(Dwells, PipelineMeetsItsTargets) {
  struct Case {
    sim::DwellAttitudes kind;
    int sensors;
  };
  for (const Case c :
       {Case{sim::DwellAttitudes::full_sphere, 1}, Case{sim::DwellAttitudes::tilt20, 1},
        Case{sim::DwellAttitudes::full_sphere, 32}, Case{sim::DwellAttitudes::tilt20, 32}}) {
    const sim::DwellAttitudes kind = c.kind;
    double se_R = 0, se_b = 0, crlb_R = 0, crlb_b = 0, se_rot = 0, se_dip = 0, se_h = 0,
           se_h_true = 0, reported_rot = 0;
    std::uint64_t headings = 0;
    const int seeds = 50;
    for (int seed = 1; seed <= seeds; ++seed) {
      sim::DwellParams p;
      p.seed = static_cast<std::uint64_t>(seed);
      p.attitudes = kind;
      p.sensors = c.sensors;
      sim::DwellTruth t;
      const auto run = run_of(p, t);
      const auto rest = detect(run);
      const Eigen::Matrix3d R_a = (t.C_a * t.C_a.transpose()).inverse();
      Calibration<double> true_mag, true_accel;
      ASSERT_EQ(Calibration<double>::from_ellipsoid((t.C_m * t.C_m.transpose()).inverse(), t.b_m,
                                                    p.field_norm, true_mag),
                Status::ok);
      ASSERT_EQ(Calibration<double>::from_ellipsoid(R_a, t.b_a, 1.0, true_accel), Status::ok);
      Pipeline est;
      if (kind == sim::DwellAttitudes::tilt20) {
        // ±20° of tilt leaves the accelerometer's directions on a cap about the vertical:
        // its ellipsoid is refused (weak_excitation); the alignment takes the true one.
        ASSERT_EQ(calibrate(run, rest, p.field_norm, std::nullopt, est), Status::weak_excitation);
        ASSERT_EQ(calibrate(run, rest, p.field_norm, true_accel, est), Status::ok) << seed;
      } else {
        ASSERT_EQ(calibrate(run, rest, p.field_norm, std::nullopt, est), Status::ok) << seed;
      }
      if (kind == sim::DwellAttitudes::full_sphere) {
        // The accelerometer against its bound, over the directions it was fed.
        std::vector<Eigen::Vector3d> dirs;
        for (std::size_t k = 0; k < run.size(); ++k)
          if (rest[k]) dirs.push_back(run[k].attitude.transpose() * Eigen::Vector3d::UnitZ());
        const auto bound = crlb<double>(t.C_a, 1.0, p.accel_noise, dirs);
        ASSERT_TRUE(bound.has_value());
        se_R += std::pow(error_R<double>(est.accel.R, R_a), 2);
        se_b += std::pow(error_b<double>(est.accel.b, t.b_a, 1.0), 2);
        crlb_R += std::pow(bound->rms_R(), 2);
        crlb_b += std::pow(bound->rms_b(), 2);
      }
      // The alignment against the truth's (between the two symmetric-root frames).
      const Eigen::AngleAxisd e(t.alignment * est.alignment.rotation.transpose());
      se_rot += e.angle() * e.angle();
      se_dip += std::pow(est.alignment.dip - t.dip, 2);
      reported_rot += std::pow(est.alignment.angle_std(), 2);
      // Heading of the accelerometer's calibrated frame's forward axis (the IMU frame).
      const Eigen::Matrix3d P_a = sim::symmetric_root_rotation(t.C_a);
      const double D = p.declination_deg * deg;
      for (std::size_t k = 0; k < run.size(); ++k) {
        if (!rest[k]) continue;
        const Eigen::Vector3d fwd = run[k].attitude * P_a.transpose() * Eigen::Vector3d::UnitY();
        const double truth = std::atan2(fwd(0), fwd(1));
        Heading<double> h, h_true;
        ASSERT_EQ(tilt_compensated_heading(est.accel.apply(run[k].accel), est.mag.apply(run[k].mag),
                                           est.alignment, D, {}, h),
                  Status::ok);
        ASSERT_EQ(tilt_compensated_heading<double>(true_accel.apply(run[k].accel),
                                                   true_mag.apply(run[k].mag), t.alignment, D, {},
                                                   h_true),
                  Status::ok);
        se_h += std::pow(wrapped(h.heading - truth), 2);
        se_h_true += std::pow(wrapped(h_true.heading - truth), 2);
        ++headings;
      }
    }
    const double rms_R = std::sqrt(se_R / seeds), rms_b = std::sqrt(se_b / seeds);
    const double b_R = std::sqrt(crlb_R / seeds), b_b = std::sqrt(crlb_b / seeds);
    const double rot = std::sqrt(se_rot / seeds) / deg, dip = std::sqrt(se_dip / seeds) / deg;
    const double h = std::sqrt(se_h / static_cast<double>(headings)) / deg;
    const double h_true = std::sqrt(se_h_true / static_cast<double>(headings)) / deg;
    std::printf("%d magnetometer%s (%s):\n", c.sensors,
                c.sensors > 1 ? "s, their unified average" : "",
                kind == sim::DwellAttitudes::full_sphere ? "full sphere" : "+-20 deg tilt");
    if (kind == sim::DwellAttitudes::full_sphere)
      std::printf(
          "  full sphere: accel e_R RMS %.3e (bound %.3e, ratio %.3f), e_b RMS %.3e "
          "(bound %.3e, ratio %.3f)\n",
          rms_R, b_R, rms_R / b_R, rms_b, b_b, rms_b / b_b);
    else
      std::printf(
          "  +-20 deg tilt: the accelerometer's ellipsoid is refused (weak_excitation); "
          "the rest with its true calibration\n");
    std::printf(
        "  alignment RMS %.4f deg (reported 1 sigma %.4f), dip RMS %.4f deg; static "
        "heading RMS %.4f deg, with the true parameters %.4f deg (ratio %.3f)\n",
        rot, std::sqrt(reported_rot / seeds) / deg, dip, h, h_true, h / h_true);
    if (kind == sim::DwellAttitudes::tilt20) {
      // The targets are for the full sphere; at ±20° the alignment and the heading
      // still meet theirs, the dip (0.11°, from the weaker magnetometer fit) does not.
      EXPECT_LT(rot, 0.1);
      EXPECT_LT(h / h_true, 1.15);
    }
    if (kind == sim::DwellAttitudes::full_sphere) {
      EXPECT_LT(rms_R / b_R, 1.2);
      EXPECT_LT(rms_b / b_b, 1.2);
      EXPECT_LT(rot, 0.1);
      EXPECT_LT(dip, 0.05);
      EXPECT_LT(h / h_true, 1.15);
    }
  }
}

// The heading's error bar holds the calibrations' own errors (heading.hpp with
// HeadingParameters, the joint bound of alignment_crlb.hpp at the streaming estimate).
// Seeds 1..50 of the full-sphere dwells: calibrated on the first 20 dwells, the heading
// read on the next 20 (new attitudes, new noise: the calibrations are used as in flight).
// The error of each dwell's mean heading has a predicted variance of the mean noise variance
// over its n samples at rest plus the parameters' (the same for every sample of a dwell).
// The RMS error over the RMS predicted 1σ is within 20% of 1; with the alignment's
// covariance alone in place of the parameters' it is printed beside.
TEST(Dwells, HeadingErrorBarHoldsTheCalibrations) {
  double se = 0, sv = 0, sv_alignment_only = 0;
  int dwells = 0;
  for (int seed = 1; seed <= 50; ++seed) {
    sim::DwellParams p;
    p.seed = static_cast<std::uint64_t>(seed);
    p.dwells = 40;
    sim::DwellTruth t;
    const auto run = run_of(p, t);
    const auto rest = detect(run);
    const int per = p.dwell_samples + p.move_samples;
    const std::size_t half = static_cast<std::size_t>(p.dwells / 2 * per);
    const std::vector<sim::DwellSample> fit_run(run.begin(), run.begin() + static_cast<long>(half));
    const std::vector<bool> fit_rest(rest.begin(), rest.begin() + static_cast<long>(half));
    Pipeline est;
    ASSERT_EQ(calibrate(fit_run, fit_rest, p.field_norm, std::nullopt, est), Status::ok) << seed;
    JointAlignmentModel<double> model;
    model.C_m = est.mag.Cinv.inverse();
    model.field_norm = p.field_norm;
    model.sigma_m = p.mag_noise * p.field_norm;
    model.C_a = est.accel.Cinv.inverse();
    model.sigma_a = p.accel_noise;
    model.rotation = est.alignment.rotation;
    model.dip = est.alignment.dip;
    std::vector<StaticPair<double>> pairs;
    std::vector<Eigen::Vector3d> moving;
    for (std::size_t k = 0; k < half; ++k) {
      const Eigen::Vector3d m = est.mag.apply(run[k].mag);
      if (rest[k])
        pairs.push_back({m, est.accel.apply(run[k].accel)});
      else
        moving.push_back(m);
    }
    const auto bound = joint_alignment_crlb(model, pairs, moving);
    ASSERT_TRUE(bound.has_value()) << seed;
    HeadingParameters<double> hp;
    hp.mag_Cinv = est.mag.Cinv;
    hp.field_norm = p.field_norm;
    hp.accel_Cinv = est.accel.Cinv;
    hp.covariance = bound->covariance;
    HeadingUncertainty<double> noise;
    noise.accel = p.accel_noise * p.accel_noise * est.accel.Cinv * est.accel.Cinv.transpose();
    noise.mag = std::pow(p.mag_noise * p.field_norm, 2) * est.mag.Cinv * est.mag.Cinv.transpose();
    const Eigen::Matrix3d P_a = sim::symmetric_root_rotation(t.C_a);
    const double D = p.declination_deg * deg;  // the truth is true heading
    for (int d = p.dwells / 2; d < p.dwells; ++d) {
      double err = 0, noise_var = 0, param_var = 0, rotation_var = 0;
      int n = 0;
      for (int j = 0; j < p.dwell_samples; ++j) {
        const std::size_t k = static_cast<std::size_t>(d * per + j);
        if (!rest[k]) continue;
        const Eigen::Vector3d fwd = run[k].attitude * P_a.transpose() * Eigen::Vector3d::UnitY();
        const double truth = std::atan2(fwd(0), fwd(1));
        const Eigen::Vector3d a = est.accel.apply(run[k].accel), m = est.mag.apply(run[k].mag);
        Heading<double> h, hn, hpar, hrot;
        ASSERT_EQ(tilt_compensated_heading(a, m, est.alignment.rotation, D, noise, hp, h),
                  Status::ok);
        ASSERT_EQ(tilt_compensated_heading(a, m, est.alignment.rotation, D, noise, hn), Status::ok);
        ASSERT_EQ(tilt_compensated_heading(a, m, est.alignment.rotation, D, {}, hp, hpar),
                  Status::ok);
        ASSERT_EQ(tilt_compensated_heading(a, m, est.alignment, D, {}, hrot), Status::ok);
        err += wrapped(h.heading - truth);
        noise_var += hn.std * hn.std;
        param_var += hpar.std * hpar.std;
        rotation_var += hrot.std * hrot.std;
        ++n;
      }
      if (n == 0) continue;
      err /= n;
      se += err * err;
      sv += noise_var / n / n + param_var / n;
      sv_alignment_only += noise_var / n / n + rotation_var / n;
      ++dwells;
    }
  }
  const double ratio = std::sqrt(se / sv), ratio_alignment = std::sqrt(se / sv_alignment_only);
  std::printf(
      "dwell-mean headings over %d dwells: RMS error %.4f deg; predicted 1 sigma %.4f deg "
      "with the parameters' covariance (error/predicted %.3f), %.4f deg with the "
      "alignment's alone (%.3f)\n",
      dwells, std::sqrt(se / dwells) / deg, std::sqrt(sv / dwells) / deg, ratio,
      std::sqrt(sv_alignment_only / dwells) / deg, ratio_alignment);
  EXPECT_NEAR(ratio, 1.0, 0.2);
}

}  // namespace
}  // namespace magarray
