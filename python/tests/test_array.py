"""magarray.calibrate of an array's (N, S, 3) epochs: the unified model, as the program fits it."""
import json

import numpy as np
import pytest

import magarray
from conftest import run

F = 491.682
S = 4


@pytest.fixture(scope="module")
def array_log(cli, tmp_path_factory):
    """A full-sphere log of 4 sensors (M = 3000, mG), and its (N, S, 3) epochs."""
    d = tmp_path_factory.mktemp("array")
    log = d / "paper.csv"
    run(cli, "simulate", "--scenario", "full-sphere", "--sensors", S, "--samples", "3000",
        "--seed", "5", "-o", log)
    header = log.read_text().splitlines()[0].split(",")
    cols = [header.index(f"m{i}_{a}") for i in range(S) for a in "xyz"]
    flat = np.loadtxt(log, delimiter=",", skiprows=1, usecols=cols)
    return log, flat.reshape(-1, S, 3)


def _random_rotations(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q @ np.diag(np.sign(np.diag(r)))
        if np.linalg.det(q) < 0:
            q[:, 0] = -q[:, 0]
        out.append(q)
    return np.array(out)


@pytest.mark.parametrize("method, tol", [("consistent", 1e-12), ("ls", 1e-12), ("akf", 1e-9)])
def test_agrees_with_the_program(cli, array_log, tmp_path, method, tol):
    log, epochs = array_log
    out = tmp_path / "c.json"
    run(cli, "calibrate", log, "-o", out, "--method", method, "--field-norm", F, "-q")
    j = json.loads(out.read_text())
    assert j["sensors"] == S
    c = magarray.calibrate(epochs, method=method, field_norm=F)
    assert np.abs(c.b - np.array(j["b"])).max() / F <= tol
    assert np.abs(c.Cinv - np.array(j["Cinv"])).max() / np.abs(c.Cinv).max() <= tol
    assert c.summary.sensors == S
    assert c.summary.count == j["samples"]["used"]
    if method == "consistent":
        # sigma per sensor, as the program writes it (the average has sigma^2 / S).
        assert c.summary.noise_sigma == pytest.approx(j["noise_sigma"], rel=1e-12)
    # The average of the calibrated epochs lies on the sphere of radius F.
    m = c.apply(epochs.mean(axis=1))
    assert abs(np.linalg.norm(m, axis=1).mean() - F) < 0.1


def test_noise_sigma_is_per_sensor(cli, array_log, tmp_path):
    log, epochs = array_log
    out = tmp_path / "c.json"
    run(cli, "calibrate", log, "-o", out, "--field-norm", F, "--noise-sigma", "2", "-q")
    j = json.loads(out.read_text())
    c = magarray.calibrate(epochs, field_norm=F, noise_sigma=2.0)
    assert np.array_equal(c.b, np.array(j["b"])) and np.array_equal(c.Cinv, np.array(j["Cinv"]))
    # Given per sensor: the average has sigma / sqrt(S).
    avg = magarray.calibrate(epochs.mean(axis=1), field_norm=F, noise_sigma=2.0 / np.sqrt(S))
    assert np.abs(c.b - avg.b).max() < 1e-12 * F
    assert np.abs(c.Cinv - avg.Cinv).max() < 1e-12
    wrong = magarray.calibrate(epochs.mean(axis=1), field_norm=F, noise_sigma=2.0)
    assert np.abs(c.b - wrong.b).max() > 1e-9 * F


def test_the_bound_of_an_array_is_that_of_its_average(array_log):
    _, epochs = array_log
    c = magarray.calibrate(epochs, field_norm=F)
    bound = c.crlb(epochs)
    m = c.apply(epochs.mean(axis=1))
    avg = magarray.crlb(np.linalg.inv(c.Cinv), F, m, noise_sigma=c.noise_sigma / np.sqrt(S))
    assert np.allclose(bound.covariance, avg.covariance, rtol=1e-12, atol=0)
    with pytest.raises(magarray.MagarrayError) as e:
        c.crlb(epochs[:, :2, :])
    assert e.value.status == magarray.Status.size_mismatch


def test_one_sensor_array_is_the_single_sensor_fit(array_log):
    _, epochs = array_log
    a = magarray.calibrate(epochs[:, :1, :], field_norm=F)
    b = magarray.calibrate(epochs[:, 0, :], field_norm=F)
    assert np.array_equal(a.b, b.b) and np.array_equal(a.Cinv, b.Cinv)


def test_mountings_turn_each_sensor_into_the_board_frame(array_log):
    _, epochs = array_log
    ref = magarray.calibrate(epochs, field_norm=F)
    M = _random_rotations(S, seed=3)
    turned = np.einsum("sij,nsj->nsi", M, epochs)  # what sensors mounted by M would read
    c = magarray.calibrate(turned, field_norm=F, mounting=M)
    assert np.abs(c.b - ref.b).max() / F < 1e-12
    assert np.abs(c.Cinv - ref.Cinv).max() / np.abs(ref.Cinv).max() < 1e-12
    # Without the mountings the turned sensors disagree and the average is another ellipsoid.
    wrong = magarray.calibrate(turned, field_norm=F)
    assert np.abs(wrong.b - ref.b).max() / F > 1e-3


@pytest.mark.parametrize(
    "mounting",
    [
        np.array([np.eye(3)] * (S - 1)),  # one rotation short
        np.array([np.eye(3)] * (S - 1) + [np.diag([1.0, 1.0, -1.0])]),  # a reflection
        np.array([np.eye(3)] * (S - 1) + [2 * np.eye(3)]),  # a scale
        np.array([np.eye(3)] * (S - 1) + [np.full((3, 3), np.nan)]),
        np.zeros((S, 3)),
    ],
)
def test_bad_mountings_are_refused(array_log, mounting):
    _, epochs = array_log
    with pytest.raises(magarray.MagarrayError) as e:
        magarray.calibrate(epochs, field_norm=F, mounting=mounting)
    assert e.value.status == magarray.Status.invalid_argument
    assert "mounting" in str(e.value)


def test_mounting_of_one_sensor_is_refused(array_log):
    _, epochs = array_log
    with pytest.raises(magarray.MagarrayError, match="mounting: only for an array"):
        magarray.calibrate(epochs[:, 0, :], field_norm=F, mounting=np.eye(3)[None])


def test_an_epoch_lacking_a_sensor_is_counted_and_skipped(array_log):
    _, epochs = array_log
    holed = epochs.copy()
    holed[[10, 20, 30], [1, 3, 0], [0, 2, 1]] = np.nan
    c = magarray.calibrate(holed, field_norm=F)
    assert c.summary.non_finite == 3
    assert c.summary.samples == len(epochs)
    kept = np.delete(epochs, [10, 20, 30], axis=0)
    d = magarray.calibrate(kept, field_norm=F)
    assert np.array_equal(c.b, d.b) and np.array_equal(c.Cinv, d.Cinv)
    with pytest.raises(magarray.MagarrayError, match="row 10 is not finite") as e:
        magarray.calibrate(holed, field_norm=F, strict=True)
    assert e.value.status == magarray.Status.non_finite_sample


def test_too_many_sensors_are_refused():
    with pytest.raises(magarray.MagarrayError, match="at most 64") as e:
        magarray.calibrate(np.zeros((100, 65, 3)))
    assert e.value.status == magarray.Status.invalid_argument


def test_non_contiguous_and_integer_epochs(array_log):
    _, epochs = array_log
    ref = magarray.calibrate(epochs, field_norm=F)
    fortran = np.asfortranarray(epochs)
    c = magarray.calibrate(fortran, field_norm=F)
    assert np.array_equal(c.b, ref.b)
    strided = np.concatenate([epochs, epochs], axis=1)[:, ::2, :]  # a view with a stride
    assert not strided.flags.c_contiguous
    c2 = magarray.calibrate(strided, field_norm=F)
    expected = magarray.calibrate(np.ascontiguousarray(strided), field_norm=F)
    assert np.array_equal(c2.b, expected.b)
    counts = np.round(epochs * 10).astype(np.int32)
    ci = magarray.calibrate(counts, field_norm=F)
    cf = magarray.calibrate(counts.astype(np.float64), field_norm=F)
    assert np.array_equal(ci.b, cf.b)
