// A magnetometer and an accelerometer held still at random attitudes, moved between them:
// the simulation of the alignment, dip and heading (docs/design.md §6.1).
#pragma once

#include <magarray/factorization.hpp>
#include <magarray/sim/random.hpp>
#include <magarray/sim/scenario.hpp>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <cmath>
#include <cstdint>
#include <vector>

namespace magarray::sim {

/// How the board is held. Attitudes are drawn per dwell.
enum class DwellAttitudes : std::uint8_t {
  full_sphere,  ///< uniformly random rotations
  tilt20,       ///< the paper's: pitch and roll uniform in ±20°, yaw uniform
};

/// Every number of the dwell scenario. Units: field in mG, specific force in g, angles in
/// degrees, rate in Hz. Defaults: the acceptance scenario (0.4% of F magnetometer
/// noise, 2 mg accelerometer noise, a 2° misalignment, 70 dwells).
struct DwellParams {
  double field_norm = 491.682;
  double declination_deg = -5.9;
  double inclination_deg = 47.5;
  /// Magnetometer: m̃ = C_m (M_mᵀ m^b) + b_m + η_m, M_m the mounting (board → sensor frame
  /// is M_mᵀ): a rotation by misalignment_deg about a random axis.
  Eigen::Matrix3d C_m =
      (Eigen::Matrix3d() << 0.7, -0.8, 0.4, 1.1, 0.3, -0.1, -0.3, 0.6, 0.7).finished();
  double mag_bias_std = 490.0;
  double mag_noise = 0.004;  ///< σ of η_m per axis, as a fraction of F (of each sensor)
  double misalignment_deg = 2.0;
  /// Magnetometers on the board. Above 1, the paper's array: every sensor has C_m, its own
  /// bias (mag_bias_std) and mounting (M_m turned by Euler angles of std mounting_std_deg),
  /// and DwellSample::mag is their unified average m̄ = (1/N) Σ m̃_i (eq. 6), whose noise is
  /// mag_noise/√N.
  int sensors = 1;
  double mounting_std_deg = 0.1;
  /// Accelerometer: ã = C_a f^b + b_a + η_a, f^b the specific force (up at rest), in g.
  /// C_a = I + E, E's entries N(0, accel_soft_std²); b_a per axis N(0, accel_bias_std²).
  double accel_soft_std = 0.02;
  double accel_bias_std = 0.05;
  double accel_noise = 0.002;  ///< σ of η_a per axis, g
  /// Gyroscope, in the board's axes: ω̃ = ω^b + b_g + η_g, rad/s; b_g per axis
  /// N(0, gyro_bias_std²). Its draws come from a stream of their own (seeded from `seed`), so
  /// that the magnetometer and accelerometer samples of a seed do not depend on it.
  double gyro_bias_std = 0.005;  ///< rad/s (0.3°/s)
  double gyro_noise = 0.003;     ///< σ of η_g per axis, rad/s
  DwellAttitudes attitudes = DwellAttitudes::full_sphere;
  int dwells = 70;
  int dwell_samples = 40;          ///< at rest, per dwell
  int move_samples = 30;           ///< between dwells: a turn, with a bump of acceleration
  double move_acceleration = 0.3;  ///< peak motion acceleration during a move, g
  double rate_hz = 50.0;
  std::uint64_t seed = 1;
};

/// The truth of a run. The alignment truth maps the magnetometer's calibrated frame (the
/// symmetric root of its ellipsoid) into the accelerometer's (likewise):
/// R = P_a M_m P_mᵀ with P = (C Cᵀ)^{−½} C, the rotation each symmetric root leaves.
struct DwellTruth {
  /// With sensors > 1, C_m and b_m are the unified average's: C_m M_mᵀ = (1/N) Σ C_m M_iᵀ.
  Eigen::Matrix3d C_m, C_a, M_m;
  Eigen::Vector3d b_m, b_a;
  Eigen::Matrix3d alignment;  ///< R, calibrated magnetometer → calibrated accelerometer
  double dip = 0;             ///< radians
  Eigen::Vector3d field_nav;  ///< ENU, mG
  Eigen::Vector3d b_g = Eigen::Vector3d::Zero();  ///< gyroscope bias, rad/s
};

/// One sample of the run.
struct DwellSample {
  Eigen::Vector3d mag;  ///< raw magnetometer (the unified average of an array), mG
  /// An array's sensors (sensors > 1): each one's raw reading, in its own frame, mG; `mag` is
  /// their mean. Empty for one magnetometer.
  std::vector<Eigen::Vector3d> readings;
  Eigen::Vector3d accel;     ///< raw accelerometer, g
  Eigen::Vector3d gyro;      ///< raw gyroscope, rad/s (body rate ω^b plus bias and noise)
  Eigen::Vector3d rate;      ///< true body rate ω^b, rad/s: constant over a move, 0 at rest
  Eigen::Matrix3d attitude;  ///< C_b^n
  bool at_rest = false;      ///< inside a dwell
  double heading = 0;        ///< true heading of the forward axis (y), rad, (−π, π]
};

/// The rotation a symmetric root leaves of C: Q of the gauge fix C = G Q (identity for a
/// singular C).
inline Eigen::Matrix3d symmetric_root_rotation(const Eigen::Matrix3d& C) {
  const auto f = detail::symmetric_gauge_fix<double>(C);
  return f ? f->Q : Eigen::Matrix3d::Identity();
}

/// The dwell scenario as a deterministic stream: dwells × (dwell_samples + move_samples)
/// samples, dwell first. Draw order for a seed: the mounting axis, b_m, E, b_a, and for an
/// array, per sensor, 3 mounting angles and 3 bias components; then per dwell its attitude,
/// the move's acceleration direction, and per sample each magnetometer's then the
/// accelerometer's 3 noise draws.
class DwellScenario {
 public:
  explicit DwellScenario(const DwellParams& p)
      : p_(p), rng_(p.seed), gyro_rng_(p.seed ^ 0x9e3779b97f4a7c15ULL) {
    Eigen::Vector3d axis(rng_(), rng_(), rng_());
    axis.normalize();
    t_.M_m = Eigen::AngleAxisd(p.misalignment_deg * deg, axis).toRotationMatrix();
    t_.C_m = p.C_m;
    t_.b_m = p.mag_bias_std * Eigen::Vector3d(rng_(), rng_(), rng_());
    t_.C_a = Eigen::Matrix3d::Identity();
    for (int i = 0; i < 9; ++i) t_.C_a(i) += p.accel_soft_std * rng_();
    t_.b_a = p.accel_bias_std * Eigen::Vector3d(rng_(), rng_(), rng_());
    if (p.sensors > 1) {
      // The array: sensor i reads C_m M_iᵀ m^b + b_i, M_i = M_m turned a little. The average
      // is one sensor with C = (1/N) Σ C_m M_iᵀ, written C_m M_mᵀ so that the truth's
      // formulas hold: C_m becomes (1/N) Σ C_m M_iᵀ M_m.
      Eigen::Matrix3d C_bar = Eigen::Matrix3d::Zero();
      Eigen::Vector3d b_bar = Eigen::Vector3d::Zero();
      for (int i = 0; i < p.sensors; ++i) {
        const double a = p.mounting_std_deg * deg;
        const double pitch = a * rng_(), roll = a * rng_(), yaw = a * rng_();  // in this order
        const Eigen::Matrix3d Mi = t_.M_m * body_to_nav(pitch, roll, yaw);
        sensor_C_.push_back(p.C_m * Mi.transpose());
        const double bx = rng_(), by = rng_(), bz = rng_();
        sensor_b_.push_back(p.mag_bias_std * Eigen::Vector3d(bx, by, bz));
        C_bar += sensor_C_.back();
        b_bar += sensor_b_.back();
      }
      C_bar /= p.sensors;
      t_.C_m = C_bar * t_.M_m;
      t_.b_m = b_bar / p.sensors;
    }
    t_.alignment =
        symmetric_root_rotation(t_.C_a) * t_.M_m * symmetric_root_rotation(t_.C_m).transpose();
    t_.dip = p.inclination_deg * deg;
    t_.field_nav = p.field_norm * field_direction(p.declination_deg, p.inclination_deg);
    for (int a = 0; a < 3; ++a) t_.b_g(a) = p.gyro_bias_std * gyro_rng_();
    from_ = draw_attitude();
    to_ = draw_attitude();
    draw_move();
  }

