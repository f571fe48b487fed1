"""CRLB (evaluation/bound.py): brute-force Monte Carlo, scaling, unobservable cases."""
from dataclasses import replace

import numpy as np
import pytest

from radar_bias.evaluation.bound import crlb
from radar_bias.model.types import BIAS_PARAMETERS, RadarBias, RadarSite
from radar_bias.estimators import EstimatorInput, make_estimator
from synthetic_traffic import default_biases, default_sites, make_scenario

N_TRIALS = 200


def _tiny(noise_seed, estimate_time):
    sites = default_sites(primary=(2,))[:3]
    biases = default_biases(sites, gain=False, time=estimate_time)
    return make_scenario(seed=2, sites=sites, biases=biases, n_aircraft=3, duration_s=300,
                         area_m=60e3, detection_probability=1.0, turn_fraction=0.0,
                         noise_seed=noise_seed)


@pytest.mark.parametrize("estimate_time", [False, True])
def test_crlb_matches_monte_carlo_of_an_efficient_estimator(estimate_time):
    """Sample covariance of the ML estimate over N noise draws of one geometry vs the bound:
    each variance ratio within 4 standard errors of a chi-square(N-1)/(N-1) variable."""
    base = _tiny(0, estimate_time)
    params = {"estimate_time": estimate_time, "estimate_gain": False}   # the tiny case has no gain
    bound = crlb(base.sites, base.plots, base.plots.truth_id, frame=base.frame,
                 positions=base.true_enu, biases=base.biases, estimate_time=estimate_time,
                 estimate_gain=False,
                 altitude_sigma_m=base.altitude_sigma_m)
    est = make_estimator("maximum-likelihood", {**params, "altitude_sigma_m": base.altitude_sigma_m})
    idx = [BIAS_PARAMETERS.index(p) for p in bound.estimated_parameters]
    truth = np.array([b.vector() for b in base.biases])
    if estimate_time:
        truth[:, 3] -= truth[:, 3].mean()
    errors = []
    for trial in range(N_TRIALS):
        sc = _tiny(1000 + trial, estimate_time)
        assert len(sc.plots) == len(base.plots)   # same geometry, new noise
        res = est.estimate(EstimatorInput(sc.sites, sc.plots, sc.plots.truth_id, frame=sc.frame))
        errors.append((np.array([b.vector() for b in res.biases]) - truth)[:, idx].ravel())
    errors = np.array(errors)
    var_bound = (bound.sigma[:, idx] ** 2).ravel()
    if estimate_time:
        # the sum-zero convention leaves one time offset dependent: drop the last one
        keep = np.ones(var_bound.size, bool)
        keep[-1] = False
        errors, var_bound = errors[:, keep], var_bound[keep]
    ratio = errors.var(axis=0, ddof=1) / var_bound
    tol = 4 * np.sqrt(2.0 / (N_TRIALS - 1))
    assert np.all(np.abs(ratio - 1) < tol), ratio
    # unbiased to within the sampling error of the mean
    assert np.all(np.abs(errors.mean(axis=0)) < 4 * np.sqrt(var_bound / N_TRIALS))


def test_bound_scales_with_noise():
    sc = _tiny(0, False)
    b1 = crlb(sc.sites, sc.plots, sc.plots.truth_id, frame=sc.frame, positions=sc.true_enu,
              altitude_sigma_m=1e6, accel_sigma_mps2=1e5)      # altitude carries no information: pure polar noise
    doubled = [replace(s, range_sigma_m=2 * s.range_sigma_m, azimuth_sigma_rad=2 * s.azimuth_sigma_rad)
               for s in sc.sites]
    b2 = crlb(doubled, sc.plots, sc.plots.truth_id, frame=sc.frame, positions=sc.true_enu,
              altitude_sigma_m=2e6, accel_sigma_mps2=2e5)
    np.testing.assert_allclose(b2.sigma, 2 * b1.sigma, rtol=1e-3)


def test_time_offsets_sum_to_zero_and_isolated_radar_unobservable():
    sites = default_sites()[:2] + [RadarSite("FAR", 47.0, 12.0, 100.0, 40.0, np.radians(0.06), 4.0, True)]
    biases = [RadarBias(s.radar_id) for s in sites]
    sc = make_scenario(seed=9, sites=sites, biases=biases, n_aircraft=60, duration_s=900,
                       area_m=450e3)
    assert np.any(sc.plots.radar == 2)
    b = crlb(sc.sites, sc.plots, sc.plots.truth_id, frame=sc.frame, positions=sc.true_enu,
             estimate_time=True)
    assert list(b.observable) == [True, True, False], b.sigma
    # seen alone: no information beyond track curvature, far beyond any useful precision
    assert np.all(np.isfinite(b.sigma)) and b.sigma[2, 0] > 100.0
    # linked pair under the sum-zero convention: dt_1 = -dt_0, so equal variances
    assert b.covariance[0, 3, 3] == pytest.approx(b.covariance[1, 3, 3], rel=1e-6)
    assert b.condition_number > 1 and np.isfinite(b.condition_number)


