"""Geometric (time-free) estimator on small.yaml (fixed seeds); tolerances as in
test_least_squares (K sigma from the estimator's information, sigma bounded by the
radar's own plot-averaging noise)."""
import copy

import numpy as np
import pytest
from scipy.spatial import cKDTree

from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate
from radar_bias.estimators import ESTIMATORS, EstimatorInput, make_estimator
from radar_bias.estimators.geometric import (make_figure, nearest_segments, plot_block_normal_equations,
                                             polyline_share, smooth_figure, solve_2x2_min_norm)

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


# --------------------------------------------------------------------------- curved tracks (issue 5)

def _circle_figure(radius, n, step_rad, cov, max_segment_m=8000.0):
    th = np.arange(n) * step_rad
    xy = np.c_[radius * np.cos(th), radius * np.sin(th)]
    return make_figure(xy, np.zeros(n, int), np.zeros((n, 2, 3)), np.tile(cov, (n, 1, 1)),
                       max_segment_m), th


def test_segment_curvature_of_a_circle():
    """A counter-clockwise circle of radius R: kappa = +1/R (towards the left normal);
    clockwise: -1/R (chord angles over midpoint paths: exact to O(step^2))."""
    from radar_bias.estimators.geometric import segment_curvature
    fig, _ = _circle_figure(3000.0, 30, 0.05, np.eye(2))
    k = segment_curvature(fig)[:-1]
    assert np.allclose(k, 1 / 3000.0, rtol=2e-3)
    fig.xy[:, 1] *= -1
    assert np.allclose(segment_curvature(fig)[:-1], -1 / 3000.0, rtol=2e-3)


def test_curvature_bias_against_monte_carlo():
    """Points scattered isotropically (sigma) around a circular track, compared with the
    chords of a noise-free polyline: the mean signed distance equals curvature_bias
    (sigma^2 kappa / 2 outside, chord u(1-u) L^2 kappa / 2 inside) within 4 standard
    errors; the uncorrected distance does not."""
    from radar_bias.estimators.geometric import curvature_bias
    radius, sigma, step = 2500.0, 150.0, 0.25          # ~600 m chords, a tight turn
    fig, th = _circle_figure(radius, 26, step, np.zeros((2, 2)), max_segment_m=1e4)
    rng = np.random.default_rng(3)
    n = 200_000
    ang = rng.uniform(th[2], th[-3], n)
    pts = np.c_[radius * np.cos(ang), radius * np.sin(ang)] + sigma * rng.normal(size=(n, 2))
    tree = cKDTree(np.c_[fig.xy, np.zeros(len(fig.xy))])
    c = nearest_segments(pts, np.zeros(n, int), fig, tree, 1e7)
    ok = c["ok"]
    cov = np.tile(sigma ** 2 * np.eye(2), (n, 1, 1))
    expected = curvature_bias(fig, c["s"], c["u"], c["n"], cov)
    se = c["d"][ok].std() / np.sqrt(ok.sum())
    assert abs(np.mean(c["d"][ok] - expected[ok])) <= 4 * se, (np.mean(c["d"][ok] - expected[ok]), se)
    assert abs(np.mean(c["d"][ok])) > 10 * se          # the effect is real at this size


def test_smooth_figure_keeps_turns_and_reduces_noise():
    """Local quadratic fit over 7 vertices: a circle is kept to second order (error
    << the vertex noise), and on a straight track the centre vertex's variance is the
    Savitzky-Golay factor 1/3 of the raw one (checked against the sample variance within
    its 99.9% chi-square band)."""
    from scipy.stats import chi2
    from radar_bias.estimators.geometric import smooth_figure
    fig, _ = _circle_figure(3000.0, 40, 0.04, np.eye(2))
    sm = smooth_figure(fig, 3)
    assert np.max(np.abs(np.hypot(*sm.xy.T) - 3000.0)) < 0.05
    rng = np.random.default_rng(5)
    n_tracks, n_v, sigma = 4000, 7, 100.0
    x = np.tile(np.arange(n_v) * 800.0, n_tracks)
    y = sigma * rng.normal(size=x.size)
    air = np.repeat(np.arange(n_tracks), n_v)
    straight = make_figure(np.c_[x, y], air, np.zeros((x.size, 2, 3)),
                           np.tile(sigma ** 2 * np.eye(2), (x.size, 1, 1)), 8000.0)
    out = smooth_figure(straight, 3)
    centre = out.xy[3::n_v, 1]
    # the chord parameter is itself noisy (100 m on 800 m): the weights vary a little
    assert abs(np.mean(out.cov[3::n_v, 1, 1]) / (sigma ** 2 / 3) - 1) < 0.01
    assert np.allclose(out.cov[3::n_v, 1, 1], sigma ** 2 / 3, rtol=0.1)
    dof = n_tracks
    ratio = np.sum(centre ** 2) / (sigma ** 2 / 3)
    assert chi2.ppf(0.0005, dof) <= ratio <= chi2.ppf(0.9995, dof)


