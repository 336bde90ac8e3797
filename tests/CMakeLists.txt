find_package(GTest REQUIRED)
include(GoogleTest)

# magarray_add_test(NAME name SOURCES a.cpp ... [LIBS ...] [LABELS ...] [TIMEOUT s] [ARGS ...])
# One executable, one ctest entry. Tests labelled `long` are left out of the
# sanitizer pass (scripts/test runs it with -LE long).
function(magarray_add_test)
  cmake_parse_arguments(T "" "NAME;TIMEOUT" "SOURCES;LIBS;LABELS;ARGS" ${ARGN})
  # The sanitizer pass never runs `long` tests, so it does not build them either.
  if(MAGARRAY_SANITIZE AND "long" IN_LIST T_LABELS)
    return()
  endif()
  add_executable(${T_NAME} ${T_SOURCES})
  target_link_libraries(${T_NAME} PRIVATE magarray::magarray magarray_dev_options
    GTest::gtest_main ${T_LIBS})
  add_test(NAME ${T_NAME} COMMAND ${T_NAME} --gtest_brief=1 ${T_ARGS})
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 600)
  endif()
  set_tests_properties(${T_NAME} PROPERTIES TIMEOUT ${T_TIMEOUT} LABELS "unit;${T_LABELS}")
endfunction()

magarray_add_test(NAME test_ellipsoid SOURCES test_ellipsoid.cpp)
magarray_add_test(NAME test_axes SOURCES test_axes.cpp)
magarray_add_test(NAME test_array_model SOURCES test_array_model.cpp)
magarray_add_test(NAME test_scenario SOURCES test_scenario.cpp)
magarray_add_test(NAME test_metrics SOURCES test_metrics.cpp)
magarray_add_test(NAME test_symmetric_eigen SOURCES test_symmetric_eigen.cpp)
# The AKF's unit tests: the filter; its state blobs; its information form against the U-D
# form (x̂, Λ, P, gate decisions, blobs); its sample gates beside the consistent estimator's.
# One translation unit (UNITY_BUILD): each file instantiates the same filters in float and
# double, which is most of its compile time.
magarray_add_test(NAME test_akf
  SOURCES test_akf.cpp test_akf_state.cpp test_akf_information.cpp test_gating.cpp)
