# A project that vendors magarray with add_subdirectory.
cmake_minimum_required(VERSION 3.16)
project(magarray_subdir_consumer LANGUAGES CXX)

add_subdirectory(${MAGARRAY_SOURCE_DIR} magarray)

# As a subproject magarray builds none of its own tests, examples or tools.
foreach(opt MAGARRAY_BUILD_TESTS MAGARRAY_BUILD_BENCHMARKS MAGARRAY_BUILD_EXAMPLES
    MAGARRAY_BUILD_TOOLS MAGARRAY_INSTALL)
  if(${opt})
    message(FATAL_ERROR "${opt} defaults to ON in a subproject")
  endif()
endforeach()
if(TARGET test_ellipsoid)
  message(FATAL_ERROR "magarray's tests leaked into the parent project")
endif()

add_executable(consumer ../consumer/main.cpp)
target_link_libraries(consumer PRIVATE magarray::magarray)
