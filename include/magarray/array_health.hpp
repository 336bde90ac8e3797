// Array health: a per-sensor estimator bank that names a dead, stuck, noisy or locally disturbed
// sensor.
#pragma once

#include <magarray/array_model.hpp>
#include <magarray/config.hpp>
#include <magarray/consistent.hpp>
#include <magarray/detail/state_blob.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/excitation.hpp>
#include <magarray/factorization.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/LU>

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
  not_enough_data,  ///< too few epochs or too little motion to judge it (or the consensus
                    ///< check has not run)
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
  /// Full scale of the sensors, raw units (≥ 0): an epoch with any |component| ≥
  /// sensor_range is saturated and refused (out_of_range), in add() and check(). 0
  /// (default): no check. (Beyond SensorBank::reading_limit an epoch is refused whatever
  /// this is.)
  S sensor_range = S(0);
  /// solve() refuses (weak_excitation) when no sensor's smallest principal spread reaches
  /// this fraction of F (excitation.hpp); each sensor's own fit uses it too. Default 0.05.
  ExcitationThreshold<S> excitation;

  /// Status::ok, or the first invalid option: invalid_field_norm (F not positive finite),
  /// invalid_argument (window < 2, min_windows < 8, constant_ratio negative, noisy_ratio
  /// ≤ 1, disturbed_ratio ≤ 0, a negative sensor_range or excitation threshold, or any of
  /// them not finite).
  Status validate() const {
    if (!(std::isfinite(field_norm) && field_norm > S(0))) return Status::invalid_field_norm;
    const bool ok = window >= 2 && min_windows >= 8 && std::isfinite(constant_ratio) &&
                    constant_ratio >= S(0) && std::isfinite(noisy_ratio) && noisy_ratio > S(1) &&
                    std::isfinite(disturbed_ratio) && disturbed_ratio > S(0) &&
                    std::isfinite(sensor_range) && sensor_range >= S(0) &&
                    std::isfinite(excitation.min_least_spread) &&
                    excitation.min_least_spread >= S(0);
    return ok ? Status::ok : Status::invalid_argument;
  }
};

namespace detail {

/// The all-zero calibration: what a sensor without a fit holds (so that every state, and
/// every saved blob of it, is fully defined).
template <class S>
Calibration<S> zero_calibration() {
  return Calibration<S>{Matrix3<S>::Zero(), Vector3<S>::Zero(), Matrix3<S>::Zero(), S(0)};
}

}  // namespace detail

/// What SensorBank<S, N>::solve() reports (docs/design.md §8): the bank's calibration, the
/// unified calibration of the consensus sensors, with its quality figures; and what solve()
/// fixes for each sensor. count, rejections and excitation are always filled; the per-sensor
/// fields whenever the options are usable; calibration and the covariances only on
/// Status::ok.
template <class S, int N>
struct BankSummary {
  using Mask = std::bitset<static_cast<std::size_t>(N)>;
  static constexpr std::size_t sensors = static_cast<std::size_t>(N);

  Status status = Status::too_few_samples;
  /// The unified calibration (eq. 10) of the consensus sensors, board frame: R̄ = (M Mᵀ)⁻¹
  /// with M the mean of their gauge-aligned C̄_i (SensorBank), b̄ the mean of their b_i.
  Calibration<S> calibration = detail::zero_calibration<S>();
  /// Cov(b̄) = Σ Cov(b̂_i) / n², raw units² (first order; the sensors' noises independent).
  Matrix3<S> covariance_b = Matrix3<S>::Zero();
  /// Cov(vec R̄) = Σ Cov(vec R̂_i) / n², column-major: first order, for sensors of equal C_i
  /// (R̄ is then the mean of the R̂_i to first order, gauge errors included).
  Matrix9<S> covariance_R = Matrix9<S>::Zero();
  std::uint64_t count = 0;  ///< accepted epochs
  Rejections rejections;    ///< refused epochs by reason
  /// The motion figure: the principal spreads of the best-moved sensor (the largest
  /// least spread over the sensors' own Excitation). A dead or stuck sensor sees no motion,
  /// so it cannot hide the motion of the others; weak_excitation means no sensor saw enough.
  Excitation<S> excitation;

  // What solve() fixes, sensor by sensor (board frame).
  std::array<Status, sensors> fit;  ///< each sensor's ConsistentEstimator::solve()
  std::array<Calibration<S>, sensors> sensor_calibration;  ///< where fit[i] is ok (else 0)
  std::array<S, sensors> noise_std;                        ///< σ̂_i, raw units (0 without a fit)
  std::array<Fault, sensors> fault;  ///< pass-1 verdicts (not_enough_data: not judged)
  S median_noise_std = S(0);         ///< σ_ref, raw units (0 when no sensor was fitted)
  Mask consensus;                    ///< the sensors behind `calibration`

