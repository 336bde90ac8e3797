# magarray's benchmarks: the Google Benchmark speed suites and the Monte Carlo accuracy
# study (scripts/bench runs them all and writes bench/results/). The accuracy study's quick
# mode is a ctest test labelled `bench`: it fails when an estimator's accuracy regresses.
find_package(benchmark REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(Threads REQUIRED)

# Speed: AKF update (beside the plain reference AKF), consistent add, calibration(),
# unified average of 32 sensors; float and double.
add_executable(bench_speed bench_speed.cpp bench_reference.cpp)
target_link_libraries(bench_speed PRIVATE magarray::magarray magarray_dev_options
  benchmark::benchmark)

# Speed of the Ceres ML reference solver (single sensor and joint array) beside a full
# AKF run on the same data.
if(TARGET magarray::ceres)
  add_executable(bench_ml bench_ml.cpp)
  target_link_libraries(bench_ml PRIVATE magarray::ceres magarray_dev_options
    benchmark::benchmark)
endif()

# The batch entry point over a file of float64 samples: the C++ side of the Python
# package's speed comparison (python/bench/speed.py).
add_executable(bench_batch_file bench_batch_file.cpp)
target_link_libraries(bench_batch_file PRIVATE magarray::magarray magarray_dev_options)

# Accuracy: the Monte Carlo study over estimators x sensor sets x M, and the N sweep.
add_executable(bench_accuracy bench_accuracy.cpp)
target_link_libraries(bench_accuracy PRIVATE magarray::magarray magarray_dev_options
  nlohmann_json::nlohmann_json Threads::Threads)
if(TARGET magarray::ceres)
  target_link_libraries(bench_accuracy PRIVATE magarray::ceres)
  target_compile_definitions(bench_accuracy PRIVATE MAGARRAY_BENCH_HAVE_ML=1)
endif()

if(MAGARRAY_BUILD_TESTS)
  # CI smoke run: few seeds, fails above 2x the estimators' accuracy thresholds.
  add_test(NAME bench_accuracy_quick
    COMMAND bench_accuracy --quick --check --threads 2
      --out ${CMAKE_CURRENT_BINARY_DIR}/accuracy_quick.json)
  set_tests_properties(bench_accuracy_quick PROPERTIES LABELS "bench" TIMEOUT 300)
  # The speed suites must still run (one short pass, no timing check).
  add_test(NAME bench_speed_smoke
    COMMAND bench_speed --benchmark_min_time=0.001 --benchmark_filter=double)
  set_tests_properties(bench_speed_smoke PROPERTIES LABELS "bench" TIMEOUT 120)
  if(TARGET bench_ml)
    add_test(NAME bench_ml_smoke
      COMMAND bench_ml --benchmark_min_time=0.001 --benchmark_filter=/300$)
    set_tests_properties(bench_ml_smoke PROPERTIES LABELS "bench" TIMEOUT 120)
  endif()
endif()
