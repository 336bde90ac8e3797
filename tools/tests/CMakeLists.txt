# Unit tests of the program's pieces (C++) and command-line tests of `magarray` itself.
find_package(GTest REQUIRED)

magarray_add_test(NAME test_tool_csv SOURCES test_csv.cpp LIBS magarray_tool LABELS cli)
magarray_add_test(NAME test_tool_json SOURCES test_json.cpp LIBS magarray_tool LABELS cli)
magarray_add_test(NAME test_tool_export SOURCES test_export.cpp LIBS magarray_tool LABELS cli)
magarray_add_test(NAME test_tool_wmm SOURCES test_wmm.cpp LIBS magarray_tool LABELS cli)
target_compile_definitions(test_tool_wmm PRIVATE MAGARRAY_DATA_DIR="${PROJECT_SOURCE_DIR}/data")

magarray_add_test(NAME test_cli SOURCES test_cli.cpp test_frames.cpp LIBS magarray_tool LABELS cli TIMEOUT 900)
target_compile_definitions(test_cli PRIVATE MAGARRAY_CLI_PATH="$<TARGET_FILE:magarray_cli>"
  MAGARRAY_DATA_DIR="${PROJECT_SOURCE_DIR}/data")
add_dependencies(test_cli magarray_cli)

# calibrate with accelerometer columns (the accelerometer and alignment blocks) and
# `magarray heading`, on the dwell simulation (8 seeds of 7000 rows: a few seconds).
magarray_add_test(NAME test_cli_heading SOURCES test_cli_heading.cpp LIBS magarray_tool LABELS cli)
target_compile_definitions(test_cli_heading PRIVATE MAGARRAY_CLI_PATH="$<TARGET_FILE:magarray_cli>")
add_dependencies(test_cli_heading magarray_cli)

# `magarray live`: streams through standard input (test_cli_live), the terminal view through
# tmux (test_live_tmux.py, exit code 77: skipped when tmux is missing, but under CI=true) and a
# serial device (test_live_serial.py).
magarray_add_test(NAME test_cli_live SOURCES test_cli_live.cpp LIBS magarray_tool LABELS cli)
target_compile_definitions(test_cli_live PRIVATE MAGARRAY_CLI_PATH="$<TARGET_FILE:magarray_cli>")
add_dependencies(test_cli_live magarray_cli)
find_package(Python3 COMPONENTS Interpreter)
if(Python3_Interpreter_FOUND)
  add_test(NAME test_live_tmux COMMAND ${Python3_EXECUTABLE}
    ${CMAKE_CURRENT_SOURCE_DIR}/test_live_tmux.py $<TARGET_FILE:magarray_cli>)
  set_tests_properties(test_live_tmux PROPERTIES LABELS "cli" TIMEOUT 300 SKIP_RETURN_CODE 77)
  # A pseudo-terminal as the serial device: raw at --baud, settings restored, the device gone.
  add_test(NAME test_live_serial COMMAND ${Python3_EXECUTABLE}
    ${CMAKE_CURRENT_SOURCE_DIR}/test_live_serial.py $<TARGET_FILE:magarray_cli>)
  set_tests_properties(test_live_serial PROPERTIES LABELS "cli" TIMEOUT 120)
endif()

# Hostile and damaged input, and outputs that must not be clobbered (also under the sanitizers).
# An I/O error injected into the program's reads (LD_PRELOAD), never built with sanitizers.
add_library(magarray_fail_read MODULE fail_read.cpp)
target_link_libraries(magarray_fail_read PRIVATE ${CMAKE_DL_LIBS})
magarray_add_test(NAME test_hostile_cli SOURCES test_hostile_input.cpp test_hostile_output.cpp
  LIBS magarray_tool LABELS "cli;hostile" TIMEOUT 900 ARGS --gtest_filter=-HostileLong.*)
target_compile_definitions(test_hostile_cli PRIVATE MAGARRAY_CLI_PATH="$<TARGET_FILE:magarray_cli>"
  MAGARRAY_FAIL_READ_PATH="$<TARGET_FILE:magarray_fail_read>")
add_dependencies(test_hostile_cli magarray_cli magarray_fail_read)
# The 10^7-row runs (memory and time): release only.
if(NOT MAGARRAY_SANITIZE)
  add_test(NAME test_hostile_long COMMAND test_hostile_cli --gtest_brief=1 --gtest_filter=HostileLong.*)
  set_tests_properties(test_hostile_long PROPERTIES LABELS "unit;cli;hostile;long" TIMEOUT 1800)
endif()

magarray_add_test(NAME test_cli_accuracy SOURCES test_cli_accuracy.cpp LIBS magarray_tool LABELS "cli;long" TIMEOUT 1800)
if(TARGET test_cli_accuracy)  # `long` tests are not built in the sanitizer pass
  target_compile_definitions(test_cli_accuracy PRIVATE MAGARRAY_CLI_PATH="$<TARGET_FILE:magarray_cli>"
    MAGARRAY_DATA_DIR="${PROJECT_SOURCE_DIR}/data")
  add_dependencies(test_cli_accuracy magarray_cli)
endif()

# The report's page in Debian's headless Chromium (self-check, screenshot of every panel).
magarray_add_test(NAME test_report_browser SOURCES test_report_browser.cpp LIBS magarray_tool
  LABELS "cli;browser" TIMEOUT 300)
target_compile_definitions(test_report_browser PRIVATE
  MAGARRAY_CLI_PATH="$<TARGET_FILE:magarray_cli>"
  MAGARRAY_PNG_REGIONS="${CMAKE_CURRENT_SOURCE_DIR}/png_regions.py")
add_dependencies(test_report_browser magarray_cli)
