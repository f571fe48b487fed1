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
position from its range and azimuth noise. Gauss-Newton over all pairs of all radar pairs
at once:

    H = sum A^T W A,   g = sum A^T W e,   db = H^+ g,    cov = s^2 H^+

(``biases_from_information``, with the sum-zero constraint on time offsets) where s^2 is
the reduced chi-square of the inliers when above 1 (model errors such as turns). Pairs
beyond ``outlier_sigma`` (Mahalanobis) are dropped after the first iteration.

Plots without altitude (primary radars) are placed at the aircraft's height reported by
the secondary radars (interpolated in time over that aircraft), else at
``default_height_m``.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from radar_bias.model.types import BIAS_PARAMETERS, PlotTable
from radar_bias.estimators.base import (EstimateResult, Estimator, EstimatorConfig,
                                        EstimatorInput, SiteFrames, Timer, bias_matrix,
                                        biases_from_information, plot_jacobians, plots_to_enu,
                                        register_estimator)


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
                         estimated):
    """Per plot, D = dp/db (n, 2, n_e): horizontal displacement of the position computed
    from the plot (at fixed reported height) per unit bias parameter, and the horizontal
    position covariance from the range/azimuth noise C (n, 2, 2).

    With z = pred(x) + H_bias b, the position p solving pred(p) = z with b ignored is
    p = x + H_pos^-1 H_bias b; the height row of H_pos (the ellipsoid normal) holds the
    height fixed. C = A diag(sigma_r^2, sigma_az^2) A^T with A the range and azimuth columns
    of H_pos^-1.
    """
    radar = np.asarray(radar, dtype=np.int64)
    h_pos, h_bias = plot_jacobians(geometry, radar, pos, velocity, bias_rows, frame)
    inv = np.linalg.inv(h_pos)
    d = np.einsum("nij,njk->nik", inv, h_bias)[:, :2, :][:, :, estimated]
    a = inv[:, :2, :2]
    s2 = np.stack([geometry.range_sigma[radar] ** 2, geometry.azimuth_sigma[radar] ** 2], axis=1)
    cov = np.einsum("nik,nk,njk->nij", a, s2, a)
    return d, cov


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
    aircraft. Returns (ok mask, (n, 3) indices)."""
    n_b = key_b_sorted.size
    ok = np.zeros(key_a.size, dtype=bool)
    idx = np.zeros((key_a.size, 3), dtype=np.int64)
    if n_b < 3 or key_a.size == 0:
        return ok, idx
    j = np.searchsorted(key_b_sorted, key_a)
    left = np.clip(j - 1, 0, n_b - 1)
    right = np.clip(j, 0, n_b - 1)
    near = np.where(np.abs(key_b_sorted[left] - key_a) <= np.abs(key_b_sorted[right] - key_a),
                    left, right)
    centre = np.clip(near, 1, n_b - 2)
    idx = centre[:, None] + np.arange(-1, 2)
    k = key_b_sorted[idx]
    # same aircraft: the key span separates aircraft by far more than max_span
    ok = (np.abs(key_b_sorted[near] - key_a) <= max_dt) & (k[:, 2] - k[:, 0] <= max_span) \
        & (np.abs(k - key_a[:, None]) <= max_span).all(axis=1)
    return ok, idx


# --------------------------------------------------------------------------- the estimator

@dataclass
class LeastSquaresConfig(EstimatorConfig):
    estimate_gain: bool = True
    estimate_time: bool = True
    max_pair_dt_s: float = 3.0      # nearest plot of the other radar within this
    max_interp_span_s: float = 30.0  # the three interpolation plots span at most this
    outlier_sigma: float = 4.0      # Mahalanobis distance beyond which a pair is dropped
    iterations: int = 4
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
        geo = SiteFrames(sites, frame)
        aircraft = data.aircraft_id
        heights = aircraft_heights(plots, aircraft, geo.reports_altitude, cfg.default_height_m)
        b = np.zeros((m, 4))
        span = 4.0 * (np.ptp(plots.time_s) + 1e3) if len(plots) else 1.0
        pairs = self._radar_pairs(plots, aircraft, geo)
        info_mat = np.zeros((m * n_e, m * n_e))
        chi2_factor, n_pairs, used = 1.0, 0, np.zeros(m, dtype=np.int64)
        for it in range(cfg.iterations):
            pos, t_true = plots_to_enu(sites, plots, frame, b, heights)
            info_mat = np.zeros((m * n_e, m * n_e))
            grad = np.zeros(m * n_e)
            chi2, dof, n_pairs = 0.0, 0, 0
            used = np.zeros(m, dtype=np.int64)
            for ra, rb in pairs:
                terms = self._pair_terms(ra, rb, plots, aircraft, pos, t_true, b, geo, est, span)
                if terms is None:
                    continue
                e, a_mat, w, ia, ib = terms
                maha = np.einsum("ni,nij,nj->n", e, w, e)
                # the first iteration starts from zero biases: no outlier test yet
                keep = maha <= 2.0 * cfg.outlier_sigma ** 2 if it else np.ones(e.shape[0], bool)
                e, a_mat, w = e[keep], a_mat[keep], w[keep]
                cols = np.r_[ra * n_e + np.arange(n_e), rb * n_e + np.arange(n_e)]
                wa = np.einsum("nij,njk->nik", w, a_mat)
                info_mat[np.ix_(cols, cols)] += np.einsum("nji,njk->ik", a_mat, wa)
                grad[cols] += np.einsum("nji,nj->i", wa, e)
                chi2 += float(np.sum(maha[keep]))
                dof += 2 * int(keep.sum())
                n_pairs += int(keep.sum())
                used[ra] += int(np.unique(ia[keep]).size)
                used[rb] += int(np.unique(ib[keep].ravel()).size)
            eta = info_mat @ b[:, est].ravel() + grad
            biases, cinfo = biases_from_information(sites, np.arange(m), est, info_mat, eta=eta,
                                                    config=cfg, plots_used=used)
            b = np.array([x.vector() for x in biases])
            chi2_factor = max(1.0, chi2 / max(dof - m * n_e, 1))
        # final covariance with the reduced chi-square of the inliers
        eta = info_mat @ b[:, est].ravel()
        biases, cinfo = biases_from_information(sites, np.arange(m), est, info_mat / chi2_factor,
                                                eta=eta / chi2_factor, config=cfg,
                                                plots_used=used)
        info = dict(cinfo, radar_pairs=[(sites[a].radar_id, sites[b_].radar_id) for a, b_ in pairs],
                    plot_pairs=int(n_pairs), chi2_factor=float(chi2_factor),
                    estimated_parameters=[BIAS_PARAMETERS[i] for i in est])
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

    def _pair_terms(self, ra, rb, plots, aircraft, pos, t_true, b, geo, est, span):
        """Residuals e (n, 2), Jacobian A (n, 2, 2 n_e) w.r.t. (db_a, db_b), weights W
        (n, 2, 2), and the rows used, for the plots of radar ra paired with radar rb."""
        cfg = self.config
        good = (aircraft >= 0) & np.all(np.isfinite(pos), axis=1)
        ia = np.flatnonzero(good & (plots.radar == ra))
        ib = np.flatnonzero(good & (plots.radar == rb))
        if ia.size == 0 or ib.size < 3:
            return None
        key_b = aircraft[ib] * span + t_true[ib]
        order = np.argsort(key_b)
        ib, key_b = ib[order], key_b[order]
        key_a = aircraft[ia] * span + t_true[ia]
        ok, idx = pair_plots(key_a, key_b, t_true[ib], cfg.max_pair_dt_s, cfg.max_interp_span_s)
        if not ok.any():
            return None
        ia, jb = ia[ok], ib[idx[ok]]                      # jb: (n, 3) plot rows of radar b
        tb = t_true[jb]
        w, dw = lagrange3(t_true[ia], tb[:, 0], tb[:, 1], tb[:, 2])
        p_b = np.einsum("nl,nlc->nc", w, pos[jb])
        vel = np.einsum("nl,nlc->nc", dw, pos[jb])
        e = pos[ia, :2] - p_b[:, :2]
        n = ia.size
        d_a, c_a = position_sensitivity(geo, plots.radar[ia], pos[ia], vel, b[plots.radar[ia]],
                                        geo.frame, est)
        flat = jb.ravel()
        d_b, c_b = position_sensitivity(geo, plots.radar[flat], pos[flat], np.repeat(vel, 3, 0),
                                        b[plots.radar[flat]], geo.frame, est)
        d_b = d_b.reshape(n, 3, 2, -1)
        c_b = c_b.reshape(n, 3, 2, 2)
        # e(db) = e0 - D_a db_a + sum c_l D_b,l db_b  =>  A = [D_a, -sum c_l D_b,l]
        a_mat = np.concatenate([d_a, -np.einsum("nl,nlij->nij", w, d_b)], axis=2)
        cov = c_a + np.einsum("nl,nlij->nij", w ** 2, c_b)
        return e, a_mat, np.linalg.inv(cov), ia, jb
