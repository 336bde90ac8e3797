#!/usr/bin/env python3
"""Speed of two bench_speed binaries side by side: interleaved rounds, medians, after/before.

Usage: bench/compare.py BEFORE/bench_speed AFTER/bench_speed [ROUNDS [FILTER]]
Each round runs both binaries (the order alternating) with 3 repetitions each; the table
gives the median real time of every benchmark over all rounds and the ratio after/before.
"""
import json
import statistics
import subprocess
import sys

before, after = sys.argv[1], sys.argv[2]
rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 6
pattern = sys.argv[4] if len(sys.argv) > 4 else "."
times = {"before": {}, "after": {}}
for r in range(rounds):
    order = [("before", before), ("after", after)]
    for tag, exe in order if r % 2 == 0 else reversed(order):
        out = subprocess.run([exe, "--benchmark_filter=" + pattern, "--benchmark_repetitions=3",
                              "--benchmark_min_time=0.1", "--benchmark_format=json"],
                             capture_output=True, text=True, check=True).stdout
        for b in json.loads(out)["benchmarks"]:
            if b.get("run_type") == "iteration":
                times[tag].setdefault(b["run_name"], []).append(b["real_time"])
print(f"{'benchmark':40s} {'before (ns)':>12s} {'after (ns)':>12s} {'after/before':>12s}")
for name, t in times["before"].items():
    a = statistics.median(t)
    b = statistics.median(times["after"].get(name, [float("nan")]))
    print(f"{name:40s} {a:12.2f} {b:12.2f} {b / a:12.3f}")
