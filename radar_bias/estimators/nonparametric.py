"""Nonparametric estimator (seed section 3): bias fields of least mean-square Lipschitz
constant consistent with the data.

1. Smoothed tracks (``data.smoothed``, or smoothed here per radar and aircraft) are
   resampled on a common time grid (``resample_common_grid``); a group Z(t) is the set of
   simultaneous smoothed plots of one aircraft by two or more radars.
2. Uncertainty set F(Z(t)). Radar i's smoothed plot, corrected by its biases
   beta_i = (dr_i, da_i) and time offset dt_i, must be the same horizontal position x for
   every radar of the group. To first order (D_i = dp/d(dr, da, dt), ``position_sensitivity``;
   the dt column is -v):

       y_i - D_i beta_i = x     for all i in the group,

   an affine set in beta once x is eliminated. Its quadratic form (weights W_i = inverse
   horizontal covariance of the smoothed plot plus a floor), with S = sum W_i and
   U = sum W_i D_i (embedded in the columns of radar i),

       Q_g(beta) = sum_i |y_i - D_i beta_i|^2_{W_i} - |sum_i W_i (y_i - D_i beta_i)|^2_{S^-1}
                 = beta^T A_g beta - 2 c_g^T beta + const,
       A_g = blockdiag(D_i^T W_i D_i) - U^T S^-1 U,

   is zero exactly on F(Z(t)). Altitude is known for secondary radars (their smoothed
   altitude; primary plots take the group's secondary altitude).
3. F(x_n) on a regular grid (``grid_spacing_m``): the group forms summed with bilinear
   (tent) kernel weights onto the four nodes around the group,
   A_n = sum_g k_n(x_g) A_g, c_n likewise.
4. The smoothest field in those sets: over the node values b_n (dr_i, da_i of every radar)
   and the global time offsets dt,

       minimise  sum_n Q_n(b_n, dt)  +  sum_{edges n~n'} |b_n - b_n'|^2 / sigma_s^2
                 + (sum_i dt_i)^2 / sigma_0^2

   where azimuth differences are counted as displacements at ``azimuth_scale_m`` and
   sigma_s (``smoothness_sigma_m``) is the expected bias change between neighbouring nodes.
   The data forms carry their full information, so in every direction the data determine
   the solution stays in F(x_n) (the seed's constraint) and only the directions F leaves
   free (the common displacement of a group) are chosen by the discrete mean-square
   Lipschitz constant sum |b_n - b_n'|^2 / d^2. A convex quadratic problem: one sparse
   symmetric system, solved with scipy.sparse.linalg.spsolve; the biases are re-linearised
   at the solution and the solve repeated (``iterations``).

Output: ``info["field"]`` a ``BiasField`` (radar_bias.core.fieldio; written to
``field_path`` when set), and per radar the support-weighted mean of its field as the
BiasEstimate (range_offset_m, azimuth_offset_rad; time_offset_s with the sum-zero
convention; range gain 0: the field absorbs it). The covariance of those means is
w^T N^-1 w with N the system's matrix (the posterior precision with the smoothness term as
a Gaussian prior). A radar is valid when some node has at least ``min_support``
kernel-weighted groups with it and its sigmas are within the config's limits.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from radar_bias.core.fieldio import BiasField, save_field
from radar_bias.core.model import BIAS_PARAMETERS, PlotTable, RadarBias
from radar_bias.estimators.base import (AZIMUTH_OFFSET, RANGE_OFFSET, TIME_OFFSET,
                                        EstimateResult, Estimator, EstimatorConfig,
                                        EstimatorInput, SiteFrames, Timer, plots_to_enu,
                                        register_estimator, segment_tracks)
from radar_bias.estimators.least_squares import position_sensitivity


@dataclass
class NonparametricConfig(EstimatorConfig):
    estimate_time: bool = True
    grid_spacing_m: float = 25000.0
    grid_step_s: float = 5.0            # common time grid of the smoothed tracks
    smoothness_sigma_m: float = 30.0    # expected bias change between neighbouring nodes
    azimuth_scale_m: float = 100000.0   # azimuth offsets weighed as displacements at this range
    position_sigma_floor_m: float = 20.0  # added to the smoothed plots' sigma (model error)
    iterations: int = 2
    min_support: float = 20.0
    max_track_gap_s: float = 60.0       # when smoothing here: a longer gap splits a track
    default_height_m: float = 8000.0
    field_path: str = ""                # write the field here (.npz or .json) when set

    def validate(self):
        super().validate()
        if not (self.grid_spacing_m > 0 and self.grid_step_s > 0 and self.smoothness_sigma_m > 0
                and self.azimuth_scale_m > 0 and self.position_sigma_floor_m >= 0):
            raise ValueError("grid_spacing_m, grid_step_s, smoothness_sigma_m, azimuth_scale_m "
                             "must be > 0 and position_sigma_floor_m >= 0")
        if self.iterations < 1:
            raise ValueError("iterations must be >= 1")


def smooth_by_aircraft(data: EstimatorInput, max_gap_s: float):
    """Smoothed tracks when the input has none: one track per radar, aircraft and
    gap-free stretch, smoothed by the tracking chain's RTS smoother."""
    from radar_bias.core.chain import TrackedData, TrackingConfig
    from radar_bias.core.smoothing import smooth_tracks
    m = len(data.sites)
    air = data.aircraft_id
    key = np.where(air >= 0, air * m + data.plots.radar, -1)
    track_id = segment_tracks(key, data.plots.time_s, max_gap_s)
    tracked = TrackedData(data.sites, data.plots, track_id, air, data.frame)
    return smooth_tracks(tracked, TrackingConfig())


