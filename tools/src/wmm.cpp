// The World Magnetic Model's evaluator (NOAA's WMM technical report, 2025 edition, §1.2).
#include "wmm.hpp"

#include "errors.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <ctime>
#include <sstream>
#include <vector>

namespace magarray::tool {

extern const char kWmm2025Coefficients[];  // generated from data/wmm/WMM_2025.COF

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
// WGS84 and the model's reference radius (km).
constexpr double kA = 6378.137;
constexpr double kFlattening = 1.0 / 298.257223563;
constexpr double kE2 = kFlattening * (2.0 - kFlattening);
constexpr double kReferenceRadius = 6371.2;

struct Token {
  std::string text;
  std::size_t column = 0;  ///< 1-based
};

std::vector<Token> split(const std::string& line) {
  std::vector<Token> out;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t' || line[i] == '\r')) ++i;
    const std::size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t' && line[i] != '\r') ++i;
    if (i > start) out.push_back({line.substr(start, i - start), start + 1});
  }
  return out;
}

[[noreturn]] void bad(const std::string& origin, std::size_t line, std::size_t column,
                      const std::string& what) {
  throw InputError(origin + ":" + std::to_string(line) + ":" + std::to_string(column) + ": " +
                   what);
}

double number(const Token& t, const std::string& origin, std::size_t line) {
  double v = 0;
  const char* end = t.text.data() + t.text.size();
  const auto r = std::from_chars(t.text.data(), end, v);
  if (r.ec != std::errc() || r.ptr != end || !std::isfinite(v))
    bad(origin, line, t.column, "expected a number, found " + quote(t.text));
  return v;
}

int integer(const Token& t, const std::string& origin, std::size_t line, int lo, int hi,
            const char* what) {
  int v = 0;
  const char* end = t.text.data() + t.text.size();
  const auto r = std::from_chars(t.text.data(), end, v);
  if (r.ec != std::errc() || r.ptr != end)
    bad(origin, line, t.column, std::string("expected the ") + what + ", found " + quote(t.text));
  if (v < lo || v > hi)
    bad(origin, line, t.column,
        std::string(what) + " " + t.text + " out of range [" + std::to_string(lo) + ", " +
            std::to_string(hi) + "]");
  return v;
}

void require(bool ok, const std::string& what) {
  if (!ok) throw InputError(what);
}

}  // namespace

MagneticModel MagneticModel::parse(const std::string& text, const std::string& origin) {
  MagneticModel m;
  std::istringstream in(text);
  std::string line;
  std::size_t lineno = 0;
  bool header = false, closed = false;
  std::array<std::array<bool, max_degree + 1>, max_degree + 1> seen{};
  while (std::getline(in, line)) {
    ++lineno;
    const std::vector<Token> t = split(line);
    if (t.empty()) continue;
    const bool nines =
        t[0].text.size() >= 8 && t[0].text.find_first_not_of('9') == std::string::npos;
    if (closed && !nines) bad(origin, lineno, t[0].column, "text after the closing line of 9s");
    if (!header) {
      if (t.size() < 2) bad(origin, lineno, t[0].column, "expected the header: epoch and name");
      m.epoch_ = number(t[0], origin, lineno);
      if (!(m.epoch_ >= 1900 && m.epoch_ <= 2100))
        bad(origin, lineno, t[0].column, "epoch " + t[0].text + " out of range [1900, 2100]");
      m.name_ = t[1].text;
      header = true;
      continue;
    }
    if (nines) {  // NOAA's files close with two such lines
      closed = true;
      continue;
    }
    if (t.size() != 6)
      bad(origin, lineno, t.size() > 6 ? t[6].column : line.size() + 1,
          "expected 6 fields (n m g h dg dh), found " + std::to_string(t.size()));
    const int n = integer(t[0], origin, lineno, 1, max_degree, "degree n");
    const int k = integer(t[1], origin, lineno, 0, n, "order m");
    const auto ni = static_cast<std::size_t>(n), ki = static_cast<std::size_t>(k);
    if (seen[ni][ki])
      bad(origin, lineno, t[0].column, "(n, m) = (" + t[0].text + ", " + t[1].text + ") repeated");
    seen[ni][ki] = true;
    m.g_[ni][ki] = number(t[2], origin, lineno);
    m.h_[ni][ki] = number(t[3], origin, lineno);
    m.gdot_[ni][ki] = number(t[4], origin, lineno);
    m.hdot_[ni][ki] = number(t[5], origin, lineno);
    if (k == 0 && (m.h_[ni][ki] != 0 || m.hdot_[ni][ki] != 0))
      bad(origin, lineno, t[3].column, "h and dh must be 0 for order m = 0");
    if (n > m.degree_) m.degree_ = n;
  }
  if (!header) throw InputError(origin + ": no header line (epoch and name)");
  if (!closed) throw InputError(origin + ":" + std::to_string(lineno) + ": no closing line of 9s");
  if (m.degree_ == 0) throw InputError(origin + ": no coefficients");
  for (int n = 1; n <= m.degree_; ++n)
    for (int k = 0; k <= n; ++k)
      if (!seen[static_cast<std::size_t>(n)][static_cast<std::size_t>(k)])
        throw InputError(origin + ": coefficient (n, m) = (" + std::to_string(n) + ", " +
                         std::to_string(k) + ") missing");
  return m;
}

