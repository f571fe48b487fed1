"""Least-squares reference on small.yaml (fixed seeds).

Tolerances: |error| <= K sigma with sigma from the estimator's information matrix, and
that sigma bounded by the noise: within a factor SIGMA_SPAN of plain averaging of the
radar's own plots (sigma_r / sqrt(N), sigma_az / sqrt(N)) -- the geometry factor of
registration on baselines of ~100 km (a relative estimate may also beat that averaging,
since the other radars' ranges fix a radar's azimuth)."""
from pathlib import Path

import numpy as np
import pytest

from radar_bias.model.types import PlotTable
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate
from radar_bias.estimators import ESTIMATORS, EstimatorInput, make_estimator
from radar_bias.estimators.least_squares import aircraft_heights, lagrange3

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"
K = 4.0
SIGMA_SPAN = 30.0


@pytest.fixture(scope="module")
def small():
    return simulate(load_scenario(SCENARIOS / "small.yaml"), seed=11)


def check_accuracy(scn, res, time_relative=True):
    truth = {b.radar_id: b for b in scn.true_biases}
    t_mean = np.mean([b.time_offset_s for b in scn.true_biases])
    for i, b in enumerate(res.biases):
        assert b.valid, b.radar_id
        t = truth[b.radar_id]
        sd = np.sqrt(np.diag(b.covariance))
        n = np.count_nonzero(scn.plots.radar == i)
        site = scn.sites[i]
        floor_r, floor_a = site.range_sigma_m / np.sqrt(n), site.azimuth_sigma_rad / np.sqrt(n)
        assert 0 < sd[0] <= SIGMA_SPAN * floor_r, (b.radar_id, sd[0], floor_r)
        assert 0 < sd[2] <= SIGMA_SPAN * floor_a, (b.radar_id, sd[2], floor_a)
        assert abs(b.range_offset_m - t.range_offset_m) <= K * sd[0], b.radar_id
        assert abs(b.azimuth_offset_rad - t.azimuth_offset_rad) <= K * sd[2], b.radar_id
        if sd[1] > 0:
            assert abs(b.range_gain - t.range_gain) <= K * sd[1], b.radar_id
        if sd[3] > 0 and time_relative:
            assert abs(b.time_offset_s - (t.time_offset_s - t_mean)) <= K * sd[3], b.radar_id
        assert np.all(np.isfinite(b.covariance))


def test_registered():
    assert "least-squares" in ESTIMATORS


def test_accuracy_small(small):
    data = EstimatorInput(small.sites, small.plots, small.plots.truth_id, small.frame)
    res = make_estimator("least-squares").estimate(data)
    check_accuracy(small, res)
    assert abs(sum(b.time_offset_s for b in res.biases)) < 1e-9   # sum-zero convention


def test_radar_without_overlap_is_invalid(small):
    """Radar 2's aircraft labels never match another radar's: it shares no target."""
    air = small.plots.truth_id.astype(np.int64).copy()
    c = (small.plots.radar == 2) & (air >= 0)
    air[c] += 1_000_000
    data = EstimatorInput(small.sites, small.plots, air, small.frame)
    res = make_estimator("least-squares").estimate(data)
    b = {x.radar_id: x for x in res.biases}
    assert not b["C_PSR"].valid
    assert b["C_PSR"].range_offset_m == 0.0 and np.all(b["C_PSR"].covariance == 0)
    assert b["A"].valid and b["B"].valid
    for x in res.biases:
        assert np.all(np.isfinite(x.vector())) and np.all(np.isfinite(x.covariance))


def test_lagrange3_exact_for_quadratics():
    t0, t1, t2 = np.array([0.0]), np.array([4.0]), np.array([9.0])
    t = np.array([2.5])
    w, dw = lagrange3(t, t0, t1, t2)
    f = lambda x: 3.0 - 2.0 * x + 0.7 * x ** 2
    vals = np.array([f(t0), f(t1), f(t2)]).T
    assert np.allclose(np.sum(w * vals, axis=1), f(t))
    assert np.allclose(np.sum(dw * vals, axis=1), -2.0 + 1.4 * t)


def test_aircraft_heights_from_secondary():
    plots = PlotTable.from_arrays(radar=np.array([0, 0, 1, 1]), time_s=np.array([0., 10., 5., 20.]),
                                  range_m=np.ones(4), azimuth_rad=np.zeros(4),
                                  altitude_m=np.array([1000., 2000., np.nan, np.nan]))
    h = aircraft_heights(plots, np.array([7, 7, 7, 8]), np.array([True, False]), 9000.0)
    assert np.allclose(h, [1000., 2000., 1500., 9000.])


@pytest.mark.parametrize("seed", [0, 1])
def test_time_offset_unbiased_with_noisy_fast_radar(seed):
    """Issue 12: with the interpolant's own derivative as the velocity, the residual and
    the time-offset columns shared radar b's plot noise and the normal equations pulled
    the fastest radar's time offset towards aligning the other radars' plots with its own
    (small.yaml with 8x the plot noise: radar A's time offset 5-10 sigma off). The chord
    of the outer plots keeps it within K published sigmas, and that sigma near the CRLB."""
    from radar_bias.evaluation.bound import crlb
    cfg = load_scenario(SCENARIOS / "small.yaml")
    for r in cfg.radars:
        r.range_sigma_m *= 8.0
        r.azimuth_sigma_rad *= 8.0
    scn = simulate(cfg, seed=seed)
    data = EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame)
    res = make_estimator("least-squares").estimate(data)
    bound = crlb(scn.sites, scn.plots, scn.plots.truth_id, frame=scn.frame,
                 positions=scn.frame.ecef_to_enu(scn.true_ecef), biases=scn.true_biases,
                 estimate_gain=True, estimate_time=True)
    t_mean = np.mean([b.time_offset_s for b in scn.true_biases])
    for i, (b, t) in enumerate(zip(res.biases, scn.true_biases)):
        assert b.valid, b.radar_id
        sd = np.sqrt(b.covariance[3, 3])
        assert abs(b.time_offset_s - (t.time_offset_s - t_mean)) <= K * sd, (b.radar_id, b.time_offset_s)
        # an inflated sigma must not be what passes the test: within 2x of the bound
        assert sd <= 2.0 * bound.sigma[i, 3], (b.radar_id, sd, bound.sigma[i, 3])
