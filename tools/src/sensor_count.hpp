// Runtime sensor count -> compile-time N, for the fixed-size array types of magarray.
#pragma once

#include "errors.hpp"
#include "layout.hpp"

#include <string>
#include <type_traits>
#include <utility>

namespace magarray::tool {

/// Calls f(std::integral_constant<int, N>{}) with N == n, for 1 <= n <= max_sensors.
template <int N = 1, class F>
void with_sensor_count(int n, F&& f) {
  if constexpr (N > max_sensors) {
    (void)f;
    throw InputError("unsupported sensor count " + std::to_string(n) + " (1.." +
                     std::to_string(max_sensors) + ")");
  } else {
    if (n == N) {
      f(std::integral_constant<int, N>{});
      return;
    }
    with_sensor_count<N + 1>(n, std::forward<F>(f));
  }
}

}  // namespace magarray::tool
