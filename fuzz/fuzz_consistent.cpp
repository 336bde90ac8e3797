// libFuzzer target: ConsistentEstimator<float>, <double> and <float, double> on byte-derived
// samples.
//
// Input: [option mask][F: f32][σ²: f32 if mask bit 0][min_samples: u8 if bit 1]
// [σx², σy², σz²: 3 f32 if bit 5][unit exponent] then ops (sample_stream.hpp; control tags:
// 12 solve, 13 sample into the second estimator, 14 merge the second into the first, 15
// reset). Mask bits 2-3 choose <float>, <double>, <float, double> or all three; bit 4 the
// per-axis noise model; bit 6 the full one (over bit 4), bit 7 its Σ given [6 f32: the upper
// triangle, row by row] after the σ²s.
#include "invariants.hpp"
#include "sample_stream.hpp"

#include <magarray/consistent.hpp>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

using namespace magarray;
using fuzz::Bytes;

/// Everything the estimator's state determines, compared bit for bit.
template <class S>
bool same_moments(const ConsistentMoments<S>& a, const ConsistentMoments<S>& b) {
  return a.count == b.count && std::memcmp(a.centre.data(), b.centre.data(), sizeof(S) * 3) == 0 &&
         std::memcmp(&a.scale, &b.scale, sizeof(S)) == 0 &&
         std::memcmp(&a.inv_scale, &b.inv_scale, sizeof(S)) == 0 &&
         std::memcmp(a.sums.data(), b.sums.data(), sizeof(S) * 35) == 0;
}

template <class S>
bool field_norm_valid(S F) {
  return std::isfinite(F) && F > S(0);
}

/// solve(): the documented refusals for bad options or too few samples; a fit that is
/// finite and positive definite; calibration() and noise_variance() agreeing with it.
template <class S, class T>
void check_solve(const ConsistentEstimator<S, T>& e) {
  using E = ConsistentEstimator<S, T>;
  const auto& o = e.options();
  typename E::Summary sol;
  const Status st = e.solve(sol);
  const Status valid = o.validate();
  const std::uint64_t need = std::max<std::uint64_t>(o.min_samples, E::minimum_samples);
  if (!field_norm_valid(o.field_norm))
    MAGARRAY_FUZZ_CHECK(st == Status::invalid_field_norm);
  else if (valid != Status::ok)
    MAGARRAY_FUZZ_CHECK(st == Status::invalid_argument);
  else if (e.count() < need)
    MAGARRAY_FUZZ_CHECK(st == Status::too_few_samples);
  const auto cal = e.calibration();
  MAGARRAY_FUZZ_CHECK(cal.has_value() == (st == Status::ok));
  if (st != Status::ok) return;
  fuzz::check_calibration(sol.calibration, o.field_norm);
  MAGARRAY_FUZZ_CHECK(cal->R == sol.calibration.R && cal->b == sol.calibration.b);
  MAGARRAY_FUZZ_CHECK(sol.count == e.count() && sol.status == st);
  MAGARRAY_FUZZ_CHECK(std::isfinite(sol.noise_variance) && sol.noise_variance >= S(0));
  if (o.noise_variance) MAGARRAY_FUZZ_CHECK(sol.noise_variance == *o.noise_variance);
  MAGARRAY_FUZZ_CHECK(sol.condition >= S(1));
  MAGARRAY_FUZZ_CHECK(std::isfinite(sol.residual_rms) && sol.residual_rms >= S(0));
  MAGARRAY_FUZZ_CHECK(sol.covariance_b == sol.covariance_b.transpose());
  MAGARRAY_FUZZ_CHECK(sol.covariance_R == sol.covariance_R.transpose());
  S v = S(-1);
  MAGARRAY_FUZZ_CHECK(e.noise_variance(v) == Status::ok);
  if (o.noise_variance) MAGARRAY_FUZZ_CHECK(v == *o.noise_variance);
  // Per axis: finite, non-negative, the given ones as given, the accessor's the summary's.
  const Vector3<S>& axes = sol.noise_variance_axes;
  MAGARRAY_FUZZ_CHECK(axes.allFinite() && axes.minCoeff() >= S(0));
  if (o.noise_variance_axes) MAGARRAY_FUZZ_CHECK(axes == *o.noise_variance_axes);
  if (o.noise_model == NoiseModel::isotropic) MAGARRAY_FUZZ_CHECK(axes(0) == axes(2));
  Vector3<S> w = Vector3<S>::Zero();
  MAGARRAY_FUZZ_CHECK(e.noise_variance_axes(w) == Status::ok);
  // per_axis, full: the same numbers; isotropic: σ² is t·s² in the summary, t/inv² here.
  if (o.noise_model != NoiseModel::isotropic) MAGARRAY_FUZZ_CHECK(w == axes);
  // Σ: finite, symmetric, its diagonal the axes'; the accessor's the summary's (but
  // isotropic, as above); diagonal unless full.
  const Matrix3<S>& c = sol.noise_covariance;
  MAGARRAY_FUZZ_CHECK(c.allFinite() && c == c.transpose() && Vector3<S>(c.diagonal()) == axes);
  Matrix3<S> cw = Matrix3<S>::Zero();
  MAGARRAY_FUZZ_CHECK(e.noise_covariance(cw) == Status::ok);
  if (o.noise_model != NoiseModel::isotropic) MAGARRAY_FUZZ_CHECK(cw == c);
  if (o.noise_model != NoiseModel::full)
    MAGARRAY_FUZZ_CHECK(c(0, 1) == S(0) && c(0, 2) == S(0) && c(1, 2) == S(0));
  MAGARRAY_FUZZ_CHECK(sol.roughness >= S(0) && sol.roughness <= S(E::max_roughness));
}

