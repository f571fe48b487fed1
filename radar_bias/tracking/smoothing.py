"""Fixed-interval smoothing of confirmed tracks, and resampling on a common time grid.

``smooth_tracks`` runs, for every confirmed track of ``TrackedData`` (one radar's plots
of one aircraft), the same EKF as the tracker (``tracking.py``: CV or adaptive-q CV, polar
measurements) forward over all the track's plots in the data's window, then the
Rauch-Tung-Striebel backward pass

    G_k  = Pf_k F_{k+1}' Pp_{k+1}^-1
    xs_k = xf_k + G_k (xs_{k+1} - xp_{k+1})
    Ps_k = Pf_k + G_k (Ps_{k+1} - Pp_{k+1}) G_k'

(Ps symmetrised at every step). The forward pass uses the iterated EKF update
(``tracking.update_iterated``): near the antenna r = |p| is far from linear over the
state's uncertainty.

Each track is smoothed with its own radar's plots only, with times as reported, so the
smoothed track keeps that radar's biases (range offset and gain, azimuth offset, time
offset): smoothing removes noise, not bias. The smoothed range/azimuth of a row is the
smoothed position seen from that row's radar.

Height of plots without altitude (primary radars). A primary radar does not see height,
and near its antenna the height decides the horizontal position (slant range ~ height).
1. Where the cross-radar association gives the plot's aircraft a reported altitude (any
   radar's plots of that aircraft around the plot's time), the plot takes it
   (``borrowed_altitude``): an altitude is the aircraft's, not a radar measurement, so no
   radar's range/azimuth bias comes with it.
2. Elsewhere the height is not estimated (the tracks' dynamics would make it "observable"
   through the straightness of the path, and on real, manoeuvring traffic that drove it to
   -26 km or +49 km and the ground position tens of km off). It is pinned to an honest
   prior, the truncated normal of ``tracking.truncated_height_prior`` between the bounds
   that the beam (h <= site height + r) and the track's known altitudes impose through a
   climb rate of at most ``MAX_CLIMB_MPS`` (``pinned_height``), and the prior's variance is
   added to the smoothed covariance along the arc of constant range and azimuth, to second
   order (``_consider_height``). The ambiguity then shows as a large covariance, never as
   a diverged state; the smoothed point stays on its plots' (range, azimuth).

Batched: the tracks of all radars are stepped together (step k of every track in one
numpy operation, each row with its own radar's measurement model), so the cost is a loop
over the longest track's length, not over plots or radars; batches bounded in plots take
the tracks longest first, so the short ones do not pay for the long.
``smooth_track_filterpy`` is the per-track reference with filterpy's
``ExtendedKalmanFilter`` and ``KalmanFilter.rts_smoother``; the test checks both agree.

``resample_common_grid`` puts every smoothed track of an aircraft on the grid
t = k * step_s (absolute, so the grid is common to all tracks), only inside each track's
own time span (no extrapolation), by cubic Hermite interpolation of the smoothed
positions and velocities (error O(dt^4) in turns, where linear interpolation would be off
by a dt^2 / 8).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from radar_bias.model.geodesy import LocalFrame, ecef_to_geodetic, enu_to_polar
from radar_bias.model import work
from radar_bias.tracking.ekf import (MEAS_DIM, STATE_DIM, MultiRadarModel, RadarMeasurementModel,
                                      adapt_q_scale, cv_transition, height_arc_direction, innovation,
                                      predict, truncated_height_prior, update_iterated)

SMOOTH_BATCH_PLOTS = 40000   # bounds the memory of one batch of tracks (~35 MB)
EKF_ITERATIONS = 4           # iterated EKF: converges in 1-3 where range ~ height, 1 elsewhere
BORROW_MAX_GAP_SCANS = 3.0   # altitude interpolated between donor plots at most this many
                             # (longest) scan periods apart
MAX_CLIMB_MPS = 30.0         # bound on |dh/dt| of an aircraft (6000 ft/min): the height
                             # envelope of a primary track
EKF_TOL_M = 0.5              # iterate while the linearisation error (or a step) exceeds this: ~1% of a range sigma
PIN_SIGMA_M = 100.0          # sigma of the pinned height in the filter (its full prior
                             # variance is carried by the consider covariance instead)


@dataclass
class SmoothedTracks:
    """Struct of arrays, one row per smoothed plot (sorted by track, then time).

    enu/vel/cov: smoothed position, velocity and position covariance in ``frame``;
    range_m/azimuth_rad: the smoothed position seen from the row's radar (still biased);
    altitude_m: smoothed height above the ellipsoid; plot_index: row of TrackedData.plots.
    """

    track_id: np.ndarray
    radar: np.ndarray
    aircraft_id: np.ndarray
    time_s: np.ndarray
    enu: np.ndarray
    cov: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    altitude_m: np.ndarray
    vel: np.ndarray
    plot_index: np.ndarray
    sites: list
    frame: LocalFrame

    def __len__(self):
        return int(self.time_s.shape[0])


@dataclass
class GridSamples:
    """Smoothed tracks on the common grid: one row per (aircraft, grid time, track).

    group: index of (aircraft_id, grid time); rows of one group are simultaneous
    smoothed plots Z(t) of one aircraft by different radars.
    """

    aircraft_id: np.ndarray
    radar: np.ndarray
    track_id: np.ndarray
    time_s: np.ndarray
    group: np.ndarray
    enu: np.ndarray
    cov: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    altitude_m: np.ndarray

    def __len__(self):
        return int(self.time_s.shape[0])


def _polar_and_height(models, radar, enu, frame):
    rng = np.zeros(len(radar))
    az = np.zeros(len(radar))
    for k, m in enumerate(models):
        sel = radar == k
        if sel.any():
            rng[sel], az[sel], _ = enu_to_polar(m.to_site(enu[sel]))
    _, _, h = ecef_to_geodetic(frame.enu_to_ecef(enu)) if len(enu) else (None, None, np.zeros(0))
    return rng, az, h


def _forward(model, params, t, z, r_cov, start, length, radar, q_rows=None):
    """Forward EKF over a batch of tracks laid out contiguously in the plot arrays (track j
    holds rows start[j] .. start[j] + length[j] - 1, in time order, of radar ``radar[row]``;
    ``model`` a ``MultiRadarModel``), step k of every track in one numpy operation, with the
    iterated EKF update (``tracking.update_iterated``).
    Process noise: the filter's own (CV or adaptive q) when ``q_rows`` is None, else
    q x q_rows[row] on the prediction to each row.
    Returns filtered (xf, pf), predicted (xp, pp) and the NIS of every row (1 at track starts)."""
    n = len(t)
    xf = np.zeros((n, STATE_DIM))
    pf = np.zeros((n, STATE_DIM, STATE_DIM))
    xp = np.zeros((n, STATE_DIM))
    pp = np.zeros((n, STATE_DIM, STATE_DIM))
    nis_rows = np.full(n, float(MEAS_DIM))
    r0 = radar[start]
    x0, p0 = model.initial_state(model.plot_positions(z[start], r0), r0, r_cov[start])
    xf[start], pf[start] = x0, p0
    nis_avg = np.ones(len(start))
    q_scale = np.ones(len(start))
    for k in range(1, int(length.max())):
        act = np.flatnonzero(length > k)
        cur = start[act] + k
        prev = cur - 1
        dt = t[cur] - t[prev]
        q = q_scale[act] if q_rows is None else q_rows[cur]
        x_pred, p_pred = predict(xf[prev], pf[prev], dt, params, q)
        xu, pu, nis = update_iterated(x_pred, p_pred, z[cur], r_cov[cur], model.predict_measurement,
                                      EKF_ITERATIONS, EKF_TOL_M, radar[cur])
        if q_rows is None:
            nis_avg[act], q_scale[act] = adapt_q_scale(nis_avg[act], nis, params)
        xp[cur], pp[cur], nis_rows[cur] = x_pred, p_pred, nis
        xf[cur], pf[cur] = xu, pu
    return xf, pf, xp, pp, nis_rows


def _rts(t, xf, pf, xp, pp, start, length):
    """Rauch-Tung-Striebel backward pass over the batch laid out as in ``_forward``."""
    xs, ps = xf.copy(), pf.copy()
    for k in range(int(length.max()) - 2, -1, -1):
        work.tick()
        act = np.flatnonzero(length > k + 1)
        cur = start[act] + k
        nxt = cur + 1
        g = pf[cur] @ np.swapaxes(cv_transition(t[nxt] - t[cur]), 1, 2) @ np.linalg.inv(pp[nxt])
        xs[cur] = xf[cur] + (g @ (xs[nxt] - xp[nxt])[:, :, None])[:, :, 0]
        pc = pf[cur] + g @ (ps[nxt] - pp[nxt]) @ np.swapaxes(g, -1, -2)
        # exact symmetry (rounding asymmetry would otherwise propagate backwards)
        ps[cur] = 0.5 * (pc + np.swapaxes(pc, -1, -2))
    return xs, ps


def manoeuvre_q_schedule(nis, start, length, half_window, q_scale_max):
    """Non-causal process-noise factor per row from the NIS of a forward CV pass.

    Over the centred window of +-``half_window`` rows of the same track,
        m_k = mean(NIS) / dim z ,   q_k = clip(m_k, 1, q_scale_max) ** 2
    (the adaptive rule of ``tracking.adapt_q_scale``, but seeing the innovations after row k
    too, so the noise rises at the onset of a manoeuvre and not a few scans late). Under
    constant velocity E[NIS] = dim z, so m_k ~ 1 and the schedule stays at 1. Vectorised
    with cumulative sums; windows are clipped to their own track.
    """
    n = len(nis)
    track_of_row = np.repeat(np.arange(len(start)), length)
    lo_t = start[track_of_row]
    hi_t = lo_t + length[track_of_row] - 1
    rows = np.arange(n)
    lo = np.maximum(rows - half_window, lo_t)
    hi = np.minimum(rows + half_window, hi_t)
    csum = np.r_[0.0, np.cumsum(nis)]
    mean = (csum[hi + 1] - csum[lo]) / (hi - lo + 1) / MEAS_DIM
    return np.clip(mean, 1.0, q_scale_max) ** 2


def _forward_manoeuvre(model, cv, t, z, r_cov, start, length, radar, half_window, q_scale_max):
    """Both forward passes of the manoeuvre smoother in one loop: the CV pass (for the NIS)
    at row k and the scheduled-q pass at row k - half_window - 1, whose factor
    (``manoeuvre_q_schedule``: mean NIS over rows -+half_window, clipped to the track)
    needs the NIS up to row k - 1 only. The two passes' rows go through one predict and one
    iterated update per step, so the loop runs max(length) + half_window times instead of
    twice max(length) (the cost per numpy call dominates at these widths). Equal to
    ``_forward`` (CV) then ``_forward(q_rows=manoeuvre_q_schedule(...))`` to rounding.
    Returns the scheduled pass's filtered (xf, pf) and predicted (xp, pp)."""
    n = len(t)
    xf1 = np.zeros((n, STATE_DIM))
    pf1 = np.zeros((n, STATE_DIM, STATE_DIM))
    nis = np.full(n, float(MEAS_DIM))
    xf = np.zeros((n, STATE_DIM))
    pf = np.zeros((n, STATE_DIM, STATE_DIM))
    xp = np.zeros((n, STATE_DIM))
    pp = np.zeros((n, STATE_DIM, STATE_DIM))
    r0 = radar[start]
    x0, p0 = model.initial_state(model.plot_positions(z[start], r0), r0, r_cov[start])
    xf1[start], pf1[start] = x0, p0
    xf[start], pf[start] = x0, p0
    last = start + length - 1
    offsets = np.arange(-half_window, half_window + 1)[None, :]
    lag = half_window + 1
    for k in range(1, int(length.max()) + lag):
        a1 = np.flatnonzero(length > k)
        cur1 = start[a1] + k
        k2 = k - lag
        a2 = np.flatnonzero(length > k2) if k2 >= 1 else np.zeros(0, np.int64)
        cur2 = start[a2] + k2
        # process-noise factor of the scheduled pass's rows from the NIS known so far
        idx = cur2[:, None] + offsets
        inside = (idx >= start[a2][:, None]) & (idx <= last[a2][:, None])
        vals = np.where(inside, nis[np.clip(idx, 0, n - 1)], 0.0)
        q2 = np.clip(vals.sum(axis=1) / inside.sum(axis=1) / MEAS_DIM, 1.0, q_scale_max) ** 2
        rows = np.concatenate([cur1, cur2])
        prev_x = np.concatenate([xf1[cur1 - 1], xf[cur2 - 1]])
        prev_p = np.concatenate([pf1[cur1 - 1], pf[cur2 - 1]])
        x_pred, p_pred = predict(prev_x, prev_p, t[rows] - t[rows - 1], cv,
                                 np.concatenate([np.ones(len(cur1)), q2]))
        xu, pu, nis_new = update_iterated(x_pred, p_pred, z[rows], r_cov[rows], model.predict_measurement,
                                          EKF_ITERATIONS, EKF_TOL_M, radar[rows])
        n1 = len(cur1)
        xf1[cur1], pf1[cur1], nis[cur1] = xu[:n1], pu[:n1], nis_new[:n1]
        xp[cur2], pp[cur2] = x_pred[n1:], p_pred[n1:]
        xf[cur2], pf[cur2] = xu[n1:], pu[n1:]
    return xf, pf, xp, pp