@pytest.fixture(scope="module")
def paris_adsb():
    """paris-adsb.yaml seed 0 (real terminal-area traffic, many turns), its plots without
    range/azimuth noise (``clean``: biased, noise-free) and the CRLB of the noisy plots."""
    from dataclasses import replace
    from radar_bias.evaluation.bound import crlb
    scn = simulate(load_scenario(SCENARIOS / "paris-adsb.yaml"), seed=0)
    p = scn.plots
    rng, az = p.range_m.copy(), p.azimuth_rad.copy()
    for i, site in enumerate(scn.sites):
        sel = np.flatnonzero((p.radar == i) & (p.truth_id >= 0))
        r, a, _ = site.geometry().ecef_to_polar(scn.true_ecef[sel])
        b = scn.true_biases[i]
        rng[sel] = (1 + b.range_gain) * r + b.range_offset_m
        az[sel] = np.mod(a + b.azimuth_offset_rad, 2 * np.pi)
    clean = replace(p, range_m=rng, azimuth_rad=az)
    bound = crlb(scn.sites, p, p.truth_id, frame=scn.frame,
                 positions=scn.frame.ecef_to_enu(scn.true_ecef), biases=scn.true_biases,
                 estimate_gain=True, estimate_time=True)
    return scn, clean, bound


def test_noise_free_turning_traffic_is_unbiased(paris_adsb):
    """paris-adsb.yaml with noise-free plots: the model error of the method (chords,
    curvature, linearisation) is below half a Cramer-Rao sigma of the real, noisy data, for
    every radar and estimated parameter. Without the curvature correction the chords alone
    put PAR_SW's range offset 1.3 sigma off."""
    scn, clean, bound = paris_adsb
    est = make_estimator("geometric")
    res = est.estimate(EstimatorInput(scn.sites, clean, clean.truth_id, scn.frame))
    for i, (b, t) in enumerate(zip(res.biases, scn.true_biases)):
        assert b.valid
        for j in est.config.estimated_parameters:
            z = (b.vector()[j] - t.vector()[j]) / bound.sigma[i, j]
            assert abs(z) <= 0.5, (b.radar_id, j, z)


def _pair_solution(est, scn, plots, ra, rb):
    """Radar a's estimated parameters from the rows and distances of pair (a, b) alone,
    linearised at the true biases: (sum w r r^T)^-1 sum w r d over a's columns (b's fixed
    at the truth), i.e. what the pair pulls a's biases away from the truth by."""
    from radar_bias.estimators.altitude import nuisance_count
    from radar_bias.estimators.base import SiteFrames, plots_to_enu
    from radar_bias.estimators.least_squares import placement_altitudes, placement_heights
    cfg = est.config
    data = EstimatorInput(scn.sites, plots, plots.truth_id, scn.frame)
    geo = SiteFrames(scn.sites, scn.frame)
    vtab, v_air, _ = est._vertex_table(data, geo)
    z_pts = placement_altitudes(plots, data.aircraft_id, geo.reports_altitude)
    z_vtx = placement_altitudes(plots, data.aircraft_id, geo.reports_altitude,
                                query=(vtab.radar, vtab.time_s, v_air, vtab.altitude_m))
    n_alt = nuisance_count(cfg.altitude_model, bool(np.any(np.isfinite(z_pts))))
    ests = cfg.estimated_parameters
    b = np.zeros((len(scn.sites), 4))
    b[:, ests] = np.array([t.vector() for t in scn.true_biases])[:, ests]
    h_pts, dnu_pts = placement_heights(z_pts, np.zeros(n_alt), cfg.default_height_m)
    h_vtx, dnu_vtx = placement_heights(z_vtx, np.zeros(n_alt), cfg.default_height_m)
    no_alt = dict(altitude_m=np.full(len(plots), np.nan))
    p_pts = plots_to_enu(scn.sites, plots.with_columns(**no_alt), scn.frame, b, h_pts)[0]
    p_vtx = plots_to_enu(scn.sites, vtab.with_columns(altitude_m=np.full(len(vtab), np.nan)),
                         scn.frame, b, h_vtx)[0]
    rows, w, d = est._pair(ra, rb, plots, data.aircraft_id, p_pts, vtab, v_air, p_vtx, b, geo,
                           ests, icp_iterations=5, first_pass=True, dnu=(dnu_pts, dnu_vtx))[:3]
    n_e = len(ests)
    h = np.einsum("n,ni,nj->ij", w, rows[:, :n_e], rows[:, :n_e])
    return np.linalg.solve(h, np.einsum("n,ni,n->i", w, rows[:, :n_e], d))


