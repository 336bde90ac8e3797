# WMM2025's coefficients as a C++ source (tools/src/wmm_coefficients.cpp.in), generated into
# the calling directory's build tree from data/wmm/WMM_2025.COF (data/wmm/SOURCE.md). Sets
# `out_var` to the generated file's path; CMake reconfigures when the coefficient file changes.
set(_magarray_wmm_root ${CMAKE_CURRENT_LIST_DIR}/..)
function(magarray_wmm_coefficients out_var)
  set(cof ${_magarray_wmm_root}/data/wmm/WMM_2025.COF)
  file(READ ${cof} MAGARRAY_WMM_COF)
  set(generated ${CMAKE_CURRENT_BINARY_DIR}/wmm_coefficients.cpp)
  configure_file(${_magarray_wmm_root}/tools/src/wmm_coefficients.cpp.in ${generated} @ONLY)
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${cof})
  set(${out_var} ${generated} PARENT_SCOPE)
endfunction()