def _smooth_batch(model, params, t, z, r_cov, start, length, radar, smoother="manoeuvre", half_window=2):
    """Fixed-interval smoothing of a batch of tracks (see ``smooth_tracks``)."""
    if smoother == "manoeuvre":
        cv = replace(params, model="cv")
        xf, pf, xp, pp = _forward_manoeuvre(model, cv, t, z, r_cov, start, length, radar, half_window,
                                            params.q_scale_max)
    else:
        xf, pf, xp, pp, _ = _forward(model, params, t, z, r_cov, start, length, radar)
    return _rts(t, xf, pf, xp, pp, start, length)


def borrowed_altitude(data, config):
    """Altitude (n,) and its sigma (n,) for every plot of ``data`` (TrackedData): the plot's
    own reported altitude where it has one (sigma ``altitude_sigma_m``); else, for a plot of
    a confirmed track whose aircraft (cross-radar ``aircraft_id``) also has plots with
    altitude, the reported altitude of that aircraft linearly interpolated at the plot's
    time between the two bracketing ones (any radar, at most ``BORROW_MAX_GAP_SCANS``
    longest scan periods apart), with

        sigma^2 = altitude_sigma^2 + (dh/dt x max_time_offset_s)^2

    (the other radar's clock may be off by up to the association's time tolerance); NaN
    where there is none (the filter then uses the pseudo height). The altitude is the
    aircraft's, not a radar measurement, so it carries no radar's range/azimuth bias: the
    smoothed track still holds its own radar's biases only.
    """
    p = data.plots
    alt = np.asarray(p.altitude_m, dtype=float).copy()
    sigma = np.full(len(alt), float(config.altitude_sigma_m))
    air = np.asarray(data.aircraft_id, dtype=np.int64)
    t = p.time_s
    has = np.isfinite(alt)
    donor = np.flatnonzero(has & (air >= 0) & (data.track_id >= 0) & np.isfinite(t))
    need = np.flatnonzero(~has & (air >= 0) & (data.track_id >= 0) & np.isfinite(t))
    if len(donor) == 0 or len(need) == 0:
        return alt, sigma
    max_gap = BORROW_MAX_GAP_SCANS * max(s.scan_period_s for s in data.sites)
    t0 = float(min(t[donor].min(), t[need].min()))
    span = float(max(t[donor].max(), t[need].max())) - t0 + 4.0 * max_gap + 1.0
    # one sorted key per (aircraft, time): aircraft blocks far apart on the time axis
    key_d = air[donor] * span + (t[donor] - t0)
    o = np.argsort(key_d, kind="stable")
    donor, key_d = donor[o], key_d[o]
    key_n = air[need] * span + (t[need] - t0)
    j = np.searchsorted(key_d, key_n, side="right")
    ok = (j > 0) & (j < len(donor))
    jl, jr = np.clip(j - 1, 0, len(donor) - 1), np.clip(j, 0, len(donor) - 1)
    dl, dr = donor[jl], donor[jr]
    gap = t[dr] - t[dl]
    ok &= (air[dl] == air[need]) & (air[dr] == air[need]) & (gap <= max_gap)
    u = np.where(gap > 0, (t[need] - t[dl]) / np.where(gap > 0, gap, 1.0), 0.5)
    h = (1.0 - u) * alt[dl] + u * alt[dr]
    slope = np.where(gap > 0, (alt[dr] - alt[dl]) / np.where(gap > 0, gap, 1.0), 0.0)
    alt[need[ok]] = h[ok]
    sigma[need[ok]] = np.hypot(config.altitude_sigma_m, slope[ok] * config.max_time_offset_s)
    return alt, sigma


