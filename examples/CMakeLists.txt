add_executable(scenario_truth scenario_truth.cpp)
target_link_libraries(scenario_truth PRIVATE magarray::magarray magarray_dev_options)

if(MAGARRAY_BUILD_TESTS)
  add_test(NAME example_scenario_truth COMMAND scenario_truth)
  set_tests_properties(example_scenario_truth PROPERTIES LABELS "example" TIMEOUT 120)
endif()