const MagneticModel& MagneticModel::wmm2025() {
  static const MagneticModel m = parse(kWmm2025Coefficients, "WMM_2025.COF");
  return m;
}

GeomagneticField MagneticModel::at(double latitude_deg, double longitude_deg, double height_m,
                                   double decimal_year) const {
  require(std::isfinite(latitude_deg) && latitude_deg >= -90 && latitude_deg <= 90,
          "latitude must be in [-90, 90] degrees");
  require(std::isfinite(longitude_deg) && longitude_deg >= -180 && longitude_deg <= 360,
          "longitude must be in [-180, 360] degrees");
  require(std::isfinite(height_m) && height_m >= -1000 && height_m <= 850000,
          "height must be in [-1 km, 850 km] above the WGS84 ellipsoid (the model's domain)");
  require(std::isfinite(decimal_year) && decimal_year >= epoch_ && decimal_year < valid_until(),
          name_ + " is valid from " + std::to_string(static_cast<int>(epoch_)) + "-01-01 to " +
              std::to_string(static_cast<int>(valid_until()) - 1) + "-12-31");
  // The poles: longitude, and so declination, is undefined there; a hair short of them the
  // east component's 1/cos φ' stays finite (every term of order m ≥ 1 carries cos^m φ').
  const double lat = std::max(-90.0 + 1e-9, std::min(90.0 - 1e-9, latitude_deg)) * kDeg;
  const double lon = longitude_deg * kDeg;
  const double hkm = height_m / 1000.0;
  // Geodetic (WGS84) to geocentric spherical coordinates.
  const double sl = std::sin(lat), cl = std::cos(lat);
  const double rc = kA / std::sqrt(1.0 - kE2 * sl * sl);
  const double p = (rc + hkm) * cl, zc = (rc * (1.0 - kE2) + hkm) * sl;
  const double r = std::sqrt(p * p + zc * zc);
  const double phi = std::asin(zc / r);  // geocentric latitude
  const double mu = std::sin(phi), s = std::cos(phi);
  // Gauss-normalized P[n][m](θ) and dP/dθ (θ the colatitude: cos θ = mu, sin θ = s), then
  // the Schmidt semi-normalization factors.
  Table P{}, dP{}, S{};
  P[0][0] = 1;
  S[0][0] = 1;
  for (std::size_t n = 1; n <= static_cast<std::size_t>(degree_); ++n) {
    for (std::size_t k = 0; k <= n; ++k) {
      if (k == n) {
        P[n][n] = s * P[n - 1][n - 1];
        dP[n][n] = s * dP[n - 1][n - 1] + mu * P[n - 1][n - 1];
      } else if (n == 1) {  // (1, 0)
        P[1][0] = mu;
        dP[1][0] = -s;
      } else {
        const double nn = static_cast<double>(n), kk = static_cast<double>(k);
        const double K =
            n - 2 >= k ? ((nn - 1) * (nn - 1) - kk * kk) / ((2 * nn - 1) * (2 * nn - 3)) : 0.0;
        P[n][k] = mu * P[n - 1][k] - K * P[n - 2][k];
        dP[n][k] = mu * dP[n - 1][k] - s * P[n - 1][k] - K * dP[n - 2][k];
      }
    }
    const double nn = static_cast<double>(n);
    S[n][0] = S[n - 1][0] * (2 * nn - 1) / nn;
    for (std::size_t k = 1; k <= n; ++k) {
      const double kk = static_cast<double>(k);
      S[n][k] = S[n][k - 1] * std::sqrt((nn - kk + 1) * (k == 1 ? 2.0 : 1.0) / (nn + kk));
    }
  }
  const double t = decimal_year - epoch_;
  // The sums for the main field (coefficients at t) and for the secular variation (ġ, ḣ).
  double X[2] = {0, 0}, Y[2] = {0, 0}, Z[2] = {0, 0};
  double ratio = kReferenceRadius / r, power = ratio * ratio;  // (a/r)^(n+2), from n = 0
  for (std::size_t n = 1; n <= static_cast<std::size_t>(degree_); ++n) {
    power *= ratio;
    const double nn = static_cast<double>(n);
    for (std::size_t k = 0; k <= n; ++k) {
      const double ck = std::cos(static_cast<double>(k) * lon),
                   sk = std::sin(static_cast<double>(k) * lon);
      const double Pn = S[n][k] * P[n][k], dPn = S[n][k] * dP[n][k];
      const double gs[2] = {g_[n][k] + t * gdot_[n][k], gdot_[n][k]};
      const double hs[2] = {h_[n][k] + t * hdot_[n][k], hdot_[n][k]};
      for (int i = 0; i < 2; ++i) {
        const double a = gs[i] * ck + hs[i] * sk;
        X[i] += power * a * dPn;  // −∂/∂φ' = ∂/∂θ
        Y[i] += power * static_cast<double>(k) * (gs[i] * sk - hs[i] * ck) * Pn;
        Z[i] -= power * (nn + 1) * a * Pn;
      }
    }
  }
  // Back to the geodetic frame: a rotation by φ' − φ about east.
  const double dphi = phi - lat, cd = std::cos(dphi), sd = std::sin(dphi);
  double x[2], y[2], z[2];
  for (int i = 0; i < 2; ++i) {
    x[i] = X[i] * cd - Z[i] * sd;
    y[i] = Y[i] / s;
    z[i] = X[i] * sd + Z[i] * cd;
  }
  GeomagneticField f;
  f.x = x[0];
  f.y = y[0];
  f.z = z[0];
  f.h = std::hypot(f.x, f.y);
  f.f = std::hypot(f.h, f.z);
  f.declination_deg = std::atan2(f.y, f.x) / kDeg;
  f.inclination_deg = std::atan2(f.z, f.h) / kDeg;
  f.dx = x[1];
  f.dy = y[1];
  f.dz = z[1];
  f.dh = (f.x * f.dx + f.y * f.dy) / f.h;
  f.df = (f.x * f.dx + f.y * f.dy + f.z * f.dz) / f.f;
  f.ddeclination_deg = (f.x * f.dy - f.y * f.dx) / (f.h * f.h) / kDeg;
  f.dinclination_deg = (f.h * f.dz - f.z * f.dh) / (f.f * f.f) / kDeg;
  return f;
}

