cmake_minimum_required(VERSION 3.16)

project(magarray
  VERSION 0.1.0
  DESCRIPTION "Header-only calibration of MEMS magnetometers and magnetometer arrays"
  LANGUAGES CXX)

# Options default to ON only when magarray is the top-level project, so a
# consumer's add_subdirectory(magarray) builds nothing of ours but the target.
if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  set(MAGARRAY_IS_TOP_LEVEL ON)
else()
  set(MAGARRAY_IS_TOP_LEVEL OFF)
endif()

option(MAGARRAY_BUILD_TESTS "Build magarray's tests" ${MAGARRAY_IS_TOP_LEVEL})
option(MAGARRAY_BUILD_BENCHMARKS "Build magarray's benchmarks" ${MAGARRAY_IS_TOP_LEVEL})
option(MAGARRAY_BUILD_EXAMPLES "Build magarray's examples" ${MAGARRAY_IS_TOP_LEVEL})
option(MAGARRAY_BUILD_TOOLS "Build the magarray command-line program" ${MAGARRAY_IS_TOP_LEVEL})
option(MAGARRAY_INSTALL "Generate magarray's install target" ${MAGARRAY_IS_TOP_LEVEL})
option(MAGARRAY_WERROR "Treat warnings as errors in magarray's own tests, examples and tools" OFF)
option(MAGARRAY_SANITIZE "Build magarray's own executables with ASan and UBSan" OFF)
option(MAGARRAY_BUILD_FUZZERS "Build magarray's libFuzzer targets (clang only; see fuzz/run)" OFF)

include(GNUInstallDirs)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)

# --- magarray::magarray: the header-only library (needs only Eigen) ----------
add_library(magarray INTERFACE)
add_library(magarray::magarray ALIAS magarray)
target_include_directories(magarray INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(magarray INTERFACE cxx_std_17)
target_link_libraries(magarray INTERFACE Eigen3::Eigen)

# --- magarray::ceres: the ML solver and the Cramér-Rao bound ----------------
find_package(Ceres 2.1 QUIET)
if(Ceres_FOUND)
  add_library(magarray_ceres INTERFACE)
  add_library(magarray::ceres ALIAS magarray_ceres)
  set_target_properties(magarray_ceres PROPERTIES EXPORT_NAME ceres)
  target_link_libraries(magarray_ceres INTERFACE magarray Ceres::ceres)
  message(STATUS "magarray: Ceres ${Ceres_VERSION} found, magarray::ceres available")
else()
  message(STATUS "magarray: Ceres not found, magarray::ceres not built")
endif()

# --- Build settings for magarray's own executables only ---------------------
# Nothing here touches the INTERFACE targets: consumers get no flags from us.
add_library(magarray_dev_options INTERFACE)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(magarray_dev_options INTERFACE -Wall -Wextra -Wpedantic -Wshadow
    -Wconversion -Wno-sign-conversion)
  if(MAGARRAY_WERROR)
    target_compile_options(magarray_dev_options INTERFACE -Werror)
  endif()
  if(MAGARRAY_SANITIZE)
    target_compile_options(magarray_dev_options INTERFACE -fsanitize=address,undefined
      -fno-sanitize-recover=all -fno-omit-frame-pointer)
    target_link_options(magarray_dev_options INTERFACE -fsanitize=address,undefined)
  endif()
endif()

if(MAGARRAY_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
  # Host side of the Cortex-M4F firmware test; the sanitizer pass never runs that test
  # (label firmware), so it does not build its host tools either.
  if(NOT MAGARRAY_SANITIZE)
    add_subdirectory(firmware)
  endif()
endif()
if(MAGARRAY_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(MAGARRAY_BUILD_BENCHMARKS AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench/CMakeLists.txt)
  add_subdirectory(bench)
endif()
if(MAGARRAY_BUILD_TOOLS AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/tools/CMakeLists.txt)
  add_subdirectory(tools)
endif()
if(MAGARRAY_BUILD_FUZZERS)
  add_subdirectory(fuzz)
endif()

# --- Install and export -------------------------------------------------------
if(MAGARRAY_INSTALL)
  include(CMakePackageConfigHelpers)
  set(MAGARRAY_CMAKE_DIR ${CMAKE_INSTALL_DATADIR}/cmake/magarray)
  install(DIRECTORY include/magarray DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(TARGETS magarray EXPORT magarrayTargets)
  install(EXPORT magarrayTargets NAMESPACE magarray:: DESTINATION ${MAGARRAY_CMAKE_DIR})
  # magarray::ceres goes in a file of its own, loaded only where Ceres is found,
  # so consumers without Ceres can still use magarray::magarray.
  if(TARGET magarray_ceres)
    install(TARGETS magarray_ceres EXPORT magarrayCeresTargets)
    install(EXPORT magarrayCeresTargets NAMESPACE magarray:: DESTINATION ${MAGARRAY_CMAKE_DIR})
  endif()
  configure_package_config_file(cmake/magarrayConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/magarrayConfig.cmake
    INSTALL_DESTINATION ${MAGARRAY_CMAKE_DIR})
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/magarrayConfigVersion.cmake
    COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/magarrayConfig.cmake
    ${CMAKE_CURRENT_BINARY_DIR}/magarrayConfigVersion.cmake
    DESTINATION ${MAGARRAY_CMAKE_DIR})
  install(FILES LICENSE README.md CHANGELOG.md DESTINATION ${CMAKE_INSTALL_DOCDIR})
endif()
