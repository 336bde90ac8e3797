// Array health: a per-sensor estimator bank that names a dead, stuck, noisy or locally disturbed
// sensor.
#pragma once

#include <magarray/array_model.hpp>
#include <magarray/config.hpp>
#include <magarray/consistent.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/factorization.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include <algorithm>
#include <array>
#include <bitset>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <type_traits>

namespace magarray {

/// Why a sensor is (or is not) kept in the calibration set.
enum class Fault : std::uint8_t {
  ok = 0,           ///< healthy: kept
  not_enough_data,  ///< too few epochs to judge it (or the consensus check has not run)
  dead,             ///< every axis constant: the sensor reports no field at all
  stuck,            ///< one or two axes constant while the others move
  noisy,            ///< estimated noise σ_i far above the array's median
  disturbed,        ///< calibrated readings disagree with the array consensus beyond its noise
  no_calibration,   ///< live axes, but its own ellipsoid fit failed (see SensorHealth::fit)
};

/// A short, stable, lower-case name of a fault, for logs and messages.
constexpr const char* to_string(Fault f) noexcept {
  switch (f) {
    case Fault::ok: return "ok";
    case Fault::not_enough_data: return "not enough data";
    case Fault::dead: return "dead";
    case Fault::stuck: return "stuck";
    case Fault::noisy: return "noisy";
    case Fault::disturbed: return "disturbed";
    case Fault::no_calibration: return "no calibration";
  }
  return "unknown fault";
}

/// Options of SensorBank (thresholds with their defaults; see SensorBank for the statistics).
template <class S>
struct HealthOptions {
  /// F, the field magnitude in raw units (required, > 0), as for ConsistentEstimator.
  S field_norm = S(0);
  /// Fewest epochs before any sensor is judged (and each sensor's fit is tried).
  std::uint64_t min_samples = 100;
  /// An axis is constant when its raw std ≤ constant_ratio · σ_ref (σ_ref: the array's
  /// median estimated noise σ). A live axis shows at least its own white noise σ even when
  /// the motion leaves it still, so 0.1 σ is far below anything live. Without σ_ref (no
  /// sensor fitted) only an exactly constant axis counts.
  S constant_ratio = S(0.1);
  /// Noisy: σ̂_i > noisy_ratio · σ_ref.
  S noisy_ratio = S(3);
  /// Epochs per window of the consensus check (W), at least 2.
  std::uint32_t window = 50;
  /// Fewest complete windows before the consensus check judges (at least 8: the affine
  /// fit takes 4 per axis).
  std::uint32_t min_windows = 12;
  /// Disturbed: the disagreement statistic T_i (SensorBank) exceeds this. T_i ≈ 1 ±
  /// √(2/ν) for white noise (ν = 3(n_w − 4) degrees of freedom).
  S disturbed_ratio = S(4);
  /// Largest |component| of a reading accepted (beyond it the epoch is out_of_range).
  S max_reading = S(1e15);
};

/// Everything the bank measured about one sensor.
template <class S>
struct SensorHealth {
  Fault fault = Fault::not_enough_data;
  Status fit = Status::too_few_samples;       ///< the sensor's own ConsistentEstimator::solve()
  std::uint64_t samples = 0;                  ///< epochs accepted by add()
  Vector3<S> axis_std = Vector3<S>::Zero();   ///< raw per-axis std, sensor frame, raw units
  Vector3<S> axis_mean = Vector3<S>::Zero();  ///< raw per-axis mean, sensor frame, raw units
  S noise_std = S(0);                         ///< σ̂_i, raw units (0 without a fit)
  S noise_ratio = S(0);                       ///< σ̂_i / σ_ref (0 without a fit or σ_ref)
  bool in_consensus = false;                  ///< one of the sensors whose median is the consensus
  bool checked = false;                       ///< the consensus check judged it
  S disturbance = S(0);                       ///< T_i (0 unless checked)
  S disagreement_noise =
      S(0);  ///< s_i: per-epoch, per-axis white-noise std of d_ik (unit-normalized)
  S disagreement_rms =
      S(0);  ///< √(RSS_i / (3 n_w)): RMS windowed disagreement left by the affine fit
};

/// The health of every sensor of an array, and the calibration set it implies.
template <class S, int N>
struct HealthReport {
  using Mask = std::bitset<static_cast<std::size_t>(N)>;
  std::array<SensorHealth<S>, static_cast<std::size_t>(N)> sensors;
  S median_noise_std = S(0);       ///< σ_ref, raw units (0 when no sensor was fitted)
  std::uint64_t epochs = 0;        ///< epochs accepted by add()
  std::uint64_t check_epochs = 0;  ///< epochs accepted by check()
  std::uint64_t windows = 0;       ///< complete windows of the consensus check

