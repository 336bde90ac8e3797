// Unit tests of the CSV reader (numbers, quoting, positions in errors) and column detection.
#include "cli_util.hpp"
#include "csv.hpp"
#include "errors.hpp"
#include "layout.hpp"

#include <cmath>

namespace magarray::tool::test {
namespace {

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
      p + ":1:1: missing header: the first line '1,2,nan' holds numbers; it must name the columns (e.g. mx,my,mz), or give their positions with "
          "--columns (e.g. --columns 1,2,3)");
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
    EXPECT_FALSE(L.gyro);
  }
  {
    // The gyroscope by name (any case) and by --columns.
    CsvReader r(file("mx,my,mz,ax,ay,az,GZ,gy,gx\n"));
    const Layout L = detect_layout(r, std::nullopt);
    ASSERT_TRUE(L.gyro);
    EXPECT_EQ(*L.gyro, (std::array<std::size_t, 3>{8, 7, 6}));
    CsvReader q(file("mx,my,mz,ax,ay,az,wx,wy,wz\n"));
    const Layout M =
        detect_layout(q, std::string("mx=mx,my=my,mz=mz,ax=ax,ay=ay,az=az,gx=wx,gy=wy,gz=wz"));
    ASSERT_TRUE(M.gyro);
    EXPECT_EQ(*M.gyro, (std::array<std::size_t, 3>{6, 7, 8}));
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
  EXPECT_EQ(
      detect("a,b,c", std::string("mx=a,my=b,speed=c")),
      "--columns: unknown role 'speed' (roles: mx my mz t ax ay az gx gy gz m<i>_x m<i>_y m<i>_z)");
  EXPECT_EQ(detect("a,b,c", std::string("mx=a,my")),
            "--columns: 'my' is not role=column (e.g. mx=MagX) nor a position (e.g. 2,3,4)");
}

// ---- delimiters ------------------------------------------------------------------------

TEST(Delimiter, DetectedFromTheFirstLineCommaWhenNothingDecides) {
  EXPECT_EQ(detect_delimiter("mx,my,mz"), ',');
  EXPECT_EQ(detect_delimiter("mx, my ,\tmz"), ',');  // spaces and tabs around commas pad
  EXPECT_EQ(detect_delimiter("mx\tmy\tmz"), '\t');
  EXPECT_EQ(detect_delimiter("Mag X\tMag Y"), '\t');  // spaces inside tab-separated names
  EXPECT_EQ(detect_delimiter("mx;my;mz"), ';');
  EXPECT_EQ(detect_delimiter("  mx   my mz  "), ' ');
  EXPECT_EQ(detect_delimiter("1.5 -2 3"), ' ');
  EXPECT_EQ(detect_delimiter("mx"), ',');
  EXPECT_EQ(detect_delimiter("  mx  "), ',');
  EXPECT_EQ(detect_delimiter("\"a;b\";c"), ';');
  EXPECT_EQ(detect_delimiter("\"a,b\" c"), ' ');  // a comma inside quotes decides nothing
  EXPECT_EQ(detect_delimiter("\"a b\""), ',');
  EXPECT_EQ(delimiter_name(','), "','");
  EXPECT_EQ(delimiter_name('\t'), "tab");
  EXPECT_EQ(delimiter_name(' '), "space");
}

