// Unit tests of the export math: ArduPilot's and PX4's corrections applied to the
// exported parameters reproduce Calibration::apply (what `magarray apply` writes) to 1e-6 of
// the field norm; the files say what each autopilot needs to know, and the warnings follow
// the autopilots' own checks.
#include "autopilot_formulas.hpp"
#include "export.hpp"
#include "json_io.hpp"

#include <magarray/sim/random.hpp>

#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include <cfloat>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

namespace magarray::tool {
namespace {

using test::ardupilot_as_its_source;
using test::ardupilot_custom_rotation_as_its_source;
using test::ardupilot_external_as_its_source;
using test::Px4Magnetometer;
using test::read_back;
using test::tab_fields;

Calibration<double> random_calibration(sim::NormalSampler& rng, double F) {
  // A magnetometer-like distortion: near-unit scale factors, modest cross terms.
  Eigen::Matrix3d C = Eigen::Matrix3d::Identity();
  for (int i = 0; i < 9; ++i) C(i / 3, i % 3) += 0.15 * rng();
  const Eigen::Matrix3d R = (C * C.transpose()).inverse();
  return *Calibration<double>::from_ellipsoid(R, Eigen::Vector3d(rng(), rng(), rng()) * 0.8 * F, F);
}

float f32(double v) { return static_cast<float>(v); }

TEST(Export, ArduPilotCorrectionReproducesApply) {
  sim::NormalSampler rng(21);
  for (int trial = 0; trial < 50; ++trial) {
    const double F = 0.5;  // gauss
    const Calibration<double> cal = random_calibration(rng, F);
    const double k = 1000.0;  // mG per G
    // COMPASS_SCALE 0 (F unknown: no scale factor) and 1 (F given) correct alike.
    const ArduPilotParams p = to_ardupilot(cal, k, trial % 2 == 1);
    // From the printed file, as ArduPilot loads it.
    const auto v = read_back(format_ardupilot(p, 1, "test"));
    ArduPilotParams q;
    q.ofs = {v.at("COMPASS_OFS_X"), v.at("COMPASS_OFS_Y"), v.at("COMPASS_OFS_Z")};
    q.dia = {v.at("COMPASS_DIA_X"), v.at("COMPASS_DIA_Y"), v.at("COMPASS_DIA_Z")};
    q.odi = {v.at("COMPASS_ODI_X"), v.at("COMPASS_ODI_Y"), v.at("COMPASS_ODI_Z")};
    q.scale = v.at("COMPASS_SCALE");
    for (int s = 0; s < 20; ++s) {
      const Eigen::Vector3d u = Eigen::Vector3d(rng(), rng(), rng()).normalized();
      const Eigen::Vector3d raw = cal.b + cal.Cinv.inverse() * (F * u);  // on the ellipsoid
      const Eigen::Vector3d m = cal.apply(raw);
      const Eigen::Vector3f ap = ardupilot_correct(q, (k * raw).cast<float>());
      EXPECT_LE((ap.cast<double>() / k - m).norm(), 1e-6 * F) << "trial " << trial;
      const Eigen::Vector3f src = ardupilot_as_its_source(v, "", (k * raw).cast<float>());
      EXPECT_LE((src.cast<double>() / k - m).norm(), 1e-6 * F) << "trial " << trial;
    }
  }
}

TEST(Export, Px4CorrectionReproducesApply) {
  sim::NormalSampler rng(22);
  for (int trial = 0; trial < 50; ++trial) {
    const double F = 50.0;  // µT
    const Calibration<double> cal = random_calibration(rng, F);
    const double g = 0.01;  // G per µT
    const auto v = read_back(format_px4(to_px4(cal, g), 2, "test"));
    // The QGroundControl file holds the very same values.
    EXPECT_EQ(read_back(format_qgc(to_px4(cal, g), 2, "test")), v) << "trial " << trial;
    Px4Params q;
    q.off = {v.at("CAL_MAG2_XOFF"), v.at("CAL_MAG2_YOFF"), v.at("CAL_MAG2_ZOFF")};
    q.scale = {v.at("CAL_MAG2_XSCALE"), v.at("CAL_MAG2_YSCALE"), v.at("CAL_MAG2_ZSCALE")};
    q.odiag = {v.at("CAL_MAG2_XODIAG"), v.at("CAL_MAG2_YODIAG"), v.at("CAL_MAG2_ZODIAG")};
    for (int s = 0; s < 20; ++s) {
      const Eigen::Vector3d u = Eigen::Vector3d(rng(), rng(), rng()).normalized();
      const Eigen::Vector3d raw = cal.b + cal.Cinv.inverse() * (F * u);
      const Eigen::Vector3d m = cal.apply(raw);
      const Eigen::Vector3f px = px4_correct(q, (g * raw).cast<float>());
      EXPECT_LE((px.cast<double>() / g - m).norm(), 1e-6 * F) << "trial " << trial;
    }
  }
}

TEST(Export, SignAndScaleConventions) {
  Calibration<double> cal;
  cal.Cinv << 1.1, 0.02, -0.03, 0.02, 0.9, 0.04, -0.03, 0.04, 1.0;
  cal.R = cal.Cinv.transpose() * cal.Cinv;
  cal.b = Eigen::Vector3d(0.1, -0.2, 0.3);  // gauss
  cal.field_norm = 0.5;
  const ArduPilotParams a = to_ardupilot(cal, 1000.0);
  // ArduPilot adds its offsets, in milligauss: OFS = −b.
  EXPECT_DOUBLE_EQ(a.ofs(0), -100.0);
  EXPECT_DOUBLE_EQ(a.ofs(1), 200.0);
  EXPECT_DOUBLE_EQ(a.dia(1), 0.9);
  EXPECT_DOUBLE_EQ(a.odi(0), 0.02);   // xy
  EXPECT_DOUBLE_EQ(a.odi(1), -0.03);  // xz
  EXPECT_DOUBLE_EQ(a.odi(2), 0.04);   // yz
  // PX4 subtracts its offsets, in gauss: OFF = +b.
  const Px4Params p = to_px4(cal, 1.0);
  EXPECT_DOUBLE_EQ(p.off(2), 0.3);
  EXPECT_DOUBLE_EQ(p.scale(0), 1.1);
  EXPECT_DOUBLE_EQ(p.odiag(2), 0.04);
  EXPECT_TRUE(symmetric_cinv(cal));
  cal.Cinv(0, 1) += 0.01;
  EXPECT_FALSE(symmetric_cinv(cal));
}

TEST(Export, FormatsAndUnits) {
  Calibration<double> cal;
  cal.Cinv = Eigen::Matrix3d::Identity();
  cal.R = Eigen::Matrix3d::Identity();
  cal.b = Eigen::Vector3d(1, 2, 3);
  cal.field_norm = 500;
  const std::string ap = format_ardupilot(to_ardupilot(cal, 1.0, true), 3, "line one\nline two");
  EXPECT_NE(ap.find("# line one\n# line two\n"), std::string::npos) << ap;
  EXPECT_NE(ap.find("COMPASS_OFS3_Y,-2\n"), std::string::npos) << ap;
  EXPECT_NE(ap.find("COMPASS_DIA3_Z,1\n"), std::string::npos) << ap;
  EXPECT_NE(ap.find("COMPASS_SCALE3,1\n"), std::string::npos) << ap;
  const std::string px = format_px4(to_px4(cal, 1e-3), 0, "c");
  EXPECT_NE(px.find("param set CAL_MAG0_ZOFF 0.003\n"), std::string::npos) << px;
  const std::string h = format_c_header(cal, "imu", "c");
  // Whole numbers too are float literals ("1f" is not C).
  EXPECT_NE(h.find("static const float imu_b[3] = {1.0f, 2.0f, 3.0f};"), std::string::npos) << h;
  EXPECT_NE(h.find("imu_field_norm = 500.0f;"), std::string::npos) << h;
  EXPECT_NE(h.find("static inline void imu_apply(const float raw[3], float out[3])"),
            std::string::npos)
      << h;
  EXPECT_NE(h.find("#ifndef IMU_CALIBRATION_H"), std::string::npos);
  EXPECT_EQ(*gauss_per_unit("mG"), 1e-3);
  EXPECT_EQ(*gauss_per_unit("uT"), 1e-2);
  EXPECT_EQ(*gauss_per_unit("G"), 1.0);
  EXPECT_EQ(*gauss_per_unit("nT"), 1e-5);
  EXPECT_FALSE(gauss_per_unit("counts"));
  EXPECT_EQ(float_text(0.1f), "0.100000001");  // 9 digits: a float reads back exactly
}

TEST(Export, WarningsForValuesTheAutopilotRefuses) {
  ArduPilotParams p;
  p.ofs = {2000, 0, 0};
  p.dia = {0.1, 1, 1};
  p.odi = {0, 1.5, 0};
  const auto w = ardupilot_warnings(p, 50.0, 2);
  ASSERT_EQ(w.size(), 4u);
  EXPECT_EQ(w[0],
            "the corrected field is 50 mG; ArduPilot's pre-arm check wants 185..875 mG (give "
            "--field-norm at calibrate time, or check the unit)");
  EXPECT_EQ(w[1],
            "|COMPASS_OFS2| = 2000 mG exceeds 1800, COMPASS_OFFS_MAX's default: ArduPilot's "
            "pre-arm check fails unless COMPASS_OFFS_MAX is raised");
  EXPECT_EQ(w[2],
            "COMPASS_DIA2_X = 0.1 is outside 0.2..5, what ArduPilot's own calibrator "
            "accepts");
  EXPECT_EQ(w[3], "COMPASS_ODI2_Y = 1.5 is outside -1..1, what ArduPilot's own calibrator accepts");
  Px4Params q;
  q.off = {0.001, 0, 0};
  q.scale = {1, 1, 1};
  q.odiag = {0, 0, 0};
  // The 0.01 rule, a tiny offset kept at 0 even after a reboot, the CAL_MAGn_ID note.
  EXPECT_EQ(px4_warnings(q).size(), 3u);
}

TEST(Export, ScaleIsOneOnlyWhenTheFieldNormIsAField) {
  // Where F came from, as the calibration file records it.
  EXPECT_TRUE(field_norm_known("given"));
  EXPECT_TRUE(field_norm_known("WMM-2025"));  // calibrate --location
  for (const char* s : {"unit determinant", "", "Given", "location?"})
    EXPECT_FALSE(field_norm_known(s)) << s;
  CalibrationFile c;
  c.method = "ls";
  c.unit = "mG";
  c.cal.Cinv << 1.1, 0.02, -0.03, 0.02, 0.9, 0.04, -0.03, 0.04, 1.0;
  c.cal.R = c.cal.Cinv.transpose() * c.cal.Cinv;
  c.cal.b = Eigen::Vector3d(10, -20, 30);
  c.cal.field_norm = 480;
  // The chain `magarray export --format ardupilot` runs on a file: read, k, to_ardupilot.
  const auto exported = [](const Json& j) {
    const CalibrationFile f = calibration_from_json(j, "c.json");
    const double k = 1000.0 * *gauss_per_unit(f.unit);
    return to_ardupilot(f.cal, k, field_norm_known(f.field_norm_source));
  };
  c.field_norm_source = "given";
  const ArduPilotParams given = exported(to_json(c));
  EXPECT_EQ(given.scale, 1.0);
  const std::string text = format_ardupilot(given, 1, "c");
  EXPECT_NE(text.find("\nCOMPASS_SCALE,1\n"), std::string::npos) << text;
  EXPECT_NE(text.find("# COMPASS_SCALE = 1: F is the field strength given at calibration time\n"),
            std::string::npos)
      << text;
  c.field_norm_source = "unit determinant";
  const ArduPilotParams raw_scale = exported(to_json(c));
  EXPECT_EQ(raw_scale.scale, 0.0);
  // A file written before the member existed: F's origin unknown, so not a known field.
  Json old = to_json(c);
  old.erase("field_norm_source");
  const ArduPilotParams unknown = exported(old);
  EXPECT_EQ(unknown.scale, 0.0);
  const std::string t3 = format_ardupilot(unknown, 3, "c");
  EXPECT_NE(t3.find("\nCOMPASS_SCALE3,0\n"), std::string::npos) << t3;
  EXPECT_NE(t3.find("# COMPASS_SCALE3 = 0: the calibration's field norm F is not a known field "
                    "strength (it keeps the raw scale; calibrate with --field-norm to give it), "
                    "and 0 tells ArduPilot to apply no scale factor\n"),
            std::string::npos)
      << t3;
  EXPECT_EQ(t3.find("= 1: F is"), std::string::npos) << t3;
  // 0 applies no scale factor (it does not zero the field); in range the scale multiplies,
  // beyond 1/1.5..1.5 ArduPilot ignores it.
  const Eigen::Vector3f r(100, -200, 300);
  ArduPilotParams s = unknown;
  const Eigen::Vector3f none = ardupilot_correct(s, r);
  s.scale = 1.0;
  EXPECT_EQ(ardupilot_correct(s, r), none);
  EXPECT_GT(none.norm(), 100.f);
  s.scale = 1.25;
  EXPECT_LE((ardupilot_correct(s, r) - 1.25f * none).norm(), 1e-4f * none.norm());
  for (double out_of_range : {0.66, 1.51, -1.0}) {
    s.scale = out_of_range;
    EXPECT_EQ(ardupilot_correct(s, r), none) << out_of_range;
  }
}

TEST(Export, ArduPilotWarningsFollowItsPreArmChecks) {
  ArduPilotParams p;
  p.dia = Eigen::Vector3d::Ones();
  p.odi = Eigen::Vector3d::Zero();
  const auto has = [](const std::vector<std::string>& w, const std::string& text) {
    for (const auto& s : w)
      if (s.find(text) != std::string::npos) return true;
    return false;
  };
  // The offsets' length counts, not each axis: 1100 per axis is 1905 mG long.
  p.ofs = {1100, 1100, -1100};
  EXPECT_TRUE(has(ardupilot_warnings(p, 500), "|COMPASS_OFS| = 1905.25589 mG exceeds 1800"));
  p.ofs = {1000, -1000, 1000};  // 1732 mG
  EXPECT_TRUE(ardupilot_warnings(p, 500).empty());
  p.ofs = {1800, 0, 0};  // the check fails above COMPASS_OFFS_MAX only
  EXPECT_TRUE(ardupilot_warnings(p, 500).empty());
  // AP_ARMING_COMPASS_MAGFIELD_MIN/MAX, inclusive.
  p.ofs.setZero();
  for (double ok : {185.0, 190.0, 500.0, 870.0, 875.0})
    EXPECT_TRUE(ardupilot_warnings(p, ok).empty()) << ok;
  for (double bad : {184.9, 150.0, 875.1, 940.0, 0.0})
    EXPECT_TRUE(has(ardupilot_warnings(p, bad), "ArduPilot's pre-arm check wants 185..875 mG"))
        << bad;
  // The field the check sees is k F in milligauss, k = 1000 x gauss per data unit: 50 uT is
  // 500 mG, 50 mG is too weak.
  Calibration<double> cal;
  cal.Cinv = cal.R = Eigen::Matrix3d::Identity();
  cal.b = Eigen::Vector3d(1, 2, 3);
  cal.field_norm = 50;
  for (const auto& [unit, warns] : {std::pair{"uT", false}, std::pair{"mG", true}}) {
    const double k = 1000.0 * *gauss_per_unit(unit);
    EXPECT_EQ(has(ardupilot_warnings(to_ardupilot(cal, k), k * cal.field_norm), "pre-arm"), warns)
        << unit;
  }
}

TEST(Export, ArduPilotFileNamesTheDevIdSlotItWrites) {
  const ArduPilotParams p{Eigen::Vector3d(1, 2, 3), Eigen::Vector3d::Ones(),
                          Eigen::Vector3d::Zero(), 1.0};
  const std::string slots =
      "# ArduPilot's calibration slots: COMPASS_OFS_*, DIA_*, ODI_*, SCALE belong to the compass "
      "whose id is COMPASS_DEV_ID; OFS2_* ... SCALE2 to COMPASS_DEV_ID2; OFS3_* ... SCALE3 to "
      "COMPASS_DEV_ID3 (slot order, not the COMPASS_PRIOn_ID order)\n";
  const std::string one = format_ardupilot(p, 1, "c");
  EXPECT_NE(one.find(slots), std::string::npos) << one;
  EXPECT_NE(one.find("# This file writes slot 1 (--instance 1): COMPASS_OFS_*, COMPASS_DIA_*, "
                     "COMPASS_ODI_*, COMPASS_SCALE, for the compass whose id is COMPASS_DEV_ID\n"),
            std::string::npos)
      << one;
  const std::string two = format_ardupilot(p, 2, "c");
  EXPECT_NE(two.find(slots), std::string::npos) << two;
  EXPECT_NE(two.find("# This file writes slot 2 (--instance 2): COMPASS_OFS2_*, COMPASS_DIA2_*, "
                     "COMPASS_ODI2_*, COMPASS_SCALE2, for the compass whose id is "
                     "COMPASS_DEV_ID2\n"),
            std::string::npos)
      << two;
  // The notes are comments: the parameters are still exactly slot 2's.
  const auto v = read_back(two);
  ASSERT_EQ(v.size(), 10u) << two;
  for (const auto& [name, value] : v) EXPECT_NE(name.find('2'), std::string::npos) << name;
}

TEST(Export, QgcParamsFileAsQGroundControlReadsIt) {
  Px4Params p;
  p.off = {0.125, -0.25, 1.5e-5};
  p.scale = {1.1, 0.9, 1.0};
  p.odiag = {0.02, -0.03, 0.04};
  const std::string text = format_qgc(p, 2, "magarray ls calibration\nPX4: corrected = ...");
  // QGroundControl's header (ParameterManager::writeParametersToStream), our comments in it.
  EXPECT_EQ(text.rfind("# Onboard parameters for Vehicle 1\n#\n# Stack: PX4 Pro\n"
                       "# magarray ls calibration\n# PX4: corrected = ...\n",
                       0),
            0u)
      << text;
  const std::string columns = "#\n# Vehicle-Id Component-Id Name Value Type\n";
  ASSERT_NE(text.find(columns), std::string::npos) << text;
  EXPECT_NE(text.find("# QGroundControl loads this file only into the vehicle whose MAV_SYS_ID "
                      "is 1 (the first column)\n"),
            std::string::npos)
      << text;
  // readParametersFromStream: every line not starting with '#' is vehicle id, component id,
  // name, value, MAV_PARAM_TYPE (9: REAL32), tab-separated; nothing else is in the file.
  const auto values = px4_values(p, 2);
  std::istringstream in(text.substr(text.find(columns) + columns.size()));
  std::size_t i = 0;
  for (std::string l; std::getline(in, l); ++i) {
    ASSERT_LT(i, values.size()) << l;
    const auto f = tab_fields(l);
    ASSERT_EQ(f.size(), 5u) << l;
    EXPECT_EQ(f[0], "1");
    EXPECT_EQ(f[1], "1");
    EXPECT_EQ(f[2], values[i].name);
    EXPECT_EQ(std::stof(f[3]), static_cast<float>(values[i].value)) << l;
    EXPECT_EQ(f[4], "9");
  }
  EXPECT_EQ(i, 9u);
  EXPECT_EQ(values[0].name, "CAL_MAG2_XOFF");
  EXPECT_NE(text.find("1\t1\tCAL_MAG2_ZOFF\t1.5e-05\t9\n"), std::string::npos) << text;
  // For another vehicle: its MAV_SYS_ID in the header, the note and every line's first field.
  const std::string other = format_qgc(p, 2, "c", 42);
  EXPECT_EQ(other.rfind("# Onboard parameters for Vehicle 42\n", 0), 0u) << other;
  EXPECT_NE(other.find("whose MAV_SYS_ID is 42 (the first column)"), std::string::npos) << other;
  std::istringstream lines(other.substr(other.find(columns) + columns.size()));
  std::size_t n = 0;
  for (std::string l; std::getline(lines, l); ++n) {
    const auto f = tab_fields(l);
    ASSERT_EQ(f.size(), 5u) << l;
    EXPECT_EQ(f[0], "42") << l;
    EXPECT_EQ(f[1], "1") << l;
  }
  EXPECT_EQ(n, 9u);
  EXPECT_EQ(text.find('\r'), std::string::npos);
  for (char c : text) {
    const auto u = static_cast<unsigned char>(c);
    EXPECT_TRUE(c == '\n' || c == '\t' || (u >= 0x20 && u < 0x7f)) << int(u);
  }
}

TEST(Export, Px4WarnsThatSmallChangesAreIgnoredAndAsksForAReboot) {
  const std::string rule =
      "PX4 ignores a change to CAL_MAG1_{X,Y,Z}OFF, CAL_MAG1_{X,Y,Z}SCALE or "
      "CAL_MAG1_{X,Y,Z}ODIAG whose norm is 0.01 or less relative to the value in use, not only "
      "near the reset values; reboot after loading these so that every value is taken";
  const std::string id =
      "PX4 applies CAL_MAG1_* only to the sensor whose device id is CAL_MAG1_ID; "
      "set it too";
  Px4Params p;
  p.off = {0.3, -0.1, 0.2};
  p.scale = {1.2, 0.9, 1.05};
  p.odiag = {0.05, -0.02, 0.03};
  // Said for every export: the vehicle's values in use are not known here.
  EXPECT_EQ(px4_warnings(p, 1), (std::vector<std::string>{rule, id}));
  // Values within 0.01 of the reset values stay at them even after a reboot: named.
  struct Case {
    Eigen::Vector3d off, scale, odiag;
    std::vector<std::string> extra;
  };
  const std::vector<Case> cases{
      {{0.006, 0, -0.007},
       p.scale,
       p.odiag,
       {"even after a reboot PX4 keeps offset 0: |CAL_MAG1_{X,Y,Z}OFF| = 0.00921954446 is "
        "0.01 or less"}},
      {p.off,
       {1.005, 0.995, 1},
       p.odiag,
       {"even after a reboot PX4 keeps scale 1: |CAL_MAG1_{X,Y,Z}SCALE - 1| = 0.00707106781 is "
        "0.01 or less"}},
      {p.off,
       p.scale,
       {0, 0.004, 0},
       {"even after a reboot PX4 keeps off-diagonals 0: |CAL_MAG1_{X,Y,Z}ODIAG| = 0.004 is 0.01 "
        "or less"}},
      {p.off,
       {1.2, -0.9, 1.05},
       p.odiag,
       {"PX4 refuses CAL_MAG1_{X,Y,Z}SCALE unless all three are positive; the scale in use "
        "stays"}},
      {Eigen::Vector3d::Zero(), Eigen::Vector3d::Ones(), Eigen::Vector3d::Zero(), {}},
  };
  for (const auto& c : cases) {
    const Px4Params q{c.off, c.scale, c.odiag};
    std::vector<std::string> expect{rule};
    expect.insert(expect.end(), c.extra.begin(), c.extra.end());
    expect.push_back(id);
    EXPECT_EQ(px4_warnings(q, 1), expect) << c.off.transpose() << " / " << c.scale.transpose();
    // The warnings agree with PX4's loading after a boot: a value it leaves at the reset
    // value (or refuses) is named, one it takes is not.
    Px4Magnetometer mag;
    mag.load(read_back(format_px4(q, 1, "")), 1);
    const bool off_kept = mag.offset.isZero(0) && !c.off.isZero(0);
    const bool scale_kept =
        mag.scale.diagonal() == Eigen::Vector3f::Ones() && c.scale != Eigen::Vector3d::Ones();
    const bool odiag_kept =
        Eigen::Vector3f(mag.scale(0, 1), mag.scale(0, 2), mag.scale(1, 2)).isZero(0) &&
        !c.odiag.isZero(0);
    EXPECT_EQ(off_kept + scale_kept + odiag_kept, static_cast<int>(c.extra.size()))
        << c.off.transpose() << " / " << c.scale.transpose();
  }
}

TEST(Export, KnownRotationSoftIronThroughBothAutopilots) {
  // Soft iron with principal axes turned 35 degrees about (1, 2, -0.5): C = Q D Qᵀ. The
  // symmetric-root gauge recovers it exactly, Cinv = Q D⁻¹ Qᵀ, with large off-diagonals.
  const Eigen::Matrix3d Q =
      Eigen::AngleAxisd(35.0 * std::acos(-1.0) / 180.0, Eigen::Vector3d(1, 2, -0.5).normalized())
          .toRotationMatrix();
  const Eigen::Vector3d d(1.3, 0.75, 1.1);
  const Eigen::Matrix3d C = Q * d.asDiagonal() * Q.transpose();
  const Eigen::Matrix3d Cinv_expected = Q * d.cwiseInverse().asDiagonal() * Q.transpose();
  const Eigen::Vector3d b(120, -340, 75);  // mG
  const double F = 480;                    // mG, given at calibration time
  const auto made = Calibration<double>::from_ellipsoid((C * C.transpose()).inverse(), b, F);
  ASSERT_TRUE(made);
  const Calibration<double>& cal = *made;
  EXPECT_LE((cal.Cinv - Cinv_expected).norm(), 1e-12);
  for (const auto& [r, c] : {std::pair{0, 1}, std::pair{0, 2}, std::pair{1, 2}})
    EXPECT_GT(std::abs(Cinv_expected(r, c)), 0.05) << r << c;
  // The files, read back as each autopilot stores them (unit mG: k = 1 mG, g = 1e-3 G).
  const ArduPilotParams ap = to_ardupilot(cal, 1.0, true);
  const auto a = read_back(format_ardupilot(ap, 2, "rotated"));
  const Px4Params px = to_px4(cal, 1e-3);
  const auto nsh = read_back(format_px4(px, 1, "rotated"));
  const auto qgc = read_back(format_qgc(px, 1, "rotated"));
  EXPECT_EQ(qgc, nsh);
  const char* const ax = "XYZ";
  for (int i = 0; i < 3; ++i) {
    const std::string x(1, ax[i]);
    EXPECT_FLOAT_EQ(f32(a.at("COMPASS_OFS2_" + x)), f32(-b(i)));
    EXPECT_FLOAT_EQ(f32(a.at("COMPASS_DIA2_" + x)), f32(Cinv_expected(i, i)));
    EXPECT_FLOAT_EQ(f32(nsh.at("CAL_MAG1_" + x + "OFF")), f32(1e-3 * b(i)));
    EXPECT_FLOAT_EQ(f32(nsh.at("CAL_MAG1_" + x + "SCALE")), f32(Cinv_expected(i, i)));
  }
  EXPECT_FLOAT_EQ(f32(a.at("COMPASS_ODI2_X")), f32(Cinv_expected(0, 1)));
  EXPECT_FLOAT_EQ(f32(a.at("COMPASS_ODI2_Y")), f32(Cinv_expected(0, 2)));
  EXPECT_FLOAT_EQ(f32(a.at("COMPASS_ODI2_Z")), f32(Cinv_expected(1, 2)));
  EXPECT_FLOAT_EQ(f32(nsh.at("CAL_MAG1_XODIAG")), f32(Cinv_expected(0, 1)));
  EXPECT_FLOAT_EQ(f32(nsh.at("CAL_MAG1_YODIAG")), f32(Cinv_expected(0, 2)));
  EXPECT_FLOAT_EQ(f32(nsh.at("CAL_MAG1_ZODIAG")), f32(Cinv_expected(1, 2)));
  EXPECT_EQ(a.at("COMPASS_SCALE2"), 1.0);
  EXPECT_TRUE(ardupilot_warnings(ap, F, 2).empty());
  EXPECT_EQ(px4_warnings(px, 1).size(), 2u);  // the 0.01 rule and CAL_MAG1_ID only
  Px4Magnetometer mag;
  mag.load(nsh, 1);
  // Each sample of a known field h: raw = C h + b. apply() gives h back; so must the autopilots.
  sim::NormalSampler rng(31);
  double worst_ap = 0, worst_px = 0;
  for (int s = 0; s < 500; ++s) {
    const Eigen::Vector3d h = F * Eigen::Vector3d(rng(), rng(), rng()).normalized();
    const Eigen::Vector3d raw = C * h + b;
    const Eigen::Vector3d m = cal.apply(raw);
    ASSERT_LE((m - h).norm(), 1e-9 * F);
    const Eigen::Vector3f in_ap = ardupilot_as_its_source(a, "2", raw.cast<float>());
    const Eigen::Vector3f in_px = mag.correct((1e-3 * raw).cast<float>());
    worst_ap = std::max(worst_ap, (in_ap.cast<double>() - m).norm() / F);
    worst_px = std::max(worst_px, (1e3 * in_px.cast<double>() - m).norm() / F);
    // export.hpp's own models of the two corrections agree.
    EXPECT_LE((ardupilot_correct(ap, raw.cast<float>()) - in_ap).norm(), 1e-6 * F);
    EXPECT_LE((1e3f * (px4_correct(px, (1e-3 * raw).cast<float>()) - in_px)).norm(), 1e-6 * F);
  }
  EXPECT_LE(worst_ap, 1e-6);
  EXPECT_LE(worst_px, 1e-6);
  std::printf("known rotation, worst |autopilot - apply| / F: ardupilot %.2e, px4 %.2e\n", worst_ap,
              worst_px);
}

TEST(Export, CommentTextIsOnePrintableLineThatCannotEndAComment) {
  EXPECT_EQ(comment_text("consistent"), "consistent");
  EXPECT_EQ(comment_text("/data/run 1/calib.json"), "/data/run 1/calib.json");
  EXPECT_EQ(comment_text("x */ int evil = 42; /*"), "x * / int evil = 42; / *");
  EXPECT_EQ(comment_text("a\nb\r\nc\td"), "a?b??c?d");
  EXPECT_EQ(comment_text("C:\\logs\\a.json"), "C:/logs/a.json");
  // A backslash that would become '/' after a '*' cannot close the comment either.
  EXPECT_EQ(comment_text("*\\"), "* /");
  EXPECT_EQ(comment_text("/*/"), "/ * /");
  EXPECT_EQ(comment_text("\xc2\xb5T\x01"), "??T?");
  EXPECT_EQ(comment_text(std::string(300, 'a'), 8), "aaaaaaaa...");
  // The formats clean every comment line too, whoever calls them.
  const std::string ap =
      format_ardupilot(ArduPilotParams{Eigen::Vector3d::Zero(), Eigen::Vector3d::Ones(),
                                       Eigen::Vector3d::Zero(), 1.0},
                       1, "one\rCOMPASS_OFS_X,999\ntwo */");
  EXPECT_EQ(ap.substr(0, ap.find("# ArduPilot's calibration slots")),
            "# one?COMPASS_OFS_X,999\n# two * /\n");
  EXPECT_NE(ap.find("\nCOMPASS_OFS_X,0\n"), std::string::npos) << ap;
  Calibration<double> cal;
  cal.Cinv = cal.R = Eigen::Matrix3d::Identity();
  cal.b = Eigen::Vector3d::Zero();
  cal.field_norm = 1;
  const std::string h = format_c_header(cal, "m", "x */ int evil; /*");
  EXPECT_EQ(h.substr(0, h.find('\n', 3)), "/*\n * x * / int evil; / *");
}

TEST(Export, FloatProblemAtTheEdgesOfTheFloatRange) {
  const double fmax = std::numeric_limits<float>::max(), fmin = std::numeric_limits<float>::min();
  for (double ok : {0.0, -0.0, 1.0, -490.5, fmax, -fmax, fmin, -fmin, 1e-30, 3.4e38})
    EXPECT_EQ(float_problem(ok), "") << ok;
  EXPECT_EQ(float_problem(1e39), "is outside the range of a float (|x| <= 3.40282347e+38)");
  EXPECT_EQ(float_problem(-3.5e38), "is outside the range of a float (|x| <= 3.40282347e+38)");
  EXPECT_EQ(float_problem(std::numeric_limits<double>::infinity()),
            "is outside the range of a float (|x| <= 3.40282347e+38)");
  EXPECT_NE(float_problem(std::numeric_limits<double>::quiet_NaN()), "");
  EXPECT_EQ(float_problem(1e-300),
            "is below the smallest normal float (1.17549435e-38): it would be stored as 0");
  EXPECT_EQ(float_problem(-1e-40),
            "is below the smallest normal float (1.17549435e-38): it would be stored as a "
            "denormal");
  // Named by the exported name and the calibration member it comes from.
  ArduPilotParams p{Eigen::Vector3d(0, 0, -2e39), Eigen::Vector3d::Ones(), Eigen::Vector3d::Zero(),
                    1.0};
  EXPECT_EQ(unrepresentable_value(ardupilot_values(p, 2)),
            "/b/2: COMPASS_OFS2_Z = -2e+39 is outside the range of a float (|x| <= "
            "3.40282347e+38)");
  p.ofs.setZero();
  EXPECT_EQ(unrepresentable_value(ardupilot_values(p, 1)), "");
  Calibration<double> cal;
  cal.Cinv = cal.R = Eigen::Matrix3d::Identity();
  cal.Cinv(2, 1) = 1e-45;
  cal.b = Eigen::Vector3d::Zero();
  cal.field_norm = 1;
  EXPECT_EQ(unrepresentable_value(c_header_values(cal, "imu")),
            "/Cinv/2/1: imu_cinv[2][1] = 1e-45 is below the smallest normal "
            "float (1.17549435e-38): it would be stored as a denormal");
  const auto px = px4_values(to_px4(cal, 1.0), 3);
  ASSERT_EQ(px.size(), 9u);
  EXPECT_EQ(px[8].name, "CAL_MAG3_ZODIAG");
  EXPECT_EQ(px[8].member, "/Cinv/1/2");
}

// ---- the alignment ---------------------------------------------------------

constexpr double pi = 3.14159265358979323846;

Eigen::Matrix3d turn_deg(double angle, const Eigen::Vector3d& axis) {
  return Eigen::AngleAxisd(angle * pi / 180, axis.normalized()).toRotationMatrix();
}
/// Rz(yaw) Ry(pitch) Rx(roll), degrees, from Eigen's turns about the axes.
Eigen::Matrix3d euler321(double roll, double pitch, double yaw) {
  return turn_deg(yaw, Eigen::Vector3d::UnitZ()) * turn_deg(pitch, Eigen::Vector3d::UnitY()) *
         turn_deg(roll, Eigen::Vector3d::UnitX());
}
/// The angles as the .param file holds them: printed, read back as floats.
std::map<std::string, double> as_parameters(const ArduPilotRotation& r) {
  return read_back("CUSTOM_ROT1_ROLL," + float_text(r.roll) + "\nCUSTOM_ROT1_PITCH," +
                   float_text(r.pitch) + "\nCUSTOM_ROT1_YAW," + float_text(r.yaw) + "\n");
}

TEST(Export, EulerAnglesOfARotationGiveItBackAlsoAtGimbalLock) {
  // Signs and order: a turn about z alone is yaw, about y pitch, about x roll.
  const ArduPilotRotation y = ardupilot_rotation(turn_deg(10, Eigen::Vector3d::UnitZ()));
  EXPECT_NEAR(y.yaw, 10, 1e-12);
  EXPECT_NEAR(y.pitch, 0, 1e-12);
  EXPECT_NEAR(y.roll, 0, 1e-12);
  const ArduPilotRotation e = ardupilot_rotation(euler321(-20, 30, 140));
  EXPECT_NEAR(e.roll, -20, 1e-12);
  EXPECT_NEAR(e.pitch, 30, 1e-12);
  EXPECT_NEAR(e.yaw, 140, 1e-12);
  sim::NormalSampler rng(41);
  std::vector<Eigen::Matrix3d> rotations;
  for (int i = 0; i < 300; ++i)
    rotations.push_back(turn_deg(180 * std::abs(std::sin(rng())), {rng(), rng(), rng()}));
  // At and near pitch = +-90 deg roll and yaw are not each defined; only the rotation is. A
  // rotation from an estimate carries rounding in every entry: a turn of 1e-15 rad after it.
  for (double pitch : {90.0, -90.0, 90 - 1e-12, 90 - 1e-9, -90 + 1e-7, 90 - 1e-5, 89.99, -89.9})
    for (int i = 0; i < 20; ++i)
      rotations.push_back(euler321(170 * std::sin(rng()), pitch, 170 * std::sin(rng())) *
                          turn_deg(180 / pi * 1e-15 * (i % 4), {rng(), rng(), rng()}));
  // Exactly at gimbal lock: the first column and the last row hold nothing but the +-1.
  Eigen::Matrix3d up, down;
  up << 0, 0, 1, 0, 1, 0, -1, 0, 0;  // Ry(90) to the last bit
  down = up.transpose();
  for (int i = 0; i < 10; ++i) {
    rotations.push_back(turn_deg(170 * std::sin(rng()), Eigen::Vector3d::UnitZ()) * up *
                        turn_deg(170 * std::sin(rng()), Eigen::Vector3d::UnitX()));
    rotations.push_back(turn_deg(170 * std::sin(rng()), Eigen::Vector3d::UnitZ()) * down *
                        turn_deg(170 * std::sin(rng()), Eigen::Vector3d::UnitX()));
  }
  rotations.push_back(Eigen::Matrix3d::Identity());
  rotations.push_back(turn_deg(180, {0, 0, 1}));
  rotations.push_back(turn_deg(180, {1, 1, 0}));
  double worst = 0, worst_float = 0;
  for (const Eigen::Matrix3d& Q : rotations) {
    const ArduPilotRotation r = ardupilot_rotation(Q);
    EXPECT_LE(std::abs(r.roll), 180.0);
    EXPECT_LE(std::abs(r.pitch), 90.0);
    EXPECT_LE(std::abs(r.yaw), 180.0);
    worst = std::max(worst, (rotation_matrix(r) - Q).norm());
    // As ArduPilot builds it from the float parameters.
    const Eigen::Matrix3f in_ap = ardupilot_custom_rotation_as_its_source(as_parameters(r), 1);
    worst_float = std::max(worst_float, (in_ap.cast<double>() - Q).norm());
    EXPECT_NEAR(rotation_angle_deg(Q), Eigen::AngleAxisd(Q).angle() * 180 / pi, 1e-6);
  }
  EXPECT_LE(worst, 1e-12);
  EXPECT_LE(worst_float, 1e-6);
  std::printf("Euler 321 round trip, worst |Q' - Q|: double %.2e, ArduPilot's float %.2e\n", worst,
              worst_float);
  EXPECT_NEAR(rotation_angle_deg(turn_deg(1e-6, {1, 2, 3})), 1e-6, 1e-15);
}

TEST(Export, ArduPilotWithTheAlignmentReproducesTheAlignedField) {
  // ArduPilot's path (custom rotation, then correct_field) on the exported file gives
  // k R Cinv (raw - b), for small and large alignments, in compass slots 1 and 2.
  sim::NormalSampler rng(42);
  double worst = 0;
  for (double angle : {0.5, 3.0, 30.0, 120.0, 179.0}) {
    for (int trial = 0; trial < 10; ++trial) {
      const double F = 0.5, k = 1000.0;  // gauss, mG per G
      const Calibration<double> cal = random_calibration(rng, F);
      const Eigen::Matrix3d R = turn_deg(angle, {rng(), rng(), rng()});
      ArduPilotParams p;
      ArduPilotRotation rot;
      ASSERT_TRUE(to_ardupilot_aligned(cal, R, k, trial % 2 == 1, p, rot));
      // Cinv positive definite: the polar factor is R itself, M = R Cinv Rᵀ.
      EXPECT_LE((rotation_matrix(rot) - R).norm(), 1e-12);
      Eigen::Matrix3d M;
      M << p.dia(0), p.odi(0), p.odi(1), p.odi(0), p.dia(1), p.odi(2), p.odi(1), p.odi(2), p.dia(2);
      EXPECT_LE((M - R * cal.Cinv * R.transpose()).norm(), 1e-12);
      EXPECT_EQ(p.scale, trial % 2 == 1 ? 1.0 : 0.0);
      for (int instance : {1, 2}) {
        const std::string n = instance == 1 ? "" : "2";
        const auto v = read_back(format_ardupilot(p, instance, "test", rot));
        EXPECT_EQ(v.at("CUSTOM_ROT_ENABLE"), 1.0);
        EXPECT_EQ(v.at("COMPASS_ORIENT" + n), 100.0 + instance);
        EXPECT_EQ(v.count("CUSTOM_ROT" + std::to_string(3 - instance) + "_ROLL"), 0u);
        for (int s = 0; s < 20; ++s) {
          const Eigen::Vector3d u = Eigen::Vector3d(rng(), rng(), rng()).normalized();
          const Eigen::Vector3d raw = cal.b + cal.Cinv.inverse() * (F * u);
          const Eigen::Vector3d aligned = k * R * cal.apply(raw);
          const Eigen::Vector3f got =
              ardupilot_external_as_its_source(v, n, (k * raw).cast<float>());
          worst = std::max(worst, (got.cast<double>() - aligned).norm() / (k * F));
        }
      }
    }
  }
  EXPECT_LE(worst, 1e-6);
  std::printf("aligned export, worst |ArduPilot - k R Cinv (raw - b)| / kF: %.2e\n", worst);
}

TEST(Export, TheAlignedArduPilotExportTakesAnyGaugeOfPositiveDeterminant) {
  // A symmetric Cinv with two negative eigenvalues (a half turn inside it): the polar factor Q
  // is then R times that half turn, and M is still positive definite.
  const Eigen::Matrix3d V = turn_deg(25, {1, -2, 0.5});
  const Eigen::Matrix3d Cinv = V * Eigen::Vector3d(-1.1, -0.9, 1.05).asDiagonal() * V.transpose();
  Calibration<double> cal;
  cal.Cinv = Cinv;
  cal.R = Cinv.transpose() * Cinv;
  cal.b = Eigen::Vector3d(100, -50, 20);
  cal.field_norm = 500;
  const Eigen::Matrix3d R = turn_deg(7, {0.3, 1, -1});
  ArduPilotParams p;
  ArduPilotRotation rot;
  ASSERT_TRUE(to_ardupilot_aligned(cal, R, 1.0, true, p, rot));
  EXPECT_GT(p.dia.minCoeff(), 0);
  EXPECT_NEAR(rotation_angle_deg(rotation_matrix(rot).transpose() * R), 180, 1e-9);
  const auto v = read_back(format_ardupilot(p, 1, "gauge", rot));
  sim::NormalSampler rng(43);
  for (int s = 0; s < 50; ++s) {
    const Eigen::Vector3d raw = cal.b + 400 * Eigen::Vector3d(rng(), rng(), rng()).normalized();
    const Eigen::Vector3f got = ardupilot_external_as_its_source(v, "", raw.cast<float>());
    EXPECT_LE((got.cast<double>() - R * cal.apply(raw)).norm(), 1e-6 * 500) << s;
  }
  // No rotation gives a negative determinant: refused, nothing written.
  cal.Cinv = Eigen::Vector3d(1, 1, -1).asDiagonal();
  const ArduPilotParams before = p;
  EXPECT_FALSE(to_ardupilot_aligned(cal, R, 1.0, true, p, rot));
  EXPECT_EQ(p.ofs, before.ofs);
}

TEST(Export, TheAlignedArduPilotFileSaysWhatArduPilotNeeds) {
  const ArduPilotParams p{Eigen::Vector3d(1, 2, 3), Eigen::Vector3d::Ones(),
                          Eigen::Vector3d::Zero(), 1.0};
  const ArduPilotRotation rot = ardupilot_rotation(turn_deg(2.5, {1, 2, 3}));
  const std::string one = format_ardupilot(p, 1, "c", rot);
  for (const char* says :
       {"# Alignment: custom rotation 1 (CUSTOM_ROT1_ROLL/PITCH/YAW, Euler 321), a turn of 2.500 "
        "deg, takes the field into the accelerometer's calibrated frame, which is taken as the "
        "body frame; COMPASS_ORIENT = 101 (ROTATION_CUSTOM_1) applies it to the raw field before "
        "the correction above\n",
        "# COMPASS_ORIENT = 101 replaces the orientation the log was recorded with: the log's "
        "readings must be ArduPilot's with COMPASS_ORIENT = 0 (ROTATION_NONE)\n",
        "# COMPASS_ORIENT applies only to an external compass (COMPASS_EXTERNAL = 1): an internal "
        "one follows AHRS_ORIENTATION instead, which cannot hold this alignment; for an internal "
        "compass export with --no-alignment\n",
        "take effect after a reboot\n", "\nCUSTOM_ROT_ENABLE,1\n", "\nCOMPASS_ORIENT,101\n"})
    EXPECT_NE(one.find(says), std::string::npos) << says << "\n" << one;
  const std::string two = format_ardupilot(p, 2, "c", rot);
  for (const char* says :
       {"COMPASS_ORIENT2 = 102 (ROTATION_CUSTOM_2)", "(COMPASS_EXTERN2 = 1)",
        "COMPASS_ORIENT2 = 0 (ROTATION_NONE)", "\nCUSTOM_ROT2_YAW,", "\nCOMPASS_ORIENT2,102\n"})
    EXPECT_NE(two.find(says), std::string::npos) << says << "\n" << two;
  EXPECT_EQ(two.find("CUSTOM_ROT1"), std::string::npos) << two;
  // The notes are comments: slot 2's ten values and the five of its custom rotation.
  EXPECT_EQ(read_back(two).size(), 15u) << two;
  // Slot 3 has no custom rotation to hold it: the caller leaves the alignment out.
  EXPECT_EQ(ardupilot_custom_rotation(3), 0);
  EXPECT_THROW(ardupilot_values(p, 3, rot), std::invalid_argument);
  // Without a rotation, the file is the magnetometer's alone, as before.
  EXPECT_EQ(format_ardupilot(p, 1, "c", std::nullopt), format_ardupilot(p, 1, "c"));
  EXPECT_EQ(one.rfind(format_ardupilot(p, 1, "c").substr(0, 40), 0), 0u);
}

TEST(Export, TheCHeaderCarriesTheAlignmentBesideApply) {
  Calibration<double> cal;
  cal.Cinv << 1.1, 0.02, -0.03, 0.02, 0.9, 0.04, -0.03, 0.04, 1.0;
  cal.R = cal.Cinv.transpose() * cal.Cinv;
  cal.b = Eigen::Vector3d(1, 2, 3);
  cal.field_norm = 500;
  const Eigen::Matrix3d R = turn_deg(3, {1, 2, 3});
  const std::string plain = format_c_header(cal, "imu", "c");
  const std::string aligned = format_c_header(cal, "imu", "c", R);
  // apply() itself is unchanged; the rotation and apply_aligned() come after it.
  const std::string apply =
      plain.substr(plain.find("/* out = Cinv"), plain.find("#endif") - plain.find("/* out = Cinv"));
  EXPECT_NE(aligned.find(apply), std::string::npos) << aligned;
  EXPECT_NE(aligned.find("static const float imu_rotation[3][3] = {\n    {" + float_text(R(0, 0))),
            std::string::npos)
      << aligned;
  EXPECT_NE(aligned.find("static inline void imu_apply_aligned(const float raw[3], float out[3])"),
            std::string::npos)
      << aligned;
  EXPECT_NE(aligned.find("a turn of 3.000 deg"), std::string::npos) << aligned;
  const auto values = c_header_values(cal, "imu", R);
  ASSERT_EQ(values.size(), 13u + 9u);
  EXPECT_EQ(values[13].name, "imu_rotation[0][0]");
  EXPECT_EQ(values[21].member, "/alignment/rotation");
  EXPECT_EQ(values[21].value, R(2, 2));
}

TEST(Export, Px4SaysTheAlignmentIsLeftOutAndWhy) {
  const std::string line = alignment_left_out(2.0134, px4_alignment_reason());
  EXPECT_EQ(line,
            "The alignment (a turn of 2.013 deg from the calibrated magnetometer into the "
            "accelerometer's calibrated frame) is left out: PX4 has no parameter for it "
            "(CAL_MAGn_ROT takes only the enumerated rotations, in steps of 45 deg; "
            "SENS_BOARD_{X,Y,Z}_OFF turns every sensor, the accelerometer too; "
            "CAL_MAGn_{X,Y,Z}ODIAG is symmetric and cannot carry a rotation); these parameters "
            "are the magnetometer's calibration alone");
}

}  // namespace
}  // namespace magarray::tool