  const DwellTruth& truth() const { return t_; }
  const DwellParams& params() const { return p_; }
  std::uint64_t size() const {
    return static_cast<std::uint64_t>(p_.dwells) *
           static_cast<std::uint64_t>(p_.dwell_samples + p_.move_samples);
  }

  /// The next sample; false after the last.
  bool next(DwellSample& s) {
    if (k_ >= size()) return false;
    const int per = p_.dwell_samples + p_.move_samples;
    const int j = static_cast<int>(k_ % static_cast<std::uint64_t>(per));
    if (j == 0 && k_ > 0) {
      from_ = to_;
      to_ = draw_attitude();
      draw_move();
    }
    Eigen::Vector3d motion = Eigen::Vector3d::Zero();  // ENU, g
    s.rate.setZero();
    if (j < p_.dwell_samples) {
      s.attitude = from_;
      s.at_rest = true;
    } else {
      // The slerp turns C_b^n = from·Exp(x θ u), (θ, u) the angle-axis of fromᵀ·to, at a
      // constant body rate θ u over the move's move_samples + 1 sample intervals.
      const Eigen::AngleAxisd turn(from_.transpose() * to_);
      s.rate = turn.angle() * turn.axis() * p_.rate_hz / (p_.move_samples + 1.0);
      const double x = (j - p_.dwell_samples + 1.0) / (p_.move_samples + 1.0);
      s.attitude = Eigen::Quaterniond(from_).slerp(x, Eigen::Quaterniond(to_)).toRotationMatrix();
      motion = p_.move_acceleration * std::sin(3.14159265358979323846 * x) * bump_;
      s.at_rest = false;
    }
    const Eigen::Matrix3d Cnb = s.attitude.transpose();
    const Eigen::Vector3d m_board = Cnb * t_.field_nav;
    const Eigen::Vector3d f_board = Cnb * (Eigen::Vector3d::UnitZ() + motion);
    if (sensor_C_.empty()) {
      const Eigen::Vector3d em(rng_(), rng_(), rng_());
      s.mag = t_.C_m * (t_.M_m.transpose() * m_board) + t_.b_m + p_.mag_noise * p_.field_norm * em;
    } else {
      s.mag.setZero();
      s.readings.resize(sensor_C_.size());
      for (std::size_t i = 0; i < sensor_C_.size(); ++i) {
        const Eigen::Vector3d em(rng_(), rng_(), rng_());
        s.readings[i] = sensor_C_[i] * m_board + sensor_b_[i] + p_.mag_noise * p_.field_norm * em;
        s.mag += s.readings[i];
      }
      s.mag /= static_cast<double>(sensor_C_.size());
    }
    const Eigen::Vector3d ea(rng_(), rng_(), rng_());
    s.accel = t_.C_a * f_board + t_.b_a + p_.accel_noise * ea;
    for (int a = 0; a < 3; ++a) s.gyro(a) = s.rate(a) + t_.b_g(a) + p_.gyro_noise * gyro_rng_();
    const Eigen::Vector3d fwd = s.attitude * Eigen::Vector3d::UnitY();
    s.heading = std::atan2(fwd(0), fwd(1));
    ++k_;
    return true;
  }

 private:
  Eigen::Matrix3d draw_attitude() {
    if (p_.attitudes == DwellAttitudes::full_sphere) {
      Eigen::Quaterniond q(rng_(), rng_(), rng_(), rng_());
      q.normalize();
      return q.toRotationMatrix();
    }
    const double pitch = (2 * rng_.uniform() - 1) * 20 * deg;
    const double roll = (2 * rng_.uniform() - 1) * 20 * deg;
    return body_to_nav(pitch, roll, rng_.uniform() * 360 * deg);
  }
  void draw_move() { bump_ = Eigen::Vector3d(rng_(), rng_(), rng_()).normalized(); }

  DwellParams p_;
  NormalSampler rng_;
  NormalSampler gyro_rng_;  ///< the gyroscope's draws only
  DwellTruth t_;
  std::vector<Eigen::Matrix3d> sensor_C_;  ///< an array's C_m M_iᵀ, one per sensor
  std::vector<Eigen::Vector3d> sensor_b_;
  Eigen::Matrix3d from_, to_;
  Eigen::Vector3d bump_ = Eigen::Vector3d::Zero();
  std::uint64_t k_ = 0;
};

}  // namespace magarray::sim
