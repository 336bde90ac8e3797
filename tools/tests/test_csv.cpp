// Unit tests of the CSV reader (numbers, quoting, positions in errors) and column detection.
#include "cli_util.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "layout.hpp"

#include <cmath>

namespace magarray::tool::test {
namespace {

/// The InputError message `f` throws ("" when it does not throw).
template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

class CsvTest : public ::testing::Test {
 protected:
  TempDir dir;
  std::string file(const std::string& content) {
    const fs::path p = dir / "t.csv";
    write_text(p, content);
    return p.string();
  }
};

TEST(ParseDouble, FromCharsWithWholeFieldRule) {
  double v = 0;
  EXPECT_TRUE(parse_double("1.5", v));
  EXPECT_EQ(v, 1.5);
  EXPECT_TRUE(parse_double("-2e-3", v));
  EXPECT_EQ(v, -2e-3);
  EXPECT_TRUE(parse_double("+7", v));
  EXPECT_EQ(v, 7.0);
  EXPECT_TRUE(parse_double("0.1", v));
  EXPECT_EQ(v, 0.1);  // correctly rounded
  EXPECT_TRUE(parse_double("nan", v));
  EXPECT_TRUE(std::isnan(v));
  EXPECT_TRUE(parse_double("-inf", v));
  EXPECT_TRUE(std::isinf(v));
  for (const char* bad : {"", "+", "1.5x", "x1", "1,5", "0x10", "1 2", "--1", "1e"})
    EXPECT_FALSE(parse_double(bad, v)) << bad;
}

TEST(Utf8, AcceptsValidRejectsBroken) {
  std::size_t bad = 0;
  EXPECT_TRUE(valid_utf8("mx,my,mz", bad));
  EXPECT_TRUE(valid_utf8("B_\xC2\xB5T", bad));                   // µ
  EXPECT_TRUE(valid_utf8("\xE2\x82\xAC\xF0\x9F\x98\x80", bad));  // € and an emoji
  EXPECT_FALSE(valid_utf8("ab\xff", bad));
  EXPECT_EQ(bad, 2u);
  EXPECT_FALSE(valid_utf8("a\xC2", bad));  // truncated
  EXPECT_EQ(bad, 1u);
  EXPECT_FALSE(valid_utf8("\xC0\xAF", bad));      // overlong '/'
  EXPECT_FALSE(valid_utf8("\xED\xA0\x80", bad));  // surrogate
}

TEST_F(CsvTest, ReadsHeaderRowsAndPositions) {
  CsvReader r(file("\xEF\xBB\xBFt, mx ,my,mz\r\n\r\n0,1.5, -2 ,3e2\r\n \n1,\"4\",5,nan\n"));
  ASSERT_EQ(r.header().size(), 4u);
  EXPECT_EQ(r.header()[1], "mx");
  EXPECT_EQ(r.header_column(2), 8u);
  ASSERT_TRUE(r.next());
  EXPECT_EQ(r.line(), 3u);
  EXPECT_EQ(r.number(1).value, 1.5);
  EXPECT_EQ(r.number(2).value, -2.0);
  EXPECT_EQ(r.column(2), 8u);  // after the space
  EXPECT_EQ(r.number(3).value, 300.0);
  ASSERT_TRUE(r.next());
  EXPECT_EQ(r.line(), 5u);
  EXPECT_EQ(r.number(1).value, 4.0);
  EXPECT_EQ(r.number(3).kind, Cell::non_finite);
  EXPECT_FALSE(r.next());
}

TEST_F(CsvTest, QuotedFields) {
  CsvReader r(file("\"m,x\",\"say \"\"hi\"\"\",c\n1,\"2\",3\n"));
  EXPECT_EQ(r.header()[0], "m,x");
  EXPECT_EQ(r.header()[1], "say \"hi\"");
  ASSERT_TRUE(r.next());
  EXPECT_EQ(r.number(1).value, 2.0);
  const std::string p = r.path();
  EXPECT_EQ(error_of([&] {
              CsvReader u(file("a,b\n\"1,2\n"));
              u.next();
            }),
            p + ":2:1: unterminated quoted field '\"1,2'");
  EXPECT_EQ(error_of([&] {
              CsvReader u(file("a,b\n\"1\"x,2\n"));
              u.next();
            }),
            p + ":2:4: text after a closing quote '\"1\"x,2'");
}

TEST_F(CsvTest, CellKinds) {
  CsvReader r(file("a,b,c,d,e\n,INF,-Infinity,NaN,1\n"));
  ASSERT_TRUE(r.next());
  EXPECT_EQ(r.number(0).kind, Cell::empty);
  EXPECT_EQ(r.number(1).kind, Cell::non_finite);
  EXPECT_EQ(r.number(2).kind, Cell::non_finite);
  EXPECT_EQ(r.number(3).kind, Cell::non_finite);
  EXPECT_EQ(r.number(4).kind, Cell::number);
}

TEST_F(CsvTest, ErrorsNameFileLineColumnAndText) {
  const std::string p = (dir / "t.csv").string();
  EXPECT_EQ(error_of([&] {
              CsvReader r(file("mx,my,mz\n1,2,3\n1, 2.5.1 ,3\n"));
              while (r.next()) (void)r.number(1);
            }),
            p + ":3:4: malformed number '2.5.1' in column 'my'");
  EXPECT_EQ(error_of([&] {
              CsvReader r(file("mx,my,mz\n1,2,3,4\n"));
              r.next();
            }),
            p + ":2:7: wrong column count: 4 fields where the header has 3 in '1,2,3,4'");
  EXPECT_EQ(error_of([&] { CsvReader r(file("")); }),
            p + ": empty file: no header and no data (expected a header such as mx,my,mz)");
  EXPECT_EQ(error_of([&] { CsvReader r(file("\n  \n")); }),
            p + ": empty file: no header and no data (expected a header such as mx,my,mz)");
  EXPECT_EQ(
      error_of([&] { CsvReader r(file("1,2,nan\n")); }),
      p + ":1:1: missing header: the first line '1,2,nan' holds numbers; it must name the columns (e.g. mx,my,mz)");
  EXPECT_EQ(error_of([&] { CsvReader r(file("\nmx,\xfe\xff\n")); }),
            p + ":2:4: header is not valid UTF-8 at 'mx,\\xfe\\xff'");
  EXPECT_EQ(error_of([&] { CsvReader r(file("mx,,mz\n")); }),
            p + ":1:4: empty column name in header 'mx,,mz'");
  EXPECT_EQ(
      error_of([&] { CsvReader r((dir / "none.csv").string()); }),
      (dir / "none.csv").string() + ": cannot open file for reading: No such file or directory");
  // Standard input is named so in messages; a directory says what it is.
  EXPECT_EQ(error_of([&] { CsvReader r(dir.path().string()); }),
            dir.path().string() + ": is a directory (expected a CSV log)");
}

TEST(Csv, ParseDoubleTakesOneSignAndCallsRangeErrorsSo) {
  double v = 0;
  NumberError why = NumberError::none;
  EXPECT_TRUE(parse_double("+5", v, &why));
  EXPECT_EQ(v, 5.0);
  EXPECT_EQ(why, NumberError::none);
  for (const char* s : {"+-5", "++5", "-+5", "+", "5x", ""}) {
    v = 7;
    EXPECT_FALSE(parse_double(s, v, &why)) << s;
    EXPECT_EQ(why, NumberError::malformed) << s;
    EXPECT_EQ(v, 7.0) << s << ": the output is left alone";
  }
  for (const char* s : {"1e400", "-1e400", "1e-400"}) {
    EXPECT_FALSE(parse_double(s, v, &why)) << s;
    EXPECT_EQ(why, NumberError::out_of_range) << s;
  }
  EXPECT_TRUE(parse_double("1e-310", v, &why)) << "a subnormal is a number of double";
}

TEST_F(CsvTest, LayoutSingleArrayAndExtras) {
  {
    CsvReader r(file("t,MX,my,mz,ax,ay,az,temp\n"));
    const Layout L = detect_layout(r, std::nullopt);
    EXPECT_FALSE(L.array);
    ASSERT_EQ(L.sensors(), 1);
    EXPECT_EQ(L.mag[0], (std::array<std::size_t, 3>{1, 2, 3}));
    EXPECT_EQ(*L.t, 0u);
    EXPECT_EQ(*L.acc, (std::array<std::size_t, 3>{4, 5, 6}));
  }
  {
    CsvReader r(file("m1_x,m1_y,m1_z,m0_x,m0_y,m0_z,t\n"));
    const Layout L = detect_layout(r, std::nullopt);
    EXPECT_TRUE(L.array);
    ASSERT_EQ(L.sensors(), 2);
    EXPECT_EQ(L.mag[0],
              (std::array<std::size_t, 3>{3, 4, 5}));  // sensor 0 first, whatever the order
    EXPECT_EQ(L.mag[1], (std::array<std::size_t, 3>{0, 1, 2}));
    EXPECT_FALSE(L.acc);
  }
  {
    CsvReader r(file("time,Bx,By,Bz,m0_x\n"));
    const Layout L = detect_layout(r, std::string("t=time,mx=Bx,my=By,mz=Bz"));
    EXPECT_FALSE(L.array);
    EXPECT_EQ(L.mag[0], (std::array<std::size_t, 3>{1, 2, 3}));
    EXPECT_EQ(*L.t, 0u);
  }
}

TEST_F(CsvTest, LayoutErrors) {
  const std::string p = (dir / "t.csv").string();
  auto detect = [&](const std::string& header, std::optional<std::string> cols = std::nullopt) {
    return error_of([&] {
      CsvReader r(file(header + "\n"));
      (void)detect_layout(r, cols);
    });
  };
  EXPECT_EQ(detect("mx,my,t"),
            p + ":1:1: the header has no complete magnetometer triple: mz is missing (header: "
                "'mx,my,t') (expected mx,my,mz or m<i>_x,m<i>_y,m<i>_z for i = 0..N-1)");
  EXPECT_EQ(
      detect("m0_x,m0_y,m0_z,m2_x,m2_y,m2_z"),
      p + ":1:1: array sensors must be numbered 0..N-1: sensor 1 is missing before 'm2_x' (header: "
          "'m0_x,m0_y,m0_z,m2_x,m2_y,m2_z')");
  EXPECT_TRUE(contains(detect("mx,my,mz,m0_x,m0_y,m0_z"), "both mx/my/mz and m<i>_ columns"));
  EXPECT_EQ(detect("mx,my,mz,ax,ay"),
            p + ":1:1: the header has an incomplete accelerometer triple (ax,ay,az; header: "
                "'mx,my,mz,ax,ay')");
  EXPECT_EQ(detect("mx,my,mz,MX"), p + ":1:10: duplicate column name 'MX'");
  EXPECT_EQ(detect("a,b,c", std::string("mx=a,my=b,mz=q")),
            p + ":1: --columns names column 'q', which the header does not have (header: 'a,b,c')");
  EXPECT_EQ(detect("a,b,c", std::string("mx=a,my=b,speed=c")),
            "--columns: unknown role 'speed' (roles: mx my mz t ax ay az m<i>_x m<i>_y m<i>_z)");
  EXPECT_EQ(detect("a,b,c", std::string("mx=a,my")),
            "--columns: 'my' is not role=column (e.g. mx=MagX)");
}

}  // namespace
}  // namespace magarray::tool::test
