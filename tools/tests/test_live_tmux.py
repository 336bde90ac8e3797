#!/usr/bin/env python3
"""The terminal view of `magarray live`, driven through tmux (standard library only).

A paced simulated stream (about 300 lines a second) is piped into `magarray live - -o out.json`
in a 110x45 tmux pane. The test captures the pane: the coverage map and the sample count are
shown and the count grows; once the criteria are met, Ctrl-C ends the run: exit code 0 and
out.json a valid calibration close to the simulation's truth.

Usage: test_live_tmux.py MAGARRAY. Exit 0 pass, 1 fail, 77 skip (tmux missing; under CI=true a
missing tmux fails). Internal modes: `pace FILE RATE` (the paced writer) and
`drive MAGARRAY FILE OUT RC` (the pipeline in the pane, recording live's exit code in RC).
"""

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

SKIP = 77
RATE = 300  # lines a second
MAP_ROW = re.compile(r"^[+-]\d\.\d\d  \|[.+*#]{48}\|")
COUNT = re.compile(r"^samples (\d+) used of (\d+) records")


def pace(path, rate):
    """Writes the file's lines at `rate` lines a second until the end or a closed pipe."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for magarray; the pipe ends this
    start = time.monotonic()
    try:
        with open(path) as f:
            for n, line in enumerate(f, 1):
                sys.stdout.write(line)
                if n % 10 == 0:
                    sys.stdout.flush()
                    ahead = start + n / rate - time.monotonic()
                    if ahead > 0:
                        time.sleep(ahead)
        sys.stdout.flush()
    except BrokenPipeError:
        pass
    return 0


def drive(magarray, path, out, rc_path):
    """The pane's process: pace | magarray live, then live's exit code into rc_path."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver outlives the Ctrl-C
    pacer = subprocess.Popen([sys.executable, __file__, "pace", path, str(RATE)],
                             stdout=subprocess.PIPE)
    live = subprocess.Popen(
        [magarray, "live", "-", "-o", out, "--unit", "mG"], stdin=pacer.stdout,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    pacer.stdout.close()
    rc = live.wait()
    pacer.kill()
    pacer.wait()
    with open(rc_path + ".tmp", "w") as f:
        f.write(str(rc))
    os.rename(rc_path + ".tmp", rc_path)
    return 0


class Failure(Exception):
    pass


def check(cond, what, screen=None):
    if not cond:
        raise Failure(what + ("\n--- pane ---\n" + screen if screen is not None else ""))


def main():
    if len(sys.argv) >= 4 and sys.argv[1] == "pace":
        return pace(sys.argv[2], float(sys.argv[3]))
    if len(sys.argv) >= 6 and sys.argv[1] == "drive":
        return drive(*sys.argv[2:6])
    if len(sys.argv) != 2:
        print(__doc__)
        return 1
    magarray = os.path.abspath(sys.argv[1])
    tmux = shutil.which("tmux")
    if tmux is None:
        if os.environ.get("CI") == "true":
            print("FAIL: CI=true and tmux is missing (scripts/deps installs it)")
            return 1
        print("SKIP: tmux is not installed")
        return SKIP

    tmp = tempfile.mkdtemp(prefix="magarray-live-tmux-")
    sock = os.path.join(tmp, "tmux.sock")
    conf = os.path.join(tmp, "tmux.conf")
    sim, truth = os.path.join(tmp, "sim.csv"), os.path.join(tmp, "truth.json")
    out, rc_path = os.path.join(tmp, "out.json"), os.path.join(tmp, "rc")

    def tm(*args, check_rc=True):
        r = subprocess.run([tmux, "-S", sock, "-f", conf, *args], capture_output=True, text=True)
        if check_rc and r.returncode != 0:
            raise Failure("tmux %s: %s" % (" ".join(args), r.stderr.strip()))
        return r.stdout

    def capture():
        return tm("capture-pane", "-p", "-t", "live")

    def wait_for(predicate, timeout, what):
        end = time.monotonic() + timeout
        screen = capture()
        while not predicate(screen):
            if time.monotonic() > end:
                raise Failure("timed out waiting for %s\n--- pane ---\n%s" % (what, screen))
            time.sleep(0.25)
            screen = capture()
        return screen

    def sample_count(screen):
        for line in screen.splitlines():
            m = COUNT.match(line)
            if m:
                return int(m.group(1))
        return None

    try:
        subprocess.run([magarray, "simulate", "--scenario", "full-sphere", "--sensors", "1",
                        "--samples", "6000", "--seed", "11", "-o", sim, "--truth", truth],
                       check=True, capture_output=True)
        with open(conf, "w") as f:
            f.write("set -g remain-on-exit on\n")  # the last frame stays to be captured
        # Several arguments: tmux runs the command itself, with no shell between.
        tm("new-session", "-d", "-s", "live", "-x", "110", "-y", "45",
           sys.executable, os.path.abspath(__file__), "drive", magarray, sim, out, rc_path)

        first = wait_for(lambda s: (sample_count(s) or 0) > 0, 20, "a sample count")
        n1 = sample_count(first)
        time.sleep(1.5)
        second = capture()
        n2 = sample_count(second)
        print("--- pane after %d samples ---\n%s" % (n2 or 0, second))
        check(n2 is not None and n2 > n1, "the sample count did not grow (%s, %s)" % (n1, n2),
              second)
        rows = [l for l in second.splitlines() if MAP_ROW.match(l)]
        check(len(rows) == 12, "the coverage map has %d rows, not 12" % len(rows), second)
        check("Direction coverage of the calibrated field" in second
              or "Directions of the samples" in second, "no coverage title", second)
        check("'.' never visited" in second, "no map legend", second)

        met = wait_for(lambda s: "=> MET" in s and "Output: wrote" in s, 40,
                       "the criteria to be met")
        print("--- pane once met ---\n" + met)
        check(not os.path.exists(rc_path), "magarray live ended before Ctrl-C", met)
        tm("send-keys", "-t", "live", "C-c")
        end = time.monotonic() + 20
        while not os.path.exists(rc_path):
            check(time.monotonic() < end, "magarray live did not end after Ctrl-C", capture())
            time.sleep(0.1)
        last = capture()
        print("--- pane after Ctrl-C ---\n" + last)
        with open(rc_path) as f:
            rc = int(f.read())
        check(rc == 0, "magarray live exited %d after Ctrl-C, not 0" % rc, last)
        check("interrupted (SIGINT)" in last, "the last frame does not say the run was interrupted",
              last)

        with open(out) as f:
            cal = json.load(f)  # valid JSON, or the test fails here
        check(cal.get("format") == "magarray-calibration" and cal.get("version") == 1,
              "out.json is not a calibration: %r" % cal.get("format"))
        check(cal["method"] == "consistent" and cal["unit"] == "mG", "method/unit %r %r"
              % (cal["method"], cal["unit"]))
        check(len(cal["b"]) == 3 and len(cal["Cinv"]) == 3
              and all(len(r) == 3 for r in cal["Cinv"]), "b or Cinv is malformed")
        check(cal["samples"]["used"] >= 1000, "only %d samples used" % cal["samples"]["used"])
        with open(truth) as f:
            t = json.load(f)
        # The offset, within 2% of the field of the simulation's truth (full sphere, sigma 1 mG):
        # a loose bound, as the run is stopped wherever the criteria were met.
        db = math.sqrt(sum((a - b) ** 2 for a, b in zip(cal["b"], t["b"])))
        check(db <= 0.02 * t["field_norm"], "b is %.3g mG off the truth" % db)
        print("PASS: count %d -> %d, criteria met, Ctrl-C: exit 0, out.json b within %.2f mG"
              % (n1, n2, db))
        return 0
    except Failure as e:
        print("FAIL: %s" % e)
        return 1
    finally:
        tm("kill-server", check_rc=False)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