/// add(): refused leaves every sum bit-identical; accepted counts one more and keeps
/// the state finite.
template <class S, class T>
void add(ConsistentEstimator<S, T>& e, const Vector3<S>& m) {
  const auto before = e.moments();
  const ConsistentEstimator<S, T> copy = e;  // the whole state, second differences included
  const Status st = e.add(m);
  if (e.options_status() != Status::ok)
    MAGARRAY_FUZZ_CHECK(st == e.options_status());
  else if (!m.allFinite())
    MAGARRAY_FUZZ_CHECK(st == Status::non_finite_sample);
  else
    MAGARRAY_FUZZ_CHECK(st == Status::ok || st == Status::out_of_range);
  const auto after = e.moments();
  if (st != Status::ok) {
    MAGARRAY_FUZZ_CHECK(same_moments(before, after));
    std::vector<std::uint8_t> x(ConsistentEstimator<S, T>::state_bytes), y(x.size());
    MAGARRAY_FUZZ_CHECK(e.save(x.data(), x.size()) == Status::ok);
    MAGARRAY_FUZZ_CHECK(copy.save(y.data(), y.size()) == Status::ok && x == y);
    return;
  }
  MAGARRAY_FUZZ_CHECK(after.count == before.count + 1);
  MAGARRAY_FUZZ_CHECK(after.centre.allFinite() && after.sums.allFinite());
  MAGARRAY_FUZZ_CHECK(std::isfinite(after.scale) && after.scale > S(0));
  MAGARRAY_FUZZ_CHECK(std::isfinite(after.inv_scale) && after.inv_scale > S(0));
  MAGARRAY_FUZZ_CHECK(after.sums(0) == static_cast<S>(after.count));  // Σ u⁰ counts exactly
}