def _grouped_running(values, track, reduce, reverse=False):
    """Running minimum (``np.minimum``) or maximum (``np.maximum``) of ``values`` within each
    track (rows of a track contiguous, ``track`` its index), forward or backward, as one
    accumulate: a per-track offset larger than the finite values' span makes each track's
    values dominate the earlier ones. Non-finite values are neutral (+-inf); rows whose
    track has no finite value so far get the neutral value."""
    fin = np.isfinite(values)
    neutral = np.inf if reduce is np.minimum else -np.inf
    if not fin.any():
        return np.full(len(values), neutral)
    big = 4.0 * (float(np.ptp(values[fin])) + 1.0)
    sign = -1.0 if reduce is np.minimum else 1.0
    order = (track.max() - track) if reverse else track
    sl = slice(None, None, -1) if reverse else slice(None)
    off = sign * big * order
    out = reduce.accumulate(np.where(fin, values + off, neutral)[sl])[sl] - off
    # finite values seen so far in the row's own track (else the value leaked from another)
    count = np.cumsum(fin[sl])[sl]
    first = np.flatnonzero(np.r_[True, track[sl][1:] != track[sl][:-1]])
    base = np.repeat(count[sl][first] - fin[sl][first], np.diff(np.r_[first, len(track)]))[sl]
    return np.where(count - base > 0, out, neutral)