def test_no_plots_at_all_is_unobservable_not_nan():
    sc = _tiny(0, False)
    none = np.full(len(sc.plots), -1)
    b = crlb(sc.sites, sc.plots, none, frame=sc.frame)
    assert not b.observable.any() and np.all(b.sigma == 0)


def test_fitted_tracks_bound_of_an_aircraft_over_a_primary_radar_is_the_true_positions_bound():
    """Issue 12: without true positions the bound is evaluated at tracks fitted to the plots.
    An aircraft of paris-three-primary.yaml climbing out right over CDG_PSR (primary, no
    altitude) has its last CDG plots at slant ranges of ~2 km, below its segment's mean
    height (3.5 km): converted there they are not points, the linear fit runs off at the
    segment's end and the one Gauss-Newton step makes it worse; the spurious velocities
    gave CDG_PSR's time offset 20 times the information of the true track (a 0.49-ms bound
    against 1.18 over the 3-h bag). Heights interpolated in time along the segment give
    the true-position bound."""
    from pathlib import Path
    from radar_bias.estimators.base import centroid_frame
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate
    cfg = load_scenario(Path(__file__).resolve().parents[1] / "config/scenarios/paris-three-primary.yaml")
    cfg.altitude.reported = "geometric"          # the start, not the pressure nuisance, is tested
    cfg.start_time_s, cfg.duration_s = 1633616900.0, 1600.0     # 2021-10-07 14:28 UTC, 27 min
    sc = simulate(cfg, seed=21)
    frame = centroid_frame(sc.sites)
    cdg = [s.radar_id for s in sc.sites].index("CDG_PSR")
    pos = frame.ecef_to_enu(sc.true_ecef)
    # the aircraft seen by CDG_PSR closest in (the departure over the radar)
    ids = np.unique(sc.plots.truth_id[(sc.plots.radar == cdg) & (sc.plots.truth_id >= 0)])
    closest = min(ids, key=lambda a: sc.plots.range_m[(sc.plots.truth_id == a) & (sc.plots.radar == cdg)].min())
    keep = sc.plots.truth_id == closest
    assert sc.plots.range_m[keep & (sc.plots.radar == cdg)].min() < 3000.0
    plots = sc.plots.select(keep)
    args = dict(frame=frame, biases=sc.true_biases, estimate_gain=True, estimate_time=True)
    true = crlb(sc.sites, plots, plots.truth_id, positions=pos[keep], **args)
    fitted = crlb(sc.sites, plots, plots.truth_id, **args)
    assert true.sigma[cdg, 3] > 0
    ratio = fitted.sigma[cdg] / true.sigma[cdg]
    assert np.all(np.abs(ratio - 1.0) < 0.1), ratio


def test_fitted_tracks_bound_leaves_out_plots_of_another_aircraft():
    """Tracker labels put a primary radar's plot on the wrong aircraft now and then (on the
    four-primary network12 layout 0.36 % of the plots, all on the primaries). At tracks
    fitted to the plots, such plots bend the track and its spurious velocities made the
    time-offset bound of every radar on it optimistic (N_C 0.27 ms, S_E 0.27, N_E 0.58
    against 1.32, 1.89, 1.48 without those plots); the estimators reject them as outliers
    (chi^2 tail 1e-6), and so does the bound now. Here: 12 C_PSR plots of one aircraft of
    small.yaml labelled as another seen at the same time."""
    from radar_bias.estimators.base import centroid_frame
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate
    sc = simulate(load_scenario("config/scenarios/small.yaml"), seed=7)
    frame = centroid_frame(sc.sites)
    p = sc.plots
    psr = [s.radar_id for s in sc.sites].index("C_PSR")
    label = np.asarray(p.truth_id, np.int64)
    seen = np.unique(label[(p.radar == psr) & (label >= 0)])
    # the pair (a, b) of C_PSR aircraft with the most C_PSR plots of b inside a's time span
    span = {a: (p.time_s[label == a].min() + 60.0, p.time_s[label == a].max() - 60.0) for a in seen}

    def inside(a, b):
        return (label == b) & (p.radar == psr) & (p.time_s > span[a][0]) & (p.time_s < span[a][1])
    a, b = max(((a, b) for a in seen for b in seen if a != b), key=lambda ab: inside(*ab).sum())
    rows = np.flatnonzero(inside(a, b))[:12]
    assert rows.size == 12
    swapped, clean = label.copy(), label.copy()
    swapped[rows], clean[rows] = a, -1
    args = dict(frame=frame, biases=sc.true_biases)
    want = crlb(sc.sites, p, clean, **args).sigma
    got = crlb(sc.sites, p, swapped, **args).sigma
    kept = crlb(sc.sites, p, swapped, outlier_probability=None, **args).sigma
    assert np.all(want[:, 3] > 0)
    assert np.all(np.abs(got / want - 1.0) < 0.02), got / want
    # with the swapped plots kept, the time-offset bounds come out ~20 % too small
    assert np.all(kept[:, 3] / want[:, 3] < 0.9), kept / want
