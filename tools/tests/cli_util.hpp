// Helpers for the command-line tests: run `magarray`, read and write files, temp dirs.
#pragma once

#include "errors.hpp"

#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <charconv>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

/// Skips the test for a missing tool, except under CI=true, where nothing may be skipped
/// because a tool is missing: the test fails instead.
#define SKIP_UNLESS_CI(why)                                                         \
  do {                                                                              \
    const char* ci = std::getenv("CI");                                             \
    if (ci != nullptr && std::string(ci) == "true") FAIL() << "CI=true: " << (why); \
    GTEST_SKIP() << (why);                                                          \
  } while (false)

namespace magarray::tool::test {

namespace fs = std::filesystem;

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

struct RunResult {
  int code = -1;
  std::string out, err;
};

inline std::string shell_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

inline std::string read_text(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

inline void write_text(const fs::path& p, const std::string& s) {
  std::ofstream out(p, std::ios::binary);
  out << s;
}

/// A fresh directory under the build tree's temp area, removed at the end.
class TempDir {
 public:
  TempDir() {
    std::string tmpl = (fs::temp_directory_path() / "magarray-cli-XXXXXX").string();
    std::vector<char> buf(tmpl.begin(), tmpl.end());
    buf.push_back('\0');
    if (!::mkdtemp(buf.data())) std::abort();
    path_ = buf.data();
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  fs::path operator/(const std::string& name) const { return path_ / name; }
  const fs::path& path() const { return path_; }
  /// Names of files whose name holds ".tmp." (left-over temporaries).
  std::vector<std::string> temporaries() const {
    std::vector<std::string> t;
    for (const auto& e : fs::recursive_directory_iterator(path_))
      if (e.path().filename().string().find(".tmp.") != std::string::npos)
        t.push_back(e.path().string());
    return t;
  }

 private:
  fs::path path_;
};

#ifdef MAGARRAY_CLI_PATH
/// Runs `command` through the shell with stdout and stderr captured; `stdin_redirect` follows
/// the command (" </dev/null", or "" when a pipe in it feeds the program).
inline RunResult run_captured(std::string command, const std::string& stdin_redirect) {
  static int counter = 0;
  const fs::path base =
      fs::temp_directory_path() /
      ("magarray-cli-run-" + std::to_string(::getpid()) + "-" + std::to_string(counter++));
  command += " >" + shell_quote(base.string() + ".out") + " 2>" +
             shell_quote(base.string() + ".err") + stdin_redirect;
  const int status = std::system(command.c_str());
  RunResult r;
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  r.out = read_text(base.string() + ".out");
  r.err = read_text(base.string() + ".err");
  std::error_code ec;
  fs::remove(base.string() + ".out", ec);
  fs::remove(base.string() + ".err", ec);
  return r;
}

/// Runs the magarray binary with `args`; stdout and stderr captured.
inline RunResult run_magarray(const std::vector<std::string>& args,
                              const std::string& prefix = "") {
  std::string cmd = prefix + shell_quote(MAGARRAY_CLI_PATH);
  for (const auto& a : args) cmd += " " + shell_quote(a);
  return run_captured(cmd, " </dev/null");
}
#endif

/// Shortest text that reads back as the same double (as the program writes numbers).
inline std::string num(double v) {
  char buf[64];
  return std::string(buf, std::to_chars(buf, buf + sizeof buf, v).ptr);
}

/// The text before the first line break (a message's first line).
inline std::string first_line(const std::string& s) { return s.substr(0, s.find('\n')); }

inline bool contains(const std::string& hay, const std::string& needle) {
  return hay.find(needle) != std::string::npos;
}

}  // namespace magarray::tool::test
