// Compensated (TwoSum) accumulation of fixed-size Eigen vectors: the sums of the streaming
// estimators.
#pragma once

namespace magarray::detail {

/// hi + lo += b exactly, elementwise and branch-free: TwoSum, then Fast2Sum (exact as
/// |hi| ≥ |lo|) renormalizes so that |lo| ≤ ulp(hi)/2. Without the renormalization lo, a
/// plain sum of every fold's rounding error, grows until its own rounding matters (in float
/// from about 2²⁴ additions on: 30 ulps of the total at 3·10⁷). V: a fixed-size Eigen type;
/// b any expression of its shape (evaluated once, into V).
template <class V, class B>
void compensated_add(V& hi, V& lo, const B& b_in) {
  const V b = b_in;
  const V s = hi + b;
  const V bb = s - hi;
  const V l = lo + ((hi - (s - bb)) + (b - bb));
  const V t = s + l;
  lo = l - (t - s);
  hi = t;
}

}  // namespace magarray::detail