  /// The calibration set: every sensor whose fault is Fault::ok.
  Mask kept() const {
    Mask m;
    for (std::size_t i = 0; i < sensors.size(); ++i) m[i] = sensors[i].fault == Fault::ok;
    return m;
  }
  /// The sensors named faulty (dead, stuck, noisy, disturbed, no calibration); sensors with
  /// not enough data are in neither kept() nor flagged().
  Mask flagged() const {
    Mask m;
    for (std::size_t i = 0; i < sensors.size(); ++i)
      m[i] = sensors[i].fault != Fault::ok && sensors[i].fault != Fault::not_enough_data;
    return m;
  }
};

/// A bank of one ConsistentEstimator per sensor of an N-sensor array, and the health
/// checks it makes possible (docs/design.md §2, §4.2).
///
/// Model: sensor i reads m̃_i = C_i C_b^{b_i} m^b + b_i + η_i (eqs. 5, 8); each reading is
/// rotated to the board frame with the nominal mounting, m'_i = (C_b^{b_i})ᵀ m̃_i, and fitted
/// alone (eq. 16, adjusted least squares): calibration C̄_i⁻¹, b_i and noise σ̂_i.
///
/// Use: add() every epoch (pass 1); solve() fixes every sensor's calibration; check() the same
/// epochs again (pass 2, calibrations fixed); evaluate() names each sensor's fault; then
/// unified_calibration() over report.kept() starts the new unified calibration.
///
/// Statistics (thresholds in HealthOptions):
/// - raw spread: Welford mean and std of each raw axis (sensor frame). dead: all three
///   std ≤ constant_ratio·σ_ref; stuck: one or two; σ_ref = median_i σ̂_i.
/// - noisy: σ̂_i > noisy_ratio·σ_ref.
/// - disturbed (pass 2): the calibrated, unit-normalized board-frame reading
///   v_ik = Q̂_i C̄_i⁻¹ (m'_ik − b_i) / F is compared with the consensus r_k, the per-axis median
///   of v_jk over the sensors j that passed pass 1. Q̂_i removes the gauge of each symmetric
///   root (eq. 29): it is the transposed polar factor of L_i = C̄_i⁻¹ Cov(m'_i, p) Cov(p)⁻¹, the
///   regression of the calibrated reading on the raw array mean p_k = C_p m^b + b_p (pass-1
///   co-moments); L_i = Q_i C_p⁻¹/F with Q_i the sensor's rotation, so every polar factor
///   carries the same right factor and Q̂_i v lands in one common frame. Over the K epochs
///   checked, in windows w of W epochs,
///   d̄_iw = mean_w (v_ik − r_k), r̄_w = mean_w r_k, and
///     RSS_i = min_{E,e} Σ_w ‖d̄_iw − E r̄_w − e‖²,   ν = 3 (n_w − 4),
///     s_i²  = Σ_k ‖d_ik − d_i,k−1‖² / (6 (K − 1))   (white-noise level of d, from differences),
///     T_i   = W · RSS_i / (ν s_i²).
///   The fixed affine part E r + e is what a sensor's own calibration error leaves (an error
///   of C̄_i⁻¹ or b_i maps the field affinely), so it is not a fault; white noise of any σ
///   averages down over W epochs and T_i ≈ 1 (χ²_ν/ν). A field that only one sensor sees and
///   that varies slowly against the window (a nearby current) survives averaging: T_i ≫ 1.
///   A constant local field is a hard-iron offset and is calibrated out, as it should be.
///
/// A sensor is disturbed when T_i > disturbed_ratio (checked before noisy: a local field also
/// inflates σ̂_i). Pass-1 faults (not_enough_data, dead, stuck, no_calibration) come first;
/// a sensor the check has not judged (fewer than min_windows windows) is not_enough_data.
///
/// No heap, no exceptions, no I/O; the whole state is in the object (about 1.6 KB per sensor
/// in double, 0.8 KB in float: 51 KB for 32 sensors in double). Each estimator's add() is 36
/// lanes of straight-line arithmetic and the Welford updates run on 3xN blocks, which the
/// compiler vectorizes. Not internally synchronized.
template <class S, int N>
class SensorBank {
  static_assert(std::is_same_v<S, float> || std::is_same_v<S, double>,
                "SensorBank<S, N> supports S = float or double");
  static_assert(N >= 3, "a consensus needs at least three sensors");

