// The `magarray` command-line program: calibrate, apply, heading, simulate, report, export,
// live.
#include "atomic_file.hpp"
#include "cli.hpp"
#include "commands.hpp"
#include "errors.hpp"

#include <cstdio>
#include <exception>

using namespace magarray::tool;

namespace {

/// The exit code once standard output is flushed and closed: a write to it that failed
/// (a full disk, a closed pipe with SIGPIPE ignored) is a failure, never exit code 0.
int finish(int code) {
  if (const auto lost = close_standard_output()) {
    std::fprintf(stderr, "magarray: failure: %s\n", lost->c_str());
    return code == exit_ok ? exit_failure : code;
  }
  return code;
}

}  // namespace

int main(int argc, char** argv) {
  install_signal_cleanup();  // before any temporary file exists
  CommandLine cl;
  std::string message;
  bool to_stdout = false;
  if (const int code = parse_command_line(argc, argv, cl, message, to_stdout); code >= 0) {
    std::fputs(message.c_str(), to_stdout ? stdout : stderr);
    return finish(code);
  }
  try {
    switch (cl.command) {
      case Command::calibrate: run_calibrate(cl.calibrate); break;
      case Command::apply: run_apply(cl.apply); break;
      case Command::heading: run_heading(cl.heading); break;
      case Command::simulate: run_simulate(cl.simulate); break;
      case Command::report: run_report(cl.report); break;
      case Command::export_: run_export(cl.export_); break;
      case Command::live: run_live(cl.live); break;
      case Command::none: return exit_bad_input;
    }
    return finish(exit_ok);
  } catch (const InputError& e) {
    std::fprintf(stderr, "magarray: error: %s\n", e.what());
    return exit_bad_input;
  } catch (const RefusedError& e) {
    std::fprintf(stderr, "magarray: refused: %s\n", e.what());
    return exit_refused;
  } catch (const SystemError& e) {
    std::fprintf(stderr, "magarray: failure: %s\n", e.what());
    return exit_failure;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "magarray: failure: %s\n", e.what());
    return exit_failure;
  }
}