set_target_properties(test_akf PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
magarray_add_test(NAME test_akf_information_mc SOURCES test_akf_information_mc.cpp LABELS long)
magarray_add_test(NAME test_akf_montecarlo SOURCES test_akf_montecarlo.cpp LABELS long TIMEOUT 1200)
magarray_add_test(NAME test_consistent SOURCES test_consistent.cpp)
# The promises every streaming estimator makes, over {AKF, consistent} x {float, double}, and
# the AKF's allocation-free hot paths. Both replace the global operator new (to count
# allocations), so they share an executable of their own, one translation unit (UNITY_BUILD).
magarray_add_test(NAME test_conformance SOURCES test_conformance.cpp test_akf_heap.cpp)
set_target_properties(test_conformance PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
# The batch entry point calibrate(options, samples, &summary); counts heap use too.
magarray_add_test(NAME test_calibrate SOURCES test_calibrate.cpp)
magarray_add_test(NAME test_consistent_mc SOURCES test_consistent_mc.cpp LABELS long)
magarray_add_test(NAME test_consistent_long SOURCES test_consistent_long.cpp LABELS long)
# 10^8 full-sphere samples each for the float AKF and the float consistent estimator,
# against double runs on the same samples.
magarray_add_test(NAME test_long_run SOURCES test_long_run.cpp LABELS long TIMEOUT 1800)
# The magnetometer-to-accelerometer alignment and dip: recovery, the bound by Monte Carlo
# (100 seeds of 2800 static pairs: about 1 s), the contract (replaces operator new, to count
# allocations); the tilt-compensated heading and its 1σ.
magarray_add_test(NAME test_alignment SOURCES test_alignment.cpp)
magarray_add_test(NAME test_heading SOURCES test_heading.cpp)
# Rest detection, the accelerometer's calibration, alignment and heading on the dwell
# simulation (50 seeds each of two attitude sets).
magarray_add_test(NAME test_dwells SOURCES test_dwells.cpp)
# Array health on the paper's scenario (release about 1 s, sanitizers about 10 s).
magarray_add_test(NAME test_array_health SOURCES test_array_health.cpp)
# Refusals of hostile or degenerate arguments to the library (also under the sanitizers).
magarray_add_test(NAME test_hostile_library SOURCES test_hostile_library.cpp LABELS hostile)

# --- Static size checks: each case must fail to compile, the control must build.
foreach(case 0 1 2 3 4 5)
  add_executable(compile_fail_${case} EXCLUDE_FROM_ALL compile_fail/static_sizes.cpp)
  target_link_libraries(compile_fail_${case} PRIVATE magarray::magarray)
  target_compile_definitions(compile_fail_${case} PRIVATE MAGARRAY_CASE=${case})
  add_test(NAME compile_fail_${case}
    COMMAND ${CMAKE_COMMAND} --build ${CMAKE_BINARY_DIR} --target compile_fail_${case})
  set_tests_properties(compile_fail_${case} PROPERTIES LABELS "compile" TIMEOUT 300)
  if(NOT case EQUAL 0)
    set_tests_properties(compile_fail_${case} PROPERTIES WILL_FAIL TRUE)
  endif()
endforeach()

# --- Packaging: an installed-tree consumer and an add_subdirectory consumer ---
if(MAGARRAY_INSTALL)
  add_test(NAME package_consumer_find_package
    COMMAND ${CMAKE_COMMAND}
      -DMAGARRAY_BINARY_DIR=${CMAKE_BINARY_DIR}
      -DCONSUMER_SOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/consumer
      -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer_find_package
      -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run_installed.cmake)
  set_tests_properties(package_consumer_find_package PROPERTIES LABELS "package" TIMEOUT 900)
endif()
add_test(NAME package_consumer_add_subdirectory
  COMMAND ${CMAKE_COMMAND}
    -DMAGARRAY_SOURCE_DIR=${PROJECT_SOURCE_DIR}
    -DCONSUMER_SOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/subdir_consumer
    -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer_add_subdirectory
    -P ${CMAKE_CURRENT_SOURCE_DIR}/subdir_consumer/run.cmake)
set_tests_properties(package_consumer_add_subdirectory PROPERTIES LABELS "package" TIMEOUT 900)

# --- Cramér-Rao bounds (Eigen only) and the Ceres maximum-likelihood solver ---
magarray_add_test(NAME test_crlb SOURCES test_crlb.cpp)
if(TARGET magarray::ceres)
  # Single-sensor and joint array solvers in one file: each Ceres/Eigen translation unit
  # costs minutes in the sanitizer build.
  magarray_add_test(NAME test_ml SOURCES test_ml.cpp LIBS magarray::ceres)
  # The joint ML of both ellipsoids, the alignment and the dip; its 200-seed Monte Carlo
  # against the joint bound (release about 2 min) is the same executable, labelled long.
  magarray_add_test(NAME test_ml_alignment SOURCES test_ml_alignment.cpp LIBS magarray::ceres
    ARGS --gtest_filter=-*MLAlignmentLong.*)
  if(NOT MAGARRAY_SANITIZE)
    add_test(NAME test_ml_alignment_long COMMAND test_ml_alignment --gtest_brief=1
      --gtest_filter=*MLAlignmentLong.*)
    set_tests_properties(test_ml_alignment_long PROPERTIES LABELS "unit;long" TIMEOUT 1800)
  endif()
  # Monte Carlo acceptance studies (release: about 30 s, 30 s and 10 s). The sanitizer
  # pass never runs `long` tests, so it does not build them either (each costs minutes
  # of compilation with ASan + UBSan).
  if(NOT MAGARRAY_SANITIZE)
    magarray_add_test(NAME test_ml_mc SOURCES test_ml_mc.cpp LIBS magarray::ceres LABELS long)
    magarray_add_test(NAME test_crlb_mc SOURCES test_crlb_mc.cpp LIBS magarray::ceres LABELS long)
    magarray_add_test(NAME test_ml_array_mc SOURCES test_ml_array_mc.cpp LIBS magarray::ceres LABELS long)
  endif()
endif()

# Real recordings: data/ckexplorer-accmag (in the repository) and sunsided-hmc5883l, read
# from ../shared/data/real beside the checkout (EUPL-1.2: never copied here).
magarray_add_test(NAME test_real_alignment SOURCES test_real_alignment.cpp LABELS real)
target_compile_definitions(test_real_alignment PRIVATE
  MAGARRAY_DATA_DIR="${PROJECT_SOURCE_DIR}/data"
  MAGARRAY_SHARED_REAL_DIR="${PROJECT_SOURCE_DIR}/../shared/data/real")