  BankSummary() {
    fit.fill(Status::too_few_samples);
    sensor_calibration.fill(detail::zero_calibration<S>());
    noise_std.fill(S(0));
    fault.fill(Fault::not_enough_data);
  }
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
  std::uint64_t epochs = 0;        ///< epochs accepted by add() (SensorBank::count())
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
/// checks it makes possible (docs/design.md §2, §4.2), on the streaming-estimator contract
/// (docs/design.md §8) with one epoch (a 3xN matrix of raw readings) as its sample.
///
/// Model: sensor i reads m̃_i = C_i C_b^{b_i} m^b + b_i + η_i (eqs. 5, 8); each reading is
/// rotated to the board frame with the nominal mounting, m'_i = (C_b^{b_i})ᵀ m̃_i, and fitted
/// alone (eq. 16, adjusted least squares): calibration C̄_i⁻¹, b_i and noise σ̂_i.
///
/// Use: add() every epoch (pass 1); solve(summary) fixes every sensor's calibration and gives
/// the consensus's unified calibration; check() the same epochs again (pass 2, calibrations
/// fixed); evaluate() names each sensor's fault; then unified_calibration() over
/// report.kept() gives the unified calibration of the sensors kept.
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
/// The bank's calibration (Summary::calibration, calibration()) is the unified calibration
/// of the consensus: the gauge-aligned X_i = C̄_i Q̂_iᵀ = (Q̂_i C̄_i⁻¹)⁻¹ of every sensor are
/// the true C_i C_b^{b_i} times one common rotation, so M = mean X_i gives R̄ = (M Mᵀ)⁻¹ of
/// eq. (10) over those sensors, from pass 1 alone; b̄ = mean b_i. calibration(i) is sensor i's
/// own. A sensor named only in pass 2 (disturbed) is still in the consensus: for the
/// calibration of the sensors finally kept, use unified_calibration().
///
/// No heap, no exceptions, no I/O; the whole state is in the object (about 1.7 KB per sensor
/// in double, 0.9 KB in float: 53 KB for 32 sensors in double; solve() and calibration() take
/// about 10 KB of stack there). Each estimator's add() is 36 lanes of straight-line
/// arithmetic and the Welford updates run on 3xN blocks, which the compiler vectorizes. Not
/// internally synchronized.
template <class S, int N>
class SensorBank {
  static_assert(std::is_same_v<S, float> || std::is_same_v<S, double>,
                "SensorBank<S, N> supports S = float or double");
  static_assert(N >= 3, "a consensus needs at least three sensors");
  static constexpr std::size_t NN = static_cast<std::size_t>(N);

 public:
  using Scalar = S;
  using Readings = Eigen::Matrix<S, 3, N>;  ///< one epoch, the bank's sample: column i, sensor i
  using Mask = typename SensorArray<S, N>::Mask;
  using Mountings = typename SensorArray<S, N>::Mountings;
  using Options = HealthOptions<S>;
  using Summary = BankSummary<S, N>;
  using Estimator = ConsistentEstimator<S>;
  using Report = HealthReport<S, N>;

 private:
  // Blob layout: header, options, mountings, estimators, counters and flags, scalars, CRC.
  static constexpr std::size_t option_bytes = 6 * sizeof(S) + 8 + 4 + 4;
  static constexpr std::size_t mounting_bytes = 9 * NN * sizeof(S);
  static constexpr std::size_t mask_bytes = (NN + 7) / 8;
  static constexpr std::size_t counter_bytes = 8 + 1 + 1 + 2 * NN + 2 * mask_bytes + 8 + 4 + 8;
  /// Scalars for_each_scalar() visits: 70 per sensor, 28 for the array.
  static constexpr std::size_t scalar_count = 70 * NN + 28;
  static constexpr std::size_t estimators_at =
      detail::BlobFormat::header_bytes + option_bytes + mounting_bytes;
  static constexpr std::size_t scalars_at =
      estimators_at + NN * Estimator::state_bytes + counter_bytes;

 public:
  /// Fewest sensors that form a consensus.
  static constexpr int min_consensus = 3;
  /// Largest |component| of a reading the bank takes, whatever Options::sensor_range:
  /// beyond it an epoch is refused (out_of_range), so that every sensor's estimator
  /// accepts every epoch the bank does (an epoch is used whole or not at all) and the
  /// Welford sums stay far from overflow.
  static constexpr S reading_limit = S(1e15);

