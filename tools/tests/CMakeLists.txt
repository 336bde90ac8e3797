# Unit tests of the program's pieces (C++) and command-line tests of `magarray` itself.
find_package(GTest REQUIRED)

magarray_add_test(NAME test_tool_csv SOURCES test_csv.cpp LIBS magarray_tool LABELS cli)
magarray_add_test(NAME test_tool_json SOURCES test_json.cpp LIBS magarray_tool LABELS cli)
magarray_add_test(NAME test_tool_export SOURCES test_export.cpp LIBS magarray_tool LABELS cli)

magarray_add_test(NAME test_cli SOURCES test_cli.cpp LIBS magarray_tool LABELS cli TIMEOUT 900)
target_compile_definitions(test_cli PRIVATE MAGARRAY_CLI_PATH="$<TARGET_FILE:magarray_cli>")
add_dependencies(test_cli magarray_cli)

# Hostile and damaged input, and outputs that must not be clobbered (also under the sanitizers).
magarray_add_test(NAME test_hostile_cli SOURCES test_hostile_input.cpp test_hostile_output.cpp
  LIBS magarray_tool LABELS "cli;hostile" TIMEOUT 900)
target_compile_definitions(test_hostile_cli PRIVATE MAGARRAY_CLI_PATH="$<TARGET_FILE:magarray_cli>")
add_dependencies(test_hostile_cli magarray_cli)

magarray_add_test(NAME test_cli_accuracy SOURCES test_cli_accuracy.cpp LIBS magarray_tool LABELS "cli;long" TIMEOUT 1800)
if(TARGET test_cli_accuracy)  # `long` tests are not built in the sanitizer pass
  target_compile_definitions(test_cli_accuracy PRIVATE MAGARRAY_CLI_PATH="$<TARGET_FILE:magarray_cli>"
    MAGARRAY_DATA_DIR="${PROJECT_SOURCE_DIR}/data")
  add_dependencies(test_cli_accuracy magarray_cli)
endif()
