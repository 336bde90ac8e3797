"""magarray.calibrate against the program, and its refusals of bad input."""
import json
import re

import numpy as np
import pytest

import magarray
from conftest import REPO, run

F = 491.682


def test_version_is_the_projects():
    text = (REPO / "CMakeLists.txt").read_text()
    version = re.search(r"project\(magarray\s+VERSION\s+([0-9.]+)", text).group(1)
    assert magarray.__version__ == version


@pytest.mark.parametrize("method, tol", [("consistent", 1e-12), ("ls", 1e-12), ("akf", 1e-9)])
def test_agrees_with_the_program(cli, full_sphere_log, tmp_path, method, tol):
    # The same file through the program and through Python: one library entry point.
    log, samples = full_sphere_log
    out = tmp_path / "c.json"
    run(cli, "calibrate", log, "-o", out, "--method", method, "--field-norm", F, "-q")
    j = json.loads(out.read_text())
    c = magarray.calibrate(samples, method=method, field_norm=F)
    assert np.abs(c.b - np.array(j["b"])).max() / F <= tol
    assert np.abs(c.Cinv - np.array(j["Cinv"])).max() / np.abs(c.Cinv).max() <= tol
    assert c.field_norm == j["field_norm"]
    assert c.summary.count == j["samples"]["used"]
    # The calibrated samples lie on the sphere of radius F, to the noise (sigma 1 mG).
    m = c.apply(samples)
    assert m.shape == samples.shape
    assert abs(np.linalg.norm(m, axis=1).mean() - F) < 0.1
    assert np.allclose(c.apply(samples[7]), m[7], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "cli_args, kwargs",
    [
        (["--noise-sigma", "1.5"], {"noise_sigma": 1.5}),
        (["--sensor-range", "900"], {"sensor_range": 900.0}),
    ],
)
def test_options_agree_with_the_program(cli, full_sphere_log, tmp_path, cli_args, kwargs):
    log, samples = full_sphere_log
    out = tmp_path / "c.json"
    run(cli, "calibrate", log, "-o", out, "--field-norm", F, "-q", *cli_args)
    j = json.loads(out.read_text())
    c = magarray.calibrate(samples, field_norm=F, **kwargs)
    assert np.array_equal(c.b, np.array(j["b"])) and np.array_equal(c.Cinv, np.array(j["Cinv"]))
    assert c.summary.count == j["samples"]["used"]
    if "sensor_range" in kwargs:
        assert c.summary.out_of_range > 0  # the option took effect
        assert c.summary.out_of_range == j["samples"]["rejected"]


def test_apply_checks_its_input(full_sphere_log):
    _, samples = full_sphere_log
    c = magarray.calibrate(samples, field_norm=F)
    assert c.apply(np.empty((0, 3))).shape == (0, 3)
    for bad in ([[1, 2, 3], [4, 5]], np.zeros((4, 2)), np.zeros(3, dtype=complex)):
        with pytest.raises(magarray.MagarrayError) as e:
            c.apply(bad)
        assert e.value.status == magarray.Status.invalid_argument
    # NaN in, NaN out: apply keeps the rows aligned with the input.
    m = c.apply(np.array([[np.nan, 0.0, 0.0], samples[0]]))
    assert np.isnan(m[0]).all() and np.isfinite(m[1]).all()
    with pytest.raises(magarray.MagarrayError):
        magarray.Calibration(np.eye(2), [0, 0, 0], np.eye(3), F)
    with pytest.raises(magarray.MagarrayError):
        magarray.Calibration(np.eye(3), [0, 0, 0], np.eye(3), -1)


def test_unknown_field_norm_keeps_the_raw_scale(full_sphere_log):
    _, samples = full_sphere_log
    c = magarray.calibrate(samples)
    assert abs(np.linalg.det(c.Cinv) - 1) < 1e-9