 public:
  using Scalar = S;
  using Readings = Eigen::Matrix<S, 3, N>;
  using Mask = typename SensorArray<S, N>::Mask;
  using Mountings = typename SensorArray<S, N>::Mountings;
  using Options = HealthOptions<S>;
  using Estimator = ConsistentEstimator<S>;
  using Report = HealthReport<S, N>;

  /// Fewest sensors that form a consensus.
  static constexpr int min_consensus = 3;

  SensorBank() : SensorBank(Options{}) {}
  /// All sensors mounted with identity nominal rotation.
  explicit SensorBank(const Options& options) : options_(options) {
    mounting_.fill(Matrix3<S>::Identity());
    reset();
  }
  /// Nominal mounting rotations C_b^{b_i} (board → sensor i), as SensorArray takes them.
  SensorBank(const Options& options, const Mountings& mounting)
      : options_(options), mounting_(mounting) {
    reset();
  }

  const Options& options() const { return options_; }
  const Mountings& mounting() const { return mounting_; }
  /// Sensor i's estimator (pass 1).
  const Estimator& estimator(int i) const { return est_[index(i)]; }
  std::uint64_t epochs() const { return n_; }
  std::uint64_t check_epochs() const { return check_n_; }
  /// Epochs refused by add() and by check().
  std::uint64_t refused() const { return refused_; }
  std::uint64_t check_refused() const { return check_refused_; }
  /// True after a successful solve(): check() may run.
  bool solved() const { return solved_; }
  /// Sensor i's calibration fixed by the last solve() (board frame), if its fit succeeded.
  std::optional<Calibration<S>> calibration(int i) const {
    if (fit_[index(i)] != Status::ok) return std::nullopt;
    return cal_[index(i)];
  }

  /// Forget everything (options and mountings are kept).
  void reset() {
    typename Estimator::Options eo;
    eo.field_norm = options_.field_norm;
    eo.min_samples = options_.min_samples;
    for (auto& e : est_) e = Estimator(eo);
    n_ = 0;
    refused_ = 0;
    raw_mean_.setZero();
    raw_m2_.setZero();
    mean_.setZero();
    cross_.setZero();
    p_mean_.setZero();
    p_m2_.setZero();
    clear_solution();
  }

  /// Status::ok, or why the options are unusable: invalid_field_norm, invalid_argument
  /// (an option out of its domain). With unusable options add() and solve() refuse.
  Status options_status() const {
    if (!(std::isfinite(options_.field_norm) && options_.field_norm > S(0)))
      return Status::invalid_field_norm;
    return options_valid() ? Status::ok : Status::invalid_argument;
  }

