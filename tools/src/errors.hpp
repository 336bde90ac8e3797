// Error types of the magarray command-line program and the exit codes they map to.
#pragma once

#include <stdexcept>
#include <string>

namespace magarray::tool {

/// Exit codes of `magarray` (documented in the README).
enum ExitCode : int {
  exit_ok = 0,
  exit_failure = 1,    ///< an I/O or system failure (disk full, gnuplot missing)
  exit_bad_input = 2,  ///< malformed input file or bad usage: nothing was written
  exit_refused = 3,    ///< the data are valid but cannot be calibrated (too little motion)
};

/// Bad input or usage. The message already names file, line, column and the text.
struct InputError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// Valid data that do not determine a calibration (weak motion, fit failed).
struct RefusedError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// System failure: cannot write a file, cannot run gnuplot.
struct SystemError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// `text` quoted for a message, with control and non-ASCII bytes as \xNN and
/// long text cut, so a message is always one readable line.
std::string quote(const std::string& text, std::size_t max_len = 40);

}  // namespace magarray::tool
