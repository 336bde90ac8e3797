# The extension module magarray._magarray over the repository's headers (docs/python.md).
cmake_minimum_required(VERSION 3.16)
project(magarray_python LANGUAGES CXX)

find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(nanobind CONFIG REQUIRED)

# The library as any consumer takes it: add_subdirectory builds nothing but its targets.
add_subdirectory(${CMAKE_CURRENT_SOURCE_DIR}/.. ${CMAKE_CURRENT_BINARY_DIR}/magarray)

# NOMINSIZE: nanobind optimizes for size by default (-Os); the batch loops want -O3.
nanobind_add_module(_magarray NB_STATIC NOMINSIZE src/_magarray.cpp)
target_link_libraries(_magarray PRIVATE magarray::magarray)
target_compile_features(_magarray PRIVATE cxx_std_17)
install(TARGETS _magarray LIBRARY DESTINATION magarray)
