// The command line of `magarray`: its commands, their options and the checks on every value.
#pragma once

#include "commands.hpp"

#include <string>
#include <vector>

namespace magarray::tool {

/// Which command the command line names.
enum class Command { none, calibrate, apply, heading, simulate, report, export_, live };

/// Every command's options, filled by parse_command_line().
struct CommandLine {
  Command command = Command::none;
  CalibrateOptions calibrate;
  ApplyOptions apply;
  HeadingOptions heading;
  SimulateOptions simulate;
  ReportOptions report;
  ExportOptions export_;
  LiveOptions live;
};

/// Parses argv into `cl`. Every numeric option is checked here, before any file is
/// touched: its text must be a whole number in its documented range (no NaN, Inf, empty
/// text or "+-5"). Returns -1 when a command is to run; otherwise the exit code (0 for
/// --help and --version, exit_bad_input for a usage error) with the text to print in
/// `message`: to stdout when `to_stdout`, else to stderr.
int parse_command_line(int argc, const char* const* argv, CommandLine& cl, std::string& message,
                       bool& to_stdout);

}  // namespace magarray::tool
