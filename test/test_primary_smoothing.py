"""Smoothing of primary-radar tracks (no altitude) where the height is ambiguous: an aircraft
passing over the antenna is smoothed without divergence and with a covariance that covers
the truth; a primary plot takes its aircraft's altitude from a secondary radar; the pieces
(height prior, height envelope, arc direction, iterated update, altitude borrowing)
against their definitions."""
import numpy as np
from scipy.stats import chi2, truncnorm

from _tracking_fixture import plots_from_paths, primary_site, straight
from radar_bias.tracking.chain import TrackedData, TrackingConfig
from radar_bias.model.geodesy import wrap_angle
from radar_bias.model.types import PlotTable, RadarSite
from radar_bias.tracking.smoothing import MAX_CLIMB_MPS, borrowed_altitude, pinned_height, smooth_tracks
from radar_bias.tracking.ekf import (FilterParams, RadarMeasurementModel, height_arc_direction,
                                      innovation, truncated_height_prior, update, update_iterated)

CONE_OF_SILENCE_RAD = np.radians(45.0)     # a radar sees nothing above this elevation


def _overflight(seed, height_m=10000.0, miss_m=4000.0, speed=230.0, t_end=600.0):
    """A primary radar and one aircraft flying straight at ``height_m``, passing ``miss_m``
    from the antenna (horizontally) at t = t_end / 2; plots above the cone of silence are
    not detected (the track has a gap there). Returns (site, path, plots)."""
    site = primary_site()
    # path in the antenna's ENU frame; its height above the antenna ~ height_m - site height
    p0 = np.array([miss_m, -speed * t_end / 2.0, height_m - site.height_m])
    path = straight(p0, [0.0, speed, 0.0])
    plots = plots_from_paths(site, [path], t_end, np.random.default_rng(seed))
    enu = path(plots.time_s)
    elevation = np.arctan2(enu[:, 2], np.hypot(enu[:, 0], enu[:, 1]))
    return site, path, plots.select(elevation <= CONE_OF_SILENCE_RAD)


def _one_track(sites, plots):
    n = len(plots)
    frame = sites[0].geometry().frame
    return TrackedData(list(sites), plots, np.zeros(n, np.int64), np.zeros(n, np.int64), frame)


def _nees(e, cov):
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e)


def test_overflight_of_primary_radar_is_smoothed_without_divergence():
    site, path, plots = _overflight(seed=4)
    assert np.max(np.diff(plots.time_s)) > 3 * site.scan_period_s       # the cone-of-silence gap
    cfg = TrackingConfig()
    sm = smooth_tracks(_one_track([site], plots), cfg)
    true = path(sm.time_s)                            # noise-free, no bias in this test
    r_true = np.linalg.norm(true, axis=1)
    az_true = np.mod(np.arctan2(true[:, 0], true[:, 1]), 2 * np.pi)
    # (1) the smoothed point stays on its plots' (range, azimuth) arc: within 5 plot sigmas
    #     (a smoother averages plot noise; it never adds error of the plots' own kind)
    assert np.max(np.abs(sm.range_m - r_true)) <= 5 * site.range_sigma_m
    assert np.max(np.abs(wrap_angle(sm.azimuth_rad - az_true))) <= 5 * site.azimuth_sigma_rad
    # (2) physical bound: two points of one range sphere above the ground, apart by at most
    #     the chord of a quarter circle (+ the plots' noise)
    e = sm.enu - true
    dist = np.linalg.norm(e, axis=1)
    noise = 5 * np.hypot(site.range_sigma_m, r_true * site.azimuth_sigma_rad)
    assert np.all(dist <= np.sqrt(2.0) * r_true + noise)
    # (3) consistent: no row outside the chi-square(3) quantile that n rows exceed with
    #     probability 1e-3 (union bound), and no row more than 4 of its own sigmas away in
    #     any direction (largest eigenvalue)
    n = len(sm)
    nees = _nees(e, sm.cov)
    assert nees.max() <= chi2.isf(1e-3 / n, 3), nees.max()
    sigma_max = np.sqrt(np.linalg.eigvalsh(sm.cov)[:, -1])
    assert np.all(dist <= 4 * sigma_max + noise)
    # (4) the ambiguity is in the covariance, not hidden: near the antenna (elevation > 30 deg)
    #     the horizontal sigma is ten times the plots' own noise (a height error dh moves
    #     the ground position by ~ tan(el) dh, and dh is kilometres)
    el = np.arcsin(true[:, 2] / r_true)
    near = el > np.radians(30.0)
    assert near.sum() >= 3
    horiz_sigma = np.sqrt(sm.cov[:, 0, 0] + sm.cov[:, 1, 1])
    plot_sigma = np.hypot(site.range_sigma_m, r_true * site.azimuth_sigma_rad)
    assert np.all(horiz_sigma[near] > 10 * plot_sigma[near])


