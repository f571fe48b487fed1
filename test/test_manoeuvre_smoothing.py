"""Manoeuvre-capable smoothing (two-pass NIS-driven q + RTS) against the plain CV smoother,
and the trig-free height used by the filter."""
import numpy as np

from _tracking_fixture import plots_from_paths, turning
from radar_bias.tracking.chain import TrackedData, TrackingConfig
from radar_bias.model.geodesy import LocalFrame, ecef_to_geodetic
from radar_bias.model.types import RadarSite
from radar_bias.tracking.smoothing import manoeuvre_q_schedule, smooth_tracks
from radar_bias.tracking.ekf import height_and_normal


def _turn_track(seed):
    site = RadarSite("S", 47.0, 2.5, 100.0, 40.0, float(np.radians(0.06)), 4.0, True)
    # straight, a 180 deg turn at 3 deg/s (1.2 g at 230 m/s) from 200 s to 260 s, straight
    path = turning(np.array([-30e3, 60e3, 0.0]), 230.0, np.radians(90.0), np.radians(3.0), 200.0, 260.0, 8000.0)
    plots = plots_from_paths(site, [path], 500.0, np.random.default_rng(seed), with_altitude=True)
    frame = site.geometry().frame
    n = len(plots)
    data = TrackedData([site], plots, np.zeros(n, np.int64), np.zeros(n, np.int64), frame)
    return site, path, plots, data


def test_turn_smoothed_with_manoeuvre_model_beats_cv():
    site, path, plots, data = _turn_track(3)
    true = path(plots.time_s)
    r_true = np.linalg.norm(true, axis=1)
    raw_sigma = np.sqrt(site.range_sigma_m ** 2 + (r_true * site.azimuth_sigma_rad) ** 2)
    turn = (plots.time_s > 190) & (plots.time_s < 280)
    err = {}
    for name, cfg in (("cv", TrackingConfig(model="cv", smoother="filter")),
                      ("manoeuvre", TrackingConfig())):
        sm = smooth_tracks(data, cfg)
        e = np.linalg.norm(sm.enu[:, :2] - true[sm.plot_index, :2], axis=1)
        err[name] = (np.sqrt(np.mean(e[turn[sm.plot_index]] ** 2)), np.sqrt(np.mean(e ** 2)))
    raw_rms = np.sqrt(np.mean(raw_sigma[turn] ** 2))
    n_turn = int(turn.sum())
    # RMS over n samples has relative standard error ~ 1/sqrt(2 n); errors of a smoother are
    # correlated over a few scans: count n / 4 independent samples
    rel_se = 1.0 / np.sqrt(2.0 * n_turn / 4.0)
    # the manoeuvre smoother still removes noise in the turn (below the raw plot error) ...
    assert err["manoeuvre"][0] <= raw_rms * (1.0 + 3.0 * rel_se), (err, raw_rms)
    # ... where the CV smoother, lagging the turn, is clearly worse
    assert err["cv"][0] >= err["manoeuvre"][0] * (1.0 + 4.0 * rel_se), (err, raw_rms)
    # and over the whole track (mostly straight) it is at least as good as CV within the noise
    n_all = len(plots)
    assert err["manoeuvre"][1] <= err["cv"][1] * (1.0 + 3.0 / np.sqrt(2.0 * n_all / 4.0)), err


def test_q_schedule_is_one_without_manoeuvre_and_windows_stay_in_track():
    rng = np.random.default_rng(0)
    nis = rng.chisquare(3, 400)
    start, length = np.array([0, 250]), np.array([250, 150])
    q = manoeuvre_q_schedule(nis, start, length, 4, 30.0)
    # mean of 9 chi2(3)/3 has sigma sqrt(2/27): above 1 + 4 sigma essentially never
    assert np.all(q <= (1 + 4 * np.sqrt(2 / 27)) ** 2)
    nis2 = nis.copy()
    nis2[249] = 3000.0                           # last row of track 0
    q2 = manoeuvre_q_schedule(nis2, start, length, 4, 30.0)
    assert q2[245:250].min() > 10
    np.testing.assert_allclose(q2[250:], q[250:], rtol=1e-9)


def test_fast_height_matches_geodesy():
    frame = LocalFrame.from_degrees(47.0, 2.5, 0.0)
    rng = np.random.default_rng(1)
    enu = np.column_stack([rng.uniform(-4e5, 4e5, 500), rng.uniform(-4e5, 4e5, 500), rng.uniform(-500, 15000, 500)])
    ecef = frame.enu_to_ecef(enu)
    h, normal = height_and_normal(ecef)
    lat, lon, h_ref = ecef_to_geodetic(ecef)
    np.testing.assert_allclose(h, h_ref, atol=1e-3)
    ref = np.column_stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])
    np.testing.assert_allclose(normal, ref, atol=1e-9)


def test_fused_forward_passes_equal_the_two_sequential_passes():
    """The manoeuvre smoother runs its CV pass and its scheduled-q pass in one loop (the
    second lagging by half_window + 1 rows); the result equals running them one after the
    other, on tracks of two radars of different lengths, a turn included."""
    from dataclasses import replace

    from _tracking_fixture import small_sim
    from radar_bias.tracking.chain import track_plots
    from radar_bias.tracking.smoothing import _forward, _forward_manoeuvre
    from radar_bias.tracking.ekf import MultiRadarModel

    sim = small_sim(3)
    ref = track_plots(sim.sites, sim.plots.select(np.argsort(sim.plots.time_s, kind="stable")))
    cfg = TrackingConfig()
    params = cfg.filter_params()
    cv = replace(params, model="cv")
    conf = np.flatnonzero(ref.track_id >= 0)
    p = ref.plots
    order = conf[np.lexsort((p.time_s[conf], ref.track_id[conf]))]
    tid, radar, t = ref.track_id[order], p.radar[order].astype(np.int64), p.time_s[order]
    multi = MultiRadarModel(sim.sites, ref.frame, params)
    z, r_cov = multi.measurement(p.range_m[order], p.azimuth_rad[order], p.altitude_m[order], radar)
    start = np.flatnonzero(np.r_[True, tid[1:] != tid[:-1]])
    length = np.diff(np.r_[start, len(order)])
    assert len(start) > 5 and length.min() < length.max() and len(np.unique(radar)) > 1
    hw = cfg.smoother_half_window
    *_, nis = _forward(multi, cv, t, z, r_cov, start, length, radar)
    q_rows = manoeuvre_q_schedule(nis, start, length, hw, params.q_scale_max)
    want = _forward(multi, cv, t, z, r_cov, start, length, radar, q_rows)[:4]
    got = _forward_manoeuvre(multi, cv, t, z, r_cov, start, length, radar, hw, params.q_scale_max)
    for w, g in zip(want, got):
        np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-6)
