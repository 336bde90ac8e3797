// Unit tests of the calibration JSON format: exact round trip, validation, syntax errors.
#include "cli_util.hpp"
#include "errors.hpp"
#include "json_io.hpp"

#include <magarray/sim/random.hpp>

#include <Eigen/Geometry>

namespace magarray::tool::test {
namespace {

Calibration<double> random_calibration(sim::NormalSampler& rng) {
  Eigen::Matrix3d A;
  for (int i = 0; i < 9; ++i) A(i / 3, i % 3) = rng();
  const Eigen::Matrix3d R = A * A.transpose() + 0.5 * Eigen::Matrix3d::Identity();
  return *Calibration<double>::from_ellipsoid(R, Eigen::Vector3d(rng(), rng(), rng()) * 300.0,
                                              1.0 + rng.uniform());
}

CalibrationFile sample_file(sim::NormalSampler& rng) {
  CalibrationFile c;
  c.method = "consistent";
  c.unit = "uT";
  c.field_norm_source = "given";
  c.cal = random_calibration(rng);
  c.noise_sigma = 0.0123456789012345;
  c.noise_sigma_source = "estimated";
  Eigen::Matrix3d cov;
  cov << 4.0, 0.5, -0.25, 0.5, 2.0, 0.125, -0.25, 0.125, 9.0;
  c.noise_covariance = cov;
  c.noise_sigma_axes = c.noise_covariance->diagonal().cwiseSqrt();
  c.location = FieldModelAt{"WMM-2025", -33.9, 18.4, 120.0, "2027-04-20", 24941.6, -64.54, -26.89};
  c.sensors = 3;
  c.rows = 1000;
  c.used = 997;
  c.rejected = 3;
  c.rejected_by_reason = {{"empty cell", 2}, {"non-finite cell", 1}};
  Quality q;
  q.magnitude_rel_std = 0.0123;
  q.direction_coverage = 0.875;
  q.direction_bins = 288;
  q.fit_condition = 41.5;
  q.field_gravity_cos_mean = -0.7;
  q.field_gravity_cos_std = 0.01;
  q.field_gravity_samples = 990;
  c.quality = q;
  for (int i = 0; i < 3; ++i) c.per_sensor.push_back({i, random_calibration(rng)});
  AccelerometerBlock acc;
  acc.cal = *random_calibration(rng).with_field_norm(1.0);
  acc.noise_sigma = 0.0021;
  acc.samples = 2800;
  c.accelerometer = acc;
  AlignmentBlock al;
  al.rotation =
      Eigen::AngleAxisd(0.035, Eigen::Vector3d(1, -2, 0.5).normalized()).toRotationMatrix();
  al.angle_deg = Eigen::AngleAxisd(al.rotation).angle() * 180 / 3.14159265358979323846;
  al.angle_std_deg = 0.0146;
  al.dip_deg = 47.5012;
  al.dip_std_deg = 0.0049;
  al.rotation_covariance << 2e-8, 1e-9, 0, 1e-9, 3e-8, -2e-9, 0, -2e-9, 4e-8;
  al.pairs = 2800;
  {
    const Eigen::Matrix<double, 22, 22> B = Eigen::Matrix<double, 22, 22>::Random();
    al.parameter_covariance = Eigen::Matrix<double, 22, 22>(1e-7 * B * B.transpose());
  }
  c.alignment = al;
  c.input["file"] = "log.csv";
  c.extra["scenario"] = Json{{"name", "paper"}};
  return c;
}

TEST(CalibrationJson, RoundTripIsExact) {
  sim::NormalSampler rng(11);
  for (int trial = 0; trial < 20; ++trial) {
    const CalibrationFile c = sample_file(rng);
    const std::string text = pretty_json(to_json(c));
    const CalibrationFile d = calibration_from_json(Json::parse(text), "mem.json");
    EXPECT_EQ(d.method, c.method);
    EXPECT_EQ(d.unit, c.unit);
    EXPECT_EQ(d.field_norm_source, c.field_norm_source);
    EXPECT_EQ(d.cal.R, c.cal.R);  // bit for bit: JSON numbers round-trip doubles
    EXPECT_EQ(d.cal.b, c.cal.b);
    EXPECT_EQ(d.cal.Cinv, c.cal.Cinv);
    EXPECT_EQ(d.cal.field_norm, c.cal.field_norm);
    EXPECT_EQ(*d.noise_sigma, *c.noise_sigma);
    ASSERT_TRUE(d.noise_covariance && d.noise_sigma_axes);
    EXPECT_EQ(*d.noise_covariance, *c.noise_covariance);
    EXPECT_EQ(*d.noise_sigma_axes, *c.noise_sigma_axes);
    ASSERT_TRUE(d.location);
    EXPECT_EQ(d.location->model, "WMM-2025");
    EXPECT_EQ(d.location->date, "2027-04-20");
    EXPECT_EQ(d.location->latitude_deg, -33.9);
    EXPECT_EQ(d.location->declination_deg, -26.89);
    EXPECT_EQ(d.sensors, 3);
    EXPECT_EQ(d.used, 997u);
    EXPECT_EQ(d.rejected_by_reason, c.rejected_by_reason);
    ASSERT_TRUE(d.quality);
    EXPECT_EQ(d.quality->fit_condition, 41.5);
    EXPECT_EQ(*d.quality->field_gravity_cos_std, 0.01);
    ASSERT_EQ(d.per_sensor.size(), 3u);
    EXPECT_EQ(d.per_sensor[2].cal.R, c.per_sensor[2].cal.R);
    EXPECT_EQ(d.extra["scenario"]["name"], "paper");
    ASSERT_TRUE(d.accelerometer && d.alignment);
    EXPECT_EQ(d.accelerometer->cal.Cinv, c.accelerometer->cal.Cinv);
    EXPECT_EQ(d.accelerometer->cal.b, c.accelerometer->cal.b);
    EXPECT_EQ(d.accelerometer->noise_sigma, 0.0021);
    EXPECT_EQ(d.alignment->rotation, c.alignment->rotation);
    EXPECT_EQ(d.alignment->rotation_covariance, c.alignment->rotation_covariance);
    EXPECT_EQ(d.alignment->dip_deg, 47.5012);
    EXPECT_EQ(d.alignment->method, "streaming");
    EXPECT_EQ(d.alignment->pairs, 2800u);
    ASSERT_TRUE(d.alignment->parameter_covariance.has_value());
    EXPECT_EQ(*d.alignment->parameter_covariance, *c.alignment->parameter_covariance);
    // And the text is stable: writing what was read gives the same bytes.
    EXPECT_EQ(pretty_json(to_json(d)), text);
  }
}

TEST(CalibrationJson, LayoutIsRowMajorNestedArrays) {
  sim::NormalSampler rng(3);
  const CalibrationFile c = sample_file(rng);
  const Json j = to_json(c);
  EXPECT_EQ(j["format"], "magarray-calibration");
  EXPECT_EQ(j["version"], 1);
  EXPECT_EQ(j["R"][0][1].get<double>(), c.cal.R(0, 1));
  EXPECT_EQ(j["Cinv"][2][0].get<double>(), c.cal.Cinv(2, 0));
  EXPECT_EQ(j["b"][1].get<double>(), c.cal.b(1));
  EXPECT_EQ(j["samples"]["rejected_by_reason"]["empty cell"], 2);
  const std::string text = pretty_json(j);
  EXPECT_TRUE(contains(text, "  \"b\": [")) << text;  // vectors stay on one line
}

TEST(CalibrationJson, ValidationNamesTheMember) {
  sim::NormalSampler rng(5);
  const Json good = to_json(sample_file(rng));
  auto err = [&](auto edit) {
    Json j = good;
    edit(j);
    return error_of([&] { (void)calibration_from_json(j, "c.json"); });
  };
  EXPECT_EQ(err([](Json&) {}), "");
  EXPECT_EQ(err([](Json& j) { j["format"] = "other"; }),
            "c.json: /format: expected \"magarray-calibration\"");
  EXPECT_EQ(err([](Json& j) { j["version"] = 7; }),
            "c.json: /version: format version 7 is not supported (this program reads version 1)");
  EXPECT_EQ(err([](Json& j) { j.erase("Cinv"); }), "c.json: /: missing member \"Cinv\"");
  EXPECT_EQ(err([](Json& j) { j["R"][1][2] = "x"; }),
            "c.json: /R/1/2: expected a number, found '\"x\"'");
  EXPECT_EQ(err([](Json& j) { j["b"] = Json::array({1, 2}); }), "c.json: /b: expected 3 numbers");
  EXPECT_EQ(err([](Json& j) { j["R"][0][0] = j["R"][0][0].get<double>() * 2; }),
            "c.json: /Cinv: does not match R (R must equal Cinvᵀ Cinv)");
  EXPECT_EQ(err([](Json& j) { j["field_norm"] = -1; }), "c.json: /field_norm: must be positive");
  EXPECT_EQ(err([](Json& j) { j["noise_covariance"][0][1] = 0.75; }),
            "c.json: /noise_covariance: not a symmetric positive semi-definite matrix");
  EXPECT_EQ(err([](Json& j) {
              j["noise_covariance"][0][1] = 3.0;  // |ρxy| > 1
              j["noise_covariance"][1][0] = 3.0;
            }),
            "c.json: /noise_covariance: not a symmetric positive semi-definite matrix");
  EXPECT_EQ(err([](Json& j) { j["noise_covariance"][2][2] = 16.0; }),
            "c.json: /noise_covariance: its diagonal does not match /noise_sigma_axes squared");
  EXPECT_EQ(err([](Json& j) { j["noise_covariance"][1][1] = "x"; }),
            "c.json: /noise_covariance/1/1: expected a number, found '\"x\"'");
  EXPECT_EQ(err([](Json& j) { j["location"]["latitude_deg"] = 91; }),
            "c.json: /location/latitude_deg: out of range [-90, 90]");
  EXPECT_EQ(err([](Json& j) { j["location"].erase("date"); }),
            "c.json: /location: missing member \"date\"");
  EXPECT_EQ(err([](Json& j) { j["location"]["date"] = "2027-04-31"; }),
            "c.json: /location/date: '2027-04-31' is not a date YYYY-MM-DD");
  EXPECT_EQ(err([](Json& j) { j["location"]["model"] = 3; }),
            "c.json: /location/model: expected a string");
  EXPECT_EQ(err([](Json& j) { j["location"]["field_norm_nT"] = -5; }),
            "c.json: /location/field_norm_nT: out of range [1, 1e+06]");
  EXPECT_EQ(err([](Json& j) { j["location"] = 4; }), "c.json: /location: expected an object");
  // The accelerometer and alignment blocks (docs/cli.md, "Accelerometer and alignment").
  EXPECT_EQ(err([](Json& j) { j["accelerometer"]["field_norm"] = 9.81; }),
            "c.json: /accelerometer/field_norm: must be 1 (the specific force in g)");
  EXPECT_EQ(err([](Json& j) { j["accelerometer"]["unit"] = "m/s^2"; }),
            "c.json: /accelerometer/unit: must be \"g\"");
  EXPECT_EQ(err([](Json& j) { j["accelerometer"]["noise_sigma"] = -1; }),
            "c.json: /accelerometer/noise_sigma: must not be negative");
  EXPECT_EQ(err([](Json& j) { j.erase("accelerometer"); }),
            "c.json: /alignment: given without /accelerometer (the rotation maps into its "
            "calibrated frame)");
  EXPECT_EQ(err([](Json& j) { j["alignment"]["rotation"][0][0] = 1.5; }),
            "c.json: /alignment/rotation: not a proper rotation (orthonormal, determinant +1)");
  EXPECT_EQ(err([](Json& j) {  // a reflection: orthonormal, determinant −1
              for (int i = 0; i < 3; ++i)
                j["alignment"]["rotation"][i][2] = -j["alignment"]["rotation"][i][2].get<double>();
            }),
            "c.json: /alignment/rotation: not a proper rotation (orthonormal, determinant +1)");
  EXPECT_TRUE(contains(err([](Json& j) { j["alignment"]["angle_deg"] = 5.0; }),
                       "c.json: /alignment/angle_deg: is not the rotation's angle"));
  EXPECT_EQ(err([](Json& j) { j["alignment"]["dip_deg"] = 91; }),
            "c.json: /alignment/dip_deg: out of range [-90, 90]");
  EXPECT_EQ(err([](Json& j) { j["alignment"]["dip_std_deg"] = -0.1; }),
            "c.json: /alignment/dip_std_deg: must not be negative");
  EXPECT_EQ(err([](Json& j) { j["alignment"].erase("method"); }),
            "c.json: /alignment: missing member \"method\"");
  EXPECT_EQ(err([](Json& j) { j["alignment"]["rotation_covariance"][0][0] = -1; }),
            "c.json: /alignment/rotation_covariance: not a symmetric positive semi-definite "
            "matrix");
  EXPECT_EQ(err([](Json& j) { j["alignment"]["parameter_covariance"][3][5] = 1.0; }),
            "c.json: /alignment/parameter_covariance: not a covariance (symmetric positive "
            "semi-definite)");
  EXPECT_EQ(err([](Json& j) { j["alignment"]["parameter_covariance"][4][4] = -1e-9; }),
            "c.json: /alignment/parameter_covariance: not a covariance (symmetric positive "
            "semi-definite)");
  // Symmetric with a positive diagonal, but indefinite: a strong negative correlation.
  EXPECT_EQ(err([](Json& j) {
              auto& P = j["alignment"]["parameter_covariance"];
              for (int i : {0, 1}) {
                for (auto& x : P[i]) x = 0.0;
                for (auto& row : P) row[i] = 0.0;
                P[i][i] = 1e-6;
              }
              P[0][1] = P[1][0] = 2e-6;
            }),
            "c.json: /alignment/parameter_covariance: not a covariance (symmetric positive "
            "semi-definite)");
  EXPECT_EQ(err([](Json& j) { j["alignment"]["parameter_covariance"].erase(21); }),
            "c.json: /alignment/parameter_covariance: expected 22 rows of 22 numbers");
  EXPECT_EQ(err([](Json& j) { j["alignment"]["parameter_covariance"][7].erase(0); }),
            "c.json: /alignment/parameter_covariance/7: expected a row of 22 numbers");
  EXPECT_EQ(err([](Json& j) { j["alignment"]["parameter_covariance"][2][9] = "x"; }),
            "c.json: /alignment/parameter_covariance/2/9: expected a number, found '\"x\"'");
  EXPECT_EQ(err([](Json& j) { j["alignment"]["ambiguous"] = 1; }),
            "c.json: /alignment/ambiguous: expected true or false");
  EXPECT_EQ(err([](Json& j) { j["per_sensor"][1]["b"] = 3; }),
            "c.json: /per_sensor/1/b: expected 3 numbers");
  // Integers are range-checked, never truncated or converted from huge floats.
  EXPECT_EQ(err([](Json& j) { j["version"] = 4294967297LL; }),
            "c.json: /version: integer 4294967297 out of range [0, 2147483647]");
  EXPECT_EQ(err([](Json& j) { j["sensors"] = 4294967297LL; }),
            "c.json: /sensors: integer 4294967297 out of range [1, 1048576]");
  EXPECT_EQ(err([](Json& j) { j["samples"]["rows"] = 1e300; }),
            "c.json: /samples/rows: expected an integer, found '1e+300'");
  EXPECT_EQ(
      err([](Json& j) {
        j["quality"]["field_gravity_cos_std"] = 0.1;
        j["quality"].erase("field_gravity_cos_mean");
      }),
      "c.json: /quality: missing member \"field_gravity_cos_mean\" (given with field_gravity_cos_std)");
}

TEST(CalibrationJson, SyntaxErrorsGiveLineAndColumn) {
  TempDir dir;
  write_text(dir / "s.json", "{\n  \"a\": 1,\n  \"b\": [1, 2,, 3]\n}\n");
  const std::string e = error_of([&] { (void)parse_json_file((dir / "s.json").string()); });
  EXPECT_TRUE(contains(e, (dir / "s.json").string() + ":3:14: JSON syntax error near")) << e;
  // A number beyond double's range is an input error too (nlohmann: out_of_range 406).
  write_text(dir / "o.json", "{\"noise_sigma\": 1e400}");
  const std::string o = error_of([&] { (void)parse_json_file((dir / "o.json").string()); });
  EXPECT_TRUE(contains(o, (dir / "o.json").string() + ": JSON value out of range")) << o;
  write_text(dir / "e.json", "  \n");
  EXPECT_EQ(error_of([&] { (void)parse_json_file((dir / "e.json").string()); }),
            (dir / "e.json").string() + ": empty file (expected JSON)");
}

}  // namespace
}  // namespace magarray::tool::test
