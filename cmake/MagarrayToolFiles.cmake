# The program's file formats as a static library of their own: the calibration JSON
# (tools/src/json_io), the axes text, quoting for messages, the units of the exports, the
# field model of the location block, and atomic writes. The program links it; the Python
# package builds it too, so both read and write one format from one source (docs/python.md).
include(${CMAKE_CURRENT_LIST_DIR}/MagarrayWmmCoefficients.cmake)
set(_magarray_tool_files_src ${CMAKE_CURRENT_LIST_DIR}/../tools/src)

# Defines the static library `name` (position-independent: it also goes into a Python module).
function(magarray_tool_files name)
  find_package(nlohmann_json 3.10 REQUIRED)
  magarray_wmm_coefficients(wmm_source)
  set(src ${_magarray_tool_files_src})
  add_library(${name} STATIC
    ${src}/atomic_file.cpp ${src}/axes_text.cpp ${src}/csv.cpp ${src}/export.cpp
    ${src}/json_io.cpp ${src}/wmm.cpp ${wmm_source})
  set_target_properties(${name} PROPERTIES POSITION_INDEPENDENT_CODE ON)
  target_include_directories(${name} PUBLIC ${src})
  target_link_libraries(${name} PUBLIC magarray::magarray nlohmann_json::nlohmann_json)
  target_compile_features(${name} PUBLIC cxx_std_17)
endfunction()