  /// Pass 1: one epoch of raw readings (column i: sensor i, sensor frame). Refused, state
  /// unchanged: the options' status when they are unusable, non_finite_sample (a NaN/Inf anywhere),
  /// out_of_range (|component| > max_reading). An epoch is used whole or not at all, so every
  /// sensor sees the same epochs.
  Status add(const Readings& raw) {
    if (const Status os = options_status(); os != Status::ok) return os;
    const Status st = validate(raw);
    if (st != Status::ok) {
      ++refused_;
      return st;
    }
    const Readings m = board_frame(raw);
    for (int i = 0; i < N; ++i) {
      // Finite and bounded samples are always accepted (the estimator widens its frame).
      const Status s = est_[static_cast<std::size_t>(i)].add(m.col(i));
      MAGARRAY_ASSERT(s == Status::ok);
      static_cast<void>(s);
    }
    ++n_;
    const S inv_n = S(1) / static_cast<S>(n_);
    // Welford on 3xN blocks: raw spread per axis (sensor frame).
    const Readings dr = raw - raw_mean_;
    raw_mean_ += dr * inv_n;
    raw_m2_ += dr.cwiseProduct(raw - raw_mean_);
    // Co-moments of each board-frame reading with the raw array mean p (for the gauge).
    const Vector3<S> p = m.rowwise().sum() / static_cast<S>(N);
    const Vector3<S> dp = p - p_mean_;
    p_mean_ += dp * inv_n;
    const Vector3<S> qp = p - p_mean_;
    p_m2_.noalias() += dp * qp.transpose();
    const Readings dm = m - mean_;
    mean_ += dm * inv_n;
    for (int i = 0; i < N; ++i)
      cross_.template middleCols<3>(3 * i).noalias() += dm.col(i) * qp.transpose();
    return Status::ok;
  }

