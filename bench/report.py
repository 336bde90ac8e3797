#!/usr/bin/env python3
"""Writes the benchmark report (Markdown) and its plots (gnuplot, PNG) from the results of
scripts/bench: speed.json and ml.json (Google Benchmark), accuracy.json (bench_accuracy).
Standard library only.

Usage: report.py RESULTS_DIR [--img-prefix PREFIX] [--out report.md] [--no-plots]
"""
import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys

ESTIMATOR_STYLE = {  # gnuplot line colours per estimator
    "AKF": "#d62728",
    "LS": "#ff7f0e",
    "consistent": "#2ca02c",
    "ML": "#1f77b4",
}


def load(path):
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def fmt(v, digits=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 100:
        return f"{v:.0f}"
    if a >= 1e-3:
        return f"{v:.{digits}g}"
    return f"{v:.{max(digits - 1, 1)}e}"


# --- speed ----------------------------------------------------------------------------


def benchmark_medians(doc):
    """name -> dict(cpu=median cpu ns, real=median real ns, reps=n, counters) over repetitions."""
    if not doc:
        return {}
    runs = {}
    for b in doc.get("benchmarks", []):
        if b.get("run_type") == "aggregate":
            continue
        name = b.get("run_name", b["name"])
        scale = {"ns": 1.0, "us": 1e3, "ms": 1e6, "s": 1e9}[b.get("time_unit", "ns")]
        runs.setdefault(name, []).append((b["cpu_time"] * scale, b["real_time"] * scale, b))
    out = {}
    for name, rs in runs.items():
        out[name] = {
            "cpu": statistics.median(r[0] for r in rs),
            "real": statistics.median(r[1] for r in rs),
            "reps": len(rs),
            "last": rs[-1][2],
        }
    return out


def ratio(a, b):
    if a is None or b is None or b == 0:
        return None
    return a / b


def fit_slope(xs, ys):
    pts = [(math.log(x), math.log(y)) for x, y in zip(xs, ys) if x > 0 and y and y > 0]
    if len(pts) < 2:
        return None
    n = len(pts)
    sx = sum(p[0] for p in pts)
    sy = sum(p[1] for p in pts)
    sxx = sum(p[0] ** 2 for p in pts)
    sxy = sum(p[0] * p[1] for p in pts)
    den = n * sxx - sx * sx
    return (n * sxy - sx * sy) / den if den else None


# --- accuracy ---------------------------------------------------------------------------


def cell(acc, est, M, N):
    for c in acc["cells"]:
        if c["estimator"] == est and c["M"] == M and c["N"] == N:
            return c
    return None


def bound(acc, M, N):
    for b in acc["bounds"]:
        if b["M"] == M and b["N"] == N:
            return b
    return None


# --- plots ------------------------------------------------------------------------------


def gnuplot(script, cwd):
    exe = shutil.which("gnuplot")
    if not exe:
        print("report: gnuplot not found, plots skipped", file=sys.stderr)
        return False
    r = subprocess.run([exe], input=script, text=True, cwd=cwd, capture_output=True)
    if r.returncode != 0:
        print("report: gnuplot failed:\n" + r.stderr, file=sys.stderr)
        return False
    return True


TERMINAL = "set terminal pngcairo size 1000,600 enhanced font 'DejaVu Sans,11'\n"


def plot_er_vs_M(acc, outdir):
    data = os.path.join(outdir, "plot_er_vs_M.dat")
    Ms = acc["config"]["M"]
    series = []
    with open(data, "w") as f:
        for est in acc["estimators"]:
            for N, label in ((1, "sensor #1"), (32, "32-sensor average")):
                rows = [(M, cell(acc, est, M, N)) for M in Ms]
                rows = [(M, c["rms_e_R"]) for M, c in rows if c and c["rms_e_R"]]
                if not rows:
                    continue
                f.write(f"# {est} {label}\n")
                for M, v in rows:
                    f.write(f"{M} {v}\n")
                f.write("\n\n")
                series.append((est, N, label))
        for N, label in ((1, "sensor #1"), (32, "32-sensor average")):
            f.write(f"# CRLB {label}\n")
            for M in Ms:
                b = bound(acc, M, N)
                if b and b["crlb_R"]:
                    f.write(f"{M} {b['crlb_R']}\n")
            f.write("\n\n")
    cmds = []
    for i, (est, N, label) in enumerate(series):
        dash = 1 if N == 1 else 2
        pt = 7 if N == 1 else 5
        lw = 2
        if est == "AKF":
            lw = 5  # drawn wide: plain LS lies on top of it (the AKF is recursive LS)
        if est == "LS":
            pt = 6 if N == 1 else 4
        cmds.append(f"'plot_er_vs_M.dat' index {i} with linespoints lw {lw} dt {dash} pt {pt} "
                    f"lc rgb '{ESTIMATOR_STYLE.get(est, '#000000')}' title '{est}, {label}'")
    for j, label in enumerate(("sensor #1", "32-sensor average")):
        cmds.append(f"'plot_er_vs_M.dat' index {len(series) + j} with lines lw 3 dt {1 + j} "
                    f"lc rgb '#555555' title 'CRLB, {label}'")
    script = (TERMINAL + "set output 'er_vs_M.png'\n"
              "set logscale xy\nset grid\nset key outside right top\n"
              "set xlabel 'samples M'\nset ylabel 'RMS e_R over the seeds'\n"
              "set title \"e_R vs M, paper's scenario (±20° tilt, σ = 1 mG)\"\n"
              "plot " + ", \\\n     ".join(cmds) + "\n")
    return gnuplot(script, outdir)


def plot_er_vs_N(acc, outdir):
    data = os.path.join(outdir, "plot_er_vs_N.dat")
    M = acc["config"]["sweep_M"]
    Ns = acc["config"]["N"]
    series = []
    with open(data, "w") as f:
        for est in acc["estimators"]:
            rows = [(N, cell(acc, est, M, N)) for N in Ns]
            rows = [(N, c["rms_e_R"], c["bias_R"]) for N, c in rows if c and c["rms_e_R"]]
            if not rows:
                continue
            f.write(f"# {est}\n")
            for N, v, bias in rows:
                f.write(f"{N} {v} {bias}\n")
            f.write("\n\n")
            series.append(est)
        f.write("# CRLB\n")
        for N in Ns:
            b = bound(acc, M, N)
            if b and b["crlb_R"]:
                f.write(f"{N} {b['crlb_R']} 0\n")
        f.write("\n\n")
    cmds = []
    for i, est in enumerate(series):
        col = ESTIMATOR_STYLE.get(est, "#000000")
        cmds.append(f"'plot_er_vs_N.dat' index {i} using 1:2 with linespoints lw 2 pt 7 "
                    f"lc rgb '{col}' title '{est}: RMS e_R'")
        cmds.append(f"'plot_er_vs_N.dat' index {i} using 1:3 with linespoints lw 1 dt 3 pt 6 "
                    f"lc rgb '{col}' title '{est}: bias'")
    cmds.append(f"'plot_er_vs_N.dat' index {len(series)} using 1:2 with lines lw 3 "
                "lc rgb '#555555' title 'CRLB'")
    script = (TERMINAL + "set output 'er_vs_N.png'\n"
              "set logscale xy\nset grid\nset key outside right top\nset xtics (1,2,4,8,16,32)\n"
              "set xlabel 'sensors averaged N'\nset ylabel 'e_R'\n"
              f"set title 'e_R vs array size, M = {M}'\n"
              "plot " + ", \\\n     ".join(cmds) + "\n")
    return gnuplot(script, outdir)


def plot_magnitude(acc, outdir):
    """The paper's Fig. 2 (AKF, sensor #1 and array on one axis), then each estimator's
    magnitude minus the true calibration's on the same samples: the calibration error
    alone, without the noise both share."""
    fig = acc.get("magnitude_series") or {}
    if "sensor1" not in fig or "array" not in fig:
        return False
    rate = fig.get("rate_hz", 50.0)
    names = [e for e in acc["estimators"] if e in fig["sensor1"] and e in fig["array"]]
    blocks = []  # (title, series)
    with open(os.path.join(outdir, "plot_magnitude.dat"), "w") as f:
        def block(values, label):
            f.write(f"# {label}\n")
            for k, v in enumerate(values):
                f.write(f"{k / rate:.3f} {v:.9f}\n")
            f.write("\n\n")
            blocks.append(label)
            return len(blocks) - 1
        main = "AKF" if "AKF" in names else names[0]
        fig2 = [(block(fig["sensor1"][main], f"{main} sensor #1"), f"sensor #1 ({main})", "#d62728"),
                (block(fig["array"][main], f"{main} array"), f"32-sensor average ({main})", "#1f77b4")]
        diffs = {}
        for part in ("sensor1", "array"):
            truth = fig[part]["truth"]
            diffs[part] = [(block([v - t for v, t in zip(fig[part][e], truth)], f"{e} {part} - truth"),
                            e, ESTIMATOR_STYLE.get(e, "#000000")) for e in names]
    def plot(items, lw=1):
        # The AKF is drawn wide: plain LS, its batch twin, lies on top of it.
        return "plot " + ", \\\n     ".join(
            f"'plot_magnitude.dat' index {i} with lines lw {lw + 3 if t == 'AKF' else lw} "
            f"lc rgb '{c}' title '{t}'" for i, t, c in items) + "\n"
    head = f"seed {fig['seed']}, M = {fig['M']}"
    script = (TERMINAL.replace("1000,600", "1000,1000") + "set output 'magnitude.png'\n"
              "set multiplot layout 3,1\nset grid\nset key outside right top\nset xlabel 'time (s)'\n"
              f"set title \"Calibrated normalized magnitude |C^{{-1}}(m - b)|/F ({head}; the paper's Fig. 2)\"\n"
              "set ylabel 'normalized magnitude'\n" + plot(fig2)
              + f"set title 'Sensor #1: magnitude minus that of the true calibration ({head})'\n"
              "set ylabel 'difference'\n" + plot(diffs["sensor1"], 2)
              + f"set title '32-sensor average: magnitude minus that of the true calibration ({head})'\n"
              + plot(diffs["array"], 2) + "unset multiplot\n")
    return gnuplot(script, outdir)


def plot_ml_time(ml, outdir):
    rows = []
    for M in (300, 3000, 30000):
        r = ml.get(f"BM_MLSensor/{M}")
        a = ml.get(f"BM_AkfRun/{M}")
        if r:
            rows.append((M, r["cpu"] / 1e6, a["cpu"] / 1e6 if a else None))
    if len(rows) < 2:
        return False
    with open(os.path.join(outdir, "plot_ml_time.dat"), "w") as f:
        for M, t, a in rows:
            f.write(f"{M} {t} {a if a else 'NaN'}\n")
    script = (TERMINAL + "set output 'ml_time.png'\nset logscale xy\nset grid\n"
              "set key top left\nset xlabel 'samples M'\nset ylabel 'CPU time per calibration (ms)'\n"
              "set title 'Time of one calibration vs M (sensor #1)'\n"
              "plot 'plot_ml_time.dat' using 1:2 with linespoints lw 2 pt 7 lc rgb '#1f77b4' title 'Ceres ML', \\\n"
              "     'plot_ml_time.dat' using 1:3 with linespoints lw 2 pt 5 lc rgb '#d62728' "
              "title 'AKF (M updates + calibration())'\n")
    return gnuplot(script, outdir)


# --- report -----------------------------------------------------------------------------


def speed_section(speed, ml, lines, headline):
    if not speed:
        lines.append("_No speed results (speed.json missing)._\n")
        return
    g = lambda n: speed.get(n, {}).get("cpu")
    reps = max((v["reps"] for v in speed.values()), default=0)
    lines.append("## Speed\n")
    lines.append(f"Google Benchmark, {reps} repetitions interleaved at random "
                 "(`--benchmark_enable_random_interleaving`), one thread; medians of the CPU time "
                 "per call (on a shared machine the wall time also counts the time the process "
                 "waits for a core). Ratios are of medians measured side by side in the same run. "
                 "The streaming benchmarks cycle over one 3000-sample run of the paper's "
                 "scenario (32-sensor average) and restart the estimator at the end of each cycle.\n")
    lines.append("| operation | float (ns) | double (ns) |")
    lines.append("| --- | ---: | ---: |")
    for label, base in (("AKF `update` (library)", "BM_AkfUpdate"),
                        ("reference AKF update (plain eqs. 20-24, `bench/reference_akf.hpp`)", "BM_ReferenceAkfUpdate"),
                        ("consistent `add`", "BM_ConsistentAdd"),
                        ("AKF run: 3000 updates + `calibration()`", "BM_AkfWholeRun"),
                        ("reference AKF run: 3000 updates + read x", "BM_ReferenceAkfWholeRun"),
                        ("AKF `calibration()`", "BM_AkfCalibration"),
                        ("consistent `calibration()` (σ² estimated)", "BM_ConsistentCalibration"),
                        ("LS `calibration()` (σ² = 0)", "BM_LeastSquaresCalibration"),
                        ("`unified_average` of 32 sensors (per epoch)", "BM_UnifiedAverage32"),
                        ("`SensorArray<32>::average` (per epoch)", "BM_SensorArrayAverage32"),
                        ("AKF `update`, forgetting 0.999, information form",
                         "BM_AkfUpdateForgetting|, AkfForm::information"),
                        ("AKF `update`, forgetting 0.999, U-D form",
                         "BM_AkfUpdateForgetting|, AkfForm::ud")):
        base, _, args = base.partition("|")
        f, d = g(f"{base}<float{args}>"), g(f"{base}<double{args}>")
        if f is None and d is None:
            continue
        lines.append(f"| {label} | {fmt(f, 4)} | {fmt(d, 4)} |")
    lines.append("")
    for S in ("float", "double"):
        headline.append((f"AKF update / reference AKF ({S})",
                         ratio(g(f"BM_AkfUpdate<{S}>"), g(f"BM_ReferenceAkfUpdate<{S}>")), "≤ 1.0"))
    for S in ("float", "double"):
        headline.append((f"AKF run (3000 updates + `calibration()`) / reference run ({S})",
                         ratio(g(f"BM_AkfWholeRun<{S}>"), g(f"BM_ReferenceAkfWholeRun<{S}>")), "≤ 1.0"))
    # The AKF's information form accumulates with the consistent estimator's own add, so
    # this ratio is below 1 by construction; it shows the cost of the AKF's gates.
    for S in ("float", "double"):
        headline.append((f"consistent `add` / AKF update ({S})",
                         ratio(g(f"BM_ConsistentAdd<{S}>"), g(f"BM_AkfUpdate<{S}>")), "–"))
    for S in ("float", "double"):
        fin = speed.get(f"BM_ReferenceAkfUpdate<{S}>", {}).get("last", {}).get("finite")
        if fin is not None and fin != 1:
            lines.append(f"_Warning: the reference AKF ({S}) ended with non-finite numbers; its "
                         "time may not be representative._\n")

    if ml:
        lines.append("### Ceres ML (double)\n")
        lines.append("One full solve per call (no covariance), sensor #1 of seed 1; beside it the "
                     "library AKF over the same samples (M updates + `calibration()`).\n")
        lines.append("| M | ML (ms) | LM iterations | AKF run (ms) | ML / AKF |")
        lines.append("| ---: | ---: | ---: | ---: | ---: |")
        xs, ys = [], []
        for M in (300, 3000, 30000):
            r, a = ml.get(f"BM_MLSensor/{M}"), ml.get(f"BM_AkfRun/{M}")
            if not r:
                continue
            xs.append(M)
            ys.append(r["cpu"])
            lines.append(f"| {M} | {fmt(r['cpu'] / 1e6, 4)} | {int(r['last'].get('lm_iterations', 0))} | "
                         f"{fmt(a['cpu'] / 1e6 if a else None, 4)} | "
                         f"{fmt(ratio(r['cpu'], a['cpu'] if a else None), 3)} |")
        arr = ml.get("BM_MLArray32/3000")
        if arr:
            a = ml.get("BM_AkfRun/3000")
            lines.append(f"| 3000, joint 32-sensor ML | {fmt(arr['cpu'] / 1e6, 4)} | "
                         f"{int(arr['last'].get('lm_iterations', 0))} | {fmt(a['cpu'] / 1e6 if a else None, 4)} | "
                         f"{fmt(ratio(arr['cpu'], a['cpu'] if a else None), 3)} |")
        slope = fit_slope(xs, ys)
        lines.append("")
        lines.append(f"Fitted growth of the ML time: t ∝ M^{fmt(slope, 3)} (least squares on log t "
                     f"vs log M over M = {', '.join(map(str, xs))}).\n")
        r, a = ml.get("BM_MLSensor/3000"), ml.get("BM_AkfRun/3000")
        headline.append(("ML time / AKF time, M = 3000 (sensor #1, double)",
                         ratio(r["cpu"], a["cpu"]) if r and a else None, "–"))
        if arr and a:
            headline.append(("joint 32-sensor ML time / AKF time, M = 3000",
                             ratio(arr["cpu"], a["cpu"]), "–"))
        headline.append(("ML time growth exponent vs M", slope, "–"))


def bias_table(acc, lines):
    Ms = acc["config"]["M"]
    ests = acc["estimators"]
    lines.append("### Single sensor vs 32-sensor array: bias\n")
    lines.append("Bias = ‖mean over the seeds of (R̂ − R)‖ (resp. of (b̂ − b)/F). The Monte Carlo "
                 "resolution of such a mean is √(RMS² − bias²)/√K = √(tr Cov)/√K for K valid runs "
                 "(column *resolution*, for e_R): a bias below it is not resolved.\n")
    lines.append("| estimator | M | bias e_R: sensor #1 | bias e_R: array | ratio | resolution of bias e_R (#1 / array) | "
                 "bias e_b: sensor #1 | bias e_b: array | ratio |")
    lines.append("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for est in ests:
        for M in Ms:
            s, a = cell(acc, est, M, 1), cell(acc, est, M, 32)
            if not s or not a or not s["valid"]:
                continue
            # √(RMS² − bias²) = √tr Cov(vec R̂): the noise of the mean is that over √K.
            res = lambda c: (math.sqrt(max(c["rms_e_R"] ** 2 - c["bias_R"] ** 2, 0.0) / c["valid"])
                             if c["valid"] and c["rms_e_R"] else None)
            lines.append(f"| {est} | {M} | {fmt(s['bias_R'])} | {fmt(a['bias_R'])} | "
                         f"{fmt(ratio(s['bias_R'], a['bias_R']))} | {fmt(res(s))} / {fmt(res(a))} | "
                         f"{fmt(s['bias_b'])} | "
                         f"{fmt(a['bias_b'])} | {fmt(ratio(s['bias_b'], a['bias_b']))} |")
    lines.append("")
    lines.append("For the algebraic fits (AKF, LS) the bias is ∝ σ²: it falls ~N-fold with the "
                 "array (σ²/N) and does not fall with M, so it is the floor of their error. The "
                 "consistent estimator and ML remove it.\n")



def accuracy_section(acc, lines, headline, img):
    cfg = acc["config"]
    Ms = cfg["M"]
    ests = acc["estimators"]
    lines.append("## Accuracy (Monte Carlo)\n")
    lines.append(f"The paper's scenario (docs/design.md §6: F = 491.682 mG, σ = 1 mG per axis, ±20° "
                 f"tilt, b_i of std 490 mG, mounting std 0.1°), seeds 1..{cfg['seeds']} "
                 f"(1..{cfg['ml_seeds']} for ML), double. Sensor #1 is column 0 of the 32-sensor "
                 "board (truth C₁ includes its mounting rotation); the array is the unified "
                 "average of the 32 sensors (truth C̄, b̄ of eq. 10). Errors are the paper's "
                 "e_R = ‖R̂ − R‖_F and e_b = ‖b̂ − b‖/F (eqs. 32-33). Bias is the norm of the mean "
                 "error (R̂ − R, resp. (b̂ − b)/F) over the seeds. The CRLB is the Cramér–Rao RMS "
                 "bound of each run (true C, σ = 1 mG, the run's field directions), RMS over the "
                 "seeds. Magnitude: median over the seeds of the std of the calibrated normalized "
                 "magnitude divided by its noise floor (σ/F)·√mean(uᵀC⁻¹C⁻ᵀu) (σ/√N for an "
                 "average). Estimators: AKF (library defaults), LS (plain batch least squares of "
                 "eq. 16, σ² = 0), consistent (adjusted LS, σ² estimated from the data), ML "
                 f"(Ceres, σ estimated). The study took {fmt(acc['wall_seconds'], 3)} s "
                 f"on {cfg['threads']} threads.\n")
    a, l = cell(acc, "AKF", 3000, 1), cell(acc, "LS", 3000, 1)
    if a and l and a["median_e_R"] and l["median_e_R"] and abs(a["median_e_R"] / l["median_e_R"] - 1) < 1e-3:
        lines.append("The AKF and plain LS agree to all printed digits: with its default Λ "
                     "recursion the library's AKF is recursive least squares with a negligible "
                     "prior (x̂ does not depend on Λ; P₀/Λ₀ = 1e9), the same fit as batch LS.\n")

    # Paper Table I beside ours.
    p = acc["paper_table1"]
    lines.append("### The paper's Table I beside ours (M = 3000)\n")
    lines.append("The paper does not state M or the number of runs; ours are medians over the "
                 "seeds at M = 3000.\n")
    lines.append("| | e_R sensor #1 | e_R array | e_b sensor #1 | e_b array | magnitude std sensor #1 | magnitude std array |")
    lines.append("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    lines.append(f"| paper, Table I (AKF) | {p['sensor1']['e_R']} | {p['array']['e_R']} | "
                 f"{p['sensor1']['e_b']} | {p['array']['e_b']} | {p['sensor1']['mag_std']} | "
                 f"{p['array']['mag_std']} |")
    for est in ests:
        s, a = cell(acc, est, 3000, 1), cell(acc, est, 3000, 32)
        if not s or not a:
            continue
        lines.append(f"| magarray {est} | {fmt(s['median_e_R'])} | {fmt(a['median_e_R'])} | "
                     f"{fmt(s['median_e_b'])} | {fmt(a['median_e_b'])} | {fmt(s['median_mag_std'])} | "
                     f"{fmt(a['median_mag_std'])} |")
    b1, ba = bound(acc, 3000, 1), bound(acc, 3000, 32)
    if b1 and ba:
        lines.append(f"| CRLB (RMS) | {fmt(b1['crlb_R'])} | {fmt(ba['crlb_R'])} | {fmt(b1['crlb_b'])} | "
                     f"{fmt(ba['crlb_b'])} | {fmt(b1['median_floor'])} (floor) | {fmt(ba['median_floor'])} (floor) |")
    lines.append("")

    # Full table.
    lines.append("### All cells\n")
    lines.append("| estimator | set | M | valid | bias e_R | median e_R | RMS e_R | RMS/CRLB (R) | "
                 "bias e_b | median e_b | RMS e_b | RMS/CRLB (b) | magnitude std / floor |")
    lines.append("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for est in ests:
        for M in Ms:
            for N, label in ((1, "sensor #1"), (32, "array")):
                c = cell(acc, est, M, N)
                if not c:
                    continue
                lines.append(f"| {est} | {label} | {M} | {c['valid']}/{c['runs']} | {fmt(c['bias_R'])} | "
                             f"{fmt(c['median_e_R'])} | {fmt(c['rms_e_R'])} | {fmt(c['rms_over_crlb_R'])} | "
                             f"{fmt(c['bias_b'])} | {fmt(c['median_e_b'])} | {fmt(c['rms_e_b'])} | "
                             f"{fmt(c['rms_over_crlb_b'])} | {fmt(c['mag_std_over_floor'])} |")
    lines.append("")

    fits = acc["fits"]
    lines.append("### Fitted exponents vs M\n")
    lines.append("Least-squares slope of log(error) on log(M) over M = " + ", ".join(map(str, Ms)) +
                 " (−0.5 is the 1/√M of an unbiased estimator; ≈ 0 is a bias floor).\n")
    lines.append("| estimator | set | median e_R | RMS e_R | bias e_R | median e_b |")
    lines.append("| --- | --- | ---: | ---: | ---: | ---: |")
    for f in fits["vs_M"]:
        lines.append(f"| {f['estimator']} | {'sensor #1' if f['N'] == 1 else 'array'} | "
                     f"{fmt(f['median_e_R'])} | {fmt(f['rms_e_R'])} | {fmt(f['bias_R'])} | {fmt(f['median_e_b'])} |")
    lines.append("")
    lines.append(f"![e_R vs M]({img}er_vs_M.png)\n")

    M = cfg["sweep_M"]
    lines.append(f"### Array size sweep (M = {M})\n")
    lines.append("The average of the first N sensors of the same runs; truth is the mean of their "
                 "C_i C_b^{b_i} and b_i.\n")
    lines.append("| estimator | N | bias e_R | median e_R | RMS e_R | RMS/CRLB | bias e_b | median e_b |")
    lines.append("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for est in ests:
        for N in cfg["N"]:
            c = cell(acc, est, M, N)
            if c:
                lines.append(f"| {est} | {N} | {fmt(c['bias_R'])} | {fmt(c['median_e_R'])} | "
                             f"{fmt(c['rms_e_R'])} | {fmt(c['rms_over_crlb_R'])} | {fmt(c['bias_b'])} | "
                             f"{fmt(c['median_e_b'])} |")
    lines.append("")
    lines.append("Fitted exponents vs N (error ∝ N^k; −0.5 for noise averaging, −1 for a bias ∝ σ²/N; "
                 f"CRLB: {fmt(fits.get('crlb_R_vs_N'))}):\n")
    lines.append("| estimator | median e_R | RMS e_R | bias e_R | median e_b | bias e_b |")
    lines.append("| --- | ---: | ---: | ---: | ---: | ---: |")
    for f in fits["vs_N"]:
        lines.append(f"| {f['estimator']} | {fmt(f['median_e_R'])} | {fmt(f['rms_e_R'])} | "
                     f"{fmt(f['bias_R'])} | {fmt(f['median_e_b'])} | {fmt(f['bias_b'])} |")
    lines.append("")
    lines.append(f"![e_R vs N]({img}er_vs_N.png)\n")
    lines.append("### Calibrated magnitude over time (the paper's Fig. 2)\n")
    lines.append(f"![normalized magnitude]({img}magnitude.png)\n")

    if "checks" in acc:
        lines.append("### Regression checks (2x the estimators' thresholds)\n")
        lines.append("| check | value | limit | |")
        lines.append("| --- | ---: | ---: | --- |")
        for c in acc["checks"]:
            lines.append(f"| {c['name']} | {fmt(c['value'], 4)} | {fmt(c['limit'], 4)} | "
                         f"{'pass' if c['pass'] else '**FAIL**'} |")
        lines.append("")

    for est in ("AKF", "consistent", "ML"):
        s, a = cell(acc, est, 3000, 1), cell(acc, est, 3000, 32)
        if s and a:
            headline.append((f"{est} median e_R, M = 3000: sensor #1 / array",
                             f"{fmt(s['median_e_R'])} / {fmt(a['median_e_R'])}", "–"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("results")
    ap.add_argument("--img-prefix", default="")
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--only-image", default=None,
                    help="keep only this image (by file name); the others become a note")
    args = ap.parse_args()
    d = args.results
    speed = benchmark_medians(load(os.path.join(d, "speed.json")))
    ml = benchmark_medians(load(os.path.join(d, "ml.json")))
    acc = load(os.path.join(d, "accuracy.json"))
    machine = load(os.path.join(d, "speed.json")) or {}
    ctx = machine.get("context", {})

    body, headline = [], []
    speed_section(speed, ml, body, headline)
    if acc:
        accuracy_section(acc, body, headline, args.img_prefix)
        if not args.no_plots:
            plot_er_vs_M(acc, d)
            plot_er_vs_N(acc, d)
            plot_magnitude(acc, d)
    if ml and not args.no_plots:
        plot_ml_time(ml, d)
        body.append(f"![ML time vs M]({args.img_prefix}ml_time.png)\n")

    lines = ["# magarray benchmarks\n"]
    lines.append("Generated by `scripts/bench` (raw results: `speed.json`, `ml.json`, "
                 "`accuracy.json` in `bench/results/`).")
    if ctx:
        lines.append(f"Machine: {ctx.get('num_cpus', '?')} CPUs at {ctx.get('mhz_per_cpu', '?')} MHz, "
                     f"load average {', '.join(fmt(x, 2) for x in ctx.get('load_avg', []))} at the "
                     f"start of the speed run; {ctx.get('date', '')}.")
    lines.append("")
    lines.append("## Headline\n")
    lines.append("| figure | measured | target |")
    lines.append("| --- | ---: | ---: |")
    for name, v, target in headline:
        lines.append(f"| {name} | {v if isinstance(v, str) else fmt(v, 3)} | {target} |")
    lines.append("")
    if acc:
        bias_table(acc, lines)
    if args.only_image:
        note = "_(plot: run `scripts/bench`, see `bench/results/`)_\n"
        lines = [l if not l.startswith("![") or l.rstrip().endswith(args.only_image + ")") else note
                 for l in lines]
        body = [l if not l.startswith("![") or l.rstrip().endswith(args.only_image + ")") else note
                for l in body]
    out = args.out or os.path.join(d, "report.md")
    with open(out, "w") as f:
        f.write("\n".join(lines + body))
    print(f"report: wrote {out}")


if __name__ == "__main__":
    main()
