// The report's page in a real browser: Debian's headless Chromium loads DIR/index.html of a
// simulated log, the page's own self-check must pass, and a screenshot must show every panel
// drawn (decoded by png_regions.py). Without chromium the test is skipped, except under
// CI=true, where it fails.
#include "cli_util.hpp"

#include <nlohmann/json.hpp>

#include <sys/stat.h>

#include <chrono>
#include <map>

namespace magarray::tool::test {
namespace {

/// Debian's chromium, or the browser MAGARRAY_CHROMIUM names.
std::string chromium_path() {
  const char* env = std::getenv("MAGARRAY_CHROMIUM");
  return env != nullptr && *env != '\0' ? env : "/usr/bin/chromium";
}

bool executable(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0 && S_ISREG(st.st_mode) && ::access(path.c_str(), X_OK) == 0;
}

/// Runs `cmd` (sh) with stdout and stderr to `log`; its exit status.
int run_shell(const std::string& cmd, const fs::path& log) {
  const int status = std::system((cmd + " >" + shell_quote(log.string()) + " 2>&1").c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

/// The value of attribute `name` on the dumped <body>, or "" when it has none.
std::string body_attribute(const std::string& dom, const std::string& name) {
  const auto body = dom.find("<body");
  if (body == std::string::npos) return "";
  const auto end = dom.find('>', body);
  const std::string tag = dom.substr(body, end - body);
  const auto a = tag.find(" " + name + "=\"");
  if (a == std::string::npos) return "";
  const auto v = a + name.size() + 3;
  return tag.substr(v, tag.find('"', v) - v);
}

struct Region {
  int distinct = 0;
  long ink = 0, chromatic = 0, pixels = 0;
};

class Browser : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!executable(chromium_path()))
      SKIP_UNLESS_CI(chromium_path() +
                     " not found: the page's browser test needs Debian's chromium (scripts/deps)");
    if (std::system("command -v python3 >/dev/null 2>&1") != 0)
      SKIP_UNLESS_CI("python3 not found: it decodes the screenshot (scripts/deps)");
  }

  /// Chromium on `page` (headless, a fresh profile, no network services): `extra` is
  /// --dump-dom or --screenshot=FILE. Its stdout.
  std::string chromium(const fs::path& page, const std::string& extra, const std::string& tag) {
    const fs::path profile = dir / ("profile-" + tag);
    const fs::path out = dir / ("chromium-" + tag + ".out");
    const std::string cmd =
        "timeout 60 " + shell_quote(chromium_path()) +
        " --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=1280,1600"
        " --no-first-run --disable-background-networking --disable-component-update"
        " --disable-sync --disable-extensions --disable-default-apps --user-data-dir=" +
        shell_quote(profile.string()) + " " + extra + " " +
        shell_quote("file://" + fs::absolute(page).string());
    const int rc = std::system((cmd + " >" + shell_quote(out.string()) + " 2>" +
                                shell_quote((dir / ("chromium-" + tag + ".err")).string()))
                                   .c_str());
    EXPECT_EQ(WIFEXITED(rc) ? WEXITSTATUS(rc) : -1, 0)
        << cmd << "\n"
        << read_text(dir / ("chromium-" + tag + ".err"));
    return read_text(out);
  }

  /// The figures png_regions.py gives for each panel rectangle of the page.
  std::map<std::string, Region> regions(const fs::path& shot, const std::string& panels) {
    const fs::path out = dir / "regions.txt";
    EXPECT_EQ(run_shell("python3 " + shell_quote(MAGARRAY_PNG_REGIONS) + " " +
                            shell_quote(shot.string()) + " " + shell_quote(panels),
                        out),
              0)
        << read_text(out);
    std::map<std::string, Region> r;
    std::istringstream in(read_text(out));
    std::string name;
    Region g;
    while (in >> name >> g.distinct >> g.ink >> g.chromatic >> g.pixels) r[name] = g;
    return r;
  }