def test_low_overflight_close_to_the_antenna():
    """The paris-adsb case that diverged (rows 270 km off): 2.2 km up, passing 2 km from
    the antenna, plots through the cone of silence."""
    site, path, plots = _overflight(seed=7, height_m=2200.0, miss_m=2000.0, speed=150.0, t_end=500.0)
    sm = smooth_tracks(_one_track([site], plots), TrackingConfig())
    true = path(sm.time_s)
    r_true = np.linalg.norm(true, axis=1)
    assert np.max(np.abs(sm.range_m - r_true)) <= 5 * site.range_sigma_m
    nees = _nees(sm.enu - true, sm.cov)
    assert nees.max() <= chi2.isf(1e-3 / len(sm), 3), nees.max()


def _two_radar_case(seed):
    """The overflight aircraft also seen by a secondary radar 60 km west (with altitude)."""
    prim, path, plots_p = _overflight(seed)
    sec = RadarSite("S", 47.0, 2.5 - 0.8, 150.0, 40.0, float(np.radians(0.06)), 4.0, True)
    rot, trans = prim.geometry().frame.transform_to(sec.geometry().frame)
    path_s = lambda t: path(t) @ rot.T + trans
    rng = np.random.default_rng(seed + 100)
    plots_s = plots_from_paths(sec, [path_s], 600.0, rng, with_altitude=True)
    plots_s = plots_s.with_columns(radar=np.ones(len(plots_s), np.int16))
    plots = PlotTable.concat([plots_p, plots_s])
    n_p = len(plots_p)
    track = np.r_[np.zeros(n_p, np.int64), np.ones(len(plots_s), np.int64)]
    data = TrackedData([prim, sec], plots, track, np.zeros(len(plots), np.int64), prim.geometry().frame)
    return prim, sec, path, data


def test_primary_takes_its_aircrafts_altitude_from_a_secondary():
    prim, sec, path, data = _two_radar_case(seed=5)
    cfg = TrackingConfig()
    sm = smooth_tracks(data, cfg)
    rows = np.flatnonzero(sm.radar == 0)
    true = path(sm.time_s[rows])
    # heights come from the secondary's reports: within 5 x the altitude sigma
    assert np.max(np.abs(sm.enu[rows, 2] - true[:, 2])) <= 5 * cfg.altitude_sigma_m + 1.0
    # with the height known the horizontal error is plot noise again, also over the antenna
    r_true = np.linalg.norm(true, axis=1)
    noise = np.hypot(prim.range_sigma_m, r_true * prim.azimuth_sigma_rad)
    horiz = np.hypot(*(sm.enu[rows, :2] - true[:, :2]).T)
    el = np.arcsin(true[:, 2] / r_true)
    # ground error ~ range error / cos(el) + height error x tan(el)
    bound = 5 * (noise / np.cos(el) + cfg.altitude_sigma_m * np.tan(el))
    assert np.all(horiz <= bound)
    nees = _nees(sm.enu[rows] - true, sm.cov[rows])
    assert nees.max() <= chi2.isf(1e-3 / len(rows), 3), nees.max()


def test_borrowed_altitude_interpolates_within_its_gap_only():
    t = np.array([0.0, 4.0, 8.0, 100.0, 2.0, 6.0, 50.0, 2.0])
    alt = np.array([1000.0, 1040.0, 1080.0, 2000.0, np.nan, np.nan, np.nan, np.nan])
    radar = np.array([1, 1, 1, 1, 0, 0, 0, 0], np.int16)
    aircraft = np.array([3, 3, 3, 3, 3, 3, 3, 4])
    plots = PlotTable.from_arrays(radar, t, np.full(8, 5e4), np.zeros(8), alt)
    sites = [primary_site(), RadarSite("S", 47.0, 2.0, 100.0, 40.0, 1e-3, 4.0, True)]
    data = TrackedData(sites, plots, np.array([1, 1, 1, 1, 0, 0, 0, 2]), aircraft, sites[0].geometry().frame)
    cfg = TrackingConfig()
    h, sig = borrowed_altitude(data, cfg)
    np.testing.assert_allclose(h[:4], alt[:4])
    np.testing.assert_allclose(h[4:6], [1020.0, 1060.0])          # linear between the bracketing reports
    np.testing.assert_allclose(sig[4:6], np.hypot(cfg.altitude_sigma_m, 10.0 * cfg.max_time_offset_s))
    assert np.isnan(h[6])          # its bracket (8 s .. 100 s) is longer than 3 scans
    assert np.isnan(h[7])          # another aircraft has no altitude


