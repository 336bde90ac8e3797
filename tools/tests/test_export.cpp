// Unit tests of the export math: ArduPilot's and PX4's corrections applied to the
// exported parameters reproduce Calibration::apply to 1e-6 of the field norm.
#include "export.hpp"

#include <magarray/sim/random.hpp>

#include <gtest/gtest.h>

#include <limits>
#include <sstream>

namespace magarray::tool {
namespace {

Calibration<double> random_calibration(sim::NormalSampler& rng, double F) {
  // A magnetometer-like distortion: near-unit scale factors, modest cross terms.
  Eigen::Matrix3d C = Eigen::Matrix3d::Identity();
  for (int i = 0; i < 9; ++i) C(i / 3, i % 3) += 0.15 * rng();
  const Eigen::Matrix3d R = (C * C.transpose()).inverse();
  return *Calibration<double>::from_ellipsoid(R, Eigen::Vector3d(rng(), rng(), rng()) * 0.8 * F, F);
}

/// The printed text read back as the autopilot stores it (float parameters).
std::map<std::string, double> read_back(const std::string& text) {
  std::map<std::string, double> p;
  std::istringstream in(text);
  for (std::string l; std::getline(in, l);) {
    if (l.empty() || l[0] == '#') continue;
    if (l.rfind("param set ", 0) == 0) {
      std::istringstream ls(l.substr(10));
      std::string name, value;
      ls >> name >> value;
      p[name] = static_cast<double>(std::stof(value));
    } else {
      const auto c = l.find(',');
      p[l.substr(0, c)] = static_cast<double>(std::stof(l.substr(c + 1)));
    }
  }
  return p;
}

TEST(Export, ArduPilotCorrectionReproducesApply) {
  sim::NormalSampler rng(21);
  for (int trial = 0; trial < 50; ++trial) {
    const double F = 0.5;  // gauss
    const Calibration<double> cal = random_calibration(rng, F);
    const double k = 1000.0;  // mG per G
    const ArduPilotParams p = to_ardupilot(cal, k);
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
  const std::string ap = format_ardupilot(to_ardupilot(cal, 1.0), 3, "line one\nline two");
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
  const auto w = ardupilot_warnings(p, 50.0);
  EXPECT_EQ(w.size(), 4u);
  Px4Params q;
  q.off = {0.001, 0, 0};
  q.scale = {1, 1, 1};
  q.odiag = {0, 0, 0};
  EXPECT_EQ(px4_warnings(q).size(), 2u);  // tiny offset ignored + CAL_MAGn_ID note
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
  EXPECT_EQ(ap.substr(0, ap.find("COMPASS_OFS_X,0")), "# one?COMPASS_OFS_X,999\n# two * /\n");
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

}  // namespace
}  // namespace magarray::tool
