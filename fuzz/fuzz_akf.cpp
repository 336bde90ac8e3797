// libFuzzer target: AdaptiveKalmanFilter<float> and <double> on byte-derived options, samples and
// state blobs.
//
// Input: [option mask][F: f32][options the mask selects][unit exponent] then ops
// (sample_stream.hpp; control tags: 12 checkpoint, 13 corrupted blob, 14 raw blob,
// 15 reset or covariance queries). The same bytes drive a float and a double filter.
#include "invariants.hpp"
#include "sample_stream.hpp"

#include <magarray/akf.hpp>

#include <array>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <optional>
#include <vector>

namespace {

using namespace magarray;
using fuzz::Bytes;

template <class S>
using Akf = AdaptiveKalmanFilter<S>;
template <class S>
using Blob = std::array<std::uint8_t, Akf<S>::state_bytes>;
template <class S>
using Other = std::conditional_t<std::is_same_v<S, float>, double, float>;

/// save() output. It must succeed, write every byte and be deterministic: two
/// buffers pre-filled with different bytes must come out identical.
template <class S>
Blob<S> saved(const Akf<S>& f) {
  Blob<S> a, b;
  a.fill(0x00);
  b.fill(0xFF);
  MAGARRAY_FUZZ_CHECK(f.save(a.data(), a.size()) == Status::ok);
  MAGARRAY_FUZZ_CHECK(f.save(b.data(), b.size()) == Status::ok);
  MAGARRAY_FUZZ_CHECK(a == b);
  return a;
}

/// The saved filter's state, printed when its blob does not restore. Read through the
/// filter's own accessors: a copy of the blob's layout here went stale as the layout grew.
template <class S>
void describe(const Akf<S>& f) {
  const Vector3<S>& c = f.centre();
  const Vector9<S> x = f.normalized_x();
  const Matrix9<S> P = f.normalized_P();
  std::fprintf(stderr,
               "saved state: %s form, count %llu, centre %g %g %g, scale %g, lambda' %g, x' %s, "
               "P' %s, min diag P' %g\n",
               f.information_form() ? "information" : "U-D",
               static_cast<unsigned long long>(f.count()), double(c(0)), double(c(1)), double(c(2)),
               double(f.scale()), double(f.normalized_lambda()),
               x.allFinite() ? "finite" : "not finite", P.allFinite() ? "finite" : "not finite",
               double(P.diagonal().minCoeff()));
}

template <class S>
typename Akf<S>::Options decode_options(Bytes& in) {
  typename Akf<S>::Options o;
  const std::uint8_t mask = in.u8();
  auto f = [&in] { return static_cast<S>(in.raw<float>()); };
  o.field_norm = f();
  if (mask & 1u) o.centre = Vector3<S>(f(), f(), f());
  if (mask & 2u) o.scale = f();
  if (mask & 4u) {
    Vector9<S> x;
    for (int i = 0; i < 9; ++i) x(i) = f();
    o.initial_x = x;
  }
  if (mask & 8u) o.initial_variance = f();
  if (mask & 16u) o.initial_lambda = f();
  if (mask & 32u) {
    o.lambda_recursion = static_cast<LambdaRecursion>(in.u8());  // any byte, 2..255 invalid
    o.lambda_prior_weight = f();
  }
  if (mask & 64u) {
    o.lambda_floor = f();
    o.forgetting = f();
  }
  if (mask & 128u) o.min_samples = in.raw<std::uint32_t>();
  return o;
}

/// Invariants of the whole filter that hold after any operation.
template <class S>
void check_filter(const Akf<S>& f) {
  const auto cal = f.calibration();
  if (f.options_status() != Status::ok) {
    MAGARRAY_FUZZ_CHECK(!cal);
    return;
  }
  if (!cal) return;
  MAGARRAY_FUZZ_CHECK(f.count() >= f.options().min_samples);
  fuzz::check_calibration(*cal, f.options().field_norm);
}

/// A rejected sample leaves save() bit-identical; an accepted one counts one more.
template <class S>
void update(Akf<S>& f, const Vector3<S>& m) {
  const Akf<S> before = f;
  const Status st = f.update(m);
  if (f.options_status() != Status::ok)
    MAGARRAY_FUZZ_CHECK(st == f.options_status());
  else if (!m.allFinite())
    MAGARRAY_FUZZ_CHECK(st == Status::non_finite_sample);
  else
    MAGARRAY_FUZZ_CHECK(st == Status::ok || st == Status::out_of_range || st == Status::outlier);
  if (st == Status::outlier) {
    // The gate counts the outlier (saved, for outlier_patience); the estimate is untouched.
    const Matrix9<S> Pa = f.normalized_P(), Pb = before.normalized_P();
    const Vector9<S> xa = f.normalized_x(), xb = before.normalized_x();
    MAGARRAY_FUZZ_CHECK(std::memcmp(xa.data(), xb.data(), sizeof xa) == 0);
    MAGARRAY_FUZZ_CHECK(std::memcmp(Pa.data(), Pb.data(), sizeof Pa) == 0);
    MAGARRAY_FUZZ_CHECK(f.count() == before.count());
    return;
  }
  if (st != Status::ok) {
    MAGARRAY_FUZZ_CHECK(saved(f) == saved(before));
    return;
  }
  // A re-centring (Options::recentre_patience) starts again at this sample: one sample.
  const bool recentred = before.count() > 0 && f.count() == 1 && f.centre() == m;
  MAGARRAY_FUZZ_CHECK(f.count() == before.count() + 1 || recentred);
  MAGARRAY_FUZZ_CHECK(f.normalized_x().allFinite());
  MAGARRAY_FUZZ_CHECK(std::isfinite(f.normalized_lambda()) && f.normalized_lambda() > S(0));
  // The calibration (a few 3x3 eigen-decompositions) at counts 1, 2, 4, 8, ... and at
  // every control op and the end: checking after every sample would slow fuzzing tenfold.
  const std::uint64_t k = f.count();
  if ((k & (k - 1)) == 0) check_filter(f);
}

/// restore(): refused leaves the filter bit-identical; accepted gives a filter whose
/// own blob restores to itself.
template <class S>
Status restore(Akf<S>& f, const std::uint8_t* blob, std::size_t size) {
  const Blob<S> before = saved(f);
  const Status st = f.restore(blob, size);
  if (st != Status::ok) {
    MAGARRAY_FUZZ_CHECK(st == Status::corrupt_state || st == Status::version_mismatch);
    MAGARRAY_FUZZ_CHECK(saved(f) == before);
    return st;
  }
  MAGARRAY_FUZZ_CHECK(size >= Akf<S>::state_bytes);
  MAGARRAY_FUZZ_CHECK(f.options_status() == Status::ok);
  const Blob<S> now = saved(f);
  Akf<S> g{typename Akf<S>::Options{}};
  MAGARRAY_FUZZ_CHECK(g.restore(now.data(), now.size()) == Status::ok);
  MAGARRAY_FUZZ_CHECK(saved(g) == now);
  check_filter(f);
  return st;
}

template <class S>
void fix_crc(std::uint8_t* blob) {
  const std::uint32_t crc = detail::crc32(blob, Akf<S>::state_bytes - 4);
  std::memcpy(blob + Akf<S>::state_bytes - 4, &crc, 4);
}

template <class S>
void run(const std::uint8_t* data, std::size_t size) {
  Bytes in(data, size);
  const typename Akf<S>::Options opt = decode_options<S>(in);
  fuzz::SampleDecoder<S> samples(in.u8());
  Akf<S> f(opt);
  MAGARRAY_FUZZ_CHECK(f.options_status() == opt.validate());
  // A copy restored at the last checkpoint, fed the same samples: it must stay identical.
  std::optional<Akf<S>> shadow;
  constexpr std::size_t N = Akf<S>::state_bytes;

  for (int ops = 0; ops < 20000 && !in.empty(); ++ops) {
    const unsigned tag = in.u8() & 15u;
    if (tag < fuzz::first_control_tag) {
      const Vector3<S> m = samples.decode(tag, in);
      update(f, m);
      if (shadow) {
        (void)shadow->update(m);
        MAGARRAY_FUZZ_CHECK(shadow->count() == f.count());
      }
      continue;
    }
    switch (tag) {
      case 12: {  // checkpoint: save, restore elsewhere, truncations, the other scalar type
        const Blob<S> blob = saved(f);
        if (shadow) MAGARRAY_FUZZ_CHECK(saved(*shadow) == blob);
        typename Akf<S>::Options fresh;
        fresh.field_norm = S(1);
        Akf<S> g(fresh);
        const Status st = restore(g, blob.data(), blob.size());
        if (f.options_status() == Status::ok) {
          if (st != Status::ok) describe(f);
          MAGARRAY_FUZZ_CHECK(st == Status::ok);
          MAGARRAY_FUZZ_CHECK(saved(g) == blob);
        } else {
          MAGARRAY_FUZZ_CHECK(st == Status::corrupt_state);  // invalid options are never loaded
        }
        const std::size_t cut = in.raw<std::uint16_t>() % N;
        Akf<S> h(fresh);
        MAGARRAY_FUZZ_CHECK(restore(h, blob.data(), cut) != Status::ok);
        typename Akf<Other<S>>::Options other_opt;
        other_opt.field_norm = Other<S>(1);
        Akf<Other<S>> o(other_opt);
        MAGARRAY_FUZZ_CHECK(restore(o, blob.data(), blob.size()) == Status::version_mismatch);
        if (st == Status::ok) shadow = g;
        break;
      }
      case 13: {  // a saved blob with 1..4 bytes changed, its CRC left or fixed
        const std::uint8_t flags = in.u8();
        const Blob<S> orig = saved(f);
        Blob<S> blob = orig;
        const unsigned edits = 1u + (flags >> 1) % 4u;
        for (unsigned k = 0; k < edits; ++k) {
          const std::size_t pos = in.raw<std::uint16_t>() % N;
          std::uint8_t x = in.u8();
          if (x == 0) x = 0x80;
          blob[pos] ^= x;
        }
        const bool fixed = flags & 1u;
        if (fixed) fix_crc<S>(blob.data());
        const Status st = restore(f, blob.data(), blob.size());
        if (blob == orig) MAGARRAY_FUZZ_CHECK(st == Status::ok || f.options_status() != Status::ok);
        // CRC-32 detects every error confined to one byte.
        if (!fixed && edits == 1) MAGARRAY_FUZZ_CHECK(st != Status::ok);
        shadow.reset();
        break;
      }
      case 14: {  // raw bytes as a blob, optionally with a valid header and CRC
        const std::uint8_t flags = in.u8();
        const std::size_t len = in.raw<std::uint16_t>() % (N + 8);
        std::size_t got = 0;
        const std::uint8_t* p = in.take(len, got);
        std::vector<std::uint8_t> blob(p, p + got);
        if ((flags & 1u) && blob.size() >= Akf<S>::state_header_bytes) {
          detail::ByteWriter w(blob.data());
          w.put(Akf<S>::state_magic);
          w.put(Akf<S>::state_version);
          w.put(static_cast<std::uint8_t>(sizeof(S)));
          w.put(static_cast<std::uint8_t>(0));
          w.put(static_cast<std::uint32_t>(N - Akf<S>::state_header_bytes));
        }
        if ((flags & 2u) && blob.size() >= N) fix_crc<S>(blob.data());
        (void)restore(f, blob.data(), blob.size());
        shadow.reset();
        break;
      }
      default: {  // 15: reset, or the covariance queries
        const std::uint8_t what = in.u8();
        if (what % 4u == 0) {
          f.reset();
          MAGARRAY_FUZZ_CHECK(f.count() == 0 && !f.calibration());
          if (shadow) shadow->reset();
        } else {
          const bool have = f.calibration().has_value();
          MAGARRAY_FUZZ_CHECK(f.bias_covariance().has_value() == have);
          MAGARRAY_FUZZ_CHECK(f.R_covariance().has_value() == have);
          (void)f.P();
          (void)f.x();
          (void)f.lambda();
        }
        break;
      }
    }
  }
  check_filter(f);
  if (shadow) MAGARRAY_FUZZ_CHECK(saved(*shadow) == saved(f));
  if (fuzz::verbose())
    std::fprintf(stderr, "akf<%s>: options %s, %llu samples, calibration %s\n",
                 sizeof(S) == 4 ? "float" : "double", to_string(f.options_status()),
                 static_cast<unsigned long long>(f.count()), f.calibration() ? "yes" : "no");
  // save() into too small a buffer is refused and writes nothing.
  std::array<std::uint8_t, N> small;
  small.fill(0x5A);
  MAGARRAY_FUZZ_CHECK(f.save(small.data(), N - 1) == Status::size_mismatch);
  for (auto c : small) MAGARRAY_FUZZ_CHECK(c == 0x5A);
  MAGARRAY_FUZZ_CHECK(f.save(nullptr, N) == Status::size_mismatch);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  run<float>(data, size);
  run<double>(data, size);
  return 0;
}