  /// Loads DIR/index.html twice (DOM, screenshot) and checks the self-check and each panel
  /// in `expected` on the screenshot.
  void check_page(const fs::path& report, const std::vector<std::string>& expected,
                  const std::string& tag) {
    const auto start = std::chrono::steady_clock::now();
    const std::string dom = chromium(report / "index.html", "--dump-dom", tag + "-dom");
    EXPECT_EQ(body_attribute(dom, "data-selfcheck"), "pass") << dom.substr(0, 2000);
    const std::string panels = body_attribute(dom, "data-panels");
    const fs::path shot = dir / (tag + ".png");
    chromium(report / "index.html", "--screenshot=" + shell_quote(shot.string()), tag + "-shot");
    ASSERT_TRUE(fs::exists(shot)) << tag;
    const auto r = regions(shot, panels);
    for (const auto& name : expected) {
      ASSERT_TRUE(r.count(name)) << name << " not among the panels '" << panels << "'";
      const Region& g = r.at(name);
      // A panel that drew nothing is one colour; one that drew only its frame and labels is
      // grey. Each must show data: many colours, ink on a fair part of it, and (but for the
      // summary's text) coloured pixels.
      EXPECT_GT(g.pixels, 40000) << name << ": the panel is too small on the page";
      EXPECT_GE(g.distinct, 40) << name;
      EXPECT_GT(g.ink, g.pixels / 50) << name;
      if (name != "summary") {  // the table is text
        EXPECT_GT(g.chromatic, 1000) << name;
      }
    }
    EXPECT_EQ(r.size(), expected.size()) << panels;
    const double s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    std::printf("browser: %s: self-check and screenshot in %.1f s\n", tag.c_str(), s);
  }

  TempDir dir;
};

TEST_F(Browser, CalibratedReportDrawsEveryPanel) {
  const std::string log = (dir / "sim.csv").string(), cal = (dir / "c.json").string();
  ASSERT_EQ(run_magarray({"simulate", "--scenario", "full-sphere", "--sensors", "1", "--samples",
                          "3000", "--accelerometer", "-o", log})
                .code,
            0);
  const RunResult c = run_magarray({"calibrate", log, "--unit", "mG", "-o", cal, "-q"});
  ASSERT_EQ(c.code, 0) << c.err;
  const RunResult r = run_magarray({"report", log, "-c", cal, "-o", (dir / "rep").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  check_page(dir / "rep", {"summary", "raw3d", "cal3d", "coverage", "residual", "magnitude"},
             "calibrated");
}

TEST_F(Browser, CoverageOnlyReportDrawsItsPanels) {
  // The paper's ±20° tilt: a partial coverage, most bins never visited.
  const std::string log = (dir / "tilt.csv").string();
  ASSERT_EQ(run_magarray({"simulate", "--sensors", "1", "--samples", "2000", "-o", log}).code, 0);
  const RunResult r = run_magarray({"report", log, "-o", (dir / "motion").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  check_page(dir / "motion", {"summary", "raw3d", "coverage", "magnitude"}, "coverage-only");
}

TEST_F(Browser, HostileTextDoesNotBreakThePage) {
  // Text from the files that would end the data's <script> and run its own: the page must
  // still pass its self-check, and no element of that text may appear.
  const std::string log = (dir / "a<b>&'\".csv").string(), cal = (dir / "c.json").string();
  ASSERT_EQ(run_magarray({"simulate", "--scenario", "full-sphere", "--sensors", "1", "--samples",
                          "800", "-o", log})
                .code,
            0);
  ASSERT_EQ(run_magarray({"calibrate", log, "-o", cal, "-q"}).code, 0);
  nlohmann::json j = nlohmann::json::parse(read_text(cal));
  j["method"] = "</script><script>document.body.dataset.selfcheck='pwned'</script><b id=evil>";
  j["unit"] = "<img src=x onerror=\"document.title='pwned'\">";
  write_text(cal, j.dump(2));
  const RunResult r = run_magarray({"report", log, "-c", cal, "-o", (dir / "rep").string()});
  ASSERT_EQ(r.code, 0) << r.err;
  const std::string dom = chromium(dir / "rep" / "index.html", "--dump-dom", "hostile");
  EXPECT_EQ(body_attribute(dom, "data-selfcheck"), "pass") << dom.substr(0, 2000);
  EXPECT_FALSE(contains(dom, "id=\"evil\"")) << dom.substr(0, 2000);
  EXPECT_FALSE(contains(dom, "<img")) << dom.substr(0, 2000);
  EXPECT_FALSE(contains(dom, "<title>pwned")) << dom.substr(0, 2000);
  EXPECT_TRUE(contains(dom, "&lt;/script&gt;&lt;script&gt;")) << "the method is shown as text";
}

}  // namespace
}  // namespace magarray::tool::test
