"""Geometric, time-free estimator (seed section 2).

For a pair of radars (a, b) the track pieces of every aircraft, projected on the local
horizontal plane (the common ENU frame), form two figures of line segments. Radar a (the
one with the longer scan period) supplies sample points, its plots; radar b supplies
polylines through its plots (raw, or its smoothed track points when the input has them).
A sample point p is compared with the nearest segment of b's polyline of the same aircraft:
q the nearest point on the segment, n the segment's unit normal, and the point-to-line
distance

    d = n . (p - q).

Per spatial cell (``cell_size_m`` squares, by sample-point position) the shift s_c that
overlays the two figures is found as in point-to-line ICP: with the correspondences of the
shifted points p - s_c, minimise sum_k w_k (d_k - n_k . s_c)^2, i.e.

    N_c s_c = sum_k w_k n_k n_k^T (p_k - q_k),    N_c = sum_k w_k n_k n_k^T,

and repeat. N_c (2 x 2) is the cell's information: a cell whose segments are all parallel
determines only the cross-track component of s_c (s_c is then the minimum-norm solution).
The shifts over the cells are the pair's difference field (``info["difference_field"]``,
from the first pass, i.e. of the uncorrected data).

The difference field is linear in the biases: a plot's computed position moves by
D b (D = dp/db, 2 x n_e per plot, ``position_sensitivity``), so to first order

    d_k = n_k^T D_a(p_k) db_a - n_k^T D_b(q_k) db_b + noise,

with D_b(q) interpolated along the segment. All pairs and cells go into one weighted
least squares over the range offsets (and gains) and azimuth offsets of all radars,
using each point's own geometry (the cell's quadratic form without the approximation of
one geometry per cell). Gauss-Newton: positions are recomputed with the biases removed,
the ICP and the solve repeated. Weights w = 1/sigma^2 with sigma^2 = n^T (C_a + C_b) n
from the plots' range/azimuth noise, Huber-downweighted beyond ``huber_k`` sigma and
dropped beyond ``outlier_sigma``; covariance = s^2 H^+ with s the robust residual scale
(when above 1).

Two second-order effects of noise on a curved track matter at Cramer-Rao precision
(paris-adsb.yaml: terminal-area turns; they biased range offsets and gains by 4-6 sigma):

- radar b's vertices zigzag with their noise, which a nearest-segment distance treats
  non-linearly; each vertex is replaced by a local quadratic fit along the polyline
  (``smooth_figure``, time-free, ``polyline_half_window``), which keeps turns;
- a point scattered along a curved track lies on average sigma_t^2 kappa / 2 outside it,
  for radar a's points and b's vertices alike, and a chord lies inside its arc:
  ``curvature_bias`` gives the expected distance, removed from every d
  (``curvature_correction``).

A third second-order effect is errors in variables: a row n^T D(x) taken at the noisy
plot (x = p) moves with the plot's cross-track error, as d does, so E[row d] carries the
plot's cross-track variance (for a range gain about sigma_a^2 per point; on paris-adsb.yaml
PAR_SW's range offset -0.4 and gain +0.6 Cramer-Rao sigma from PAR_SW's own noise alone,
and as much again from the polylines' noise at q). Both radars' rows are taken at the fused
cross-track position p* = p - alpha d n, alpha = sigma_a^2 / (sigma_a^2 + sigma_q^2), whose
error is uncorrelated with d (``fused_positions``, ``fused_rows``). Correspondences seen
above ``max_elevation_deg`` from either radar (the cone over a site, where a horizontal
position moves tan(elevation) metres per metre of height error) are not used.

The weight of a row counts the polyline's noise by its share over the track, not at the
foot alone (``effective_polyline_variance``, ``polyline_share``): the smoothed vertices
share their raw vertices' noise, so the feet of sample points fewer than a smoothing window
apart have correlated errors; with rho polyline vertices per sample point the row's
variance is n^T C_a n + max(n^T C_q n, n^T C_b,raw n / rho). Weighted with the smoothed
n^T C_q n as if independent, rows against a dense polyline were overweighted relative to
the others, and the cluster sandwich then raised the sigmas (paris-adsb.yaml seed 0: PAR_N's
and PAR_E_PSR's published gain sigmas 2.70 and 2.52 Cramer-Rao sigmas, 2.56 and 2.36 so
weighted). A plot of the slower radar is a sample point in several pairs; weighting those
rows jointly (``plot_blocks``, Cov(d_i, d_j) = n_i^T C_a n_j) takes that plot's noise out of
the difference of two polylines, but that difference then carries the polylines' own
correlated errors and model errors (the noise-free paris-adsb.yaml PAR_E_PSR gain -0.58
Cramer-Rao sigma, from 0.3), and the sandwich inflates the other radars: off.

Plot times are never used as times: only the order of a radar's plots (to join them into
polylines, which a time-stamp offset does not change) and, for plots without altitude,
the aircraft's height interpolated from the secondary radars. Time offsets are therefore
neither needed nor estimated (reported 0 with zero covariance).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.spatial import cKDTree

from radar_bias.model.types import BIAS_PARAMETERS, PlotTable, RadarBias
from radar_bias.estimators.base import (EstimateResult, Estimator, EstimatorConfig,
                                        EstimatorInput, SiteFrames, Timer,
                                        combined_estimate, plots_to_enu,
                                        register_estimator, resolve_biases, summary, TIME_OFFSET)
from radar_bias.estimators.altitude import choose_altitude_model, nuisance_count
from radar_bias.estimators.checks import RadarCheck, apply_checks, newton_decrement, step_in_sigmas
from radar_bias.estimators.least_squares import (placement_altitudes, placement_heights,
                                                 position_sensitivity)

POLYLINE_SOURCES = ("raw", "smoothed")
LOG = logging.getLogger(__name__)


@dataclass
class GeometricConfig(EstimatorConfig):
    estimate_gain: bool = True
    cell_size_m: float = 20000.0
    polylines: str = "smoothed"       # radar b's figure: "smoothed" track points if given, else raw
    max_segment_m: float = 8000.0     # a longer step between consecutive points breaks the polyline
    max_distance_m: float = 3000.0    # correspondence gate before the first shift is known
    huber_k: float = 2.0
    outlier_sigma: float = 4.0
    icp_iterations: int = 5           # in the first pass; later passes start aligned and use 2
    iterations: int = 6               # Gauss-Newton passes at most (stops when no parameter moves 0.02 sigma)
    min_points_per_cell: int = 5      # fewer keep the cell's shift at zero (still used in the solve)
    default_height_m: float = 8000.0
    polyline_half_window: int = 3      # local quadratic fit of radar b's vertices over +-3 (0: raw chords)
    curvature_correction: bool = True  # remove the expected distance of noisy points to a curved track
    fused_rows: bool = True            # sensitivities at the fused cross-track position, not at the plot
    max_elevation_deg: float = 45.0    # correspondences seen steeper from either radar are not used
    effective_polyline_variance: bool = True  # polyline noise in a weight by its share over the track
    plot_blocks: bool = False          # rows sharing a sample plot (several pairs) weighted jointly

    def validate(self):
        super().validate()
        if self.polylines not in POLYLINE_SOURCES:
            raise ValueError(f"polylines must be one of {POLYLINE_SOURCES}")
        if not (self.cell_size_m > 0 and self.max_segment_m > 0 and self.max_distance_m > 0
                and self.huber_k > 0 and self.outlier_sigma > 0):
            raise ValueError("cell_size_m, max_segment_m, max_distance_m, huber_k and "
                             "outlier_sigma must be > 0")
        if self.icp_iterations < 1 or self.iterations < 1:
            raise ValueError("icp_iterations and iterations must be >= 1")
        if self.polyline_half_window < 0:
            raise ValueError("polyline_half_window must be >= 0")
        if not 0.0 < self.max_elevation_deg <= 90.0:
            raise ValueError("max_elevation_deg must be in (0, 90]")

    @property
    def estimated_parameters(self):
        # time-free: the time offset is never estimated, whatever estimate_time says
        return [p for p in super().estimated_parameters if p != TIME_OFFSET]


# --------------------------------------------------------------------------- figures

@dataclass
class Figure:
    """One radar's polylines: vertices sorted by (aircraft, order along the track).

    seg_ok[k]: vertices k and k+1 are joined by a segment; piece_start/piece_end: the
    vertex is the first/last of its polyline.
    """

    xy: np.ndarray          # (nv, 2)
    aircraft: np.ndarray    # (nv,)
    sens: np.ndarray        # (nv, 2, n_e)  dp/db
    cov: np.ndarray         # (nv, 2, 2)
    seg_ok: np.ndarray      # (nv,) bool, last entry False
    piece_start: np.ndarray
    piece_end: np.ndarray


def make_figure(xy, aircraft, sens, cov, max_segment_m) -> Figure:
    """Join consecutive vertices of one aircraft into polylines, breaking at steps longer
    than ``max_segment_m`` (missed detections, coverage gaps) and at zero-length steps."""
    nv = xy.shape[0]
    step = np.hypot(*(np.diff(xy, axis=0).T)) if nv > 1 else np.zeros(0)
    seg_ok = np.zeros(nv, dtype=bool)
    if nv > 1:
        seg_ok[:-1] = (aircraft[1:] == aircraft[:-1]) & (step <= max_segment_m) & (step > 0)
    piece_start = np.r_[True, ~seg_ok[:-1]] if nv else np.zeros(0, bool)
    piece_end = ~seg_ok
    return Figure(xy, aircraft, sens, cov, seg_ok, piece_start, piece_end)


def smooth_figure(fig: Figure, half_window: int) -> Figure:
    """The polylines with each vertex replaced by a local quadratic fit through its
    neighbours (time-free: the fit is in the chord length along the polyline, not in time).

    For vertex i and the vertices j of its polyline piece with |j - i| <= half_window, with
    s_j the chord length from i, the quadratic x(s) = c0 + c1 s + c2 s^2 fitted by least
    squares gives the smoothed vertex c0 = sum_j a_ij x_j, a linear map of the vertices, so

        xy' = A xy,   sens' = A sens,   cov'_i = sum_j a_ij^2 C_j

    (the covariance of one vertex; neighbours become correlated). A quadratic keeps a
    circle's curvature to second order, so turns are not cut while the zigzag of vertex
    noise -- which a nearest-segment distance treats non-linearly -- shrinks. Pieces with
    fewer than 3 vertices fall back to a straight line or the vertex itself."""
    nv = fig.xy.shape[0]
    if half_window < 1 or nv < 3:
        return fig
    piece = np.cumsum(fig.piece_start) - 1
    step = np.r_[np.hypot(*(np.diff(fig.xy, axis=0).T)), 0.0]
    chord = np.r_[0.0, np.cumsum(np.where(fig.seg_ok, step, 0.0))[:-1]]
    offs = np.arange(-half_window, half_window + 1)
    j = np.arange(nv)[:, None] + offs[None, :]
    jc = np.clip(j, 0, nv - 1)
    inside = (j >= 0) & (j < nv) & (piece[jc] == piece[:, None])
    ds = np.where(inside, chord[jc] - chord[:, None], 0.0)
    scale = np.maximum(np.max(np.abs(ds), axis=1, keepdims=True), 1.0)
    x = ds / scale
    w = inside.astype(float)
    design = np.stack([np.ones_like(x), x, x * x], axis=-1)           # (nv, K, 3)
    normal = np.einsum("nk,nkp,nkq->npq", w, design, design)
    count = inside.sum(axis=1)
    # degree per vertex: 2 with >= 3 points, else 1 with 2, else the vertex itself
    degree = np.where(count >= 3, 2, np.where(count == 2, 1, 0))
    normal = normal + np.einsum("n,pq->npq", 1e-9 * np.ones(nv), np.eye(3))
    for deg in (0, 1):    # drop the unused columns for low-degree vertices
        sel = degree == deg
        normal[np.ix_(sel, np.arange(deg + 1, 3), np.arange(3))] = 0.0
        normal[np.ix_(sel, np.arange(3), np.arange(deg + 1, 3))] = 0.0
        for c in range(deg + 1, 3):
            normal[sel, c, c] = 1.0
    mask_cols = (np.arange(3)[None, :] <= degree[:, None]).astype(float)
    e0 = np.linalg.solve(normal, np.tile(np.array([1.0, 0.0, 0.0]), (nv, 1))[..., None])[..., 0]
    a = np.einsum("nkp,np,nk->nk", design * mask_cols[:, None, :], e0, w)
    xy = np.einsum("nk,nkc->nc", a, fig.xy[jc])
    sens = np.einsum("nk,nkce->nce", a, fig.sens[jc])
    cov = np.einsum("nk,nkij->nij", a ** 2, fig.cov[jc])
    out = Figure(xy, fig.aircraft, sens, cov, fig.seg_ok, fig.piece_start, fig.piece_end)
    out.cov_raw = fig.cov
    return out


def nearest_segments(points, point_aircraft, fig: Figure, tree: cKDTree, group_sep: float):
    """For each point, the nearest segment of the same aircraft's polylines.

    Candidates are the segments adjacent to the two nearest vertices (the nearest point of a
    near-straight polyline lies on one of them). Returns a dict with segment start index s,
    parameter u in [0, 1], nearest point q, unit normal n, signed distance d = n.(p - q),
    and ``ok`` (a segment was found and the foot is not beyond a polyline's end).
    """
    npts = points.shape[0]
    nv = fig.xy.shape[0]
    k = min(2, nv)
    query = np.c_[points, point_aircraft * group_sep]
    _, vi = tree.query(query, k=k)
    vi = vi.reshape(npts, k)
    cand = np.concatenate([vi - 1, vi], axis=1)
    valid = (cand >= 0) & (cand < nv - 1)
    cand = np.clip(cand, 0, max(nv - 2, 0))
    valid &= fig.seg_ok[cand] & (fig.aircraft[cand] == point_aircraft[:, None])
    a = fig.xy[cand]
    dvec = fig.xy[np.minimum(cand + 1, nv - 1)] - a
    len2 = np.einsum("nkc,nkc->nk", dvec, dvec)
    len2 = np.where(len2 > 0, len2, 1.0)
    u = np.clip(np.einsum("nkc,nkc->nk", points[:, None, :] - a, dvec) / len2, 0.0, 1.0)
    q = a + u[..., None] * dvec
    dist2 = np.einsum("nkc,nkc->nk", points[:, None, :] - q, points[:, None, :] - q)
    dist2 = np.where(valid, dist2, np.inf)
    best = np.argmin(dist2, axis=1)
    rows = np.arange(npts)
    s = cand[rows, best]
    u = u[rows, best]
    q = q[rows, best]
    dv = dvec[rows, best]
    n = np.stack([-dv[:, 1], dv[:, 0]], axis=1) / np.sqrt(len2[rows, best])[:, None]
    ok = np.isfinite(dist2[rows, best])
    # a foot clamped to a polyline's end is no perpendicular: the track ends there
    ok &= ~((u <= 0.0) & fig.piece_start[s]) & ~((u >= 1.0) & fig.piece_end[s + 1 if nv > 1 else s])
    d = np.einsum("nc,nc->n", n, points - q)
    return {"s": s, "u": u, "q": q, "n": n, "d": d, "ok": ok}


def segment_curvature(fig: Figure) -> np.ndarray:
    """Signed curvature (1/m, > 0 when the track turns towards the segment's left normal n)
    of each segment of the polylines, from the change of direction between its neighbour
    segments over the path between their midpoints (one-sided at a polyline's ends, 0 for
    a lone segment):  kappa_s = wrap(phi_{s+1} - phi_{s-1}) / (|m_{s+1} - m_s| + |m_s - m_{s-1}|)."""
    nv = fig.xy.shape[0]
    kappa = np.zeros(nv)
    if nv < 3:
        return kappa
    dv = np.diff(fig.xy, axis=0)
    phi = np.r_[np.arctan2(dv[:, 1], dv[:, 0]), 0.0]
    mid = np.r_[fig.xy[:-1] + 0.5 * dv, fig.xy[-1:]]
    ok = fig.seg_ok
    prev_ok = np.r_[False, ok[:-1]] & ok
    next_ok = np.r_[ok[1:], False] & ok
    i = np.arange(nv)
    lo = np.where(prev_ok, i - 1, i)
    hi = np.where(next_ok, np.minimum(i + 1, nv - 1), i)
    turn = np.angle(np.exp(1j * (phi[hi] - phi[lo])))
    path = (np.hypot(*(mid[hi] - mid[i]).T) + np.hypot(*(mid[i] - mid[lo]).T))
    return np.where(ok & (hi > lo) & (path > 0), turn / np.where(path > 0, path, 1.0), 0.0)


def curvature_bias(fig: Figure, s, u, n, cov_points):
    """Expected signed distance d = n.(p - q) of a noisy point to the polyline when the
    track is curved (curvature kappa towards +n; zero for a straight track). On a circle of
    radius R = 1/kappa a position scattered along the tangent t by sigma_t lies on average
    sigma_t^2 / (2R) outside it (|p - c| = sqrt(R^2 + delta_t^2)); this holds both for the
    sample point (sigma_ta^2 = t^T C_a t) and for the polyline's vertices (sigma_tb^2, which
    moves the polyline outwards), and the chord between two vertices lies u (1 - u) L^2 / (2R)
    inside the arc:

        E[d] = -kappa [ (sigma_ta^2 - sigma_tb^2) / 2 + u (1 - u) L^2 / 2 ]

    With noise of ~100 m at 100 km and turns of a few km radius this is metres, of one
    sign over a turn: around terminal areas it biases range offsets and gains by several
    Cramer-Rao sigmas."""
    kappa = segment_curvature(fig)[s]
    t = np.stack([n[:, 1], -n[:, 0]], axis=1)
    seg = fig.xy[np.minimum(s + 1, fig.xy.shape[0] - 1)] - fig.xy[s]
    length2 = np.einsum("nc,nc->n", seg, seg)
    raw = getattr(fig, "cov_raw", fig.cov)
    cov_v = (1 - u)[:, None, None] * raw[s] + u[:, None, None] * raw[np.minimum(s + 1, fig.xy.shape[0] - 1)]
    var_a = np.einsum("ni,nij,nj->n", t, cov_points, t)
    var_b = np.einsum("ni,nij,nj->n", t, cov_v, t)   # raw vertices: their scatter, not the fit's
    return -kappa * (0.5 * (var_a - var_b) + 0.5 * u * (1 - u) * length2)


def elevation(geo: SiteFrames, radar, pos):
    """Elevation angle (rad) of common-frame points ``pos`` (n, 3) seen from ``radar`` (n,).

    Near a radar (the cone above it) a horizontal position solved from slant range and
    height moves tan(elevation) metres per metre of height error, and the sensitivity to
    the biases changes over a few hundred metres: on paris-adsb.yaml 13 of PAR_SW's 22 000
    correspondences with PAR_N, seen at 41-83 degrees from PAR_N, lie up to 200 m off their
    noise-free polyline and alone move PAR_N's range offset by 0.4 Cramer-Rao sigma.
    Correspondences above ``max_elevation_deg`` from either radar are not used."""
    q = geo.to_site(radar, pos)
    return np.arctan2(q[:, 2], np.hypot(q[:, 0], q[:, 1]))


def fused_positions(pos, n, dist, cov_a, cov_q):
    """Where a correspondence's rows are linearised: the minimum-variance combination,
    across the track, of the sample point p and its nearest point q on the polyline,

        p* = p - alpha d n,   alpha = sigma_a^2 / (sigma_a^2 + sigma_q^2),
        sigma_a^2 = n^T C_a n,  sigma_q^2 = n^T C_q n,   d = n.(p - q).

    Errors in variables: a row n.D(x) taken at the noisy plot (x = p) moves with the plot's
    cross-track error e_a, and so does d = e_a - e_q + ..., so E[row d] picks up
    (dn.D/dn) sigma_a^2 -- for a range gain, whose row is r n.(dr/dp), about sigma_a^2 per
    point: on paris-adsb.yaml PAR_SW's gain +0.6 and range offset -0.4 Cramer-Rao sigmas
    from PAR_SW's own noise alone. At q the same holds with b's error and the opposite sign.
    p*'s cross-track error (1 - alpha) e_a + alpha e_q is uncorrelated with d:
    E[((1 - alpha) e_a + alpha e_q)(e_a - e_q)] = (1 - alpha) sigma_a^2 - alpha sigma_q^2 = 0.
    (Along the track p* keeps p's error; it meets d only through t^T C_a n, and a gain's
    row does not change along t to first order.) ``pos`` (n, 3): the plot's ENU position;
    the height is kept."""
    var_a = np.einsum("ni,nij,nj->n", n, cov_a, n)
    var_q = np.einsum("ni,nij,nj->n", n, cov_q, n)
    alpha = var_a / np.maximum(var_a + var_q, 1e-300)
    out = np.array(pos, dtype=float, copy=True)
    out[:, :2] -= (alpha * dist)[:, None] * n
    return out


def polyline_share(fig: Figure, points, point_aircraft, point_order, max_segment_m):
    """Vertices of radar b's polylines per sample point of radar a along a track, rho =
    (median segment length of a's consecutive points) / (median segment of b's polylines),
    from the spacings only (time-free; e.g. a scan period ratio P_a / P_b for plots).

    The weight of a row counts the polyline's noise at its foot q by its share over the
    track, not at one point: smoothed vertices within a window share their raw vertices'
    noise, so the feet of consecutive sample points fewer than a window apart carry
    correlated errors. Over a stretch of track with N_a sample points and N_b = rho N_a
    vertices (raw variance sigma_b^2 across the track), the feet's error summed over the
    sample points has variance ~ N_a sigma_b^2 / rho -- each raw vertex enters the sum with
    total weight 1/rho -- so per row the polyline contributes sigma_b^2 / rho, not the
    smoothed sigma_q^2 (at most that when the window is narrower than the spacing):

        var_w = n^T C_a n + max(n^T C_q n, n^T C_b,raw n / rho).

    ``point_order`` only orders each aircraft's points. Returns 1 / rho (the factor on the
    raw variance)."""
    def median_step(xy, air):
        if xy.shape[0] < 2:
            return np.nan
        step = np.hypot(*(np.diff(xy, axis=0).T))
        same = (air[1:] == air[:-1]) & (step > 0) & (step <= max_segment_m)
        return float(np.median(step[same])) if np.any(same) else np.nan

    order = np.lexsort((point_order, point_aircraft))
    step_a = median_step(points[order], point_aircraft[order])
    seg = np.hypot(*(np.diff(fig.xy, axis=0).T))[fig.seg_ok[:-1]] if fig.xy.shape[0] > 1 else np.zeros(0)
    step_b = float(np.median(seg)) if seg.size else np.nan
    if not (np.isfinite(step_a) and np.isfinite(step_b) and step_a > 0):
        return 1.0
    return step_b / step_a


def plot_block_normal_equations(joint, n_glob, air, n_air, per_aircraft):
    """Normal equations of all pairs' rows, rows sharing a sample plot weighted jointly.

    A plot of radar a is a sample point in every pair where a has the longer scan period:
    its error e_a enters each of those rows (d_i = n_i^T e_a - n_i^T e_qi + ...), so
    within the plot's rows

        Cov(d_i, d_j) = n_i^T C_a n_j + delta_ij var_qi

    (var_qi the polyline's share, ``polyline_share``). Weighted as independent, the
    common e_a is counted once per pair, and the difference of two rows -- which compares
    two polylines at one point, free of e_a -- gets e_a's variance twice. Per plot, with
    the Huber factors h, W = H^1/2 Sigma^-1 H^1/2 (Sigma at most (m - 1) x (m - 1)), and

        N = sum_plots A^T W A,   g = sum_plots A^T W d

    (A the plot's rows over all parameters; each row kept on its pair's columns). ``joint``:
    per pair (columns, rows, d, plot index, dict with n, cov_a, var_q, huber). Returns
    (N, g, per-aircraft N, per-aircraft g; the last two None unless ``per_aircraft``)."""
    cat = lambda key: np.concatenate([blk[key] for *_, blk in joint])   # noqa: E731
    rows = np.concatenate([r for _, r, *_ in joint])
    cols = np.concatenate([np.broadcast_to(c, r.shape) for c, r, *_ in joint])
    d = np.concatenate([d_ for _, _, d_, *_ in joint])
    plot = np.concatenate([p_ for _, _, _, p_, _ in joint])
    n, cov_a, var_q, root_h = cat("n"), cat("cov_a"), cat("var_q"), np.sqrt(cat("huber"))
    order = np.argsort(plot, kind="stable")
    rows, cols, d, plot, n, cov_a, var_q, root_h = (v[order] for v in (rows, cols, d, plot, n, cov_a,
                                                                        var_q, root_h))
    start = np.flatnonzero(np.r_[True, plot[1:] != plot[:-1]])
    size = np.diff(np.r_[start, plot.size])
    info = np.zeros((n_glob, n_glob))
    grad = np.zeros(n_glob)
    h_air = np.zeros((n_air, n_glob, n_glob)) if per_aircraft else None
    g_air = np.zeros((n_air, n_glob)) if per_aircraft else None
    for g in np.unique(size):
        idx = start[size == g][:, None] + np.arange(g)[None, :]          # (G, g) rows of each plot
        ng = n[idx]
        sigma = np.einsum("gic,gcd,gjd->gij", ng, cov_a[idx[:, 0]], ng)
        sigma[:, np.arange(g), np.arange(g)] += var_q[idx]
        weight = root_h[idx][:, :, None] * np.linalg.inv(sigma) * root_h[idx][:, None, :]
        k = air[plot[idx[:, 0]]]
        for i in range(g):
            ri, ci = rows[idx[:, i]], cols[idx[:, i]]
            for j in range(g):
                rj, cj = rows[idx[:, j]], cols[idx[:, j]]
                wij = weight[:, i, j]
                outer = wij[:, None, None] * ri[:, :, None] * rj[:, None, :]
                np.add.at(info, (ci[:, :, None], cj[:, None, :]), outer)
                np.add.at(grad, ci, (wij * d[idx[:, j]])[:, None] * ri)
                if per_aircraft:
                    np.add.at(h_air, (k[:, None, None], ci[:, :, None], cj[:, None, :]), outer)
                    np.add.at(g_air, (k[:, None], ci), (wij * d[idx[:, j]])[:, None] * ri)
    return info, grad, h_air, g_air


def solve_2x2_min_norm(normal, rhs, rcond=1e-3):
    """Minimum-norm solutions of a stack of symmetric 2x2 systems (eigen-directions with
    eigenvalue below rcond * largest are left at zero)."""
    evals, evecs = np.linalg.eigh(normal)
    top = evals[:, -1:]
    inv = np.where((evals > rcond * top) & (top > 0), 1.0 / np.where(evals > 0, evals, 1.0), 0.0)
    coef = np.einsum("nji,nj->ni", evecs, rhs) * inv
    return np.einsum("nij,nj->ni", evecs, coef)


# --------------------------------------------------------------------------- the estimator

@register_estimator
class GeometricEstimator(Estimator):
    """Seed section 2: time-free overlay of track figures, pair difference fields, and
    constant range/azimuth offsets (and gains) of all radars by least squares."""

    name = "geometric"
    config_class = GeometricConfig

    def estimate(self, data: EstimatorInput) -> EstimateResult:
        """Never raises on data: a numerical failure inside leaves every radar invalid,
        with the reason logged and in ``info["failure"]``."""
        with Timer() as timer:
            try:
                out = self._estimate(data)
            except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
                reason = f"{type(exc).__name__}: {exc}"
                LOG.warning("geometric: numerical failure, all radars invalid (%s)", reason)
                from radar_bias.estimators.checks import RadarCheck as _Check
                checks = {s.radar_id: dict(_Check(valid=False, reason=f"numerical failure: {reason}").to_dict())
                          for s in data.sites}
                out = EstimateResult(self.name, [RadarBias(s.radar_id, valid=False) for s in data.sites],
                                     {"failure": reason, "checks": checks}, 0.0)
        out.seconds = timer.seconds
        return out

    def _vertex_table(self, data: EstimatorInput, geo: SiteFrames):
        """Rows from which radar b's polylines are drawn: (PlotTable, aircraft ids).

        Smoothed track points when asked for and available, else the plots themselves."""
        cfg = self.config
        sm = data.smoothed
        if cfg.polylines == "smoothed" and sm is not None and len(sm):
            alt = np.where(geo.reports_altitude[sm.radar], sm.altitude_m, np.nan)
            table = PlotTable.from_arrays(radar=sm.radar, time_s=sm.time_s, range_m=sm.range_m,
                                          azimuth_rad=sm.azimuth_rad, altitude_m=alt)
            return table, np.asarray(sm.aircraft_id, dtype=np.int64), "smoothed"
        return data.plots, data.aircraft_id, "raw"

    def _estimate(self, data: EstimatorInput) -> EstimateResult:
        cfg = self.config
        sites, plots, frame = data.sites, data.plots, data.frame
        m = len(sites)
        est = cfg.estimated_parameters
        n_e = len(est)
        nb = m * n_e
        geo = SiteFrames(sites, frame)
        aircraft = data.aircraft_id
        vtab, v_air, source = self._vertex_table(data, geo)
        z_pts = placement_altitudes(plots, aircraft, geo.reports_altitude)
        z_vtx = placement_altitudes(plots, aircraft, geo.reports_altitude,
                                    query=(vtab.radar, vtab.time_s, v_air, vtab.altitude_m))
        n_alt = nuisance_count(cfg.altitude_model, bool(np.any(np.isfinite(z_pts) & (aircraft >= 0))))
        n_glob = nb + n_alt
        # every row at its placement height (its own altitude through the altitude model)
        pts_unplaced = plots.with_columns(altitude_m=np.full(len(plots), np.nan))
        vtx_unplaced = vtab.with_columns(altitude_m=np.full(len(vtab), np.nan))
        _, air = np.unique(np.where(aircraft >= 0, aircraft, -1), return_inverse=True)
        air = air.ravel() - (1 if np.any(aircraft < 0) else 0)
        n_air = int(air.max()) + 1 if air.size else 0
        pairs = self._radar_pairs(plots, aircraft, v_air, vtab.radar, geo)
        x = np.zeros(n_glob)
        step = np.zeros(n_glob)
        info_mat = np.zeros((n_glob, n_glob))
        grad = np.zeros(n_glob)
        scale2, used, diff_field, n_corr = 1.0, np.zeros(m, dtype=np.int64), [], 0
        chi2_r, rows_r = np.zeros(m), np.zeros(m)
        it, converged = 0, False
        decided, held = None, False
        while True:
            last = converged or it >= cfg.iterations - 1
            b = np.zeros((m, 4))
            b[:, est] = x[:nb].reshape(m, n_e)
            h_pts, dnu_pts = placement_heights(z_pts, x[nb:], cfg.default_height_m)
            h_vtx, dnu_vtx = placement_heights(z_vtx, x[nb:], cfg.default_height_m)
            p_pts = plots_to_enu(sites, pts_unplaced, frame, b, h_pts)[0]
            p_vtx = plots_to_enu(sites, vtx_unplaced, frame, b, h_vtx)[0]
            info_mat = np.zeros((n_glob, n_glob))
            grad = np.zeros(n_glob)
            if last:
                h_air = np.zeros((n_air, n_glob, n_glob))
                g_air = np.zeros((n_air, n_glob))
            z_all, joint = [], []
            used = np.zeros(m, dtype=np.int64)
            chi2_r, rows_r = np.zeros(m), np.zeros(m)
            n_corr = 0
            for ra, rb in pairs:
                terms = self._pair(ra, rb, plots, aircraft, p_pts, vtab, v_air, p_vtx, b, geo,
                                   est, icp_iterations=cfg.icp_iterations if it == 0 else 2,
                                   first_pass=(it == 0), dnu=(dnu_pts, dnu_vtx))
                if terms is None:
                    continue
                rows, w, d, z, cells, pts_rows, blocks = terms
                cols = np.r_[ra * n_e + np.arange(n_e), rb * n_e + np.arange(n_e), nb + np.arange(n_alt)]
                if cfg.plot_blocks:
                    joint.append((cols, rows, d, pts_rows, blocks))
                else:
                    info_mat[np.ix_(cols, cols)] += np.einsum("n,ni,nj->ij", w, rows, rows)
                    grad[cols] += np.einsum("n,ni,n->i", w, rows, d)
                if last and not cfg.plot_blocks:
                    k = air[pts_rows]
                    hk = np.zeros((n_air, cols.size, cols.size))
                    np.add.at(hk, k, np.einsum("n,ni,nj->nij", w, rows, rows))
                    gk = np.zeros((n_air, cols.size))
                    np.add.at(gk, k, (w * d)[:, None] * rows)
                    h_air[:, cols[:, None], cols[None, :]] += hk
                    g_air[:, cols] += gk
                z_all.append(z)
                for r in (ra, rb):
                    chi2_r[r] += float(np.sum(np.minimum(z ** 2, cfg.outlier_sigma ** 2)))
                    rows_r[r] += z.size
                n_corr += int(z.size)
                used[ra] += int(cells["points_used"])
                used[rb] += int(cells["vertices_used"])
                if it == 0:
                    diff_field.append(dict(radars=(sites[ra].radar_id, sites[rb].radar_id),
                                           **{k_: v for k_, v in cells.items()
                                              if k_ not in ("points_used", "vertices_used")}))
            if joint:
                h_j, g_j, hk_j, gk_j = plot_block_normal_equations(joint, n_glob, air, n_air,
                                                                   per_aircraft=last)
                info_mat += h_j
                grad += g_j
                if last:
                    h_air += hk_j
                    g_air += gk_j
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
            if z_all:
                zc = np.concatenate(z_all)
                scale2 = max(1.0, (1.4826 * np.median(np.abs(zc))) ** 2)
            if last:
                break
            sig = np.sqrt(np.maximum(np.diag(cinfo["covariance"]), 0.0))
            converged = bool(it) and bool(np.all(np.abs(step[:nb]) <= 0.02 * np.where(sig > 0, sig, np.inf)))
            it += 1

        def scores(x_final):
            return (g_air - np.einsum("cij,j->ci", h_air, x_final - x_old)) / scale2

        biases, cinfo, alt_report = resolve_biases(sites, est, info_mat / scale2,
                                                   (info_mat @ x_old + grad) / scale2, cfg, n_alt,
                                                   plots_used=used,
                                                   score_fn=scores if n_air >= 3 else None,
                                                   decided=decided)
        cov = cinfo["covariance"]
        steps = step_in_sigmas(step[:nb], cov, np.arange(m), n_e)
        decrement = newton_decrement((info_mat @ step)[:nb] / scale2, cov, m, n_e)
        share = min(n_glob / max(rows_r.sum() / 2.0, 1.0), 0.9)
        checks = [RadarCheck(iterations=it + 1, step_sigma=float(steps[i]),
                             gradient_norm=float(decrement[i]), chi2=float(chi2_r[i]),
                             dof=float(rows_r[i] * (1.0 - share)),
                             covariance_scale=float(np.sqrt(scale2) * np.max(
                                 cinfo["inflation"][i * n_e:(i + 1) * n_e])))
                  for i in range(m)]
        verdict = apply_checks(biases, checks, cfg, est)
        info = dict(summary(cinfo), polylines=source, correspondences=int(n_corr),
                    residual_scale=float(np.sqrt(scale2)), difference_field=diff_field,
                    radar_pairs=[(sites[a].radar_id, sites[b_].radar_id) for a, b_ in pairs],
                    estimated_parameters=[BIAS_PARAMETERS[i] for i in est],
                    altitude_model=alt_report, **verdict)
        return EstimateResult(self.name, biases, info, 0.0)

    @staticmethod
    def _radar_pairs(plots, aircraft, v_air, v_radar, geo):
        """(sampling radar a, polyline radar b) for every radar pair with a common aircraft;
        a is the radar with the longer scan period (fewer, independent sample points)."""
        seen_p, seen_v = {}, {}
        for r in range(len(geo.sites)):
            seen_p[r] = set(np.unique(aircraft[(plots.radar == r) & (aircraft >= 0)]).tolist())
            seen_v[r] = set(np.unique(v_air[(v_radar == r) & (v_air >= 0)]).tolist())
        period = np.array([s.scan_period_s for s in geo.sites])
        out = []
        for i, j in combinations(range(len(geo.sites)), 2):
            a, b_ = (i, j) if period[i] >= period[j] else (j, i)
            if seen_p[a] & seen_v[b_]:
                out.append((a, b_))
        return out

    def _pair(self, ra, rb, plots, aircraft, p_pts, vtab, v_air, p_vtx, b, geo, est,
              icp_iterations, first_pass, dnu=None):
        """Correspondences, ICP shifts per cell, and the linearised rows of one radar pair.

        Returns (rows (n, 2 n_e + n_alt), weights (n,), distances d (n,), normalised
        residuals z, cell summary, the plot row of each) or None when the pair has no usable
        correspondences."""
        cfg = self.config
        ia = np.flatnonzero((plots.radar == ra) & (aircraft >= 0) & np.all(np.isfinite(p_pts), 1))
        ib = np.flatnonzero((vtab.radar == rb) & (v_air >= 0) & np.all(np.isfinite(p_vtx), 1))
        if ia.size == 0 or ib.size < 2:
            return None
        ib = ib[np.lexsort((vtab.time_s[ib], v_air[ib]))]   # order along each track only
        zero_v = np.zeros((ib.size, 3))
        sens_b, cov_b, hgt_b = position_sensitivity(geo, vtab.radar[ib], p_vtx[ib], zero_v,
                                                    b[vtab.radar[ib]], geo.frame, est, with_height=True)
        n_alt = 0 if dnu is None else dnu[0].shape[1]
        if n_alt:
            # the altitude nuisance moves a row's position by (height column) x dh/dnu: as a
            # bias moves it by -D db, its columns are appended as -G (merged below)
            sens_b = np.concatenate([sens_b, -hgt_b[:, :, None] * dnu[1][ib][:, None, :]], axis=2)
        fig = make_figure(p_vtx[ib, :2], v_air[ib], sens_b, cov_b, cfg.max_segment_m)
        fig = smooth_figure(fig, cfg.polyline_half_window)
        span = 4.0 * (np.abs(np.r_[fig.xy.ravel(), p_pts[ia, :2].ravel()]).max() + 1e5)
        # aircraft as a third coordinate, so that one tree serves every aircraft
        _, air_rank = np.unique(np.r_[fig.aircraft, aircraft[ia]], return_inverse=True)
        v_rank, p_rank = air_rank[:ib.size], air_rank[ib.size:]
        fig.aircraft = v_rank
        tree = cKDTree(np.c_[fig.xy, v_rank * span])
        pts = p_pts[ia, :2]
        sens_a, cov_a, hgt_a = position_sensitivity(geo, plots.radar[ia], p_pts[ia], np.zeros((ia.size, 3)),
                                                    b[plots.radar[ia]], geo.frame, est, with_height=True)
        if n_alt:
            sens_a = np.concatenate([sens_a, -hgt_a[:, :, None] * dnu[0][ia][:, None, :]], axis=2)
        vertex_share = polyline_share(fig, pts, p_rank, plots.time_s[ia], cfg.max_segment_m)
        raw = getattr(fig, "cov_raw", fig.cov)

        def raw_q(s_, u_):      # the raw vertices' covariance along the segment
            return (1 - u_)[:, None, None] * raw[s_] + u_[:, None, None] * raw[s_ + 1]

        # cells by sample-point position
        cxy = np.floor(pts / cfg.cell_size_m).astype(np.int64)
        _, cell = np.unique(cxy, axis=0, return_inverse=True)
        cell = cell.ravel()
        n_cells = int(cell.max()) + 1
        shift = np.zeros((n_cells, 2))
        low = ((elevation(geo, np.full(ia.size, ra), p_pts[ia]) <= np.radians(cfg.max_elevation_deg))
               & (elevation(geo, np.full(ia.size, rb), p_pts[ia]) <= np.radians(cfg.max_elevation_deg)))
        for k in range(icp_iterations):
            c = nearest_segments(pts - shift[cell], p_rank, fig, tree, span)
            n, s, u = c["n"], c["s"], c["u"]
            # distance of the unshifted point (the shift is along n to first order)
            d = np.einsum("nc,nc->n", n, pts - c["q"])
            if cfg.curvature_correction:
                d = d - curvature_bias(fig, s, u, n, cov_a)
            # smoothed vertices are correlated with their neighbours: interpolate the
            # variance linearly (its value at full correlation is below that, so an upper bound)
            wq = (1 - u, u) if cfg.polyline_half_window > 0 else ((1 - u) ** 2, u ** 2)
            cov_q = wq[0][:, None, None] * fig.cov[s] + wq[1][:, None, None] * fig.cov[s + 1]
            var_a = np.einsum("ni,nij,nj->n", n, cov_a, n)
            var_q = np.einsum("ni,nij,nj->n", n, cov_q, n)
            sigma = np.sqrt(var_a + var_q)
            # the weight's variance: the polyline's share over the track, not at one point
            var_w = var_a + (np.maximum(var_q, vertex_share * np.einsum("ni,nij,nj->n", n, raw_q(s, u), n))
                             if cfg.effective_polyline_variance else var_q)
            resid = d - np.einsum("nc,nc->n", n, shift[cell])
            z = resid / sigma
            ok = c["ok"] & np.isfinite(z) & low
            if first_pass and k == 0:
                ok &= np.abs(resid) <= cfg.max_distance_m
            else:
                ok &= np.abs(z) <= cfg.outlier_sigma
            huber = np.where(ok, np.minimum(1.0, cfg.huber_k / np.maximum(np.abs(z), 1e-12)), 0.0)
            w = huber / var_w
            nn = np.einsum("k,ki,kj->kij", w, n, n)
            normal = np.zeros((n_cells, 2, 2))
            rhs = np.zeros((n_cells, 2))
            np.add.at(normal, cell, nn)
            np.add.at(rhs, cell, (w * d)[:, None] * n)
            count = np.bincount(cell, weights=ok.astype(float), minlength=n_cells)
            new = solve_2x2_min_norm(normal, rhs)
            new[count < cfg.min_points_per_cell] = 0.0
            converged = np.max(np.abs(new - shift)) < 0.05 if n_cells else True
            shift = new
            if converged and k:
                break
        if not ok.any():
            return None
        centre = np.zeros((n_cells, 2))
        np.add.at(centre, cell, pts * ok[:, None])
        centre /= np.maximum(count, 1)[:, None]
        # linearised rows: d = n.D_a db_a - n.D_b db_b, both sensitivities at the fused
        # position (errors in variables: rows taken at the noisy plot p correlate with d)
        n_e = len(est)
        sens_q = (1 - u)[:, None, None] * fig.sens[s] + u[:, None, None] * fig.sens[s + 1]
        if cfg.fused_rows:
            p_eval = fused_positions(p_pts[ia], n, np.einsum("nc,nc->n", n, pts - c["q"]),
                                     cov_a, cov_q)
            sens_a[:, :, :n_e] = position_sensitivity(geo, plots.radar[ia], p_eval, np.zeros((ia.size, 3)),
                                                      b[plots.radar[ia]], geo.frame, est)[0]
            sens_q = sens_q.copy()
            sens_q[:, :, :n_e] = position_sensitivity(geo, np.full(ia.size, rb), p_eval, np.zeros((ia.size, 3)),
                                                      b[np.full(ia.size, rb)], geo.frame, est)[0]
        ra_rows = np.einsum("nc,nce->ne", n, sens_a)
        rb_rows = -np.einsum("nc,nce->ne", n, sens_q)
        # (radar a's biases, radar b's biases, the shared nuisance: both rows' parts)
        rows = np.concatenate([ra_rows[:, :n_e], rb_rows[:, :n_e], ra_rows[:, n_e:] + rb_rows[:, n_e:]], axis=1)
        keep = w > 0
        cells = {"cell_centre_m": centre[count > 0], "shift_m": shift[count > 0],
                 "information": normal[count > 0], "points": count[count > 0],
                 "points_used": int(keep.sum()),
                 "vertices_used": int(np.unique(np.r_[s[keep], s[keep] + 1]).size)}
        blocks = {"n": n[keep], "cov_a": cov_a[keep], "var_q": (var_w - var_a)[keep], "huber": huber[keep]}
        return rows[keep], w[keep], d[keep], z[keep], cells, ia[keep], blocks