double decimal_year(const std::string& text, const std::string& origin) {
  const auto digits = [&](std::size_t from, std::size_t n) {
    int v = 0;
    for (std::size_t i = from; i < from + n; ++i) {
      if (text[i] < '0' || text[i] > '9') return -1;
      v = 10 * v + (text[i] - '0');
    }
    return v;
  };
  const bool shape = text.size() == 10 && text[4] == '-' && text[7] == '-';
  const int y = shape ? digits(0, 4) : -1, mo = shape ? digits(5, 2) : -1,
            d = shape ? digits(8, 2) : -1;
  const auto leap = [](int year) { return (year % 4 == 0 && year % 100 != 0) || year % 400 == 0; };
  static constexpr int days[12] = {31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31};
  if (y < 1900 || y > 2100 || mo < 1 || mo > 12 || d < 1 ||
      d > days[mo - 1] + (mo == 2 && leap(y) ? 1 : 0))
    throw InputError(origin + ": " + quote(text) + " is not a date YYYY-MM-DD");
  int day_of_year = d;
  for (int i = 0; i < mo - 1; ++i) day_of_year += days[i] + (i == 1 && leap(y) ? 1 : 0);
  return y + (day_of_year - 1) / (leap(y) ? 366.0 : 365.0);
}

std::string today_utc() {
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  char buf[16];
  std::strftime(buf, sizeof buf, "%Y-%m-%d", &tm);
  return buf;
}

}  // namespace magarray::tool