def test_truncated_height_prior_matches_scipy():
    p = FilterParams()
    lo = np.array([0.0, 0.0, 0.0, 2000.0, 0.0])
    hi = np.array([300.0, 3000.0, 12000.0, 2600.0, 4e5])
    mean, var = truncated_height_prior(lo, hi, p)
    mu, s = p.assumed_altitude_m, p.assumed_altitude_sigma_m
    a, b = (lo - mu) / s, (hi - mu) / s
    np.testing.assert_allclose(mean, truncnorm.mean(a, b, mu, s), rtol=1e-6)
    np.testing.assert_allclose(var, truncnorm.var(a, b, mu, s), rtol=1e-5)


def test_pinned_height_envelope_is_the_brute_force_bound():
    rng = np.random.default_rng(2)
    p = FilterParams()
    length = np.array([30, 20])
    start = np.array([0, 30])
    t = np.concatenate([np.sort(rng.uniform(0, 300, k)) for k in length])
    r = rng.uniform(2e3, 4e4, 50)
    alt = np.full(50, np.nan)
    alt[35] = 3000.0                       # one known altitude in the second track
    site_h = 100.0
    mean, var = pinned_height(t, r, alt, site_h, p, start, length)
    v = MAX_CLIMB_MPS
    for s0, n in zip(start, length):
        sl = slice(s0, s0 + n)
        tt, rr, aa = t[sl], r[sl], alt[sl]
        dt = np.abs(tt[:, None] - tt[None, :])
        upper = np.min(site_h + rr[None, :] + v * dt, axis=1)
        lower = np.zeros(n)
        known = np.isfinite(aa)
        if known.any():
            upper = np.minimum(upper, np.min(aa[known][None, :] + v * dt[:, known], axis=1))
            lower = np.maximum(lower, np.max(aa[known][None, :] - v * dt[:, known], axis=1))
        lower = np.minimum(lower, upper - 1.0)          # the beam wins where they cross
        m_ref, v_ref = truncated_height_prior(lower, upper, p)
        np.testing.assert_allclose(mean[sl], m_ref, rtol=1e-9)
        np.testing.assert_allclose(var[sl], v_ref, rtol=1e-9)


def test_height_arc_direction_is_the_derivative_along_the_arc():
    site = primary_site()
    frame = RadarSite("X", 47.3, 2.9, 0.0, 1.0, 1e-3, 4.0, True).geometry().frame
    m = RadarMeasurementModel(site, frame, FilterParams())
    geo = site.geometry()
    r = np.array([3e3, 2e4, 1.5e5]); az = np.array([0.3, 2.0, 4.0]); h = np.array([2000.0, 9000.0, 10000.0])
    pos = frame.ecef_to_enu(geo.plot_to_ecef(r, az, h))
    j = height_arc_direction(pos, m.rot, m.trans, frame)
    eps = 0.5
    num = (frame.ecef_to_enu(geo.plot_to_ecef(r, az, h + eps)) - frame.ecef_to_enu(geo.plot_to_ecef(r, az, h - eps))) / (2 * eps)
    np.testing.assert_allclose(j, num, rtol=1e-6, atol=1e-8)


def test_iterated_update_reaches_the_posterior_mode():
    """Near the antenna with a wide prior the plain EKF update is off the posterior mode;
    the iterated one is at it: the gradient of
        J(x) = (x - x-)' P-^-1 (x - x-) + nu(x)' R^-1 nu(x)
    vanishes (relative to its size at the EKF answer)."""
    site = primary_site()
    frame = site.geometry().frame
    m = RadarMeasurementModel(site, frame, FilterParams())
    truth = np.array([[1500.0, 2500.0, 2300.0]])
    z_true, _ = m.predict_measurement(truth)
    x = np.zeros((1, 6)); x[0, :3] = truth[0] + [1500.0, -1200.0, 1800.0]
    p = np.diag([2e6, 2e6, 3e6, 1e4, 1e4, 400.0])[None]
    r_cov = np.diag([40.0 ** 2, np.radians(0.06) ** 2, 500.0 ** 2])[None]

    def grad(xx):
        zp, h = m.predict_measurement(xx[:, :3])
        nu = innovation(z_true, zp)
        pinv = np.linalg.inv(p[0, :3, :3])
        return 2 * pinv @ (xx[0, :3] - x[0, :3]) - 2 * h[0, :, :3].T @ np.linalg.inv(r_cov[0]) @ nu[0]

    zp, h = m.predict_measurement(x[:, :3])
    x_ekf, _, _ = update(x, p, innovation(z_true, zp), h, r_cov)
    x_it, p_it, _ = update_iterated(x, p, z_true, r_cov, m.predict_measurement, iterations=20, tol_m=1e-6)
    g_ekf, g_it = np.linalg.norm(grad(x_ekf)), np.linalg.norm(grad(x_it))
    assert g_it <= 1e-6 * g_ekf, (g_ekf, g_it)
    assert np.all(np.linalg.eigvalsh(p_it[0]) > 0)
