// Byte-derived magnetometer samples for the estimator fuzz targets (the stream format is in
// README).
#pragma once

#include "fuzz_util.hpp"

#include <magarray/types.hpp>

#include <cmath>
#include <cstdint>
#include <limits>

namespace magarray::fuzz {

/// A double as S without undefined behaviour: out of S's range gives ±Inf.
template <class S>
S narrow(double v) {
  if (std::isnan(v)) return std::numeric_limits<S>::quiet_NaN();
  if (v > static_cast<double>(std::numeric_limits<S>::max()))
    return std::numeric_limits<S>::infinity();
  if (v < static_cast<double>(std::numeric_limits<S>::lowest()))
    return -std::numeric_limits<S>::infinity();
  return static_cast<S>(v);
}

/// Values that break naive arithmetic: NaN, ±Inf, the extremes, subnormals, -0.
template <class S>
S special_value(unsigned k) {
  using L = std::numeric_limits<S>;
  switch (k % 12) {
    case 0: return L::quiet_NaN();
    case 1: return L::infinity();
    case 2: return -L::infinity();
    case 3: return L::max();
    case 4: return L::lowest();
    case 5: return L::min();
    case 6: return L::denorm_min();
    case 7: return -S(0);
    case 8: return L::epsilon();
    case 9: return std::sqrt(L::max());              // its square overflows
    case 10: return std::sqrt(std::sqrt(L::max()));  // its fourth power overflows
    default: return S(1) / L::epsilon();
  }
}

/// Tags 0..11 of a stream are samples; 12..15 are left to each target (control ops).
inline constexpr unsigned first_control_tag = 12;

/// Decodes the sample ops of a stream. Each op starts with a tag byte (tag & 15):
///   0-6  three int16 ADC counts times `unit` (what a MEMS sensor delivers)
///   7    three float32 bit patterns          8  three float64 bit patterns
///   9    the previous sample plus three int8 steps times `unit` (slow rotation)
///   10   the previous sample with one axis set to a special value (byte: axis, which)
///   11   the previous sample again (a stuck sensor)
/// Samples are decoded in double and narrowed to S (Inf when out of range).
template <class S>
class SampleDecoder {
 public:
  /// unit = 2^(e mod 48 − 24): int16 counts then span about 2^-24 .. 2^39.
  explicit SampleDecoder(std::uint8_t unit_exponent)
      : unit_(std::ldexp(1.0, static_cast<int>(unit_exponent % 48u) - 24)) {}

  double unit() const { return unit_; }

  /// Decodes the sample of `tag` (tag & 15 < first_control_tag) into `out`.
  Vector3<S> decode(unsigned tag, Bytes& in) {
    Vector3<double> m = prev_;
    switch (tag & 15u) {
      case 7:
        for (int a = 0; a < 3; ++a) m(a) = static_cast<double>(in.raw<float>());
        break;
      case 8:
        for (int a = 0; a < 3; ++a) m(a) = in.raw<double>();
        break;
      case 9:
        for (int a = 0; a < 3; ++a)
          m(a) = prev_(a) + unit_ * static_cast<double>(in.raw<std::int8_t>());
        break;
      case 10: {
        const unsigned b = in.u8();
        Vector3<S> s;
        for (int a = 0; a < 3; ++a) s(a) = narrow<S>(prev_(a));
        s(static_cast<int>(b % 3u)) = special_value<S>(b / 3u);
        return s;  // not remembered: the next step continues from the last ordinary sample
      }
      case 11: break;
      default:
        for (int a = 0; a < 3; ++a) m(a) = unit_ * static_cast<double>(in.raw<std::int16_t>());
        break;
    }
    if (m.allFinite()) prev_ = m;
    Vector3<S> s;
    for (int a = 0; a < 3; ++a) s(a) = narrow<S>(m(a));
    return s;
  }

 private:
  double unit_;
  Vector3<double> prev_ = Vector3<double>::Zero();
};

}  // namespace magarray::fuzz
