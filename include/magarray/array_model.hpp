// Sensor and array error models (eqs. 3-10) and the unified average of an array.
#pragma once

#include <magarray/config.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Core>

#include <array>
#include <bitset>
#include <cstddef>
#include <cstdint>
#include <optional>

namespace magarray {

/// Error model of one sensor i of an array (eqs. 5, 8):
///   m̃_i = C_i C_b^{b_i} m^b + b_i + η_i,   η_i ~ N(0, σ_i² I).
/// `mounting` is C_b^{b_i}, the rotation from the board frame b to the sensor
/// frame b_i. For a single sensor (eq. 3) leave mounting = I.
template <class S>
struct SensorModel {
  Matrix3<S> C = Matrix3<S>::Identity();         ///< soft iron, scale, non-orthogonality
  Vector3<S> b = Vector3<S>::Zero();             ///< hard-iron bias, raw units
  S sigma = S(0);                                ///< per-axis noise std, raw units
  Matrix3<S> mounting = Matrix3<S>::Identity();  ///< C_b^{b_i}

  /// Noise-free reading for a board-frame field m^b.
  Vector3<S> measure(const Vector3<S>& field_body) const { return C * (mounting * field_body) + b; }
  /// Reading with a given unit-variance noise draw n (scaled by σ).
  Vector3<S> measure(const Vector3<S>& field_body, const Vector3<S>& unit_noise) const {
    return measure(field_body) + sigma * unit_noise;
  }
};

/// Unified average of N simultaneous readings (eqs. 6-7), all sensors valid and
/// mounted with identity rotation: m̄ = (1/N) Σ m̃_i. Column i is sensor i.
/// Empty when any reading is NaN or Inf.
template <class S, int N>
std::optional<Vector3<S>> unified_average(const Eigen::Matrix<S, 3, N>& readings) {
  static_assert(N >= 1, "unified_average needs a fixed number N >= 1 of sensors");
  if (!detail::all_finite(readings)) return std::nullopt;
  return Vector3<S>(readings.rowwise().sum() / S(N));
}

/// An array of N sensors on one rigid board (eqs. 8-10). It rotates each reading
/// into the board frame with the sensor's *nominal* mounting rotation, then
/// averages over a fixed calibration set:
///   m̄ = (1/|set|) Σ_{i∈set} (C_b^{b_i})ᵀ m̃_i = C̄ m^b + b̄ + η̄,
///   C̄ = (1/|set|) Σ (C_b^{b_i})ᵀ C_i C_b^{b_i,true},  b̄ = (1/|set|) Σ (C_b^{b_i})ᵀ b_i.
/// With identity nominal mountings this is eq. (10) exactly. The set must stay
/// fixed for one calibration (C̄ and b̄ belong to it), so an epoch that lacks a
/// sensor of the set is refused and counted, never averaged over fewer sensors.
/// Not internally synchronized.
template <class S, int N>
class SensorArray {
  static_assert(N >= 1, "SensorArray needs a fixed number N >= 1 of sensors");

 public:
  using Readings = Eigen::Matrix<S, 3, N>;
  using Mask = std::bitset<static_cast<std::size_t>(N)>;
  using Mountings = std::array<Matrix3<S>, static_cast<std::size_t>(N)>;

  /// All sensors mounted with identity rotation, all in the calibration set.
  SensorArray() {
    mounting_.fill(Matrix3<S>::Identity());
    set_.set();
  }

  /// Nominal mounting rotations C_b^{b_i} (board → sensor i), all sensors in the set.
  explicit SensorArray(const Mountings& mounting) : mounting_(mounting) { set_.set(); }

  SensorArray(const Mountings& mounting, const Mask& calibration_set)
      : mounting_(mounting), set_(calibration_set) {}

  const Mountings& mounting() const { return mounting_; }
  const Mask& calibration_set() const { return set_; }
  std::size_t set_size() const { return set_.count(); }

  /// Replace the calibration set. This starts a new unified calibration (its
  /// truth is that of the sensors kept), so it also resets the epoch counters.
  /// Status::empty_epoch when the new set is empty (the old set is kept).
  Status set_calibration_set(const Mask& set) {
    if (set.none()) return Status::empty_epoch;
    set_ = set;
    accepted_ = refused_ = 0;
    return Status::ok;
  }

  /// Average one epoch into `out`. `valid` marks the readings present in this
  /// epoch. Refusals leave `out` untouched and count the epoch:
  /// empty_epoch (no reading valid), missing_sensor (a set member is not valid),
  /// non_finite_sample (a set member's reading is NaN/Inf).
  Status average(const Readings& readings, const Mask& valid, Vector3<S>& out) {
    const Status s = check(readings, valid);
    if (s != Status::ok) {
      ++refused_;
      return s;
    }
    Vector3<S> sum = Vector3<S>::Zero();
    for (int i = 0; i < N; ++i)
      if (set_[static_cast<std::size_t>(i)])
        sum.noalias() += mounting_[static_cast<std::size_t>(i)].transpose() * readings.col(i);
    out = sum / static_cast<S>(set_.count());
    ++accepted_;
    return Status::ok;
  }

  /// Optional-returning form: empty when the epoch is refused.
  std::optional<Vector3<S>> average(const Readings& readings, const Mask& valid) {
    Vector3<S> out;
    if (average(readings, valid, out) != Status::ok) return std::nullopt;
    return out;
  }

  /// Every reading valid.
  std::optional<Vector3<S>> average(const Readings& readings) {
    return average(readings, Mask().set());
  }

  /// Unified truth (C̄, b̄) of eq. (10) for per-sensor models over the current set,
  /// with the nominal mountings of this array.
  Matrix3<S> unified_C(
      const std::array<SensorModel<S>, static_cast<std::size_t>(N)>& sensors) const {
    Matrix3<S> sum = Matrix3<S>::Zero();
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i)
      if (set_[i]) sum += mounting_[i].transpose() * sensors[i].C * sensors[i].mounting;
    return sum / static_cast<S>(set_.count());
  }
  Vector3<S> unified_b(
      const std::array<SensorModel<S>, static_cast<std::size_t>(N)>& sensors) const {
    Vector3<S> sum = Vector3<S>::Zero();
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i)
      if (set_[i]) sum += mounting_[i].transpose() * sensors[i].b;
    return sum / static_cast<S>(set_.count());
  }

  std::uint64_t epochs_accepted() const { return accepted_; }
  std::uint64_t epochs_refused() const { return refused_; }

 private:
  Status check(const Readings& readings, const Mask& valid) const {
    if (set_.none() || valid.none()) return Status::empty_epoch;
    if ((set_ & ~valid).any()) return Status::missing_sensor;
    for (int i = 0; i < N; ++i)
      if (set_[static_cast<std::size_t>(i)] && !detail::all_finite(readings.col(i)))
        return Status::non_finite_sample;
    return Status::ok;
  }

  Mountings mounting_;
  Mask set_;
  std::uint64_t accepted_ = 0;
  std::uint64_t refused_ = 0;
};

}  // namespace magarray