TEST_F(CsvTest, TabSemicolonAndSpaceFilesReadAsTheCommaFile) {
  struct Case {
    const char* text;
    char delimiter;
  };
  for (const Case& c : {Case{"t,mx,my,mz\n0,1.5,-2,3e2\n1,,5,nan\n", ','},
                        Case{"t\tmx\tmy\tmz\r\n0\t1.5\t-2\t3e2\r\n1\t\t5\tnan\r\n", '\t'},
                        Case{"t;mx;my;mz\n0;1.5;-2;3e2\n1;;5;nan\n", ';'},
                        Case{"  t  mx my mz\n0   1.5 -2   3e2  \n 1 \"\" 5 nan\n", ' '}}) {
    SCOPED_TRACE(c.text);
    CsvReader r(file(c.text));
    EXPECT_EQ(r.delimiter(), c.delimiter);
    EXPECT_FALSE(r.headerless());
    ASSERT_EQ(r.header().size(), 4u);
    EXPECT_EQ(r.header()[1], "mx");
    EXPECT_EQ(r.header()[3], "mz");
    ASSERT_TRUE(r.next());
    ASSERT_EQ(r.size(), 4u);
    EXPECT_EQ(r.number(0).value, 0.0);
    EXPECT_EQ(r.number(1).value, 1.5);
    EXPECT_EQ(r.number(2).value, -2.0);
    EXPECT_EQ(r.number(3).value, 300.0);
    ASSERT_TRUE(r.next());
    EXPECT_EQ(r.number(1).kind, Cell::empty);
    EXPECT_EQ(r.number(2).value, 5.0);
    EXPECT_EQ(r.number(3).kind, Cell::non_finite);
    EXPECT_FALSE(r.next());
  }
  // Space runs are one delimiter, and a field's column is where its text starts.
  CsvReader r(file("mx my mz\n  10    20 30\n"));
  ASSERT_TRUE(r.next());
  EXPECT_EQ(r.column(0), 3u);
  EXPECT_EQ(r.column(1), 9u);
  EXPECT_EQ(r.column(2), 12u);
  // Quoted names hold a space (space-separated) or a comma (tab-separated).
  CsvReader q(file("\"mag x\"  \"mag y\" mz\n1 2 3\n"));
  EXPECT_EQ(q.header()[0], "mag x");
  EXPECT_EQ(q.header()[1], "mag y");
  CsvReader t(file("\"a,b\"\tc\n1\t2\n"));
  EXPECT_EQ(t.delimiter(), '\t');
  EXPECT_EQ(t.header()[0], "a,b");
  ASSERT_TRUE(t.next());
  EXPECT_EQ(t.number(1).value, 2.0);
}

TEST_F(CsvTest, MixedDelimitersAreRefusedWithTheirPlace) {
  const std::string p = (dir / "t.csv").string();
  auto read_all = [&](const std::string& text) {
    return error_of([&] {
      CsvReader r(file(text));
      while (r.next())
        for (std::size_t i = 0; i < r.size(); ++i) (void)r.number(i);
    });
  };
  // In the header itself.
  EXPECT_EQ(read_all("t\tmx,my,mz\n"),
            p + ":1:2: mixed delimiters: tab in a line of fields split by ',' (the first line's "
                "delimiter): 't\\x09mx,my,mz'");
  // A record that splits into the wrong count, by another delimiter.
  EXPECT_EQ(read_all("mx,my,mz\n1,2,3\n1;2;3\n"),
            p + ":3:2: mixed delimiters: ';' in a line of fields split by ',' (the delimiter of "
                "line 1): '1;2;3'");
  EXPECT_EQ(read_all("mx\tmy\tmz\n1,2,3\n"),
            p + ":2:2: mixed delimiters: ',' in a line of fields split by tab (the delimiter of "
                "line 1): '1,2,3'");
  EXPECT_EQ(read_all("mx,my,mz\n1 2 3\n"),
            p + ":2:2: mixed delimiters: space in a line of fields split by ',' (the delimiter of "
                "line 1): '1 2 3'");
  // A record whose count is right but a field holds another delimiter.
  EXPECT_EQ(read_all("mx\tmy\tmz\n1\t2,5\t3\n"),
            p + ":2:4: mixed delimiters: ',' in a line of fields split by tab (the delimiter of "
                "line 1): '1\\x092,5\\x093'");
  EXPECT_EQ(read_all("mx my mz\n1, 2, 3\n"),
            p + ":2:2: mixed delimiters: ',' in a line of fields split by space (the delimiter of "
                "line 1): '1, 2, 3'");
  // Semicolon files often carry decimal commas: said so.
  EXPECT_EQ(read_all("mx;my;mz\n1,5;2;3\n"),
            p + ":2:1: malformed number '1,5' in column 'mx': decimal commas are not read (write "
                "1.5, not 1,5)");
  // Padding around commas is not a delimiter; quoted text is data.
  EXPECT_EQ(read_all("mx,\tmy , mz\n1,\t2 ,3\n"), "");
  EXPECT_EQ(read_all("mx,my,\"m;z\"\n1,2,3\n"), "");
  // A plain wrong count stays a wrong count, also with a space in a text cell.
  EXPECT_EQ(read_all("t,mx,my,mz,note\n1,2,3,4,GPS ok,5\n"),
            p + ":2:16: wrong column count: 6 fields where the header has 5 in '1,2,3,4,GPS ok,5'");
  EXPECT_EQ(read_all("mx;my;mz\n1;2\n"),
            p + ":2:4: wrong column count: 2 fields where the header has 3 in '1;2'");
}

