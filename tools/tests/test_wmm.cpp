// The Earth field model: NOAA's published WMM2025 test values, the coefficient file's
// validation, the model's domain and the decimal-year convention.
#include "cli_util.hpp"
#include "errors.hpp"
#include "wmm.hpp"

#include <cmath>
#include <fstream>
#include <sstream>
#include <vector>

namespace magarray::tool::test {
namespace {

const std::string kData = MAGARRAY_DATA_DIR;

TEST(Wmm, HeaderAndDegree) {
  const MagneticModel& m = MagneticModel::wmm2025();
  EXPECT_EQ(m.name(), "WMM-2025");
  EXPECT_EQ(m.epoch(), 2025.0);
  EXPECT_EQ(m.valid_until(), 2030.0);
}

TEST(Wmm, MatchesNoaasTestValues) {
  // NOAA's 100 points (data/wmm/SOURCE.md): 2025.0 to 2029.5, heights 0 to 100 km, the whole
  // globe. The file prints the intensities and their rates to 1e-6 nT (nT/year), D and I to
  // 0.01 degree and their rates to 1e-6 degree/year. Y, Z and every rate agree to the printed
  // digits (1e-5 allows their rounding); X, and H and F through it, differ from NOAA's
  // printed values by up to 7e-4 nT (relative 2e-8, from the derivative of the Legendre
  // functions alone: Y and Z, which do not use it, agree): checked to 1e-3 nT, 2e-8 of F,
  // far below the model's own error of about 100 nT.
  std::ifstream in(kData + "/wmm/WMM2025_TEST_VALUES.txt");
  ASSERT_TRUE(in) << kData;
  const MagneticModel& m = MagneticModel::wmm2025();
  int points = 0;
  // The file's fields 5..18: D, I, H, X, Y, Z, F, dD, dI, dH, dX, dY, dZ, dF.
  const char* names[14] = {"D",  "I",  "H",  "X",  "Y",  "Z",  "F",
                           "dD", "dI", "dH", "dX", "dY", "dZ", "dF"};
  const double tolerance[14] = {0.005 + 1e-9, 0.005 + 1e-9, 1e-3, 1e-3, 1e-5, 1e-5, 1e-3,
                                1e-5,         1e-5,         1e-5, 1e-5, 1e-5, 1e-5, 1e-5};
  double worst[14] = {};
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ls(line);
    double v[18];
    for (double& x : v) ASSERT_TRUE(ls >> x) << line;
    const GeomagneticField f = m.at(v[2], v[3], v[1] * 1000.0, v[0]);
    const double got[14] = {f.declination_deg,  f.inclination_deg,  f.h,  f.x,  f.y,  f.z,  f.f,
                            f.ddeclination_deg, f.dinclination_deg, f.dh, f.dx, f.dy, f.dz, f.df};
    for (int i = 0; i < 14; ++i) {
      const double e = std::abs(got[i] - v[4 + i]);
      worst[i] = std::max(worst[i], e);
      EXPECT_LE(e, tolerance[i]) << line << "\n" << names[i] << " " << got[i];
    }
    ++points;
  }
  EXPECT_EQ(points, 100);
  std::printf("WMM2025 test values, %d points; worst |difference| per field:\n", points);
  for (int i = 0; i < 14; ++i) std::printf("  %s %.3g\n", names[i], worst[i]);
}

TEST(Wmm, DomainIsChecked) {
  const MagneticModel& m = MagneticModel::wmm2025();
  EXPECT_EQ(error_of([&] { (void)m.at(10, 20, 0, 2024.99); }),
            "WMM-2025 is valid from 2025-01-01 to 2029-12-31");
  EXPECT_EQ(error_of([&] { (void)m.at(10, 20, 0, 2030.0); }),
            "WMM-2025 is valid from 2025-01-01 to 2029-12-31");
  EXPECT_EQ(error_of([&] { (void)m.at(90.5, 20, 0, 2026); }),
            "latitude must be in [-90, 90] degrees");
  EXPECT_EQ(error_of([&] { (void)m.at(10, -181, 0, 2026); }),
            "longitude must be in [-180, 360] degrees");
  EXPECT_EQ(error_of([&] { (void)m.at(10, 20, 851e3, 2026); }),
            "height must be in [-1 km, 850 km] above the WGS84 ellipsoid (the model's domain)");
  EXPECT_EQ(error_of([&] { (void)m.at(std::nan(""), 20, 0, 2026); }),
            "latitude must be in [-90, 90] degrees");
  // The poles and the antimeridian: finite, continuous with their neighbourhood.
  for (const double lat : {90.0, -90.0}) {
    const GeomagneticField p = m.at(lat, 0, 0, 2026),
                           q = m.at(lat - std::copysign(1e-4, lat), 0, 0, 2026);
    EXPECT_TRUE(std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.declination_deg));
    EXPECT_NEAR(p.f, q.f, 1.0);
    EXPECT_NEAR(p.inclination_deg, q.inclination_deg, 1e-2);
  }
  const GeomagneticField a = m.at(-20, 180, 0, 2026), b = m.at(-20, -180, 0, 2026);
  EXPECT_NEAR(a.x, b.x, 1e-6);
  EXPECT_NEAR(a.y, b.y, 1e-6);
  const GeomagneticField e = m.at(-20, 300, 0, 2026), w = m.at(-20, -60, 0, 2026);
  EXPECT_NEAR(e.z, w.z, 1e-6);
}

