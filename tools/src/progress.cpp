// The stderr progress bar (see progress.hpp).
#include "progress.hpp"

#include <unistd.h>

#include <algorithm>
#include <cstdio>

namespace magarray::tool {

bool stderr_is_tty() { return ::isatty(2) == 1; }

void Progress::update(double fraction) {
  if (!enabled_) return;
  const auto now = std::chrono::steady_clock::now();
  const int percent = static_cast<int>(std::clamp(fraction, 0.0, 1.0) * 100.0);
  if (percent == last_percent_) return;
  if (drawn_ && now - last_ < std::chrono::milliseconds(100) && percent < 100) return;
  last_ = now;
  last_percent_ = percent;
  draw(fraction);
}

void Progress::relabel(std::string label) {
  if (enabled_ && drawn_) draw(1.0), std::fputc('\n', stderr);
  label_ = std::move(label);
  drawn_ = false;
  last_percent_ = -1;
}

void Progress::finish() {
  if (!enabled_ || !drawn_) return;
  draw(1.0);
  std::fputc('\n', stderr);
  std::fflush(stderr);
  drawn_ = false;
}

void Progress::draw(double fraction) {
  constexpr int width = 30;
  const double f = std::clamp(fraction, 0.0, 1.0);
  const int filled = static_cast<int>(f * width);
  std::string bar(static_cast<std::size_t>(filled), '#');
  bar.append(static_cast<std::size_t>(width - filled), '.');
  std::fprintf(stderr, "\r%s [%s] %3d%%", label_.c_str(), bar.c_str(), static_cast<int>(f * 100.0));
  std::fflush(stderr);
  drawn_ = true;
}

}  // namespace magarray::tool
