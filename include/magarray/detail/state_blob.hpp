// Versioned, CRC-32 protected byte blobs that the estimators save their state into.
#pragma once

#include <magarray/config.hpp>
#include <magarray/status.hpp>

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

namespace magarray {
namespace detail {

/// CRC-32 (IEEE 802.3, reflected polynomial 0xEDB88320), bitwise: no table, no heap.
inline std::uint32_t crc32(const std::uint8_t* data, std::size_t n) noexcept {
  std::uint32_t c = 0xFFFFFFFFu;
  for (std::size_t i = 0; i < n; ++i) {
    c ^= data[i];
    for (int b = 0; b < 8; ++b) c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
  }
  return ~c;
}

/// Sequential writer of trivially copyable values into a caller's byte buffer.
class ByteWriter {
 public:
  explicit ByteWriter(std::uint8_t* p = nullptr) : p_(p) {}
  template <class T>
  void put(const T& v) {
    static_assert(std::is_trivially_copyable_v<T>);
    std::memcpy(p_ + n_, &v, sizeof(T));
    n_ += sizeof(T);
  }
  /// The next n bytes, for a nested blob written in place; the writer moves past them.
  std::uint8_t* reserve(std::size_t n) {
    std::uint8_t* at = p_ + n_;
    n_ += n;
    return at;
  }
  std::size_t size() const { return n_; }

 private:
  std::uint8_t* p_;
  std::size_t n_ = 0;
};

/// Sequential reader of the values a ByteWriter wrote.
class ByteReader {
 public:
  explicit ByteReader(const std::uint8_t* p = nullptr) : p_(p) {}
  template <class T>
  T get() {
    static_assert(std::is_trivially_copyable_v<T>);
    T v;
    std::memcpy(&v, p_ + n_, sizeof(T));
    n_ += sizeof(T);
    return v;
  }
  /// The next n bytes (a nested blob); the reader moves past them.
  const std::uint8_t* skip(std::size_t n) {
    const std::uint8_t* at = p_ + n_;
    n_ += n;
    return at;
  }
  std::size_t size() const { return n_; }

 private:
  const std::uint8_t* p_;
  std::size_t n_ = 0;
};

/// The layout every saved state shares: a header (magic, format version, scalar size,
/// a reserved byte, payload length), the payload, and the CRC-32 of all before it.
/// Native byte order.
struct BlobFormat {
  std::uint32_t magic;
  std::uint16_t version;
  std::uint8_t scalar_size;  ///< sizeof(S): a float state never restores as double
  std::size_t bytes;         ///< the whole blob, header and CRC included

  /// Size of the header: magic, version, scalar size, reserved byte, payload length.
  static constexpr std::size_t header_bytes = 4 + 2 + 1 + 1 + 4;

  /// Writes the header into out[0, capacity); the payload follows through `w`.
  /// Status::size_mismatch when the buffer is smaller than the blob.
  Status begin(std::uint8_t* out, std::size_t capacity, ByteWriter& w) const {
    if (out == nullptr || capacity < bytes) return Status::size_mismatch;
    w = ByteWriter(out);
    w.put(magic);
    w.put(version);
    w.put(scalar_size);
    w.put(static_cast<std::uint8_t>(0));
    w.put(static_cast<std::uint32_t>(bytes - header_bytes));
    return Status::ok;
  }
  /// Appends the CRC-32 of everything written before it; the blob is then complete.
  Status end(std::uint8_t* out, ByteWriter& w) const {
    w.put(crc32(out, w.size()));
    MAGARRAY_ASSERT(w.size() == bytes);
    return Status::ok;
  }

  /// Checks the header and the CRC; on ok, `r` is positioned at the payload. Refusals:
  /// corrupt_state (truncated, damaged) or version_mismatch (another format version, or
  /// saved with another scalar type).
  Status open(const std::uint8_t* in, std::size_t size, ByteReader& r) const {
    if (in == nullptr || size < header_bytes) return Status::corrupt_state;
    r = ByteReader(in);
    if (r.get<std::uint32_t>() != magic) return Status::corrupt_state;
    const auto v = r.get<std::uint16_t>();
    const auto s = r.get<std::uint8_t>();
    (void)r.get<std::uint8_t>();
    const auto length = r.get<std::uint32_t>();
    const bool other_format = v != version || s != scalar_size;
    if (size < bytes || length != bytes - header_bytes)
      return other_format ? Status::version_mismatch : Status::corrupt_state;
    std::uint32_t crc;
    std::memcpy(&crc, in + bytes - 4, 4);
    if (crc != crc32(in, bytes - 4)) return Status::corrupt_state;
    if (other_format) return Status::version_mismatch;
    return Status::ok;
  }
};

}  // namespace detail
}  // namespace magarray
