// libFuzzer target: SensorArray<S, N> and unified_average on byte-derived epochs, masks and
// mountings.
//
// Input: [config: N = {1,2,3,4,7,8,16,32}[bits 0-2], S = float/double [bit 3],
// mountings [bits 4-5]: identity, rotations from int8 quaternions, int8/32 matrices,
// finite float32 matrices (both refused by SensorArray unless they are rotations)]
// [unit exponent][mountings][calibration set: ceil(N/8) bytes]
// then ops: tags 0..11 an epoch (valid mask, then one reading per sensor, all decoded
// with that tag as in sample_stream.hpp), 12 set_calibration_set, 13 unified_average,
// 14 unified_C / unified_b of byte-derived sensor models, 15 an epoch with all valid.
#include "sample_stream.hpp"

#include <magarray/array_model.hpp>

#include <Eigen/Geometry>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

namespace {

using namespace magarray;
using fuzz::Bytes;
using L = long double;

template <std::size_t N>
std::bitset<N> read_mask(Bytes& in) {
  std::bitset<N> m;
  for (std::size_t i = 0; i < N; i += 8) {
    const std::uint8_t b = in.u8();
    for (std::size_t k = 0; k < 8 && i + k < N; ++k) m[i + k] = (b >> k) & 1u;
  }
  return m;
}

/// `out` against the exact value `ref` (long double) of a sum whose terms have absolute
/// sum `bound`, divided by n: within a few rounding errors per term, and finite
/// whenever no partial sum can overflow S. When one can, no claim is made. Underflow
/// adds an absolute error of about S's smallest normal per term, times `amplify` when
/// an underflowed intermediate is multiplied again.
template <class S>
L big() {
  return static_cast<L>(std::numeric_limits<S>::max()) / 2;
}

template <class S>
void check_close(S out, L ref, L bound, std::size_t terms, L n, L amplify = 1) {
  if (!(bound <= big<S>())) return;
  MAGARRAY_FUZZ_CHECK(std::isfinite(out));
  const L eps = static_cast<L>(std::numeric_limits<S>::epsilon());
  const L tiny = static_cast<L>(std::numeric_limits<S>::min());
  const L tol = L(2 * terms + 8) * eps * bound / n + L(4 * terms + 4) * tiny * (1 + amplify);
  MAGARRAY_FUZZ_CHECK(std::fabs(static_cast<L>(out) - ref / n) <= tol);
}

template <class S, int N>
struct Run {
  using Array = SensorArray<S, N>;
  static constexpr std::size_t Nu = static_cast<std::size_t>(N);

  Bytes& in;
  typename Array::Mountings mount;
  std::array<fuzz::SampleDecoder<S>, Nu> dec;

  Run(Bytes& b, std::uint8_t unit) : in(b), dec(make_decoders(unit)) {}

  static std::array<fuzz::SampleDecoder<S>, Nu> make_decoders(std::uint8_t unit) {
    return make_decoders(unit, std::make_index_sequence<Nu>{});
  }
  template <std::size_t... I>
  static std::array<fuzz::SampleDecoder<S>, Nu> make_decoders(std::uint8_t unit,
                                                              std::index_sequence<I...>) {
    return {((void)I, fuzz::SampleDecoder<S>(unit))...};
  }

  void read_mountings(unsigned mode) {
    for (auto& M : mount) {
      M.setIdentity();
      if (mode == 1) {
        const Eigen::Matrix<S, 4, 1> q(S(in.raw<std::int8_t>()), S(in.raw<std::int8_t>()),
                                       S(in.raw<std::int8_t>()), S(in.raw<std::int8_t>()));
        if (q.squaredNorm() > S(0))
          M = Eigen::Quaternion<S>(q(0), q(1), q(2), q(3)).normalized().toRotationMatrix();
      } else if (mode == 2) {
        for (int k = 0; k < 9; ++k) M(k / 3, k % 3) = S(in.raw<std::int8_t>()) / S(32);
      } else if (mode == 3) {
        for (int k = 0; k < 9; ++k) {
          const float v = in.raw<float>();
          M(k / 3, k % 3) = std::isfinite(v) ? static_cast<S>(v) : S(0);
        }
      }
    }
  }

  typename Array::Readings readings(unsigned tag) {
    typename Array::Readings r;
    for (int i = 0; i < N; ++i) r.col(i) = dec[static_cast<std::size_t>(i)].decode(tag, in);
    return r;
  }

  /// The largest absolute sum Σ |(C_b^{b_i})ᵀ_(row,k) r(k, i)| over the set, of any row:
  /// no partial sum of the average can overflow while it is at most big<S>().
  L max_bound(const Array& a, const typename Array::Readings& r) const {
    L worst = 0;
    for (int row = 0; row < 3; ++row) {
      L bound = 0;
      for (int i = 0; i < N; ++i) {
        if (!a.calibration_set()[static_cast<std::size_t>(i)]) continue;
        for (int k = 0; k < 3; ++k)
          bound += std::fabs(static_cast<L>(mount[static_cast<std::size_t>(i)](k, row)) *
                             static_cast<L>(r(k, i)));
      }
      worst = std::max(worst, bound);
    }
    return worst;
  }

