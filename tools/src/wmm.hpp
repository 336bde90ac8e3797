// The World Magnetic Model (WMM2025): the Earth's main field at a place and a date.
#pragma once

#include <array>
#include <string>

namespace magarray::tool {

/// The field the model gives at one place and time: geodetic north, east and down
/// components (nT), their magnitudes, and the angles (degrees).
struct GeomagneticField {
  double x = 0, y = 0, z = 0;  ///< north, east, down, nT
  double h = 0, f = 0;         ///< horizontal intensity and total intensity F, nT
  double declination_deg = 0;  ///< D, east of true north positive
  double inclination_deg = 0;  ///< I, the dip: positive below the horizontal
  /// Secular variation: the same quantities' rates, nT/year and degrees/year.
  double dx = 0, dy = 0, dz = 0, dh = 0, df = 0, ddeclination_deg = 0, dinclination_deg = 0;
};

/// A spherical-harmonic main-field model read from NOAA's coefficient file format (.COF):
/// a header "epoch name release-date", then one line "n m g h ġ ḣ" (nT, nT/year) per
/// degree n and order m, closed by a line of 9s. Evaluated as the WMM technical report
/// prescribes (docs/cli.md, "The Earth field model"): WGS84 geodetic to geocentric
/// coordinates, Schmidt semi-normalized associated Legendre functions, the field rotated
/// back to the geodetic frame.
class MagneticModel {
 public:
  static constexpr int max_degree = 12;

  /// Parses a coefficient file's text. InputError naming origin:line:column when it is not
  /// one (a missing or repeated (n, m), an order beyond the degree, a degree beyond 12, a
  /// number that does not parse, no closing line).
  static MagneticModel parse(const std::string& text, const std::string& origin);
  /// WMM2025, its coefficients built into the program (data/wmm/WMM_2025.COF).
  static const MagneticModel& wmm2025();

  const std::string& name() const { return name_; }
  double epoch() const { return epoch_; }
  /// The model is valid for [epoch, epoch + 5) (decimal years).
  double valid_until() const { return epoch_ + 5.0; }

  /// The field at geodetic latitude and longitude (degrees), height above the WGS84
  /// ellipsoid (metres) and decimal year. InputError when an argument is outside the model's
  /// domain: latitude [-90, 90], longitude [-180, 360], height [-1 km, 850 km], the date in
  /// [epoch, epoch + 5). At the poles, where declination is undefined, the latitude is taken
  /// 1e-9 degrees short of ±90.
  GeomagneticField at(double latitude_deg, double longitude_deg, double height_m,
                      double decimal_year) const;

 private:
  using Table = std::array<std::array<double, max_degree + 1>, max_degree + 1>;
  std::string name_;
  double epoch_ = 0;
  int degree_ = 0;
  Table g_{}, h_{}, gdot_{}, hdot_{};  ///< [n][m], nT and nT/year
};

/// A calendar date as a decimal year, NOAA's convention: year + (day of year − 1) / days in
/// the year (2025-01-01 is 2025.0). InputError unless text is a valid YYYY-MM-DD (origin names
/// the option in the message).
double decimal_year(const std::string& text, const std::string& origin);

/// Today's date (UTC) as YYYY-MM-DD.
std::string today_utc();

}  // namespace magarray::tool
