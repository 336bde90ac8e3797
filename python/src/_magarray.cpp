// The extension module magarray._magarray: the library's batch entry point and the
// calibration's map over numpy arrays, each batch one call into C++ (docs/python.md).
#include <magarray/calibrate.hpp>
#include <magarray/config.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/status.hpp>

#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>

#include <Eigen/Core>

#include <cstdint>
#include <optional>
#include <string>

namespace nb = nanobind;
using namespace nb::literals;

namespace {

/// Samples as the Python layer hands them on: float64, C-contiguous, N rows of x, y, z.
using Samples = nb::ndarray<const double, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;
using Output = nb::ndarray<nb::numpy, double, nb::shape<-1, 3>>;

magarray::Method method_of(const std::string& name) {
  if (name == "consistent") return magarray::Method::consistent;
  if (name == "ls") return magarray::Method::least_squares;
  if (name == "akf") return magarray::Method::akf;
  throw nb::value_error(("unknown method '" + name + "' (consistent, ls, akf)").c_str());
}

/// magarray::calibrate() over the rows of `samples`, with the program's options: the
/// defaults of CalibrateOptions, F (0: unknown), σ (per axis, raw units) if known, the
/// sensor's full scale (0: none). The GIL is released while it runs.
nb::dict calibrate(const Samples& samples, const std::string& method, double field_norm,
                   std::optional<double> noise_sigma, double sensor_range) {
  magarray::CalibrateOptions<double> o;
  o.method = method_of(method);
  o.field_norm = field_norm;
  if (noise_sigma) o.noise_variance = *noise_sigma * *noise_sigma;
  o.sensor_range = sensor_range;
  const double* data = samples.data();
  const std::size_t n = samples.shape(0);
  magarray::CalibrateSummary<double> s;
  {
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
  }
  nb::dict d;
  d["status"] = s.status;
  d["method"] = method;
  d["samples"] = s.samples;
  d["count"] = s.count;
  d["non_finite"] = s.rejections.non_finite;
  d["out_of_range"] = s.rejections.out_of_range;
  d["outlier"] = s.rejections.outlier;
  d["pinned"] = s.pinned;
  d["robust_outliers"] = s.robust_outliers;
  d["robust_sigma"] = s.robust ? nb::cast(s.robust_sigma) : nb::none();
  d["fit_field_norm"] = s.fit_field_norm;
  d["noise_sigma"] =
      s.noise_variance ? nb::cast(std::sqrt(std::max(0.0, *s.noise_variance))) : nb::none();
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

}  // namespace

NB_MODULE(_magarray, m) {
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
  m.def("apply", &apply, "R"_a, "b"_a, "Cinv"_a, "field_norm"_a, "samples"_a.noconvert(),
        "Calibration::apply() over float64 (N, 3) C-contiguous samples");
}
