// Sensor and array error models (eqs. 3-10) and the unified average of an array.
#pragma once

#include <magarray/config.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Core>

#include <array>
#include <bitset>
#include <cmath>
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
  // A NaN or Inf reading makes its row's sum NaN or Inf, so a finite sum proves every
  // reading finite; the readings are checked one by one only when it is not (a bad reading,
  // or finite ones whose sum overflows). One test per entry up front, a branch each, took
  // three quarters of the time, and its speed in float was at the mercy of code alignment.
  const Vector3<S> sum = readings.rowwise().sum();
  if (!detail::all_finite(sum) && !detail::all_finite(readings)) return std::nullopt;
  return Vector3<S>(sum / S(N));
}

namespace detail {

/// Largest entry of |MᵀM − I| a nominal mounting may have: loose enough for a rotation
/// written with four significant digits or rounded to float, tight enough to catch a
/// scale, a shear or a wrong matrix.
template <class S>
constexpr S mounting_tolerance() {
  return S(1e-3);
}

/// True when M is finite and a proper rotation to mounting_tolerance(): MᵀM ≈ I, det M > 0.
/// A matrix with huge entries fails too (MᵀM overflows to Inf or NaN).
template <class S>
bool is_mounting_rotation(const Matrix3<S>& M) {
  if (!all_finite(M)) return false;
  const Matrix3<S> E = M.transpose() * M - Matrix3<S>::Identity();
  return E.cwiseAbs().maxCoeff() <= mounting_tolerance<S>() && M.determinant() > S(0);
}

}  // namespace detail

/// Noise covariance of the unified average of sensors with nominal mountings [first, last)
/// (C_b^{b_i}, each a Matrix3<S>), each with covariance `sensor` in its own frame (docs/design.md
/// §4.5): (1/N²) Σ_i C_iᵀ Σ C_i, board frame. Diagonal when every mounting keeps the axes
/// (mounting_keeps_axes()) and Σ is, full otherwise. Zero for an empty range.
template <class S, class It>
Matrix3<S> average_noise_covariance(It first, It last, const Matrix3<S>& sensor) {
  Matrix3<S> sum = Matrix3<S>::Zero();
  S n = S(0);
  for (; first != last; ++first, n += S(1)) {
    const Matrix3<S>& C = *first;
    sum.noalias() += C.transpose() * sensor * C;
  }
  return n > S(0) ? Matrix3<S>(detail::symmetrized(sum) / (n * n)) : Matrix3<S>::Zero();
}

/// True when M maps every axis onto an axis (a signed permutation, to mounting_tolerance()):
/// such a mounting keeps a diagonal noise covariance diagonal.
template <class S>
bool mounting_keeps_axes(const Matrix3<S>& M) {
  const S tol = detail::mounting_tolerance<S>();
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      const S a = std::abs(M(i, j));
      if (!(a <= tol || std::abs(a - S(1)) <= tol)) return false;
    }
  return true;
}

/// An array of N sensors on one rigid board (eqs. 8-10). It rotates each reading
/// into the board frame with the sensor's *nominal* mounting rotation, then
/// averages over a fixed calibration set:
///   m̄ = (1/|set|) Σ_{i∈set} (C_b^{b_i})ᵀ m̃_i = C̄ m^b + b̄ + η̄,
///   C̄ = (1/|set|) Σ (C_b^{b_i})ᵀ C_i C_b^{b_i,true},  b̄ = (1/|set|) Σ (C_b^{b_i})ᵀ b_i.
/// With identity nominal mountings this is eq. (10) exactly. The set must stay
/// fixed for one calibration (C̄ and b̄ belong to it), so an epoch that lacks a
/// sensor of the set is refused and counted, never averaged over fewer sensors.
///
/// Every nominal mounting must be a finite proper rotation (docs/design.md §1): MᵀM = I
/// to within mounting_tolerance() per entry and det M > 0. A NaN/Inf matrix, one further
/// from orthonormal (a scale, a shear) or a reflection is refused: the transpose that
/// undoes it would not be its inverse, and a wrong sign can cancel the other sensors in
/// the mean (docs/design.md §2). The constructors cannot return a Status, so they record
/// it: validate() gives it, and while it is not ok every average, unified_C and unified_b
/// refuses with it. Not internally synchronized.
template <class S, int N>
class SensorArray {
  static_assert(N >= 1, "SensorArray needs a fixed number N >= 1 of sensors");

 public:
  using Readings = Eigen::Matrix<S, 3, N>;
  using Mask = std::bitset<static_cast<std::size_t>(N)>;
  using Mountings = std::array<Matrix3<S>, static_cast<std::size_t>(N)>;
  using Models = std::array<SensorModel<S>, static_cast<std::size_t>(N)>;

  /// All sensors mounted with identity rotation, all in the calibration set.
  SensorArray() {
    mounting_.fill(Matrix3<S>::Identity());
    set_.set();
  }

  /// Nominal mounting rotations C_b^{b_i} (board → sensor i), all sensors in the set.
  explicit SensorArray(const Mountings& mounting)
      : mounting_(mounting), mounting_status_(check_mountings(mounting)) {
    set_.set();
  }