TEST_F(CsvTest, HeaderlessFilesStartWithData) {
  CsvReader r(file("\n1.5\t2\t3\n\n4\t5\t6\n"), true);
  EXPECT_TRUE(r.headerless());
  EXPECT_EQ(r.delimiter(), '\t');
  EXPECT_EQ(r.header(), (std::vector<std::string>{"1", "2", "3"}));
  EXPECT_EQ(r.header_line(), 2u);
  ASSERT_TRUE(r.next());
  EXPECT_EQ(r.line(), 2u);
  EXPECT_EQ(r.number(0).value, 1.5);
  EXPECT_EQ(r.text(), "1.5\t2\t3");
  ASSERT_TRUE(r.next());
  EXPECT_EQ(r.line(), 4u);
  EXPECT_EQ(r.number(2).value, 6.0);
  EXPECT_FALSE(r.next());

  const std::string p = (dir / "t.csv").string();
  EXPECT_EQ(error_of([&] { CsvReader u(file("mx,my,mz\n1,2,3\n"), true); }),
            p + ":1:1: the first line 'mx,my,mz' looks like a header, but a positional --columns "
                "map means the file has none: map the columns by name instead (e.g. --columns "
                "mx=MagX,...)");
  EXPECT_EQ(error_of([&] { CsvReader u(file(" \n"), true); }), p + ": empty file: no data");
  EXPECT_EQ(error_of([&] { CsvReader u(file("1,2;3\n"), true); }),
            p + ":1:4: mixed delimiters: ';' in a line of fields split by ',' (the first line's "
                "delimiter): '1,2;3'");
  EXPECT_EQ(error_of([&] {
              CsvReader u(file("1 2 3\n4 5\n"), true);
              while (u.next()) {}
            }),
            p + ":2:4: wrong column count: 2 fields where the header has 3 in '4 5'");
}

// ---- positional --columns --------------------------------------------------------------

TEST(ColumnMap, NamesOrPositionsNeverBoth) {
  const ColumnMap named = parse_column_map("mx=MagX,MY=MagY,mz=MagZ");
  EXPECT_FALSE(named.positional);
  ASSERT_EQ(named.items.size(), 3u);
  EXPECT_EQ(named.items[1].role, "my");
  EXPECT_EQ(named.items[1].name, "MagY");
  const ColumnMap bare = parse_column_map("2,3,4");
  EXPECT_TRUE(bare.positional);
  ASSERT_EQ(bare.items.size(), 3u);
  EXPECT_EQ(bare.items[0].role, "mx");
  EXPECT_EQ(bare.items[2].role, "mz");
  EXPECT_EQ(bare.items[2].position, 4u);
  const ColumnMap roles = parse_column_map("t=1,mx=2,my=3,mz=4");
  EXPECT_TRUE(roles.positional);
  EXPECT_EQ(roles.items[0].role, "t");
  EXPECT_EQ(roles.items[0].position, 1u);
  EXPECT_TRUE(positional_columns(std::string("2,3,4,t=1")));
  EXPECT_FALSE(positional_columns(std::string("mx=a,my=b,mz=c")));
  EXPECT_FALSE(positional_columns(std::nullopt));

  auto error = [](const std::string& spec) { return error_of([&] { parse_column_map(spec); }); };
  EXPECT_EQ(error("mx=2,my=MagY,mz=4"),
            "--columns: 'mx=2,my=MagY,mz=4' mixes column names ('my=MagY') and positions "
            "('mx=2'); positions (e.g. 2,3,4 or mx=2,my=3,mz=4) are for a file with no header");
  EXPECT_EQ(error("0,1,2"),
            "--columns: position 0 in '0': positions count from 1, as in cut and awk");
  EXPECT_EQ(error("mx=1,my=2,mx=3"), "--columns: role 'mx' is given twice ('1' and '3')");
  EXPECT_EQ(error("2,3"),
            "--columns: a bare position list gives mx,my,mz: 3 positions, not 2 (e.g. --columns "
            "2,3,4)");
  EXPECT_EQ(error("1,2,3,4"),
            "--columns: more than 3 bare positions in '1,2,3,4' (a bare list gives mx,my,mz; "
            "name other roles, e.g. t=1,ax=5)");
  EXPECT_EQ(error("2,x3,4"),
            "--columns: 'x3' is not role=column (e.g. mx=MagX) nor a position (e.g. 2,3,4)");
}

