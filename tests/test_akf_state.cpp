// Saved AKF states under damage: every truncation, every single-byte corruption, other versions and
// scalar types.
//
// Written against the public save/restore contract only (state_bytes, state_version,
// state_magic, state_header_bytes, save(), restore()), so that it holds for any blob layout:
// the only layout facts used are the ones akf.hpp documents (the header starts with the magic
// and then the version; the blob ends with a CRC-32 of everything before it), and each of them
// is checked against a real blob before it is relied on.
#include <magarray/akf.hpp>

#include "akf_test_util.hpp"
#include "test_util.hpp"

#include <algorithm>
#include <array>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <type_traits>
#include <vector>

namespace magarray {
namespace {

using test::Scalars;
using test::Source;
using Blob = std::vector<std::uint8_t>;

/// Standard CRC-32 (IEEE 802.3, reflected 0xEDB88320): what akf.hpp documents as the blob's
/// trailer. Written here independently of the library; checked against the saved trailer.
std::uint32_t crc32_ieee(const std::uint8_t* p, std::size_t n) {
  std::uint32_t c = 0xFFFFFFFFu;
  for (std::size_t i = 0; i < n; ++i) {
    c ^= p[i];
    for (int b = 0; b < 8; ++b) c = (c & 1u) ? (c >> 1) ^ 0xEDB88320u : c >> 1;
  }
  return ~c;
}

/// The blob with its trailing CRC-32 recomputed over the rest (native byte order, as saved).
Blob with_crc(Blob b) {
  const std::uint32_t c = crc32_ieee(b.data(), b.size() - 4);
  std::memcpy(b.data() + b.size() - 4, &c, 4);
  return b;
}

template <class S>
class AkfState : public ::testing::Test {
 protected:
  using Filter = AdaptiveKalmanFilter<S>;
  static constexpr std::size_t kBytes = Filter::state_bytes;

  AkfState()
      : run_(test::paper_run<S>(21, 600, Source::sensor1)),
        src_(test::akf_options<S>(run_.F)),
        dst_(dst_options()) {
    for (std::size_t k = 0; k < 400; ++k) EXPECT_EQ(src_.update(run_.samples[k]), Status::ok);
    // The target: other options, another stream, another sample count. A restore that
    // loaded any part of a refused blob would show in its saved bytes.
    const auto other = test::paper_run<S>(22, 150, Source::array);
    EXPECT_EQ(test::feed(dst_, other.samples), Status::ok);
    good_ = test::state_blob(src_);
    dst_before_ = test::state_blob(dst_);
  }

  static typename Filter::Options dst_options() {
    auto o = test::akf_options<S>(500.0);
    o.forgetting = S(0.999);
    o.centre = Vector3<S>(S(10), S(-20), S(30));
    o.lambda_recursion = LambdaRecursion::paper_eq21;
    o.min_samples = 20;
    return o;
  }

  /// restore() from an exactly sized copy of `b` (so that AddressSanitizer sees any read past
  /// its end); the target must be bit-identical afterwards unless the restore succeeded.
  Status restore_copy(const std::uint8_t* b, std::size_t n) {
    const std::unique_ptr<std::uint8_t[]> copy(new std::uint8_t[n]);
    if (n > 0) std::memcpy(copy.get(), b, n);
    return dst_.restore(copy.get(), n);
  }
  bool dst_untouched() const { return test::state_blob(dst_) == dst_before_; }

