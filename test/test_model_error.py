"""Systematic (model) error of the parametric estimator on a network12-like layout (issue 12).

The estimate's error is split into the part the noise makes and the part the model makes:
the same simulation (same seed: same traffic, detections and random draws) is run with the
radars' range and azimuth noise switched off (sigmas 1e-9 m, 1e-12 rad in the simulator; the
estimator keeps the sites' real sigmas as weights), and again with the noise negated
(antithetic plots z- = 2 z0 - z+, z0 the noise-free plot). Then, per parameter, in sigmas of
the CRLB of the noisy plots:

* e(z0): the model's error alone (trajectory spline, earth model, altitude coding,
  primaries, long ranges, 4-12 s scans: everything the simulator does that the model might
  not know). An unknown term of the simulator shows here, whatever the noise draw.
* (e(z+) + e(z-)) / 2 - e(z0): the even part in the noise, i.e. the error's noise-induced
  bias (errors in variables, second order); 0 for an estimator linear in the noise.

On the full network12.yaml (1.12 M plots, CRLB range-offset sigmas 0.4-0.9 m), seed 0: e(z0)
RMS 0.022 / 0.015 / 0.001 / 0.022 CRLB sigmas (range offset, gain, azimuth, time), against
an observed noisy error of 1.8 sigmas RMS on the range offset in that seed: the noise made it.
"""
import dataclasses

import numpy as np
import pytest

from radar_bias.model.geodesy import TWO_PI, wrap_angle
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate
from radar_bias.estimators import EstimatorInput, make_estimator
from radar_bias.estimators.base import centroid_frame
from _estimator_checks import truth_bound, truth_matrix, z_scores

FULL = {"estimate_gain": True, "estimate_time": True}


def _network12_cut(noise: bool):
    """network12.yaml's twelve radars (two primary with clutter, scans 4-12 s, up to 260 km)
    over 10 minutes of 120 aircraft (42k plots); ``noise`` False: range/azimuth noise switched off."""
    cfg = load_scenario("config/scenarios/network12.yaml")
    cfg.duration_s = 600.0
    cfg.traffic.synthetic.n_aircraft = 120
    if not noise:
        for r in cfg.radars:       # tiny, not 0: the same random draws, so the same plots
            r.range_sigma_m, r.azimuth_sigma_rad = 1e-9, 1e-12
    return simulate(cfg, seed=3)


@pytest.fixture(scope="module")
def runs():
    noisy, clean = _network12_cut(True), _network12_cut(False)
    assert np.array_equal(noisy.plots.truth_id, clean.plots.truth_id)
    assert np.array_equal(noisy.plots.time_s, clean.plots.time_s)
    sites = noisy.sites            # the real sigmas: the estimator's weights in all three runs
    frame = centroid_frame(sites)
    labelled = noisy.plots.truth_id >= 0     # clutter: no noise-free counterpart needed
    p, c = noisy.plots, clean.plots
    anti = p.with_columns(
        range_m=np.where(labelled, 2.0 * c.range_m - p.range_m, p.range_m),
        azimuth_rad=np.where(labelled, np.mod(c.azimuth_rad - wrap_angle(p.azimuth_rad - c.azimuth_rad), TWO_PI),
                             p.azimuth_rad))
    est = make_estimator("parametric", FULL)
    bound = truth_bound(noisy, True, True, frame)
    truth = truth_matrix(noisy.true_biases, True)
    z = {}
    for name, plots in (("noisy", p), ("clean", c), ("anti", anti)):
        res = est.estimate(EstimatorInput(sites, plots, plots.truth_id, frame=frame))
        assert all(b.valid for b in res.biases), name
        z[name] = z_scores(res, truth, bound)
    return z


def test_model_error_alone_is_far_below_the_bound(runs):
    """Noise-free plots: the estimate is the truth to a small fraction of the CRLB."""
    assert np.max(np.abs(runs["clean"])) < 0.2, runs["clean"]


def test_noise_induced_bias_is_far_below_the_bound(runs):
    """Antithetic pair: the part of the error even in the noise is a small fraction of the
    CRLB (the error is linear in the noise); the odd part is the noise's (within 4 sigmas)."""
    even = 0.5 * (runs["noisy"] + runs["anti"]) - runs["clean"]
    assert np.max(np.abs(even)) < 0.2, even
    assert np.max(np.abs(runs["noisy"])) < 4.0, runs["noisy"]