def pinned_height(t, range_m, altitude_m, site_height_m, params, start, length):
    """Height prior of every plot of a batch of tracks (laid out as in ``_forward``), for
    the plots whose altitude is unknown (NaN in ``altitude_m``: neither reported nor
    borrowed).

    The beam bounds each plot's height, h_k <= site height + r_k, and a known altitude
    pins its own time; with a climb rate of at most v = ``MAX_CLIMB_MPS`` the aircraft's
    height at plot j is bounded by every plot k of its track:

        U_j = min( min_k (site height + r_k + v |t_j - t_k|),  min_{k known} (h_k + v |t_j - t_k|) )
        L_j = max( min(0, site height),                         max_{k known} (h_k - v |t_j - t_k|) )

    (a smooth envelope: near the radar it dips to what the closest plots allow; next to a
    known altitude it closes on it). Where noise makes them cross, the beam wins,
    L_j <= U_j - 1 m (the pinned height must stay reachable at the plot's own range). The
    prior of h_j is ``truncated_height_prior`` on
    [L_j, U_j]: returns (mean (n,), variance (n,)). Two running minima/maxima per bound
    (forward, backward), vectorised over the batch.
    """
    t = np.asarray(t, dtype=float)
    v = MAX_CLIMB_MPS
    track = np.repeat(np.arange(len(start)), length)
    beam = site_height_m + np.asarray(range_m, dtype=float)
    alt = np.asarray(altitude_m, dtype=float)
    known = np.isfinite(alt)
    up_src = np.where(known, np.minimum(alt, beam), beam)
    # forward: min_{k<=j} (b_k + v (t_j - t_k)) = v t_j + running min of (b - v t); backward alike
    upper = np.minimum(_grouped_running(up_src - v * t, track, np.minimum) + v * t,
                       _grouped_running(up_src + v * t, track, np.minimum, reverse=True) - v * t)
    lower = np.full(len(t), min(0.0, float(site_height_m)))
    if known.any():
        lo_src = np.where(known, alt, -np.inf)
        low = np.maximum(_grouped_running(lo_src + v * t, track, np.maximum) - v * t,
                         _grouped_running(lo_src - v * t, track, np.maximum, reverse=True) + v * t)
        lower = np.minimum(np.maximum(lower, low), upper - 1.0)
    return truncated_height_prior(lower, upper, params)


