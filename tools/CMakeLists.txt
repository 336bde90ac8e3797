# The `magarray` command-line program: CSV in, JSON out. Its I/O stays here;
# the library headers in include/ never see it.
find_package(nlohmann_json 3.10 REQUIRED)
find_package(CLI11 2.1 REQUIRED)
include(${PROJECT_SOURCE_DIR}/cmake/MagarrayWmmCoefficients.cmake)
# WMM2025's coefficients are built into the program, as NOAA publishes them (data/wmm/SOURCE.md).
magarray_wmm_coefficients(magarray_wmm_source)

add_library(magarray_tool STATIC
  src/atomic_file.cpp
  src/axes_text.cpp
  src/cli.cpp
  src/cmd_apply.cpp
  src/cmd_calibrate.cpp
  src/cmd_export.cpp
  src/cmd_heading.cpp
  src/cmd_live.cpp
  src/cmd_report.cpp
  src/cmd_simulate.cpp
  src/csv.cpp
  src/export.cpp
  src/fit.cpp
  src/imu.cpp
  src/json_io.cpp
  src/layout.cpp
  src/live.cpp
  src/log.cpp
  src/progress.cpp
  src/spool.cpp
  src/stream.cpp
  src/quality.cpp
  src/report_html.cpp
  src/wmm.cpp
  ${magarray_wmm_source})
target_include_directories(magarray_tool PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(magarray_tool
  PUBLIC magarray::magarray nlohmann_json::nlohmann_json
  PRIVATE CLI11::CLI11 magarray_dev_options)
# LS, AKF and consistent are the library's own (magarray/calibrate.hpp); ML needs Ceres.
if(TARGET magarray::ceres)
  target_link_libraries(magarray_tool PUBLIC magarray::ceres)
  target_compile_definitions(magarray_tool PRIVATE MAGARRAY_TOOL_HAVE_CERES=1)
endif()

add_executable(magarray_cli src/main.cpp)
set_target_properties(magarray_cli PROPERTIES OUTPUT_NAME magarray)
target_link_libraries(magarray_cli PRIVATE magarray_tool magarray_dev_options)

if(MAGARRAY_INSTALL)
  install(TARGETS magarray_cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endif()

if(MAGARRAY_BUILD_TESTS)
  add_subdirectory(tests)
endif()