def test_dtypes_and_layouts_give_the_same_numbers(full_sphere_log):
    _, samples = full_sphere_log
    ref = magarray.calibrate(samples, field_norm=F)
    # A Fortran-ordered copy and a strided view hold the same numbers.
    fortran = np.asfortranarray(samples)
    strided = np.repeat(samples, 2, axis=0)[::2]
    assert not strided.flags.c_contiguous
    for x in (fortran, strided, samples.tolist()):
        c = magarray.calibrate(x, field_norm=F)
        assert np.array_equal(c.b, ref.b) and np.array_equal(c.Cinv, ref.Cinv)
    # int16 counts and float32 are converted to float64.
    counts = np.round(samples).astype(np.int16)
    c16 = magarray.calibrate(counts, field_norm=F)
    c64 = magarray.calibrate(counts.astype(np.float64), field_norm=F)
    assert np.array_equal(c16.b, c64.b)
    c32 = magarray.calibrate(samples.astype(np.float32), field_norm=F)
    assert np.abs(c32.b - ref.b).max() < 1e-3 * F


@pytest.mark.parametrize(
    "bad, status",
    [
        (np.zeros((10, 2)), magarray.Status.invalid_argument),
        (np.zeros(3), magarray.Status.invalid_argument),
        (np.zeros((4, 3, 3, 1)), magarray.Status.invalid_argument),
        (np.zeros((10, 0, 3)), magarray.Status.invalid_argument),
        (np.zeros((10, 4, 2)), magarray.Status.invalid_argument),
        (np.zeros((0, 4, 3)), magarray.Status.too_few_samples),
        (np.ones((100, 4, 3)), magarray.Status.singular),
        (np.zeros((0, 3)), magarray.Status.too_few_samples),
        (np.array([["a", "b", "c"]]), magarray.Status.invalid_argument),
        (np.zeros((5, 3), dtype=complex), magarray.Status.invalid_argument),
        (np.zeros((5, 3), dtype=bool), magarray.Status.invalid_argument),
        ([[1, 2, 3], [4, 5]], magarray.Status.invalid_argument),
        (np.full((100, 3), np.nan), magarray.Status.too_few_samples),
        (np.ones((100, 3)), magarray.Status.singular),
    ],
)
def test_bad_input_raises_one_clear_error(bad, status):
    with pytest.raises(magarray.MagarrayError) as e:
        magarray.calibrate(bad)
    assert e.value.status == status
    assert str(e.value)
    assert isinstance(e.value, ValueError)


def test_nan_rows_are_counted_or_refused(full_sphere_log):
    _, samples = full_sphere_log
    x = samples.copy()
    x[[5, 17, 900], 1] = np.nan
    x[40, 0] = np.inf
    c = magarray.calibrate(x, field_norm=F)
    assert c.summary.non_finite == 4
    assert c.summary.count == len(x) - 4
    with pytest.raises(magarray.MagarrayError, match="row 5 is not finite") as e:
        magarray.calibrate(x, field_norm=F, strict=True)
    assert e.value.status == magarray.Status.non_finite_sample
    # The caller's array is not touched.
    assert np.isnan(x[5, 1])


def test_bad_options_are_refused(full_sphere_log):
    _, samples = full_sphere_log
    for kwargs in ({"method": "magic"}, {"field_norm": -1}, {"field_norm": np.nan},
                   {"field_norm": "big"}, {"noise_sigma": -0.1}, {"sensor_range": 0}):
        with pytest.raises(magarray.MagarrayError) as e:
            magarray.calibrate(samples, **kwargs)
        assert e.value.status == magarray.Status.invalid_argument, kwargs


def test_a_refusal_carries_the_summary(full_sphere_log):
    # Samples on one plane: no ellipsoid is determined, and the refusal says so.
    _, samples = full_sphere_log
    flat = samples.copy()
    flat[:, 2] = flat[:, 2].mean()
    with pytest.raises(magarray.MagarrayError) as e:
        magarray.calibrate(flat, field_norm=F)
    assert e.value.status == magarray.Status.singular
    assert e.value.summary is not None and e.value.summary.samples == len(flat)


def test_saturated_samples_are_refused(full_sphere_log):
    _, samples = full_sphere_log
    limit = np.abs(samples).max() * 0.999
    c = magarray.calibrate(samples, field_norm=F, sensor_range=limit)
    assert c.summary.out_of_range >= 1
    assert c.summary.count + c.summary.rejected == len(samples)
