#!/usr/bin/env python3
"""Writes the binary seed streams of the estimator fuzz targets (fuzz/corpus/{akf,consistent,array}).

The streams are the format the targets decode (fuzz/README section of the top-level README,
fuzz/sample_stream.hpp): a small option header, then ops. Samples are points of a
calibrated magnetometer (an ellipsoid with a hard-iron bias) with noise, in int16 ADC
counts, as float32/float64 bit patterns, or as int8 steps of a slow rotation.
Deterministic: running it again gives the same bytes.
"""
import math
import os
import random
import struct
import sys

HERE = os.path.dirname(os.path.abspath(__file__))

# Sample tags (sample_stream.hpp) and control tags (per target).
INT16, F32, F64, STEP, SPECIAL, REPEAT = 0, 7, 8, 9, 10, 11


def f32(v):
    return struct.pack("<f", v)


def unit_exponent(unit_log2):
    """Byte e with unit = 2^(e mod 48 - 24)."""
    return bytes([unit_log2 + 24])


class Sensor:
    """m = C u F + b + noise for unit directions u (eq. 3)."""

    def __init__(self, rng, F, bias, soft=0.1, sigma=1.0):
        self.F, self.b, self.sigma, self.rng = F, bias, sigma, rng
        self.C = [[(1.0 if i == j else 0.0) + rng.uniform(-soft, soft) for j in range(3)] for i in range(3)]

    def read(self, u):
        return [sum(self.C[i][j] * u[j] for j in range(3)) * self.F + self.b[i] + self.rng.gauss(0, self.sigma)
                for i in range(3)]


def sphere_direction(rng):
    z = rng.uniform(-1, 1)
    a = rng.uniform(-math.pi, math.pi)
    r = math.sqrt(1 - z * z)
    return [r * math.cos(a), r * math.sin(a), z]


def tilt_direction(k, n):
    """The paper's kind of motion: yaw turning, pitch and roll within +-20 degrees."""
    yaw = 2 * math.pi * k / n
    pitch = math.radians(20) * math.sin(3 * yaw)
    roll = math.radians(20) * math.cos(2 * yaw)
    # field direction (ENU, inclination 47.5 deg) seen in the body frame
    I = math.radians(47.5)
    m = [0.0, math.cos(I), -math.sin(I)]
    cy, sy, cp, sp, cr, sr = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    x = [cy * m[0] + sy * m[1], -sy * m[0] + cy * m[1], m[2]]
    x = [x[0], cp * x[1] + sp * x[2], -sp * x[1] + cp * x[2]]
    return [cr * x[0] - sr * x[2], x[1], sr * x[0] + cr * x[2]]


def int16_op(m):
    return bytes([INT16]) + struct.pack("<3h", *[max(-32768, min(32767, int(round(v)))) for v in m])


def step_ops(readings):
    """First reading in int16, then int8 steps (the reading rounded to counts)."""
    out = bytearray(int16_op(readings[0]))
    prev = [int(round(v)) for v in readings[0]]
    for m in readings[1:]:
        cur = [int(round(v)) for v in m]
        d = [max(-127, min(127, c - p)) for c, p in zip(cur, prev)]
        prev = [p + x for p, x in zip(prev, d)]
        out += bytes([STEP]) + struct.pack("<3b", *d)
    return bytes(out)


