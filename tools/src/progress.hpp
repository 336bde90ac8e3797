// A one-line progress bar on stderr, drawn only when stderr is a terminal.
#pragma once

#include <chrono>
#include <string>

namespace magarray::tool {

/// Rows above which reading a file shows a progress bar (ML always shows one).
inline constexpr double progress_rows_threshold = 1e5;

/// True when file descriptor 2 is a terminal.
bool stderr_is_tty();

/// Draws "label [#####.....]  45%" with carriage returns, at most ~10 times a
/// second. Disabled instances do nothing, so callers never test.
class Progress {
 public:
  Progress() = default;
  Progress(std::string label, bool enabled) : label_(std::move(label)), enabled_(enabled) {}
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;
  ~Progress() { finish(); }

  bool enabled() const { return enabled_; }
  /// Redraws for a fraction in [0, 1] of the work done.
  void update(double fraction);
  /// Starts a new phase with another label (the bar restarts at 0).
  void relabel(std::string label);
  /// Draws 100% and ends the line.
  void finish();

 private:
  void draw(double fraction);
  std::string label_;
  bool enabled_ = false;
  bool drawn_ = false;
  int last_percent_ = -1;
  std::chrono::steady_clock::time_point last_{};
};

}  // namespace magarray::tool
