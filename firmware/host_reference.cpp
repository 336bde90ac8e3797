// Host run of the firmware workload on the same samples, for comparison with the Cortex-M4F output.
#include "workload.hpp"

#include <cstdio>

#include "samples.inc"

namespace {
struct StdoutSink {
  void write(const char* s) { std::fputs(s, stdout); }
};
}  // namespace

int main() {
  StdoutSink out;
  return magarray::firmware::run(samples, sample_count, out, [] { return std::uint32_t{0}; });
}
