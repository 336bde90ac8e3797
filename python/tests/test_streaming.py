"""The streaming estimators from Python: the library's contract, one call per batch."""
import json

import numpy as np
import pytest

import magarray
from conftest import run

F = 491.682


@pytest.fixture(scope="module")
def truth_log(cli, tmp_path_factory):
    """A full-sphere log of one sensor (M = 3000, mG), its samples and the simulator's truth."""
    d = tmp_path_factory.mktemp("stream")
    log, truth = d / "fs.csv", d / "truth.json"
    run(cli, "simulate", "--scenario", "full-sphere", "--sensors", "1", "--samples", "3000",
        "--seed", "6", "-o", log, "--truth", truth)
    samples = np.loadtxt(log, delimiter=",", skiprows=1, usecols=(1, 2, 3))
    return samples, json.loads(truth.read_text())


@pytest.mark.parametrize("make", [lambda: magarray.ConsistentEstimator(field_norm=F),
                                  lambda: magarray.AdaptiveKalmanFilter(field_norm=F)])
def test_recovers_the_truth_within_its_own_error_bar(truth_log, make):
    samples, truth = truth_log
    est = make()
    assert est.add(samples) == len(samples) and est.count == len(samples)
    c = est.solve()
    err = c.b - np.array(truth["b"])
    # Within 5 sigma of the estimator's own Cov(b) (the bound is about 0.02 mG here).
    assert err @ np.linalg.solve(c.summary.covariance_b, err) < 25 * 3
    assert c.summary.status == magarray.Status.ok and c.summary.count == len(samples)
    m = np.linalg.norm(c.apply(samples), axis=1)
    assert abs(m.mean() - F) < 0.1


def test_consistent_stream_estimates_sigma(truth_log):
    samples, truth = truth_log
    est = magarray.ConsistentEstimator(field_norm=F)
    est.add(samples)
    c = est.solve()
    assert c.summary.noise_sigma == pytest.approx(truth["noise_sigma"], rel=0.05)


def test_batches_are_fed_as_one_stream(truth_log):
    samples, _ = truth_log
    whole = magarray.ConsistentEstimator(field_norm=F)
    whole.add(samples)
    parts = magarray.ConsistentEstimator(field_norm=F)
    for chunk in np.array_split(samples, 7):
        parts.add(chunk)
    parts.add(samples[0][None, :][:0])  # an empty batch adds nothing
    one = magarray.AdaptiveKalmanFilter(field_norm=F)
    for row in samples[:50]:
        one.add(row)
    many = magarray.AdaptiveKalmanFilter(field_norm=F)
    many.add(samples[:50])
    assert whole.save() == parts.save()
    assert one.save() == many.save()


def test_refused_samples_are_counted_and_leave_the_state(truth_log):
    samples, _ = truth_log
    est = magarray.ConsistentEstimator(field_norm=F, sensor_range=2000.0)
    est.add(samples[:100])
    before = est.save()
    bad = np.array([[np.nan, 1, 2], [np.inf, 0, 0], [2500.0, 0, 0]])
    assert est.add(bad) == 0
    assert est.save() == before
    assert est.rejections() == {"non_finite": 2, "out_of_range": 1, "outlier": 0}
    assert est.count == 100


def test_too_few_samples_raise_with_the_reason(truth_log):
    samples, _ = truth_log
    est = magarray.AdaptiveKalmanFilter(field_norm=F)
    assert est.calibration() is None
    est.add(samples[:5])
    with pytest.raises(magarray.MagarrayError) as e:
        est.solve()
    assert e.value.status == magarray.Status.too_few_samples
    assert e.value.summary.count == 5
    flat = magarray.ConsistentEstimator(field_norm=F)
    flat.add(np.column_stack([samples[:, 0], samples[:, 1], np.zeros(len(samples))]))
    with pytest.raises(magarray.MagarrayError) as e:
        flat.solve()
    assert e.value.status in (magarray.Status.weak_excitation, magarray.Status.singular)


