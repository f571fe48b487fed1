"""Nonparametric estimator (seed section 3): per-radar bias fields of least mean-square
Lipschitz constant consistent with the data.

1. Smoothed tracks (``data.smoothed``, or smoothed here per radar and aircraft) are
   resampled on a common time grid (``resample_common_grid``); a group Z(t) is the set of
   simultaneous smoothed plots of one aircraft by two or more radars.
2. Uncertainty set F(Z(t)). Radar i's smoothed plot, corrected by its biases
   beta_i = (dr_i, da_i) at the plot's position and its time offset dt_i, must be the same
   horizontal position x for every radar of the group. To first order
   (D_i = dp/d(dr, da, dt), ``position_sensitivity``; the dt column is -v):

       y_i - D_i beta_i = x     for all i in the group,

   an affine set in beta once x is eliminated. Its quadratic form (weights W_i: the
   information of the raw plots the row stands for, ``_row_weights``), with S = sum W_i,

       Q_g(beta) = sum_i |y_i - D_i beta_i|^2_{W_i} - |sum_i W_i (y_i - D_i beta_i)|^2_{S^-1}

   is zero exactly on F(Z(t)). Altitude is known for secondary radars (their smoothed
   altitude; primary plots take the group's secondary altitude).
3. The function space. The sets F(Z(t)) say nothing about a displacement u(x) common to
   all radars: beta_i(x) + D_i(x)^-1 u(x) fits the data exactly as well, for ANY field u.
   On a node grid that is two free directions per node, and the smoothest-field criterion
   alone must then choose u everywhere; on field.yaml that choice is off by about the
   field's own variation even with perfect data (bench_geometric_nonparam.py --diagnose).
   What separates a radar's own bias from a common displacement is its structure in the
   radar's own coordinates: a common shift or rotation makes every radar's azimuth bias
   vary like 1/range, and a common scale makes its range bias vary with the offset between
   sites. Each radar's fields are therefore sought among the additive functions of its own
   slant range r and azimuth az (the physical form: encoder, alignment and antenna errors
   depend on azimuth, timing and propagation errors on range):

       d_range_i(r, az) = sum_{j=0..J} c_j (r / r_ref)^j + sum_{k=1..K} a_k cos(k az) + b_k sin(k az)
       d_az_i(r, az)    = same form, own coefficients

   (``range_degree`` J, ``azimuth_harmonics`` K, r_ref the radar's largest range in the
   data), plus a slow drift in time, Legendre terms P_1..P_T (``drift_degree`` T) of the
   time scaled to [-1, 1] over the data span, which average to zero: the published field
   is the time-averaged one. Allowing the azimuth harmonics to vary with range (a tensor product) brings the
   common-displacement directions back: their Cramer-Rao bound on field.yaml exceeds the
   field's variation several times, so that space is not identifiable.
4. Averaging onto the neighbourhood of each position and the smoothest function: summing
   the group forms through the basis evaluated at each group's own position,
   sum_g Q_g(Phi_g theta), is the seed's average of F(Z(t)) over a neighbourhood taken
   in the limit of a fine grid. Among the functions with values in those sets, the one of
   least mean-square Lipschitz constant:

       minimise  sum_g Q_g(Phi_g theta, dt) + L(theta) / sigma_L^2 + (sum_i dt_i)^2 / sigma_0^2,
       L(theta) = sum_i mean over radar i's groups of |grad d_range_i|^2 + |rho grad d_az_i|^2

   (range bias in metres, azimuth bias as the displacement rho * d_az at ground range rho,
   gradients in the horizontal plane: the correct metric for a Lipschitz constant of
   positions). ``lipschitz_sigma`` sigma_L (m/m) is the expected RMS bias gradient; it only
   settles directions the data leave weak. A convex quadratic problem in (theta, dt): one
   dense symmetric system solved with scipy.linalg.solve after scaling; re-linearised at
   the solution and solved again (``iterations``).

5. Model selection: after the first pass, each radar's block of azimuth harmonics in its
   range field and in its azimuth field is kept only when a Wald test rejects "no
   harmonics" (``harmonic_test_probability``; ``_select_harmonics``), else held at zero:
   unneeded harmonics, correlated with the common-displacement directions, would scatter
   the published summary values several Cramer-Rao sigmas.

Output: ``info["field"]`` a ``BiasField`` (radar_bias.model.bias_field) on a regular grid of
``grid_spacing_m`` over the groups, written to ``field_path`` when set, with ``support`` the
bilinear-kernel count of groups behind each node; ``info["field_sigma"]`` the standard
deviation of each node value from the system's own information matrix; per radar, as the
BiasEstimate, the field summarised over its supported nodes (support-weighted): the range
field's least-squares line range_offset_m + range_gain * r (whose mean is the field's mean),
the azimuth field's mean as azimuth_offset_rad, time_offset_s with the sum-zero convention;
covariance L^T N^-1 L for those linear maps L. A radar is valid when some node has at
least ``min_support`` groups with it and its sigmas are within the config's limits.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from radar_bias.model.bias_field import BiasField, save_field
from radar_bias.model.geodesy import wrap_angle
from radar_bias.model.types import BIAS_PARAMETERS, PlotTable, RadarBias
from radar_bias.estimators.base import (AZIMUTH_OFFSET, RANGE_GAIN, RANGE_OFFSET, TIME_OFFSET,
                                        EstimateResult, Estimator, EstimatorConfig,
                                        EstimatorInput, SiteFrames, Timer, plot_jacobians,
                                        plots_to_enu, register_estimator, segment_tracks)
from radar_bias.estimators.altitude import (NUISANCE_PRIOR_SIGMA, choose_altitude_model,
                                            nuisance_count, nuisance_report)
from radar_bias.estimators.checks import (RadarCheck, apply_checks, significant_inflation)
from radar_bias.estimators.least_squares import placement_heights, position_sensitivity

RANGE_FIELD, AZIMUTH_FIELD = 0, 1
LOG = logging.getLogger(__name__)


@dataclass
class NonparametricConfig(EstimatorConfig):
    estimate_time: bool = True
    azimuth_harmonics: int = 3          # K: cos/sin(k az), k = 1..K
    range_degree: int = 2               # J: (r / r_ref)^j, j = 0..J
    drift_degree: int = 2               # T: Legendre terms in time (slow drift), 0 = none
    lipschitz_sigma: float = 1e-3       # expected RMS bias gradient (m/m) of the prior
    grid_spacing_m: float = 25000.0     # output grid (and support counting)
    grid_step_s: float = 5.0            # common time grid of the smoothed tracks
    position_sigma_floor_m: float = 20.0  # added to the smoothed plots' sigma (model error)
    iterations: int = 3
    min_support: float = 20.0
    max_track_gap_s: float = 60.0       # when smoothing here: a longer gap splits a track
    default_height_m: float = 8000.0
    # height of a plot's position: a secondary's smoothed altitude, or (primary plots) the
    # group's; its error moves the ground position by ~tan(elevation) x itself
    height_sigma_m: float = 30.0
    # primary rows in groups without altitude: their height error is common to the group and
    # systematic (default height vs low traffic near a mountain radar), not independent noise,
    # so such rows are given no information along their height direction (effectively unknown)
    default_height_sigma_m: float = 1.0e5
    max_row_gap_scans: float = 1.0      # grid rows farther (scans) from a plot are dropped
    max_smoothing_residual_sigma: float = 6.0  # smoothed row vs its own plot, in plot sigmas
    # a group (one aircraft, one time) whose corrected positions disagree by more than this
    # many times the median group's chi-square per degree of freedom is a mis-association
    # (two aircraft under one label): it is left out of the next pass
    outlier_ratio: float = 25.0
    # the azimuth harmonics of a radar's range field and of its azimuth field are kept only
    # where the data call for them: a Wald test of "no harmonics" on the first pass, at this
    # false-alarm probability (0: always kept). Unneeded harmonics cost much precision: a
    # common displacement of all radars looks like cos/sin(az) terms, so their coefficients
    # are poorly determined and their support-weighted mean scatters the published values
    harmonic_test_probability: float = 0.01
    field_path: str = ""                # write the field here (.npz or .json) when set

    def validate(self):
        super().validate()
        if not (self.grid_spacing_m > 0 and self.grid_step_s > 0 and self.lipschitz_sigma > 0
                and self.position_sigma_floor_m >= 0 and self.height_sigma_m >= 0
                and self.default_height_sigma_m >= 0 and self.max_row_gap_scans > 0
                and self.max_smoothing_residual_sigma > 0):
            raise ValueError("grid_spacing_m, grid_step_s, lipschitz_sigma, max_row_gap_scans, "
                             "max_smoothing_residual_sigma must be > 0; position_sigma_floor_m, height_sigma_m, "
                             "default_height_sigma_m >= 0")
        if not 0.0 <= self.harmonic_test_probability < 1.0:
            raise ValueError("harmonic_test_probability must be in [0, 1)")
        if (self.iterations < 1 or self.azimuth_harmonics < 0 or self.range_degree < 0
                or self.drift_degree < 0):
            raise ValueError("iterations must be >= 1; azimuth_harmonics, range_degree and "
                             "drift_degree >= 0")


def smooth_by_aircraft(data: EstimatorInput, max_gap_s: float):
    """Smoothed tracks when the input has none: one track per radar, aircraft and
    gap-free stretch, smoothed by the tracking chain's RTS smoother."""
    from radar_bias.tracking.chain import TrackedData, TrackingConfig
    from radar_bias.tracking.smoothing import smooth_tracks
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


