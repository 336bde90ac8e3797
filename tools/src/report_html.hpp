// The self-contained interactive page of `magarray report` (DIR/index.html): inline SVG and
// JavaScript, the data embedded once as JSON, nothing fetched.
#pragma once

#include "quality.hpp"

#include <magarray/types.hpp>

#include <Eigen/Core>

#include <cstddef>
#include <string>
#include <utility>
#include <vector>

namespace magarray::tool {

/// `s` as HTML text or an attribute value: & < > " ' become character references.
std::string html_escape(const std::string& s);

/// `s` as a JSON string literal that cannot end the <script> element it is embedded in:
/// < > & are written \u003c \u003e \u0026, control characters escaped, bytes that are not
/// UTF-8 replaced by U+FFFD.
std::string json_string(const std::string& s);

/// What the page shows. Text is plain (the page escapes it); numbers are written with
/// number_text(), non-finite ones as null.
struct HtmlReport {
  std::string log, calibration;  ///< file names as given; calibration empty: none given
  std::string method, unit;      ///< from the calibration file ("" without one)
  std::string note;              ///< a line under the title (how the directions were taken)
  /// The summary table: label, value, and a class for the value ("pass", "warn", "fail", "").
  struct Row {
    std::string label, value, level;
  };
  std::vector<Row> summary;
  bool calibrated = false;
  double field_norm = 0;                                ///< F (with a calibration)
  Eigen::Vector3d b = Eigen::Vector3d::Zero();          ///< the ellipsoid's centre
  Eigen::Matrix3d ellipsoid = Eigen::Matrix3d::Zero();  ///< L, L Lᵀ = F² R⁻¹: unit sphere → raw
  std::size_t samples = 0, stride = 1;    ///< samples used, every stride-th of them shown
  std::vector<double> t;                  ///< the shown samples' t (NaN: none), or empty
  std::vector<Eigen::Vector3d> raw, cal;  ///< the shown samples, raw and calibrated (cal: -c)
  CoverageMap coverage{};
  double coverage_share = 0;
  ResidualMap residual{};          ///< with a calibration
  std::vector<std::string> plots;  ///< the plot files beside the page, linked
};

/// The page: DIR/index.html.
std::string html_report(const HtmlReport& r);

}  // namespace magarray::tool
