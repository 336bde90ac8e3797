// libFuzzer target: AlignmentEstimator<float> and <double> on byte-derived pairs and blobs,
// and the heading on the pairs.
//
// Input: [options: min_samples u8, min_observability f32, max_iterations u16, tolerance f32]
// then ops, one tag byte each (mod 6): 0 a pair (6 f32: m, a), 1 a pair near a unit vector
// and the fixed dip (3 + 3 bytes of small offsets), 2 solve, 3 save and restore into a
// second estimator, 4 restore the next 1 + n bytes (n a byte, times 8) as a blob, 5 merge
// the second estimator into the first.
#include "fuzz_util.hpp"

#include <magarray/alignment.hpp>
#include <magarray/heading.hpp>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

using namespace magarray;
using fuzz::Bytes;

template <class S>
std::vector<std::uint8_t> blob_of(const AlignmentEstimator<S>& e) {
  std::vector<std::uint8_t> b(AlignmentEstimator<S>::state_bytes);
  MAGARRAY_FUZZ_CHECK(e.save(b.data(), b.size()) == Status::ok);
  return b;
}

/// solve(): a refusal gives no alignment; an alignment is a proper rotation, a dip within
/// ±90°, a finite symmetric covariance with a non-negative diagonal; and the heading of any
/// pair with it is in [0, 2π) with a finite 1σ, or refused.
template <class S>
void check_solve(const AlignmentEstimator<S>& e, const Vector3<S>& m, const Vector3<S>& a) {
  AlignmentSummary<S> s;
  const Status st = e.solve(s);
  MAGARRAY_FUZZ_CHECK(s.status == st && s.count == e.count());
  MAGARRAY_FUZZ_CHECK(e.calibration().has_value() == (st == Status::ok));
  if (e.options_status() != Status::ok) MAGARRAY_FUZZ_CHECK(st == e.options_status());
  if (st != Status::ok) {
    MAGARRAY_FUZZ_CHECK(!s.ambiguous && s.alignment.dip == S(0));
    return;
  }
  const Alignment<S>& al = s.alignment;
  const double tol = std::is_same_v<S, float> ? 1e-4 : 1e-10;
  MAGARRAY_FUZZ_CHECK(al.rotation.allFinite());
  MAGARRAY_FUZZ_CHECK((al.rotation.transpose() * al.rotation - Matrix3<S>::Identity()).norm() <=
                      S(tol));
  MAGARRAY_FUZZ_CHECK(al.rotation.determinant() > S(0));
  MAGARRAY_FUZZ_CHECK(std::isfinite(al.dip) && std::abs(al.dip) <= S(1.5707964));
  MAGARRAY_FUZZ_CHECK(al.covariance.allFinite() && al.covariance == al.covariance.transpose());
  MAGARRAY_FUZZ_CHECK(al.covariance.diagonal().minCoeff() >= S(0));
  MAGARRAY_FUZZ_CHECK(std::isfinite(s.residual_std) && s.residual_std >= S(0));
  MAGARRAY_FUZZ_CHECK(s.observability >= e.options().min_observability);
  Heading<S> h;
  const Status hs = tilt_compensated_heading(a, m, al, S(0), HeadingUncertainty<S>{}, h);
  if (hs == Status::ok) {
    MAGARRAY_FUZZ_CHECK(h.heading >= S(0) && h.heading < S(2 * EIGEN_PI));
    MAGARRAY_FUZZ_CHECK(std::isfinite(h.std) && h.std >= S(0));
  } else {
    MAGARRAY_FUZZ_CHECK(hs == Status::non_finite_sample || hs == Status::out_of_range ||
                        hs == Status::singular);
  }
}

/// add(): a refusal leaves the state bit-identical and counts nothing.
template <class S>
void add(AlignmentEstimator<S>& e, const Vector3<S>& m, const Vector3<S>& a) {
  const auto before = blob_of(e);
  const std::uint64_t n = e.count();
  const Status st = e.add(m, a);
  if (e.options_status() != Status::ok)
    MAGARRAY_FUZZ_CHECK(st == e.options_status());
  else if (!m.allFinite() || !a.allFinite())
    MAGARRAY_FUZZ_CHECK(st == Status::non_finite_sample);
  else
    MAGARRAY_FUZZ_CHECK(st == Status::ok || st == Status::out_of_range);
  if (st != Status::ok) {
    MAGARRAY_FUZZ_CHECK(blob_of(e) == before && e.count() == n);
    return;
  }
  MAGARRAY_FUZZ_CHECK(e.count() == n + 1);
}

