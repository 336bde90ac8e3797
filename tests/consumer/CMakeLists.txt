# A project that uses an installed magarray, as a user's would.
cmake_minimum_required(VERSION 3.16)
project(magarray_consumer LANGUAGES CXX)

find_package(magarray 0.1 REQUIRED)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE magarray::magarray)

# The installed package must not leak compile options into consumers.
get_target_property(_opts magarray::magarray INTERFACE_COMPILE_OPTIONS)
if(_opts)
  message(FATAL_ERROR "magarray::magarray leaks compile options: ${_opts}")
endif()

if(TARGET magarray::ceres)
  message(STATUS "consumer: magarray::ceres is available")
endif()
