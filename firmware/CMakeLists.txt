# Host side of the Cortex-M4F firmware test: sample generator, host reference, comparison.
add_executable(fw_samples_gen samples_gen.cpp)
target_link_libraries(fw_samples_gen PRIVATE magarray::magarray magarray_dev_options)
add_custom_command(OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/samples.inc
  COMMAND fw_samples_gen ${CMAKE_CURRENT_BINARY_DIR}/samples.inc
  DEPENDS fw_samples_gen VERBATIM)
add_custom_target(fw_samples ALL DEPENDS ${CMAKE_CURRENT_BINARY_DIR}/samples.inc)

add_executable(fw_host_reference host_reference.cpp)
add_dependencies(fw_host_reference fw_samples)
target_include_directories(fw_host_reference PRIVATE ${CMAKE_CURRENT_BINARY_DIR})
target_link_libraries(fw_host_reference PRIVATE magarray::magarray magarray_dev_options)
# Same arithmetic as the target: no FMA contraction, no SIMD reordering of sums.
target_compile_options(fw_host_reference PRIVATE -ffp-contract=off)
target_compile_definitions(fw_host_reference PRIVATE EIGEN_DONT_VECTORIZE)

add_executable(fw_compare compare.cpp)
target_link_libraries(fw_compare PRIVATE magarray_dev_options)

get_target_property(_eigen_inc Eigen3::Eigen INTERFACE_INCLUDE_DIRECTORIES)
add_test(NAME firmware_cortex_m4f
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/run_test.sh ${CMAKE_CURRENT_SOURCE_DIR}
    ${CMAKE_CURRENT_BINARY_DIR}/run $<TARGET_FILE:fw_host_reference> $<TARGET_FILE:fw_compare>
    ${CMAKE_CURRENT_BINARY_DIR} ${PROJECT_SOURCE_DIR}/include ${_eigen_inc})
set_tests_properties(firmware_cortex_m4f PROPERTIES LABELS "firmware" SKIP_RETURN_CODE 77
  TIMEOUT 900)
