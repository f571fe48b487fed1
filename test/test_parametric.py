"""Parametric estimator (seed section 1): fixed-seed statistical tests against the CRLB."""
import numpy as np
import pytest

from radar_bias.model.types import RadarBias, RadarSite
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate
from radar_bias.estimators import EstimatorInput, make_estimator
from radar_bias.estimators.base import centroid_frame
from radar_bias.estimators.parametric import hooke_jeeves
from _estimator_checks import rms_bound, truth_bound, truth_matrix, z_scores
from synthetic_traffic import default_biases, default_sites, make_scenario

FULL = {"estimate_gain": True, "estimate_time": True}


@pytest.fixture(scope="module")
def small():
    return simulate(load_scenario("config/scenarios/small.yaml"), seed=11)


@pytest.fixture(scope="module")
def small_result(small):
    data = EstimatorInput(small.sites, small.plots, small.plots.truth_id)
    return data, make_estimator("parametric", FULL).estimate(data)


def test_small_scenario_within_crlb(small, small_result):
    data, result = small_result
    bound = truth_bound(small, True, True, data.frame)
    z = z_scores(result, truth_matrix(small.true_biases, True), bound)
    assert all(b.valid for b in result.biases)
    assert np.all(np.abs(z) < 4.0), z
    assert np.sqrt(np.mean(z ** 2)) < rms_bound(z.size), z
    # the estimator's own covariance is its information matrix: close to the bound
    for i, b in enumerate(result.biases):
        own = np.sqrt(np.diag(b.covariance))
        np.testing.assert_allclose(own, bound.sigma[i], rtol=0.1)


def test_primary_radar_without_altitude(small, small_result):
    _, result = small_result
    primary = [i for i, s in enumerate(small.sites) if not s.reports_altitude]
    assert primary, "small.yaml must hold a primary radar"
    assert np.all(np.isnan(small.plots.altitude_m[np.isin(small.plots.radar, primary)]))
    for i in primary:
        b = result.biases[i]
        assert b.valid and b.plots_used > 100
        sig = np.sqrt(np.diag(b.covariance))
        t = small.true_biases[i]
        assert abs(b.range_offset_m - t.range_offset_m) < 4 * sig[0]
        assert abs(b.azimuth_offset_rad - t.azimuth_offset_rad) < 4 * sig[2]


def _far_apart_sites():
    # 600 km apart with 250 km coverage: no aircraft is ever seen by both
    return [RadarSite("WEST", 47.0, -1.0, 100.0, 40.0, np.radians(0.06), 4.0, True),
            RadarSite("EAST", 47.0, 7.0, 100.0, 40.0, np.radians(0.06), 5.0, True)]


@pytest.mark.parametrize("method", ["parametric", "maximum-likelihood"])
def test_no_overlap_is_invalid_not_wrong(method):
    sites = _far_apart_sites()
    biases = [RadarBias("WEST", 50.0, 0, np.radians(0.1), 0), RadarBias("EAST", -70.0, 0, 0.001, 0)]
    sc = make_scenario(seed=5, sites=sites, biases=biases, n_aircraft=40, area_m=350e3,
                       duration_s=900)
    assert len(sc.plots) > 500
    result = make_estimator(method, {}).estimate(EstimatorInput(sites, sc.plots, sc.plots.truth_id))
    for b in result.biases:
        assert not b.valid
        assert np.all(np.isfinite(b.vector())) and np.all(b.vector() == 0)
        assert np.all(b.covariance == 0)


def test_hooke_jeeves_matches_gauss_newton():
    sc = make_scenario(seed=3, n_aircraft=3, duration_s=600, turn_fraction=0.0)
    data = EstimatorInput(sc.sites, sc.plots, sc.plots.truth_id)
    # offsets only: a 2-parameter-per-radar search keeps Hooke-Jeeves quick
    offsets = {"estimate_gain": False, "estimate_time": False}
    gn = make_estimator("parametric", offsets).estimate(data)
    hj = make_estimator("parametric", {**offsets, "solver": "hooke-jeeves"}).estimate(data)
    for a, b in zip(gn.biases, hj.biases):
        assert a.valid == b.valid
        if a.valid:
            sig = np.sqrt(np.diag(a.covariance))[[0, 2]]
            # both minimise the same objective: agree far inside the noise
            assert np.all(np.abs(a.vector()[[0, 2]] - b.vector()[[0, 2]]) < 0.05 * sig)


def test_hooke_jeeves_minimises_a_quadratic():
    a = np.array([[3.0, 1.0], [1.0, 2.0]])
    x, fx, evals = hooke_jeeves(lambda x: (x - 1) @ a @ (x - 1), np.zeros(2), [1.0, 1.0], 1e-6)
    np.testing.assert_allclose(x, [1.0, 1.0], atol=1e-5)


def test_linear_trend_reported_and_near_zero_for_constant_bias():
    sites = default_sites()
    # constant offsets only (a range gain would rightly show up as a range trend)
    sc = make_scenario(seed=4, sites=sites, biases=default_biases(sites, gain=False, time=False),
                       n_aircraft=25, duration_s=1200)
    data = EstimatorInput(sc.sites, sc.plots, sc.plots.truth_id)
    res = make_estimator("parametric", {"linear_trend": True, "estimate_gain": False,
                                        "estimate_time": False}).estimate(data)
    trend = res.info["linear_trend"]
    assert set(trend) == {b.radar_id for b in res.biases if b.valid}
    # constant truth: gradients zero within their own (information-derived) sigmas
    for b in res.biases:
        for p in ("range_offset_m", "azimuth_offset_rad"):
            t = trend[b.radar_id][p]
            for axis in ("east", "north"):
                assert abs(t[f"per_100km_{axis}"]) < 4 * t[f"sigma_per_100km_{axis}"], (b.radar_id, p, t)


def test_unknown_parameter_is_rejected():
    with pytest.raises(ValueError):
        make_estimator("parametric", {"grid_stepp_s": 5.0})
    est = make_estimator("parametric", {"parametric.grid_step_s": 5.0, "geometric.cell_size_m": 1})
    assert est.config.grid_step_s == 5.0



def test_radars_no_aircraft_informs_are_invalid_not_an_error():
    """The change detector's short blocks: radars none of the block's aircraft inform have
    all-zero information rows (two such radars made the aircraft test's leave-one-out
    systems exactly singular under the time-offset gauge: "Singular matrix", six times in a
    24-h live run); they must come out invalid, the informed radars valid and right."""
    sites = default_sites(primary=())
    sc = make_scenario(seed=3, sites=sites, n_aircraft=20, duration_s=900.0)
    keep = np.isin(sc.plots.radar, [0, 1])       # R2 and R3 report nothing in this block
    plots = sc.plots.select(keep)
    result = make_estimator("parametric", FULL).estimate(EstimatorInput(sites, plots, plots.truth_id))
    for i, b in enumerate(result.biases):
        assert np.all(np.isfinite(b.vector()))
        if i >= 2:
            assert not b.valid and np.all(b.vector() == 0)
        else:
            assert b.valid
            sig = np.sqrt(np.diag(b.covariance))
            t = sc.biases[i]
            assert abs(b.range_offset_m - t.range_offset_m) < 4 * sig[0]
            assert abs(b.azimuth_offset_rad - t.azimuth_offset_rad) < 4 * sig[2]