def track_velocity(track_id, time_s, enu):
    """Velocity of each grid row by finite differences along its track (central inside,
    one-sided at the ends; zero for a track of one row)."""
    order = np.lexsort((time_s, track_id))
    t, p, k = time_s[order], enu[order], track_id[order]
    n = t.size
    vel = np.zeros((n, 3))
    if n < 2:
        return vel
    same = k[1:] == k[:-1]
    fwd = np.zeros((n, 3))
    dt = np.where(same, t[1:] - t[:-1], 1.0)
    step = (p[1:] - p[:-1]) / dt[:, None]
    has_next = np.r_[same, False]
    has_prev = np.r_[False, same]
    fwd[:-1] = step
    bwd = np.zeros((n, 3))
    bwd[1:] = step
    both = has_next & has_prev
    vel = np.where(both[:, None], 0.5 * (fwd + bwd),
                   np.where(has_next[:, None], fwd, np.where(has_prev[:, None], bwd, 0.0)))
    out = np.zeros_like(vel)
    out[order] = vel
    return out


class NodeGrid:
    """Regular grid of nodes over the horizontal plane with bilinear (tent) weights."""

    def __init__(self, xy, spacing):
        lo = np.floor(xy.min(axis=0) / spacing) * spacing
        hi = np.ceil(xy.max(axis=0) / spacing) * spacing
        hi = np.maximum(hi, lo + spacing)
        self.east = np.arange(lo[0], hi[0] + 0.5 * spacing, spacing)
        self.north = np.arange(lo[1], hi[1] + 0.5 * spacing, spacing)
        self.spacing = spacing
        self.nx, self.ny = self.east.size, self.north.size
        self.n = self.nx * self.ny

    def weights(self, xy):
        """Sparse (n_nodes, n_points) matrix of bilinear weights (columns sum to 1)."""
        fx = (xy[:, 0] - self.east[0]) / self.spacing
        fy = (xy[:, 1] - self.north[0]) / self.spacing
        ix = np.clip(np.floor(fx).astype(np.int64), 0, self.nx - 2)
        iy = np.clip(np.floor(fy).astype(np.int64), 0, self.ny - 2)
        ux, uy = np.clip(fx - ix, 0, 1), np.clip(fy - iy, 0, 1)
        rows = np.concatenate([iy * self.nx + ix, iy * self.nx + ix + 1,
                               (iy + 1) * self.nx + ix, (iy + 1) * self.nx + ix + 1])
        vals = np.concatenate([(1 - ux) * (1 - uy), ux * (1 - uy), (1 - ux) * uy, ux * uy])
        cols = np.tile(np.arange(xy.shape[0]), 4)
        return sp.csr_matrix((vals, (rows, cols)), shape=(self.n, xy.shape[0]))

    def edges(self):
        """Pairs of 4-neighbouring nodes (all at distance ``spacing``)."""
        idx = np.arange(self.n).reshape(self.ny, self.nx)
        right = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], axis=1)
        up = np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], axis=1)
        return np.concatenate([right, up])