def consistent_smoothed_rows(smoothed, plots: PlotTable, sites, max_sigma: float) -> np.ndarray:
    """Mask of smoothed rows that agree with the raw plot they smooth:

        |r_s - z_r| <= k sigma_r   and   |wrap(az_s - z_az)| <= k sigma_az

    (k = ``max_sigma``; r_s, az_s the smoothed position seen from the plot's radar, still
    biased like the plot, so the residual is noise only). A smoother that diverged -- a
    primary track without altitude passing close to its radar, where the unknown height
    dominates the geometry -- leaves rows kilometres (up to hundreds of km) from its own
    plots; an outlying plot fails too. Rows whose plot is unknown are kept."""
    n = len(smoothed)
    idx = np.asarray(smoothed.plot_index, dtype=np.int64)
    ok = np.ones(n, dtype=bool)
    known = (idx >= 0) & (idx < len(plots))
    if not known.any():
        return ok
    rows, pi = np.flatnonzero(known), idx[known]
    radar = np.asarray(smoothed.radar, dtype=np.int64)[rows]
    sig_r = np.array([s.range_sigma_m for s in sites], dtype=float)[radar]
    sig_a = np.array([s.azimuth_sigma_rad for s in sites], dtype=float)[radar]
    e_r = np.abs(smoothed.range_m[rows] - plots.range_m[pi]) / sig_r
    e_a = np.abs(wrap_angle(smoothed.azimuth_rad[rows] - plots.azimuth_rad[pi])) / sig_a
    good = (e_r <= max_sigma) & (e_a <= max_sigma)
    ok[rows] = good & (np.asarray(plots.radar, dtype=np.int64)[pi] == radar)
    return ok


def select_smoothed_rows(smoothed, keep):
    """SmoothedTracks restricted to ``keep`` (row order kept)."""
    from dataclasses import replace
    rows = np.flatnonzero(keep)
    arrays = {k: getattr(smoothed, k)[rows] for k in
              ("track_id", "radar", "aircraft_id", "time_s", "enu", "cov", "range_m",
               "azimuth_rad", "altitude_m", "vel", "plot_index")}
    return replace(smoothed, **arrays)


