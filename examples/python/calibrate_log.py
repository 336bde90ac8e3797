#!/usr/bin/env python3
"""Calibrate a magnetometer from a flight log and plot the result.

    python calibrate_log.py LOG [--sensor I] [--field-norm F] [-o calib.json] [--figure fig.png]

LOG is a PX4 ULog (.ulg) or an ArduPilot DataFlash log (.bin), read by magarray.logs.
The script prints the fit's summary, saves the calibration in the program's format
(``magarray apply``/``export`` read it), and draws the raw and calibrated samples in three
projections with |m| over time. Needs ``pip install 'magarray[logs]' matplotlib``.
"""
import argparse
import sys

import numpy as np

import magarray
from magarray import logs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("log")
    ap.add_argument("--sensor", type=int, default=0, help="magnetometer index in the log (default 0)")
    ap.add_argument("--field-norm", type=float, default=None,
                    help="F in the log's unit (G for PX4, mG for ArduPilot); default: keep the raw scale")
    ap.add_argument("-o", "--output", default=None, help="write the calibration JSON here")
    ap.add_argument("--figure", default="calibration.png", help="figure file (default calibration.png)")
    args = ap.parse_args(argv)

    try:
        log = logs.read_log(args.log)
    except magarray.MagarrayError as e:
        print(f"calibrate_log: {e}", file=sys.stderr)
        return 2
    if not 0 <= args.sensor < len(log.magnetometers):
        print(f"calibrate_log: --sensor {args.sensor}: the log has {len(log.magnetometers)} "
              "magnetometer(s)", file=sys.stderr)
        return 2
    sensor = log.magnetometers[args.sensor]
    print(f"{args.log}: {log.source}, {len(log.magnetometers)} magnetometer(s); using {sensor.name} "
          f"(device id {sensor.device_id}), {len(sensor.xyz)} samples in {sensor.unit}")
    for note in sensor.notes:
        print(f"  note: {note}")

    try:
        cal = magarray.calibrate(sensor.xyz, field_norm=args.field_norm)
    except magarray.MagarrayError as e:
        print(f"calibrate_log: {e} (status {e.status.name})", file=sys.stderr)
        return 3
    s = cal.summary
    print(f"  used {s.count} of {s.samples} samples, rejected {s.rejected}")
    print(f"  b = {np.array2string(cal.b, precision=4)} {sensor.unit}, F = {cal.field_norm:.6g}")
    print(f"  |m| relative std {s.magnitude_rel_std:.3%}, direction coverage {s.coverage:.0%}, "
          f"noise sigma {cal.noise_sigma:.3g} {sensor.unit} ({cal.noise_sigma_source})")
    if args.output:
        cal.save(args.output, unit=sensor.unit)
        print(f"  wrote {args.output}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = np.isfinite(sensor.xyz).all(axis=1)
    raw, t = sensor.xyz[ok], sensor.t[ok]
    m = cal.apply(raw)
    # Raw and calibrated on one scale: the raw samples centred on b and divided by the gain,
    # so both spheres have radius about F.
    gain = float(np.cbrt(np.linalg.det(cal.Cinv)))
    centred = (raw - cal.b) * gain
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.4))
    for ax, (i, j) in zip(axes[:3], ((0, 1), (0, 2), (1, 2))):
        ax.plot(centred[:, i], centred[:, j], ".", ms=1.5, alpha=0.5, label="raw - b (scaled)")
        ax.plot(m[:, i], m[:, j], ".", ms=1.5, alpha=0.5, label="calibrated")
        circle = np.linspace(0, 2 * np.pi, 200)
        ax.plot(cal.field_norm * np.cos(circle), cal.field_norm * np.sin(circle), "k-", lw=0.8, label="|m| = F")
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[i] + f" ({sensor.unit})")
        ax.set_ylabel("xyz"[j] + f" ({sensor.unit})")
    axes[0].legend(loc="upper right", fontsize=7, markerscale=5)
    axes[3].plot(t, np.linalg.norm(centred, axis=1), lw=0.6, label="raw - b (scaled)")
    axes[3].plot(t, np.linalg.norm(m, axis=1), lw=0.6, label="calibrated")
    axes[3].axhline(cal.field_norm, color="k", lw=0.8)
    axes[3].set_xlabel("time since boot (s)")
    axes[3].set_ylabel(f"|m| ({sensor.unit})")
    axes[3].legend(fontsize=7)
    fig.suptitle(f"{sensor.name} of {args.log}: |m| relative std {s.magnitude_rel_std:.3%} after calibration")
    fig.tight_layout()
    fig.savefig(args.figure, dpi=110)
    print(f"  wrote {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
