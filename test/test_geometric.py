"""Geometric (time-free) estimator on small.yaml (fixed seeds); tolerances as in
test_least_squares (K sigma from the estimator's information, sigma bounded by the
radar's own plot-averaging noise)."""
import copy

import numpy as np
import pytest
from scipy.spatial import cKDTree

from radar_bias.core.scenario import load_scenario
from radar_bias.core.simulation import simulate
from radar_bias.estimators import ESTIMATORS, EstimatorInput, make_estimator
from radar_bias.estimators.geometric import make_figure, nearest_segments, solve_2x2_min_norm

from test_least_squares import SCENARIOS, check_accuracy


@pytest.fixture(scope="module")
def config():
    return load_scenario(SCENARIOS / "small.yaml")


@pytest.fixture(scope="module")
def small(config):
    return simulate(config, seed=11)


def _estimate(scn, aircraft=None):
    air = scn.plots.truth_id if aircraft is None else aircraft
    data = EstimatorInput(scn.sites, scn.plots, air, scn.frame)
    return make_estimator("geometric").estimate(data)


def test_registered():
    assert "geometric" in ESTIMATORS


def test_accuracy_small(small):
    res = _estimate(small)
    check_accuracy(small, res, time_relative=False)
    for b in res.biases:
        assert b.time_offset_s == 0.0 and np.all(b.covariance[3] == 0)   # not estimated
    assert res.info["difference_field"], "a difference field per radar pair"


def test_one_second_time_offsets_do_not_matter(config):
    """Time stamps 1 s off (in different directions) leave the estimate accurate."""
    cfg = copy.deepcopy(config)
    for radar, dt in zip(cfg.radars, (1.0, -1.0, 1.0)):
        radar.bias.time_offset_s = dt
    scn = simulate(cfg, seed=12)
    check_accuracy(scn, _estimate(scn), time_relative=False)


def test_radar_without_overlap_is_invalid(small):
    air = small.plots.truth_id.astype(np.int64).copy()
    c = (small.plots.radar == 2) & (air >= 0)
    air[c] += 1_000_000
    res = _estimate(small, air)
    b = {x.radar_id: x for x in res.biases}
    assert not b["C_PSR"].valid and b["C_PSR"].range_offset_m == 0.0
    assert b["A"].valid and b["B"].valid
    for x in res.biases:
        assert np.all(np.isfinite(x.vector())) and np.all(np.isfinite(x.covariance))


def test_nearest_segments_against_brute_force():
    rng = np.random.default_rng(0)
    # two aircraft: a bent polyline and a straight one
    xy = np.array([[0, 0], [1000, 0], [2000, 300], [3000, 900],
                   [0, 5000], [1500, 5000], [3000, 5000]], float)
    air = np.array([0, 0, 0, 0, 1, 1, 1])
    fig = make_figure(xy, air, np.zeros((7, 2, 2)), np.zeros((7, 2, 2)), max_segment_m=5000)
    span = 1e7
    tree = cKDTree(np.c_[fig.xy, fig.aircraft * span])
    pts = np.c_[rng.uniform(200, 2800, 40), rng.uniform(-200, 200, 40)]
    pts[20:, 1] += 5000
    pair = np.r_[np.zeros(20, int), np.ones(20, int)]
    c = nearest_segments(pts, pair, fig, tree, span)
    for k, p in enumerate(pts):
        segs = [(0, 1), (1, 2), (2, 3)] if pair[k] == 0 else [(4, 5), (5, 6)]
        best = np.inf
        for a, b in segs:
            d = xy[b] - xy[a]
            u = np.clip(np.dot(p - xy[a], d) / np.dot(d, d), 0, 1)
            best = min(best, np.linalg.norm(p - xy[a] - u * d))
        assert c["ok"][k]
        assert abs(np.linalg.norm(p - c["q"][k]) - best) < 1e-6
        # the residual is the distance along the segment's normal
        assert np.isclose(c["d"][k], np.dot(c["n"][k], p - c["q"][k]))


def test_parallel_segments_determine_only_cross_track():
    normal = np.array([[[0.0, 0.0], [0.0, 4.0]]])   # all normals along north
    rhs = np.array([[0.0, 8.0]])
    assert np.allclose(solve_2x2_min_norm(normal, rhs), [[0.0, 2.0]])
