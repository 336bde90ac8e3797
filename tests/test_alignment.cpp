// The magnetometer-to-accelerometer alignment R and dip δ (alignment.hpp): recovery, the
// Cramér–Rao bound by Monte Carlo, unobservable orientations, and the estimator contract.
#include "heap_counter.hpp"  // first: before Eigen

#include <magarray/alignment.hpp>
#include <magarray/alignment_crlb.hpp>
#include <magarray/heading.hpp>
#include <magarray/sim/scenario.hpp>

#include "test_util.hpp"

#include <algorithm>
#include <cstring>
#include <limits>
#include <type_traits>
#include <vector>

namespace magarray {
namespace {

using sim::deg;

/// Static dwells: `attitudes` board attitudes, `per_dwell` samples at each, the field at dip
/// δ and declination −5.9° (unit norm F = 1 would hide a unit mistake: F = 491.7 mG, the
/// specific force 1 g). The magnetometer frame is turned from the board's by R_true
/// (m_mag = R_trueᵀ m_board); noise σm·F and σa·g per axis.
struct Dwells {
  std::vector<Eigen::Vector3d> m, a;            // noisy: magnetometer, accelerometer
  std::vector<Eigen::Vector3d> m_true, a_true;  // noise-free unit vectors
  std::vector<Eigen::Matrix3d> Q;               // C_b^n of each dwell
  Eigen::Matrix3d R_true = Eigen::Matrix3d::Identity();
  double dip = 0;
  int per_dwell = 0;
};

enum class Attitudes { full_sphere, tilt20, yaw_only, two_verticals, pitch_only };

Dwells make_dwells(std::uint64_t seed, Attitudes kind, double dip_deg = 47.5,
                   double misalignment_deg = 2.0, int attitudes = 70, int per_dwell = 40,
                   double sigma_m = 0.004, double sigma_a = 0.002) {
  sim::NormalSampler rng(seed);
  Dwells d;
  d.dip = dip_deg * deg;
  d.per_dwell = per_dwell;
  const Eigen::Vector3d axis = test::random_unit(rng);
  d.R_true = Eigen::AngleAxisd(misalignment_deg * deg, axis).toRotationMatrix();
  const double F = 491.7;
  const Eigen::Vector3d h = F * sim::field_direction(-5.9, dip_deg);  // ENU
  const Eigen::Vector3d up(0, 0, 1);
  for (int k = 0; k < attitudes; ++k) {
    Eigen::Matrix3d Q;  // C_b^n
    switch (kind) {
      case Attitudes::full_sphere: Q = test::random_rotation(rng); break;
      case Attitudes::tilt20:
        Q = sim::body_to_nav((2 * rng.uniform() - 1) * 20 * deg, (2 * rng.uniform() - 1) * 20 * deg,
                             rng.uniform() * 360 * deg);
        break;
      case Attitudes::yaw_only: Q = sim::body_to_nav(0, 0, rng.uniform() * 360 * deg); break;
      case Attitudes::two_verticals:
        Q = sim::body_to_nav(k % 2 ? 30 * deg : 0, 0, rng.uniform() * 360 * deg);
        break;
      case Attitudes::pitch_only:  // tilts about the board's x only: coplanar verticals
        Q = sim::body_to_nav((2 * rng.uniform() - 1) * 60 * deg, 0, rng.uniform() * 360 * deg);
        break;
    }
    d.Q.push_back(Q);
    const Eigen::Vector3d a_board = Q.transpose() * up;
    const Eigen::Vector3d m_mag = d.R_true.transpose() * (Q.transpose() * h);
    for (int j = 0; j < per_dwell; ++j) {
      d.m_true.push_back(m_mag / F);
      d.a_true.push_back(a_board);
      d.m.push_back(m_mag + sigma_m * F * Eigen::Vector3d(rng(), rng(), rng()));
      d.a.push_back(a_board + sigma_a * Eigen::Vector3d(rng(), rng(), rng()));
    }
  }
  return d;
}

template <class E>
Status feed(E& e, const Dwells& d) {
  using S = typename E::Scalar;
  for (std::size_t k = 0; k < d.m.size(); ++k) {
    const Status st = e.add(d.m[k].cast<S>(), d.a[k].cast<S>());
    if (st != Status::ok) return st;
  }
  return Status::ok;
}

/// Rotation vector φ of R_true R̂ᵀ: the left error, R_true = exp([φ]×) R̂.
Eigen::Vector3d rotation_error(const Eigen::Matrix3d& R_true, const Eigen::Matrix3d& R_hat) {
  const Eigen::AngleAxisd aa(R_true * R_hat.transpose());
  return aa.angle() * aa.axis();
}

/// The bound (Σ I_k)⁻¹ at the truth for σm, σa per axis of the unit vectors.
Eigen::Matrix4d bound(const Dwells& d, double sigma_m, double sigma_a) {
  Eigen::Matrix4d I = Eigen::Matrix4d::Zero();
  for (std::size_t k = 0; k < d.m_true.size(); ++k)
    I += alignment_information<double>(d.R_true, d.dip, d.m_true[k], d.a_true[k], sigma_m, sigma_a);
  return I.ldlt().solve(Eigen::Matrix4d::Identity());
}

template <class S>
std::vector<std::uint8_t> blob_of(const AlignmentEstimator<S>& e) {
  std::vector<std::uint8_t> b(AlignmentEstimator<S>::state_bytes);
  EXPECT_EQ(e.save(b.data(), b.size()), Status::ok);
  return b;
}

template <class S>
class AlignmentTest : public ::testing::Test {};
TYPED_TEST_SUITE(AlignmentTest, test::Scalars);

// Without noise, R and δ come back to rounding, from any orientation set that determines
// them, in either hemisphere and at the equator.
TYPED_TEST(AlignmentTest, NoiseFreePairsGiveTheTruth) {
  using S = TypeParam;
  const double tol = std::is_same_v<S, float> ? 2e-4 : 1e-9;
  struct Case {
    Attitudes kind;
    double dip, misalignment;
  };
  for (const Case c : {Case{Attitudes::full_sphere, 47.5, 2}, Case{Attitudes::tilt20, 47.5, 2},
                       Case{Attitudes::full_sphere, -62, 5}, Case{Attitudes::full_sphere, 0, 3},
                       Case{Attitudes::full_sphere, 80, 1}, Case{Attitudes::two_verticals, 47.5, 2},
                       Case{Attitudes::full_sphere, 30, 40}}) {
    const Dwells d = make_dwells(7, c.kind, c.dip, c.misalignment, 70, 1, 0, 0);
    AlignmentEstimator<S> e;
    ASSERT_EQ(feed(e, d), Status::ok);
    typename AlignmentEstimator<S>::Summary s;
    ASSERT_EQ(e.solve(s), Status::ok) << c.dip << " " << static_cast<int>(c.kind);
    EXPECT_LT(rotation_error(d.R_true, s.alignment.rotation.template cast<double>()).norm(), tol)
        << c.dip;
    EXPECT_NEAR(static_cast<double>(s.alignment.dip), d.dip, tol) << c.dip;
    EXPECT_NEAR(static_cast<double>(s.alignment.angle()), c.misalignment * deg, 10 * tol);
    EXPECT_NEAR(
        (s.alignment.rotation * s.alignment.rotation.transpose() - Matrix3<S>::Identity()).norm(),
        0, 10 * tol);
    EXPECT_GT(static_cast<double>(s.alignment.rotation.determinant()), 0);
  }
}

// The joint bound (alignment_crlb.hpp) carries the calibrations' uncertainty: its (φ, δ)
// block is at least the bound for given calibrations (their difference positive
// semi-definite, and larger in trace), it scales as σ², and it is refused where no bound
// exists. Float agrees with double.
TYPED_TEST(AlignmentTest, JointBoundHoldsTheCalibrationsUncertainty) {
  using S = TypeParam;
  const Dwells d = make_dwells(11, Attitudes::full_sphere, 47.5, 2.0, 70, 1, 0, 0);
  const double F = 491.7, c = 1.3, sigma_m = 0.004 * F, sigma_a = 0.002;
  std::vector<StaticPair<S>> pairs;
  for (std::size_t k = 0; k < d.m_true.size(); ++k)
    for (int j = 0; j < 40; ++j) pairs.push_back({d.m_true[k].cast<S>(), d.a_true[k].cast<S>()});
  sim::NormalSampler rng(5);
  std::vector<Vector3<S>> moving;
  for (int k = 0; k < 2000; ++k) moving.push_back(test::random_unit(rng).cast<S>());
  JointAlignmentModel<S> m;
  m.C_m = Matrix3<S>::Identity() * S(c);
  m.field_norm = S(F);
  m.sigma_m = S(sigma_m);
  m.C_a = Matrix3<S>::Identity();
  m.sigma_a = S(sigma_a);
  m.rotation = d.R_true.cast<S>();
  m.dip = S(d.dip);
  const auto joint = joint_alignment_crlb(m, pairs, moving);
  ASSERT_TRUE(joint.has_value());
  // The bound for given calibrations: unit-vector noise σm/(c F) and σa.
  Eigen::Matrix4d I = Eigen::Matrix4d::Zero();
  for (std::size_t k = 0; k < d.m_true.size(); ++k)
    I += 40 * alignment_information<double>(d.R_true, d.dip, d.m_true[k], d.a_true[k],
                                            sigma_m / (c * F), sigma_a);
  const Eigen::Matrix4d given = I.ldlt().solve(Eigen::Matrix4d::Identity());
  const Eigen::Matrix4d diff = joint->alignment().template cast<double>() - given;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> es(0.5 * (diff + diff.transpose()));
  const double tol = std::is_same_v<S, float> ? 1e-3 : 1e-9;
  EXPECT_GT(es.eigenvalues().minCoeff(), -tol * given.trace());
  EXPECT_GT(diff.trace(), 0.01 * given.trace());  // 4.6% here: far beyond rounding
  EXPECT_GT(joint->magnetometer.rms_R(), S(0));
  EXPECT_GT(joint->accelerometer.rms_b(), S(0));
  // σ twice as large: four times the covariance.
  JointAlignmentModel<S> m2 = m;
  m2.sigma_m *= S(2);
  m2.sigma_a *= S(2);
  const auto joint2 = joint_alignment_crlb(m2, pairs, moving);
  ASSERT_TRUE(joint2.has_value());
  EXPECT_NEAR(static_cast<double>(joint2->covariance.trace() / joint->covariance.trace()), 4.0,
              4 * tol);
  if constexpr (std::is_same_v<S, float>) {
    JointAlignmentModel<double> md;
    md.C_m = m.C_m.template cast<double>();
    md.field_norm = F;
    md.sigma_m = sigma_m;
    md.C_a = Eigen::Matrix3d::Identity();
    md.sigma_a = sigma_a;
    md.rotation = d.R_true;
    md.dip = d.dip;
    std::vector<StaticPair<double>> pd;
    for (const auto& p : pairs)
      pd.push_back({p.m.template cast<double>(), p.a.template cast<double>()});
    std::vector<Eigen::Vector3d> mv;
    for (const auto& v : moving) mv.push_back(v.template cast<double>());
    const auto jd = joint_alignment_crlb(md, pd, mv);
    ASSERT_TRUE(jd.has_value());
    const Eigen::Vector4d rel = (joint->alignment().diagonal().template cast<double>().array() /
                                     jd->alignment().diagonal().array() -
                                 1.0)
                                    .abs();
    EXPECT_LT(rel.maxCoeff(), 1e-2);
  }
  // No bound: σ zero, a vertical field, a zero direction, all verticals alike.
  JointAlignmentModel<S> bad = m;
  bad.sigma_a = S(0);
  EXPECT_FALSE(joint_alignment_crlb(bad, pairs, moving).has_value());
  bad = m;
  bad.dip = S(90 * deg);
  EXPECT_FALSE(joint_alignment_crlb(bad, pairs, moving).has_value());
  auto zero = pairs;
  zero[3].m.setZero();
  EXPECT_FALSE(joint_alignment_crlb(m, zero, moving).has_value());
  const Dwells flat = make_dwells(11, Attitudes::yaw_only, 47.5, 2.0, 70, 1, 0, 0);
  std::vector<StaticPair<S>> level;
  for (std::size_t k = 0; k < flat.m_true.size(); ++k)
    level.push_back({flat.m_true[k].cast<S>(), flat.a_true[k].cast<S>()});
  EXPECT_FALSE(joint_alignment_crlb(m, level, moving).has_value());
}

// Monte Carlo, 200 seeds: the estimator sits at the Cramér–Rao bound for given calibrations
// (RMS rotation and dip error within 10% of it, the target being 20%, and not
// implausibly below it), without bias in the dip (the normalization's shrink is corrected),
// and the 1σ it reports is the bound's (within 10%). 70 dwells of 40 samples, σm = 0.4% of
// F, σa = 2 mg.
TEST(AlignmentMonteCarlo, SitsAtTheBoundAndReportsIt) {
  for (const Attitudes kind : {Attitudes::full_sphere, Attitudes::tilt20}) {
    double se_rot = 0, se_dip = 0, crlb_rot = 0, crlb_dip = 0, rep_rot = 0, rep_dip = 0, res = 0,
           sum_dip = 0;
    const int seeds = 200;
    Eigen::Vector3d se_axis = Eigen::Vector3d::Zero(), crlb_axis = Eigen::Vector3d::Zero();
    for (int seed = 1; seed <= seeds; ++seed) {
      const Dwells d = make_dwells(static_cast<std::uint64_t>(seed), kind);
      AlignmentEstimator<double> e;
      ASSERT_EQ(feed(e, d), Status::ok);
      AlignmentSummary<double> s;
      ASSERT_EQ(e.solve(s), Status::ok) << seed;
      const Eigen::Vector3d phi = rotation_error(d.R_true, s.alignment.rotation);
      se_rot += phi.squaredNorm();
      se_axis += phi.cwiseAbs2();
      se_dip += std::pow(s.alignment.dip - d.dip, 2);
      sum_dip += s.alignment.dip - d.dip;
      const Eigen::Matrix4d C = bound(d, 0.004, 0.002);
      crlb_rot += C.topLeftCorner<3, 3>().trace();
      crlb_axis += C.diagonal().head<3>();
      crlb_dip += C(3, 3);
      rep_rot += std::pow(s.alignment.angle_std(), 2);
      rep_dip += std::pow(s.alignment.dip_std(), 2);
      res += s.residual_std;
    }
    const double rms_rot = std::sqrt(se_rot / seeds), rms_dip = std::sqrt(se_dip / seeds);
    const double b_rot = std::sqrt(crlb_rot / seeds), b_dip = std::sqrt(crlb_dip / seeds);
    const double k = static_cast<double>(kind);
    std::printf(
        "%s: rotation RMS %.5f deg, bound %.5f deg (ratio %.3f), reported %.5f deg; "
        "dip RMS %.5f deg, bound %.5f deg (ratio %.3f), reported %.5f deg; residual %.3e\n",
        kind == Attitudes::full_sphere ? "full sphere" : "+-20 deg tilt", rms_rot / deg,
        b_rot / deg, rms_rot / b_rot, std::sqrt(rep_rot / seeds) / deg, rms_dip / deg, b_dip / deg,
        rms_dip / b_dip, std::sqrt(rep_dip / seeds) / deg, res / seeds);
    EXPECT_LT(rms_rot / b_rot, 1.1) << k;
    EXPECT_LT(rms_dip / b_dip, 1.1) << k;
    // Below the bound by more than 4 standard errors of an RMS over 200 seeds (5%): the
    // bound, or the error, would be wrong.
    EXPECT_GT(rms_rot / b_rot, 0.8) << k;
    // Per diagonal, as the ellipsoid's bound is checked: each axis of φ within 20%.
    for (int i = 0; i < 3; ++i) {
      const double ratio = std::sqrt(se_axis(i) / crlb_axis(i));
      std::printf("  rotation axis %d: RMS/CRLB %.3f\n", i, ratio);
      EXPECT_NEAR(ratio, 1.0, 0.2) << k << " axis " << i;
    }
    EXPECT_GT(rms_dip / b_dip, 0.8) << k;
    const double mean_dip = sum_dip / seeds;
    std::printf("  dip: mean error %.2e rad, standard error %.2e\n", mean_dip,
                rms_dip / std::sqrt(seeds));
    EXPECT_LT(std::abs(mean_dip), 3 * rms_dip / std::sqrt(seeds)) << k;
    EXPECT_NEAR(std::sqrt(rep_rot / seeds) / b_rot, 1.0, 0.1) << k;
    EXPECT_NEAR(std::sqrt(rep_dip / seeds) / b_dip, 1.0, 0.1) << k;
    // The residual's 1σ is √(σa² + σm²)·cos δ.
    EXPECT_NEAR(res / seeds, std::sqrt(0.002 * 0.002 + 0.004 * 0.004) * std::cos(47.5 * deg),
                0.02 * std::sqrt(2e-5));
    // The acceptance's figures: alignment within 0.1°, dip within 0.05°.
    EXPECT_LT(rms_rot / deg, 0.1);
    EXPECT_LT(rms_dip / deg, 0.05);
  }
}

/// Heading of the board's forward axis (y) for C_b^n = Q: clockwise from north, (−π, π].
double heading_of(const Eigen::Matrix3d& Q) {
  const Eigen::Vector3d f = Q * Eigen::Vector3d::UnitY();  // ENU
  return std::atan2(f(0), f(1));
}
double wrapped(double a) { return std::remainder(a, 2 * 3.14159265358979323846); }

// Heading at each dwell (its samples averaged), 50 seeds of the full-sphere dwells restricted
// to tilts that keep the forward axis clear of the vertical: with the estimated alignment the
// RMS error is ≤ 0.2× that without it (R = I), and within 20% of the RMS predicted 1σ
// (dwell noise, the alignment's covariance).
TEST(AlignmentHeading, AlignedHeadingIsBetterAndItsErrorBarHonest) {
  double se_aligned = 0, se_plain = 0, sv = 0;
  int n = 0;
  const double sigma_m = 0.004 * 491.7, sigma_a = 0.002;
  for (int seed = 1; seed <= 50; ++seed) {
    const Dwells d = make_dwells(static_cast<std::uint64_t>(seed), Attitudes::tilt20);
    AlignmentEstimator<double> e;
    ASSERT_EQ(feed(e, d), Status::ok);
    const auto al = e.calibration();
    ASSERT_TRUE(al.has_value());
    HeadingUncertainty<double> u;
    u.accel = Eigen::Matrix3d::Identity() * sigma_a * sigma_a / d.per_dwell;
    u.mag = Eigen::Matrix3d::Identity() * sigma_m * sigma_m / d.per_dwell;
    for (std::size_t k = 0; k < d.Q.size(); ++k) {
      Eigen::Vector3d a = Eigen::Vector3d::Zero(), m = Eigen::Vector3d::Zero();
      for (int j = 0; j < d.per_dwell; ++j) {
        a += d.a[k * d.per_dwell + j] / d.per_dwell;
        m += d.m[k * d.per_dwell + j] / d.per_dwell;
      }
      Heading<double> aligned, plain;
      const double D = -5.9 * deg;
      ASSERT_EQ(tilt_compensated_heading(a, m, *al, D, u, aligned), Status::ok);
      ASSERT_EQ(tilt_compensated_heading<double>(a, m, Eigen::Matrix3d::Identity(), D, u, plain),
                Status::ok);
      const double truth = heading_of(d.Q[k]);
      se_aligned += std::pow(wrapped(aligned.heading - truth), 2);
      se_plain += std::pow(wrapped(plain.heading - truth), 2);
      sv += aligned.std * aligned.std;
      ++n;
    }
  }
  const double aligned = std::sqrt(se_aligned / n), plain = std::sqrt(se_plain / n),
               predicted = std::sqrt(sv / n);
  std::printf(
      "dwell heading RMS error: aligned %.4f deg, without the alignment %.4f deg "
      "(ratio %.3f); predicted 1 sigma %.4f deg (error/predicted %.3f)\n",
      aligned / deg, plain / deg, aligned / plain, predicted / deg, aligned / predicted);
  EXPECT_LT(aligned / plain, 0.2);
  EXPECT_NEAR(aligned / predicted, 1.0, 0.2);
}

// float and double give the same alignment on noisy pairs, to float's precision, and the
// same figures, down to noise of 10⁻⁴ (0.006°) per unit vector.
TEST(AlignmentFloat, AgreesWithDouble) {
  for (std::uint64_t seed : {1u, 2u, 3u, 4u}) {
    const double sigma = seed == 4 ? 1e-4 : 0.004;
    const Dwells d = make_dwells(seed, Attitudes::full_sphere, 47.5, 2.0, 70, 40, sigma, sigma / 2);
    AlignmentEstimator<float> f;
    AlignmentEstimator<double> g;
    ASSERT_EQ(feed(f, d), Status::ok);
    ASSERT_EQ(feed(g, d), Status::ok);
    AlignmentSummary<float> sf;
    AlignmentSummary<double> sg;
    ASSERT_EQ(f.solve(sf), Status::ok);
    ASSERT_EQ(g.solve(sg), Status::ok);
    EXPECT_LT(rotation_error(sg.alignment.rotation, sf.alignment.rotation.cast<double>()).norm(),
              1e-5);
    EXPECT_NEAR(static_cast<double>(sf.alignment.dip), sg.alignment.dip, 1e-5);
    EXPECT_NEAR(static_cast<double>(sf.residual_std) / sg.residual_std, 1.0, 0.02);
    EXPECT_NEAR(static_cast<double>(sf.alignment.angle_std()) / sg.alignment.angle_std(), 1.0,
                0.02);
  }
}

// Orientations that all share one vertical leave the rotation about it unobservable:
// weak_excitation, with the figure near 0; two verticals 30° apart determine it.
TYPED_TEST(AlignmentTest, OneVerticalIsRefused) {
  using S = TypeParam;
  const Dwells flat = make_dwells(3, Attitudes::yaw_only);
  AlignmentEstimator<S> e;
  ASSERT_EQ(feed(e, flat), Status::ok);
  typename AlignmentEstimator<S>::Summary s;
  EXPECT_EQ(e.solve(s), Status::weak_excitation);
  EXPECT_LT(static_cast<double>(s.observability), 0.01);
  EXPECT_FALSE(e.calibration().has_value());
  const Dwells two = make_dwells(3, Attitudes::two_verticals);
  AlignmentEstimator<S> f;
  ASSERT_EQ(feed(f, two), Status::ok);
  EXPECT_EQ(f.solve(s), Status::ok);
  EXPECT_GT(static_cast<double>(s.observability), 0.1);
  // ... up to a half turn about their common normal, which the data cannot settle: the
  // minimum nearer the identity (the truth here, 2° away) is kept, and flagged.
  EXPECT_TRUE(s.ambiguous);
  EXPECT_LT(rotation_error(two.R_true, s.alignment.rotation.template cast<double>()).norm(),
            0.2 * deg);
  EXPECT_GT(static_cast<double>(s.alignment.dip), 0);
  // Tilts about one board axis only: the verticals are coplanar, the same half turn is open.
  for (std::uint64_t seed = 1; seed <= 8; ++seed) {
    const Dwells pitch = make_dwells(seed, Attitudes::pitch_only);
    AlignmentEstimator<S> p;
    ASSERT_EQ(feed(p, pitch), Status::ok);
    EXPECT_EQ(p.solve(s), Status::ok) << seed;
    EXPECT_TRUE(s.ambiguous) << seed;
    EXPECT_LT(rotation_error(pitch.R_true, s.alignment.rotation.template cast<double>()).norm(),
              0.2 * deg)
        << seed;
  }
  const Dwells sphere = make_dwells(3, Attitudes::full_sphere);
  AlignmentEstimator<S> g;
  ASSERT_EQ(feed(g, sphere), Status::ok);
  EXPECT_EQ(g.solve(s), Status::ok);
  EXPECT_NEAR(static_cast<double>(s.observability), 1 / std::sqrt(3.0), 0.15);
  EXPECT_FALSE(s.ambiguous);
  // The check can be switched off.
  AlignmentOptions<S> o;
  o.min_observability = S(0);
  AlignmentEstimator<S> h(o);
  ASSERT_EQ(feed(h, flat), Status::ok);
  EXPECT_NE(h.solve(s), Status::weak_excitation);
}

TYPED_TEST(AlignmentTest, InvalidOptionsRefuseEverything) {
  using S = TypeParam;
  std::vector<AlignmentOptions<S>> bad(6);
  bad[0].min_samples = 4;
  bad[1].min_observability = S(-0.1);
  bad[2].min_observability = std::numeric_limits<S>::quiet_NaN();
  bad[3].max_iterations = 0;
  bad[4].tolerance = S(0);
  bad[5].tolerance = std::numeric_limits<S>::infinity();
  for (const auto& o : bad) {
    EXPECT_EQ(o.validate(), Status::invalid_argument);
    AlignmentEstimator<S> e(o);
    EXPECT_EQ(e.options_status(), Status::invalid_argument);
    EXPECT_EQ(e.add(Vector3<S>(1, 0, 0), Vector3<S>(0, 0, 1)), Status::invalid_argument);
    EXPECT_EQ(e.count(), 0u);
    typename AlignmentEstimator<S>::Summary s;
    EXPECT_EQ(e.solve(s), Status::invalid_argument);
    EXPECT_EQ(s.status, Status::invalid_argument);
    EXPECT_FALSE(e.calibration().has_value());
  }
  EXPECT_EQ(AlignmentOptions<S>().validate(), Status::ok);
}

// A refused pair leaves the state bit-identical and is counted by reason; too few pairs
// is too_few_samples.
TYPED_TEST(AlignmentTest, RefusedPairsLeaveTheStateBitIdenticalAndAreCounted) {
  using S = TypeParam;
  const Dwells d = make_dwells(5, Attitudes::full_sphere, 47.5, 2, 30, 10);
  AlignmentEstimator<S> e, clean;
  typename AlignmentEstimator<S>::Summary s;
  const S nan = std::numeric_limits<S>::quiet_NaN(), inf = std::numeric_limits<S>::infinity();
  const S big = std::numeric_limits<S>::max();
  std::uint64_t non_finite = 0, range = 0;
  for (std::size_t k = 0; k < d.m.size(); ++k) {
    if (k == 3) {
      EXPECT_EQ(e.solve(s), Status::too_few_samples);
    }
    const Vector3<S> m = d.m[k].cast<S>(), a = d.a[k].cast<S>();
    ASSERT_EQ(e.add(m, a), Status::ok);
    ASSERT_EQ(clean.add(m, a), Status::ok);
    if (k % 41 == 0) {
      const auto before = blob_of(e);
      Vector3<S> bad = m;
      bad(static_cast<Eigen::Index>(k % 3)) = k % 2 ? nan : -inf;
      EXPECT_EQ(e.add(bad, a), Status::non_finite_sample);
      EXPECT_EQ(e.add(m, bad), Status::non_finite_sample);
      non_finite += 2;
      EXPECT_EQ(e.add(Vector3<S>::Zero(), a), Status::out_of_range);
      EXPECT_EQ(e.add(m, Vector3<S>::Zero()), Status::out_of_range);
      range += 2;
      EXPECT_EQ(blob_of(e), before) << k;
    }
  }
  // Any scale is a direction: the largest and the subnormal vectors are taken, as unit
  // vectors (a state the restore checks accept).
  AlignmentEstimator<S> scales;
  const S tiny = std::numeric_limits<S>::denorm_min();
  EXPECT_EQ(scales.add(Vector3<S>::Constant(big), Vector3<S>(tiny, tiny, S(0))), Status::ok);
  EXPECT_EQ(scales.add(Vector3<S>(tiny, S(0), -tiny), Vector3<S>(big, -big, big)), Status::ok);
  {
    const auto b = blob_of(scales);
    AlignmentEstimator<S> back;
    EXPECT_EQ(back.restore(b.data(), b.size()), Status::ok);
    const auto M = scales.moments();
    EXPECT_NEAR(static_cast<double>(M.template topLeftCorner<9, 9>().trace()), 2.0, 1e-5);
  }
  EXPECT_EQ(e.rejections().non_finite, non_finite);
  EXPECT_EQ(e.rejections().out_of_range, range);
  EXPECT_EQ(e.count(), d.m.size());
  EXPECT_EQ(blob_of(e), blob_of(clean));
  ASSERT_EQ(e.solve(s), Status::ok);
  EXPECT_EQ(s.rejections.total(), non_finite + range);
  EXPECT_EQ(s.count, d.m.size());
  e.reset();
  EXPECT_EQ(e.count(), 0u);
  EXPECT_EQ(e.rejections().total(), 0u);
  EXPECT_EQ(e.solve(s), Status::too_few_samples);
}

// save() and restore() give the same estimator; damage, truncation and the other scalar
// type are refused and change nothing.
TYPED_TEST(AlignmentTest, SaveRestoreRoundTrip) {
  using S = TypeParam;
  using E = AlignmentEstimator<S>;
  const Dwells d = make_dwells(6, Attitudes::tilt20);
  E a;
  const std::size_t half = d.m.size() / 2;
  for (std::size_t k = 0; k < half; ++k)
    ASSERT_EQ(a.add(d.m[k].cast<S>(), d.a[k].cast<S>()), Status::ok);
  std::vector<std::uint8_t> blob(E::state_bytes + 3);
  EXPECT_EQ(a.save(blob.data(), E::state_bytes - 1), Status::size_mismatch);
  ASSERT_EQ(a.save(blob.data(), blob.size()), Status::ok);
  AlignmentOptions<S> other;
  other.min_samples = 99;
  E b(other);
  ASSERT_EQ(b.restore(blob.data(), E::state_bytes), Status::ok);
  EXPECT_EQ(b.count(), a.count());
  EXPECT_EQ(b.options().min_samples, a.options().min_samples);
  for (std::size_t k = half; k < d.m.size(); ++k) {
    ASSERT_EQ(a.add(d.m[k].cast<S>(), d.a[k].cast<S>()), Status::ok);
    ASSERT_EQ(b.add(d.m[k].cast<S>(), d.a[k].cast<S>()), Status::ok);
  }
  EXPECT_EQ(blob_of(a), blob_of(b));
  const auto ca = a.calibration(), cb = b.calibration();
  ASSERT_TRUE(ca && cb);
  EXPECT_EQ(std::memcmp(ca->rotation.data(), cb->rotation.data(), 9 * sizeof(S)), 0);

  E c(other);
  const auto untouched = blob_of(c);
  const auto good = blob_of(a);
  for (std::size_t n :
       {std::size_t{0}, std::size_t{4}, std::size_t{12}, good.size() / 2, good.size() - 1})
    EXPECT_EQ(c.restore(good.data(), n), Status::corrupt_state) << n;
  EXPECT_EQ(c.restore(nullptr, good.size()), Status::corrupt_state);
  for (std::size_t i = 0; i < good.size(); i += 7) {
    auto bad = good;
    bad[i] ^= 0x10;
    const Status st = c.restore(bad.data(), bad.size());
    EXPECT_TRUE(st == Status::corrupt_state || st == Status::version_mismatch) << i;
  }
  EXPECT_EQ(blob_of(c), untouched);
  using O = std::conditional_t<std::is_same_v<S, float>, double, float>;
  AlignmentEstimator<O> foreign;
  ASSERT_EQ(foreign.add(Vector3<O>(1, 0, 0), Vector3<O>(0, 0, 1)), Status::ok);
  std::vector<std::uint8_t> fb(AlignmentEstimator<O>::state_bytes);
  ASSERT_EQ(foreign.save(fb.data(), fb.size()), Status::ok);
  fb.resize(std::max(fb.size(), good.size()));
  EXPECT_EQ(c.restore(fb.data(), fb.size()), Status::version_mismatch);
  EXPECT_EQ(blob_of(c), untouched);
}

// A blob whose CRC is right but whose content is impossible is refused too: the checks
// behind the CRC (options, the count, sums of unit vectors) each see their case.
TYPED_TEST(AlignmentTest, RestoreRefusesImpossibleStates) {
  using S = TypeParam;
  using E = AlignmentEstimator<S>;
  const Dwells d = make_dwells(4, Attitudes::full_sphere, 47.5, 2, 20, 10);
  E a;
  ASSERT_EQ(feed(a, d), Status::ok);
  const auto good = blob_of(a);
  const std::size_t header = detail::BlobFormat::header_bytes;
  const std::size_t sums = header + 8 + 2 * sizeof(S) + 4;  // hi: 55 scalars, then lo, n
  const auto resealed = [&](std::vector<std::uint8_t> b) {
    const std::uint32_t crc = detail::crc32(b.data(), b.size() - 4);
    std::memcpy(b.data() + b.size() - 4, &crc, 4);
    return b;
  };
  const auto put = [&](std::vector<std::uint8_t> b, std::size_t at, auto v) {
    std::memcpy(b.data() + at, &v, sizeof v);
    return resealed(b);
  };
  E c;
  const auto untouched = blob_of(c);
  EXPECT_EQ(c.restore(resealed(good).data(), good.size()), Status::ok);  // the control
  c.reset();
  E fresh;
  const auto fresh_blob = blob_of(fresh);
  struct Case {
    const char* what;
    std::vector<std::uint8_t> blob;
  };
  const S nan = std::numeric_limits<S>::quiet_NaN();
  const std::uint64_t n = a.count();
  std::vector<Case> cases = {
      {"min_samples 4", put(good, header, std::uint64_t{4})},
      {"max_iterations 10^6", put(good, header + 8 + 2 * sizeof(S), std::uint32_t{1000000})},
      {"a NaN sum", put(good, sums + 3 * sizeof(S), nan)},
      {"a sum beyond n",
       put(good, sums + 1 * sizeof(S), static_cast<S>(2.0 * static_cast<double>(n)))},
      {"the count one more", put(good, sums + 2 * 55 * sizeof(S), n + 1)},
      {"a negative diagonal", put(good, sums, static_cast<S>(-0.5 * static_cast<double>(n)))},
      {"an infinite lo", put(good, sums + 55 * sizeof(S), std::numeric_limits<S>::infinity())}};
  for (const Case& k : cases) {
    EXPECT_EQ(c.restore(k.blob.data(), k.blob.size()), Status::corrupt_state) << k.what;
    EXPECT_EQ(blob_of(c), fresh_blob) << k.what;
  }
  EXPECT_EQ(untouched.size(), fresh_blob.size());
}

// A merge of two halves is one pass over both, up to rounding; other options are refused.
TYPED_TEST(AlignmentTest, MergeIsOnePass) {
  using S = TypeParam;
  const double tol = std::is_same_v<S, float> ? 1e-5 : 1e-12;
  const Dwells d = make_dwells(8, Attitudes::full_sphere);
  AlignmentEstimator<S> all, first, second;
  for (std::size_t k = 0; k < d.m.size(); ++k) {
    ASSERT_EQ(all.add(d.m[k].cast<S>(), d.a[k].cast<S>()), Status::ok);
    auto& half = k < 1000 ? first : second;
    ASSERT_EQ(half.add(d.m[k].cast<S>(), d.a[k].cast<S>()), Status::ok);
  }
  ASSERT_EQ(first.merge(second), Status::ok);
  EXPECT_EQ(first.count(), all.count());
  const auto a = all.calibration(), b = first.calibration();
  ASSERT_TRUE(a && b);
  EXPECT_LT((a->rotation - b->rotation).norm(), tol);
  EXPECT_NEAR(static_cast<double>(a->dip), static_cast<double>(b->dip), tol);
  AlignmentOptions<S> o;
  o.min_samples = 50;
  AlignmentEstimator<S> other(o);
  const auto before = blob_of(first);
  EXPECT_EQ(first.merge(other), Status::size_mismatch);
  EXPECT_EQ(blob_of(first), before);
}

// add(), solve(), calibration(), save() and restore() never touch the heap.
TYPED_TEST(AlignmentTest, NoHeap) {
  using S = TypeParam;
  using E = AlignmentEstimator<S>;
  const Dwells d = make_dwells(9, Attitudes::full_sphere);
  std::vector<Vector3<S>> m, a;
  for (std::size_t k = 0; k < d.m.size(); ++k) {
    m.push_back(d.m[k].cast<S>());
    a.push_back(d.a[k].cast<S>());
  }
  E e, f, flat_e;
  const Dwells flat = make_dwells(9, Attitudes::yaw_only, 47.5, 2, 10, 10);
  std::vector<Vector3<S>> fm, fa;
  for (std::size_t k = 0; k < flat.m.size(); ++k) {
    fm.push_back(flat.m[k].cast<S>());
    fa.push_back(flat.a[k].cast<S>());
  }
  std::uint8_t blob[E::state_bytes];
  int failures = 0, fits = 0;
  double sink = 0;
  heap_test::NoHeapWindow w;
  // The refusals: too few pairs, then one vertical only.
  {
    typename E::Summary s;
    if (flat_e.solve(s) != Status::too_few_samples) ++failures;
    for (std::size_t k = 0; k < fm.size(); ++k)
      if (flat_e.add(fm[k], fa[k]) != Status::ok) ++failures;
    if (flat_e.solve(s) != Status::weak_excitation) ++failures;
  }
  for (std::size_t k = 0; k < m.size(); ++k) {
    if (e.add(m[k], a[k]) != Status::ok) ++failures;
    if (k % 500 == 499) {
      typename E::Summary s;
      if (e.solve(s) == Status::ok) {
        ++fits;
        sink += static_cast<double>(s.alignment.dip);
      }
      if (const auto c = e.calibration()) sink += static_cast<double>(c->angle());
      if (e.save(blob, sizeof blob) != Status::ok) ++failures;
      if (f.restore(blob, sizeof blob) != Status::ok) ++failures;
      if (f.merge(e) != Status::ok) ++failures;
    }
  }
  w.stop();
  EXPECT_EQ(w.allocations(), 0);
  EXPECT_EQ(w.eigen_mallocs(), 0) << heap_test::last_eigen_assert;
  EXPECT_EQ(failures, 0);
  EXPECT_GT(fits, 3);
  EXPECT_TRUE(std::isfinite(sink));
}

}  // namespace
}  // namespace magarray
