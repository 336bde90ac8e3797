#!/usr/bin/env bash
# Builds the Cortex-M4F firmware, checks it links heap-free, runs it under QEMU
# (netduinoplus2, an STM32F405) and compares its calibration with the host's.
# Exit 77 (ctest: skipped) only when the cross tools are absent, and never under CI=true:
# there a missing tool fails the test.
set -euo pipefail
src="$1" work="$2" host_ref="$3" compare="$4" samples_dir="$5" magarray_inc="$6" eigen_inc="$7"

for tool in arm-none-eabi-g++ arm-none-eabi-nm arm-none-eabi-size qemu-system-arm; do
  if ! command -v "$tool" >/dev/null 2>&1; then
    echo "$tool not found (install gcc-arm-none-eabi, libnewlib-arm-none-eabi, libstdc++-arm-none-eabi-newlib, qemu-system-arm; scripts/deps does)"
    if [ "${CI:-}" = "true" ]; then echo "FAILED: CI=true, and a test is never skipped there"; exit 1; fi
    echo "SKIPPED"
    exit 77
  fi
done

rm -rf "$work" && mkdir -p "$work"
cmake -S "$src/target" -B "$work/build" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_TOOLCHAIN_FILE="$src/target/arm-none-eabi.cmake" \
  -DMAGARRAY_INCLUDE_DIR="$magarray_inc" -DEIGEN3_INCLUDE_DIR="$eigen_inc" \
  -DSAMPLES_DIR="$samples_dir" >"$work/configure.log"
cmake --build "$work/build" >"$work/build.log" || { cat "$work/build.log"; exit 1; }
elf="$work/build/magarray_fw.elf"

echo "== footprint =="
arm-none-eabi-size -A "$elf" | grep -E "^\.(isr_vector|text|ARM.exidx|init_array|data|bss) " || true
arm-none-eabi-size "$elf"

echo "== heap check =="
if arm-none-eabi-nm -C "$elf" | grep -E " (malloc|free|calloc|realloc|_malloc_r|_free_r|_sbrk|_sbrk_r|operator new|operator delete)"; then
  echo "FAIL: the firmware links a heap allocator"
  exit 1
fi
echo "no malloc/free/new/delete/sbrk symbols"

echo "== QEMU run =="
# Semihosting console output goes to QEMU's stderr.
timeout 300 qemu-system-arm -M netduinoplus2 -nographic -icount shift=0 \
  -semihosting-config enable=on,target=native -kernel "$elf" 2>"$work/target.txt" </dev/null
cat "$work/target.txt"
"$host_ref" >"$work/host.txt"

echo "== target vs host =="
"$compare" "$work/host.txt" "$work/target.txt"

loop=$(awk '$1=="ticks.loop_100000_instructions"{print $2}' "$work/target.txt")
n=$(awk '$1=="samples"{print $2}' "$work/target.txt")
for est in akf_update akf_ud_update consistent_add; do
  t=$(awk -v k="ticks.${est}_total" '$1==k{print $2}' "$work/target.txt")
  awk -v t="$t" -v l="$loop" -v n="$n" -v e="$est" \
    'BEGIN{printf "%s: %.0f instructions per call (QEMU -icount, SysTick calibrated by a known loop)\n", e, t/l*100000/n}'
done
t=$(awk '$1=="ticks.akf_calibration_once"{print $2}' "$work/target.txt")
awk -v t="$t" -v l="$loop" 'BEGIN{printf "akf_calibration: %.0f instructions, once (the information form solves x̂ from its sums)\n", t/l*100000}'
# The built-in sample sequence (samples.inc) is read-only data: its size, from the symbol table.
table_hex=$(arm-none-eabi-nm -S -C "$elf" | awk '$4 == "samples" && $3 ~ /^[tTrR]$/ {v = $2} END {print v}')
table=$(( 16#${table_hex:-0} ))
text=$(arm-none-eabi-size -A "$elf" | awk '$1==".text"||$1==".rodata"{s+=$2} END{print s}')
echo "flash (.text + .rodata): $text B; the sample table: $table B; without it: $(( text - table )) B"
