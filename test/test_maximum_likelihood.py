"""Maximum-likelihood reference: fixed-seed statistical tests against the CRLB."""
import numpy as np
import pytest

from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate
from radar_bias.estimators import EstimatorInput, make_estimator
from _estimator_checks import rms_bound, truth_bound, truth_matrix, z_scores
from synthetic_traffic import default_biases, default_sites, make_scenario

FULL = {"estimate_gain": True, "estimate_time": True}


@pytest.fixture(scope="module")
def small():
    return simulate(load_scenario("config/scenarios/small.yaml"), seed=12)


def test_small_scenario_within_crlb(small):
    data = EstimatorInput(small.sites, small.plots, small.plots.truth_id)
    result = make_estimator("maximum-likelihood", FULL).estimate(data)
    bound = truth_bound(small, True, True, data.frame)
    z = z_scores(result, truth_matrix(small.true_biases, True), bound)
    assert all(b.valid for b in result.biases)
    assert np.all(np.abs(z) < 4.0), z
    assert np.sqrt(np.mean(z ** 2)) < rms_bound(z.size), z
    # published convention: relative time offsets sum to zero
    assert abs(sum(b.time_offset_s for b in result.biases)) < 1e-9
    # a primary radar (no altitude) is among them and is determined
    assert any(not s.reports_altitude for s in small.sites)


def test_offsets_only_model_within_crlb():
    # estimating offsets only while gains/time offsets exist would be a model error, so
    # here the truth has only offsets
    sites = default_sites()
    sc = make_scenario(seed=21, sites=sites, biases=default_biases(sites, gain=False, time=False),
                       n_aircraft=15, duration_s=900)
    data = EstimatorInput(sc.sites, sc.plots, sc.plots.truth_id)
    result = make_estimator("maximum-likelihood", {}).estimate(data)
    bound = truth_bound(sc, False, False, data.frame)
    z = z_scores(result, truth_matrix(sc.biases, False), bound)
    assert np.all(np.abs(z) < 4.0), z
    assert np.sqrt(np.mean(z ** 2)) < rms_bound(z.size), z


def test_scipy_least_squares_solver_reaches_the_same_optimum():
    sc = make_scenario(seed=8, n_aircraft=3, duration_s=400, turn_fraction=0.0)
    data = EstimatorInput(sc.sites, sc.plots, sc.plots.truth_id)
    gn = make_estimator("maximum-likelihood", FULL).estimate(data)
    ls = make_estimator("maximum-likelihood", {**FULL, "solver": "least-squares",
                                               "max_iterations": 100}).estimate(data)
    for a, b in zip(gn.biases, ls.biases):
        assert a.valid == b.valid
        if a.valid:
            sig = np.sqrt(np.diag(a.covariance))
            m = sig > 0
            assert np.all(np.abs(a.vector() - b.vector())[m] < 0.05 * sig[m])


def test_ml_equals_parametric_at_first_order(small):
    """Tracks are independent given the biases, so summing per-aircraft Schur complements
    (parametric) gives the joint information (ML): same estimate to a fraction of sigma."""
    data = EstimatorInput(small.sites, small.plots, small.plots.truth_id)
    ml = make_estimator("maximum-likelihood", FULL).estimate(data)
    pa = make_estimator("parametric", FULL).estimate(data)
    for a, b in zip(ml.biases, pa.biases):
        sig = np.sqrt(np.diag(a.covariance))
        assert np.all(np.abs(a.vector() - b.vector()) < 0.3 * sig + 1e-15)