def _pin_pseudo_heights(z, r_cov, alt, t, site, params, start, length):
    """Replace the per-plot pseudo height of rows without altitude (NaN in ``alt``) by the
    pinned track prior (``pinned_height``), held at ``PIN_SIGMA_M`` (at most a quarter of
    its prior sigma). Returns the prior variance of every row (0 where the height is known)."""
    pseudo = ~np.isfinite(alt)
    if not pseudo.any():
        return np.zeros(len(alt))
    mean, var = pinned_height(t, z[:, 0], alt, site.height_m, params, start, length)
    z[pseudo, 2] = mean[pseudo]
    r_cov[pseudo, 2, 2] = np.minimum(PIN_SIGMA_M ** 2, var[pseudo] / 16.0)
    return np.where(pseudo, var, 0.0)


def _consider_height(model, pos, cov, height_var):
    """Position covariance plus the pinned height's prior (a consider parameter: the
    unobservable height error dh moves the position along its arc of constant range and
    azimuth, a circle of radius r about the antenna). To second order, arc length
    s = |J| dh (J = ``tracking.height_arc_direction``) along the tangent and
    d = s^2 / (2 r) towards the antenna (u = antenna-to-position unit vector), so with
    dh ~ N(0, var) the second moment about the pinned point is

        P + var J J' + (3 (var |J|^2)^2 / (4 r^2)) u u'

    (E s^4 = 3 (var |J|^2)^2). var |J|^2 is capped at r^2: the position cannot leave the
    arc's quarter circle, however steep the elevation. The second term is what keeps the
    Gaussian honest for the banana-shaped ambiguity (without it a 5 km height error at
    50 km range leaves the truth 250 m off the tangent, seven range sigmas)."""
    sel = np.flatnonzero(height_var > 0)
    if len(sel):
        p = pos[sel]
        j = height_arc_direction(p, model.rot, model.trans, model.frame)
        ps = model.to_site(p)
        r = np.linalg.norm(ps, axis=1)
        u = (ps / r[:, None]) @ model.rot                # antenna frame -> common frame
        jj = np.sum(j * j, axis=1)
        var = height_var[sel]
        s2 = np.minimum(var * jj, r * r)
        var_t = s2 / jj
        var_u = 0.75 * s2 * s2 / (r * r)
        cov[sel] = (cov[sel] + var_t[:, None, None] * (j[:, :, None] * j[:, None, :])
                    + var_u[:, None, None] * (u[:, :, None] * u[:, None, :]))
    return cov


