// The paper's simulation (Sec. IV.A, docs/design.md §6) and a full-sphere variant, as a seeded
// stream.
#pragma once

#include <magarray/array_model.hpp>
#include <magarray/sim/random.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <optional>

namespace magarray::sim {

/// How the board moves through the M samples of a run (k = 0..M−1).
enum class Motion : std::uint8_t {
  /// eq. (31): θ = A sin(2π c k/M), φ = A sin(2π c k/M + π/2), ψ = 360° t k/M
  /// with A = tilt_amplitude_deg, c = tilt_cycles, t = yaw_turns. The paper's case.
  paper_tilt,
  /// Pitch and roll turn through full circles at incommensurate rates
  /// (sphere_pitch_cycles, sphere_roll_cycles per run) while the yaw turns
  /// yaw_turns times: the body-frame field direction covers the whole sphere.
  full_sphere,
};

/// Every number of the scenario. Defaults are the paper's (docs/design.md §6).
/// Units: field, bias and noise in mG; angles in degrees; rate in Hz.
struct ScenarioParams {
  double field_norm = 491.682;    ///< F = |m^n|
  double declination_deg = -5.9;  ///< D, east of north positive
  double inclination_deg = 47.5;  ///< I, downward positive
  /// C_i of eq. (30), the same for every sensor (plus soft_iron_std noise).
  Eigen::Matrix3d C =
      (Eigen::Matrix3d() << 0.7, -0.8, 0.4, 1.1, 0.3, -0.1, -0.3, 0.6, 0.7).finished();
  double soft_iron_std = 0.0;     ///< per-entry std of C_i around C (paper: 0)
  double mounting_std_deg = 0.1;  ///< std of each Euler angle of C_b^{b_i}
  double bias_std = 490.0;        ///< per-axis std of b_i
  double noise_std = 1.0;         ///< per-axis std σ of η_i
  /// Noise that differs by axis: the std (σx, σy, σz) of η_i in each sensor's raw frame (the
  /// frame of its readings). Replaces noise_std when set; the draws are the same.
  std::optional<Eigen::Vector3d> noise_std_axes;
  double rate_hz = 50.0;  ///< sampling rate (only sets timestamps)
  Motion motion = Motion::paper_tilt;
  double tilt_amplitude_deg = 20.0;
  double tilt_cycles = 10.0;  ///< 20πk/M = 2π·10·k/M
  double yaw_turns = 1.0;
  double sphere_pitch_cycles = 7.0;
  double sphere_roll_cycles = 11.0;
  std::uint64_t samples = 3000;  ///< M
  std::uint64_t seed = 1;
};

/// The scenario's truth, in mG: per-sensor models (C_i, b_i, σ, true mounting),
/// the unified C̄, b̄ (eq. 10, identity nominal mounting as in the paper), R̄ = (C̄ C̄ᵀ)⁻¹.
template <class S, int N>
struct ScenarioTruth {
  std::array<SensorModel<S>, static_cast<std::size_t>(N)> sensors;
  Matrix3<S> C_bar;
  Vector3<S> b_bar;
  Matrix3<S> R_bar;
  Vector3<S> field_nav;  ///< m^n (ENU), magnitude F
  S field_norm;
  /// Per-axis σ of each sensor's noise, raw frame (sensors[i].sigma is their RMS).
  Vector3<S> noise_std_axes;

  /// Effective C of sensor i alone, mounting included: C_i C_b^{b_i}.
  Matrix3<S> C_sensor(int i) const {
    const auto& s = sensors[static_cast<std::size_t>(i)];
    return s.C * s.mounting;
  }
  /// Truth R of sensor i alone: ((C_i C_b^{b_i}) (C_i C_b^{b_i})ᵀ)⁻¹ (docs/design.md §5).
  Matrix3<S> R_sensor(int i) const {
    const Matrix3<S> C = C_sensor(i);
    return (C * C.transpose()).llt().solve(Matrix3<S>::Identity());
  }
  Vector3<S> b_sensor(int i) const { return sensors[static_cast<std::size_t>(i)].b; }
};

/// Rotation matrices with the conventions of docs/design.md §1 (active, right-handed).
inline Eigen::Matrix3d rot_x(double a) {
  const double c = std::cos(a), s = std::sin(a);
  return (Eigen::Matrix3d() << 1, 0, 0, 0, c, -s, 0, s, c).finished();
}
inline Eigen::Matrix3d rot_y(double a) {
  const double c = std::cos(a), s = std::sin(a);
  return (Eigen::Matrix3d() << c, 0, s, 0, 1, 0, -s, 0, c).finished();
}
inline Eigen::Matrix3d rot_z(double a) {
  const double c = std::cos(a), s = std::sin(a);
  return (Eigen::Matrix3d() << c, -s, 0, s, c, 0, 0, 0, 1).finished();
}
/// C_b^n = Rz(ψ) Rx(θ) Ry(φ): pitch θ about x, roll φ about y, yaw ψ about z (radians).
inline Eigen::Matrix3d body_to_nav(double pitch, double roll, double yaw) {
  return rot_z(yaw) * rot_x(pitch) * rot_y(roll);
}
constexpr double deg = 3.14159265358979323846 / 180.0;

/// Unit field vector in ENU from declination D and inclination I (degrees):
/// [cos I sin D, cos I cos D, −sin I].
inline Eigen::Vector3d field_direction(double declination_deg, double inclination_deg) {
  const double D = declination_deg * deg, I = inclination_deg * deg;
  return Eigen::Vector3d(std::cos(I) * std::sin(D), std::cos(I) * std::cos(D), -std::sin(I));
}

/// One epoch of the scenario.
template <class S, int N>
struct Epoch {
  std::uint64_t k = 0;              ///< sample index
  S t = S(0);                       ///< time, s
  Eigen::Matrix<S, 3, N> readings;  ///< column i: sensor i, mG
  Vector3<S> field_body;            ///< m^b, mG (noise-free truth)
};

/// The paper's scenario for N sensors as a deterministic stream (no allocation).
/// Draw order for a seed: per sensor i = 0..N−1, 9 soft-iron normals, 3 mounting
/// angles (pitch, roll, yaw), 3 bias components; then per epoch, per sensor, 3
/// noise components. Computed in double whatever S is, so float and double runs
/// see the same numbers up to the final rounding.
template <class S, int N>
class Scenario {
  static_assert(N >= 1, "Scenario needs N >= 1 sensors");