def test_sampling_radar_noise_does_not_bias_the_rows(paris_adsb):
    """Errors in variables (issue 12). Only the sampling radar PAR_SW noisy (its own range
    and azimuth sigmas), PAR_N's polylines noise-free: the mean over noise draws of PAR_SW's
    parameters from the pair (PAR_SW, PAR_N), less the noise-free value, is the bias the
    noise alone causes. Antithetic draws (e and -e) cancel every odd order of the noise, so
    two pairs of draws measure it to about 0.1 Cramer-Rao sigma (their spread). Rows taken
    at the noisy plots (``fused_rows`` off, the old method) put PAR_SW's range offset about
    -0.4 and its gain +0.6 sigma off; at the fused cross-track position both stay within
    0.3 sigma (three Monte-Carlo standard errors)."""
    from dataclasses import replace
    scn, clean, bound = paris_adsb
    ids = [s.radar_id for s in scn.sites]
    sw, north = ids.index("PAR_SW"), ids.index("PAR_N")
    sel = np.flatnonzero((clean.radar == sw) & (clean.truth_id >= 0))
    site = scn.sites[sw]
    sigma = bound.sigma[sw, :3]

    def noise_bias(params):
        est = make_estimator("geometric", params)
        base = _pair_solution(est, scn, clean, sw, north)
        out = []
        for seed in (1, 2):
            g = np.random.default_rng(seed)
            e_r = g.normal(0.0, site.range_sigma_m, sel.size)
            e_a = g.normal(0.0, site.azimuth_sigma_rad, sel.size)
            sols = []
            for sign in (1.0, -1.0):
                rng, az = clean.range_m.copy(), clean.azimuth_rad.copy()
                rng[sel] += sign * e_r
                az[sel] = np.mod(az[sel] + sign * e_a, 2 * np.pi)
                sols.append(_pair_solution(est, scn, replace(clean, range_m=rng, azimuth_rad=az),
                                           sw, north))
            out.append((0.5 * (sols[0] + sols[1]) - base) / sigma)
        return np.mean(out, axis=0)

    old = noise_bias({"fused_rows": False})
    assert old[0] < -0.3 and old[1] > 0.45, old          # the effect is real at this size
    new = noise_bias({})
    assert np.all(np.abs(new[:2]) <= 0.3), new
    assert abs(new[2]) <= 0.3, new


def test_polyline_share_recovers_range_gain_information(paris_adsb):
    """Issue 12: paris-adsb.yaml seed 0 (noisy plots). Weighted with the smoothed vertex
    variance, the rows of PAR_E_PSR (5 s) and PAR_SW (8 s) against PAR_N's (4 s)
    polylines count PAR_N's noise as if independent from foot to foot; the cluster
    sandwich then raises the gains' sigmas (PAR_N 2.70, PAR_E_PSR 2.52 Cramer-Rao sigmas).
    Weighted by the polyline's share over the track (``polyline_share``) the weights follow
    the true residual covariance and the published gain sigmas fall to 2.56 and 2.36;
    required: at least 0.08 Cramer-Rao sigma less each, PAR_SW's (2.17 -> 2.18) within
    0.05, and every error within 4 published sigmas."""
    scn, _, bound = paris_adsb
    data = EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame)
    truth = np.array([t.vector() for t in scn.true_biases])

    def gain_sigmas(params):
        res = make_estimator("geometric", params).estimate(data)
        out = {}
        for i, b in enumerate(res.biases):
            assert b.valid
            sig = np.sqrt(np.diag(np.asarray(b.covariance).reshape(4, 4))[:3])
            assert np.all(np.abs(b.vector()[:3] - truth[i, :3]) <= 4.0 * sig), b.radar_id
            out[b.radar_id] = sig[1] / bound.sigma[i, 1]
        return out
    old = gain_sigmas({"effective_polyline_variance": False})
    new = gain_sigmas({})
    for rid in ("PAR_N", "PAR_E_PSR"):
        assert new[rid] <= old[rid] - 0.08, (rid, old, new)
    assert new["PAR_SW"] <= old["PAR_SW"] + 0.05, (old, new)


