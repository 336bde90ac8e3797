"""magarray.logs: PX4 ULog and ArduPilot DataFlash logs with known raw readings, read back."""
import os

import numpy as np
import pytest

import magarray
from logwriters import SENSOR_ACCEL, SENSOR_MAG, VEHICLE_MAG, write_dataflash, write_ulog

# The readers' libraries come with the package's [test] extra; under CI their absence fails.
if os.environ.get("CI") != "true":
    pytest.importorskip("pyulog")
    pytest.importorskip("pymavlink")
from magarray import logs  # noqa: E402


def _ellipsoid_samples(n, F, b, seed):
    """Raw readings of a sensor with hard iron b and some soft iron, over the whole sphere."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    C = np.array([[1.05, 0.02, -0.01], [0.02, 0.95, 0.03], [-0.01, 0.03, 1.0]])
    return (F * v) @ C.T + b + rng.normal(scale=1e-3 * F, size=(n, 3))


def test_ulog_round_trip(tmp_path):
    raw0 = _ellipsoid_samples(2000, 0.5, np.array([0.1, -0.2, 0.05]), seed=1).astype(np.float32)
    raw1 = _ellipsoid_samples(1500, 0.5, np.array([-0.3, 0.1, 0.2]), seed=2).astype(np.float32)
    acc = np.tile(np.float32([0.1, -0.2, -9.8]), (100, 1))
    rows0 = [(1000 * k + 7, 1000 * k, 0x10AB, *raw0[k], 25.0, 0) for k in range(len(raw0))]
    rows1 = [(1000 * k + 9, 1000 * k + 3, 0x20CD, *raw1[k], 30.0, 0) for k in range(len(raw1))]
    rowsa = [(4000 * k, 4000 * k, 0x30EF, *acc[k], 40.0, 0) for k in range(len(acc))]
    path = tmp_path / "log.ulg"
    write_ulog(path, [("sensor_mag", SENSOR_MAG, 0, rows0), ("sensor_mag", SENSOR_MAG, 1, rows1),
                      ("sensor_accel", SENSOR_ACCEL, 0, rowsa)])
    for p in (path, _rewritten_by_pyulog(path, tmp_path)):
        log = logs.read_log(p)
        assert log.source == "px4-ulog"
        m0, m1 = log.magnetometers
        assert (m0.name, m0.instance, m0.device_id, m0.unit) == ("sensor_mag[0]", 0, 0x10AB, "G")
        assert m1.device_id == 0x20CD
        # What was written, exactly (float32 is the log's precision).
        assert np.array_equal(m0.xyz, raw0.astype(np.float64))
        assert np.array_equal(m1.xyz, raw1.astype(np.float64))
        assert np.allclose(m0.t, np.arange(len(raw0)) * 1e-3, rtol=0, atol=1e-12)  # timestamp_sample, s
        assert np.array_equal(log.accelerometers[0].xyz, acc.astype(np.float64))
    # And calibrates: the hard iron comes back to the noise.
    c = magarray.calibrate(m0.xyz, field_norm=0.5)
    assert np.abs(c.b - [0.1, -0.2, 0.05]).max() < 2e-4


def _rewritten_by_pyulog(path, tmp_path):
    from pyulog import ULog

    again = tmp_path / "again.ulg"
    ULog(str(path)).write_ulog(str(again))
    return again


def test_ulog_without_raw_topic_says_what_to_log(tmp_path):
    path = tmp_path / "cal.ulg"
    write_ulog(path, [("vehicle_magnetometer", VEHICLE_MAG, 0, [(k, 1, 0.2, 0.0, 0.4) for k in range(10)])])
    with pytest.raises(magarray.MagarrayError, match="only vehicle_magnetometer.*add sensor_mag") as e:
        logs.read_ulog(path)
    assert e.value.status == magarray.Status.too_few_samples


def _ardupilot_field(raw, ofs, M, k):
    """What ArduPilot logs in MAG: M (k (raw + ofs)), milligauss, cast to int16 (truncated)."""
    return np.trunc(((raw + ofs) * k) @ M.T).astype(int)


def test_dataflash_round_trip_undoes_the_calibration(tmp_path):
    F = 500.0
    raw0 = _ellipsoid_samples(3000, F, np.array([40.0, -25.0, 60.0]), seed=3)
    raw1 = _ellipsoid_samples(3000, F, np.array([-10.0, 80.0, -30.0]), seed=4)
    ofs0, ofs1 = np.array([-40.3, 25.7, -60.2]), np.array([12.6, -75.4, 31.1])
    M0 = np.array([[1.02, 0.01, -0.02], [0.01, 0.97, 0.015], [-0.02, 0.015, 1.01]])
    M1 = np.array([[0.95, -0.03, 0.0], [-0.03, 1.04, 0.02], [0.0, 0.02, 0.99]])
    k0, k1 = 1.1, 0.9
    params = []
    for suffix, ofs, M, k in (("", ofs0, M0, k0), ("2", ofs1, M1, k1)):
        for a, j in zip("XYZ", range(3)):
            params.append((0, f"COMPASS_OFS{suffix}_{a}", float(ofs[j])))
            params.append((0, f"COMPASS_DIA{suffix}_{a}", float(M[j, j])))
        for a, (r, c) in zip("XYZ", ((0, 1), (0, 2), (1, 2))):
            params.append((0, f"COMPASS_ODI{suffix}_{a}", float(M[r, c])))
        params.append((0, f"COMPASS_SCALE{suffix}", k))
    params += [(0, "COMPASS_DEV_ID", 97539.0), (0, "COMPASS_DEV_ID2", 131874.0)]
    f0, f1 = _ardupilot_field(raw0, ofs0, M0, k0), _ardupilot_field(raw1, ofs1, M1, k1)
    mags = [(1000 * (t + 1), 0, f0[t], np.trunc(ofs0).astype(int), (0, 0, 0)) for t in range(len(raw0))]
    mags += [(1000 * (t + 1) + 5, 1, f1[t], np.trunc(ofs1).astype(int), (0, 0, 0)) for t in range(len(raw1))]
    # The last 100 rows of compass 0 with motor compensation active.
    mags = [(t, i, f, o, (3, -2, 1) if i == 0 and t > 1000 * 2900 else mo) for t, i, f, o, mo in mags]
    imus = [(2000 * t, 0, (0.0, 0.0, -9.80665)) for t in range(50)]
    path = tmp_path / "log.bin"
    write_dataflash(path, params, mags, imus)
    log = logs.read_log(path)
    assert log.source == "ardupilot-dataflash"
    m0, m1 = log.magnetometers
    assert (m0.unit, m0.device_id, m1.device_id) == ("mG", 97539, 131874)
    # To the log's precision: the field truncated to int16 mG (up to 1 per axis), through
    # (k M)^-1; the offsets are COMPASS_OFS, exact.
    for raw, got, M, k in ((raw0, m0.xyz, M0, k0), (raw1, m1.xyz, M1, k1)):
        ok = np.isfinite(got).all(axis=1)
        err = np.linalg.norm(got[ok] - raw[ok], axis=1)
        assert err.max() <= np.sqrt(3) * np.linalg.norm(np.linalg.inv(M), 2) / k
        assert err.max() > 0.1  # the truncation is there: the test can fail
        # Truncation toward zero: the error has no sign of its own once undone, but its
        # mean is far below the offsets' 0.2-0.7 mG fractions that truncated offsets would add.
        assert np.abs((got[ok] - raw[ok]).mean(axis=0)).max() < 0.15
    assert np.isnan(m0.xyz[-100:]).all() and np.isfinite(m0.xyz[:-100]).all()
    assert "100 of 3000 rows have motor compensation active" in m0.notes[0]
    assert m1.notes == [] and np.isfinite(m1.xyz).all()
    assert np.array_equal(log.accelerometers[0].xyz[0], [0.0, 0.0, np.float32(-9.80665)])
    # The recovered raw readings calibrate to the sensor's own hard iron.
    c = magarray.calibrate(m1.xyz, field_norm=F)
    assert np.abs(c.b - [-10.0, 80.0, -30.0]).max() < 1.0


def test_dataflash_without_the_compass_parameters_is_not_guessed(tmp_path):
    # The logged offsets disagree with COMPASS_OFS: the parameters are another compass's.
    raw = _ellipsoid_samples(200, 500.0, np.zeros(3), seed=5)
    ofs = np.array([10.0, 20.0, 30.0])
    params = [(0, f"COMPASS_OFS_{a}", 99.0) for a in "XYZ"]
    f = _ardupilot_field(raw, ofs, np.eye(3), 1.0)
    mags = [(1000 * (t + 1), 0, f[t], ofs.astype(int), (0, 0, 0)) for t in range(len(raw))]
    path = tmp_path / "log.bin"
    write_dataflash(path, params, mags)
    m = logs.read_dataflash(path).magnetometers[0]
    assert np.isnan(m.xyz).all()
    assert "differ from COMPASS_OFS" in m.notes[0]
    # Without parameters at all, ArduPilot's defaults (no soft iron, no scale) apply, with
    # the logged (integer) offsets, and the note says so.
    write_dataflash(path, [], mags)
    m = logs.read_dataflash(path).magnetometers[0]
    assert np.linalg.norm(m.xyz - raw, axis=1).max() <= np.sqrt(3)
    assert "logged offsets OfsX..Z" in m.notes[0]


def test_dataflash_parameters_follow_the_priority_and_the_log_order(tmp_path):
    # Instance 0 is the compass of COMPASS_PRIO1_ID: here the second parameter set. Its
    # parameters come after its first MAG rows, as in ArduPilot's interleaved startup dump.
    raw = _ellipsoid_samples(300, 500.0, np.array([5.0, -3.0, 8.0]), seed=8)
    ofs, M, k = np.array([7.25, -3.5, 2.75]), np.diag([1.1, 0.9, 1.05]), 1.2
    f = _ardupilot_field(raw, ofs, M, k)
    params = [(50500, "COMPASS_DEV_ID", 11.0), (50500, "COMPASS_DEV_ID2", 22.0),
              (50500, "COMPASS_PRIO1_ID", 22.0), (50500, "COMPASS_SCALE2", k)]
    params += [(50500, f"COMPASS_OFS2_{a}", float(o)) for a, o in zip("XYZ", ofs)]
    params += [(50500, f"COMPASS_DIA2_{a}", float(d)) for a, d in zip("XYZ", np.diag(M))]
    params += [(50500, f"COMPASS_OFS_{a}", 99.0) for a in "XYZ"]  # the other compass's
    mags = [(1000 * (t + 1), 0, f[t], np.trunc(ofs).astype(int), (0, 0, 0)) for t in range(len(raw))]
    path = tmp_path / "prio.bin"
    write_dataflash(path, params, mags)
    m = logs.read_dataflash(path).magnetometers[0]
    assert m.device_id == 22 and m.notes == []
    err = np.linalg.norm(m.xyz - raw, axis=1)
    assert err.max() <= np.sqrt(3) * np.linalg.norm(np.linalg.inv(M), 2) / k
    assert err[:50].max() <= err.max()  # the rows before the PARM messages are undone too


def test_files_that_are_not_logs_are_refused(tmp_path):
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"hello, world")
    with pytest.raises(magarray.MagarrayError, match="neither a PX4 ULog nor an ArduPilot"):
        logs.read_log(junk)
    with pytest.raises(magarray.MagarrayError, match="cannot open"):
        logs.read_log(tmp_path / "absent.ulg")
    truncated = tmp_path / "t.ulg"
    truncated.write_bytes(b"ULog\x01\x12\x35\x01")
    with pytest.raises(magarray.MagarrayError) as e:
        logs.read_ulog(truncated)
    assert e.value.status in (magarray.Status.invalid_argument, magarray.Status.too_few_samples)
    empty = tmp_path / "e.bin"
    empty.write_bytes(b"\xa3\x95")
    with pytest.raises(magarray.MagarrayError, match="no MAG messages"):
        logs.read_dataflash(empty)


def test_the_example_calibrates_a_log_and_draws_it(tmp_path):
    pytest.importorskip("matplotlib") if os.environ.get("CI") != "true" else None
    import subprocess
    import sys

    from conftest import REPO

    F = 500.0
    raw = _ellipsoid_samples(4000, F, np.array([120.0, -60.0, 35.0]), seed=7)
    f = _ardupilot_field(raw, np.zeros(3), np.eye(3), 1.0)
    mags = [(20000 * (t + 1), 0, f[t], (0, 0, 0), (0, 0, 0)) for t in range(len(raw))]
    log = tmp_path / "flight.bin"
    write_dataflash(log, [], mags)
    fig, cal = tmp_path / "fig.png", tmp_path / "c.json"
    r = subprocess.run([sys.executable, str(REPO / "examples" / "python" / "calibrate_log.py"), str(log),
                        "--field-norm", "500", "-o", str(cal), "--figure", str(fig)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "MAG[0]" in r.stdout and "wrote" in r.stdout
    assert fig.stat().st_size > 20000  # a drawn figure, not an empty canvas
    c = magarray.load_calibration(cal)
    assert c.unit == "mG" and np.abs(c.b - [120.0, -60.0, 35.0]).max() < 1.0
    bad = subprocess.run([sys.executable, str(REPO / "examples" / "python" / "calibrate_log.py"),
                          str(log), "--sensor", "3"], capture_output=True, text=True)
    assert bad.returncode == 2 and "has 1 magnetometer" in bad.stderr