  /// Fix every sensor's calibration from pass 1 and judge what pass 1 can judge (raw
  /// spread, fits, noise); clears the consensus check. Status::ok when check() may run.
  /// Otherwise: invalid_field_norm, invalid_argument (an option out of its domain),
  /// too_few_samples (fewer than min_samples epochs, or fewer than three sensors usable
  /// for the consensus), singular (the array mean does not move in 3-D: no gauge).
  /// evaluate() reports the pass-1 verdicts whatever this returns.
  Status solve() {
    clear_solution();
    if (const Status os = options_status(); os != Status::ok) return os;
    // Per-sensor fits.
    std::array<S, static_cast<std::size_t>(N)> buf{};
    int fitted = 0;
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      typename ConsistentEstimator<S>::Summary sol;
      fit_[i] = est_[i].solve(sol);
      if (fit_[i] != Status::ok) continue;
      cal_[i] = sol.calibration;
      sigma_[i] = std::sqrt(std::max(sol.noise_variance, S(0)));
      buf[static_cast<std::size_t>(fitted++)] = sigma_[i];
    }
    sigma_ref_ = fitted > 0 ? median(buf, fitted) : S(0);
    const Readings axis_std = raw_std();
    const S constant_level = options_.constant_ratio * sigma_ref_;
    const bool enough =
        n_ >= std::max<std::uint64_t>(options_.min_samples, Estimator::minimum_samples);
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      const int col = static_cast<int>(i);
      int constant = 0;
      for (int a = 0; a < 3; ++a) constant += axis_std(a, col) <= constant_level ? 1 : 0;
      Fault f = Fault::ok;
      if (!enough)
        f = Fault::not_enough_data;
      else if (constant == 3)
        f = Fault::dead;
      else if (constant > 0)
        f = Fault::stuck;
      else if (fit_[i] != Status::ok)
        f = Fault::no_calibration;
      else if (fitted >= min_consensus && sigma_[i] > options_.noisy_ratio * sigma_ref_)
        f = Fault::noisy;
      pass1_[i] = f;
      consensus_[i] = f == Fault::ok;
      checked_[i] = f == Fault::ok || f == Fault::noisy;
    }
    pass1_done_ = true;
    if (!enough || static_cast<int>(consensus_.count()) < min_consensus)
      return Status::too_few_samples;
    // Gauge: Q̂_i = polar(L_i)ᵀ, L_i = C̄_i⁻¹ Cov(m'_i, p) Cov(p)⁻¹ (the 1/n cancels).
    const Eigen::LLT<Matrix3<S>> llt(detail::symmetrized(p_m2_));
    if (llt.info() != Eigen::Success) return Status::singular;
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      if (!checked_[i]) continue;
      const Matrix3<S> X = cross_.template middleCols<3>(3 * static_cast<int>(i));
      // X Cov(p)⁻¹ = (Cov(p)⁻¹ Xᵀ)ᵀ, Cov(p) symmetric.
      const Matrix3<S> L = cal_[i].Cinv * Matrix3<S>(llt.solve(X.transpose())).transpose();
      if (!detail::all_finite(L)) return Status::singular;
      map_[i] = polar_rotation(L).transpose() * cal_[i].Cinv / options_.field_norm;
    }
    solved_ = true;
    return Status::ok;
  }

  /// Pass 2: one epoch again, calibrations fixed by solve(). Refused, state unchanged:
  /// too_few_samples (no successful solve() yet), non_finite_sample, out_of_range.
  Status check(const Readings& raw) {
    if (!solved_) {
      ++check_refused_;
      return Status::too_few_samples;
    }
    const Status st = validate(raw);
    if (st != Status::ok) {
      ++check_refused_;
      return st;
    }
    const Readings m = board_frame(raw);
    Readings v = Readings::Zero();
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      const int col = static_cast<int>(i);
      if (checked_[i]) v.col(col).noalias() = map_[i] * (m.col(col) - cal_[i].b);
    }
    // Consensus: per-axis median over the consensus sensors.
    Vector3<S> r;
    std::array<S, static_cast<std::size_t>(N)> buf{};
    for (int a = 0; a < 3; ++a) {
      int k = 0;
      for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i)
        if (consensus_[i]) buf[static_cast<std::size_t>(k++)] = v(a, static_cast<int>(i));
      r(a) = median(buf, k);
    }
    Readings d = v.colwise() - r;
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i)
      if (!checked_[i]) d.col(static_cast<int>(i)).setZero();
    if (check_n_ > 0) diff2_ += (d - prev_d_).colwise().squaredNorm();
    prev_d_ = d;
    ++check_n_;
    win_d_ += d;
    win_r_ += r;
    if (++win_n_ == options_.window) close_window();
    return Status::ok;
  }

  /// The health of every sensor: the pass-1 verdicts of the last solve(), completed by the
  /// consensus check so far (see the class comment for the order of the tests).
  Report evaluate() const {
    Report rep;
    rep.median_noise_std = sigma_ref_;
    rep.epochs = n_;
    rep.check_epochs = check_n_;
    rep.windows = n_w_;
    const Readings axis_std = raw_std();
    const bool test = solved_ && n_w_ >= options_.min_windows && check_n_ >= 2;
    Matrix3<S> cc_inv = Matrix3<S>::Zero();
    bool cc_ok = false;
    if (test) {
      const Eigen::LLT<Matrix3<S>> llt(detail::symmetrized(c_m2_));
      cc_ok = llt.info() == Eigen::Success;
      if (cc_ok) cc_inv = llt.solve(Matrix3<S>::Identity());
    }
    const S nu = S(3) * (static_cast<S>(n_w_) - S(4));
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      const int col = static_cast<int>(i);
      SensorHealth<S>& h = rep.sensors[i];
      h.fit = pass1_done_ ? fit_[i] : Status::too_few_samples;
      h.samples = n_;
      h.axis_std = axis_std.col(col);
      h.axis_mean = raw_mean_.col(col);
      if (pass1_done_ && fit_[i] == Status::ok) {
        h.noise_std = sigma_[i];
        h.noise_ratio = sigma_ref_ > S(0) ? sigma_[i] / sigma_ref_ : S(0);
      }
      h.in_consensus = solved_ && consensus_[i];
      const Fault f1 = pass1_done_ ? pass1_[i] : Fault::not_enough_data;
      h.fault = f1;
      if (f1 != Fault::ok && f1 != Fault::noisy) continue;
      if (!(test && cc_ok && checked_[i])) {
        if (f1 == Fault::ok) h.fault = Fault::not_enough_data;
        continue;
      }
      // RSS_i = Σ‖d̄ − mean‖² − tr(S_caᵀ S_cc⁻¹ S_ca) (centred: the intercept is implicit).
      const Matrix3<S> Sca = ca_m2_.template middleCols<3>(3 * col);
      const S rss = std::max(S(0), a_ss_(col) - (Sca.transpose() * cc_inv * Sca).trace());
      const S s2 = std::max(diff2_(col) / (S(6) * static_cast<S>(check_n_ - 1)), noise_floor());
      h.checked = true;
      h.disagreement_noise = std::sqrt(s2);
      h.disagreement_rms = std::sqrt(rss / (S(3) * static_cast<S>(n_w_)));
      h.disturbance = static_cast<S>(options_.window) * rss / (nu * s2);
      if (h.disturbance > options_.disturbed_ratio) h.fault = Fault::disturbed;
    }
    return rep;
  }

  /// A SensorArray over the calibration set `kept`, with this bank's nominal mountings: feed
  /// its average() to a fresh ConsistentEstimator for a streaming unified calibration.
  /// Empty when `kept` is empty.
  std::optional<SensorArray<S, N>> kept_array(const Mask& kept) const {
    if (kept.none()) return std::nullopt;
    return SensorArray<S, N>(mounting_, kept);
  }

  /// A new unified calibration (eqs. 6-10, docs/design.md §2) over the sensors in `kept` from a
  /// range of epochs (each a Readings, raw): the kept sensors' board-frame average is fed to
  /// a fresh ConsistentEstimator (σ² estimated: σ²/|kept| for equal sensors). Its truth is
  /// that of the sensors kept: C̄ = mean_{i∈kept} C_i C_b^{b_i}, b̄ = mean_{i∈kept} b_i.
  /// Epochs with a non-finite kept reading are skipped. Status: empty_epoch (`kept` empty),
  /// else as ConsistentEstimator::solve(); `out` is written only on Status::ok.
  template <class Range>
  Status unified_calibration(const Range& epochs, const Mask& kept,
                             typename ConsistentEstimator<S>::Summary& out) const {
    if (kept.none()) return Status::empty_epoch;
    SensorArray<S, N> array(mounting_, kept);
    typename Estimator::Options eo;
    eo.field_norm = options_.field_norm;
    eo.min_samples = options_.min_samples;
    Estimator est(eo);
    for (const auto& e : epochs) {
      Vector3<S> avg;
      if (array.average(Readings(e), Mask().set(), avg) != Status::ok) continue;
      if (est.add(avg) != Status::ok) continue;
    }
    return est.solve(out);
  }

 private:
  static std::size_t index(int i) {
    MAGARRAY_ASSERT(i >= 0 && i < N);
    return static_cast<std::size_t>(i);
  }

  /// Floor of s_i² (noise-free data): far below any real noise, keeps T_i finite.
  static constexpr S noise_floor() {
    return S(256) * std::numeric_limits<S>::epsilon() * std::numeric_limits<S>::epsilon();
  }

  bool options_valid() const {
    return options_.window >= 2 && options_.min_windows >= 8 &&
           std::isfinite(options_.constant_ratio) && options_.constant_ratio >= S(0) &&
           std::isfinite(options_.noisy_ratio) && options_.noisy_ratio > S(1) &&
           std::isfinite(options_.disturbed_ratio) && options_.disturbed_ratio > S(0) &&
           options_.max_reading > S(0);
  }

  Status validate(const Readings& raw) const {
    if (!detail::all_finite(raw)) return Status::non_finite_sample;
    if (!(raw.cwiseAbs().maxCoeff() <= options_.max_reading)) return Status::out_of_range;
    return Status::ok;
  }

  Readings board_frame(const Readings& raw) const {
    Readings m;
    for (std::size_t i = 0; i < static_cast<std::size_t>(N); ++i) {
      const int col = static_cast<int>(i);
      m.col(col).noalias() = mounting_[i].transpose() * raw.col(col);
    }
    return m;
  }

  Readings raw_std() const {
    if (n_ == 0) return Readings::Zero();
    return (raw_m2_.cwiseMax(S(0)) / static_cast<S>(n_)).cwiseSqrt();
  }

  /// Median of the first k entries (k ≥ 1; the mean of the middle two when k is even).
  static S median(std::array<S, static_cast<std::size_t>(N)>& v, int k) {
    MAGARRAY_ASSERT(k >= 1 && k <= N);
    const auto first = v.begin();
    const auto mid = first + k / 2;
    std::nth_element(first, mid, first + k);
    if (k % 2 == 1) return *mid;
    return S(0.5) * (*mid + *std::max_element(first, mid));
  }

  void clear_solution() {
    solved_ = false;
    pass1_done_ = false;
    fit_.fill(Status::too_few_samples);
    pass1_.fill(Fault::not_enough_data);
    sigma_.fill(S(0));
    sigma_ref_ = S(0);
    consensus_.reset();
    checked_.reset();
    map_.fill(Matrix3<S>::Zero());
    clear_check();
  }

  void clear_check() {
    check_n_ = 0;
    check_refused_ = 0;
    win_n_ = 0;
    n_w_ = 0;
    prev_d_.setZero();
    diff2_.setZero();
    win_d_.setZero();
    win_r_.setZero();
    c_mean_.setZero();
    c_m2_.setZero();
    a_mean_.setZero();
    a_ss_.setZero();
    ca_m2_.setZero();
  }

  /// Close a window of W epochs: Welford co-moments of the window means (r̄_w, d̄_iw).
  void close_window() {
    const S inv_w = S(1) / static_cast<S>(win_n_);
    const Vector3<S> c = win_r_ * inv_w;
    const Readings a = win_d_ * inv_w;
    ++n_w_;
    const S inv_n = S(1) / static_cast<S>(n_w_);
    const Vector3<S> dc = c - c_mean_;
    c_mean_ += dc * inv_n;
    c_m2_.noalias() += dc * (c - c_mean_).transpose();
    const Readings da = a - a_mean_;
    a_mean_ += da * inv_n;
    const Readings qa = a - a_mean_;
    a_ss_ += da.cwiseProduct(qa).colwise().sum();
    for (int i = 0; i < N; ++i)
      ca_m2_.template middleCols<3>(3 * i).noalias() += dc * qa.col(i).transpose();
    win_n_ = 0;
    win_d_.setZero();
    win_r_.setZero();
  }

  using Row = Eigen::Matrix<S, 1, N>;
  using Blocks = Eigen::Matrix<S, 3, 3 * N>;

  Options options_;
  Mountings mounting_;
  std::array<Estimator, static_cast<std::size_t>(N)> est_;
  // Pass 1.
  std::uint64_t n_ = 0;
  std::uint64_t refused_ = 0;
  Readings raw_mean_, raw_m2_;  // raw, sensor frame
  Readings mean_;               // board frame
  Blocks cross_;                // block i: Σ (m'_i − mean)(p − p̄)ᵀ
  Vector3<S> p_mean_;
  Matrix3<S> p_m2_;
  // solve().
  bool solved_ = false;
  bool pass1_done_ = false;
  std::array<Status, static_cast<std::size_t>(N)> fit_;
  std::array<Fault, static_cast<std::size_t>(N)> pass1_;
  std::array<Calibration<S>, static_cast<std::size_t>(N)> cal_;
  std::array<S, static_cast<std::size_t>(N)> sigma_;
  std::array<Matrix3<S>, static_cast<std::size_t>(N)> map_;  // Q̂_i C̄_i⁻¹ / F
  S sigma_ref_ = S(0);
  Mask consensus_, checked_;
  // Pass 2.
  std::uint64_t check_n_ = 0;
  std::uint64_t check_refused_ = 0;
  std::uint32_t win_n_ = 0;
  std::uint64_t n_w_ = 0;
  Readings prev_d_;
  Row diff2_;
  Readings win_d_;
  Vector3<S> win_r_;
  Vector3<S> c_mean_;
  Matrix3<S> c_m2_;
  Readings a_mean_;
  Row a_ss_;
  Blocks ca_m2_;  // block i: Σ_w (r̄_w − mean)(d̄_iw − mean)ᵀ
};

}  // namespace magarray