def write(target, name, data):
    d = os.path.join(HERE, "corpus", target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def akf_seeds():
    rng = random.Random(1)
    s = Sensor(rng, 1000.0, [120.0, -80.0, 300.0], sigma=2.0)
    ops = bytearray()
    for k in range(300):
        ops += int16_op(s.read(sphere_direction(rng)))
        if k == 150:
            ops += bytes([12]) + struct.pack("<H", 300)  # checkpoint, truncation at 300
    ops += bytes([15, 1])  # covariance queries
    ops += bytes([13, 0]) + struct.pack("<H", 40) + bytes([0x10])  # one corrupted byte, CRC kept
    write("akf", "sphere_int16", bytes([0]) + f32(1000.0) + unit_exponent(0) + ops)

    # Slow tilt in int8 steps; options: centre near the bias, eq. (21), forgetting, min_samples.
    s = Sensor(rng, 480.0, [60.0, 400.0, -320.0], sigma=0.7)
    mask = 1 | 32 | 64 | 128
    head = bytes([mask]) + f32(480.0) + f32(50.0) + f32(390.0) + f32(-300.0)
    head += bytes([1]) + f32(0.1)          # paper_eq21, prior weight
    head += f32(1e-30) + f32(0.999)        # lambda floor, forgetting
    head += struct.pack("<I", 20)          # min_samples
    ops = step_ops([s.read(tilt_direction(k, 400)) for k in range(400)])
    ops += bytes([12, 0, 0])
    ops += bytes([SPECIAL, 3 * 1 + 0])     # +Inf on x
    ops += bytes([SPECIAL, 3 * 0 + 2])     # NaN on z
    ops += bytes([REPEAT])
    write("akf", "tilt_steps_options", head + unit_exponent(0) + ops)

    # float32 samples in uT with scale, P0 and Lambda0 given, then a raw blob with a valid header.
    s = Sensor(rng, 50.0, [12.0, -7.0, 30.0], sigma=0.05)
    mask = 2 | 8 | 16
    head = bytes([mask]) + f32(50.0) + f32(40.0) + f32(100.0) + f32(1e-4)
    ops = bytearray()
    for _ in range(100):
        ops += bytes([F32]) + b"".join(f32(v) for v in s.read(sphere_direction(rng)))
    ops += bytes([14, 1]) + struct.pack("<H", 200) + bytes(rng.getrandbits(8) for _ in range(200))
    ops += bytes([F64]) + struct.pack("<3d", 1e300, -1e300, 5.0)
    write("akf", "float_bits_blob", head + unit_exponent(0) + bytes(ops))


def write_variants(name, data):
    """One file per scalar combination (bits 2-3 of the first byte): float, double, float/double."""
    for code, suffix in ((0, "float"), (1, "double"), (2, "float_double")):
        write("consistent", "%s_%s" % (name, suffix), bytes([(data[0] & ~12) | (code << 2)]) + data[1:])


def consistent_seeds():
    rng = random.Random(2)
    s = Sensor(rng, 1000.0, [-200.0, 50.0, 410.0], sigma=3.0)
    ops = bytearray()
    for k in range(400):
        m = s.read(sphere_direction(rng))
        if k % 3 == 0:
            ops += bytes([13]) + int16_op(m)  # to the second estimator
        else:
            ops += int16_op(m)
        if k in (20, 399):
            ops += bytes([12])
    ops += bytes([14, 12])  # merge, solve
    write_variants("sphere_merge", bytes([0]) + f32(1000.0) + unit_exponent(0) + bytes(ops))

    s = Sensor(rng, 490.0, [70.0, 410.0, -325.0], sigma=1.0)
    head = bytes([1 | 2]) + f32(491.682) + f32(1.0) + bytes([30])
    ops = step_ops([s.read(tilt_direction(k, 500)) for k in range(500)]) + bytes([12])
    ops += bytes([SPECIAL, 9]) + bytes([12])
    write_variants("tilt_sigma_given", head + unit_exponent(0) + ops)

    s = Sensor(rng, 0.5, [0.1, -0.05, 0.2], sigma=0.001)
    head = bytes([1]) + f32(0.5) + f32(0.0)  # sigma^2 = 0: plain least squares
    ops = bytearray()
    for _ in range(120):
        ops += bytes([F64]) + struct.pack("<3d", *s.read(sphere_direction(rng)))
    ops += bytes([12])
    write_variants("least_squares_f64", head + unit_exponent(0) + bytes(ops))

    # Per-axis noise (mask bit 4), estimated from a continuous motion, and given (bit 5).
    s = Sensor(rng, 490.0, [70.0, 410.0, -325.0], sigma=1.0)
    ops = step_ops([s.read(tilt_direction(k, 500)) for k in range(500)]) + bytes([12])
    write_variants("tilt_per_axis", bytes([16]) + f32(491.682) + unit_exponent(0) + ops)
    head = bytes([16 | 32]) + f32(491.682) + f32(0.5) + f32(0.5) + f32(2.0)
    write_variants("tilt_per_axis_given", head + unit_exponent(0) + ops)

    # A full noise covariance (mask bit 6), estimated, and given (bit 7: the upper triangle).
    write_variants("tilt_full", bytes([64]) + f32(491.682) + unit_exponent(0) + ops)
    cov = [0.5, 0.0, 0.0, 1.25, 0.75, 1.25]  # 45 degrees about x of diag(0.5, 0.5, 2)
    head = bytes([64 | 128]) + f32(491.682) + b"".join(f32(v) for v in cov)
    write_variants("tilt_full_given", head + unit_exponent(0) + ops)


def rotation(rng, deg):
    """A small random rotation as an int8 quaternion (w large)."""
    a = math.radians(deg)
    axis = sphere_direction(rng)
    return struct.pack("<4b", 127, *[int(round(100 * math.sin(a / 2) * c)) for c in axis])


def array_seeds():
    rng = random.Random(3)
    for n, code, mode, epochs in ((4, 3, 0, 60), (32, 7, 1, 12), (2, 1, 2, 80)):
        sensors = [Sensor(rng, 490.0, [rng.gauss(0, 490) for _ in range(3)], sigma=1.0) for _ in range(n)]
        config = code | (mode << 4) | (8 if n == 32 else 0)
        out = bytearray([config]) + unit_exponent(0)
        if mode == 1:
            for _ in range(n):
                out += rotation(rng, 2.0)
        elif mode == 2:
            for _ in range(n):
                out += struct.pack("<9b", *[32 if i % 4 == 0 else rng.randint(-3, 3) for i in range(9)])
        mask_bytes = (n + 7) // 8
        out += b"\xff" * mask_bytes  # every sensor in the set
        for k in range(epochs):
            u = tilt_direction(k, epochs)
            out += bytes([INT16]) + b"\xff" * mask_bytes
            for s in sensors:
                out += struct.pack("<3h", *[int(round(v)) for v in s.read(u)])
            if k == epochs // 2:
                out += bytes([12]) + b"\xfe" + b"\xff" * (mask_bytes - 1)  # drop sensor 0
                out += bytes([14]) + bytes(rng.getrandbits(8) for _ in range(15 * n))  # unified truth
        out += bytes([13, INT16]) + b"".join(struct.pack("<3h", 100, -200, 300) for _ in range(n))
        out += bytes([15, REPEAT])
        out += bytes([INT16]) + b"\x00" * mask_bytes + b"\x00" * (6 * n)  # nothing valid
        write("array", "n%d_mode%d" % (n, mode), bytes(out))


def main():
    akf_seeds()
    consistent_seeds()
    array_seeds()
    return 0


if __name__ == "__main__":
    sys.exit(main())
