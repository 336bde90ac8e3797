"""The program's calibration file from Python: read and written by the program's own code."""
import json
import os

import numpy as np
import pytest

import magarray
from conftest import run

F = 491.682


def _cli_apply(cli, cal, log, tmp_path):
    out = tmp_path / "applied.csv"
    run(cli, "apply", "--calibration", cal, log, "-o", out)
    header = out.read_text().splitlines()[0].split(",")
    cols = [header.index(c) for c in ("cal_x", "cal_y", "cal_z")]
    return np.loadtxt(out, delimiter=",", skiprows=1, usecols=cols)


def test_a_file_of_the_program_is_read(cli, full_sphere_log, tmp_path):
    log, samples = full_sphere_log
    path = tmp_path / "c.json"
    run(cli, "calibrate", log, "-o", path, "--field-norm", F, "--unit", "mG", "-q")
    j = json.loads(path.read_text())
    c = magarray.load_calibration(path)
    assert np.array_equal(c.b, np.array(j["b"])) and np.array_equal(c.Cinv, np.array(j["Cinv"]))
    assert np.array_equal(c.R, np.array(j["R"]))
    assert c.field_norm == j["field_norm"] and c.unit == "mG" and c.method == "consistent"
    assert c.noise_sigma == j["noise_sigma"] and c.sensors == 1
    assert c.document["quality"] == j["quality"]
    # Python's apply and the program's agree to the CSV's 17 digits.
    assert np.abs(c.apply(samples) - _cli_apply(cli, path, log, tmp_path)).max() < 1e-12 * F


def test_a_file_of_python_is_read_by_the_program(cli, full_sphere_log, tmp_path):
    log, samples = full_sphere_log
    c = magarray.calibrate(samples, field_norm=F)
    path = tmp_path / "py.json"
    c.save(path, unit="mG")
    assert np.abs(c.apply(samples) - _cli_apply(cli, path, log, tmp_path)).max() < 1e-12 * F
    # The same members as the program's file of the same fit, with the same values.
    ref = tmp_path / "cli.json"
    run(cli, "calibrate", log, "-o", ref, "--field-norm", F, "--unit", "mG", "-q")
    mine, theirs = json.loads(path.read_text()), json.loads(ref.read_text())
    for key in ("format", "version", "method", "unit", "field_norm", "field_norm_source", "b", "R",
                "Cinv", "noise_sigma", "noise_sigma_source", "sensors"):
        assert mine[key] == theirs[key], key
    assert mine["samples"]["used"] == theirs["samples"]["used"]
    q, qc = mine["quality"], theirs["quality"]
    for key in ("magnitude_rel_std", "direction_coverage", "direction_bins", "fit_condition"):
        assert q[key] == qc[key], key
    # export reads it as it reads its own (the unit is known).
    run(cli, "export", "--calibration", path, "--format", "px4", "-o", tmp_path / "px4.params")
    assert (tmp_path / "px4.params").stat().st_size > 0


def test_save_and_load_round_trip(full_sphere_log, tmp_path):
    _, samples = full_sphere_log
    c = magarray.calibrate(samples, method="ls")
    path = tmp_path / "c.json"
    c.save(path)
    d = magarray.load_calibration(path)
    for a in ("R", "b", "Cinv"):
        assert np.array_equal(getattr(c, a), getattr(d, a))
    assert d.field_norm == c.field_norm and d.method == "ls" and d.unit == ""
    assert d.field_norm_source == "unit determinant"
    assert d.noise_sigma == c.noise_sigma
    # A loaded file is written back whole, with the members Python does not model.
    doc = d.document
    doc["extra_member"] = {"kept": True}
    path.write_text(json.dumps(doc))
    e = magarray.load_calibration(path)
    e.save(tmp_path / "again.json")
    assert json.loads((tmp_path / "again.json").read_text()) == doc
    e.save(tmp_path / "unit.json", unit="uT")
    assert magarray.load_calibration(tmp_path / "unit.json").unit == "uT"
    # Edits to the document are written, and checked by the reader like any file.
    e.document["noise_sigma"] = 2.5
    e.save(tmp_path / "edited.json")
    assert magarray.load_calibration(tmp_path / "edited.json").noise_sigma == 2.5
    e.document["b"] = [1, 2]
    with pytest.raises(magarray.MagarrayError, match="/b"):
        e.save(tmp_path / "broken.json")
    with pytest.raises(magarray.MagarrayError, match="not a known magnetic unit"):
        d.save(tmp_path / "furlongs.json", unit="furlongs")
    assert not (tmp_path / "broken.json").exists() and not (tmp_path / "furlongs.json").exists()


