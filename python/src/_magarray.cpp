// The extension module magarray._magarray: the library's batch entry point and the
// calibration's map over numpy arrays, each batch one call into C++, and the program's
// calibration file, read and written by the program's own code (docs/python.md).
#include "atomic_file.hpp"
#include "errors.hpp"
#include "export.hpp"
#include "json_io.hpp"

#include <magarray/akf.hpp>
#include <magarray/array_model.hpp>
#include <magarray/calibrate.hpp>
#include <magarray/config.hpp>
#include <magarray/consistent.hpp>
#include <magarray/crlb.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/sim/scenario.hpp>
#include <magarray/status.hpp>

#include "binding.hpp"

#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/map.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>

#include <Eigen/Core>

#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

namespace nb = nanobind;
using namespace nb::literals;

namespace magarray::python {

magarray::Method method_of(const std::string& name) {
  if (name == "consistent") return magarray::Method::consistent;
  if (name == "ls") return magarray::Method::least_squares;
  if (name == "akf") return magarray::Method::akf;
  throw nb::value_error(("unknown method '" + name + "' (consistent, ls, akf)").c_str());
}

/// The program's options for calibrate(): the defaults of CalibrateOptions, F (0: unknown),
/// σ² (raw units², of the samples fitted) if known, the sensor's full scale (0: none).
magarray::CalibrateOptions<double> options_of(const std::string& method, double field_norm,
                                              std::optional<double> noise_variance,
                                              double sensor_range) {
  magarray::CalibrateOptions<double> o;
  o.method = method_of(method);
  o.field_norm = field_norm;
  if (noise_variance) o.noise_variance = *noise_variance;
  o.sensor_range = sensor_range;
  return o;
}

/// The summary as the Python layer reads it; σ is per sensor (the fit's σ² times `sensors`,
/// as the program writes it for an array: the unified average of S sensors has σ²/S).
nb::dict summary_of(const magarray::CalibrateSummary<double>& s, const std::string& method,
                    int sensors) {
  nb::dict d;
  d["status"] = s.status;
  d["method"] = method;
  d["sensors"] = sensors;
  d["samples"] = s.samples;
  d["count"] = s.count;
  d["non_finite"] = s.rejections.non_finite;
  d["out_of_range"] = s.rejections.out_of_range;
  d["outlier"] = s.rejections.outlier;
  d["pinned"] = s.pinned;
  d["robust_outliers"] = s.robust_outliers;
  d["robust_sigma"] = s.robust ? nb::cast(s.robust_sigma) : nb::none();
  d["fit_field_norm"] = s.fit_field_norm;
  d["noise_sigma"] = s.noise_variance
                         ? nb::cast(std::sqrt(std::max(0.0, *s.noise_variance) * sensors))
                         : nb::none();
  std::map<std::string, std::uint64_t> by_reason;
  magarray::tool::count_rejections(s, by_reason);  // as the program's file counts them
  d["rejected_by_reason"] = by_reason;
  d["least_spread"] = s.excitation.least_spread();
  d["condition"] = s.condition;
  const bool has_cal =
      s.status == magarray::Status::ok ||
      (s.assessed && s.status == magarray::Status::weak_excitation && s.calibration.field_norm > 0);
  if (has_cal) {
    d["R"] = Eigen::Matrix3d(s.calibration.R);
    d["b"] = Eigen::Vector3d(s.calibration.b);
    d["Cinv"] = Eigen::Matrix3d(s.calibration.Cinv);
    d["field_norm"] = s.calibration.field_norm;
  }
  if (s.assessed) {
    d["magnitude_rel_std"] = s.quality.magnitude_rel_std;
    d["magnitude_rms_error"] = s.quality.magnitude_rms_error;
    d["coverage"] = s.quality.coverage.share();
    d["fit_condition"] = s.quality.fit_condition;
    d["residual_sigma"] = s.quality.residual_sigma;
  }
  return d;
}

/// magarray::calibrate() over n rows of x, y, z at `data`, with the GIL released. The one
/// instantiation of the batch entry point: an array's epochs are averaged first.
magarray::CalibrateSummary<double> calibrate_rows(const magarray::CalibrateOptions<double>& o,
                                                  const double* data, std::size_t n) {
  magarray::CalibrateSummary<double> s;
  nb::gil_scoped_release release;
  std::size_t k = 0;
  auto source = magarray::rewindable_source(
      [&](Eigen::Vector3d& m) {
        if (k == n) return false;
        m = Eigen::Map<const Eigen::Vector3d>(data + 3 * k);
        ++k;
        return true;
      },
      [&] { k = 0; });
  (void)magarray::calibrate(o, source, &s);
  return s;
}

/// magarray::calibrate() over the rows of `samples`, with the program's options
/// (options_of(); σ per axis, raw units).
nb::dict calibrate(const Samples& samples, const std::string& method, double field_norm,
                   std::optional<double> noise_sigma, double sensor_range) {
  std::optional<double> var;
  if (noise_sigma) var = *noise_sigma * *noise_sigma;
  const auto o = options_of(method, field_norm, var, sensor_range);
  return summary_of(calibrate_rows(o, samples.data(), samples.shape(0)), method, 1);
}

/// Cinv (m̃ − b) for each row: Calibration::apply.
Output apply(const Eigen::Matrix3d& R, const Eigen::Vector3d& b, const Eigen::Matrix3d& Cinv,
             double field_norm, const Samples& samples) {
  magarray::Calibration<double> c{R, b, Cinv, field_norm};
  const std::size_t n = samples.shape(0);
  auto* out = new double[3 * n];
  nb::capsule owner(out, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  const double* in = samples.data();
  {
    nb::gil_scoped_release release;
    for (std::size_t k = 0; k < n; ++k)
      Eigen::Map<Eigen::Vector3d>(out + 3 * k) =
          c.apply(Eigen::Map<const Eigen::Vector3d>(in + 3 * k));
  }
  return Output(out, {n, 3}, owner);
}

/// The program's SystemError (a file that cannot be read or written) as Python's OSError.
[[noreturn]] void throw_os_error(const char* what) {
  PyErr_SetString(PyExc_OSError, what);
  throw nb::python_error();
}

/// A calibration file, validated by the program's reader (tools/src/json_io.cpp): the
/// calibration, what the Python layer shows of the rest, and the file's JSON text.
nb::dict read_calibration_file(const std::string& path) {
  namespace tool = magarray::tool;
  tool::Json j;
  tool::CalibrationFile c;
  try {
    j = tool::parse_json_file(path);
    c = tool::calibration_from_json(j, path);
  } catch (const tool::InputError& e) {
    throw nb::value_error(e.what());
  } catch (const tool::SystemError& e) {
    throw_os_error(e.what());  // the file could not be read
  }
  nb::dict d;
  d["R"] = Eigen::Matrix3d(c.cal.R);
  d["b"] = Eigen::Vector3d(c.cal.b);
  d["Cinv"] = Eigen::Matrix3d(c.cal.Cinv);
  d["field_norm"] = c.cal.field_norm;
  d["method"] = c.method;
  d["unit"] = c.unit;
  d["sensors"] = c.sensors;
  d["noise_sigma"] = c.noise_sigma ? nb::cast(*c.noise_sigma) : nb::none();
  d["json"] = j.dump();
  return d;
}

/// What the Python layer knows of a fit, for the file: the figures of its Summary.
struct FitRecord {
  std::string method, field_norm_source, noise_sigma_source;
  std::optional<double> noise_sigma;
  int sensors = 1;
  std::uint64_t rows = 0, used = 0, rejected = 0;
  std::map<std::string, std::uint64_t> rejected_by_reason;
  std::optional<double> magnitude_rel_std, coverage, fit_condition;
};

/// Writes a calibration file as the program does: the same members by the same writer,
/// checked by the program's reader before anything is written, then written atomically (a
/// failure leaves any existing file as it was). `unit` must be one the program knows, or "".
void write_calibration_file(const std::string& path, const Eigen::Matrix3d& R,
                            const Eigen::Vector3d& b, const Eigen::Matrix3d& Cinv,
                            double field_norm, const std::string& unit, const FitRecord& fit) {
  namespace tool = magarray::tool;
  if (!unit.empty() && !tool::gauss_per_unit(unit))
    throw nb::value_error(("unit: " + tool::quote(unit) +
                           " is not a known magnetic unit; accepted: " + tool::known_units() +
                           " (or None)")
                              .c_str());
  tool::CalibrationFile c;
  c.method = fit.method;
  c.unit = unit;
  c.field_norm_source = fit.field_norm_source;
  c.cal = magarray::Calibration<double>{R, b, Cinv, field_norm};
  c.noise_sigma = fit.noise_sigma;
  c.noise_sigma_source = fit.noise_sigma_source;
  c.sensors = fit.sensors;
  c.rows = fit.rows;
  c.used = fit.used;
  c.rejected = fit.rejected;
  c.rejected_by_reason = fit.rejected_by_reason;
  if (fit.magnitude_rel_std && fit.coverage && fit.fit_condition) {
    tool::Quality q;
    q.magnitude_rel_std = *fit.magnitude_rel_std;
    q.direction_coverage = *fit.coverage;
    q.direction_bins = static_cast<int>(magarray::DirectionCoverage::bins);
    q.fit_condition = *fit.fit_condition;
    c.quality = q;
  }
  c.input = {{"program", "magarray (Python package)"}};
  try {
    const tool::Json j = tool::to_json(c);
    (void)tool::calibration_from_json(j, path);  // what the program would refuse, refused here
    tool::write_file_atomic(path, tool::pretty_json(j));
  } catch (const tool::InputError& e) {
    throw nb::value_error(e.what());
  } catch (const tool::SystemError& e) {
    throw_os_error(e.what());
  }
}

/// Writes a calibration file's JSON text (a loaded file, kept whole) after the program's
/// reader has checked it, atomically, indented as the program writes it.
void write_calibration_json(const std::string& path, const std::string& text) {
  namespace tool = magarray::tool;
  try {
    const tool::Json j = tool::Json::parse(text);
    const tool::CalibrationFile c = tool::calibration_from_json(j, path);
    if (!c.unit.empty() && !tool::gauss_per_unit(c.unit))
      throw nb::value_error(("unit: " + tool::quote(c.unit) +
                             " is not a known magnetic unit; accepted: " + tool::known_units() +
                             " (or None)")
                                .c_str());
    tool::write_file_atomic(path, tool::pretty_json(j));
  } catch (const tool::Json::exception& e) {
    throw nb::value_error((path + ": not JSON (" + e.what() + ")").c_str());
  } catch (const tool::InputError& e) {
    throw nb::value_error(e.what());
  } catch (const tool::SystemError& e) {
    throw_os_error(e.what());
  }
}

/// A streaming estimator of the library's contract (docs/design.md §8) held for Python:
/// add() takes a batch and feeds it sample by sample, in order, with the GIL released.
template <class E>
///
/// The GIL is released while a batch runs, so a mutex keeps another Python thread from using
/// the same estimator meanwhile (the library's estimators are not internally synchronized).
struct Stream {
  E est;
  mutable std::mutex lock;

  explicit Stream(const typename E::Options& o) : est(o) {}

  /// Every row in order; refused rows are counted by reason (rejections()), the state
  /// untouched by them. Returns the rows accepted.
  std::uint64_t add(const Samples& samples) {
    const double* data = samples.data();
    const std::size_t n = samples.shape(0);
    std::uint64_t accepted = 0;
    nb::gil_scoped_release release;
    const std::lock_guard<std::mutex> guard(lock);
    for (std::size_t k = 0; k < n; ++k)
      accepted += est.add(Eigen::Map<const Eigen::Vector3d>(data + 3 * k)) == magarray::Status::ok;
    return accepted;
  }

  nb::dict rejections() const {
    const magarray::Rejections r = locked([&] { return est.rejections(); });
    nb::dict d;
    d["non_finite"] = r.non_finite;
    d["out_of_range"] = r.out_of_range;
    d["outlier"] = r.outlier;
    return d;
  }

  /// solve(): the status, the counts, and the calibration with Cov(b̂) when ok; with
  /// `unit_determinant`, the calibration rescaled to det C̄⁻¹ = 1 (F unknown: the raw scale).
  nb::dict solve(bool unit_determinant) const {
    typename E::Summary s;
    (void)locked([&] { return est.solve(s); });
    if (s.status == magarray::Status::ok && unit_determinant) {
      magarray::Calibration<double> c;
      s.status = s.calibration.with_unit_determinant(c);
      s.calibration = c;
    }
    nb::dict d;
    d["status"] = s.status;
    d["count"] = s.count;
    d["least_spread"] = s.excitation.least_spread();
    magarray::CalibrateSummary<double> counts;
    counts.rejections = s.rejections;
    std::map<std::string, std::uint64_t> by_reason;
    magarray::tool::count_rejections(counts, by_reason);  // as the program's file counts them
    d["rejected_by_reason"] = by_reason;
    if (s.status == magarray::Status::ok) {
      d["R"] = Eigen::Matrix3d(s.calibration.R);
      d["b"] = Eigen::Vector3d(s.calibration.b);
      d["Cinv"] = Eigen::Matrix3d(s.calibration.Cinv);
      d["field_norm"] = s.calibration.field_norm;
      d["covariance_b"] = Eigen::Matrix3d(s.covariance_b);
    }
    if constexpr (std::is_same_v<E, magarray::ConsistentEstimator<double>>) {
      d["noise_variance"] =
          s.status == magarray::Status::ok ? nb::cast(s.noise_variance) : nb::none();
    } else {
      d["lambda"] = s.lambda;
    }
    return d;
  }

  /// The whole state (options included), as the library's versioned, CRC-protected blob.
  nb::bytes save() const {
    std::vector<std::uint8_t> buf(E::state_bytes);
    const magarray::Status st = locked([&] { return est.save(buf.data(), buf.size()); });
    if (st != magarray::Status::ok) throw nb::value_error(magarray::to_string(st));
    return nb::bytes(reinterpret_cast<const char*>(buf.data()), buf.size());
  }

  /// restore(): a damaged or foreign blob is refused and leaves the estimator as it was.
  magarray::Status restore(const nb::bytes& blob) {
    // The buffer is read with the GIL held; the caller's reference keeps it alive.
    const auto* data = reinterpret_cast<const std::uint8_t*>(blob.c_str());
    const std::size_t size = blob.size();
    return locked([&] { return est.restore(data, size); });
  }

  std::uint64_t count() const {
    return locked([&] { return est.count(); });
  }
  void reset() {
    locked([&] {
      est.reset();
      return 0;
    });
  }

  /// f() with the estimator to itself (waits for a batch another thread is feeding).
  template <class F>
  auto locked(F&& f) const {
    nb::gil_scoped_release release;  // a waiting thread must not hold the GIL
    const std::lock_guard<std::mutex> guard(lock);
    return f();
  }
};

using ConsistentStream = Stream<magarray::ConsistentEstimator<double>>;
using AkfStream = Stream<magarray::AdaptiveKalmanFilter<double>>;

/// The consistent estimator's options: F (required by the estimator; the Python layer
/// passes the data's scale when F is unknown), σ per axis if known, the full scale.
ConsistentStream* new_consistent(double field_norm, std::optional<double> noise_sigma,
                                 double sensor_range) {
  magarray::ConsistentEstimator<double>::Options o;
  o.field_norm = field_norm;
  if (noise_sigma) o.noise_variance = *noise_sigma * *noise_sigma;
  o.sensor_range = sensor_range;
  if (const magarray::Status st = o.validate(); st != magarray::Status::ok)
    throw nb::value_error(("options refused: " + std::string(magarray::to_string(st))).c_str());
  return new ConsistentStream(o);
}

/// The AKF's options: F, the full scale, the innovation gate (σ of the normalized
/// innovation; 0: no gate), the forgetting factor (1: none).
AkfStream* new_akf(double field_norm, double sensor_range, double outlier_gate, double forgetting) {
  magarray::AdaptiveKalmanFilter<double>::Options o;
  o.field_norm = field_norm;
  o.sensor_range = sensor_range;
  o.outlier_gate = outlier_gate;
  o.forgetting = forgetting;
  if (const magarray::Status st = o.validate(); st != magarray::Status::ok)
    throw nb::value_error(("options refused: " + std::string(magarray::to_string(st))).c_str());
  return new AkfStream(o);
}

template <class T>
void bind_stream(nb::class_<T>& c) {
  c.def("add", &T::add, "samples"_a.noconvert(), "Feed float64 (N, 3) C-contiguous rows in order")
      .def("count", &T::count)
      .def("rejections", &T::rejections)
      .def("solve", &T::solve, "unit_determinant"_a)
      .def("save", &T::save)
      .def("restore", &T::restore, "blob"_a)
      .def("reset", &T::reset);
}

/// The Cramér–Rao bound of (vec R, b) (crlb.hpp, docs/design.md §5) for a sensor m̃ = C F u + b
/// + η seen from the body-frame field directions u (rows), with η ~ N(0, Σ): Σ = σ² I when
/// `noise_sigma` is given, else `noise_covariance`. None when the bound does not exist
/// (directions that do not determine the ellipsoid, a singular C, a bad σ or Σ).
std::optional<Eigen::Matrix<double, 12, 12>> crlb(const Eigen::Matrix3d& C, double field_norm,
                                                  std::optional<double> noise_sigma,
                                                  std::optional<Eigen::Matrix3d> noise_covariance,
                                                  const Samples& directions) {
  std::vector<Eigen::Vector3d> u(directions.shape(0));
  for (std::size_t k = 0; k < u.size(); ++k)
    u[k] = Eigen::Map<const Eigen::Vector3d>(directions.data() + 3 * k);
  if (!noise_sigma && !noise_covariance)
    throw nb::value_error("crlb: give noise_sigma or noise_covariance");
  std::optional<magarray::CalibrationCovariance<double>> c;
  {
    nb::gil_scoped_release release;
    c = noise_sigma ? magarray::crlb(C, field_norm, *noise_sigma, u)
                    : magarray::crlb(C, field_norm, *noise_covariance, u);
  }
  if (!c) return std::nullopt;
  return c->covariance;
}

}  // namespace magarray::python

NB_MODULE(_magarray, m) {
  using namespace magarray::python;
  m.doc() = "magarray's C++ core (use the magarray package, not this module)";
  m.attr("__version__") = MAGARRAY_VERSION_STRING;
  nb::enum_<magarray::Status>(m, "Status", "A library status (magarray/status.hpp)")
      .value("ok", magarray::Status::ok)
      .value("non_finite_sample", magarray::Status::non_finite_sample)
      .value("out_of_range", magarray::Status::out_of_range)
      .value("outlier", magarray::Status::outlier)
      .value("missing_sensor", magarray::Status::missing_sensor)
      .value("empty_epoch", magarray::Status::empty_epoch)
      .value("invalid_field_norm", magarray::Status::invalid_field_norm)
      .value("not_positive_definite", magarray::Status::not_positive_definite)
      .value("too_few_samples", magarray::Status::too_few_samples)
      .value("singular", magarray::Status::singular)
      .value("weak_excitation", magarray::Status::weak_excitation)
      .value("not_converged", magarray::Status::not_converged)
      .value("invalid_argument", magarray::Status::invalid_argument)
      .value("corrupt_state", magarray::Status::corrupt_state)
      .value("version_mismatch", magarray::Status::version_mismatch)
      .value("size_mismatch", magarray::Status::size_mismatch)
      .value("rough_motion", magarray::Status::rough_motion);
  m.def(
      "status_text", [](magarray::Status s) { return std::string(magarray::to_string(s)); }, "s"_a,
      "The library's message for a status");
  // noconvert: the Python layer hands over float64 C-contiguous arrays; anything else is a
  // bug there, refused here rather than copied silently.
  m.def("calibrate", &calibrate, "samples"_a.noconvert(), "method"_a, "field_norm"_a,
        "noise_sigma"_a, "sensor_range"_a,
        "magarray::calibrate() over float64 (N, 3) C-contiguous samples");
  m.def("calibrate_array", &calibrate_array, "samples"_a.noconvert(), "mounting"_a.noconvert(),
        "method"_a, "field_norm"_a, "noise_sigma"_a, "sensor_range"_a,
        "The unified model over float64 (N, S, 3) C-contiguous epochs of S sensors");
  nb::class_<FitRecord>(m, "FitRecord", "What a calibration file records of its fit")
      .def(nb::init<>())
      .def_rw("method", &FitRecord::method)
      .def_rw("field_norm_source", &FitRecord::field_norm_source)
      .def_rw("noise_sigma_source", &FitRecord::noise_sigma_source)
      .def_rw("noise_sigma", &FitRecord::noise_sigma)
      .def_rw("sensors", &FitRecord::sensors)
      .def_rw("rows", &FitRecord::rows)
      .def_rw("used", &FitRecord::used)
      .def_rw("rejected", &FitRecord::rejected)
      .def_rw("rejected_by_reason", &FitRecord::rejected_by_reason)
      .def_rw("magnitude_rel_std", &FitRecord::magnitude_rel_std)
      .def_rw("coverage", &FitRecord::coverage)
      .def_rw("fit_condition", &FitRecord::fit_condition);
  m.def("read_calibration", &read_calibration_file, "path"_a,
        "A calibration file, validated by the program's reader");
  m.def("write_calibration", &write_calibration_file, "path"_a, "R"_a, "b"_a, "Cinv"_a,
        "field_norm"_a, "unit"_a, "fit"_a, "A calibration file, as the program writes it");
  m.def("write_calibration_json", &write_calibration_json, "path"_a, "text"_a,
        "A calibration file's JSON text, checked by the program's reader, written atomically");
  {
    nb::class_<ConsistentStream> c(m, "ConsistentStream", "ConsistentEstimator<double>");
    bind_stream(c);
    c.def(
        "merge",
        [](ConsistentStream& a, const ConsistentStream& b) {
          if (&a == &b) {  // a merge with itself: of a copy, under one lock
            return a.locked([&] {
              const auto copy = a.est;
              return a.est.merge(copy);
            });
          }
          nb::gil_scoped_release release;
          const std::scoped_lock guard(a.lock, b.lock);
          return a.est.merge(b.est);
        },
        "other"_a);
    m.def("new_consistent", &new_consistent, "field_norm"_a, "noise_sigma"_a, "sensor_range"_a,
          nb::rv_policy::take_ownership);
  }
  {
    nb::class_<AkfStream> c(m, "AkfStream", "AdaptiveKalmanFilter<double>");
    bind_stream(c);
    m.def("new_akf", &new_akf, "field_norm"_a, "sensor_range"_a, "outlier_gate"_a, "forgetting"_a,
          nb::rv_policy::take_ownership);
  }
  m.def("simulate", &simulate, "scenario"_a, "sensors"_a, "samples"_a, "seed"_a, "noise_sigma"_a,
        "soft_iron_std"_a, "mounting_std_deg"_a, "tilt_amplitude_deg"_a, "field_norm"_a,
        "bias_std"_a, "rate_hz"_a, "The paper's scenario (sim/scenario.hpp)");
  m.def("crlb", &crlb, "C"_a, "field_norm"_a, "noise_sigma"_a, "noise_covariance"_a,
        "directions"_a.noconvert(), "The Cramér–Rao bound of (vec R, b) (crlb.hpp)");
  m.def("apply", &apply, "R"_a, "b"_a, "Cinv"_a, "field_norm"_a, "samples"_a.noconvert(),
        "Calibration::apply() over float64 (N, 3) C-contiguous samples");
}