def supported_grid_rows(smoothed, g, max_gap_s_per_radar) -> np.ndarray:
    """Mask of grid rows that stand for raw plots: a row is kept when its track has a
    smoothed plot within ``max_gap_s_per_radar[radar]`` of the row's time.

    A row interpolated across a gap in its track (missed scans, or the cone of silence
    that a track crosses near its radar) is a prediction, not a measurement: it carries no
    plot's information, and over the cone of silence it sits at elevations the radar never
    measures, where (range, azimuth, height) -> ground position is ill-conditioned and
    removing a range bias can leave the slant range shorter than the height difference
    (no solution at all)."""
    n = int(np.asarray(g.time_s).size)
    if n == 0:
        return np.zeros(0, dtype=bool)
    tid_s = np.asarray(smoothed.track_id, dtype=np.int64)
    t_s = np.asarray(smoothed.time_s, dtype=float)
    # one sortable key per (track, time); the span keeps tracks apart
    span = 4.0 * (max(np.ptp(t_s), np.ptp(g.time_s)) + 1.0) if t_s.size else 1.0
    t_ref = min(t_s.min(), g.time_s.min()) if t_s.size else 0.0
    ks = np.sort(tid_s * span + (t_s - t_ref))
    kg = np.asarray(g.track_id, dtype=np.int64) * span + (g.time_s - t_ref)
    if ks.size == 0:
        return np.zeros(n, dtype=bool)
    j = np.searchsorted(ks, kg)
    lo = np.abs(kg - ks[np.clip(j - 1, 0, ks.size - 1)])
    hi = np.abs(ks[np.clip(j, 0, ks.size - 1)] - kg)
    limit = np.asarray(max_gap_s_per_radar, dtype=float)[np.asarray(g.radar, dtype=np.int64)]
    return np.minimum(lo, hi) <= limit


def select_grid_rows(g, keep, min_radars: int = 2):
    """GridSamples restricted to ``keep``, then to groups still seen by >= ``min_radars``
    distinct radars; groups relabelled 0..G-1."""
    from radar_bias.tracking.smoothing import GridSamples
    keep = np.asarray(keep, dtype=bool).copy()
    if keep.any():
        grp, rad = g.group[keep], np.asarray(g.radar)[keep]
        pairs = np.unique(np.stack([grp, rad]), axis=1)
        n_radars = np.bincount(pairs[0], minlength=int(g.group.max()) + 1)
        keep[keep] = n_radars[grp] >= min_radars
    rows = np.flatnonzero(keep)
    _, group = np.unique(g.group[rows], return_inverse=True)
    return GridSamples(aircraft_id=g.aircraft_id[rows], radar=g.radar[rows],
                       track_id=g.track_id[rows], time_s=g.time_s[rows],
                       group=group.ravel().astype(np.int64), enu=g.enu[rows], cov=g.cov[rows],
                       range_m=g.range_m[rows], azimuth_rad=g.azimuth_rad[rows],
                       altitude_m=g.altitude_m[rows])


def height_sensitivity(geo: SiteFrames, radar, pos, frame) -> np.ndarray:
    """(n, 2) horizontal displacement of the position computed from a plot per metre of
    error in the height it is solved at, range and azimuth held: column 3 of H_pos^-1
    (rows of H_pos: d range, d azimuth, d height w.r.t. position). Its size is about
    tan(elevation): negligible at long range, dominant near the cone of silence."""
    h_pos, _ = plot_jacobians(geo, radar, pos, np.zeros_like(pos), np.zeros((len(pos), 4)), frame)
    return np.linalg.inv(h_pos)[:, :2, 2]


class NumericalFailure(RuntimeError):
    """The estimator's linear algebra met a non-finite or singular system."""


def inconsistent_groups(xy, weight, group, n_groups, usable, ratio):
    """Groups whose rows' corrected horizontal positions do not agree on one position.

    Per group the weighted mean x = (sum W_n)^-1 sum W_n p_n and chi2 = sum (p_n - x)^T W_n
    (p_n - x) with 2 (rows - 1) degrees of freedom; a group is inconsistent when its chi2
    per degree of freedom exceeds ``ratio`` times the median over groups (a robust scale:
    the weights stand for correlated smoothed rows, so the absolute chi-square level is
    not calibrated, but a mis-associated aircraft sits orders of magnitude above it).
    """
    w = np.where(usable[:, None, None], weight, 0.0)
    w_sum = np.zeros((n_groups, 2, 2))
    np.add.at(w_sum, group, w)
    wy = np.zeros((n_groups, 2))
    np.add.at(wy, group, np.einsum("nij,nj->ni", w, xy))
    rows = np.bincount(group, weights=usable.astype(float), minlength=n_groups)
    ok = (rows >= 2) & (np.abs(np.linalg.det(w_sum)) > 0)
    mean = np.zeros((n_groups, 2))
    mean[ok] = np.linalg.solve(w_sum[ok], wy[ok][..., None])[..., 0]
    r = xy - mean[group]
    chi2 = np.bincount(group, weights=np.einsum("ni,nij,nj->n", r, w, r), minlength=n_groups)
    per_dof = np.where(ok, chi2 / np.maximum(2.0 * (rows - 1), 1.0), 0.0)
    if not ok.any():
        return np.zeros(n_groups, dtype=bool)
    scale = np.median(per_dof[ok])
    return ok & (per_dof > ratio * max(scale, 1e-12))


class PolarBasis:
    """Additive basis of one radar's bias in its own coordinates and in time:

        phi(r, az, t) = [(r/r_ref)^0 .. (r/r_ref)^J, cos(az), sin(az), .., cos(K az), sin(K az),
                         P_1(s) .. P_T(s)]

    with P_l the Legendre polynomials of s = (t - t_mid) / half_span in [-1, 1] (a slow
    drift of the bias; their mean over the span is zero, so the spatial part is the
    time-averaged field)."""

    def __init__(self, range_degree: int, harmonics: int, reference_range_m: float,
                 drift_degree: int = 0, time_span=(0.0, 1.0)):
        self.degree = int(range_degree)
        self.harmonics = int(harmonics)
        self.drift_degree = int(drift_degree)
        self.reference_range_m = float(reference_range_m)
        t0, t1 = float(time_span[0]), float(time_span[1])
        self.t_mid, self.half_span = 0.5 * (t0 + t1), max(0.5 * (t1 - t0), 1e-9)
        self.spatial_size = self.degree + 1 + 2 * self.harmonics
        self.size = self.spatial_size + self.drift_degree

    def values(self, r, az, t=None):
        """(n, size) basis values; without t, the time-averaged basis (drift terms 0)."""
        rn = np.asarray(r, dtype=float) / self.reference_range_m
        cols = [rn ** j for j in range(self.degree + 1)]
        for k in range(1, self.harmonics + 1):
            cols += [np.cos(k * az), np.sin(k * az)]
        if self.drift_degree:
            s = (np.zeros_like(rn) if t is None
                 else np.clip((np.asarray(t, dtype=float) - self.t_mid) / self.half_span, -1, 1))
            leg = np.polynomial.legendre.legvander(s, self.drift_degree)[:, 1:]
            cols += list(leg.T) if t is not None else [np.zeros_like(rn)] * self.drift_degree
        return np.stack(cols, axis=-1)

    def derivatives(self, r, az):
        """(d phi/d r, d phi/d az), each (n, size) (the drift terms do not vary in space)."""
        r = np.asarray(r, dtype=float)
        rn = r / self.reference_range_m
        zero = np.zeros_like(r)
        d_r = [zero] + [j * rn ** (j - 1) / self.reference_range_m for j in range(1, self.degree + 1)]
        d_az = [zero] * (self.degree + 1)
        for k in range(1, self.harmonics + 1):
            d_r += [zero, zero]
            d_az += [-k * np.sin(k * az), k * np.cos(k * az)]
        d_r += [zero] * self.drift_degree
        d_az += [zero] * self.drift_degree
        return np.stack(d_r, axis=-1), np.stack(d_az, axis=-1)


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

    def positions(self):
        """(n, 2) east, north of the nodes, row-major over (north, east)."""
        ee, nn = np.meshgrid(self.east, self.north)
        return np.c_[ee.ravel(), nn.ravel()]