 public:
  explicit Scenario(const ScenarioParams& p)
      : p_(p),
        rng_(p.seed),
        sigma_(p.noise_std_axes.value_or(Eigen::Vector3d::Constant(p.noise_std))) {
    fdir_ = field_direction(p.declination_deg, p.inclination_deg);
    field_nav_ = p.field_norm * fdir_;
    Eigen::Matrix3d C_sum = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b_sum = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      Eigen::Matrix3d Ci = p.C;
      for (int e = 0; e < 9; ++e) Ci(e / 3, e % 3) += p.soft_iron_std * rng_();
      const double pitch = p.mounting_std_deg * deg * rng_();
      const double roll = p.mounting_std_deg * deg * rng_();
      const double yaw = p.mounting_std_deg * deg * rng_();
      // Sensor frame b_i relative to the board frame, as attitude: C_b^{b_i} = (C_{b_i}^b)ᵀ.
      const Eigen::Matrix3d mount = body_to_nav(pitch, roll, yaw).transpose();
      Eigen::Vector3d bi;
      for (int a = 0; a < 3; ++a) bi(a) = p.bias_std * rng_();
      C_[i] = Ci;
      mount_[i] = mount;
      b_[i] = bi;
      C_sum += Ci * mount;
      b_sum += bi;
    }
    C_bar_ = C_sum / N;
    b_bar_ = b_sum / N;
  }

  const ScenarioParams& params() const { return p_; }
  std::uint64_t size() const { return p_.samples; }
  std::uint64_t position() const { return k_; }
  bool done() const { return k_ >= p_.samples; }

  ScenarioTruth<S, N> truth() const {
    ScenarioTruth<S, N> t;
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      t.sensors[i].C = C_[i].template cast<S>();
      t.sensors[i].b = b_[i].template cast<S>();
      t.sensors[i].sigma =
          static_cast<S>(p_.noise_std_axes ? std::sqrt(sigma_.squaredNorm() / 3.0) : p_.noise_std);
      t.sensors[i].mounting = mount_[i].template cast<S>();
    }
    t.C_bar = C_bar_.template cast<S>();
    t.b_bar = b_bar_.template cast<S>();
    t.R_bar =
        (C_bar_ * C_bar_.transpose()).llt().solve(Eigen::Matrix3d::Identity()).template cast<S>();
    t.field_nav = field_nav_.template cast<S>();
    t.field_norm = static_cast<S>(p_.field_norm);
    t.noise_std_axes = sigma_.template cast<S>();
    return t;
  }

  /// Board attitude C_b^n at sample k.
  Eigen::Matrix3d attitude(std::uint64_t k) const {
    const double M = static_cast<double>(p_.samples);
    const double phase = 2.0 * 3.14159265358979323846 * static_cast<double>(k) / M;
    const double yaw = p_.yaw_turns * phase;
    if (p_.motion == Motion::full_sphere)
      return body_to_nav(p_.sphere_pitch_cycles * phase, p_.sphere_roll_cycles * phase, yaw);
    const double A = p_.tilt_amplitude_deg * deg;
    return body_to_nav(A * std::sin(p_.tilt_cycles * phase),
                       A * std::sin(p_.tilt_cycles * phase + 0.5 * 3.14159265358979323846), yaw);
  }

  /// Noise-free board-frame field m^b = C_n^b m^n at sample k, mG.
  Eigen::Vector3d field_body(std::uint64_t k) const { return attitude(k).transpose() * field_nav_; }

  /// The next epoch; returns false (and leaves `e` untouched) after M samples.
  bool next(Epoch<S, N>& e) {
    if (done()) return false;
    const Eigen::Vector3d mb = field_body(k_);
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      Eigen::Vector3d n;
      for (int a = 0; a < 3; ++a) n(a) = rng_();
      const Eigen::Vector3d r = C_[i] * (mount_[i] * mb) + b_[i] + sigma_.cwiseProduct(n);
      e.readings.col(static_cast<int>(i)) = r.template cast<S>();
    }
    e.k = k_;
    e.t = static_cast<S>(static_cast<double>(k_) / p_.rate_hz);
    e.field_body = mb.template cast<S>();
    ++k_;
    return true;
  }

 private:
  ScenarioParams p_;
  NormalSampler rng_;
  Eigen::Vector3d sigma_;  ///< per-axis noise std
  Eigen::Vector3d fdir_, field_nav_;
  std::array<Eigen::Matrix3d, static_cast<std::size_t>(N)> C_, mount_;
  std::array<Eigen::Vector3d, static_cast<std::size_t>(N)> b_;
  Eigen::Matrix3d C_bar_;
  Eigen::Vector3d b_bar_;
  std::uint64_t k_ = 0;
};

/// The paper's parameters with full-sphere motion, for convergence tests.
inline ScenarioParams full_sphere_params(std::uint64_t samples = 3000, std::uint64_t seed = 1) {
  ScenarioParams p;
  p.motion = Motion::full_sphere;
  p.samples = samples;
  p.seed = seed;
  return p;
}

}  // namespace magarray::sim