def test_an_array_file_counts_its_sensors(cli, tmp_path):
    log = tmp_path / "a.csv"
    run(cli, "simulate", "--scenario", "full-sphere", "--sensors", "3", "--samples", "2000",
        "--seed", "4", "-o", log)
    header = log.read_text().splitlines()[0].split(",")
    cols = [header.index(f"m{i}_{a}") for i in range(3) for a in "xyz"]
    epochs = np.loadtxt(log, delimiter=",", skiprows=1, usecols=cols).reshape(-1, 3, 3)
    c = magarray.calibrate(epochs, field_norm=F)
    c.save(tmp_path / "py.json")
    ref = tmp_path / "cli.json"
    run(cli, "calibrate", log, "-o", ref, "--field-norm", F, "-q")
    mine, theirs = json.loads((tmp_path / "py.json").read_text()), json.loads(ref.read_text())
    assert mine["sensors"] == theirs["sensors"] == 3
    assert mine["noise_sigma"] == pytest.approx(theirs["noise_sigma"], rel=1e-12)


@pytest.mark.parametrize(
    "text, where",
    [
        ('{"format": "magarray-calibration", "version": 1, "method": "ls"}', "/: missing member"),
        ('{"format": "something-else"}', "/format"),
        ('{"format": "magarray-calibration", "version": 1,\n "method": }', ":2:"),
        ("", "c.json"),
    ],
)
def test_bad_files_are_refused_with_the_member(tmp_path, text, where):
    path = tmp_path / "c.json"
    path.write_text(text)
    with pytest.raises(magarray.MagarrayError) as e:
        magarray.load_calibration(path)
    assert e.value.status == magarray.Status.invalid_argument
    assert where in str(e.value) and "c.json" in str(e.value)


def test_a_tampered_calibration_is_refused(cli, full_sphere_log, tmp_path):
    log, _ = full_sphere_log
    path = tmp_path / "c.json"
    run(cli, "calibrate", log, "-o", path, "--field-norm", F, "-q")
    j = json.loads(path.read_text())
    j["Cinv"][0][0] *= 2  # no longer the root of R scaled to F
    path.write_text(json.dumps(j))
    with pytest.raises(magarray.MagarrayError, match="c.json: /"):
        magarray.load_calibration(path)


def test_missing_files_and_directories(tmp_path):
    with pytest.raises(magarray.MagarrayError, match="cannot open"):
        magarray.load_calibration(tmp_path / "absent.json")
    with pytest.raises(magarray.MagarrayError, match="is a directory"):
        magarray.load_calibration(tmp_path)


def test_a_refused_save_leaves_the_file_as_it_was(full_sphere_log, tmp_path):
    _, samples = full_sphere_log
    c = magarray.calibrate(samples, field_norm=F)
    path = tmp_path / "c.json"
    path.write_text("precious")
    with pytest.raises(magarray.MagarrayError, match="not a known magnetic unit") as e:
        c.save(path, unit="furlongs")
    assert e.value.status == magarray.Status.invalid_argument
    assert path.read_text() == "precious"
    # A calibration the reader would refuse is not written either.
    bad = magarray.Calibration(np.eye(3), [0, 0, 0], 2 * np.eye(3), 1.0)
    with pytest.raises(magarray.MagarrayError):
        bad.save(path)
    assert path.read_text() == "precious"
    with pytest.raises(OSError):
        c.save(tmp_path / "no" / "such" / "dir" / "c.json")
    assert sorted(os.listdir(tmp_path)) == ["c.json"]