template <class S, class T>
void run(const std::uint8_t* data, std::size_t size) {
  using E = ConsistentEstimator<S, T>;
  Bytes in(data, size);
  typename E::Options o;
  const std::uint8_t mask = in.u8();
  o.field_norm = static_cast<S>(in.raw<float>());
  if (mask & 1u) o.noise_variance = static_cast<S>(in.raw<float>());
  if (mask & 2u) o.min_samples = in.u8();
  if (mask & 16u) o.noise_model = NoiseModel::per_axis;
  if (mask & 32u) {
    Vector3<S> v;
    for (int i = 0; i < 3; ++i) v(i) = static_cast<S>(in.raw<float>());
    o.noise_variance_axes = v;
  }
  if (mask & 64u) o.noise_model = NoiseModel::full;
  if (mask & 128u) {
    Matrix3<S> c;
    for (int i = 0; i < 3; ++i)
      for (int j = i; j < 3; ++j) c(i, j) = c(j, i) = static_cast<S>(in.raw<float>());
    o.noise_covariance = c;
  }
  fuzz::SampleDecoder<S> samples(in.u8());
  E a(o), b(o);
  int solves = 0;

  for (int ops = 0; ops < 20000 && !in.empty(); ++ops) {
    const unsigned tag = in.u8() & 15u;
    if (tag < fuzz::first_control_tag) {
      add(a, samples.decode(tag, in));
      continue;
    }
    switch (tag) {
      case 12:  // solve: O(1) in the samples but tens of µs, so a few per input
        if (++solves <= 4) check_solve(a);
        break;
      case 13:  // the next sample goes to the second estimator
        add(b, samples.decode(in.u8() % fuzz::first_control_tag, in));
        break;
      case 14: {  // merge b into a: the counts add up, or a is left bit-identical
        const auto before = a.moments();
        const Status st = a.merge(b);
        if (st == Status::ok) {
          MAGARRAY_FUZZ_CHECK(a.count() == before.count + b.count());
          const auto after = a.moments();
          MAGARRAY_FUZZ_CHECK(after.centre.allFinite() && after.sums.allFinite());
        } else {
          MAGARRAY_FUZZ_CHECK(st == Status::out_of_range);
          MAGARRAY_FUZZ_CHECK(same_moments(before, a.moments()));
        }
        b.reset();
        break;
      }
      default:  // 15
        a.reset();
        MAGARRAY_FUZZ_CHECK(a.count() == 0 && !a.calibration());
        break;
    }
  }
  check_solve(a);
  {  // save/restore: the restored estimator saves the same bytes
    std::vector<std::uint8_t> blob(E::state_bytes), again(E::state_bytes);
    MAGARRAY_FUZZ_CHECK(a.save(blob.data(), blob.size()) == Status::ok);
    E r(o);
    const Status st = r.restore(blob.data(), blob.size());
    MAGARRAY_FUZZ_CHECK(st ==
                        (a.options_status() == Status::ok ? Status::ok : Status::corrupt_state));
    if (st == Status::ok) {
      MAGARRAY_FUZZ_CHECK(r.save(again.data(), again.size()) == Status::ok);
      MAGARRAY_FUZZ_CHECK(blob == again);
    }
  }
  if (fuzz::verbose()) {
    typename E::Summary sol;
    const Status st = a.solve(sol);
    std::fprintf(stderr, "consistent<%s, %s>: %llu samples, solve: %s, sigma^2 %g\n",
                 sizeof(S) == 4 ? "float" : "double", sizeof(T) == 4 ? "float" : "double",
                 static_cast<unsigned long long>(a.count()), to_string(st),
                 st == Status::ok ? static_cast<double>(sol.noise_variance) : -1.0);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  // Bits 2-3 of the option mask choose the scalars: a solve under the sanitizers takes
  // milliseconds, so each input runs one combination (3: all of them).
  const unsigned which = size ? (data[0] >> 2) & 3u : 3u;
  if (which == 0 || which == 3) run<float, float>(data, size);
  if (which == 1 || which == 3) run<double, double>(data, size);
  if (which == 2 || which == 3) run<float, double>(data, size);
  return 0;
}
