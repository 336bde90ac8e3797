#!/usr/bin/env python3
"""`magarray live` on a serial device, a pseudo-terminal standing in for /dev/ttyACM0
(standard library only).

magarray opens the pty's slave by its path: it must set it raw at --baud (checked from here
while it runs) and read MotionCal's Raw: lines written to the master. Two runs: one ended by
SIGINT (Ctrl-C), after which the port's settings must be as before, and one ended by the master
closing (the device going away); each writes the calibration and exits 0. Usage: test_live_serial.py
MAGARRAY. Exit 0 pass, 1 fail.
"""

import json
import os
import signal
import subprocess
import sys
import tempfile
import termios
import time


def main():
    if len(sys.argv) != 2:
        print(__doc__)
        return 1
    magarray = os.path.abspath(sys.argv[1])
    tmp = tempfile.mkdtemp(prefix="magarray-live-serial-")
    sim, out = os.path.join(tmp, "sim.csv"), os.path.join(tmp, "out.json")
    subprocess.run([magarray, "simulate", "--scenario", "full-sphere", "--sensors", "1",
                    "--samples", "3000", "--seed", "12", "-o", sim], check=True,
                   capture_output=True)
    lines = []
    with open(sim) as f:
        next(f)  # the header: t,mx,my,mz in mG, one count of 0.1 uT each
        for row in f:
            m = [round(float(v)) for v in row.split(",")[1:4]]
            lines.append("Raw:0,0,8192,0,0,0,%d,%d,%d\r\n" % tuple(m))
    try:
        for how in ("sigint", "hangup"):
            if not run(magarray, lines, out, how):
                return 1
            os.remove(out)
        return 0
    finally:
        for name in os.listdir(tmp):
            os.remove(os.path.join(tmp, name))
        os.rmdir(tmp)


def run(magarray, lines, out, how):
    """One run on a fresh pty, ended by Ctrl-C (SIGINT) or by the device going away."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    before = termios.tcgetattr(slave)
    live = subprocess.Popen([magarray, "live", path, "-o", out, "--baud", "57600"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # Wait for magarray to set the port raw: bytes written before would be flushed.
        end = time.monotonic() + 10
        while True:
            attrs = termios.tcgetattr(slave)
            if not attrs[3] & termios.ICANON:
                break
            if time.monotonic() > end or live.poll() is not None:
                print("FAIL: the pty was never set raw")
                return False
            time.sleep(0.02)
        if attrs[4] != termios.B57600 or attrs[5] != termios.B57600:
            print("FAIL: the speed is not --baud 57600: %r %r" % (attrs[4], attrs[5]))
            return False
        if attrs[3] & termios.ECHO or attrs[0] & termios.ICRNL:
            print("FAIL: the pty is not raw (echo or CR translation left on)")
            return False
        data = "".join(lines).encode()
        for k in range(0, len(data), 4096):
            os.write(master, data[k:k + 4096])
        time.sleep(1.0)  # let magarray read what is in the pty's buffer
        if how == "sigint":
            live.send_signal(signal.SIGINT)
        else:
            os.close(master)  # the device goes away
            master = -1
        try:
            stdout, stderr = live.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            live.kill()
            print("FAIL: magarray live did not end (%s)" % how)
            return False
        if live.returncode != 0:
            print("FAIL: %s: exit %d\n%s%s" % (how, live.returncode, stdout, stderr))
            return False
        expect = "interrupted (SIGINT)" if how == "sigint" else "serial device"
        if expect not in stderr:
            print("FAIL: %s: the run's end is not %r:\n%s" % (how, expect, stderr))
            return False
        with open(out) as f:
            cal = json.load(f)
        if cal["unit"] != "uT" or cal["samples"]["used"] != len(lines):
            print("FAIL: %s: unit %r, %d of %d samples used\n%s" % (how, cal["unit"],
                  cal["samples"]["used"], len(lines), stderr))
            return False
        # The port's own settings are back once magarray has closed it (a hung-up port has
        # none to read).
        if how == "sigint" and termios.tcgetattr(slave) != before:
            print("FAIL: the terminal settings were not restored")
            return False
        print("PASS: %s raw at 57600 baud, %d Raw: lines, exit 0 (%s)" % (path, len(lines), how))
        return True
    finally:
        if master >= 0:
            os.close(master)
        if live.poll() is None:
            live.kill()
            live.wait()
        os.close(slave)


if __name__ == "__main__":
    sys.exit(main())
