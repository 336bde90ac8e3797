"""magarray.calibrate of 10^6 samples from a numpy array beside the C++ batch call.

Usage: python speed.py BENCH_BATCH_FILE [ROUNDS]   (BENCH_BATCH_FILE: build/release/bench/
bench_batch_file). Both sides run magarray::calibrate() with the same options on the same
samples; the rounds alternate Python and C++ so that both see the same load, and the
medians and their ratio are printed. The file's reading is outside the C++ timing, and
the array's conversion is inside the Python one.
"""
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

import magarray

F = 491.682
N = 1_000_000


def samples(seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(N, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    C = np.array([[0.7, -0.8, 0.4], [1.1, 0.3, -0.1], [-0.3, 0.6, 0.7]])  # the paper's C
    b = np.array([490.0, -250.0, 120.0])
    return F * d @ C.T + b + rng.normal(scale=1.0, size=(N, 3))


def main() -> None:
    exe = sys.argv[1]
    rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 7
    x = samples()
    py, cpp = [], []
    with tempfile.NamedTemporaryFile(suffix=".f64") as f:
        x.tofile(f.name)
        for _ in range(rounds):
            t0 = time.perf_counter()
            c = magarray.calibrate(x, field_norm=F)
            py.append(time.perf_counter() - t0)
            out = subprocess.run([exe, f.name, repr(F), "1"], capture_output=True, text=True,
                                 check=True).stdout.split("\n")
            cpp.append(float(out[0].split()[1]))
            b_cpp = np.array([float(v) for v in out[2].split()[1:]])
    assert np.array_equal(b_cpp, c.b), (b_cpp, c.b)
    mp, mc = statistics.median(py), statistics.median(cpp)
    print(f"calibrate, {N} samples, consistent, {rounds} rounds alternated:")
    print(f"  Python magarray.calibrate  median {mp:.4f} s")
    print(f"  C++ magarray::calibrate    median {mc:.4f} s")
    print(f"  ratio {mp / mc:.3f} (same b, bit for bit)")


if __name__ == "__main__":
    main()