def test_save_restore_and_merge(truth_log):
    samples, _ = truth_log
    a = magarray.ConsistentEstimator(field_norm=F)
    a.add(samples[:1500])
    b = magarray.ConsistentEstimator(field_norm=F)
    b.add(samples[1500:])
    whole = magarray.ConsistentEstimator(field_norm=F)
    whole.add(samples)
    blob = a.save()
    a.merge(b)
    ca, cw = a.solve(), whole.solve()
    assert np.abs(ca.b - cw.b).max() < 1e-9 * F
    assert np.abs(ca.Cinv - cw.Cinv).max() < 1e-9
    r = magarray.ConsistentEstimator(field_norm=F)
    r.restore(blob)
    assert r.count == 1500 and r.save() == blob
    # A damaged blob is refused and leaves the estimator as it was.
    damaged = bytearray(blob)
    damaged[len(damaged) // 2] ^= 0xFF
    with pytest.raises(magarray.MagarrayError) as e:
        r.restore(bytes(damaged))
    assert e.value.status == magarray.Status.corrupt_state
    with pytest.raises(magarray.MagarrayError):
        r.restore(blob[:-1])
    with pytest.raises(magarray.MagarrayError):
        r.restore(magarray.AdaptiveKalmanFilter(field_norm=F).save())
    assert r.save() == blob
    with pytest.raises(magarray.MagarrayError, match="expected a ConsistentEstimator"):
        a.merge(magarray.AdaptiveKalmanFilter(field_norm=F))
    whole_blob = whole.save()
    whole.merge(whole)  # with itself: every sample twice
    assert whole.count == 2 * len(samples)
    twice = magarray.ConsistentEstimator(field_norm=F)
    twice.restore(whole_blob)
    twice.add(samples)
    assert np.abs(whole.solve().b - twice.solve().b).max() < 1e-9 * F
    a.reset()
    assert a.count == 0


@pytest.mark.parametrize("cls", [magarray.ConsistentEstimator, magarray.AdaptiveKalmanFilter])
def test_unit_determinant_keeps_the_raw_scale(truth_log, cls):
    samples, _ = truth_log
    est = cls(field_norm=400.0, unit_determinant=True)  # a rough F: the scale of the checks
    est.add(samples)
    c = est.solve()
    assert np.linalg.det(c.Cinv) == pytest.approx(1.0, abs=1e-12)
    assert c.field_norm_source == "unit determinant"
    known = cls(field_norm=F)
    known.add(samples)
    assert np.allclose(c.b, known.solve().b, rtol=0, atol=1e-6 * F)
    assert est.rejections() == {"non_finite": 0, "out_of_range": 0, "outlier": 0}
    with pytest.raises(TypeError):
        cls()  # F is required: the estimators' gates and checks are in its scale


@pytest.mark.parametrize(
    "make",
    [
        lambda: magarray.ConsistentEstimator(field_norm=-1),
        lambda: magarray.ConsistentEstimator(field_norm=F, noise_sigma=float("nan")),
        lambda: magarray.AdaptiveKalmanFilter(field_norm=F, forgetting=0),
        lambda: magarray.AdaptiveKalmanFilter(field_norm=F, forgetting=2.0),
        lambda: magarray.AdaptiveKalmanFilter(field_norm="x"),
    ],
)
def test_bad_options_are_refused(make):
    with pytest.raises(magarray.MagarrayError) as e:
        make()
    assert e.value.status in (magarray.Status.invalid_argument, magarray.Status.invalid_field_norm)


@pytest.mark.parametrize("bad", [np.zeros((4, 2)), np.zeros((2, 3, 3)), np.array(["a", "b", "c"]),
                                 np.zeros(3, dtype=bool)])
def test_bad_batches_are_refused(bad):
    est = magarray.ConsistentEstimator(field_norm=F)
    with pytest.raises(magarray.MagarrayError) as e:
        est.add(bad)
    assert e.value.status == magarray.Status.invalid_argument
    assert est.count == 0


def test_a_stream_calibration_is_saved_for_the_program(cli, truth_log, tmp_path):
    samples, _ = truth_log
    est = magarray.ConsistentEstimator(field_norm=F, sensor_range=2000.0)
    est.add(samples)
    est.add([np.nan, 0, 0])
    c = est.solve()
    path = tmp_path / "c.json"
    c.save(path, unit="mG")
    j = json.loads(path.read_text())
    assert j["method"] == "consistent" and j["noise_sigma_source"] == "estimated"
    assert j["samples"] == {"rows": len(samples) + 1, "used": len(samples), "rejected": 1,
                            "rejected_by_reason": {"estimator: non-finite sample": 1}}
    d = magarray.load_calibration(path)
    assert np.array_equal(d.b, c.b)
    run(cli, "export", "--calibration", path, "--format", "ardupilot", "-o", tmp_path / "ap.param")


def test_threads_share_an_estimator_safely(truth_log):
    # add() releases the GIL; the estimator is locked, so concurrent batches all count.
    import threading

    samples, _ = truth_log
    est = magarray.ConsistentEstimator(field_norm=F)
    threads = [threading.Thread(target=lambda: [est.add(samples) for _ in range(5)]) for _ in range(4)]
    for t in threads:
        t.start()
    for _ in range(20):
        est.save()
        est.rejections()
    for t in threads:
        t.join()
    assert est.count == 20 * len(samples)
    one = magarray.ConsistentEstimator(field_norm=F)
    for _ in range(20):
        one.add(samples)
    assert np.abs(est.solve().b - one.solve().b).max() < 1e-9 * F