template <class S>
void run(const std::uint8_t* data, std::size_t size) {
  Bytes in(data, size);
  AlignmentOptions<S> o;
  o.min_samples = in.u8();
  o.min_observability = static_cast<S>(in.raw<float>());
  o.max_iterations = in.raw<std::uint16_t>() % 64;
  const float tol = in.raw<float>();
  if (tol != 0.0f) o.tolerance = static_cast<S>(tol);
  AlignmentEstimator<S> e(o), f(o);
  Vector3<S> last_m(S(1), S(0), S(0)), last_a(S(0), S(0), S(1));
  int ops = 0;
  while (!in.empty() && ops++ < 4000) {
    switch (in.u8() % 6) {
      case 0: {
        Vector3<S> m, a;
        for (int i = 0; i < 3; ++i) m(i) = static_cast<S>(in.raw<float>());
        for (int i = 0; i < 3; ++i) a(i) = static_cast<S>(in.raw<float>());
        add(e, m, a);
        last_m = m;
        last_a = a;
        break;
      }
      case 1: {
        // A plausible pair: a random-ish vertical and the field at a 60° dip to it.
        Vector3<S> a, d;
        for (int i = 0; i < 3; ++i) a(i) = static_cast<S>(static_cast<std::int8_t>(in.u8()));
        for (int i = 0; i < 3; ++i) d(i) = static_cast<S>(static_cast<std::int8_t>(in.u8()));
        if (!(a.norm() > S(0))) a = Vector3<S>::UnitZ();
        a.normalize();
        Vector3<S> h = d - a * a.dot(d);
        if (!(h.norm() > S(0))) h = a.unitOrthogonal();
        h.normalize();
        const Vector3<S> m = S(0.5) * h - S(0.8660254) * a;  // points down at 60°
        add(e, m, a);
        add(f, m, a);
        last_m = m;
        last_a = a;
        break;
      }
      case 2: check_solve(e, last_m, last_a); break;
      case 3: {
        // An estimator's own blob restores, unless its options are invalid (which no
        // blob carries: restore refuses them).
        const auto b = blob_of(e);
        const Status st = f.restore(b.data(), b.size());
        if (e.options_status() != Status::ok) {
          MAGARRAY_FUZZ_CHECK(st == Status::corrupt_state);
          break;
        }
        MAGARRAY_FUZZ_CHECK(st == Status::ok);
        MAGARRAY_FUZZ_CHECK(blob_of(f) == b && f.count() == e.count());
        break;
      }
      case 4: {
        std::size_t got = 0;
        const std::size_t want = static_cast<std::size_t>(in.u8()) * 8 + 1;
        const std::uint8_t* p = in.take(want, got);
        // A blob of the right size with its CRC made right: the checks behind the CRC.
        std::vector<std::uint8_t> b = blob_of(e);
        for (std::size_t i = 0; i < got; ++i) b[(i * 7 + 12) % (b.size() - 4)] ^= p[i];
        const std::uint32_t crc = detail::crc32(b.data(), b.size() - 4);
        std::memcpy(b.data() + b.size() - 4, &crc, 4);
        const auto before = blob_of(f);
        const Status st = f.restore(b.data(), b.size());
        if (st != Status::ok) {
          MAGARRAY_FUZZ_CHECK(st == Status::corrupt_state || st == Status::version_mismatch);
          MAGARRAY_FUZZ_CHECK(blob_of(f) == before);
        } else {
          check_solve(f, last_m, last_a);
        }
        break;
      }
      case 5: {
        const auto before = blob_of(e);
        const Status st = e.merge(f);
        if (st != Status::ok) MAGARRAY_FUZZ_CHECK(blob_of(e) == before);
        break;
      }
    }
  }
  check_solve(e, last_m, last_a);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  run<float>(data, size);
  run<double>(data, size);
  return 0;
}