def test_polyline_share_is_the_feet_error_over_the_track():
    """Smoothed vertices share their raw vertices' noise, so the feet q of sample points
    spaced closer than the smoothing window carry correlated errors: over a straight
    track, the variance of the feet's summed cross-track error, per sample point, is
    sigma_b^2 / rho (rho vertices per sample point, ``polyline_share``), here 2.5 times the
    smoothed vertex variance the rows used to be weighted with. 300 noise draws estimate
    the variance to 8 % (sqrt(2/300)); the tolerance is 4 of those."""
    g = np.random.default_rng(3)
    n_b, sig = 400, 50.0
    xb = np.arange(n_b) * 1000.0
    xa = np.arange(20000.0, 380000.0, 1250.0)
    cov = np.tile(np.diag([sig ** 2, sig ** 2]), (n_b, 1, 1))

    def figure(yb):
        return smooth_figure(make_figure(np.c_[xb, yb], np.zeros(n_b, int), np.zeros((n_b, 2, 1)),
                                         cov, 8000.0), 3)
    sums = [np.interp(xa, f.xy[:, 0], f.xy[:, 1]).sum()
            for f in (figure(g.normal(0.0, sig, n_b)) for _ in range(300))]
    share = polyline_share(figure(np.zeros(n_b)), np.c_[xa, np.zeros_like(xa)], np.zeros(xa.size, int),
                           np.arange(xa.size), 8000.0)
    assert share == pytest.approx(0.8)
    per_point = np.var(sums) / xa.size
    assert per_point == pytest.approx(share * sig ** 2, rel=4 * np.sqrt(2 / 300))
    assert figure(np.zeros(n_b)).cov[200, 1, 1] < 0.5 * per_point


def test_plot_blocks_are_the_generalised_least_squares_of_shared_plots():
    """``plot_blocks``: rows of two pairs sharing sample plots, weighted jointly, give the
    normal equations of generalised least squares with the full covariance
    Cov(d_i, d_j) = n_i^T C_a n_j + delta_ij var_qi (dense check on random rows)."""
    g = np.random.default_rng(5)
    n_plots, n_glob = 7, 5
    cov = np.array([np.diag(g.uniform(1.0, 3.0, 2)) for _ in range(n_plots)])
    joint, dense = [], []
    for cols, plots in ((np.array([0, 1, 4]), np.arange(n_plots)),
                        (np.array([0, 2, 3]), np.arange(2, n_plots))):
        ang = g.uniform(0, 2 * np.pi, plots.size)
        blk = {"n": np.c_[np.cos(ang), np.sin(ang)], "cov_a": cov[plots],
               "var_q": g.uniform(0.5, 1.0, plots.size), "huber": g.uniform(0.5, 1.0, plots.size)}
        rows, d = g.normal(size=(plots.size, cols.size)), g.normal(size=plots.size)
        joint.append((cols, rows, d, plots, blk))
        full = np.zeros((plots.size, n_glob))
        full[:, cols] = rows
        dense += [dict(a=f, d=d_, plot=p_, n=n_, var_q=v_, h=h_) for f, d_, p_, n_, v_, h_ in
                  zip(full, d, plots, blk["n"], blk["var_q"], blk["huber"])]
    sigma = np.array([[r["n"] @ cov[r["plot"]] @ s["n"] if r["plot"] == s["plot"] else 0.0
                       for s in dense] for r in dense]) + np.diag([r["var_q"] for r in dense])
    root_h = np.sqrt([r["h"] for r in dense])
    w = root_h[:, None] * np.linalg.inv(sigma) * root_h[None, :]
    a, d = np.array([r["a"] for r in dense]), np.array([r["d"] for r in dense])
    air = np.zeros(n_plots, dtype=np.int64)
    info, grad, h_air, g_air = plot_block_normal_equations(joint, n_glob, air, 1, per_aircraft=True)
    assert np.allclose(info, a.T @ w @ a) and np.allclose(grad, a.T @ w @ d)
    assert np.allclose(h_air[0], info) and np.allclose(g_air[0], grad)


def test_numerical_failure_marks_radars_invalid(small, monkeypatch, caplog):
    """Guard at the entry: a failure inside leaves every radar invalid (zeros, finite),
    with the reason logged and in info['failure'], never an exception."""
    from radar_bias.estimators import geometric as gm

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("singular matrix")
    monkeypatch.setattr(gm, "combined_estimate", broken)
    res = _estimate(small)
    assert "singular" in res.info["failure"] and "numerical failure" in caplog.text
    for b in res.biases:
        assert not b.valid and np.all(b.vector() == 0) and np.all(np.isfinite(b.covariance))