  SensorBank() : SensorBank(Options{}) {}
  /// All sensors mounted with identity nominal rotation.
  explicit SensorBank(const Options& options) : SensorBank(options, identity_mountings()) {}
  /// Nominal mounting rotations C_b^{b_i} (board → sensor i), as SensorArray takes them.
  SensorBank(const Options& options, const Mountings& mounting)
      : options_(options),
        mounting_(mounting),
        options_status_(construction_status(options, mounting)) {
    reset();
  }

  const Options& options() const { return options_; }
  const Mountings& mounting() const { return mounting_; }
  /// Status::ok, or what every add() and solve() returns: the options' validate()
  /// (invalid_field_norm, invalid_argument), else invalid_argument when a nominal mounting
  /// is not a finite proper rotation (SensorArray::validate(), docs/design.md §1).
  Status options_status() const { return options_status_; }
  /// Sensor i's estimator (pass 1).
  const Estimator& estimator(int i) const { return est_[index(i)]; }
  /// Epochs accepted by add().
  std::uint64_t count() const { return n_; }
  /// Epochs refused by add(), by reason (diagnostics: not saved; reset() clears them).
  const Rejections& rejections() const { return rejections_; }
  /// Epochs accepted and refused (any reason) by check() since the last solve().
  std::uint64_t check_epochs() const { return check_n_; }
  std::uint64_t check_refused() const { return check_refused_; }
  /// True after a successful solve(): check() may run.
  bool solved() const { return solved_; }
  /// Sensor i's calibration fixed by the last solve() (board frame), if its fit succeeded.
  std::optional<Calibration<S>> calibration(int i) const {
    if (fit_[index(i)] != Status::ok) return std::nullopt;
    return cal_[index(i)];
  }

  /// Forget every epoch and the rejection counts (options and mountings are kept).
  void reset() {
    const typename Estimator::Options eo = estimator_options(options_);
    for (auto& e : est_) e = Estimator(eo);
    n_ = 0;
    rejections_ = Rejections{};
    raw_mean_.setZero();
    raw_m2_.setZero();
    mean_.setZero();
    cross_.setZero();
    p_mean_.setZero();
    p_m2_.setZero();
    clear_solution();
  }

