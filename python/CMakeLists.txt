# The extension module magarray._magarray over the repository's headers (docs/python.md).
cmake_minimum_required(VERSION 3.16)
project(magarray_python LANGUAGES CXX)

find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(nanobind CONFIG REQUIRED)

# The library as any consumer takes it: add_subdirectory builds nothing but its targets.
add_subdirectory(${CMAKE_CURRENT_SOURCE_DIR}/.. ${CMAKE_CURRENT_BINARY_DIR}/magarray)

# The program's calibration file, read and written by the program's own code (its JSON reader
# and writer, from tools/src), so a file made by either is read by the other.
include(${CMAKE_CURRENT_SOURCE_DIR}/../cmake/MagarrayToolFiles.cmake)
magarray_tool_files(magarray_tool_files)

# NOMINSIZE: nanobind optimizes for size by default (-Os); the batch loops want -O3.
nanobind_add_module(_magarray NB_STATIC NOMINSIZE src/_magarray.cpp src/array.cpp src/simulate.cpp)
target_link_libraries(_magarray PRIVATE magarray::magarray magarray_tool_files)
target_compile_features(_magarray PRIVATE cxx_std_17)
install(TARGETS _magarray LIBRARY DESTINATION magarray)

# Type stubs of the extension module, generated from the built module by nanobind's stubgen
# (the package's own Python code carries inline annotations; py.typed marks both).
nanobind_add_stub(_magarray_stub
  MODULE _magarray
  OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/_magarray.pyi
  PYTHON_PATH $<TARGET_FILE_DIR:_magarray>
  DEPENDS _magarray)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/_magarray.pyi DESTINATION magarray)