  test::Run<S> run_;
  Filter src_, dst_;
  Blob good_, dst_before_;
};
TYPED_TEST_SUITE(AkfState, Scalars);

TYPED_TEST(AkfState, FixtureIsMeaningful) {
  // save() is deterministic and the target differs from the source in most of its bytes.
  EXPECT_EQ(test::state_blob(this->src_), this->good_);
  ASSERT_EQ(this->good_.size(), this->kBytes);
  std::size_t differ = 0;
  for (std::size_t i = 0; i < this->kBytes; ++i) differ += this->good_[i] != this->dst_before_[i];
  EXPECT_GT(differ, this->kBytes / 2) << differ << " of " << this->kBytes << " bytes differ";
}

TYPED_TEST(AkfState, SaveWritesExactlyStateBytes) {
  using F = typename TestFixture::Filter;
  constexpr std::size_t n = F::state_bytes;
  Blob buf(n + 16, 0xA5);
  ASSERT_EQ(this->src_.save(buf.data(), buf.size()), Status::ok);
  EXPECT_TRUE(
      std::equal(buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(n), this->good_.begin()));
  for (std::size_t i = n; i < buf.size(); ++i) EXPECT_EQ(buf[i], 0xA5) << i;
  for (std::size_t cap : {std::size_t{0}, std::size_t{1}, n / 2, n - 1})
    EXPECT_EQ(this->src_.save(buf.data(), cap), Status::size_mismatch) << cap;
}

TYPED_TEST(AkfState, EveryTruncationIsRefusedAsCorrupt) {
  for (std::size_t n = 0; n < this->kBytes; ++n) {
    ASSERT_EQ(this->restore_copy(this->good_.data(), n), Status::corrupt_state) << "length " << n;
    ASSERT_TRUE(this->dst_untouched()) << "length " << n;
  }
  EXPECT_EQ(this->dst_.restore(this->good_.data(), 0), Status::corrupt_state);
  EXPECT_EQ(this->dst_.restore(nullptr, this->kBytes), Status::corrupt_state);
  EXPECT_TRUE(this->dst_untouched());
}

TYPED_TEST(AkfState, EverySingleByteCorruptionIsRefused) {
  // A CRC-32 detects every error burst of up to 32 bits, so no single damaged byte may pass.
  // Inside the header a damaged version or scalar-size field may read as another format
  // (version_mismatch); anywhere else the only right answer is corrupt_state.
  std::size_t as_corrupt = 0, as_version = 0;
  for (std::size_t i = 0; i < this->kBytes; ++i) {
    for (const std::uint8_t mask : {std::uint8_t{0x01}, std::uint8_t{0x80}, std::uint8_t{0xFF}}) {
      Blob bad = this->good_;
      bad[i] = static_cast<std::uint8_t>(bad[i] ^ mask);
      const Status st = this->restore_copy(bad.data(), bad.size());
      const bool in_header = i < TestFixture::Filter::state_header_bytes;
      ASSERT_TRUE(st == Status::corrupt_state || (in_header && st == Status::version_mismatch))
          << "offset " << i << " mask " << int{mask} << ": " << to_string(st);
      ASSERT_TRUE(this->dst_untouched()) << "offset " << i << " mask " << int{mask};
      (st == Status::corrupt_state ? as_corrupt : as_version)++;
    }
  }
  EXPECT_EQ(as_corrupt + as_version, 3 * this->kBytes);
}

TYPED_TEST(AkfState, ChecksummedPayloadDamageLoadsAllOrNothing) {
  // The same single-byte damage in the payload, but with the CRC-32 recomputed: the blob is
  // well formed and only its values say whether it is a possible state. Whatever restore()
  // decides, it decides for the whole filter: a refusal (corrupt_state: an impossible state)
  // leaves the target bit-identical; an acceptance loads the same filter as into a fresh one,
  // nothing of the target's old state or options surviving.
  using F = typename TestFixture::Filter;
  ASSERT_EQ(with_crc(this->good_), this->good_) << "trailer is not a CRC-32 of the rest";
  std::size_t refused = 0, accepted = 0;
  for (std::size_t i = F::state_header_bytes; i + 4 < this->kBytes; ++i) {
    for (const std::uint8_t mask : {std::uint8_t{0x01}, std::uint8_t{0x80}, std::uint8_t{0xFF}}) {
      Blob bad = this->good_;
      bad[i] = static_cast<std::uint8_t>(bad[i] ^ mask);
      bad = with_crc(bad);
      F target = this->dst_;
      const Status st = target.restore(bad.data(), bad.size());
      if (st == Status::ok) {
        ++accepted;
        F fresh{typename F::Options{}};
        ASSERT_EQ(fresh.restore(bad.data(), bad.size()), Status::ok);
        ASSERT_EQ(test::state_blob(target), test::state_blob(fresh)) << "offset " << i;
      } else {
        ++refused;
        ASSERT_EQ(st, Status::corrupt_state) << "offset " << i << " mask " << int{mask};
        ASSERT_EQ(test::state_blob(target), this->dst_before_)
            << "offset " << i << " mask " << int{mask};
      }
    }
  }
  std::printf("checksummed payload damage: %zu refused as impossible, %zu loaded whole\n", refused,
              accepted);
  EXPECT_GT(refused, 0u);  // the semantic checks were exercised, not only the checksum
}

TYPED_TEST(AkfState, OtherFormatVersionIsRefused) {
  using F = typename TestFixture::Filter;
  // Layout facts from akf.hpp: the header is "magic, version, scalar size, reserved byte,
  // payload length", so the version (a decltype(state_version)) follows the magic at offset
  // sizeof(state_magic); the blob ends in a CRC-32 of all bytes before it. Both are checked
  // on a real blob first, so a change of layout fails here instead of testing nothing.
  using Version = std::remove_cv_t<decltype(F::state_version)>;
  constexpr std::size_t at = sizeof(F::state_magic);
  static_assert(at + sizeof(Version) <= F::state_header_bytes, "version lies in the header");
  Blob good = this->good_;
  ASSERT_EQ(std::memcmp(good.data(), &F::state_magic, sizeof(F::state_magic)), 0)
      << "magic not first";
  ASSERT_EQ(std::memcmp(good.data() + at, &F::state_version, sizeof(Version)), 0)
      << "version does not follow the magic";
  ASSERT_EQ(with_crc(good), good) << "trailer is not a CRC-32 of the rest";

  const Version v = F::state_version;
  for (const Version other : {Version(v + 1), Version(v - 1), Version(v + 0x100),
                              static_cast<Version>(~Version(0)), Version(0)}) {
    if (other == v) continue;
    Blob b = good;
    std::memcpy(b.data() + at, &other, sizeof(Version));
    // With a valid checksum it is a well-formed blob of another version...
    EXPECT_EQ(this->restore_copy(with_crc(b).data(), b.size()), Status::version_mismatch) << other;
    EXPECT_TRUE(this->dst_untouched()) << other;
    // ...and with the old checksum still refused.
    const Status st = this->restore_copy(b.data(), b.size());
    EXPECT_TRUE(st == Status::corrupt_state || st == Status::version_mismatch) << to_string(st);
    EXPECT_TRUE(this->dst_untouched()) << other;
  }
  // Control: the same edit back to the right version restores.
  Blob same = good;
  std::memcpy(same.data() + at, &v, sizeof(Version));
  EXPECT_EQ(this->restore_copy(with_crc(same).data(), same.size()), Status::ok);
}

TYPED_TEST(AkfState, BlobOfTheOtherScalarTypeIsRefused) {
  using S = TypeParam;
  using T = std::conditional_t<std::is_same_v<S, float>, double, float>;
  using G = AdaptiveKalmanFilter<T>;
  const auto run = test::paper_run<T>(21, 400, Source::sensor1);
  G other(test::akf_options<T>(run.F));
  ASSERT_EQ(test::feed(other, run.samples), Status::ok);
  const Blob ob = test::state_blob(other);
  ASSERT_EQ(ob.size(), G::state_bytes);
  EXPECT_EQ(this->restore_copy(ob.data(), ob.size()), Status::version_mismatch);
  EXPECT_TRUE(this->dst_untouched());
  // Cut or zero-padded to this type's size it is both foreign and malformed: refused either way.
  Blob resized = ob;
  resized.resize(this->kBytes, 0);
  const Status st = this->restore_copy(resized.data(), resized.size());
  EXPECT_TRUE(st == Status::corrupt_state || st == Status::version_mismatch) << to_string(st);
  EXPECT_TRUE(this->dst_untouched());
  // And the other way round: a blob of this type into the other type's filter.
  const Blob other_before = test::state_blob(other);
  EXPECT_EQ(other.restore(this->good_.data(), this->good_.size()), Status::version_mismatch);
  EXPECT_EQ(test::state_blob(other), other_before);
}

/// Feeds both filters the same samples; after each one their states, calibrations and P must
/// be bit-identical.
template <class S>
void expect_same_future(AdaptiveKalmanFilter<S>& a, AdaptiveKalmanFilter<S>& b,
                        const std::vector<Vector3<S>>& samples) {
  for (std::size_t k = 0; k < samples.size(); ++k) {
    const Status sa = a.update(samples[k]);
    ASSERT_EQ(b.update(samples[k]), sa) << k;
    ASSERT_EQ(test::state_blob(b), test::state_blob(a)) << k;
  }
  const auto ca = a.calibration(), cb = b.calibration();
  ASSERT_TRUE(ca && cb);
  EXPECT_EQ(std::memcmp(ca->R.data(), cb->R.data(), sizeof(S) * 9), 0);
  EXPECT_EQ(std::memcmp(ca->b.data(), cb->b.data(), sizeof(S) * 3), 0);
  const Matrix9<S> Pa = a.P(), Pb = b.P();
  EXPECT_EQ(std::memcmp(Pa.data(), Pb.data(), sizeof(S) * 81), 0);
  const Vector9<S> xa = a.x(), xb = b.x();
  EXPECT_EQ(std::memcmp(xa.data(), xb.data(), sizeof(S) * 9), 0);
  EXPECT_EQ(a.count(), b.count());
}

TYPED_TEST(AkfState, CorrectBlobResumesBitIdentically) {
  using S = TypeParam;
  using F = typename TestFixture::Filter;
  // Into the previously updated target (other options): everything is replaced.
  ASSERT_EQ(this->restore_copy(this->good_.data(), this->good_.size()), Status::ok);
  EXPECT_EQ(test::state_blob(this->dst_), this->good_);
  EXPECT_EQ(this->dst_.options_status(), Status::ok);
  EXPECT_EQ(this->dst_.options().lambda_recursion, LambdaRecursion::noise_variance);
  EXPECT_FALSE(this->dst_.options().centre.has_value());
  EXPECT_EQ(this->dst_.count(), 400u);
  const std::vector<Vector3<S>> rest(this->run_.samples.begin() + 400, this->run_.samples.end());
  F a = this->src_;
  expect_same_future(a, this->dst_, rest);
  // Into a filter whose options are invalid (field_norm unset): the blob's options apply.
  F blank{typename F::Options{}};
  ASSERT_NE(blank.options_status(), Status::ok);
  ASSERT_EQ(blank.restore(this->good_.data(), this->good_.size()), Status::ok);
  EXPECT_EQ(blank.options_status(), Status::ok);
  F b = this->src_;
  expect_same_future(b, blank, rest);
}

TYPED_TEST(AkfState, RunOfExcursionRefusalsIsSavedAndResumed) {
  // A garbage first sample, then half the run of refusals it causes (Options::
  // recentre_patience): the blob must carry the run, or the restored filter would re-centre
  // later than the original and their futures part.
  using S = TypeParam;
  using F = typename TestFixture::Filter;
  F a(test::akf_options<S>(this->run_.F));
  ASSERT_EQ(a.update(Vector3<S>::Constant(S(1e10))), Status::ok);
  const std::size_t half = a.options().recentre_patience / 2;
  ASSERT_GT(half, 0u);
  for (std::size_t k = 0; k < half; ++k)
    ASSERT_EQ(a.update(this->run_.samples[k]), Status::outlier) << k;
  const Blob blob = test::state_blob(a);
  ASSERT_EQ(this->restore_copy(blob.data(), blob.size()), Status::ok);
  EXPECT_EQ(test::state_blob(this->dst_), blob);
  const std::vector<Vector3<S>> rest(this->run_.samples.begin() + half, this->run_.samples.end());
  expect_same_future(a, this->dst_, rest);  // through the re-centring
  EXPECT_EQ(this->dst_.count() + a.options().recentre_patience, this->run_.samples.size());
}

TYPED_TEST(AkfState, FreshFilterRoundTrips) {
  using S = TypeParam;
  using F = typename TestFixture::Filter;
  F fresh(test::akf_options<S>(this->run_.F));
  const Blob blob = test::state_blob(fresh);
  ASSERT_EQ(this->restore_copy(blob.data(), blob.size()), Status::ok);
  EXPECT_EQ(this->dst_.count(), 0u);
  EXPECT_FALSE(this->dst_.calibration().has_value());
  const std::vector<Vector3<S>> first(this->run_.samples.begin(), this->run_.samples.begin() + 300);
  expect_same_future(fresh, this->dst_, first);
}

TYPED_TEST(AkfState, LongerBlobNeverLoadsAnotherState) {
  // akf.hpp calls state_bytes the exact size of a saved state and does not say what restore()
  // does with bytes after it. Either answer is safe, and nothing else is: a refusal leaves the
  // target untouched, an acceptance loads exactly the saved state whatever the extra bytes.
  using S = TypeParam;
  using F = typename TestFixture::Filter;
  const std::vector<Vector3<S>> rest(this->run_.samples.begin() + 400,
                                     this->run_.samples.begin() + 450);
  for (const std::size_t extra : {std::size_t{1}, std::size_t{3}, this->kBytes}) {
    for (const std::uint8_t fill : {std::uint8_t{0x00}, std::uint8_t{0xFF}}) {
      Blob longer = this->good_;
      longer.resize(this->kBytes + extra, fill);
      F target = this->dst_;
      const Status st = target.restore(longer.data(), longer.size());
      if (st == Status::ok) {
        EXPECT_EQ(test::state_blob(target), this->good_) << extra;
        F a = this->src_;
        expect_same_future(a, target, rest);
      } else {
        EXPECT_TRUE(st == Status::corrupt_state || st == Status::size_mismatch) << to_string(st);
        EXPECT_EQ(test::state_blob(target), this->dst_before_) << extra;
      }
    }
  }
  // A good blob followed by another filter's blob (extra = a whole state) behaves the same.
  Blob two = this->good_;
  two.insert(two.end(), this->dst_before_.begin(), this->dst_before_.end());
  F target = this->dst_;
  const Status st = target.restore(two.data(), two.size());
  EXPECT_TRUE(st == Status::ok ? test::state_blob(target) == this->good_
                               : test::state_blob(target) == this->dst_before_);
}

}  // namespace
}  // namespace magarray