  /// One epoch: the status the documentation gives, an untouched output and the
  /// right counter on refusal, the unified average of the set on success.
  void epoch(Array& a, const typename Array::Readings& r, const typename Array::Mask& valid) {
    const auto& set = a.calibration_set();
    Status expect = Status::ok;
    if (a.validate() != Status::ok)
      expect = a.validate();  // a mounting that is not a rotation, or an empty set
    else if (set.none() || valid.none())
      expect = Status::empty_epoch;
    else if ((set & ~valid).any())
      expect = Status::missing_sensor;
    else
      for (int i = 0; i < N; ++i)
        if (set[static_cast<std::size_t>(i)] && !r.col(i).allFinite())
          expect = Status::non_finite_sample;
    const std::uint64_t acc = a.epochs_accepted(), ref = a.epochs_refused();
    Vector3<S> out = Vector3<S>::Constant(S(-7.25));
    const Status st = a.average(r, valid, out);
    // An average that overflows is refused; only where a partial sum can overflow (below).
    const bool overflow = expect == Status::ok && st == Status::out_of_range;
    MAGARRAY_FUZZ_CHECK(st == expect || overflow);
    const auto opt = a.average(r, valid);
    MAGARRAY_FUZZ_CHECK(opt.has_value() == (st == Status::ok));
    if (st != Status::ok) {
      MAGARRAY_FUZZ_CHECK(out == Vector3<S>::Constant(S(-7.25)));
      MAGARRAY_FUZZ_CHECK(a.epochs_accepted() == acc && a.epochs_refused() == ref + 2);
      if (overflow) MAGARRAY_FUZZ_CHECK(!(max_bound(a, r) <= big<S>()));
      return;
    }
    MAGARRAY_FUZZ_CHECK(a.epochs_accepted() == acc + 2 && a.epochs_refused() == ref);
    MAGARRAY_FUZZ_CHECK(std::memcmp(opt->data(), out.data(), sizeof(S) * 3) == 0);
    const L n = static_cast<L>(set.count());
    for (int row = 0; row < 3; ++row) {
      L sum = 0, bound = 0;
      for (int i = 0; i < N; ++i) {
        if (!set[static_cast<std::size_t>(i)]) continue;
        for (int k = 0; k < 3; ++k) {
          const L t =
              static_cast<L>(mount[static_cast<std::size_t>(i)](k, row)) * static_cast<L>(r(k, i));
          sum += t;
          bound += std::fabs(t);
        }
      }
      check_close<S>(out(row), sum, bound, 3 * set.count(), n);
    }
  }

  void unified(const typename Array::Readings& r) {
    const auto u = unified_average<S, N>(r);
    MAGARRAY_FUZZ_CHECK(u.has_value() == r.allFinite());
    if (!u) return;
    for (int row = 0; row < 3; ++row) {
      L sum = 0, bound = 0;
      for (int i = 0; i < N; ++i) {
        sum += static_cast<L>(r(row, i));
        bound += std::fabs(static_cast<L>(r(row, i)));
      }
      check_close<S>((*u)(row), sum, bound, Nu, static_cast<L>(N));
    }
  }

