# WMM2025's coefficients as a C++ source (tools/src/wmm_coefficients.cpp.in), generated into
# the calling directory's build tree from data/wmm/WMM_2025.COF (data/wmm/SOURCE.md). Sets
# `out_var` to the generated file's path; CMake reconfigures when the coefficient file changes.
function(magarray_wmm_coefficients out_var)
  set(cof ${PROJECT_SOURCE_DIR}/data/wmm/WMM_2025.COF)
  file(READ ${cof} MAGARRAY_WMM_COF)
  set(generated ${CMAKE_CURRENT_BINARY_DIR}/wmm_coefficients.cpp)
  configure_file(${PROJECT_SOURCE_DIR}/tools/src/wmm_coefficients.cpp.in ${generated} @ONLY)
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${cof})
  set(${out_var} ${generated} PARENT_SCOPE)
endfunction()
