# The `magarray` command-line program: CSV in, JSON out. Its I/O stays here;
# the library headers in include/ never see it.
find_package(nlohmann_json 3.10 REQUIRED)
find_package(CLI11 2.1 REQUIRED)
include(${PROJECT_SOURCE_DIR}/cmake/MagarrayToolFiles.cmake)
# The file formats (the calibration JSON, ...), shared with the Python package; WMM2025's
# coefficients are built into them, as NOAA publishes them (data/wmm/SOURCE.md).
magarray_tool_files(magarray_tool_files)
target_link_libraries(magarray_tool_files PRIVATE magarray_dev_options)

add_library(magarray_tool STATIC
  src/cli.cpp
  src/cmd_apply.cpp
  src/cmd_calibrate.cpp
  src/cmd_export.cpp
  src/cmd_heading.cpp
  src/cmd_live.cpp
  src/cmd_report.cpp
  src/cmd_simulate.cpp
  src/fit.cpp
  src/imu.cpp
  src/layout.cpp
  src/live.cpp
  src/log.cpp
  src/progress.cpp
  src/spool.cpp
  src/stream.cpp
  src/quality.cpp
  src/report_html.cpp)
target_include_directories(magarray_tool PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(magarray_tool
  PUBLIC magarray::magarray magarray_tool_files nlohmann_json::nlohmann_json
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