TEST(Wmm, CoefficientFileIsValidated) {
  std::ifstream in(kData + "/wmm/WMM_2025.COF");
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string good = ss.str();
  ASSERT_FALSE(good.empty());
  EXPECT_EQ(error_of([&] { (void)MagneticModel::parse(good, "w.cof"); }), "");
  const auto edited = [&](const std::string& from, const std::string& to) {
    std::string t = good;
    const std::size_t at = t.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    t.replace(at, from.size(), to);
    return error_of([&] { (void)MagneticModel::parse(t, "w.cof"); });
  };
  // Line 2 is (1, 0): "  1  0  -29351.8       0.0       12.0        0.0".
  EXPECT_EQ(edited("-29351.8", "-29351.8x"), "w.cof:2:9: expected a number, found '-29351.8x'");
  EXPECT_EQ(edited("  1  1   -1410.8", "  1  0   -1410.8"), "w.cof:3:3: (n, m) = (1, 0) repeated");
  EXPECT_EQ(edited("  1  1   -1410.8", "  1  2   -1410.8"),
            "w.cof:3:6: order m 2 out of range [0, 1]");
  EXPECT_EQ(edited("  1  1   -1410.8", " 13  1   -1410.8"),
            "w.cof:3:2: degree n 13 out of range [1, 12]");
  EXPECT_EQ(edited("       0.0       12.0        0.0", "       1.0       12.0        0.0"),
            "w.cof:2:24: h and dh must be 0 for order m = 0");
  EXPECT_EQ(edited("  2  1    2951.1   -3133.6       -5.2      -27.7\n", ""),
            "w.cof: coefficient (n, m) = (2, 1) missing");
  EXPECT_EQ(edited("       12.0        0.0\n", "       12.0\n"),
            "w.cof:2:38: expected 6 fields (n m g h dg dh), found 5");
  EXPECT_EQ(edited("999999999999999999999999999999999999999999999999\n"
                   "999999999999999999999999999999999999999999999999\n",
                   ""),
            "w.cof:91: no closing line of 9s");
  EXPECT_EQ(error_of([&] { (void)MagneticModel::parse("", "w.cof"); }),
            "w.cof: no header line (epoch and name)");
  EXPECT_EQ(error_of([&] { (void)MagneticModel::parse("2025.0 WMM-2025\n999999999\n", "w.cof"); }),
            "w.cof: no coefficients");
  EXPECT_EQ(error_of([&] { (void)MagneticModel::parse("2225.0 WMM-2225\n", "w.cof"); }),
            "w.cof:1:1: epoch 2225.0 out of range [1900, 2100]");
}

TEST(Wmm, DecimalYearIsNoaasConvention) {
  EXPECT_EQ(decimal_year("2025-01-01", "--date"), 2025.0);
  EXPECT_EQ(decimal_year("2025-07-02", "--date"), 2025.0 + 182 / 365.0);
  EXPECT_EQ(decimal_year("2028-12-31", "--date"), 2028.0 + 365 / 366.0);  // a leap year
  EXPECT_EQ(decimal_year("2028-02-29", "--date"), 2028.0 + 59 / 366.0);
  for (const char* bad : {"2027-02-29", "2025-13-01", "2025-1-01", "2025/01/01", " 2025-01-1",
                          "2025-01-01x", "", "+025-01-01"})
    EXPECT_EQ(error_of([&] { (void)decimal_year(bad, "--date"); }),
              std::string("--date: '") + bad + "' is not a date YYYY-MM-DD")
        << bad;
  EXPECT_EQ(today_utc().size(), 10u);
  EXPECT_EQ(error_of([&] { (void)decimal_year(today_utc(), "today"); }), "");
}

}  // namespace
}  // namespace magarray::tool::test