  SensorArray(const Mountings& mounting, const Mask& calibration_set)
      : mounting_(mounting), set_(calibration_set), mounting_status_(check_mountings(mounting)) {}

  /// Whether this array can average at all: Status::invalid_argument when a nominal
  /// mounting (of any sensor, in the set or not) is not a finite proper rotation,
  /// Status::empty_epoch when the calibration set is empty, else Status::ok.
  Status validate() const {
    if (mounting_status_ != Status::ok) return mounting_status_;
    return set_.none() ? Status::empty_epoch : Status::ok;
  }

  const Mountings& mounting() const { return mounting_; }
  const Mask& calibration_set() const { return set_; }
  std::size_t set_size() const { return set_.count(); }

  /// Noise covariance of the average over the current set, each sensor with covariance
  /// `sensor` in its own frame (average_noise_covariance()), board frame, raw units².
  Matrix3<S> average_noise_covariance(const Matrix3<S>& sensor) const {
    std::array<Matrix3<S>, static_cast<std::size_t>(N)> in_set;
    std::size_t n = 0;
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i)
      if (set_[i]) in_set[n++] = mounting_[i];
    return magarray::average_noise_covariance(
        in_set.begin(), in_set.begin() + static_cast<std::ptrdiff_t>(n), sensor);
  }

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
  /// invalid_argument (a nominal mounting is unusable, see validate()),
  /// empty_epoch (no reading valid, or an empty set), missing_sensor (a set member is
  /// not valid), non_finite_sample (a set member's reading is NaN/Inf), out_of_range
  /// (every reading is finite but the average is not: the sum overflowed, which takes
  /// readings near the largest S divided by the set size).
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
    const Vector3<S> avg = sum / static_cast<S>(set_.count());
    // An overflow anywhere in the sum reaches the result as Inf or NaN, so checking the
    // three outputs is enough, and costs nothing next to the sum.
    if (!detail::all_finite(avg)) {
      ++refused_;
      return Status::out_of_range;
    }
    out = avg;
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

  /// Unified truth C̄ of eq. (10) for per-sensor models over the current set, with the
  /// nominal mountings of this array, into `out`. Refusals leave `out` untouched:
  /// validate()'s status (an unusable mounting, an empty set), invalid_argument when a
  /// model of the set (its C or true mounting) is not finite, out_of_range when the
  /// models are finite but C̄ is not (the sum overflowed).
  Status unified_C(const Models& sensors, Matrix3<S>& out) const {
    const Status s = validate();
    if (s != Status::ok) return s;
    Matrix3<S> sum = Matrix3<S>::Zero();
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      if (!set_[i]) continue;
      if (!detail::all_finite(sensors[i].C) || !detail::all_finite(sensors[i].mounting))
        return Status::invalid_argument;
      sum += mounting_[i].transpose() * sensors[i].C * sensors[i].mounting;
    }
    const Matrix3<S> C = sum / static_cast<S>(set_.count());
    if (!detail::all_finite(C)) return Status::out_of_range;
    out = C;
    return Status::ok;
  }

  /// Unified truth b̄ of eq. (10), as unified_C: invalid_argument when a model's b is not
  /// finite, out_of_range when b̄ overflows.
  Status unified_b(const Models& sensors, Vector3<S>& out) const {
    const Status s = validate();
    if (s != Status::ok) return s;
    Vector3<S> sum = Vector3<S>::Zero();
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      if (!set_[i]) continue;
      if (!detail::all_finite(sensors[i].b)) return Status::invalid_argument;
      sum += mounting_[i].transpose() * sensors[i].b;
    }
    const Vector3<S> b = sum / static_cast<S>(set_.count());
    if (!detail::all_finite(b)) return Status::out_of_range;
    out = b;
    return Status::ok;
  }

  /// Optional-returning forms: empty when refused.
  std::optional<Matrix3<S>> unified_C(const Models& sensors) const {
    Matrix3<S> C;
    if (unified_C(sensors, C) != Status::ok) return std::nullopt;
    return C;
  }
  std::optional<Vector3<S>> unified_b(const Models& sensors) const {
    Vector3<S> b;
    if (unified_b(sensors, b) != Status::ok) return std::nullopt;
    return b;
  }

  std::uint64_t epochs_accepted() const { return accepted_; }
  std::uint64_t epochs_refused() const { return refused_; }

 private:
  static Status check_mountings(const Mountings& mounting) {
    for (const auto& M : mounting)
      if (!detail::is_mounting_rotation(M)) return Status::invalid_argument;
    return Status::ok;
  }

  Status check(const Readings& readings, const Mask& valid) const {
    if (mounting_status_ != Status::ok) return mounting_status_;
    if (set_.none() || valid.none()) return Status::empty_epoch;
    if ((set_ & ~valid).any()) return Status::missing_sensor;
    for (int i = 0; i < N; ++i)
      if (set_[static_cast<std::size_t>(i)] && !detail::all_finite(readings.col(i)))
        return Status::non_finite_sample;
    return Status::ok;
  }

  Mountings mounting_;
  Mask set_;
  Status mounting_status_ = Status::ok;  ///< recorded at construction: mountings are const
  std::uint64_t accepted_ = 0;
  std::uint64_t refused_ = 0;
};

}  // namespace magarray
