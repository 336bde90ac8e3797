# libFuzzer targets (clang only), built with MAGARRAY_BUILD_FUZZERS=ON. fuzz/run builds
# and runs them on a copy of their seed corpus (fuzz/corpus/<name>/).
if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "MAGARRAY_BUILD_FUZZERS needs clang (libFuzzer); this build uses "
    "${CMAKE_CXX_COMPILER_ID} ${CMAKE_CXX_COMPILER}. Configure a separate build directory with "
    "CC=clang CXX=clang++ (Debian: clang, libclang-rt-14-dev), e.g. fuzz/run.")
endif()

find_package(nlohmann_json 3.10 REQUIRED)
find_package(CLI11 2.1 REQUIRED)

# Coverage for libFuzzer and the sanitizers on everything that is fuzzed; -UNDEBUG keeps
# MAGARRAY_ASSERT and Eigen's index checks live whatever the build type. Line tables are
# all a stack trace needs, and full debug information doubles the build time.
set(MAGARRAY_FUZZ_FLAGS -fsanitize=address,undefined -fno-sanitize-recover=all
  -fno-omit-frame-pointer -UNDEBUG -gline-tables-only)
add_library(magarray_fuzz_options INTERFACE)
target_compile_options(magarray_fuzz_options INTERFACE ${MAGARRAY_FUZZ_FLAGS} -fsanitize=fuzzer-no-link
  -fsanitize-coverage-ignorelist=${CMAKE_CURRENT_SOURCE_DIR}/coverage_ignorelist.txt)
target_link_options(magarray_fuzz_options INTERFACE -fsanitize=address,undefined)

# The parts of the command-line program the CSV and JSON targets drive (reading, column
# detection, `calibrate`, the JSON format, the exports), compiled here with the fuzzing
# instrumentation; the program itself is not needed. Its estimators are those of the
# tree; ML (Ceres) is left out: `method=ml` is then refused as in any build without Ceres.
set(_tool ${PROJECT_SOURCE_DIR}/tools/src)
include(${PROJECT_SOURCE_DIR}/cmake/MagarrayWmmCoefficients.cmake)
magarray_wmm_coefficients(_wmm_source)
add_library(magarray_fuzz_tool STATIC
  ${_tool}/atomic_file.cpp ${_tool}/axes_text.cpp ${_tool}/cli.cpp ${_tool}/cmd_calibrate.cpp ${_tool}/csv.cpp
  ${_tool}/export.cpp ${_tool}/fit.cpp ${_tool}/imu.cpp ${_tool}/json_io.cpp ${_tool}/layout.cpp ${_tool}/log.cpp
  ${_tool}/progress.cpp ${_tool}/quality.cpp ${_tool}/spool.cpp ${_tool}/wmm.cpp ${_wmm_source})
# read_log is instantiated for every sensor count 1..64: at -O1 under the sanitizers it is
# the longest compile of the fuzz build, and its per-row work needs no optimizer.
set_source_files_properties(${_tool}/log.cpp PROPERTIES COMPILE_OPTIONS -O0)
target_include_directories(magarray_fuzz_tool PUBLIC ${_tool})
target_link_libraries(magarray_fuzz_tool PUBLIC magarray::magarray nlohmann_json::nlohmann_json
  magarray_fuzz_options PRIVATE CLI11::CLI11)

set(MAGARRAY_FUZZERS fuzz_csv fuzz_json fuzz_cli fuzz_akf fuzz_consistent fuzz_array
  fuzz_alignment)
foreach(name ${MAGARRAY_FUZZERS})
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE magarray::magarray magarray_fuzz_options magarray_dev_options)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
endforeach()
target_link_libraries(fuzz_csv PRIVATE magarray_fuzz_tool)
target_link_libraries(fuzz_json PRIVATE magarray_fuzz_tool)
target_link_libraries(fuzz_cli PRIVATE magarray_fuzz_tool)
add_custom_target(fuzzers DEPENDS ${MAGARRAY_FUZZERS})
