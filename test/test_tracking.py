"""Kalman filtering and smoothing: model matrices, Jacobians, batched code vs filterpy,
noise reduction without bias removal, common-grid resampling."""
import numpy as np
from filterpy.common import Q_continuous_white_noise

from _tracking_fixture import chain_order, small_sim, stripped
from radar_bias.tracking.chain import TrackingConfig, track_plots
from radar_bias.model.geodesy import LocalFrame
from radar_bias.tracking.smoothing import (borrowed_altitude, resample_common_grid, smooth_track_filterpy,
                                       smooth_tracks, smoothing_error)
from radar_bias.tracking.ekf import FilterParams, RadarMeasurementModel, cv_process_noise, cv_transition


def test_process_noise_matches_filterpy_white_noise_model():
    dt, q = 4.0, 2.5
    qq = cv_process_noise(np.array([dt]), q, q)[0]
    ref = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q)
    for i in range(3):
        np.testing.assert_allclose(qq[np.ix_([i, i + 3], [i, i + 3])], ref, rtol=1e-12)
    np.testing.assert_allclose(cv_transition(np.array([dt]))[0][:3, 3:], dt * np.eye(3))


def test_measurement_jacobian_matches_finite_differences():
    sim = small_sim(1)
    frame = LocalFrame.from_degrees(47.0, 2.5, 0.0)
    m = RadarMeasurementModel(sim.sites[1], frame, FilterParams())
    pos = np.array([[30e3, -50e3, 9000.0], [-80e3, 20e3, 11000.0]])
    _, h = m.predict_measurement(pos)
    eps = 1e-2
    for j in range(3):
        d = np.zeros(3); d[j] = eps
        zp, _ = m.predict_measurement(pos + d)
        zm, _ = m.predict_measurement(pos - d)
        num = (zp - zm) / (2 * eps)
        np.testing.assert_allclose(h[:, :, j], num, rtol=1e-5, atol=1e-10)


def test_batched_smoother_equals_filterpy_reference():
    sim = small_sim(1)
    cfg = TrackingConfig()
    data = track_plots(sim.sites, stripped(sim.plots), cfg)
    sm = smooth_tracks(data, cfg)
    alt, alt_sigma = borrowed_altitude(data, cfg)
    # one track of a secondary radar and, of the primary radar, its longest track and its
    # longest track with both borrowed and pinned heights
    p = data.plots
    tracks = []
    for radar in (0, 2):
        tids, counts = np.unique(sm.track_id[sm.radar == radar], return_counts=True)
        tracks.append(tids[np.argmax(counts)])
    prim = sm.radar == 2
    known = np.isfinite(alt[sm.plot_index])
    mixed = [t for t in np.unique(sm.track_id[prim])
             if known[sm.track_id == t].any() and not known[sm.track_id == t].all()]
    assert mixed
    tracks.append(max(mixed, key=lambda t: np.count_nonzero(sm.track_id == t)))
    for tid in tracks:
        rows = np.flatnonzero(sm.track_id == tid)
        pi = sm.plot_index[rows]
        radar = int(sm.radar[rows[0]])
        xs, ps = smooth_track_filterpy(sim.sites[radar], data.frame, p.time_s[pi], p.range_m[pi],
                                       p.azimuth_rad[pi], alt[pi], cfg, alt_sigma[pi])
        np.testing.assert_allclose(sm.enu[rows], xs[:, :3], rtol=0, atol=1e-6)
        np.testing.assert_allclose(sm.cov[rows], ps[:, :3, :3], rtol=1e-6, atol=1e-6)


def test_smoothing_halves_noise_and_keeps_bias():
    sim = small_sim(2)
    cfg = TrackingConfig()
    plots = stripped(sim.plots)
    data = track_plots(sim.sites, plots, cfg)
    sm = smooth_tracks(data, cfg)
    true_ecef = sim.true_ecef[chain_order(plots)]
    e = smoothing_error(sm, data.plots, true_ecef, sim.true_biases)
    assert e["ratio"] <= 0.5, e                       # the target
    # bias kept: smoothed range minus the unbiased true range averages to the range bias
    for k, site in enumerate(sim.sites):
        sel = np.flatnonzero((sm.radar == k) & np.all(np.isfinite(true_ecef[sm.plot_index]), axis=1))
        r_true, _, _ = site.geometry().ecef_to_polar(true_ecef[sm.plot_index[sel]])
        b = sim.true_biases[k]
        expect = b.range_offset_m + b.range_gain * r_true
        resid = sm.range_m[sel] - r_true - expect
        # errors are correlated within a track: count independent samples as tracks x 10
        n_eff = 10 * len(np.unique(sm.track_id[sel]))
        assert abs(resid.mean()) < 4 * site.range_sigma_m / np.sqrt(n_eff) + 1.0, (k, resid.mean())
        assert abs(b.range_offset_m) > 10 * site.range_sigma_m / np.sqrt(n_eff)


def test_common_grid_no_extrapolation_and_hermite_exact_on_straight_line():
    sim = small_sim(1)
    cfg = TrackingConfig()
    data = track_plots(sim.sites, sim.plots, cfg)
    sm = smooth_tracks(data, cfg)
    g = resample_common_grid(sm, 2.0, min_radars=2)
    assert len(g) > 0
    for tid in np.unique(g.track_id)[:50]:
        ts = sm.time_s[sm.track_id == tid]
        tg = g.time_s[g.track_id == tid]
        assert tg.min() >= ts.min() - 1e-9 and tg.max() <= ts.max() + 1e-9
    # every group has >= 2 radars, one aircraft and one time
    for grp in np.unique(g.group)[:200]:
        sel = g.group == grp
        assert len(np.unique(g.radar[sel])) >= 2
        assert len(np.unique(g.aircraft_id[sel])) == 1 and len(np.unique(g.time_s[sel])) == 1
    # Hermite interpolation reproduces a constant-velocity path exactly
    sm2 = type(sm)(**{**sm.__dict__})
    rows = np.flatnonzero(sm.track_id == sm.track_id[0])
    v = np.array([200.0, -50.0, 3.0])
    sm2.enu = sm.enu.copy(); sm2.vel = sm.vel.copy()
    sm2.enu[rows] = sm.enu[rows[0]] + (sm.time_s[rows] - sm.time_s[rows[0]])[:, None] * v
    sm2.vel[rows] = v
    g2 = resample_common_grid(sm2, 1.0)
    sel = g2.track_id == sm.track_id[0]
    expect = sm.enu[rows[0]] + (g2.time_s[sel] - sm.time_s[rows[0]])[:, None] * v
    np.testing.assert_allclose(g2.enu[sel], expect, atol=1e-6)