def smooth_tracks(data, config) -> SmoothedTracks:
    """Fixed-interval RTS smoothing of every confirmed track in ``data`` (TrackedData).

    Plots without altitude take their aircraft's altitude from the other radars where the
    cross-radar association gives one (``borrowed_altitude``), else the pseudo height."""
    params = config.filter_params()
    models = [RadarMeasurementModel(s, data.frame, params) for s in data.sites]
    conf = np.flatnonzero(data.track_id >= 0)
    p = data.plots
    order = conf[np.lexsort((p.time_s[conf], data.track_id[conf], p.radar[conf]))]
    n = len(order)
    enu = np.zeros((n, 3))
    vel = np.zeros((n, 3))
    cov = np.zeros((n, 3, 3))
    tid = data.track_id[order]
    radar = p.radar[order].astype(np.int64)
    t = p.time_s[order]
    if n:
        alt, alt_sigma = borrowed_altitude(data, config)
        new_track = np.r_[True, tid[1:] != tid[:-1]]
        starts = np.flatnonzero(new_track)
        lengths = np.diff(np.r_[starts, n])
        # measurements and pinned heights per radar (rows of a radar are contiguous)
        z = np.zeros((n, MEAS_DIM))
        r_cov = np.zeros((n, MEAS_DIM, MEAS_DIM))
        height_var = np.zeros(n)
        for k, m in enumerate(models):
            tr = np.flatnonzero(radar[starts] == k)
            if len(tr) == 0:
                continue
            lo, hi = starts[tr[0]], starts[tr[-1]] + lengths[tr[-1]]
            rows = order[lo:hi]
            z[lo:hi], r_cov[lo:hi] = m.measurement(p.range_m[rows], p.azimuth_rad[rows], alt[rows],
                                                   alt_sigma[rows])
            height_var[lo:hi] = _pin_pseudo_heights(z[lo:hi], r_cov[lo:hi], alt[rows], t[lo:hi], m.site,
                                                    params, starts[tr] - lo, lengths[tr])
        # every radar's tracks in one loop; batches of whole tracks, longest first, bounded in plots
        multi = MultiRadarModel(data.sites, data.frame, params)
        by_length = np.argsort(-lengths, kind="stable")
        batch = (np.cumsum(lengths[by_length]) - 1) // SMOOTH_BATCH_PLOTS
        for b in np.unique(batch):
            work.tick()
            tb = by_length[batch == b]
            ln = lengths[tb]
            st = np.r_[0, np.cumsum(ln)[:-1]]
            rows = np.repeat(starts[tb] - st, ln) + np.arange(int(ln.sum()))   # batch row -> row
            xs, ps = _smooth_batch(multi, params, t[rows], z[rows], r_cov[rows], st, ln, radar[rows],
                                   config.smoother, config.smoother_half_window)
            enu[rows], vel[rows], cov[rows] = xs[:, :3], xs[:, 3:], ps[:, :3, :3]
        for k, m in enumerate(models):
            sel = np.flatnonzero(radar == k)
            if len(sel):
                cov[sel] = _consider_height(m, enu[sel], cov[sel], height_var[sel])
    rng, az, h = _polar_and_height(models, radar, enu, data.frame)
    return SmoothedTracks(track_id=tid, radar=radar, aircraft_id=data.aircraft_id[order], time_s=t,
                          enu=enu, cov=cov, range_m=rng, azimuth_rad=az, altitude_m=h, vel=vel,
                          plot_index=order, sites=data.sites, frame=data.frame)


