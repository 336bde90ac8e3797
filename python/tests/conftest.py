"""Shared fixtures: the magarray program (built by scripts/test) and logs it simulates."""
import os
import pathlib
import subprocess

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


def _cli() -> pathlib.Path:
    given = os.environ.get("MAGARRAY_CLI")
    path = pathlib.Path(given) if given else REPO / "build" / "release" / "tools" / "magarray"
    return path


@pytest.fixture(scope="session")
def cli():
    """The program, to compare with. Under CI=true its absence fails; elsewhere it skips."""
    path = _cli()
    if not path.exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"the magarray program is not at {path} (set MAGARRAY_CLI)")
        pytest.skip(f"the magarray program is not at {path} (set MAGARRAY_CLI)")
    return path


def run(cli, *args):
    r = subprocess.run([str(cli), *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="session")
def full_sphere_log(cli, tmp_path_factory):
    """A simulated full-sphere log of one sensor (M = 3000, mG) and its samples."""
    d = tmp_path_factory.mktemp("sim")
    log = d / "fs.csv"
    run(cli, "simulate", "--scenario", "full-sphere", "--sensors", "1", "--samples", "3000",
        "--seed", "2", "-o", log)
    samples = np.loadtxt(log, delimiter=",", skiprows=1, usecols=(1, 2, 3))
    return log, samples