@register_estimator
class NonparametricEstimator(Estimator):
    name = "nonparametric"
    config_class = NonparametricConfig

    def estimate(self, data: EstimatorInput) -> EstimateResult:
        with Timer() as timer:
            out = self._estimate(data)
        out.seconds = timer.seconds
        return out

    # ------------------------------------------------------------------ preparation
    def _groups(self, data: EstimatorInput, geo: SiteFrames):
        """Grid rows of groups seen by >= 2 radars, with heights and velocities."""
        from radar_bias.core.smoothing import resample_common_grid
        cfg = self.config
        smoothed = data.smoothed
        if smoothed is None or not len(smoothed):
            smoothed = smooth_by_aircraft(data, cfg.max_track_gap_s)
        g = resample_common_grid(smoothed, cfg.grid_step_s, min_radars=2)
        radar = np.asarray(g.radar, dtype=np.int64)
        ng = int(g.group.max()) + 1 if len(g) else 0
        # height: secondary radars' smoothed altitude; primary rows take the group's mean
        sec = geo.reports_altitude[radar] & np.isfinite(g.altitude_m)
        s_h = np.bincount(g.group, np.where(sec, g.altitude_m, 0.0), minlength=ng)
        c_h = np.bincount(g.group, sec.astype(float), minlength=ng)
        group_h = np.where(c_h > 0, s_h / np.maximum(c_h, 1), np.nan)
        own = np.where(np.isfinite(g.altitude_m), g.altitude_m, cfg.default_height_m)
        height = np.where(sec, g.altitude_m, np.where(np.isfinite(group_h[g.group]),
                                                     group_h[g.group], own))
        vel = track_velocity(g.track_id, g.time_s, g.enu)
        return g, radar, ng, height, vel

    # ------------------------------------------------------------------ estimate
    def _estimate(self, data: EstimatorInput) -> EstimateResult:
        cfg = self.config
        sites, frame = data.sites, data.frame
        m = len(sites)
        geo = SiteFrames(sites, frame)
        g, radar, ng, height, vel = self._groups(data, geo)
        if ng == 0:
            return self._empty(sites)
        gpos = np.zeros((ng, 2))
        np.add.at(gpos, g.group, g.enu[:, :2])
        gpos /= np.bincount(g.group, minlength=ng)[:, None]
        grid = NodeGrid(gpos, cfg.grid_spacing_m)
        kern = grid.weights(gpos)                          # (nodes, groups)
        n_nodes = grid.n
        est_time = cfg.estimate_time
        field = np.zeros((n_nodes, m, 2))                  # (dr, da) per node and radar
        dt = np.zeros(m)
        cov_floor = cfg.position_sigma_floor_m ** 2 * np.eye(2)
        weight = np.linalg.inv(g.cov[:, :2, :2] + cov_floor)
        table_cols = dict(radar=radar, time_s=g.time_s, altitude_m=height)
        # support: kernel-weighted count of groups per node and radar
        onehot = sp.csr_matrix((np.ones(len(g)), (g.group, radar)), shape=(ng, m))
        support = np.asarray((kern @ onehot).todense())    # (nodes, m)
        n_unknowns = n_nodes * m * 2 + m
        for _ in range(cfg.iterations):
            # current bias at each row: field interpolated at the group's position
            beta_rows = np.zeros((len(g), 2))
            kt = kern.T.tocsr()
            for i in range(m):
                sel = radar == i
                if sel.any():
                    beta_rows[sel] = (kt @ field[:, i, :])[g.group[sel]]
            corr = PlotTable.from_arrays(range_m=g.range_m - beta_rows[:, 0],
                                         azimuth_rad=np.mod(g.azimuth_rad - beta_rows[:, 1], 2 * np.pi),
                                         **table_cols)
            pos = plots_to_enu(sites, corr, frame, None, height)[0]
            pos[:, :2] += vel[:, :2] * dt[radar][:, None]  # y(tau) = x(tau) - v dt
            sens, _ = position_sensitivity(geo, radar, pos, vel, np.zeros((len(g), 4)), frame,
                                           [RANGE_OFFSET, AZIMUTH_OFFSET, TIME_OFFSET])
            if not est_time:
                sens[:, :, 2] = 0.0
            beta_full = np.c_[beta_rows, dt[radar]]
            y = pos[:, :2] + np.einsum("nij,nj->ni", sens, beta_full)   # total-bias form
            a_node, c_node = self._node_forms(g.group, radar, ng, m, y, sens, weight, kern)
            mat, rhs = self._system(a_node, c_node, grid, m, est_time, support.sum(axis=0) > 0)
            sol = spla.spsolve(mat.tocsc(), rhs)
            field = sol[:n_nodes * m * 2].reshape(n_nodes, m, 2)
            dt = sol[n_nodes * m * 2:] if est_time else np.zeros(m)
        return self._result(sites, grid, field, dt, support, mat, n_unknowns, len(g), ng,
                            radar, frame)

    @staticmethod
    def _node_forms(group, radar, ng, m, y, sens, weight, kern):
        """Group quadratic forms A_g (3m x 3m), c_g (3m) summed onto the nodes."""
        n = y.shape[0]
        p = 3 * m
        wd = np.einsum("nij,njk->nik", weight, sens)                 # W_i D_i (n, 2, 3)
        wy = np.einsum("nij,nj->ni", weight, y)                      # W_i y_i
        # embedded in the group's 3m columns: columns 3 i .. 3 i + 2
        cols = 3 * radar[:, None] + np.arange(3)
        u = np.zeros((ng, 2, p))
        np.add.at(u, (group[:, None, None], np.arange(2)[None, :, None], cols[:, None, :]), wd)
        s = np.zeros((ng, 2, 2))
        np.add.at(s, group, weight)
        sy = np.zeros((ng, 2))
        np.add.at(sy, group, wy)
        blocks = np.einsum("nji,njk->nik", sens, wd)                  # D^T W D (n, 3, 3)
        a = np.zeros((ng, p, p))
        np.add.at(a, (group[:, None, None], cols[:, :, None], cols[:, None, :]), blocks)
        c = np.zeros((ng, p))
        np.add.at(c, (group[:, None], cols), np.einsum("nji,nj->ni", sens, wy))
        s_inv = np.linalg.inv(s)
        a -= np.einsum("nji,njk,nkl->nil", u, s_inv, u)
        c -= np.einsum("nji,njk,nk->ni", u, s_inv, sy)
        a_node = (kern @ a.reshape(ng, p * p)).reshape(-1, p, p)
        c_node = kern @ c
        return a_node, c_node

    def _system(self, a_node, c_node, grid, m, est_time, has_data):
        """Sparse normal matrix and right-hand side over (node fields, time offsets)."""
        cfg = self.config
        n_nodes = grid.n
        p = 3 * m
        n_field = n_nodes * m * 2
        # global column of (node, radar, parameter): dr, da at the node; dt global
        local = np.arange(p)
        radar_of, par_of = local // 3, local % 3
        node_idx = np.arange(n_nodes)[:, None]
        col = np.where(par_of[None, :] < 2, node_idx * (2 * m) + 2 * radar_of[None, :] + par_of[None, :],
                       n_field + radar_of[None, :])                  # (nodes, p)
        rr = np.broadcast_to(col[:, :, None], a_node.shape).ravel()
        cc = np.broadcast_to(col[:, None, :], a_node.shape).ravel()
        n_unk = n_field + m
        data_mat = sp.csr_matrix((a_node.ravel(), (rr, cc)), shape=(n_unk, n_unk))
        rhs = np.bincount(col.ravel(), c_node.ravel(), minlength=n_unk)
        # smoothness: sum over edges and radars of |b_n - b_n'|^2 / sigma_s^2, azimuth scaled
        e = grid.edges()
        n_e = e.shape[0]
        scale = np.array([1.0, cfg.azimuth_scale_m]) / cfg.smoothness_sigma_m
        rows, cols, vals = [], [], []
        for i in range(m):
            for k in range(2):
                r = (i * 2 + k) * n_e + np.arange(n_e)
                rows += [r, r]
                cols += [e[:, 0] * 2 * m + 2 * i + k, e[:, 1] * 2 * m + 2 * i + k]
                vals += [np.full(n_e, scale[k]), np.full(n_e, -scale[k])]
        diff = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(2 * m * n_e, n_unk))
        mat = data_mat + diff.T @ diff
        # a whisper of ridge keeps a radar without any data (values then zero) solvable
        # (per parameter kind: metres and radians differ by orders of magnitude)
        diag_f = mat.diagonal()[:n_field].reshape(n_nodes, m, 2)
        ridge = np.broadcast_to(1e-9 * np.maximum(diag_f.max(axis=(0, 1)), 1e-30),
                                diag_f.shape).ravel()
        # time offsets: sum zero over the radars with data (the common offset is
        # unobservable); radars without data, or all when not estimated: pinned at zero
        tcols = n_field + np.arange(m)
        gauge = np.zeros(n_unk)
        gauge[tcols[has_data]] = 1.0
        g = sp.csr_matrix(gauge)
        tscale = 1e6 * max(1.0, float(np.abs(data_mat.diagonal()[tcols]).max()))
        mat = mat + (g.T @ g) * tscale
        pinned = np.ones(m) if not est_time else (~has_data).astype(float)
        mat = mat + sp.diags(np.r_[np.zeros(n_field), pinned] * tscale)
        mat = mat + sp.diags(np.r_[ridge, np.zeros(m)])
        return mat, rhs

    def _result(self, sites, grid, field, dt, support, mat, n_unknowns, n_rows, ng, radar,
                frame):
        cfg = self.config
        m = len(sites)
        n_nodes = grid.n
        n_field = n_nodes * m * 2
        supported = support >= cfg.min_support                    # (nodes, m)
        # mean field per radar over its supported nodes (support-weighted): linear functionals
        funcs = np.zeros((n_unknowns, 3 * m))
        for i in range(m):
            w = np.where(supported[:, i], support[:, i], 0.0)
            if w.sum() > 0:
                w = w / w.sum()
            for k in range(2):
                funcs[np.arange(n_nodes) * 2 * m + 2 * i + k, 3 * i + k] = w
            funcs[n_field + i, 3 * i + 2] = 1.0
        lu = spla.splu(mat.tocsc())
        cov_all = funcs.T @ lu.solve(funcs)
        means = funcs.T @ np.r_[field.ravel(), dt]
        biases = []
        limits = cfg.max_sigmas
        for i, s in enumerate(sites):
            sl = slice(3 * i, 3 * i + 3)
            c3 = cov_all[sl, sl]
            params = [0, 2, 3] if cfg.estimate_time else [0, 2]
            c4 = np.zeros((4, 4))
            c4[np.ix_([0, 2, 3], [0, 2, 3])] = c3
            if not cfg.estimate_time:
                c4[3, :] = c4[:, 3] = 0.0
            sig = np.sqrt(np.maximum(np.diag(c4)[params], 0.0))
            valid = bool(supported[:, i].any() and np.all(sig <= limits[params]))
            vec = means[sl] if valid else np.zeros(3)
            biases.append(RadarBias(s.radar_id, range_offset_m=float(vec[0]), range_gain=0.0,
                                    azimuth_offset_rad=float(vec[1]),
                                    time_offset_s=float(vec[2]) if cfg.estimate_time else 0.0,
                                    valid=valid, covariance=c4 if valid else np.zeros((4, 4)),
                                    plots_used=int(np.count_nonzero(radar == i))))
        shape = (m, grid.ny, grid.nx)
        bf = BiasField(radar_ids=[s.radar_id for s in sites], frame=frame, east_m=grid.east,
                       north_m=grid.north,
                       range_offset_m=field[:, :, 0].T.reshape(shape),
                       azimuth_offset_rad=field[:, :, 1].T.reshape(shape),
                       support=support.T.reshape(shape), method=self.name)
        if cfg.field_path:
            save_field(bf, cfg.field_path)
        est = [RANGE_OFFSET, AZIMUTH_OFFSET] + ([TIME_OFFSET] if cfg.estimate_time else [])
        info = {"field": bf, "grid_nodes": int(n_nodes), "groups": int(ng),
                "grid_rows": int(n_rows), "time_offset_s": dt.tolist(),
                "estimated_parameters": [BIAS_PARAMETERS[k] for k in est]}
        return EstimateResult(self.name, biases, info, 0.0)

    def _empty(self, sites):
        return EstimateResult(self.name, [RadarBias(s.radar_id, valid=False) for s in sites],
                              {"field": None, "groups": 0}, 0.0)