def smooth_track_filterpy(site, frame, time_s, range_m, azimuth_rad, altitude_m, config, altitude_sigma_m=None):
    """Reference: one track through filterpy's ExtendedKalmanFilter and
    KalmanFilter.rts_smoother with the same model and smoother (``config.smoother``: for
    "manoeuvre" a first CV pass gives the NIS, ``manoeuvre_q_schedule`` the q factors of the
    second pass). ``altitude_m``/``altitude_sigma_m``: the plots' altitudes (reported or
    borrowed, ``borrowed_altitude``), NaN where unknown (pinned, ``pinned_height``). The
    iterated update is filterpy's ``update`` linearised at the iterate x_i: measurement
    function h(x_i) + H_i (x - x_i) and Jacobian H_i, from the prior each time.
    Returns (xs (n, 6), Ps (n, 6, 6)), the position block of Ps with the consider term."""
    from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter

    from radar_bias.tracking.ekf import cv_process_noise

    params = config.filter_params()
    model = RadarMeasurementModel(site, frame, params)
    alt = np.asarray(altitude_m, float)
    z, r_cov = model.measurement(np.asarray(range_m, float), np.asarray(azimuth_rad, float), alt,
                                 altitude_sigma_m)
    n = len(time_s)
    height_var = _pin_pseudo_heights(z, r_cov, alt, np.asarray(time_s, float), site, params,
                                     np.array([0]), np.array([n]))
    hx = lambda x: model.predict_measurement(x[None, :3])[0][0]
    hjac = lambda x: model.predict_measurement(x[None, :3])[1][0]

    def residual(a, b):
        return innovation(np.asarray(a, float)[None], np.asarray(b, float)[None])[0]

    def iterated_update(ekf, zk, rk):
        x_prior, p_prior = ekf.x.copy(), ekf.P.copy()
        r_pred = hx(x_prior)[0]
        ekf.update(zk, hjac, hx, R=rk, residual=residual)
        nis = float(ekf.y @ np.linalg.solve(ekf.S, ekf.y))
        if np.sum((ekf.x[:3] - x_prior[:3]) ** 2) <= EKF_TOL_M * max(r_pred, 1.0):
            return nis
        for _ in range(EKF_ITERATIONS - 1):
            xi = ekf.x.copy()
            hi, zi = hjac(xi), hx(xi)
            ekf.x, ekf.P = x_prior.copy(), p_prior.copy()
            ekf.update(zk, lambda x: hi, lambda x: zi + hi @ (x - xi), R=rk, residual=residual)
            if np.max(np.abs(ekf.x[:3] - xi[:3])) <= EKF_TOL_M:
                break
        return nis

    def run(prm, q_rows=None):
        x0, p0 = model.initial_state(z[:1], r_cov[:1])
        ekf = ExtendedKalmanFilter(dim_x=STATE_DIM, dim_z=3)
        ekf.x, ekf.P = x0[0].copy(), p0[0].copy()
        xs, ps = [ekf.x.copy()], [ekf.P.copy()]
        fs, qs = [np.eye(STATE_DIM)], [np.zeros((STATE_DIM, STATE_DIM))]
        nis_rows = [float(MEAS_DIM)]
        nis_avg, q_scale = np.ones(1), np.ones(1)
        for k in range(1, n):
            dt = time_s[k] - time_s[k - 1]
            q = q_scale if q_rows is None else q_rows[k:k + 1]
            ekf.F = cv_transition(np.array([dt]))[0]
            ekf.Q = cv_process_noise(np.array([dt]), prm.q_horizontal, prm.q_vertical, q)[0]
            ekf.predict()
            nis = iterated_update(ekf, z[k], r_cov[k])
            if q_rows is None:
                nis_avg, q_scale = adapt_q_scale(nis_avg, np.array([nis]), prm)
            nis_rows.append(nis)
            xs.append(ekf.x.copy()); ps.append(ekf.P.copy()); fs.append(ekf.F.copy()); qs.append(ekf.Q.copy())
        return np.array(xs), np.array(ps), np.array(fs), np.array(qs), np.array(nis_rows)

    if config.smoother == "manoeuvre":
        cv = replace(params, model="cv")
        nis = run(cv)[4]
        q_rows = manoeuvre_q_schedule(nis, np.array([0]), np.array([n]), config.smoother_half_window,
                                      params.q_scale_max)
        xs, ps, fs, qs, _ = run(cv, q_rows)
    else:
        xs, ps, fs, qs, _ = run(params)
    kf = KalmanFilter(dim_x=STATE_DIM, dim_z=3)
    xsm, psm, _, _ = kf.rts_smoother(xs, ps, fs, qs)
    psm[:, :3, :3] = _consider_height(model, xsm[:, :3], psm[:, :3, :3].copy(), height_var)
    return xsm, psm


