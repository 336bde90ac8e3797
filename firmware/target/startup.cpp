// Reset handler, vector table and semihosting output for the Cortex-M4F test firmware.
#include <cstdint>

extern "C" {
extern std::uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern void (*__init_array_start[])();
extern void (*__init_array_end[])();
int main();

// ARM semihosting: r0 = operation, r1 = argument block, trapped by BKPT 0xAB.
static int semihost(int op, const void* arg) {
  register int r0 __asm__("r0") = op;
  register const void* r1 __asm__("r1") = arg;
  __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}

void semihost_write0(const char* s) { semihost(0x04, s); }  // SYS_WRITE0

[[noreturn]] void semihost_exit(int code) {
  // SYS_EXIT with ADP_Stopped_ApplicationExit (0x20026) means success; any other
  // reason (ADP_Stopped_RunTimeErrorUnknown, 0x20023) makes QEMU exit with 1.
  semihost(0x18, reinterpret_cast<const void*>(code == 0 ? 0x20026 : 0x20023));
  for (;;) {}
}

[[noreturn]] void Reset_Handler() {
  // Grant full access to the FPU (CP10, CP11) before any float instruction.
  volatile std::uint32_t* const CPACR = reinterpret_cast<volatile std::uint32_t*>(0xE000ED88u);
  *CPACR |= (0xFu << 20);
  __asm__ volatile("dsb\n isb" ::: "memory");
  // .data from its load address in flash, .bss zeroed.
  for (std::uint32_t *src = &_sidata, *dst = &_sdata; dst < &_edata;) *dst++ = *src++;
  for (std::uint32_t* dst = &_sbss; dst < &_ebss;) *dst++ = 0;
  for (auto f = __init_array_start; f < __init_array_end; ++f) (*f)();
  semihost_exit(main());
}

[[noreturn]] void Default_Handler() {
  semihost_write0("fault\n");
  semihost_exit(1);
}

// SysTick, used to time one update under `qemu -icount`.
volatile std::uint32_t systick_wraps = 0;
void SysTick_Handler() { ++systick_wraps; }

__attribute__((section(".isr_vector"), used)) void (*const vector_table[16])() = {
    reinterpret_cast<void (*)()>(&_estack),
    Reset_Handler,
    Default_Handler,
    Default_Handler,
    Default_Handler,
    Default_Handler,
    Default_Handler,
    nullptr,
    nullptr,
    nullptr,
    nullptr,
    Default_Handler,
    Default_Handler,
    nullptr,
    Default_Handler,
    SysTick_Handler};

// Called by the C++ runtime on a pure virtual call or a failed Eigen check; never expected.
void __cxa_pure_virtual() { Default_Handler(); }
void abort() { Default_Handler(); }
}
