// Cortex-M4F firmware: runs the float AKF and consistent estimator, prints over semihosting.
#include "workload.hpp"

#include "samples.inc"

extern "C" void semihost_write0(const char* s);

namespace {

struct SemihostSink {
  void write(const char* s) { semihost_write0(s); }
};

volatile std::uint32_t* const SYST_CSR = reinterpret_cast<volatile std::uint32_t*>(0xE000E010u);
volatile std::uint32_t* const SYST_RVR = reinterpret_cast<volatile std::uint32_t*>(0xE000E014u);
volatile std::uint32_t* const SYST_CVR = reinterpret_cast<volatile std::uint32_t*>(0xE000E018u);

std::uint32_t systick() { return *SYST_CVR; }

// Ticks for a loop of a known number of instructions: under `qemu -icount
// shift=0` (one instruction per virtual ns) this converts ticks to instructions.
std::uint32_t calibration_loop_ticks(std::uint32_t iterations) {
  const std::uint32_t t0 = systick();
  std::uint32_t r = iterations;
  __asm__ volatile("1: subs %0, #1\n bne 1b" : "+r"(r));  // 2 instructions per turn
  return (t0 - systick()) & 0xFFFFFFu;
}

}  // namespace

int main() {
  *SYST_RVR = 0xFFFFFFu;
  *SYST_CVR = 0u;
  *SYST_CSR = 5u;  // enable, processor clock, no interrupt
  SemihostSink out;
  magarray::firmware::Printer<SemihostSink> p(out);
  p.text("magarray Cortex-M4F firmware\n");
  p.count("ticks.loop_100000_instructions", calibration_loop_ticks(50000u));
  return magarray::firmware::run(samples, sample_count, out, systick);
}