def resample_common_grid(smoothed: SmoothedTracks, step_s: float, min_radars: int = 1) -> GridSamples:
    """Every smoothed track on the common grid t = k step_s inside its own span.

    Cubic Hermite interpolation between consecutive smoothed samples (t0, p0, v0) and
    (t1, p1, v1), s = (t - t0) / (t1 - t0), D = t1 - t0:
        p(t) = (2s^3 - 3s^2 + 1) p0 + (s^3 - 2s^2 + s) D v0 + (-2s^3 + 3s^2) p1 + (s^3 - s^2) D v1
    Covariances are interpolated linearly. Keeps only groups (aircraft, time) seen by at
    least ``min_radars`` distinct radars; rows with aircraft_id -1 are dropped.
    """
    if not (step_s > 0 and np.isfinite(step_s)):
        raise ValueError("step_s must be finite and > 0")
    s = smoothed
    n = len(s)
    keep_rows = s.aircraft_id >= 0
    idx_all = np.flatnonzero(keep_rows)
    tid = s.track_id[idx_all]
    if len(idx_all) == 0:
        return _empty_grid()
    starts = np.flatnonzero(np.r_[True, tid[1:] != tid[:-1]])
    ends = np.r_[starts[1:], len(idx_all)]
    out_rows, out_t = [], []
    seg_lo = []
    for a, b in zip(starts, ends):              # loop over tracks
        rows = idx_all[a:b]
        t = s.time_s[rows]
        k = np.arange(np.ceil(t[0] / step_s), np.floor(t[-1] / step_s) + 1)
        if len(k) == 0:
            continue
        tg = k * step_s
        j = np.clip(np.searchsorted(t, tg, side="right") - 1, 0, max(len(t) - 2, 0))
        out_t.append(tg)
        seg_lo.append(rows[j])
        out_rows.append(rows[np.minimum(j + 1, len(t) - 1)])
    if not out_t:
        return _empty_grid()
    tg = np.concatenate(out_t)
    i0 = np.concatenate(seg_lo)
    i1 = np.concatenate(out_rows)
    t0, t1 = s.time_s[i0], s.time_s[i1]
    span = np.where(t1 > t0, t1 - t0, 1.0)
    u = np.where(t1 > t0, (tg - t0) / span, 0.0)[:, None]
    h00, h10, h01, h11 = 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u, -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2
    d = span[:, None]
    enu = h00 * s.enu[i0] + h10 * d * s.vel[i0] + h01 * s.enu[i1] + h11 * d * s.vel[i1]
    w = u[:, :, None]
    cov = (1 - w) * s.cov[i0] + w * s.cov[i1]
    radar = s.radar[i0]
    aircraft = s.aircraft_id[i0]
    kidx = np.rint(tg / step_s).astype(np.int64)
    key = np.stack([aircraft, kidx])
    ukey, group = np.unique(key, axis=1, return_inverse=True)
    group = group.ravel()
    # distinct radars per group
    gr = np.unique(np.stack([group, radar]), axis=1)
    n_radars = np.bincount(gr[0], minlength=ukey.shape[1])
    keep = n_radars[group] >= min_radars
    _, group = np.unique(group[keep], return_inverse=True)
    params_models = [RadarMeasurementModel(site, s.frame, _DefaultParams()) for site in s.sites]
    rng, az, h = _polar_and_height(params_models, radar[keep], enu[keep], s.frame)
    return GridSamples(aircraft_id=aircraft[keep], radar=radar[keep], track_id=s.track_id[i0][keep],
                       time_s=tg[keep], group=group.ravel(), enu=enu[keep], cov=cov[keep],
                       range_m=rng, azimuth_rad=az, altitude_m=h)


def _DefaultParams():
    from radar_bias.tracking.ekf import FilterParams
    return FilterParams()


def _empty_grid() -> GridSamples:
    z = np.zeros(0)
    zi = np.zeros(0, np.int64)
    return GridSamples(zi, zi, zi, z, zi, np.zeros((0, 3)), np.zeros((0, 3, 3)), z, z, z)


def smoothing_error(smoothed: SmoothedTracks, plots, true_ecef, true_biases, bias_field=None):
    """Scoring against truth (never used by the algorithms).

    For each smoothed row, the reference is the true position of its plot seen from its
    radar with that radar's bias applied (z_r = (1 + g) r + dr, z_az = az + da), i.e. what a
    noise-free plot would read. Errors are in metres: e = hypot(dr, r daz). Returns RMS of
    the smoothed rows and of the raw plots over the same rows, and their ratio.
    """
    from radar_bias.model.geodesy import wrap_angle as _wrap

    rows = smoothed.plot_index
    real = np.all(np.isfinite(true_ecef[rows]), axis=1)
    rows, srow = rows[real], np.flatnonzero(real)
    ref_r = np.zeros(len(rows))
    ref_az = np.zeros(len(rows))
    for k, site in enumerate(smoothed.sites):
        sel = smoothed.radar[srow] == k
        if not sel.any():
            continue
        r, az, _ = site.geometry().ecef_to_polar(true_ecef[rows[sel]])
        b = true_biases[k]
        ref_r[sel], ref_az[sel], _ = b.apply(r, az, np.zeros(len(r)))
        if bias_field is not None:
            raise NotImplementedError("spatially varying bias: compare against the field yourself")
    def err(r, az):
        return np.hypot(r - ref_r, ref_r * _wrap(az - ref_az))
    e_s = err(smoothed.range_m[srow], smoothed.azimuth_rad[srow])
    e_p = err(plots.range_m[rows], plots.azimuth_rad[rows])
    rms_s, rms_p = float(np.sqrt(np.mean(e_s ** 2))), float(np.sqrt(np.mean(e_p ** 2)))
    return {"rms_smoothed_m": rms_s, "rms_raw_m": rms_p, "ratio": rms_s / rms_p if rms_p else float("nan"),
            "rows": int(len(rows))}
