// The firmware's workload, shared by the Cortex-M4F build and the host reference.
#pragma once

#include <magarray/akf.hpp>
#include <magarray/consistent.hpp>

#include <cstdint>

namespace magarray::firmware {

/// Field norm of the built-in sequence (the paper's 491.682 mG).
constexpr float field_norm = 491.682f;

/// Writes "name value" lines, each value as IEEE-754 bits in hex (exact) and
/// as a short decimal (for people). `Out` supplies write(const char*).
template <class Out>
class Printer {
 public:
  explicit Printer(Out& out) : out_(out) {}

  void value(const char* name, float v) {
    out_.write(name);
    out_.write(" ");
    hex(bits(v));
    out_.write(" ");
    decimal(v);
    out_.write("\n");
  }
  void text(const char* s) { out_.write(s); }
  void count(const char* name, std::uint32_t v) {
    out_.write(name);
    out_.write(" ");
    unsigned_decimal(v);
    out_.write("\n");
  }

  void calibration(const char* prefix, const Calibration<float>& c) {
    static const char* const names[6] = {"R11", "R12", "R13", "R22", "R23", "R33"};
    static const int rows[6] = {0, 0, 0, 1, 1, 2}, cols[6] = {0, 1, 2, 1, 2, 2};
    char name[32];
    for (int i = 0; i < 6; ++i) value(join(name, prefix, names[i]), c.R(rows[i], cols[i]));
    static const char* const bn[3] = {"b1", "b2", "b3"};
    for (int i = 0; i < 3; ++i) value(join(name, prefix, bn[i]), c.b(i));
  }

 private:
  static std::uint32_t bits(float v) {
    std::uint32_t u;
    __builtin_memcpy(&u, &v, sizeof u);
    return u;
  }
  static char* join(char* buf, const char* a, const char* b) {
    int n = 0;
    while (*a && n < 15) buf[n++] = *a++;
    buf[n++] = '.';
    while (*b && n < 30) buf[n++] = *b++;
    buf[n] = 0;
    return buf;
  }
  void hex(std::uint32_t u) {
    char b[11] = "0x00000000";
    for (int i = 0; i < 8; ++i) b[9 - i] = "0123456789abcdef"[(u >> (4 * i)) & 0xFu];
    out_.write(b);
  }
  void unsigned_decimal(std::uint32_t v) {
    char b[12];
    int i = 11;
    b[i] = 0;
    do {
      b[--i] = static_cast<char>('0' + v % 10);
      v /= 10;
    } while (v);
    out_.write(b + i);
  }
  // Six significant digits, d.ddddde±x; only for reading, the hex is the value.
  void decimal(float v) {
    if (v != v) return out_.write("nan");
    if (v < 0) {
      out_.write("-");
      v = -v;
    }
    int e = 0;
    if (v != 0.0f) {
      while (v >= 10.0f) v /= 10.0f, ++e;
      while (v < 1.0f) v *= 10.0f, --e;
    }
    auto digits = static_cast<std::uint32_t>(v * 100000.0f + 0.5f);
    if (digits >= 1000000u) digits /= 10u, ++e;
    char b[16];
    b[0] = static_cast<char>('0' + digits / 100000u);
    b[1] = '.';
    for (int i = 0; i < 5; ++i) {
      std::uint32_t p = 10000u;
      for (int j = 0; j < i; ++j) p /= 10u;
      b[2 + i] = static_cast<char>('0' + (digits / p) % 10u);
    }
    b[7] = 'e';
    b[8] = e < 0 ? '-' : '+';
    const int ae = e < 0 ? -e : e;
    b[9] = static_cast<char>('0' + ae / 10);
    b[10] = static_cast<char>('0' + ae % 10);
    b[11] = 0;
    out_.write(b);
  }
  Out& out_;
};

/// Runs the float AKF (its default information form, and its U-D form) and the float
/// consistent estimator over n samples and prints the calibrations. `tick()` returns a free-running
/// down-counter (SysTick on the target) so the update cost can be measured; the host passes 0.
template <class Out, class Tick>
int run(const float (*samples)[3], int n, Out& out, Tick tick) {
  Printer<Out> p(out);
  AdaptiveKalmanFilter<float>::Options ao;
  ao.field_norm = field_norm;
  ao.form = AkfForm::information;  // (on this target, automatic picks the U-D form)
  AdaptiveKalmanFilter<float> akf(ao);
  ao.form = AkfForm::ud;
  AdaptiveKalmanFilter<float> akf_ud(ao);
  ConsistentEstimator<float>::Options co;
  co.field_norm = field_norm;
  ConsistentEstimator<float> ce(co);

  std::uint32_t akf_ticks = 0, ud_ticks = 0, ce_ticks = 0, rejected = 0;
  for (int k = 0; k < n; ++k) {
    const Vector3<float> m(samples[k][0], samples[k][1], samples[k][2]);
    std::uint32_t t0 = tick();
    const Status sa = akf.update(m);
    std::uint32_t t1 = tick();
    const Status sc = ce.add(m);
    std::uint32_t t2 = tick();
    const Status su = akf_ud.update(m);
    std::uint32_t t3 = tick();
    akf_ticks += (t0 - t1) & 0xFFFFFFu;  // SysTick counts down, 24 bits
    ce_ticks += (t1 - t2) & 0xFFFFFFu;
    ud_ticks += (t2 - t3) & 0xFFFFFFu;
    rejected += (sa != Status::ok) + (sc != Status::ok) + (su != Status::ok);
  }
  p.count("samples", static_cast<std::uint32_t>(n));
  p.count("rejected", rejected);
  std::uint32_t t0 = tick();
  const auto ca = akf.calibration();  // the information form's deferred solve
  std::uint32_t t1 = tick();
  const auto cu = akf_ud.calibration();
  const auto cc = ce.calibration();
  const auto sigma2 = ce.noise_variance();
  if (!ca || !cu || !cc || !sigma2) {
    p.text("error: no calibration\n");
    return 1;
  }
  p.calibration("akf", *ca);
  p.calibration("akf_ud", *cu);
  p.calibration("consistent", *cc);
  p.value("consistent.sigma2", *sigma2);
  p.count("ticks.akf_update_total", akf_ticks);
  p.count("ticks.akf_ud_update_total", ud_ticks);
  p.count("ticks.consistent_add_total", ce_ticks);
  p.count("ticks.akf_calibration_once", (t0 - t1) & 0xFFFFFFu);
  return 0;
}

}  // namespace magarray::firmware
