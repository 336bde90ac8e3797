// The tilt-compensated heading and its 1σ (heading.hpp): known attitudes, the propagation
// against finite differences, the error bar by Monte Carlo, refusals.
#include <magarray/heading.hpp>
#include <magarray/sim/scenario.hpp>

#include "test_util.hpp"

#include <cmath>
#include <limits>
#include <type_traits>

namespace magarray {
namespace {

using sim::deg;
constexpr double kPi = 3.14159265358979323846;

/// Heading of the board's forward axis (y) for C_b^n = Q: clockwise from north, [0, 2π).
double true_heading(const Eigen::Matrix3d& Q) {
  const Eigen::Vector3d f = Q * Eigen::Vector3d::UnitY();  // ENU
  double psi = std::atan2(f(0), f(1));
  return psi < 0 ? psi + 2 * kPi : psi;
}

/// a − b wrapped to (−π, π].
double angle_diff(double a, double b) {
  double d = std::fmod(a - b, 2 * kPi);
  if (d > kPi) d -= 2 * kPi;
  if (d <= -kPi) d += 2 * kPi;
  return d;
}

template <class S>
class HeadingTest : public ::testing::Test {};
TYPED_TEST_SUITE(HeadingTest, test::Scalars);

// Noise-free samples at tilts up to 60°, every heading, with a misaligned magnetometer: the
// heading is the forward axis' (true heading with the declination given, magnetic without).
TYPED_TEST(HeadingTest, KnownAttitudesGiveTheirHeading) {
  using S = TypeParam;
  const double tol = std::is_same_v<S, float> ? 2e-5 : 1e-11;
  const double D = -5.9 * deg;
  const Eigen::Vector3d h = 491.7 * sim::field_direction(-5.9, 47.5);
  const Eigen::Matrix3d R =
      Eigen::AngleAxisd(3 * deg, Eigen::Vector3d(1, 2, -1).normalized()).toRotationMatrix();
  int n = 0;
  for (double pitch = -60; pitch <= 60; pitch += 15)
    for (double roll = -60; roll <= 60; roll += 20)
      for (double yaw = -180; yaw < 180; yaw += 17) {
        const Eigen::Matrix3d Q = sim::body_to_nav(pitch * deg, roll * deg, yaw * deg);
        const Eigen::Vector3d a = 9.81 * (Q.transpose() * Eigen::Vector3d::UnitZ());
        const Eigen::Vector3d m = R.transpose() * (Q.transpose() * h);
        Heading<S> out;
        ASSERT_EQ(tilt_compensated_heading<S>(a.cast<S>(), m.cast<S>(), R.cast<S>(), S(D), {}, out),
                  Status::ok);
        const double want = true_heading(Q);
        EXPECT_NEAR(angle_diff(static_cast<double>(out.heading), want), 0, tol)
            << pitch << " " << roll << " " << yaw;
        EXPECT_GE(static_cast<double>(out.heading), 0);
        EXPECT_LT(static_cast<double>(out.heading), 2 * kPi);
        EXPECT_EQ(static_cast<double>(out.std), 0);
        // Magnetic heading: the same minus the declination.
        ASSERT_EQ(tilt_compensated_heading<S>(a.cast<S>(), m.cast<S>(), R.cast<S>(), S(0), {}, out),
                  Status::ok);
        EXPECT_NEAR(angle_diff(static_cast<double>(out.heading), want - D), 0, tol);
        ++n;
      }
  EXPECT_EQ(n, 9 * 7 * 22);
  // On the paper's board frame: yaw ψ counter-clockwise about up is heading −ψ.
  const Eigen::Matrix3d Q = sim::body_to_nav(0, 0, 30 * deg);
  Heading<S> out;
  ASSERT_EQ(tilt_compensated_heading<S>((Q.transpose() * Eigen::Vector3d::UnitZ()).cast<S>(),
                                        (Q.transpose() * h).cast<S>(), Matrix3<S>::Identity(), S(D),
                                        {}, out),
            Status::ok);
  EXPECT_NEAR(static_cast<double>(out.heading), 330 * deg, tol);
}

/// ψ as a function of the perturbations (δa, δm, φ), by the formula itself.
double heading_of(const Eigen::Vector3d& a, const Eigen::Vector3d& m, const Eigen::Matrix3d& R) {
  Heading<double> out;
  EXPECT_EQ(tilt_compensated_heading<double>(a, m, R, 0.0, {}, out), Status::ok);
  return out.heading;
}

// The 1σ is the first-order propagation: against central differences of the heading in a,
// m and the alignment's rotation, with random covariances.
TEST(Heading, StdIsTheFirstOrderPropagation) {
  sim::NormalSampler rng(11);
  for (int trial = 0; trial < 50; ++trial) {
    const Eigen::Matrix3d Q = test::random_rotation(rng);
    if (std::abs((Q * Eigen::Vector3d::UnitY())(2)) > 0.9) continue;  // forward near vertical
    const Eigen::Matrix3d R = test::random_rotation(rng);
    const Eigen::Vector3d h = 50.0 * sim::field_direction(10, 60);
    const Eigen::Vector3d a = Q.transpose() * Eigen::Vector3d::UnitZ() * 1.02;
    const Eigen::Vector3d m = R.transpose() * (Q.transpose() * h) * 0.97;
    HeadingUncertainty<double> u;
    u.accel = test::random_spd(rng, 10, 1e-6);
    u.mag = test::random_spd(rng, 10, 1e-3);
    u.rotation = test::random_spd(rng, 10, 1e-6);
    u.declination = 1e-6;
    Heading<double> out;
    ASSERT_EQ(tilt_compensated_heading<double>(a, m, R, 0.0, u, out), Status::ok);
    const double e = 1e-6;
    Eigen::Vector3d ga, gm, gp;
    for (int i = 0; i < 3; ++i) {
      const Eigen::Vector3d d = e * Eigen::Vector3d::Unit(i);
      ga(i) = angle_diff(heading_of(a + d, m, R), heading_of(a - d, m, R)) / (2 * e);
      gm(i) = angle_diff(heading_of(a, m + d, R), heading_of(a, m - d, R)) / (2 * e);
      gp(i) = angle_diff(heading_of(a, m, detail::rotation_exp<double>(d) * R),
                         heading_of(a, m, detail::rotation_exp<double>(-d) * R)) /
              (2 * e);
    }
    const double var =
        ga.dot(u.accel * ga) + gm.dot(u.mag * gm) + gp.dot(u.rotation * gp) + u.declination;
    EXPECT_NEAR(out.std, std::sqrt(var), 1e-6 * std::sqrt(var)) << trial;
    // Each source alone (its covariance a random SPD matrix, so that a wrong component of the
    // gradient shows, not only a wrong scale).
    const Eigen::Vector3d* grads[3] = {&ga, &gm, &gp};
    for (int b = 0; b < 3; ++b) {
      HeadingUncertainty<double> one;
      Eigen::Matrix3d* block[3] = {&one.accel, &one.mag, &one.rotation};
      *block[b] = test::random_spd(rng, 30, 1e-4);
      Heading<double> alone;
      ASSERT_EQ(tilt_compensated_heading<double>(a, m, R, 0.0, one, alone), Status::ok);
      const double v = grads[b]->dot(*block[b] * *grads[b]);
      EXPECT_NEAR(alone.std, std::sqrt(v), 1e-6 * std::sqrt(v)) << trial << " source " << b;
    }
  }
}

// With the joint parameter covariance, the 1σ is the first-order propagation through the
// calibrations themselves: against central differences of the heading of fixed raw samples
// in each of the 22 parameters θ = [g_m, β_m, g_a, β_a, φ, δ] (δ does not enter), with a
// random covariance, and with one parameter at a time.
TEST(Heading, ParameterCovarianceIsPropagatedThroughTheCalibrations) {
  sim::NormalSampler rng(13);
  for (int trial = 0; trial < 20; ++trial) {
    const Eigen::Matrix3d Q = test::random_rotation(rng);
    if (std::abs((Q * Eigen::Vector3d::UnitY())(2)) > 0.9) continue;  // forward near vertical
    const Eigen::Matrix3d R = test::random_rotation(rng);
    const double F = 50.0;
    // θ at its value: symmetric G's (near the identity), β's.
    Eigen::Matrix<double, 22, 1> theta = Eigen::Matrix<double, 22, 1>::Zero();
    const Eigen::Matrix3d Gm = test::random_spd(rng, 1.5, 1.0),
                          Ga = test::random_spd(rng, 1.1, 1.0);
    const auto put = [](const Eigen::Matrix3d& G, double* t) {
      t[0] = G(0, 0), t[1] = G(1, 1), t[2] = G(2, 2), t[3] = G(0, 1), t[4] = G(0, 2),
      t[5] = G(1, 2);
    };
    put(Gm, theta.data());
    put(Ga, theta.data() + 9);
    for (int i = 0; i < 3; ++i) {
      theta(6 + i) = 0.3 * rng();
      theta(15 + i) = 0.05 * rng();
    }
    theta(21) = 60 * deg;
    // Raw samples of the true field and specific force at attitude Q.
    const Eigen::Vector3d u_m = R.transpose() * (Q.transpose() * sim::field_direction(10, 60));
    const Eigen::Vector3d u_a = Q.transpose() * Eigen::Vector3d::UnitZ();
    const Eigen::Vector3d m_raw = F * (Gm * u_m + theta.segment<3>(6));
    const Eigen::Vector3d a_raw = Ga * u_a + theta.segment<3>(15);
    // The heading of the raw samples with the calibrations and alignment of θ.
    const auto heading_at = [&](const Eigen::Matrix<double, 22, 1>& t) {
      const auto G = [&](int o) {
        Eigen::Matrix3d g;
        g << t(o), t(o + 3), t(o + 4), t(o + 3), t(o + 1), t(o + 5), t(o + 4), t(o + 5), t(o + 2);
        return g;
      };
      const Eigen::Vector3d m = G(0).inverse() * (m_raw - F * t.segment<3>(6));
      const Eigen::Vector3d a = G(9).inverse() * (a_raw - t.segment<3>(15));
      return heading_of(a, m, detail::rotation_exp<double>(t.segment<3>(18)) * R);
    };
    Eigen::Matrix<double, 22, 1> g;
    const double e = 1e-6;
    for (int i = 0; i < 22; ++i) {
      Eigen::Matrix<double, 22, 1> plus = theta, minus = theta;
      plus(i) += e;
      minus(i) -= e;
      g(i) = angle_diff(heading_at(plus), heading_at(minus)) / (2 * e);
    }
    EXPECT_EQ(g(21), 0.0);
    HeadingParameters<double> p;
    p.mag_Cinv = Gm.inverse();
    p.field_norm = F;
    p.accel_Cinv = Ga.inverse();
    const Eigen::Matrix<double, 22, 22> B = Eigen::Matrix<double, 22, 22>::Random();
    p.covariance = 1e-6 * B * B.transpose();
    HeadingUncertainty<double> noise;              // zero: the parameters alone
    noise.rotation = Eigen::Matrix3d::Identity();  // not used with the parameters
    Heading<double> out;
    ASSERT_EQ(tilt_compensated_heading<double>(p.accel_Cinv * (a_raw - theta.segment<3>(15)),
                                               p.mag_Cinv * (m_raw - F * theta.segment<3>(6)), R,
                                               0.0, noise, p, out),
              Status::ok);
    const double var = g.dot(p.covariance * g);
    EXPECT_NEAR(out.std, std::sqrt(var), 1e-5 * std::sqrt(var)) << trial;
    for (int i = 0; i < 21; ++i) {
      HeadingParameters<double> one = p;
      one.covariance.setZero();
      one.covariance(i, i) = 1e-6;
      ASSERT_EQ(tilt_compensated_heading<double>(p.accel_Cinv * (a_raw - theta.segment<3>(15)),
                                                 p.mag_Cinv * (m_raw - F * theta.segment<3>(6)), R,
                                                 0.0, noise, one, out),
                Status::ok);
      EXPECT_NEAR(out.std, 1e-3 * std::abs(g(i)), 1e-5 * 1e-3 * std::abs(g(i)) + 1e-12)
          << trial << " parameter " << i;
    }
  }
}

// The error bar is honest: over 20,000 noisy samples at random tilts up to 45°, the RMS
// heading error is within 5% of the RMS predicted 1σ (σa = 2 mg, σm = 0.4% of F, an
// alignment error of 0.05° per axis drawn afresh for each sample).
TYPED_TEST(HeadingTest, ErrorBarIsHonest) {
  using S = TypeParam;
  sim::NormalSampler rng(21);
  const double F = 491.7, sa = 0.002, sm = 0.004 * F, sp = 0.05 * deg;
  const Eigen::Vector3d h = F * sim::field_direction(-5.9, 47.5);
  const Eigen::Matrix3d R = Eigen::AngleAxisd(2 * deg, Eigen::Vector3d::UnitX()).toRotationMatrix();
  HeadingUncertainty<S> u;
  u.accel = Matrix3<S>::Identity() * S(sa * sa);
  u.mag = Matrix3<S>::Identity() * S(sm * sm);
  u.rotation = Matrix3<S>::Identity() * S(sp * sp);
  double se = 0, sv = 0;
  const int n = 20000;
  for (int k = 0; k < n; ++k) {
    const Eigen::Matrix3d Q =
        sim::body_to_nav((2 * rng.uniform() - 1) * 45 * deg, (2 * rng.uniform() - 1) * 45 * deg,
                         rng.uniform() * 2 * kPi);
    const Eigen::Vector3d a =
        Q.transpose() * Eigen::Vector3d::UnitZ() + sa * Eigen::Vector3d(rng(), rng(), rng());
    const Eigen::Vector3d m =
        R.transpose() * (Q.transpose() * h) + sm * Eigen::Vector3d(rng(), rng(), rng());
    // R_true = exp([φ]×) R̂: the estimate carries the error −φ.
    const Eigen::Vector3d phi = sp * Eigen::Vector3d(rng(), rng(), rng());
    const Eigen::Matrix3d R_hat = detail::rotation_exp<double>(-phi) * R;
    Heading<S> out;
    ASSERT_EQ(tilt_compensated_heading<S>(a.cast<S>(), m.cast<S>(), R_hat.cast<S>(), S(-5.9 * deg),
                                          u, out),
              Status::ok);
    se += std::pow(angle_diff(static_cast<double>(out.heading), true_heading(Q)), 2);
    sv += std::pow(static_cast<double>(out.std), 2);
  }
  const double rms = std::sqrt(se / n), predicted = std::sqrt(sv / n);
  std::printf("heading RMS error %.4f deg, RMS predicted 1 sigma %.4f deg (ratio %.3f)\n",
              rms / deg, predicted / deg, rms / predicted);
  EXPECT_NEAR(rms / predicted, 1.0, 0.05);
}

// Refusals leave the output untouched: non-finite input, a zero vector, a vertical field,
// a vertical forward axis.
TYPED_TEST(HeadingTest, RefusesWhereNoHeadingExists) {
  using S = TypeParam;
  const Matrix3<S> I = Matrix3<S>::Identity();
  const Vector3<S> up(0, 0, 1), m(S(0.1), S(0.5), S(-0.8));
  const S nan = std::numeric_limits<S>::quiet_NaN();
  Heading<S> out;
  out.heading = S(1.25);
  out.std = S(0.5);
  auto untouched = [&] {
    EXPECT_EQ(out.heading, S(1.25));
    EXPECT_EQ(out.std, S(0.5));
  };
  EXPECT_EQ(tilt_compensated_heading<S>(Vector3<S>(nan, 0, 1), m, I, S(0), {}, out),
            Status::non_finite_sample);
  EXPECT_EQ(tilt_compensated_heading<S>(up, Vector3<S>(0, nan, 1), I, S(0), {}, out),
            Status::non_finite_sample);
  EXPECT_EQ(tilt_compensated_heading<S>(up, m, I, nan, {}, out), Status::non_finite_sample);
  EXPECT_EQ(tilt_compensated_heading<S>(Vector3<S>::Zero(), m, I, S(0), {}, out),
            Status::out_of_range);
  EXPECT_EQ(tilt_compensated_heading<S>(up, Vector3<S>::Zero(), I, S(0), {}, out),
            Status::out_of_range);
  // At a magnetic pole the field is vertical: no horizontal component, no heading.
  EXPECT_EQ(tilt_compensated_heading<S>(up, Vector3<S>(0, 0, S(-0.5)), I, S(0), {}, out),
            Status::singular);
  // Nose straight up: the forward axis has no horizontal part.
  EXPECT_EQ(tilt_compensated_heading<S>(Vector3<S>(0, 1, 0), m, I, S(0), {}, out),
            Status::singular);
  untouched();
}

// The Alignment overload takes the rotation and its covariance's rotation block.
TEST(Heading, AlignmentOverloadUsesItsCovariance) {
  Alignment<double> al;
  al.rotation = Eigen::AngleAxisd(2 * deg, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  al.covariance = Eigen::Matrix4d::Identity() * 1e-6;
  al.covariance(3, 3) = 1.0;  // the dip's variance plays no part
  const Eigen::Vector3d a(0.1, -0.2, 1.0), m(10, 30, -40);
  HeadingUncertainty<double> u;
  u.mag = Eigen::Matrix3d::Identity() * 0.01;
  Heading<double> x, y;
  ASSERT_EQ(tilt_compensated_heading(a, m, al, 0.1, u, x), Status::ok);
  u.rotation = Eigen::Matrix3d::Identity() * 1e-6;
  ASSERT_EQ(tilt_compensated_heading(a, m, al.rotation, 0.1, u, y), Status::ok);
  EXPECT_EQ(x.heading, y.heading);
  EXPECT_EQ(x.std, y.std);
  EXPECT_GT(x.std, 0);
}

}  // namespace
}  // namespace magarray
