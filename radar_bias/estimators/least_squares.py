"""Least-squares reference: classical registration on common targets.

For every pair of radars (a, b) that saw the same aircraft, each plot of radar a (the
radar with the longer scan period) is paired with radar b's track of that aircraft
interpolated to the plot's time: a quadratic (3-point Lagrange) interpolation of b's
three plots nearest in time, used only when the nearest one is within
``max_pair_dt_s``. Both positions are horizontal positions in the common ENU frame,
computed from (range, azimuth, altitude) with the current bias estimate removed.

Residual of a pair, to first order in the bias correction db:

    e(db) = p_a - sum_l c_l p_b,l  -  D_a db_a  +  sum_l c_l D_b,l db_b

where c_l are the interpolation weights and D = dp/db (2 x n_e) is the displacement of a
plot's computed position per unit bias: D = (H_pos^-1 H_bias)[:2], with H_pos, H_bias the
Jacobians of the plot's prediction (range, azimuth, height) w.r.t. the true position and
the bias parameters (``plot_jacobians``); for the time offset this is -v. The pair's
weight is W = (C_a + sum_l c_l^2 C_b,l)^-1 with C the horizontal covariance of a plot's
position from its range and azimuth noise.

The velocity v is the chord of b's two plots just outside the three (two before and two
after the centre one), not the interpolant's derivative sum_l c_l' p_b,l: that
derivative carries the same plot noise as the residual (Cov(e, v) = -sum_l c_l c_l' C_b,l
= -1/2 d/dt (sum_l c_l^2) C_b, non-zero wherever the interpolation variance changes with
t), so the normal equations then favour time offsets that move radar a's plots towards
radar b's plot times, where the interpolation noise is smallest. With scan periods in
simple ratios an aircraft keeps its phase between the two scans for minutes, the pull does
not average out, and the fastest radar's time offset came out biased by 1-4 sigma (issue
12). The chord is independent of e's noise, so the estimating equations stay unbiased; a
pair needs those two outer plots too. Gauss-Newton over all pairs of all radar pairs at
once:

    H = sum A^T W A,   g = sum A^T W e,   db = H^+ g,    cov = s^2 H^+

(``biases_from_information``, with the sum-zero constraint on time offsets). Pairs beyond
``outlier_sigma`` (Mahalanobis) are dropped after the first iteration. The pairs of one
aircraft are correlated (each plot of radar b serves up to three pairs, its track's
interpolation error is shared) and turns add model error, so H^+ alone is optimistic: the
covariance is raised to the cluster sandwich over aircraft where that is larger
(``checks.score_inflation``). The altitude nuisance (``estimators.altitude``) enters
through the height each plot is placed at: its columns are the horizontal displacement per
metre of height times d h / d (a, dT).

Plots without altitude (primary radars) are placed at the aircraft's height reported by
the secondary radars (interpolated in time over that aircraft), else at
``default_height_m``; reported altitudes become heights through the altitude model.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from radar_bias.model.types import BIAS_PARAMETERS, PlotTable
from radar_bias.estimators.altitude import (altitude_design, choose_altitude_model, geometric_height,
                                            nuisance_count)
from radar_bias.estimators.base import (EstimateResult, Estimator, EstimatorConfig,
                                        EstimatorInput, SiteFrames, Timer, bias_matrix,
                                        biases_from_information, combined_estimate, plot_jacobians, plots_to_enu,
                                        register_estimator, resolve_biases, summary)
from radar_bias.estimators.checks import RadarCheck, apply_checks, newton_decrement, step_in_sigmas


# --------------------------------------------------------------------------- shared helpers

def interpolate_heights(src_time, src_aircraft, src_height, query_time, query_aircraft):
    """Height of aircraft ``query_aircraft`` at ``query_time``, linearly interpolated in the
    (time, height) samples of the same aircraft (held constant beyond the ends); NaN where
    the aircraft has no sample. Loops over aircraft, not plots."""
    src_aircraft = np.asarray(src_aircraft)
    query_aircraft = np.asarray(query_aircraft)
    out = np.full(query_aircraft.shape, np.nan)
    src = np.lexsort((src_time, src_aircraft))
    dst = np.argsort(query_aircraft, kind="stable")
    s_air, d_air = src_aircraft[src], query_aircraft[dst]
    for a in np.intersect1d(s_air, d_air):
        s = src[np.searchsorted(s_air, a, "left"):np.searchsorted(s_air, a, "right")]
        d = dst[np.searchsorted(d_air, a, "left"):np.searchsorted(d_air, a, "right")]
        out[d] = np.interp(query_time[d], src_time[s], src_height[s])
    return out


def aircraft_heights(plots: PlotTable, aircraft_id, reports_altitude, default_height_m: float,
                     query=None):
    """Height to place plots at: a plot's own reported altitude where it has one, else the
    altitude its aircraft reported to the secondary radars, interpolated in time
    (``interpolate_heights``), else ``default_height_m``.

    ``query`` = (radar, time_s, aircraft_id, altitude_m) asks the same for other rows (e.g.
    smoothed track points) with ``plots`` as the source of reported altitudes."""
    aircraft_id = np.asarray(aircraft_id)
    reports_altitude = np.asarray(reports_altitude)
    has_src = np.isfinite(plots.altitude_m) & reports_altitude[plots.radar] & (aircraft_id >= 0)
    if query is None:
        q_radar, q_time, q_air, q_alt = plots.radar, plots.time_s, aircraft_id, plots.altitude_m
    else:
        q_radar, q_time, q_air, q_alt = (np.asarray(v) for v in query)
    has = np.isfinite(q_alt) & reports_altitude[q_radar]
    h = np.where(has, q_alt, np.nan)
    need = np.flatnonzero(~has & (q_air >= 0))
    if need.size:
        h[need] = interpolate_heights(plots.time_s[has_src], aircraft_id[has_src],
                                      plots.altitude_m[has_src], q_time[need], q_air[need])
    return np.where(np.isfinite(h), h, default_height_m)


def position_sensitivity(geometry: SiteFrames, radar, pos, velocity, bias_rows, frame,
                         estimated, with_height: bool = False):
    """Per plot, D = dp/db (n, 2, n_e): horizontal displacement of the position computed
    from the plot (at fixed reported height) per unit bias parameter, and the horizontal
    position covariance from the range/azimuth noise C (n, 2, 2).

    With z = pred(x) + H_bias b, the position p solving pred(p) = z with b ignored is
    p = x + H_pos^-1 H_bias b; the height row of H_pos (the ellipsoid normal) holds the
    height fixed. C = A diag(sigma_r^2, sigma_az^2) A^T with A the range and azimuth columns
    of H_pos^-1. ``with_height`` also returns the horizontal displacement per metre of the
    height the plot is solved at (n, 2), the height column of H_pos^-1.
    """
    radar = np.asarray(radar, dtype=np.int64)
    h_pos, h_bias = plot_jacobians(geometry, radar, pos, velocity, bias_rows, frame)
    inv = np.linalg.inv(h_pos)
    d = np.einsum("nij,njk->nik", inv, h_bias)[:, :2, :][:, :, estimated]
    a = inv[:, :2, :2]
    s2 = np.stack([geometry.range_sigma[radar] ** 2, geometry.azimuth_sigma[radar] ** 2], axis=1)
    cov = np.einsum("nik,nk,njk->nij", a, s2, a)
    if with_height:
        return d, cov, inv[:, :2, 2]
    return d, cov


def placement_altitudes(plots: PlotTable, aircraft_id, reports_altitude, query=None):
    """The reported altitude each row is placed at (its own, else its aircraft's from the
    secondary radars, ``aircraft_heights``), NaN where there is none (default height)."""
    return aircraft_heights(plots, aircraft_id, reports_altitude, np.nan, query=query)


def placement_heights(z, nuisance, default_height_m):
    """Heights from placement altitudes z under the altitude nuisance (default height where
    z is NaN) and d height / d nuisance (n, n_alt)."""
    nu = np.zeros(0) if nuisance is None else np.asarray(nuisance, float)
    h = np.where(np.isfinite(z), geometric_height(z, nu if nu.size else None), default_height_m)
    return h, altitude_design(z)[:, :nu.size]


def lagrange3(t, t0, t1, t2):
    """Weights (n, 3) of quadratic interpolation through (t0, t1, t2) at t, and of its
    time derivative."""
    d0 = (t0 - t1) * (t0 - t2)
    d1 = (t1 - t0) * (t1 - t2)
    d2 = (t2 - t0) * (t2 - t1)
    w = np.stack([(t - t1) * (t - t2) / d0, (t - t0) * (t - t2) / d1,
                  (t - t0) * (t - t1) / d2], axis=1)
    dw = np.stack([(2 * t - t1 - t2) / d0, (2 * t - t0 - t2) / d1,
                   (2 * t - t0 - t1) / d2], axis=1)
    return w, dw


def pair_plots(key_a, key_b_sorted, t_b_sorted, max_dt, max_span):
    """For each plot of radar a (sort key ``aircraft * span + time``), the three plots of
    radar b (indices into the sorted arrays) nearest in time around it, of the same
    aircraft, and the two plots of b just outside those three (the plots the velocity is
    taken from). Returns (ok mask, (n, 3) indices, (n, 2) outer indices); ok requires the
    outer plots too, of the same aircraft within 2 ``max_span`` of the plot."""
    n_b = key_b_sorted.size
    ok = np.zeros(key_a.size, dtype=bool)
    idx = np.zeros((key_a.size, 3), dtype=np.int64)
    outer = np.zeros((key_a.size, 2), dtype=np.int64)
    if n_b < 5 or key_a.size == 0:
        return ok, idx, outer
    j = np.searchsorted(key_b_sorted, key_a)
    left = np.clip(j - 1, 0, n_b - 1)
    right = np.clip(j, 0, n_b - 1)
    near = np.where(np.abs(key_b_sorted[left] - key_a) <= np.abs(key_b_sorted[right] - key_a),
                    left, right)
    centre = np.clip(near, 2, n_b - 3)
    idx = centre[:, None] + np.arange(-1, 2)
    outer = centre[:, None] + np.array([-2, 2])
    k = key_b_sorted[idx]
    # same aircraft: the key span separates aircraft by far more than max_span
    ok = (np.abs(key_b_sorted[near] - key_a) <= max_dt) & (k[:, 2] - k[:, 0] <= max_span) \
        & (np.abs(k - key_a[:, None]) <= max_span).all(axis=1) \
        & (np.abs(key_b_sorted[outer] - key_a[:, None]) <= 2.0 * max_span).all(axis=1)
    return ok, idx, outer


# --------------------------------------------------------------------------- the estimator

@dataclass
class LeastSquaresConfig(EstimatorConfig):
    estimate_gain: bool = True
    estimate_time: bool = True
    max_pair_dt_s: float = 3.0      # nearest plot of the other radar within this
    max_interp_span_s: float = 30.0  # the three interpolation plots span at most this
    outlier_sigma: float = 4.0      # Mahalanobis distance beyond which a pair is dropped
    iterations: int = 10            # at most; stops when no parameter moves by 0.01 sigma
    default_height_m: float = 8000.0

    def validate(self):
        super().validate()
        if not (self.max_pair_dt_s > 0 and self.max_interp_span_s > 0 and self.outlier_sigma > 0):
            raise ValueError("max_pair_dt_s, max_interp_span_s and outlier_sigma must be > 0")
        if self.iterations < 1:
            raise ValueError("iterations must be >= 1")


@register_estimator
class LeastSquaresEstimator(Estimator):
    """Pairwise registration on common targets, all radar pairs in one least squares."""

    name = "least-squares"
    config_class = LeastSquaresConfig

    def estimate(self, data: EstimatorInput) -> EstimateResult:
        with Timer() as timer:
            out = self._estimate(data)
        out.seconds = timer.seconds
        return out

    def _estimate(self, data: EstimatorInput) -> EstimateResult:
        cfg = self.config
        sites, plots, frame = data.sites, data.plots, data.frame
        m = len(sites)
        est = cfg.estimated_parameters
        n_e = len(est)
        nb = m * n_e
        geo = SiteFrames(sites, frame)
        aircraft = data.aircraft_id
        z_place = placement_altitudes(plots, aircraft, geo.reports_altitude)
        n_alt = nuisance_count(cfg.altitude_model, bool(np.any(np.isfinite(z_place) & (aircraft >= 0))))
        n_glob = nb + n_alt
        unplaced = plots.with_columns(altitude_m=np.full(len(plots), np.nan))
        _, air = np.unique(np.where(aircraft >= 0, aircraft, -1), return_inverse=True)
        air = air.ravel() - (1 if np.any(aircraft < 0) else 0)     # 0..C-1, -1 unassociated
        n_air = int(air.max()) + 1 if air.size else 0
        span = 4.0 * (np.ptp(plots.time_s) + 1e3) if len(plots) else 1.0
        pairs = self._radar_pairs(plots, aircraft, geo)
        x = np.zeros(n_glob)
        step = np.zeros(n_glob)
        info_mat = np.zeros((n_glob, n_glob))
        n_pairs, used = 0, np.zeros(m, dtype=np.int64)
        chi2_r, rows_r = np.zeros(m), np.zeros(m)
        it, converged = 0, False
        decided, held = None, False
        while True:
            # the last pass (converged, or the iteration limit) also gathers the scores
            last = converged or it >= cfg.iterations - 1
            b = np.zeros((m, 4))
            b[:, est] = x[:nb].reshape(m, n_e)
            heights, dh_dnu = placement_heights(z_place, x[nb:], cfg.default_height_m)
            # every plot at its placement height (its own altitude through the altitude model)
            pos, t_true = plots_to_enu(sites, unplaced, frame, b, heights)
            info_mat = np.zeros((n_glob, n_glob))
            grad = np.zeros(n_glob)
            if last:    # per-aircraft information and gradient: the scores of the sandwich
                h_air = np.zeros((n_air, n_glob, n_glob))
                g_air = np.zeros((n_air, n_glob))
            n_pairs = 0
            used = np.zeros(m, dtype=np.int64)
            chi2_r, rows_r = np.zeros(m), np.zeros(m)
            for ra, rb in pairs:
                terms = self._pair_terms(ra, rb, plots, aircraft, pos, t_true, b, geo, est, span,
                                         dh_dnu)
                if terms is None:
                    continue
                e, a_mat, w, ia, ib = terms
                maha = np.einsum("ni,nij,nj->n", e, w, e)
                # the first iteration starts from zero biases: no outlier test yet
                keep = maha <= 2.0 * cfg.outlier_sigma ** 2 if it else np.ones(e.shape[0], bool)
                e, a_mat, w, ia = e[keep], a_mat[keep], w[keep], ia[keep]
                cols = np.r_[ra * n_e + np.arange(n_e), rb * n_e + np.arange(n_e), nb + np.arange(n_alt)]
                wa = np.einsum("nij,njk->nik", w, a_mat)
                info_mat[np.ix_(cols, cols)] += np.einsum("nji,njk->ik", a_mat, wa)
                grad[cols] += np.einsum("nji,nj->i", wa, e)
                if last:
                    k = air[ia]
                    hk = np.zeros((n_air, cols.size, cols.size))
                    np.add.at(hk, k, np.einsum("nji,njk->nik", a_mat, wa))
                    gk = np.zeros((n_air, cols.size))
                    np.add.at(gk, k, np.einsum("nji,nj->ni", wa, e))
                    h_air[:, cols[:, None], cols[None, :]] += hk
                    g_air[:, cols] += gk
                for r in (ra, rb):
                    chi2_r[r] += float(np.sum(maha[keep]))
                    rows_r[r] += 2.0 * keep.sum()
                n_pairs += int(keep.sum())
                used[ra] += int(np.unique(ia).size)
                used[rb] += int(np.unique(ib[keep].ravel()).size)
            eta = info_mat @ x + grad
            new, cinfo = combined_estimate(sites, est, info_mat, eta, cfg, n_alt, held)
            step, x_old, x = new - x, x, new
            if n_alt and decided is None and cfg.altitude_model == "auto" and (it >= 1 or last):
                # the altitude model, decided once (estimators/altitude.py) on the second pass
                # (outliers out), then held: a fit along a poorly determined nuisance would
                # move far from the exact-height solution the test preferred
                decided = choose_altitude_model("auto", cinfo["nuisance"], cinfo["nuisance_covariance"],
                                                cfg.altitude_test_probability)[0]
                if decided == "geometric":
                    held, x[nb:] = True, 0.0
                    if last:
                        x_old = x_old.copy()
                    else:
                        it += 1
                        continue
            if last:
                break
            sig = np.sqrt(np.maximum(np.diag(cinfo["covariance"]), 0.0))
            converged = bool(it) and bool(np.all(np.abs(step[:nb]) <= 0.01 * np.where(sig > 0, sig, np.inf)))
            it += 1

        def scores(x_final):
            # s_a = sum A^T W (e - A (x' - x_old)): each aircraft's gradient at x'
            return g_air - np.einsum("cij,j->ci", h_air, x_final - x_old)

        biases, cinfo, alt_report = resolve_biases(sites, est, info_mat, info_mat @ x_old + grad, cfg,
                                                   n_alt, plots_used=used,
                                                   score_fn=scores if n_air >= 3 else None,
                                                   decided=decided)
        cov = cinfo["covariance"]
        steps = step_in_sigmas(step[:nb], cov, np.arange(m), n_e)
        decrement = newton_decrement((info_mat @ step)[:nb], cov, m, n_e)
        share = min(n_glob / max(rows_r.sum() / 2.0, 1.0), 0.9)
        checks = [RadarCheck(iterations=it + 1, step_sigma=float(steps[i]),
                             gradient_norm=float(decrement[i]), chi2=float(chi2_r[i]),
                             dof=float(rows_r[i] * (1.0 - share)),
                             covariance_scale=float(np.max(cinfo["inflation"][i * n_e:(i + 1) * n_e])))
                  for i in range(m)]
        verdict = apply_checks(biases, checks, cfg, est)
        info = dict(summary(cinfo), radar_pairs=[(sites[a].radar_id, sites[b_].radar_id) for a, b_ in pairs],
                    plot_pairs=int(n_pairs), estimated_parameters=[BIAS_PARAMETERS[i] for i in est],
                    altitude_model=alt_report, **verdict)
        return EstimateResult(self.name, biases, info, 0.0)

    @staticmethod
    def _radar_pairs(plots, aircraft, geo):
        """Radar pairs with a common aircraft, ordered (slower scan, faster scan)."""
        ok = aircraft >= 0
        seen = {}
        for r in np.unique(plots.radar[ok]):
            seen[int(r)] = set(np.unique(aircraft[ok & (plots.radar == r)]).tolist())
        period = np.array([s.scan_period_s for s in geo.sites])
        out = []
        for i, j in combinations(sorted(seen), 2):
            if seen[i] & seen[j]:
                out.append((i, j) if period[i] >= period[j] else (j, i))
        return out

    def _pair_terms(self, ra, rb, plots, aircraft, pos, t_true, b, geo, est, span, dh_dnu=None):
        """Residuals e (n, 2), Jacobian A (n, 2, 2 n_e) w.r.t. (db_a, db_b), weights W
        (n, 2, 2), and the rows used, for the plots of radar ra paired with radar rb."""
        cfg = self.config
        good = (aircraft >= 0) & np.all(np.isfinite(pos), axis=1)
        ia = np.flatnonzero(good & (plots.radar == ra))
        ib = np.flatnonzero(good & (plots.radar == rb))
        if ia.size == 0 or ib.size < 5:
            return None
        key_b = aircraft[ib] * span + t_true[ib]
        order = np.argsort(key_b)
        ib, key_b = ib[order], key_b[order]
        key_a = aircraft[ia] * span + t_true[ia]
        ok, idx, outer = pair_plots(key_a, key_b, t_true[ib], cfg.max_pair_dt_s, cfg.max_interp_span_s)
        if not ok.any():
            return None
        ia, jb, ob = ia[ok], ib[idx[ok]], ib[outer[ok]]   # jb: (n, 3) plot rows of radar b
        tb = t_true[jb]
        w, _ = lagrange3(t_true[ia], tb[:, 0], tb[:, 1], tb[:, 2])
        p_b = np.einsum("nl,nlc->nc", w, pos[jb])
        # the velocity (the time-offset columns of A) from b's plots outside the three: the
        # derivative of the interpolant would share their noise with e (see the docstring)
        vel = (pos[ob[:, 1]] - pos[ob[:, 0]]) / (t_true[ob[:, 1]] - t_true[ob[:, 0]])[:, None]
        e = pos[ia, :2] - p_b[:, :2]
        n = ia.size
        d_a, c_a, h_a = position_sensitivity(geo, plots.radar[ia], pos[ia], vel, b[plots.radar[ia]],
                                             geo.frame, est, with_height=True)
        flat = jb.ravel()
        d_b, c_b, h_b = position_sensitivity(geo, plots.radar[flat], pos[flat], np.repeat(vel, 3, 0),
                                             b[plots.radar[flat]], geo.frame, est, with_height=True)
        d_b = d_b.reshape(n, 3, 2, -1)
        c_b = c_b.reshape(n, 3, 2, 2)
        # e(db) = e0 - D_a db_a + sum c_l D_b,l db_b  =>  A = [D_a, -sum c_l D_b,l]
        blocks = [d_a, -np.einsum("nl,nlij->nij", w, d_b)]
        if dh_dnu is not None and dh_dnu.shape[1]:
            # a nuisance change moves each plot's placed height by dh_dnu . dnu, its position
            # by (height column) x that: e(dnu) = e0 + (G_a - sum c_l G_b,l) dnu
            g_a = h_a[:, :, None] * dh_dnu[ia][:, None, :]
            g_b = (h_b[:, :, None] * dh_dnu[flat][:, None, :]).reshape(n, 3, 2, -1)
            blocks.append(-(g_a - np.einsum("nl,nlij->nij", w, g_b)))
        a_mat = np.concatenate(blocks, axis=2)
        cov = c_a + np.einsum("nl,nlij->nij", w ** 2, c_b)
        return e, a_mat, np.linalg.inv(cov), ia, jb
