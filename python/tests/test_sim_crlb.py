"""magarray.simulate against the program, and the Cramér–Rao bound against Monte Carlo."""
import json

import numpy as np
import pytest

import magarray
from conftest import run


@pytest.mark.parametrize("scenario", ["paper", "full-sphere"])
def test_simulate_gives_the_programs_numbers(cli, tmp_path, scenario):
    log, truth = tmp_path / "s.csv", tmp_path / "t.json"
    run(cli, "simulate", "--scenario", scenario, "--sensors", "3", "--samples", "400", "--seed", "3",
        "--noise-sigma", "1.5", "--soft-iron-std", "0.01", "-o", log, "--truth", truth)
    csv = np.loadtxt(log, delimiter=",", skiprows=1)
    sim = magarray.simulate(scenario, sensors=3, samples=400, seed=3, noise_sigma=1.5, soft_iron_std=0.01)
    assert sim.readings.shape == (400, 3, 3) and sim.field_body.shape == (400, 3)
    assert np.array_equal(csv[:, 0], sim.t)
    assert np.array_equal(csv[:, 1:10], sim.readings.reshape(400, 9))  # shortest round-trip text
    j = json.loads(truth.read_text())
    assert np.allclose(j["b"], sim.b_bar, rtol=0, atol=1e-12 * sim.field_norm)
    assert np.allclose(np.linalg.norm(sim.field_body, axis=1), sim.field_norm, rtol=1e-12)
    # The readings are the model: C_i M_i m_b + b_i, plus noise of sigma 1.5.
    i = 1
    model = sim.field_body @ (sim.C[i] @ sim.mounting[i]).T + sim.b[i]
    assert np.std(sim.sensor(i) - model) == pytest.approx(1.5, rel=0.05)


def test_bad_simulations_are_refused():
    for kwargs in ({"scenario": "moon"}, {"sensors": 0}, {"sensors": 65}, {"samples": 0},
                   {"noise_sigma": -1.0}, {"field_norm": 0.0}, {"sensors": 2.5}, {"seed": True}):
        with pytest.raises(magarray.MagarrayError) as e:
            magarray.simulate(**kwargs)
        assert e.value.status == magarray.Status.invalid_argument, kwargs


def test_the_consistent_estimator_sits_at_the_bound():
    # Seeds 1..100 of the full-sphere scenario, one sensor, M = 3000: the RMS of e_R and e_b
    # of the consistent fit against the bound at the truth, from the same directions.
    eR, eb, bR, bb = [], [], [], []
    for seed in range(1, 101):
        sim = magarray.simulate("full-sphere", sensors=1, samples=3000, seed=seed, soft_iron_std=0.02)
        C = sim.C[0] @ sim.mounting[0]
        R = np.linalg.inv(C @ C.T)
        c = magarray.calibrate(sim.sensor(0), field_norm=sim.field_norm, noise_sigma=1.0)
        eR.append(np.sum((c.R - R) ** 2))
        eb.append(np.sum((c.b - sim.b[0]) ** 2) / sim.field_norm**2)
        bound = magarray.crlb(C, sim.field_norm, sim.field_body, noise_sigma=1.0)
        bR.append(bound.rms_R**2)
        bb.append(bound.rms_b**2)
    ratio_R = np.sqrt(np.mean(eR) / np.mean(bR))
    ratio_b = np.sqrt(np.mean(eb) / np.mean(bb))
    print(f"RMS/CRLB over 100 seeds: e_R {ratio_R:.3f}, e_b {ratio_b:.3f}")
    assert 0.8 <= ratio_R <= 1.2 and 0.8 <= ratio_b <= 1.2


def test_calibration_crlb_and_its_refusals():
    sim = magarray.simulate("full-sphere", sensors=1, samples=3000, seed=9)
    c = magarray.calibrate(sim.sensor(0), field_norm=sim.field_norm)
    bound = c.crlb(sim.sensor(0))
    C = sim.C[0] @ sim.mounting[0]
    at_truth = magarray.crlb(C, sim.field_norm, sim.field_body, noise_sigma=c.noise_sigma)
    assert bound.rms_b == pytest.approx(at_truth.rms_b, rel=0.02)
    assert bound.cov_R.shape == (9, 9) and bound.cov_b.shape == (3, 3)
    # The same bound from the full covariance sigma^2 I.
    full = magarray.crlb(C, sim.field_norm, sim.field_body, noise_covariance=np.eye(3) * c.noise_sigma**2)
    assert np.allclose(full.covariance, at_truth.covariance, rtol=1e-9, atol=0)
    with pytest.raises(magarray.MagarrayError) as e:  # one direction cannot determine 9 parameters
        magarray.crlb(C, sim.field_norm, np.tile([1.0, 0, 0], (50, 1)), noise_sigma=1.0)
    assert e.value.status == magarray.Status.singular
    with pytest.raises(magarray.MagarrayError, match="one of noise_sigma"):
        magarray.crlb(C, sim.field_norm, sim.field_body)
    with pytest.raises(magarray.MagarrayError):
        magarray.crlb(np.zeros((3, 3)), sim.field_norm, sim.field_body, noise_sigma=1.0)