  void truth(const Array& a) {
    std::array<SensorModel<S>, Nu> models;
    for (std::size_t i = 0; i < Nu; ++i) {
      for (int k = 0; k < 9; ++k)
        models[i].C(k / 3, k % 3) = (k % 4 == 0 ? S(1) : S(0)) + S(in.raw<std::int8_t>()) / S(64);
      for (int k = 0; k < 3; ++k)
        models[i].b(k) = static_cast<S>(dec[i].unit()) * S(in.raw<std::int16_t>());
      models[i].mounting = mount[i];
    }
    const auto& set = a.calibration_set();
    Matrix3<S> C = Matrix3<S>::Constant(S(-7.25));
    Vector3<S> b = Vector3<S>::Constant(S(-7.25));
    const Status st_C = a.unified_C(models, C), st_b = a.unified_b(models, b);
    MAGARRAY_FUZZ_CHECK(a.unified_C(models).has_value() == (st_C == Status::ok));
    MAGARRAY_FUZZ_CHECK(a.unified_b(models).has_value() == (st_b == Status::ok));
    const bool C_kept = C == Matrix3<S>::Constant(S(-7.25));
    const bool b_kept = b == Vector3<S>::Constant(S(-7.25));
    if (a.validate() != Status::ok) {  // an unusable mounting or no set: no unified truth
      MAGARRAY_FUZZ_CHECK(st_C == a.validate() && st_b == a.validate() && C_kept && b_kept);
      return;
    }
    // The models are finite: a refusal is an overflow, allowed only where no claim is made.
    MAGARRAY_FUZZ_CHECK(st_C == Status::ok || (st_C == Status::out_of_range && C_kept));
    MAGARRAY_FUZZ_CHECK(st_b == Status::ok || (st_b == Status::out_of_range && b_kept));
    bool C_may_overflow = false, b_may_overflow = false;
    const L n = static_cast<L>(set.count());
    for (int r = 0; r < 3; ++r) {
      L sb = 0, bb = 0;
      for (std::size_t i = 0; i < Nu; ++i) {
        if (!set[i]) continue;
        for (int k = 0; k < 3; ++k) {
          const L t = static_cast<L>(mount[i](k, r)) * static_cast<L>(models[i].b(k));
          sb += t;
          bb += std::fabs(t);
        }
      }
      b_may_overflow = b_may_overflow || !(bb <= big<S>());
      if (st_b == Status::ok) check_close<S>(b(r), sb, bb, 3 * set.count(), n);
      for (int c = 0; c < 3; ++c) {
        L sc = 0, bc = 0, partial = 0, amplify = 0;
        for (std::size_t i = 0; i < Nu; ++i) {
          if (!set[i]) continue;
          const Matrix3<L> P = mount[i].template cast<L>().transpose() *
                               models[i].C.template cast<L>() *
                               models[i].mounting.template cast<L>();
          // (Mᵀ C) M is evaluated left to right: the first product can overflow on its own.
          const Matrix3<L> A1 = mount[i].template cast<L>().cwiseAbs().transpose() *
                                models[i].C.template cast<L>().cwiseAbs();
          const Matrix3<L> A = A1 * models[i].mounting.template cast<L>().cwiseAbs();
          sc += P(r, c);
          bc += A(r, c);
          partial = std::max(partial, A1.maxCoeff());
          amplify =
              std::max(amplify, models[i].mounting.template cast<L>().cwiseAbs().col(c).sum());
        }
        C_may_overflow = C_may_overflow || !(bc <= big<S>()) || partial > big<S>();
        if (partial > big<S>()) continue;  // no claim
        if (st_C == Status::ok) check_close<S>(C(r, c), sc, bc, 9 * set.count(), n, amplify);
      }
    }
    MAGARRAY_FUZZ_CHECK(st_C == Status::ok || C_may_overflow);
    MAGARRAY_FUZZ_CHECK(st_b == Status::ok || b_may_overflow);
  }

  void operator()(unsigned mount_mode) {
    read_mountings(mount_mode);
    const typename Array::Mask set0 = read_mask<Nu>(in);
    Array a(mount, set0);
    MAGARRAY_FUZZ_CHECK(a.calibration_set() == set0 && a.set_size() == set0.count());
    for (int ops = 0; ops < 4000 && !in.empty(); ++ops) {
      const unsigned tag = in.u8() & 15u;
      if (tag < fuzz::first_control_tag) {
        const typename Array::Mask valid = read_mask<Nu>(in);
        epoch(a, readings(tag), valid);
        continue;
      }
      switch (tag) {
        case 12: {
          const typename Array::Mask s = read_mask<Nu>(in);
          const auto old = a.calibration_set();
          const std::uint64_t acc = a.epochs_accepted(), ref = a.epochs_refused();
          const Status st = a.set_calibration_set(s);
          if (s.none()) {
            MAGARRAY_FUZZ_CHECK(st == Status::empty_epoch && a.calibration_set() == old);
            MAGARRAY_FUZZ_CHECK(a.epochs_accepted() == acc && a.epochs_refused() == ref);
          } else {
            MAGARRAY_FUZZ_CHECK(st == Status::ok && a.calibration_set() == s);
            MAGARRAY_FUZZ_CHECK(a.epochs_accepted() == 0 && a.epochs_refused() == 0);
          }
          break;
        }
        case 13: unified(readings(in.u8() % fuzz::first_control_tag)); break;
        case 14: truth(a); break;
        default: {  // 15: every sensor valid, through the one-argument form
          const typename Array::Readings r = readings(in.u8() % fuzz::first_control_tag);
          typename Array::Mask all;
          all.set();
          Array b = a;
          epoch(b, r, all);
          const auto x = a.average(r), y = b.average(r, all);
          MAGARRAY_FUZZ_CHECK(x.has_value() == y.has_value());
          if (x) MAGARRAY_FUZZ_CHECK(std::memcmp(x->data(), y->data(), sizeof(S) * 3) == 0);
          break;
        }
      }
    }
  }
};

template <class S, int N>
void run(Bytes& in, unsigned mount_mode, std::uint8_t unit) {
  Run<S, N>{in, unit}(mount_mode);
}

template <class S>
void dispatch(Bytes& in, unsigned config, std::uint8_t unit) {
  const unsigned mode = (config >> 4) & 3u;
  switch (config & 7u) {
    case 0: run<S, 1>(in, mode, unit); break;
    case 1: run<S, 2>(in, mode, unit); break;
    case 2: run<S, 3>(in, mode, unit); break;
    case 3: run<S, 4>(in, mode, unit); break;
    case 4: run<S, 7>(in, mode, unit); break;
    case 5: run<S, 8>(in, mode, unit); break;
    case 6: run<S, 16>(in, mode, unit); break;
    default: run<S, 32>(in, mode, unit); break;
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  Bytes in(data, size);
  const unsigned config = in.u8();
  const std::uint8_t unit = in.u8();
  if (config & 8u)
    dispatch<double>(in, config, unit);
  else
    dispatch<float>(in, config, unit);
  return 0;
}
