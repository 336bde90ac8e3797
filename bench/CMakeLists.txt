find_package(benchmark REQUIRED)

if(TARGET magarray::ceres)
  add_executable(bench_ml bench_ml.cpp)
  target_link_libraries(bench_ml PRIVATE magarray::ceres magarray_dev_options benchmark::benchmark_main)
endif()