  /// Pass 1: one epoch of raw readings (column i: sensor i, sensor frame). Refused, state
  /// unchanged: options_status() when it is not ok; non_finite_sample (a NaN/Inf anywhere),
  /// out_of_range (a |component| ≥ Options::sensor_range, or > reading_limit), both counted
  /// in rejections(). An epoch is used whole or not at all, so every sensor sees the same
  /// epochs.
  Status add(const Readings& epoch) {
    if (options_status_ != Status::ok) return options_status_;
    const Status st = screen(epoch);
    rejections_.record(st);
    if (st != Status::ok) return st;
    const Readings m = board_frame(epoch);
    for (std::size_t i = 0; i < NN; ++i) {
      // Finite readings within reading_limit are always accepted (the estimator widens its
      // frame).
      const Status s = est_[i].add(m.col(static_cast<int>(i)));
      MAGARRAY_ASSERT(s == Status::ok);
      static_cast<void>(s);
    }
    ++n_;
    const S inv_n = S(1) / static_cast<S>(n_);
    // Welford on 3xN blocks: raw spread per axis (sensor frame).
    const Readings dr = epoch - raw_mean_;
    raw_mean_ += dr * inv_n;
    raw_m2_ += dr.cwiseProduct(epoch - raw_mean_);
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

  /// Fixes every sensor's calibration from pass 1, judges what pass 1 can judge (raw
  /// spread, fits, noise) and gives the consensus's unified calibration, all in `summary`
  /// (summary.status says why it refused); starts the consensus check over. Not const, unlike
  /// the other estimators' solve(): the check pass runs on what it fixes. Status::ok when
  /// check() may run. Otherwise: options_status(), too_few_samples (fewer than min_samples
  /// epochs, or fewer than three sensors usable for the consensus), weak_excitation (no
  /// sensor saw enough motion: Options::excitation; no sensor is judged), singular (the
  /// array mean does not move in 3-D: no gauge), or a refusal of Calibration::from_ellipsoid
  /// for the consensus calibration (not_positive_definite, out_of_range). evaluate()
  /// reports the pass-1 verdicts whatever this returns.
  Status solve(Summary& summary) {
    clear_solution();
    const Status st = compute(summary, map_, checked_);
    if (options_status_ == Status::ok) {
      pass1_done_ = true;
      fit_ = summary.fit;
      pass1_ = summary.fault;
      cal_ = summary.sensor_calibration;
      sigma_ = summary.noise_std;
      sigma_ref_ = summary.median_noise_std;
      consensus_ = summary.consensus;
    }
    solved_ = st == Status::ok;
    if (!solved_) map_.fill(Matrix3<S>::Zero());
    return st;
  }

  /// The consensus's unified calibration, empty until solve() would give one (see solve()
  /// for the reasons). The optional form of solve(): it changes nothing.
  std::optional<Calibration<S>> calibration() const {
    Summary s;
    std::array<Matrix3<S>, NN> map;
    Mask checked;
    if (compute(s, map, checked) != Status::ok) return std::nullopt;
    return s.calibration;
  }

  /// Pass 2: one epoch again, calibrations fixed by solve(). Refused, state unchanged:
  /// too_few_samples (no successful solve() yet), non_finite_sample, out_of_range (as add()).
  Status check(const Readings& epoch) {
    if (!solved_) {
      ++check_refused_;
      return Status::too_few_samples;
    }
    const Status st = screen(epoch);
    if (st != Status::ok) {
      ++check_refused_;
      return st;
    }
    const Readings m = board_frame(epoch);
    Readings v = Readings::Zero();
    for (std::size_t i = 0; i < NN; ++i) {
      const int col = static_cast<int>(i);
      if (checked_[i]) v.col(col).noalias() = map_[i] * (m.col(col) - cal_[i].b);
    }
    // Consensus: per-axis median over the consensus sensors.
    Vector3<S> r;
    std::array<S, NN> buf{};
    for (int a = 0; a < 3; ++a) {
      int k = 0;
      for (std::size_t i = 0; i < NN; ++i)
        if (consensus_[i]) buf[static_cast<std::size_t>(k++)] = v(a, static_cast<int>(i));
      r(a) = median(buf, k);
    }
    Readings d = v.colwise() - r;
    for (std::size_t i = 0; i < NN; ++i)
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
    for (std::size_t i = 0; i < NN; ++i) {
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
  /// Epochs with a kept reading that is not finite, or saturated (Options::sensor_range), are
  /// skipped. Status: options_status(), empty_epoch (`kept` empty), else as
  /// ConsistentEstimator::solve(); `out` is written only on Status::ok.
  template <class Range>
  Status unified_calibration(const Range& epochs, const Mask& kept,
                             typename ConsistentEstimator<S>::Summary& out) const {
    if (options_status_ != Status::ok) return options_status_;
    if (kept.none()) return Status::empty_epoch;
    SensorArray<S, N> array(mounting_, kept);
    Estimator est(estimator_options(options_));
    for (const auto& e : epochs) {
      const Readings raw(e);
      if (saturated(raw, kept)) continue;
      Vector3<S> avg;
      if (array.average(raw, Mask().set(), avg) != Status::ok) continue;
      if (est.add(avg) != Status::ok) continue;
    }
    return est.solve(out);
  }

  // --- Save / restore ---------------------------------------------------------------
  /// Format version of a saved state; a blob of another version is refused.
  /// 2: the sensors' estimator blobs gained per-axis noise (their version 2).
  /// 3: and a full noise covariance (their version 3).
  static constexpr std::uint16_t state_version = 3;
  static constexpr std::uint32_t state_magic = 0x4B42414Du;  // "MABK" in little-endian bytes
  /// Exact size of a saved state: header, options, mountings, every sensor's estimator (its
  /// own blob), the bank's counters, flags and sums, CRC-32 of the rest.
  static constexpr std::size_t state_bytes = detail::BlobFormat::header_bytes + option_bytes +
                                             mounting_bytes + NN * Estimator::state_bytes +
                                             counter_bytes + scalar_count * sizeof(S) + 4;

  /// Every option the blob holds, in its order, for save() (write) and restore() (read).
  template <class O, class F>
  static void visit_options(O& o, F&& f) {
    f(o.field_norm);
    f(o.constant_ratio);
    f(o.noisy_ratio);
    f(o.disturbed_ratio);
    f(o.sensor_range);
    f(o.excitation.min_least_spread);
    f(o.min_samples);
    f(o.window);
    f(o.min_windows);
  }

  /// Writes the whole bank (options, mountings, both passes and what solve() fixed; not the
  /// rejection counts) into out[0, state_bytes); nothing else is touched.
  /// Status::size_mismatch when capacity < state_bytes. Native byte order.
  Status save(std::uint8_t* out, std::size_t capacity) const {
    detail::ByteWriter w;
    if (const Status st = blob_format().begin(out, capacity, w); st != Status::ok) return st;
    visit_options(options_, [&w](const auto& v) { w.put(v); });
    for (const auto& M : mounting_)
      for (Eigen::Index k = 0; k < 9; ++k) w.put(M(k));
    for (const auto& e : est_) {
      EstimatorBlob blob;
      const Status st = e.save(blob.data(), blob.size());
      MAGARRAY_ASSERT(st == Status::ok);
      static_cast<void>(st);
      w.put(blob);
    }
    w.put(n_);
    w.put(static_cast<std::uint8_t>(solved_));
    w.put(static_cast<std::uint8_t>(pass1_done_));
    for (const Status s : fit_) w.put(static_cast<std::uint8_t>(s));
    for (const Fault f : pass1_) w.put(static_cast<std::uint8_t>(f));
    put_mask(w, consensus_);
    put_mask(w, checked_);
    w.put(check_n_);
    w.put(win_n_);
    w.put(n_w_);
    for_each_scalar(*this, [&w](const S& x) { w.put(x); });
    return blob_format().end(out, w);
  }

  /// Replaces the whole bank (options and mountings included) by a saved one. Refused,
  /// leaving it untouched: corrupt_state (truncated, damaged, an impossible state, or saved by
  /// a bank of another N) or version_mismatch (another format version, or saved with another
  /// scalar type).
  Status restore(const std::uint8_t* in, std::size_t size) {
    detail::ByteReader r;
    if (const Status st = blob_format().open(in, size, r); st != Status::ok) return st;
    Options o;
    visit_options(o, [&r](auto& v) { v = r.template get<std::decay_t<decltype(v)>>(); });
    Mountings mount;
    for (auto& M : mount)
      for (Eigen::Index k = 0; k < 9; ++k) M(k) = r.get<S>();
    if (construction_status(o, mount) != Status::ok) return Status::corrupt_state;
    // Every sensor's estimator: its own blob, with the options the bank gives it and one
    // sample per epoch. Checked here, restored below (restore cannot fail then).
    const typename Estimator::Options eo = estimator_options(o);
    std::uint64_t epochs = 0;
    for (std::size_t i = 0; i < NN; ++i) {
      const auto blob = r.get<EstimatorBlob>();
      Estimator e;
      const Status st = e.restore(blob.data(), blob.size());
      if (st != Status::ok) return st == Status::version_mismatch ? st : Status::corrupt_state;
      if (i == 0) epochs = e.count();
      if (!same_options(e.options(), eo) || e.count() != epochs) return Status::corrupt_state;
    }
    const auto n = r.get<std::uint64_t>();
    const auto solved = r.get<std::uint8_t>();
    const auto pass1_done = r.get<std::uint8_t>();
    std::array<std::uint8_t, NN> fit{}, fault{};
    for (auto& s : fit) s = r.get<std::uint8_t>();
    for (auto& f : fault) f = r.get<std::uint8_t>();
    Mask consensus, checked;
    const bool masks = get_mask(r, consensus) && get_mask(r, checked);
    const auto check_n = r.get<std::uint64_t>();
    const auto win_n = r.get<std::uint32_t>();
    const auto n_w = r.get<std::uint64_t>();
    bool finite = true;
    for (std::size_t k = 0; k < scalar_count; ++k) finite = std::isfinite(r.get<S>()) && finite;
    MAGARRAY_ASSERT(r.size() == state_bytes - 4);
    if (!finite || !masks || n != epochs || solved > 1 || pass1_done > 1 ||
        (solved && !pass1_done) || win_n >= o.window ||
        check_n != n_w * std::uint64_t{o.window} + win_n || (!solved && check_n != 0))
      return Status::corrupt_state;
    for (std::size_t i = 0; i < NN; ++i) {
      // What solve() leaves: the verdict sets the masks; a judged sensor has a fit.
      const bool valid = fit[i] <= static_cast<std::uint8_t>(Status::rough_motion) &&
                         fault[i] <= static_cast<std::uint8_t>(Fault::no_calibration);
      const auto f = static_cast<Fault>(fault[i]);
      const bool fitted = static_cast<Status>(fit[i]) == Status::ok;
      if (!valid || consensus[i] != (f == Fault::ok) ||
          checked[i] != (f == Fault::ok || f == Fault::noisy) || (checked[i] && !fitted) ||
          (!pass1_done &&
           (static_cast<Status>(fit[i]) != Status::too_few_samples || f != Fault::not_enough_data)))
        return Status::corrupt_state;
    }

    // Everything checked: replace the bank.
    options_ = o;
    options_status_ = Status::ok;
    mounting_ = mount;
    const std::uint8_t* at = in + estimators_at;
    for (auto& e : est_) {
      const Status st = e.restore(at, Estimator::state_bytes);
      MAGARRAY_ASSERT(st == Status::ok);
      static_cast<void>(st);
      at += Estimator::state_bytes;
    }
    n_ = n;
    solved_ = solved != 0;
    pass1_done_ = pass1_done != 0;
    for (std::size_t i = 0; i < NN; ++i) {
      fit_[i] = static_cast<Status>(fit[i]);
      pass1_[i] = static_cast<Fault>(fault[i]);
    }
    consensus_ = consensus;
    checked_ = checked;
    check_n_ = check_n;
    win_n_ = win_n;
    n_w_ = n_w;
    detail::ByteReader sums(in + scalars_at);
    for_each_scalar(*this, [&sums](S& x) { x = sums.get<S>(); });
    rejections_ = Rejections{};
    check_refused_ = 0;
    return Status::ok;
  }

 private:
  using EstimatorBlob = std::array<std::uint8_t, Estimator::state_bytes>;
  using Row = Eigen::Matrix<S, 1, N>;
  using Blocks = Eigen::Matrix<S, 3, 3 * N>;

  static constexpr detail::BlobFormat blob_format() {
    return detail::BlobFormat{state_magic, state_version, sizeof(S), state_bytes};
  }

  static Mountings identity_mountings() {
    Mountings m;
    m.fill(Matrix3<S>::Identity());
    return m;
  }

  /// The options' status, then the mountings' (one home: SensorArray's check).
  static Status construction_status(const Options& o, const Mountings& mounting) {
    const Status st = o.validate();
    if (st != Status::ok) return st;
    return SensorArray<S, N>(mounting).validate();
  }

  /// What every sensor's estimator runs with. No sensor_range: the bank screens epochs.
  static typename Estimator::Options estimator_options(const Options& o) {
    typename Estimator::Options eo;
    eo.field_norm = o.field_norm;
    eo.min_samples = o.min_samples;
    eo.excitation = o.excitation;
    return eo;
  }

  static bool same_options(const typename Estimator::Options& a,
                           const typename Estimator::Options& b) {
    return a.field_norm == b.field_norm && a.min_samples == b.min_samples &&
           a.sensor_range == b.sensor_range && a.noise_variance == b.noise_variance &&
           a.noise_model == b.noise_model && a.noise_variance_axes == b.noise_variance_axes &&
           a.noise_covariance == b.noise_covariance &&
           a.excitation.min_least_spread == b.excitation.min_least_spread;
  }

  static std::size_t index(int i) {
    MAGARRAY_ASSERT(i >= 0 && i < N);
    return static_cast<std::size_t>(i);
  }

  /// Floor of s_i² (noise-free data): far below any real noise, keeps T_i finite.
  static constexpr S noise_floor() {
    return S(256) * std::numeric_limits<S>::epsilon() * std::numeric_limits<S>::epsilon();
  }

  /// An epoch's refusal (non_finite_sample, out_of_range) or ok.
  Status screen(const Readings& raw) const {
    if (!detail::all_finite(raw)) return Status::non_finite_sample;
    const S a = raw.cwiseAbs().maxCoeff();
    if (options_.sensor_range > S(0) && !(a < options_.sensor_range)) return Status::out_of_range;
    if (!(a <= reading_limit)) return Status::out_of_range;
    return Status::ok;
  }

  /// A reading of a sensor in `set` at or beyond Options::sensor_range.
  bool saturated(const Readings& raw, const Mask& set) const {
    if (!(options_.sensor_range > S(0))) return false;
    for (std::size_t i = 0; i < NN; ++i)
      if (set[i] && !(raw.col(static_cast<int>(i)).cwiseAbs().maxCoeff() < options_.sensor_range))
        return true;
    return false;
  }

  Readings board_frame(const Readings& raw) const {
    Readings m;
    for (std::size_t i = 0; i < NN; ++i) {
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
  static S median(std::array<S, NN>& v, int k) {
    MAGARRAY_ASSERT(k >= 1 && k <= N);
    const auto first = v.begin();
    const auto mid = first + k / 2;
    std::nth_element(first, mid, first + k);
    if (k % 2 == 1) return *mid;
    return S(0.5) * (*mid + *std::max_element(first, mid));
  }

  /// The best-moved sensor's motion figure (BankSummary::excitation).
  Excitation<S> best_excitation() const {
    Excitation<S> best = est_[0].excitation();
    for (std::size_t i = 1; i < NN; ++i) {
      const Excitation<S> e = est_[i].excitation();
      if (e.least_spread() > best.least_spread()) best = e;
    }
    return best;
  }

  /// Everything solve() fixes, from pass 1, into `s` (its status too), the gauge maps
  /// Q̂_i C̄_i⁻¹ / F and the sensors the check judges; the bank is not changed.
  Status compute(Summary& s, std::array<Matrix3<S>, NN>& map, Mask& checked) const {
    s = Summary();
    map.fill(Matrix3<S>::Zero());
    checked.reset();
    s.count = n_;
    s.rejections = rejections_;
    s.excitation = best_excitation();
    if (options_status_ != Status::ok) return s.status = options_status_;
    // Per-sensor fits.
    std::array<S, NN> buf{};
    int fitted = 0;
    for (std::size_t i = 0; i < NN; ++i) {
      typename Estimator::Summary sol;
      s.fit[i] = est_[i].solve(sol);
      if (s.fit[i] != Status::ok) continue;
      s.sensor_calibration[i] = sol.calibration;
      s.noise_std[i] = std::sqrt(std::max(sol.noise_variance, S(0)));
      buf[static_cast<std::size_t>(fitted++)] = s.noise_std[i];
    }
    const S sigma_ref = fitted > 0 ? median(buf, fitted) : S(0);
    s.median_noise_std = sigma_ref;
    // Pass-1 verdicts: none without enough epochs and motion.
    const Readings axis_std = raw_std();
    const S constant_level = options_.constant_ratio * sigma_ref;
    const bool enough =
        n_ >= std::max<std::uint64_t>(options_.min_samples, Estimator::minimum_samples);
    const bool moved = options_.excitation.check(s.excitation) == Status::ok;
    for (std::size_t i = 0; i < NN; ++i) {
      const int col = static_cast<int>(i);
      int constant = 0;
      for (int a = 0; a < 3; ++a) constant += axis_std(a, col) <= constant_level ? 1 : 0;
      Fault f = Fault::ok;
      if (!enough || !moved)
        f = Fault::not_enough_data;
      else if (constant == 3)
        f = Fault::dead;
      else if (constant > 0)
        f = Fault::stuck;
      else if (s.fit[i] != Status::ok)
        f = Fault::no_calibration;
      else if (fitted >= min_consensus && s.noise_std[i] > options_.noisy_ratio * sigma_ref)
        f = Fault::noisy;
      s.fault[i] = f;
      s.consensus[i] = f == Fault::ok;
      checked[i] = f == Fault::ok || f == Fault::noisy;
    }
    if (!enough) return s.status = Status::too_few_samples;
    if (!moved) return s.status = Status::weak_excitation;
    if (static_cast<int>(s.consensus.count()) < min_consensus)
      return s.status = Status::too_few_samples;
    // Gauge: Q̂_i = polar(L_i)ᵀ, L_i = C̄_i⁻¹ Cov(m'_i, p) Cov(p)⁻¹ (the 1/n cancels).
    const Eigen::LLT<Matrix3<S>> llt(detail::symmetrized(p_m2_));
    if (llt.info() != Eigen::Success) return s.status = Status::singular;
    Matrix3<S> M = Matrix3<S>::Zero();  // Σ over the consensus of X_i = (Q̂_i C̄_i⁻¹)⁻¹
    Vector3<S> b = Vector3<S>::Zero();
    for (std::size_t i = 0; i < NN; ++i) {
      if (!checked[i]) continue;
      const Matrix3<S>& Cinv = s.sensor_calibration[i].Cinv;
      const Matrix3<S> X = cross_.template middleCols<3>(3 * static_cast<int>(i));
      // X Cov(p)⁻¹ = (Cov(p)⁻¹ Xᵀ)ᵀ, Cov(p) symmetric.
      const Matrix3<S> L = Cinv * Matrix3<S>(llt.solve(X.transpose())).transpose();
      if (!detail::all_finite(L)) return s.status = Status::singular;
      const Matrix3<S> aligned = polar_rotation(L).transpose() * Cinv;
      map[i] = aligned / options_.field_norm;
      if (!s.consensus[i]) continue;
      M += aligned.inverse();
      b += s.sensor_calibration[i].b;
    }
    // The consensus calibration: R̄ = (M Mᵀ)⁻¹ = M⁻ᵀ M⁻¹ (the common rotation cancels).
    const S n = static_cast<S>(s.consensus.count());
    const Matrix3<S> Minv = (M / n).inverse();
    if (!detail::all_finite(Minv)) return s.status = Status::singular;
    const Status st = Calibration<S>::from_ellipsoid(detail::symmetrized(Minv.transpose() * Minv),
                                                     b / n, options_.field_norm, s.calibration);
    if (st != Status::ok) return s.status = st;
    // Its covariances from the sensors' own (their fits again: the summaries are large).
    for (std::size_t i = 0; i < NN; ++i) {
      if (!s.consensus[i]) continue;
      typename Estimator::Summary sol;
      const Status fit = est_[i].solve(sol);
      MAGARRAY_ASSERT(fit == Status::ok);
      static_cast<void>(fit);
      s.covariance_b += sol.covariance_b;
      s.covariance_R += sol.covariance_R;
    }
    s.covariance_b /= n * n;
    s.covariance_R /= n * n;
    return s.status = Status::ok;
  }

  void clear_solution() {
    solved_ = false;
    pass1_done_ = false;
    fit_.fill(Status::too_few_samples);
    pass1_.fill(Fault::not_enough_data);
    cal_.fill(detail::zero_calibration<S>());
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

  /// Every floating-point member of the state, in blob order (scalar_count of them).
  template <class Self, class F>
  static void for_each_scalar(Self& b, F&& f) {
    const auto each = [&f](auto& m) {
      for (Eigen::Index k = 0; k < m.size(); ++k) f(m(k));
    };
    each(b.raw_mean_);
    each(b.raw_m2_);
    each(b.mean_);
    each(b.cross_);
    each(b.p_mean_);
    each(b.p_m2_);
    for (auto& c : b.cal_) {
      each(c.R);
      each(c.b);
      each(c.Cinv);
      f(c.field_norm);
    }
    for (auto& x : b.sigma_) f(x);
    for (auto& m : b.map_) each(m);
    f(b.sigma_ref_);
    each(b.prev_d_);
    each(b.diff2_);
    each(b.win_d_);
    each(b.win_r_);
    each(b.c_mean_);
    each(b.c_m2_);
    each(b.a_mean_);
    each(b.a_ss_);
    each(b.ca_m2_);
  }

  static void put_mask(detail::ByteWriter& w, const Mask& m) {
    for (std::size_t k = 0; k < mask_bytes; ++k) {
      std::uint8_t byte = 0;
      for (std::size_t j = 0; j < 8 && 8 * k + j < NN; ++j)
        byte = static_cast<std::uint8_t>(byte | (m[8 * k + j] ? 1u << j : 0u));
      w.put(byte);
    }
  }
  /// False when a bit beyond N is set (no bank writes one).
  static bool get_mask(detail::ByteReader& r, Mask& m) {
    bool ok = true;
    for (std::size_t k = 0; k < mask_bytes; ++k) {
      const auto byte = r.get<std::uint8_t>();
      for (std::size_t j = 0; j < 8; ++j) {
        const bool bit = (byte >> j) & 1u;
        if (8 * k + j < NN)
          m[8 * k + j] = bit;
        else if (bit)
          ok = false;
      }
    }
    return ok;
  }

  Options options_;
  Mountings mounting_;
  Status options_status_ = Status::invalid_field_norm;
  Rejections rejections_;  ///< diagnostics, not state
  std::array<Estimator, NN> est_;
  // Pass 1.
  std::uint64_t n_ = 0;
  Readings raw_mean_, raw_m2_;  // raw, sensor frame
  Readings mean_;               // board frame
  Blocks cross_;                // block i: Σ (m'_i − mean)(p − p̄)ᵀ
  Vector3<S> p_mean_;
  Matrix3<S> p_m2_;
  // solve().
  bool solved_ = false;
  bool pass1_done_ = false;
  std::array<Status, NN> fit_;
  std::array<Fault, NN> pass1_;
  std::array<Calibration<S>, NN> cal_;
  std::array<S, NN> sigma_;
  std::array<Matrix3<S>, NN> map_;  // Q̂_i C̄_i⁻¹ / F
  S sigma_ref_ = S(0);
  Mask consensus_, checked_;
  // Pass 2.
  std::uint64_t check_n_ = 0;
  std::uint64_t check_refused_ = 0;  ///< diagnostics, not state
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