class FieldLayout:
    """Column layout of the unknowns: per radar the range-field then the azimuth-field
    coefficients, then one time offset per radar."""

    def __init__(self, bases: list[PolarBasis], n_alt: int = 0):
        self.bases = bases
        sizes = np.array([2 * b.size for b in bases])
        self.offset = np.r_[0, np.cumsum(sizes)[:-1]]
        self.n_field = int(sizes.sum())
        self.n_alt = int(n_alt)
        self.n = self.n_field + len(bases) + self.n_alt
        # the altitude nuisance (a, dT), shared by all radars, after the time offsets
        self.nuisance_cols = np.arange(self.n_field + len(bases), self.n)

    def cols(self, i, kind):
        b = self.bases[i]
        start = self.offset[i] + kind * b.size
        return np.arange(start, start + b.size)

    def harmonic_cols(self, i, kind):
        """Columns of the cos/sin(k az) terms of radar i's field ``kind``."""
        b = self.bases[i]
        return self.cols(i, kind)[b.degree + 1:b.degree + 1 + 2 * b.harmonics]

    def time_col(self, i):
        return self.n_field + i


@register_estimator
class NonparametricEstimator(Estimator):
    name = "nonparametric"
    config_class = NonparametricConfig

    def estimate(self, data: EstimatorInput) -> EstimateResult:
        """Never raises on data: a numerical failure inside (a singular or non-finite
        system) leaves every radar of the problem invalid, with the reason logged and in
        ``info["failure"]``."""
        with Timer() as timer:
            try:
                out = self._estimate(data)
            except (NumericalFailure, np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
                reason = f"{type(exc).__name__}: {exc}"
                LOG.warning("nonparametric: numerical failure, all radars invalid (%s)", reason)
                out = self._empty(data.sites, f"numerical failure: {reason}")
                out.info["failure"] = reason
        out.seconds = timer.seconds
        return out

    # ------------------------------------------------------------------ preparation
    def _groups(self, data: EstimatorInput, geo: SiteFrames):
        """Grid rows of groups seen by >= 2 radars, with heights, their sigmas and
        velocities. Rows that stand for no raw plot (``supported_grid_rows``) are dropped."""
        from radar_bias.tracking.smoothing import resample_common_grid
        cfg = self.config
        smoothed = data.smoothed
        if smoothed is None or not len(smoothed):
            smoothed = smooth_by_aircraft(data, cfg.max_track_gap_s)
        consistent = consistent_smoothed_rows(smoothed, data.plots, data.sites,
                                              cfg.max_smoothing_residual_sigma)
        if not consistent.all():
            LOG.info("nonparametric: %d of %d smoothed rows far from their plots dropped",
                     int((~consistent).sum()), consistent.size)
            smoothed = select_smoothed_rows(smoothed, consistent)
        g = resample_common_grid(smoothed, cfg.grid_step_s, min_radars=2)
        period = np.array([s.scan_period_s for s in data.sites], dtype=float)
        keep = supported_grid_rows(smoothed, g, cfg.max_row_gap_scans * period)
        g = select_grid_rows(g, keep, min_radars=2)
        radar = np.asarray(g.radar, dtype=np.int64)
        ng = int(g.group.max()) + 1 if len(g) else 0
        # height: secondary radars' smoothed altitude; primary rows take the group's mean
        sec = geo.reports_altitude[radar] & np.isfinite(g.altitude_m)
        s_h = np.bincount(g.group, np.where(sec, g.altitude_m, 0.0), minlength=ng)
        c_h = np.bincount(g.group, sec.astype(float), minlength=ng)
        group_h = np.where(c_h > 0, s_h / np.maximum(c_h, 1), np.nan)
        borrowed = np.isfinite(group_h[g.group]) if ng else np.zeros(0, bool)
        # the altitude each row is placed at (reported domain; NaN: the default height)
        z = np.where(sec, g.altitude_m, np.where(borrowed, group_h[g.group] if ng else np.nan, np.nan))
        height_sigma = np.where(sec | borrowed, cfg.height_sigma_m, cfg.default_height_sigma_m)
        vel = track_velocity(g.track_id, g.time_s, g.enu)
        return g, radar, ng, z, height_sigma, vel

    # ------------------------------------------------------------------ estimate
    def _estimate(self, data: EstimatorInput) -> EstimateResult:
        cfg = self.config
        sites, frame = data.sites, data.frame
        m = len(sites)
        geo = SiteFrames(sites, frame)
        g, radar, ng, z_place, height_sigma, vel = self._groups(data, geo)
        if ng == 0:
            return self._empty(sites)
        has_data = np.bincount(radar, minlength=m) > 0
        r_ref = np.array([max(g.range_m[radar == i].max(), 1.0) if has_data[i] else 1.0
                          for i in range(m)])
        span = (float(g.time_s.min()), float(g.time_s.max()))
        n_alt = nuisance_count(cfg.altitude_model, bool(np.isfinite(z_place).any()))
        layout = FieldLayout(self._bases(r_ref, span), n_alt)
        weight = None
        theta = np.zeros(layout.n)
        theta_prev = theta.copy()
        beta_rows = np.zeros((len(g), 2))
        consistent = np.ones(ng, dtype=bool)
        passes, extra = 0, 0
        alt_report, pinned_nuisance = {"model": "geometric"}, n_alt == 0
        pinned_cols = np.zeros(0, dtype=np.int64)
        harmonics_report = {}
        while passes < cfg.iterations + extra:
            passes += 1
            nu = theta[layout.nuisance_cols]
            height, dnu = placement_heights(z_place, nu, cfg.default_height_m)
            corr = PlotTable.from_arrays(range_m=g.range_m - beta_rows[:, 0],
                                         azimuth_rad=np.mod(g.azimuth_rad - beta_rows[:, 1], 2 * np.pi),
                                         radar=radar, time_s=g.time_s, altitude_m=height)
            pos = plots_to_enu(sites, corr, frame, None, height)[0]
            # a row whose corrected range no longer reaches its height has no position:
            # it drops out of this pass (zero weight) instead of poisoning the system
            solved = np.isfinite(pos).all(axis=1)
            pos[~solved] = g.enu[~solved]
            dt = theta[layout.n_field:]
            pos[:, :2] += vel[:, :2] * dt[radar][:, None]  # y(tau) = x(tau) - v dt
            sens, plot_cov = position_sensitivity(geo, radar, pos, vel, np.zeros((len(g), 4)),
                                                  frame, [RANGE_OFFSET, AZIMUTH_OFFSET, TIME_OFFSET])
            a_h = height_sensitivity(geo, radar, pos, frame)
            if weight is None:
                height_cov = height_sigma[:, None, None] ** 2 * np.einsum("ni,nj->nij", a_h, a_h)
                weight = self._row_weights(sites, radar, plot_cov + height_cov)
            elif cfg.outlier_ratio > 0:
                newly = inconsistent_groups(pos[:, :2], weight, g.group, ng, solved,
                                            cfg.outlier_ratio) & consistent
                if newly.any():
                    consistent &= ~newly
                    extra = min(extra + 1, 3) if passes == cfg.iterations + extra else extra
            solved &= consistent[g.group]
            if not cfg.estimate_time:
                sens[:, :, 2] = 0.0
            rho_rows, az_rows = geo.polar(radar, pos)[:2]
            beta_full = np.c_[beta_rows, dt[radar]]
            # the placed height moves a row by a_h (dh/dnu) dnu: y - D beta + G nu = x
            g_nu = a_h[:, :, None] * dnu[:, None, :]
            y = pos[:, :2] + np.einsum("nij,nj->ni", sens, beta_full) - np.einsum("nij,j->ni", g_nu, nu)
            w_pass = np.where(solved[:, None, None], weight, 0.0)
            info, rhs = self._data_normal(layout, radar, rho_rows, az_rows, g.time_s, sens, y,
                                          w_pass, g.group, ng, -g_nu)
            prior = self._lipschitz(layout, geo, radar, pos, rho_rows, az_rows)
            mat = self._system(info, prior, layout, has_data, pinned_nuisance, pinned_cols)
            theta_prev, theta = theta, self._solve(mat, rhs)
            # the common time offset is exactly unobservable: publish the sum-zero one
            tcols = layout.n_field + np.flatnonzero(has_data)
            theta[tcols] -= theta[tcols].mean()
            if passes == 1 and n_alt:
                # the altitude model (estimators/altitude.py): decided once, on the first pass
                c_nu = self._covariance(mat)[np.ix_(layout.nuisance_cols, layout.nuisance_cols)]
                model, w = choose_altitude_model(cfg.altitude_model, theta[layout.nuisance_cols],
                                                 c_nu, cfg.altitude_test_probability)
                fitted = nuisance_report(theta[layout.nuisance_cols], c_nu, "pressure")
                alt_report = dict(fitted, wald_statistic=w) if model == "pressure" else \
                    {"model": "geometric", "wald_statistic": w, "fitted": fitted}
                if model == "geometric":
                    pinned_nuisance = True
                    theta[layout.nuisance_cols] = 0.0
                    extra = max(extra, 1)      # one more pass at exact heights
            if passes == 1 and cfg.harmonic_test_probability > 0 and cfg.azimuth_harmonics > 0:
                pinned_cols, harmonics_report = self._select_harmonics(layout, theta, mat, has_data)
                if pinned_cols.size:
                    theta[pinned_cols] = 0.0
                    extra = max(extra, 1)      # one more pass without them
            beta_rows = self._field_at(layout, theta, radar, rho_rows, az_rows, g.time_s)
        if not pinned_nuisance:
            c_nu = self._covariance(mat)[np.ix_(layout.nuisance_cols, layout.nuisance_cols)]
            alt_report = dict(nuisance_report(theta[layout.nuisance_cols], c_nu, "pressure"),
                              wald_statistic=alt_report.get("wald_statistic", 0.0))
        terms = dict(sens=sens, y=y, weight=w_pass, rho=rho_rows, az=az_rows, extra=-g_nu)
        result = self._result(sites, geo, layout, theta, mat, g, radar, ng, height, terms,
                              theta - theta_prev, passes)
        result.info["inconsistent_groups"] = int(np.count_nonzero(~consistent))
        result.info["altitude_model"] = alt_report
        result.info["harmonics"] = {sites[i].radar_id: v for i, v in harmonics_report.items()}
        return result

    def _select_harmonics(self, layout, theta, mat, has_data):
        """Columns of the harmonic blocks the data do not call for, and a report per radar.

        Per radar and field the Wald statistic W = theta_h^T C_hh^-1 theta_h of its 2K
        harmonic coefficients (C from the first pass's system) against chi^2 with 2K degrees
        of freedom: below chi2.isf(harmonic_test_probability, 2K) the block is held at zero
        for the remaining passes (the field is then range polynomial + drift in that
        component), else kept."""
        from scipy.stats import chi2
        cfg = self.config
        cov = self._covariance(mat)
        pinned, report = [], {}
        for i in np.flatnonzero(has_data):
            entry = {}
            for kind, label in ((RANGE_FIELD, "range"), (AZIMUTH_FIELD, "azimuth")):
                c = layout.harmonic_cols(i, kind)
                if not c.size:
                    continue
                th, cc = theta[c], cov[np.ix_(c, c)]
                try:
                    w = float(th @ np.linalg.solve(cc, th))
                except np.linalg.LinAlgError:
                    w = np.inf
                keep = bool(not np.isfinite(w) or w > chi2.isf(cfg.harmonic_test_probability, c.size))
                entry[label] = {"wald_statistic": w, "kept": keep}
                if not keep:
                    pinned.append(c)
            report[int(i)] = entry
        return (np.concatenate(pinned) if pinned else np.zeros(0, dtype=np.int64)), report

    @staticmethod
    def _covariance(mat):
        d = 1.0 / np.sqrt(np.maximum(np.diag(mat), 1e-300))
        return np.linalg.inv(mat * np.outer(d, d)) * np.outer(d, d)   # Jacobi-scaled inverse

    def _row_weights(self, sites, radar, plot_cov):
        """Information of one grid row: the raw plots it stands for, not the smoothed
        covariance. Smoothed rows on the grid are correlated along the track (the smoother
        spreads each plot over many rows); a row of radar i covers step / T_i scans, so

            W_row = (step / T_i) (C_plot + floor^2 I)^-1

        with C_plot the horizontal covariance of one plot from the radar's sigmas and the
        height it is solved at (``height_sensitivity``: a_h a_h^T sigma_h^2). The
        track's rows then carry its plots' information once, and the covariance of the
        result is the bound for those plots."""
        cfg = self.config
        period = np.array([s.scan_period_s for s in sites], dtype=float)[radar]
        floor = cfg.position_sigma_floor_m ** 2 * np.eye(2)
        return (cfg.grid_step_s / period)[:, None, None] * np.linalg.inv(plot_cov + floor)

    def _bases(self, r_ref, span):
        """One PolarBasis per radar (a subclass may try another function space)."""
        cfg = self.config
        return [PolarBasis(cfg.range_degree, cfg.azimuth_harmonics, r, cfg.drift_degree, span)
                for r in r_ref]

    @staticmethod
    def _local_design(layout, i, rho, az, t, sens, extra=None):
        """Rows of radar i: M (n_i, 2, 2 size + 1 + n_alt), the horizontal displacement of
        the plot per unit coefficient of its range field, azimuth field, time offset and the
        altitude nuisance (D_i Phi_i, the dt column of D_i, -G_i)."""
        phi = layout.bases[i].values(rho, az, t)
        blocks = [sens[:, :, 0, None] * phi[:, None, :], sens[:, :, 1, None] * phi[:, None, :],
                  sens[:, :, 2:3]]
        if layout.n_alt:
            blocks.append(extra if extra is not None else np.zeros((len(rho), 2, layout.n_alt)))
        return np.concatenate(blocks, axis=2)

    def _data_normal(self, layout, radar, rho, az, t, sens, y, weight, group, ng, extra=None):
        """Sum over groups of Q_g, x eliminated:
        N = sum_rows M^T W M - sum_g U_g^T S_g^-1 U_g,  U_g = sum_{rows of g} W M;
        h = sum_rows M^T W y - sum_g U_g^T S_g^-1 sum_{rows of g} W y."""
        info = np.zeros((layout.n, layout.n))
        rhs = np.zeros(layout.n)
        u = np.zeros((ng, 2, layout.n))
        wy = np.einsum("nij,nj->ni", weight, y)
        for i in range(len(layout.bases)):
            sel = np.flatnonzero(radar == i)
            if not sel.size:
                continue
            cols = np.r_[layout.cols(i, RANGE_FIELD), layout.cols(i, AZIMUTH_FIELD),
                         layout.time_col(i), layout.nuisance_cols]
            loc = self._local_design(layout, i, rho[sel], az[sel], t[sel], sens[sel],
                                     None if extra is None else extra[sel])
            wm = np.einsum("nij,njp->nip", weight[sel], loc)
            info[np.ix_(cols, cols)] += np.einsum("nip,niq->pq", loc, wm)
            rhs[cols] += np.einsum("nip,ni->p", loc, wy[sel])
            u_loc = np.zeros((ng, 2, cols.size))
            np.add.at(u_loc, group[sel], wm)
            u[:, :, cols] += u_loc
        s = np.zeros((ng, 2, 2))
        np.add.at(s, group, weight)
        sy = np.zeros((ng, 2))
        np.add.at(sy, group, wy)
        # a group whose rows all dropped out has S = 0 and no contribution (u = sy = 0)
        det = np.linalg.det(s)
        live = det > 1e-300 * np.maximum(np.einsum("gii->g", s) ** 2, 1e-300)
        s_inv = np.zeros_like(s)
        s_inv[live] = np.linalg.inv(s[live])
        su = np.einsum("gij,gjq->giq", s_inv, u)
        info -= np.einsum("gip,giq->pq", u, su)
        rhs -= np.einsum("giq,gi->q", su, sy)
        return info, rhs

    def _lipschitz(self, layout, geo, radar, pos, rho, az):
        """Quadratic form of the mean-square Lipschitz constant over each radar's groups:
        |grad d_range|^2 + |ground_range * grad d_az|^2 with
        |grad f|^2 = (df/dr dr/drho)^2 + (df/daz / rho)^2, dr/drho = rho_ground / r."""
        prior = np.zeros((layout.n, layout.n))
        q = geo.to_site(radar, pos)
        ground = np.hypot(q[:, 0], q[:, 1])
        for i, basis in enumerate(layout.bases):
            sel = radar == i
            if not sel.any():
                continue
            d_r, d_az = basis.derivatives(rho[sel], az[sel])
            gr = d_r * (ground[sel] / rho[sel])[:, None]
            ga = d_az / np.maximum(ground[sel], 1.0)[:, None]
            # range bias in metres; azimuth bias as a displacement (weight ground range^2)
            for kind, w in ((RANGE_FIELD, np.ones(sel.sum())), (AZIMUTH_FIELD, ground[sel] ** 2)):
                form = ((gr * w[:, None]).T @ gr + (ga * w[:, None]).T @ ga) / sel.sum()
                c = layout.cols(i, kind)
                prior[np.ix_(c, c)] += form / self.config.lipschitz_sigma ** 2
        return prior

    def _system(self, info, prior, layout, has_data, pinned_nuisance=False, pinned_cols=()):
        """Normal matrix: data + Lipschitz prior + time gauge (sum of dt over the radars
        with data is zero; others pinned at zero) + a whisper of ridge for radars without
        data."""
        cfg = self.config
        m = len(layout.bases)
        mat = info + prior
        tcols = layout.n_field + np.arange(m)
        scale = max(1.0, float(np.abs(np.diag(info)[tcols]).max()))
        gauge = np.zeros(layout.n)
        gauge[tcols[has_data]] = 1.0
        mat = mat + 1e3 * scale * np.outer(gauge, gauge)
        pinned = np.ones(m, dtype=bool) if not cfg.estimate_time else ~has_data
        mat[tcols[pinned], tcols[pinned]] += 1e3 * scale
        diag = np.diag(mat).copy()
        ridge = 1e-12 * np.maximum(diag, 1e-30)
        for i in np.flatnonzero(~has_data):
            c = np.r_[layout.cols(i, RANGE_FIELD), layout.cols(i, AZIMUTH_FIELD)]
            ridge[c] = 1.0
        pinned_cols = np.asarray(pinned_cols, dtype=np.int64)
        if pinned_cols.size:
            # harmonics the data do not call for (_select_harmonics): held at zero
            ridge[pinned_cols] += 1e3 * np.maximum(diag[pinned_cols], 1.0)
        if layout.n_alt:
            # exact heights chosen: the nuisance held at zero; else a whisper of prior
            ridge[layout.nuisance_cols] += (1e3 * np.maximum(diag[layout.nuisance_cols], 1.0)
                                            if pinned_nuisance else 1.0 / NUISANCE_PRIOR_SIGMA[:layout.n_alt] ** 2)
        return mat + np.diag(ridge)

    @staticmethod
    def _solve(mat, rhs):
        """Symmetric positive definite solve, Jacobi-scaled (metres and radians differ by
        orders of magnitude)."""
        if not (np.all(np.isfinite(mat)) and np.all(np.isfinite(rhs))):
            raise NumericalFailure("non-finite normal equations")
        d = 1.0 / np.sqrt(np.maximum(np.diag(mat), 1e-300))
        scaled = mat * np.outer(d, d)
        try:
            x = sla.solve(scaled, rhs * d, assume_a="pos")
        except np.linalg.LinAlgError:      # numerically semi-definite: least-norm solution
            x = sla.lstsq(scaled, rhs * d)[0]
        return x * d

    @staticmethod
    def _field_at(layout, theta, radar, rho, az, t):
        """(n, 2) range and azimuth bias of each row's radar at (rho, az, t)."""
        out = np.zeros((radar.size, 2))
        for i, basis in enumerate(layout.bases):
            sel = radar == i
            if sel.any():
                phi = basis.values(rho[sel], az[sel], t[sel])
                out[sel, 0] = phi @ theta[layout.cols(i, RANGE_FIELD)]
                out[sel, 1] = phi @ theta[layout.cols(i, AZIMUTH_FIELD)]
        return out

    def _scores_and_chi2(self, layout, theta, g, radar, ng, terms):
        """Per aircraft, the gradient of its groups' quadratic forms at theta (C, n): with
        e = y - M theta - x_g per row (x_g its group's weighted mean), -sum M^T W e; and per
        radar the residual chi^2 sum e^T W e with its degrees of freedom (a group of k rows
        has 2 (k - 1), shared by its rows, times the plots a row stands for)."""
        m = len(layout.bases)
        sens, y, w = terms["sens"], terms["y"], terms["weight"]
        fitted = np.zeros_like(y)
        locs = {}
        for i in range(m):
            sel = np.flatnonzero(radar == i)
            if not sel.size:
                continue
            cols = np.r_[layout.cols(i, RANGE_FIELD), layout.cols(i, AZIMUTH_FIELD),
                         layout.time_col(i), layout.nuisance_cols]
            loc = self._local_design(layout, i, terms["rho"][sel], terms["az"][sel], g.time_s[sel],
                                     sens[sel], terms["extra"][sel])
            fitted[sel] = np.einsum("nip,p->ni", loc, theta[cols])
            locs[i] = (sel, cols, loc)
        r = y - fitted
        s_g = np.zeros((ng, 2, 2))
        np.add.at(s_g, g.group, w)
        wr = np.einsum("nij,nj->ni", w, r)
        sy = np.zeros((ng, 2))
        np.add.at(sy, g.group, wr)
        det = np.linalg.det(s_g)
        live = det > 1e-300 * np.maximum(np.einsum("gii->g", s_g) ** 2, 1e-300)
        x_g = np.zeros((ng, 2))
        x_g[live] = np.linalg.solve(s_g[live], sy[live][..., None])[..., 0]
        e = r - x_g[g.group]
        _, air = np.unique(g.aircraft_id, return_inverse=True)
        air = air.ravel()
        scores = np.zeros((int(air.max()) + 1 if air.size else 0, layout.n))
        we = np.einsum("nij,nj->ni", w, e)
        for i, (sel, cols, loc) in locs.items():
            contrib = -np.einsum("nip,ni->np", loc, we[sel])
            part = np.zeros((scores.shape[0], cols.size))
            np.add.at(part, air[sel], contrib)
            scores[:, cols] += part
        chi = np.einsum("ni,ni->n", e, we)
        rows_in_group = np.bincount(g.group, minlength=ng)[g.group]
        live_row = np.einsum("nii->n", w) > 0
        dof_row = np.where(live_row, 2.0 * (rows_in_group - 1) / np.maximum(rows_in_group, 1), 0.0)
        # a row stands for step / T plots (its weight's factor): chi^2 and dof on that scale
        return scores, np.bincount(radar, chi, minlength=m), np.bincount(radar, dof_row, minlength=m)

    def _result(self, sites, geo, layout, theta, mat, g, radar, ng, height, terms=None,
                step_theta=None, passes=0):
        cfg = self.config
        m = len(sites)
        gpos = np.zeros((ng, 2))
        np.add.at(gpos, g.group, g.enu[:, :2])
        gpos /= np.bincount(g.group, minlength=ng)[:, None]
        grid = NodeGrid(gpos, cfg.grid_spacing_m)
        kern = grid.weights(gpos)                          # (nodes, groups)
        onehot = sp.csr_matrix((np.ones(len(g)), (g.group, radar)), shape=(ng, m))
        support = np.asarray((kern @ onehot).todense())    # (nodes, m)
        supported = support >= cfg.min_support
        nodes = np.c_[grid.positions(), np.full(grid.n, float(np.median(height)))]
        cov = self._covariance(mat)
        field = np.zeros((m, 2, grid.n))
        sigma = np.zeros((m, 2, grid.n))
        # linear maps theta -> published (range offset, range gain, azimuth mean, time offset):
        # the range field's support-weighted least-squares line dr + g r over the nodes (its
        # mean equals the field's mean, and the slope is the range gain the contract names),
        # the azimuth field's support-weighted mean, and the radar's time offset
        funcs = np.zeros((layout.n, 4 * m))
        for i, basis in enumerate(layout.bases):
            rho, az = geo.polar(np.full(grid.n, i), nodes)[:2]
            phi = basis.values(rho, az)
            w = np.where(supported[:, i], support[:, i], 0.0)
            w = w / w.sum() if w.sum() > 0 else w
            for kind in (RANGE_FIELD, AZIMUTH_FIELD):
                c = layout.cols(i, kind)
                field[i, kind] = phi @ theta[c]
                sigma[i, kind] = np.sqrt(np.maximum(np.einsum("np,pq,nq->n", phi, cov[np.ix_(c, c)], phi), 0))
            c = layout.cols(i, RANGE_FIELD)
            design = np.c_[np.ones(grid.n), rho]
            normal = design.T @ (w[:, None] * design)
            if np.count_nonzero(w) >= 2 and np.linalg.cond(normal) < 1e12:
                funcs[c, 4 * i:4 * i + 2] = (np.linalg.solve(normal, design.T @ (w[:, None] * phi))).T
            else:
                funcs[c, 4 * i] = phi.T @ w
            funcs[layout.cols(i, AZIMUTH_FIELD), 4 * i + 2] = phi.T @ w
            funcs[layout.time_col(i), 4 * i + 3] = 1.0
        cov_all = funcs.T @ cov @ funcs
        means = funcs.T @ theta
        checks = [RadarCheck(iterations=int(passes)) for _ in sites]
        inflation = np.ones(4 * m)
        if terms is not None:
            scores, chi2, dof = self._scores_and_chi2(layout, theta, g, radar, ng, terms)
            q = scores @ cov @ funcs                       # scores mapped onto the published values
            c = q.shape[0]
            if c >= 3:
                sand = np.sum(q ** 2, axis=0) * c / (c - 1.0)
                clusters = (np.abs(q) > 1e-12 * np.sqrt(np.maximum(np.diag(cov_all), 1e-300))).sum(axis=0)
                inflation = significant_inflation(np.diag(cov_all), sand, clusters)
                cov_all = cov_all * np.outer(inflation, inflation)
            sig_all = np.sqrt(np.maximum(np.diag(cov_all), 0.0))
            step_pub = np.abs(funcs.T @ step_theta) / np.where(sig_all > 0, sig_all, np.inf)
            for i, ck in enumerate(checks):
                ck.chi2, ck.dof = float(chi2[i]), float(dof[i])
                ck.step_sigma = float(np.max(step_pub[4 * i:4 * i + 4]))
                ck.covariance_scale = float(np.max(inflation[4 * i:4 * i + 4]))
        biases = []
        limits = cfg.max_sigmas
        params = [0, 1, 2, 3] if cfg.estimate_time else [0, 1, 2]
        for i, s in enumerate(sites):
            sl = slice(4 * i, 4 * i + 4)
            c4 = cov_all[sl, sl].copy()
            if not cfg.estimate_time:
                c4[3, :] = c4[:, 3] = 0.0
            sig = np.sqrt(np.maximum(np.diag(c4)[params], 0.0))
            finite = np.all(np.isfinite(means[sl])) and np.all(np.isfinite(c4))
            valid = bool(supported[:, i].any() and finite and np.all(sig <= limits[params]))
            if supported[:, i].any() and not finite:
                LOG.warning("nonparametric: %s invalid, non-finite estimate", s.radar_id)
            vec = means[sl] if valid else np.zeros(4)
            biases.append(RadarBias(s.radar_id, range_offset_m=float(vec[0]),
                                    range_gain=float(vec[1]),
                                    azimuth_offset_rad=float(vec[2]),
                                    time_offset_s=float(vec[3]) if cfg.estimate_time else 0.0,
                                    valid=valid, covariance=c4 if valid else np.zeros((4, 4)),
                                    plots_used=int(np.count_nonzero(radar == i))))
        # a radar without support has no field: zeros, not extrapolated values
        empty = ~supported.any(axis=0)
        field[empty] = 0.0
        shape = (m, grid.ny, grid.nx)
        bf = BiasField(radar_ids=[s.radar_id for s in sites], frame=geo.frame, east_m=grid.east,
                       north_m=grid.north,
                       range_offset_m=field[:, RANGE_FIELD].reshape(shape),
                       azimuth_offset_rad=field[:, AZIMUTH_FIELD].reshape(shape),
                       support=support.T.reshape(shape), method=self.name)
        if cfg.field_path:
            save_field(bf, cfg.field_path)
        est = [RANGE_OFFSET, RANGE_GAIN, AZIMUTH_OFFSET] + ([TIME_OFFSET] if cfg.estimate_time else [])
        verdict = apply_checks(biases, checks, cfg, est)
        info = {"field": bf, **verdict,
                "field_sigma": {"range_offset_m": sigma[:, RANGE_FIELD].reshape(shape),
                                "azimuth_offset_rad": sigma[:, AZIMUTH_FIELD].reshape(shape)},
                "coefficients": theta[:layout.n_field].tolist(),
                "grid_nodes": int(grid.n), "groups": int(ng), "grid_rows": int(len(g)),
                "time_offset_s": theta[layout.n_field:].tolist(),
                "estimated_parameters": [BIAS_PARAMETERS[k] for k in est]}
        return EstimateResult(self.name, biases, info, 0.0)

    def _empty(self, sites, reason="no group of simultaneous plots of two radars"):
        checks = {s.radar_id: RadarCheck(valid=False, reason=reason).to_dict() for s in sites}
        return EstimateResult(self.name, [RadarBias(s.radar_id, valid=False) for s in sites],
                              {"field": None, "groups": 0, "checks": checks}, 0.0)