TEST_F(CsvTest, PositionalLayoutSingleAndArray) {
  {
    CsvReader r(file("0.1,10,20,30,0,0,1\n"), true);
    const Layout L = detect_layout(r, std::string("2,3,4,t=1,ax=5,ay=6,az=7"));
    EXPECT_FALSE(L.array);
    EXPECT_EQ(L.mag[0], (std::array<std::size_t, 3>{1, 2, 3}));
    EXPECT_EQ(*L.t, 0u);
    EXPECT_EQ(*L.acc, (std::array<std::size_t, 3>{4, 5, 6}));
    EXPECT_EQ(L.describe(r.header()), "2,3,4");
  }
  {
    CsvReader r(file("1 2 3 4 5 6\n"), true);
    const Layout L = detect_layout(r, std::string("m1_x=1,m1_y=2,m1_z=3,m0_x=4,m0_y=5,m0_z=6"));
    EXPECT_TRUE(L.array);
    ASSERT_EQ(L.sensors(), 2);
    EXPECT_EQ(L.mag[0], (std::array<std::size_t, 3>{3, 4, 5}));
    EXPECT_EQ(L.mag[1], (std::array<std::size_t, 3>{0, 1, 2}));
  }
  const std::string p = (dir / "t.csv").string();
  auto detect = [&](const std::string& text, const std::string& cols) {
    return error_of([&] {
      CsvReader r(file(text), positional_columns(cols));
      (void)detect_layout(r, cols);
    });
  };
  EXPECT_EQ(detect("\n1,2,3,4,5\n", "2,3,9"),
            p + ":2:10: --columns gives mz position 9, beyond the 5 fields of the first line "
                "'1,2,3,4,5'");
  EXPECT_EQ(detect("1,2,3,4,5\n", "2,2,4"),
            "--columns: column '2' is given two roles ('mx' and 'my')");
  EXPECT_EQ(detect("1,2,3,4,5\n", "mx=2,my=3"),
            p + ":1:1: the header has no complete magnetometer triple: mz is missing (header: "
                "'1,2,3,4,5') (expected mx,my,mz or m<i>_x,m<i>_y,m<i>_z for i = 0..N-1)");
}

// ---- autopilot exports of calibrated values --------------------------------------------

TEST_F(CsvTest, CalibratedAutopilotColumnsAreNamed) {
  auto warning = [&](const std::string& header) {
    CsvReader r(file(header + "\n"));
    return calibrated_export_warning(r).value_or("");
  };
  const std::string p = (dir / "t.csv").string();
  const std::string tail =
      ", which the autopilot has already calibrated; calibration needs raw sensor values, e.g. "
      "ArduPilot's MAG.MagX minus its offsets, or PX4's sensor_mag";
  EXPECT_EQ(warning("TimeUS,MAG.MagX,MAG.MagY,MAG.MagZ"),
            p + ":1:8: column 'MAG.MagX' looks like ArduPilot's MAG.MagX" + tail);
  EXPECT_EQ(warning("timestamp,MAG2_MagX,MAG2_MagY,MAG2_MagZ"),
            p + ":1:11: column 'MAG2_MagX' looks like ArduPilot's MAG.MagX" + tail);
  // mavlogdump's CSV of the MAG message alone: bare names, with the offsets beside them.
  EXPECT_EQ(warning("TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ"),
            p + ":1:10: column 'MagX' looks like ArduPilot's MAG.MagX" + tail);
  EXPECT_EQ(warning("timestamp,magnetometer_ga[0],magnetometer_ga[1],magnetometer_ga[2]"),
            p + ":1:11: column 'magnetometer_ga[0]' looks like PX4's magnetometer_ga" + tail);
  // Raw values, and names that only look alike, are not warned of.
  EXPECT_EQ(warning("MagX,MagY,MagZ"), "");
  EXPECT_EQ(warning("timestamp,device_id,x,y,z,temperature"), "");  // PX4's sensor_mag
  EXPECT_EQ(warning("t,mx,my,mz,imagx"), "");
  CsvReader headerless(file("1,2,3\n"), true);
  EXPECT_FALSE(calibrated_export_warning(headerless));
}

}  // namespace
}  // namespace magarray::tool::test
