# Cortex-M4F firmware running magarray's float estimators (cross-compiled; see ../run_test.sh).
cmake_minimum_required(VERSION 3.16)
project(magarray_firmware LANGUAGES CXX)

set(MAGARRAY_INCLUDE_DIR "" CACHE PATH "magarray's include directory")
set(EIGEN3_INCLUDE_DIR "" CACHE PATH "Eigen 3.4 include directory")
set(SAMPLES_DIR "" CACHE PATH "directory holding the generated samples.inc")

set(MCU_FLAGS -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard)
add_executable(magarray_fw.elf startup.cpp main.cpp)
target_include_directories(magarray_fw.elf PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/..
  ${MAGARRAY_INCLUDE_DIR} ${SAMPLES_DIR})
target_include_directories(magarray_fw.elf SYSTEM PRIVATE ${EIGEN3_INCLUDE_DIR})
target_compile_features(magarray_fw.elf PRIVATE cxx_std_17)
# No exceptions, no RTTI; -ffp-contract=off so no fused multiply-add changes the
# rounding with respect to the host reference. Eigen's asserts off; fixed sizes
# only, and EIGEN_NO_MALLOC turns any heap use by Eigen into a failure.
target_compile_options(magarray_fw.elf PRIVATE ${MCU_FLAGS} -O2 -g -fno-exceptions -fno-rtti
  -ffp-contract=off -ffunction-sections -fdata-sections -fno-threadsafe-statics
  -Wall -Wextra -Werror)
target_compile_definitions(magarray_fw.elf PRIVATE EIGEN_NO_DEBUG EIGEN_NO_MALLOC NDEBUG)
target_link_options(magarray_fw.elf PRIVATE ${MCU_FLAGS} -nostartfiles --specs=nano.specs
  -Wl,--gc-sections -Wl,-Map=magarray_fw.map
  -T ${CMAKE_CURRENT_SOURCE_DIR}/stm32f405.ld)
