"""Shared machinery of every bias estimator: inputs, results, registry, geometry, residuals,
the trajectory model, and the information-matrix -> covariance/validity logic.

Measurement model of radar i (docs/design.md section 1), for a plot reported at time tau:

    z_r  = (1 + g_i) * r_i(x(tau - dt_i)) + dr_i + w_r
    z_az = az_i(x(tau - dt_i)) + da_i + w_az
    z_h  = h(x(tau - dt_i)) + w_h              (only when the plot has altitude)

Bias parameters of a radar, in the contract's order (``BIAS_PARAMETERS``):
(range_offset_m, range_gain, azimuth_offset_rad, time_offset_s).

Jacobians of one plot's prediction w.r.t. the bias parameters (v = dx/dt, H = d(r, az)/dx):

    d z_r/d dr = 1,   d z_r/d g = r,   d z_az/d da = 1,
    d z_r/d dt = -(1 + g) H_r . v,    d z_az/d dt = -H_az . v,    d z_h/d dt = -up . v

Time-offset convention: a time offset common to every radar is not observable (it moves
each track along itself), so time offsets are relative. Every estimator publishes them so
that they sum to zero over each group of radars estimated together (radars linked by
common aircraft), see ``biases_from_information``.

Positions are in one common ENU frame (``LocalFrame``; default: tangent at the centroid of
the sites). Everything here is vectorised over plots; loops run over radars or tracks only.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.stats import chi2 as chi2_distribution

from radar_bias.model.geodesy import (LocalFrame, SiteSet, ecef_to_geodetic, geodetic_to_ecef,
                                     polar_jacobian, wrap_angle, TWO_PI)
from radar_bias.model.types import BIAS_PARAMETERS, PlotTable, RadarBias, RadarSite
from radar_bias.estimators.altitude import (ALTITUDE_MODELS, NUISANCE_PRIOR_SIGMA, altitude_design,
                                            geometric_height, height_slope_per_kelvin)

RANGE_OFFSET, RANGE_GAIN, AZIMUTH_OFFSET, TIME_OFFSET = range(4)


# --------------------------------------------------------------------------- inputs, results

@dataclass
class EstimatorInput:
    """What every estimator consumes.

    ``aircraft_id`` is, per plot, the cross-radar aircraft label (-1 = not associated);
    it comes from the tracking chain (in core tests: ``plots.truth_id``).
    """

    sites: list[RadarSite]
    plots: PlotTable
    aircraft_id: np.ndarray
    frame: LocalFrame | None = None
    smoothed: object | None = None

    def __post_init__(self):
        self.aircraft_id = np.asarray(self.aircraft_id, dtype=np.int64)
        if self.aircraft_id.shape != (len(self.plots),):
            raise ValueError("aircraft_id must have one entry per plot")
        if self.frame is None:
            self.frame = centroid_frame(self.sites)


def centroid_frame(sites: list[RadarSite]) -> LocalFrame:
    """ENU frame tangent to the ellipsoid below the ECEF centroid of the sites."""
    ecef = geodetic_to_ecef(np.radians([s.latitude_deg for s in sites]),
                            np.radians([s.longitude_deg for s in sites]),
                            np.array([s.height_m for s in sites], dtype=float))
    lat, lon, _ = ecef_to_geodetic(ecef.mean(axis=0))
    return LocalFrame(float(lat), float(lon), 0.0)


@dataclass
class EstimateResult:
    method: str
    biases: list[RadarBias]
    info: dict
    seconds: float

    def to_dict(self) -> dict:
        return {"method": self.method, "estimates": [b.to_dict() for b in self.biases],
                "seconds": float(self.seconds)}


# --------------------------------------------------------------------------- configuration

@dataclass
class EstimatorConfig:
    """Parameters common to every estimator (ROS-parameter-like names).

    A radar is reported ``valid`` only if every parameter it estimates has a standard
    deviation (from the estimator's own information matrix) below ``max_sigma_*``; the
    defaults are the EUROCONTROL bounds on the biases themselves: an estimate less precise
    than the bias it estimates does not determine it.
    """

    # Real radars have all four terms (docs/design.md section 1), and leaving an actual gain or
    # time offset out of the model biases the offsets by tens of metres: estimate them by
    # default; switch off only for data known to lack them.
    estimate_gain: bool = True
    estimate_time: bool = True
    max_sigma_range_offset_m: float = 100.0
    max_sigma_range_gain: float = 5.4e-4          # 1 m/NM
    max_sigma_azimuth_offset_rad: float = float(np.radians(0.1))
    max_sigma_time_offset_s: float = 0.1
    # reported altitude: "auto" | "pressure" | "geometric" (estimators/altitude.py)
    altitude_model: str = "auto"
    altitude_test_probability: float = 0.01   # auto: exact heights rejected below this
    # self-checks (estimators/checks.py): a radar failing one is valid: false with the reason
    max_step_sigma: float = 0.2            # last solver step, in sigmas of each parameter
    max_chi2_dof: float = 9.0              # residuals against the noise model (3x the sigma)
    max_condition_number: float = 1.0e8    # of each radar's correlation matrix
    max_abs_range_offset_m: float = 5000.0  # beyond: the solver ran away (not a bias)
    max_abs_range_gain: float = 0.05
    max_abs_azimuth_offset_rad: float = float(np.radians(5.0))
    max_abs_time_offset_s: float = 30.0

    def validate(self):
        for f in fields(self):
            if f.name.startswith(("max_sigma_", "max_abs_", "max_step", "max_chi2", "max_condition")) \
                    and not getattr(self, f.name) > 0:
                raise ValueError(f"{f.name} must be > 0")
        if not 0.0 < self.altitude_test_probability < 1.0:
            raise ValueError("altitude_test_probability must be in (0, 1)")
        if self.altitude_model not in ALTITUDE_MODELS:
            raise ValueError(f"altitude_model must be one of {ALTITUDE_MODELS}")

    @property
    def estimated_parameters(self) -> list[int]:
        """Indices into BIAS_PARAMETERS of the estimated parameters, in contract order."""
        out = [RANGE_OFFSET]
        if self.estimate_gain:
            out.append(RANGE_GAIN)
        out.append(AZIMUTH_OFFSET)
        if self.estimate_time:
            out.append(TIME_OFFSET)
        return out

    @property
    def max_sigmas(self) -> np.ndarray:
        return np.array([self.max_sigma_range_offset_m, self.max_sigma_range_gain,
                         self.max_sigma_azimuth_offset_rad, self.max_sigma_time_offset_s])

    @classmethod
    def from_params(cls, params: dict | None, prefix: str = ""):
        """Build from a flat dict of parameters. Keys may carry ``<prefix>.``; keys with any
        other dotted prefix belong to another component and are ignored; unknown plain keys
        are an error (a typo must not pass silently)."""
        names = {f.name: f for f in fields(cls)}
        kwargs = {}
        for key, value in (params or {}).items():
            if "." in key:
                head, _, key = key.rpartition(".")
                if head != prefix:
                    continue
            if key == "method":
                continue
            if key not in names:
                raise ValueError(f"unknown parameter {key!r} for {cls.__name__}")
            kwargs[key] = coerce_value(value, names[key].type)
        cfg = cls(**kwargs)
        cfg.validate()
        return cfg


def coerce_value(value, type_name):
    """A parsed parameter value to a config field's type (given as the dataclass field's
    type or its name); ROS doubles must be written as floats, so ints are widened here."""
    t = type_name if isinstance(type_name, str) else getattr(type_name, "__name__", "")
    if t == "bool":
        if isinstance(value, str):
            return value.strip().lower() in ("1", "true", "yes", "on")
        return bool(value)
    if t == "int":
        return int(value)
    if t == "float":
        return float(value)
    if t == "str":
        return str(value)
    return value


# --------------------------------------------------------------------------- registry

class Estimator:
    """Base class: subclasses set ``name`` and ``config_class`` and implement ``estimate``."""

    name: str = ""
    config_class: type = EstimatorConfig

    def __init__(self, config: EstimatorConfig | None = None):
        self.config = config if config is not None else self.config_class()
        self.config.validate()

    def estimate(self, data: EstimatorInput) -> EstimateResult:  # pragma: no cover - abstract
        raise NotImplementedError


ESTIMATORS: dict[str, type] = {}


def register_estimator(cls):
    """Class decorator: add an Estimator subclass to ``ESTIMATORS`` under ``cls.name``."""
    if not cls.name:
        raise ValueError("an estimator needs a name")
    ESTIMATORS[cls.name] = cls
    return cls


def make_estimator(name: str, params: dict | None = None) -> Estimator:
    """Estimator registered as ``name`` configured from a flat parameter dict."""
    import radar_bias.estimators  # noqa: F401  (fills the registry)
    if name not in ESTIMATORS:
        raise ValueError(f"unknown method {name!r}; known: {sorted(ESTIMATORS)}")
    cls = ESTIMATORS[name]
    return cls(cls.config_class.from_params(params, prefix=name))


class Timer:
    def __enter__(self):
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.start


# --------------------------------------------------------------------------- geometry

class SiteFrames:
    """Rigid transforms from the common ENU frame to each radar's own ENU frame.

    q_i = R_i p + t_i   (p common ENU, q_i the same point in radar i's ENU)
    """

    def __init__(self, sites: list[RadarSite], frame: LocalFrame):
        self.sites = list(sites)
        self.frame = frame
        rots, trans = [], []
        for s in self.sites:
            rot, t = frame.transform_to(s.geometry().frame)
            rots.append(rot)
            trans.append(t)
        self.rotation = np.array(rots).reshape(-1, 3, 3)
        self.translation = np.array(trans).reshape(-1, 3)
        self.range_sigma = np.array([s.range_sigma_m for s in self.sites], dtype=float)
        self.azimuth_sigma = np.array([s.azimuth_sigma_rad for s in self.sites], dtype=float)
        self.reports_altitude = np.array([s.reports_altitude for s in self.sites], dtype=bool)
        # site positions in the common frame: q = 0  <=>  p = -R^T t
        self.site_enu = -np.einsum("mji,mj->mi", self.rotation, self.translation)

    def to_site(self, radar, p):
        """Common-frame points p (n, 3) seen by radars ``radar`` (n,) -> site ENU (n, 3)."""
        return np.einsum("nij,nj->ni", self.rotation[radar], p) + self.translation[radar]

    def polar(self, radar, p):
        """Geometric slant range and azimuth of p from each plot's radar, plus site ENU."""
        q = self.to_site(radar, p)
        rng = np.sqrt(np.einsum("ni,ni->n", q, q))
        az = np.mod(np.arctan2(q[:, 0], q[:, 1]), TWO_PI)
        return rng, az, q

    def polar_jacobian(self, radar, p, q=None):
        """d(range, azimuth)/d(common-frame position), shape (n, 2, 3)."""
        if q is None:
            q = self.to_site(radar, p)
        return polar_jacobian(q) @ self.rotation[radar]


def height_and_up(frame: LocalFrame, p):
    """Height above the ellipsoid of common-frame points p (n, 3) and its gradient
    dh/dp = the ellipsoid normal at the point, expressed in the common frame."""
    lat, lon, h = frame.enu_to_geodetic(p)
    cl = np.cos(lat)
    up_ecef = np.stack([cl * np.cos(lon), cl * np.sin(lon), np.sin(lat)], axis=-1)
    return h, up_ecef @ frame.rotation.T


def bias_matrix(sites: list[RadarSite], biases: list[RadarBias] | None) -> np.ndarray:
    """(n_sites, 4) array of bias parameters (zeros when ``biases`` is None)."""
    out = np.zeros((len(sites), 4))
    if biases:
        by_id = {b.radar_id: b for b in biases}
        for i, s in enumerate(sites):
            if s.radar_id in by_id:
                out[i] = by_id[s.radar_id].vector()
    return out


def one_site_set_solve(n_plots: int, n_radars: int) -> bool:
    """Whether ``plots_to_enu`` converts ``n_plots`` plots of ``n_radars`` radars in one
    ``SiteSet`` solve (few plots) rather than per radar."""
    return n_plots < 2000 * n_radars


def plots_to_enu(sites: list[RadarSite], plots: PlotTable, frame: LocalFrame,
                 biases: np.ndarray | None = None, height_m=None, one_solve: bool | None = None):
    """Plots -> common-frame ENU positions after removing ``biases`` ((n_sites, 4) array).

    Plots with altitude are points (range, azimuth, height); for plots without altitude the
    position on the arc at height ``height_m`` (scalar or per plot; default 0) is returned.
    Rows that cannot be solved are NaN. Returns (positions (n, 3), true times (n,)).
    ``one_solve``: every plot in one ``SiteSet`` solve (True) or per radar (False); None:
    as ``one_site_set_solve`` says for these plots.
    """
    b = np.zeros((len(sites), 4)) if biases is None else np.asarray(biases, dtype=float)
    n = len(plots)
    h = np.asarray(plots.altitude_m, dtype=float).copy()
    fill = np.broadcast_to(np.zeros(1) if height_m is None else np.asarray(height_m, float), (n,))
    h = np.where(np.isfinite(h), h, fill)
    radar = plots.radar.astype(np.int64)
    rng = (plots.range_m - b[radar, 0]) / (1.0 + b[radar, 1])
    az = np.mod(plots.azimuth_rad - b[radar, 2], TWO_PI)
    present = np.unique(radar)
    if one_site_set_solve(n, len(present)) if one_solve is None else one_solve:
        # few plots (one aircraft): every radar's plots in one solve (SiteSet, each plot
        # with its own antenna), not one small solve per radar
        ecef = site_set(sites).plot_to_ecef(radar, rng, az, h)
        return frame.ecef_to_enu(ecef).reshape(n, 3), plots.time_s - b[radar, 3]
    out = np.full((n, 3), np.nan)
    for i in present:                 # many plots: per radar, with its own frame's products
        rows = np.flatnonzero(radar == i)
        out[rows] = frame.ecef_to_enu(sites[i].geometry().plot_to_ecef(rng[rows], az[rows], h[rows]))
    return out, plots.time_s - b[radar, 3]


_SITE_SETS = {}


def site_set(sites) -> SiteSet:
    """``SiteSet`` of a list of sites (cached by their positions: built per estimator call
    otherwise, for every aircraft)."""
    key = tuple((s.latitude_deg, s.longitude_deg, s.height_m) for s in sites)
    got = _SITE_SETS.get(key)
    if got is None:
        if len(_SITE_SETS) > 64:
            _SITE_SETS.clear()
        got = _SITE_SETS[key] = SiteSet.of(sites)
    return got


def predict_plots(geometry: SiteFrames, radar, p, bias_rows, frame: LocalFrame | None = None):
    """Predicted (range, azimuth[, height]) of plots whose true positions are p (n, 3) under
    bias rows (n, 4). Returns (z_r, z_az, z_h or None)."""
    rng, az, _ = geometry.polar(radar, p)
    z_r = (1.0 + bias_rows[:, 1]) * rng + bias_rows[:, 0]
    z_az = np.mod(az + bias_rows[:, 2], TWO_PI)
    z_h = height_and_up(frame, p)[0] if frame is not None else None
    return z_r, z_az, z_h


def plot_jacobians(geometry: SiteFrames, radar, p, velocity, bias_rows, frame=None):
    """Jacobians of one plot's prediction.

    Returns (H_pos (n, 3, 3), H_bias (n, 3, 4)), rows (range, azimuth, height), H_pos w.r.t.
    the true position x(tau - dt), H_bias w.r.t. (dr, g, da, dt) (see module docstring).
    The height row is zero when ``frame`` is None.
    """
    rng, _, q = geometry.polar(radar, p)
    hp = geometry.polar_jacobian(radar, p, q)
    n = len(rng)
    h_pos = np.zeros((n, 3, 3))
    h_pos[:, 0] = (1.0 + bias_rows[:, 1])[:, None] * hp[:, 0]
    h_pos[:, 1] = hp[:, 1]
    if frame is not None:
        h_pos[:, 2] = height_and_up(frame, p)[1]
    h_bias = np.zeros((n, 3, 4))
    h_bias[:, 0, 0] = 1.0
    h_bias[:, 0, 1] = rng
    h_bias[:, 1, 2] = 1.0
    h_bias[:, :, 3] = -np.einsum("nmi,ni->nm", h_pos, velocity)
    return h_pos, h_bias


# --------------------------------------------------------------------------- trajectory model

def segment_tracks(aircraft_id, time_s, max_gap_s: float):
    """Split each aircraft's plots into segments without gaps longer than ``max_gap_s``.

    Returns a segment label per plot (-1 where ``aircraft_id`` < 0), labels 0..S-1.
    """
    aircraft_id = np.asarray(aircraft_id)
    out = np.full(aircraft_id.shape, -1, dtype=np.int64)
    rows = np.flatnonzero(aircraft_id >= 0)
    if rows.size == 0:
        return out
    order = rows[np.lexsort((time_s[rows], aircraft_id[rows]))]
    a, t = aircraft_id[order], time_s[order]
    new = np.ones(order.size, dtype=bool)
    new[1:] = (a[1:] != a[:-1]) | (np.diff(t) > max_gap_s)
    out[order] = np.cumsum(new) - 1
    return out


def uniform_bspline_basis(u, degree: int):
    """Uniform B-spline basis on one knot interval, local parameter u in [0, 1).

    degree 1 (polyline): (1 - u, u)
    degree 3 (cubic):    ((1-u)^3, 3u^3 - 6u^2 + 4, -3u^3 + 3u^2 + 3u + 1, u^3) / 6
    Returns (weights (n, degree+1), d weights / du (n, degree+1)).
    """
    u = np.asarray(u, dtype=float)
    if degree == 1:
        w = np.stack([1.0 - u, u], axis=-1)
        dw = np.stack([-np.ones_like(u), np.ones_like(u)], axis=-1)
    elif degree == 3:
        u2, u3 = u * u, u * u * u
        w = np.stack([(1 - u) ** 3, 3 * u3 - 6 * u2 + 4, -3 * u3 + 3 * u2 + 3 * u + 1, u3],
                     axis=-1) / 6.0
        dw = np.stack([-3 * (1 - u) ** 2, 9 * u2 - 12 * u, -9 * u2 + 6 * u + 3, 3 * u2],
                      axis=-1) / 6.0
    else:
        raise ValueError("degree must be 1 (polyline) or 3 (cubic B-spline)")
    return w, dw


class TrajectorySet:
    """Trajectories of many track segments, each x(t) = sum_k B_k(t) c_k on a uniform time
    grid of step h (degree 1: a 3-D polyline whose vertices are the c_k, the seed's model;
    degree 3: a cubic B-spline whose control points are the c_k).

    Segment s covers [t0_s, t0_s + n_int_s h] with n_int_s + degree control points, stored
    in one flat array (offset_s .. offset_s + n_ctrl_s - 1). Times outside are extrapolated
    by the end interval's polynomial.
    """

    def __init__(self, seg_t_min, seg_t_max, step_s: float, degree: int, margin_s: float = 1.0):
        self.step = float(step_s)
        self.degree = int(degree)
        lo = np.asarray(seg_t_min, dtype=float) - margin_s
        span = np.asarray(seg_t_max, dtype=float) + margin_s - lo
        self.n_int = np.maximum(1, np.ceil(span / self.step).astype(np.int64))
        self.t0 = lo - 0.5 * (self.n_int * self.step - span)   # centre the grid on the data
        self.n_ctrl = self.n_int + self.degree
        self.offset = np.concatenate([[0], np.cumsum(self.n_ctrl)[:-1]]).astype(np.int64)
        self.total = int(self.n_ctrl.sum())

    @classmethod
    def stacked(cls, sets: list["TrajectorySet"]) -> "TrajectorySet":
        """One set holding the segments of ``sets`` (same step and degree) in order, each
        set's control points after those of the previous ones."""
        if len(sets) == 1:
            return sets[0]
        if any(s.step != sets[0].step or s.degree != sets[0].degree for s in sets):
            raise ValueError("stacked trajectory sets need one grid step and degree")
        out = cls.__new__(cls)
        out.step, out.degree = sets[0].step, sets[0].degree
        out.n_int = np.concatenate([s.n_int for s in sets])
        out.t0 = np.concatenate([s.t0 for s in sets])
        out.n_ctrl = np.concatenate([s.n_ctrl for s in sets])
        first = np.concatenate([[0], np.cumsum([s.total for s in sets])[:-1]]).astype(np.int64)
        out.offset = np.concatenate([s.offset + f for s, f in zip(sets, first)])
        out.total = int(sum(s.total for s in sets))
        return out

    def basis(self, segment, t):
        """Control-point indices (n, degree+1) and weights, d weights/dt at times t."""
        s = (t - self.t0[segment]) / self.step
        j = np.clip(np.floor(s).astype(np.int64), 0, self.n_int[segment] - 1)
        w, dw = uniform_bspline_basis(s - j, self.degree)
        idx = (self.offset[segment] + j)[:, None] + np.arange(self.degree + 1)
        return idx, w, dw / self.step

    def evaluate(self, ctrl, segment, t):
        idx, w, dw = self.basis(segment, t)
        c = ctrl[idx]
        return np.einsum("nk,nkc->nc", w, c), np.einsum("nk,nkc->nc", dw, c)

    def second_difference(self, coordinates: int = 1) -> sp.csr_matrix:
        """Matrix D with (D c)_k = (c_{k-1} - 2 c_k + c_{k+1}) / h^2 within each segment:
        the acceleration at the grid nodes (exact for the cubic B-spline). With
        ``coordinates`` d: D (x) I_d, for control points of d coordinates flattened
        (row d r + j, column d k + j). Built in CSR form directly (three entries a row)."""
        d = int(coordinates)
        inner = [off + np.arange(1, n - 1) for off, n in zip(self.offset, self.n_ctrl) if n > 2]
        if not inner:
            return sp.csr_matrix((0, d * self.total))
        nodes = np.concatenate(inner)[:, None] + np.arange(-1, 2)                  # (r, 3)
        cols = d * nodes[:, None, :] + np.arange(d)[None, :, None]               # (r, d, 3)
        vals = np.broadcast_to(np.array([1.0, -2.0, 1.0]) / self.step ** 2, cols.shape)
        return sp.csr_matrix((vals.ravel(), cols.ravel(), np.arange(0, cols.size + 1, 3)),
                             shape=(d * nodes.shape[0], d * self.total))

    def fit(self, segment, t, positions, weights=None, accel_sigma=50.0):
        """Linear least-squares fit of the control points to positions (n, 3) at times t,
        with the acceleration prior; rows with NaN are skipped. Returns ctrl (total, 3)."""
        from scipy.linalg import cho_solve_banded, cholesky_banded
        from radar_bias.estimators.normal import prior_band
        ok = np.all(np.isfinite(positions), axis=1)
        idx, w, _ = self.basis(segment[ok], t[ok])
        wt = np.ones(ok.sum()) if weights is None else np.asarray(weights)[ok]
        # normal matrix N = B^T W B + D^T D / sigma^2 + 1e-12 I (one for the 3 coordinates),
        # banded (bandwidth max(degree, 2)), in lower band storage, by a banded Cholesky
        k = idx.shape[1]
        bw = max(k - 1, 2)
        ab = prior_band(self.second_difference() / accel_sigma, self.total, bw)
        ab[0] += 1e-12
        for o in range(k):
            vals = (w[:, o:] * w[:, :k - o]) * wt[:, None]             # w_(l + o) w_l
            ab[o] += np.bincount(idx[:, :k - o].ravel(), vals.ravel(), minlength=self.total)
        rhs = np.zeros((self.total, 3))
        pw = positions[ok] * wt[:, None]
        for c in range(3):
            rhs[:, c] = np.bincount(idx.ravel(), (w * pw[:, c:c + 1]).ravel(), minlength=self.total)
        return cho_solve_banded((cholesky_banded(ab, lower=True, check_finite=False), True), rhs,
                                check_finite=False)


# --------------------------------------------------------------------------- the joint problem

@dataclass
class TrajectoryModelConfig:
    """The nuisance-trajectory model shared by parametric, maximum likelihood and the CRLB."""

    grid_step_s: float = 10.0
    spline_degree: int = 3          # 1 = polyline (seed), 3 = cubic B-spline
    max_gap_s: float = 60.0         # a longer gap starts a new track segment
    accel_sigma_mps2: float = 50.0  # weak prior on node accelerations (keeps empty intervals determined)
    altitude_sigma_m: float = 8.0   # random error of reported altitude (100 ft coding: 8.8 m)
    default_height_m: float = 8000.0  # initial height of tracks seen by primary radars only


class TrackBiasProblem:
    """Joint weighted least squares over track control points, radar biases and (optionally)
    the altitude nuisance.

    Unknowns x = [c (all segments' control points, 3 each, flattened) ; b (estimated bias
    parameters of the radars in ``radar_slots``, radar-major) ; nu (``n_alt`` altitude
    nuisance parameters shared by all radars, ``estimators.altitude``: (a, dT) or none)].
    Residuals f(x), one triple per plot:

        f_r  = (z_r_pred - z_r) / sigma_r
        f_az = wrap(z_az_pred - z_az) / sigma_az
        f_h  = (h(x(tau - dt)) - (z_h + a + dT F(z_h))) / sigma_h   (zero row when the plot
                                                     has no altitude: an arc residual,
                                                     elevation free)
        plus the trajectory prior rows  D c / accel_sigma.

    A plot made inactive (``active`` False: rejected as an outlier) contributes zero rows.
    To first order f_r, f_az of a plot without altitude is the (weighted) distance from the
    track point to the plot's arc. ``solve`` is Gauss-Newton with the control points
    eliminated by a banded Cholesky factorisation of their block (Schur complement onto the
    biases; ``linearise`` and ``estimators.normal``), a weak Gaussian prior on the biases
    (``bias_prior_sigma``, centred on ``prior_centre``) that keeps undetermined directions
    near the start, a trust region on the bias step and a backtracking line search; the
    reported information excludes that prior.
    """

    def __init__(self, geometry: SiteFrames, plots: PlotTable, segment: np.ndarray,
                 estimated: list[int], model: TrajectoryModelConfig,
                 fixed_biases: np.ndarray | None = None,
                 bias_prior_sigma: np.ndarray | None = None, n_alt: int = 0):
        keep = segment >= 0
        self.geometry = geometry
        self.frame = geometry.frame
        self.model = model
        self.source_rows = np.flatnonzero(keep)          # rows of ``plots`` in the problem
        self.plots = plots.select(keep)
        seg = segment[keep]
        uniq, self.segment = np.unique(seg, return_inverse=True)
        self.segment_labels = uniq
        self.n = len(self.plots)
        self.radar_slots = np.unique(self.plots.radar).astype(np.int64)     # global radar indices
        self.slot = np.searchsorted(self.radar_slots, self.plots.radar)
        self.estimated = list(estimated)
        self.n_est = len(self.estimated)
        m_all = len(geometry.sites)
        self.fixed = np.zeros((m_all, 4)) if fixed_biases is None else np.array(fixed_biases, float)
        # weak prior: a few times the EUROCONTROL bounds; keeps per-aircraft problems
        # (where e.g. gain and offset are nearly collinear) near physical values
        self.prior_sigma = (np.array([300.0, 1e-3, np.radians(0.3), 1.0])
                            if bias_prior_sigma is None else np.asarray(bias_prior_sigma, float))
        t = self.plots.time_s
        tmin = np.full(uniq.size, np.inf)
        tmax = np.full(uniq.size, -np.inf)
        np.minimum.at(tmin, self.segment, t)
        np.maximum.at(tmax, self.segment, t)
        self.traj = TrajectorySet(tmin, tmax, model.grid_step_s, model.spline_degree)
        self.n_traj = 3 * self.traj.total
        has_alt = np.isfinite(self.plots.altitude_m) & geometry.reports_altitude[self.plots.radar]
        self.has_alt = has_alt
        self.n_alt = int(n_alt) if has_alt.any() else 0
        self.n_radar_bias = self.n_est * self.radar_slots.size
        self.n_bias = self.n_radar_bias + self.n_alt
        self.accel_rows = self.traj.second_difference(coordinates=3) / model.accel_sigma_mps2
        self.sigma = np.stack([geometry.range_sigma[self.plots.radar],
                               geometry.azimuth_sigma[self.plots.radar],
                               np.full(self.n, model.altitude_sigma_m)], axis=1)
        self.z_alt = np.where(has_alt, self.plots.altitude_m, 0.0)
        self.alt_design = altitude_design(np.where(has_alt, self.plots.altitude_m, np.nan))
        self.alt_slope = height_slope_per_kelvin(np.where(has_alt, self.plots.altitude_m, np.nan))
        self.active = np.ones(self.n, dtype=bool)
        self.row_scale = np.ones(self.n)     # sqrt of a robust weight per plot (1: none)
        self.prior_centre = np.zeros(self.n_bias)
        # prior of the altitude nuisance while solving (removed from the information vector):
        # a per-aircraft problem holds it near its start with a tight one (one aircraft
        # barely determines it: its height trades with the range offsets)
        self.nuisance_prior_sigma = NUISANCE_PRIOR_SIGMA.copy()
        self.hold_nuisance = False      # True: the nuisance stays where it starts (its
                                        # information is still computed and reported)

    # --- state packing
    def bias_rows_matrix(self, xb) -> np.ndarray:
        """(n_slots, 4) full bias parameters of the problem's radars for bias vector xb."""
        b = self.fixed[self.radar_slots].copy()
        b[:, self.estimated] = np.asarray(xb)[:self.n_radar_bias].reshape(self.radar_slots.size, self.n_est)
        return b

    def bias_vector(self, biases: np.ndarray, nuisance=None) -> np.ndarray:
        nu = np.zeros(self.n_alt) if nuisance is None or not self.n_alt else np.asarray(nuisance, float)[:self.n_alt]
        return np.concatenate([np.asarray(biases)[self.radar_slots][:, self.estimated].ravel(), nu])

    def global_index(self, n_sites: int) -> np.ndarray:
        """Indices of this problem's bias vector in the global vector over all sites
        (radar-major, ``n_est`` each) followed by the ``n_alt`` nuisance parameters."""
        rb = (self.radar_slots[:, None] * self.n_est + np.arange(self.n_est)).ravel()
        return np.concatenate([rb, n_sites * self.n_est + np.arange(self.n_alt)]).astype(np.int64)

    @property
    def free_bias(self) -> np.ndarray:
        """Mask of the bias-vector entries the solver moves (all but a held nuisance)."""
        free = np.ones(self.n_bias, dtype=bool)
        if self.hold_nuisance:
            free[self.n_radar_bias:] = False
        return free

    @property
    def prior_precision(self) -> np.ndarray:
        """P0: the weak prior on every bias parameter (and nuisance) plus, when time offsets
        are estimated, a strong prior (sigma 1 ms) on their sum, which fixes the unobservable
        common time offset during the iterations (the nearly-null direction otherwise makes
        Gauss-Newton crawl)."""
        diag = np.concatenate([np.tile(1.0 / self.prior_sigma[self.estimated] ** 2, self.radar_slots.size),
                               1.0 / self.nuisance_prior_sigma[:self.n_alt] ** 2])
        p0 = np.diag(diag)
        if TIME_OFFSET in self.estimated:
            u = np.zeros(self.n_bias)
            u[self.estimated.index(TIME_OFFSET):self.n_radar_bias:self.n_est] = 1.0
            p0 += np.outer(u, u) / 1e-3 ** 2
        return p0

    def initial_state(self, biases: np.ndarray | None = None, nuisance=None,
                      heights_in_time: bool = False) -> np.ndarray:
        """Control points fitted to the plots converted with ``biases`` (n_sites, 4) and the
        altitude nuisance. A plot without altitude is converted at its segment's mean
        height, or with ``heights_in_time`` at the segment's heights interpolated at its
        time (``_heights_in_time``)."""
        b = self.fixed if biases is None else np.asarray(biases, float)
        nu = None if nuisance is None or not self.n_alt else np.asarray(nuisance, float)
        p = self.plots
        alt = np.where(self.has_alt, geometric_height(p.altitude_m, nu), np.nan)
        height = self._heights_in_time(alt) if heights_in_time else self._fill_heights(alt)
        pos, t_true = plots_to_enu(self.geometry.sites, p.with_columns(altitude_m=alt), self.frame,
                                   b, height)
        pos[~self.active] = np.nan
        ctrl = self.traj.fit(self.segment, t_true, pos, accel_sigma=self.model.accel_sigma_mps2)
        return np.concatenate([ctrl.ravel(), self.bias_vector(b, nu)])

    def _fill_heights(self, alt):
        """Heights for plots without altitude: the segment's mean altitude, else the default
        height."""
        has = np.isfinite(alt) & self.active
        s = np.bincount(self.segment, np.where(has, alt, 0.0), minlength=self.segment_labels.size)
        c = np.bincount(self.segment, has.astype(float), minlength=self.segment_labels.size)
        mean = np.where(c > 0, s / np.maximum(c, 1), self.model.default_height_m)
        return mean[self.segment]

    def _heights_in_time(self, alt):
        """Heights for plots without altitude: the segment's heights (``alt``, finite where
        reported) linearly interpolated at the plot's time (held beyond its first and last),
        else the default height. The segment's mean misplaces the plots of an aircraft
        climbing out over a primary radar (mean 3.5 km, slant ranges of 2 km: not
        convertible, left out of the linear fit, which then runs off at the segment's end)."""
        t = self.plots.time_s
        out = self._fill_heights(alt)
        has = np.isfinite(alt) & self.active
        for s in np.unique(self.segment[~has]):
            mine = self.segment == s
            known = np.flatnonzero(mine & has)
            if known.size:
                order = known[np.argsort(t[known])]
                todo = np.flatnonzero(mine & ~has)
                out[todo] = np.interp(t[todo], t[order], alt[order])
        return out

    # --- residuals and Jacobian
    def stacked(self):
        """This problem as a stack of one (``estimators.stacked``), which computes its
        residuals, Jacobian and Gauss-Newton solve (built once: it holds only what does
        not change between solves)."""
        from radar_bias.estimators.stacked import StackedProblems
        if getattr(self, "_stacked", None) is None:
            self._stacked = StackedProblems([self])
        return self._stacked

    def residuals(self, x):
        """Whitened residuals of the plots (n, 3) and of the prior rows, with what the
        Jacobian needs: (f, f_prior, pieces) (``StackedProblems.residuals``)."""
        stack = self.stacked()
        return stack.residuals(*stack.pack([x]))

    def linearise(self, x):
        """(f (n, 3), f_prior, PlotJacobian): the residuals and their Jacobian as per-plot
        blocks (``estimators.normal``), from which the normal equations are accumulated
        with the track block banded (``StackedProblems.linearise``)."""
        stack = self.stacked()
        return stack.linearise(*stack.pack([x]))

    def evaluate(self, x, jacobian=True):
        """Weighted residuals f (3n + prior rows) and, if asked, (J_traj csr, J_bias csr)."""
        if not jacobian:
            f, f_prior, _ = self.residuals(x)
            return np.concatenate([f.ravel(), f_prior])
        f, f_prior, jac = self.linearise(x)
        j_traj, j_bias = jac.to_sparse()
        return np.concatenate([f.ravel(), f_prior]), j_traj, j_bias

    def jacobian_full(self, x) -> sp.csr_matrix:
        _, jt, jb = self.evaluate(x)
        return sp.hstack([jt, jb], format="csr")

    # --- normal equations with the trajectory eliminated
    def reduced_normal(self, x, f=None, jt=None, jb=None):
        """Schur complement onto the biases.

        With N = [[A, B], [B^T, C]] = J^T J and gradient (g_t, g_b) = J^T f:
            S   = C - B^T A^-1 B               (bias information, trajectories eliminated)
            g_S = g_b - B^T A^-1 g_t           (reduced gradient)
        Returns (S, g_S, factor of A, A^-1 B, g_t, B). Without the sparse Jacobian
        (``jt`` None) the blocks are accumulated from the per-plot Jacobian with A banded
        (``linearise``, ``estimators.normal``): the same numbers, faster.
        """
        if jt is None:
            from radar_bias.estimators.normal import reduced_normal
            f_plots, f_prior, jac = self.linearise(x)
            return reduced_normal(jac, f_plots, f_prior)
        a = (jt.T @ jt).tocsc()
        a = a + sp.identity(a.shape[0], format="csc") * (1e-12 * a.diagonal().max())
        bmat = np.asarray((jt.T @ jb).todense())
        cmat = np.asarray((jb.T @ jb).todense())
        g_t = jt.T @ f
        g_b = jb.T @ f
        lu = spla.splu(a, permc_spec="COLAMD")
        ainv_b = lu.solve(bmat) if bmat.size else bmat
        s = cmat - bmat.T @ ainv_b
        s = 0.5 * (s + s.T)
        g_s = g_b - ainv_b.T @ g_t
        return s, g_s, lu, ainv_b, g_t, bmat

    def prior_cost(self, xb):
        d = xb - self.prior_centre
        return 0.5 * d @ self.prior_precision @ d

    def cost(self, x):
        f = self.evaluate(x, jacobian=False)
        return 0.5 * (f @ f) + self.prior_cost(x[self.n_traj:])

    def trust_radius(self) -> np.ndarray:
        """Largest bias step per iteration, per parameter: twice the prior sigma (600 m,
        2e-3, 0.6 deg, 2 s; 2 km and 100 K for the nuisance). A Gauss-Newton step beyond it
        (a nearly singular direction, a start far from the solution) is scaled back."""
        return 2.0 * np.concatenate([np.tile(self.prior_sigma[self.estimated], self.radar_slots.size),
                                     self.nuisance_prior_sigma[:self.n_alt]])

    def solve(self, x0, max_iterations=15, tolerance=1e-2):
        """Gauss-Newton with the Schur step, a trust region on the bias step and a
        backtracking line search.

        Every iteration of the problem, as those of many problems at once, is
        ``estimators.stacked.solve_stacked`` (this problem a stack of one).

        Minimises 0.5 |f(x)|^2 + 0.5 (b - c)^T P0 (b - c) (c = ``prior_centre``); stops when
        an iteration lowers the cost by less than ``tolerance`` (chi^2/2 units) with a bias
        step under 0.05 of its sigma, or when the line search finds no lower cost; converged
        also when the Newton decrement is below 0.5. Returns (x, info dict): ``information`` S and ``eta`` = S b - g_S,
        the information vector of the data alone (S b_data ~= eta, used to combine
        independent problems), ``gradient`` (the reduced gradient of the data cost at x),
        ``iterations``, ``cost``, ``converged``, ``step`` (the last bias step),
        ``gradient_norm`` (Newton decrement sqrt(g^T (S + P0)^-1 g) of the full cost),
        ``residual_rms``, ``plot_residuals`` (the whitened plot residuals f (n, 3) at x).
        """
        from radar_bias.estimators.stacked import solve_stacked
        return solve_stacked([self], [x0], max_iterations, tolerance)[0]

    def solve_trajectory(self, x, iterations=2, robust=False):
        """Gauss-Newton on the control points only, biases held at x's values. ``robust``:
        iteratively reweighted with Cauchy weights 1 / (1 + chi^2 / (4 dof)) per plot, so
        that a block of another aircraft's plots does not drag the track off the others
        (the weights are reset to 1 on return)."""
        from radar_bias.estimators.normal import BandedCholesky, track_normal_equations
        x = np.array(x, dtype=float)
        dof = np.where(self.has_alt, 3.0, 2.0)
        for _ in range(iterations):
            if robust:
                self.row_scale = np.ones(self.n)
                chi = self.plot_chi2(x)
                self.row_scale = 1.0 / np.sqrt(1.0 + chi / (4.0 * dof))
            f_plots, f_prior, jac = self.linearise(x)
            ab, g_t = track_normal_equations(jac, f_plots, f_prior)
            x[:self.n_traj] -= BandedCholesky(ab).solve(g_t)
        self.row_scale = np.ones(self.n)
        return x

    def _active_rows(self):
        m = np.ones((self.n, 3), dtype=bool)
        m[:, 2] = self.has_alt
        m &= self.active[:, None]
        return m.ravel()

    # --- residual statistics, outliers, scores
    def plot_residuals(self, x, plot_residuals=None) -> np.ndarray:
        """Whitened plot residuals f (n, 3) at x: ``plot_residuals`` if given (already
        computed at x, e.g. ``solve``'s ``info["plot_residuals"]``), else evaluated."""
        if plot_residuals is not None:
            return np.asarray(plot_residuals, float).reshape(self.n, 3)
        return self.evaluate(x, jacobian=False)[:3 * self.n].reshape(self.n, 3)

    def plot_chi2(self, x, plot_residuals=None) -> np.ndarray:
        """Per plot: the sum of its squared whitened residuals (2 rows, 3 with altitude)."""
        f = self.plot_residuals(x, plot_residuals)
        return np.einsum("ni,ni->n", f, f)

    def reject_outliers(self, x, tail_probability: float, per_segment: bool = False,
                        plot_residuals=None) -> int:
        """Make plots whose residual chi^2, divided by their radar's robust scale, has a tail
        probability below ``tail_probability`` inactive (mis-associated plots: another
        aircraft, a track swap; 1e-6 is about 5.3 sigma on one axis). The scale is
        the problem's median plot chi^2 over its median under the noise model (2 or 3 dof),
        clipped to [1, 4], so radars noisier than declared do not lose their good plots.
        Only plots within a factor 10 of the worst go in one call (a block of wrong plots
        makes its good neighbours look bad until the fit is redone without it); with
        ``per_segment`` the worst of each track segment (a problem of many aircraft, as the
        CRLB's groups: each aircraft's worst plots go in the same call). Returns the
        number of plots newly rejected. ``plot_residuals``: f at x with the current active
        plots, if already computed."""
        chi = self.plot_chi2(x, plot_residuals)
        ok = self.active
        dof = np.where(self.has_alt, 3.0, 2.0)
        ref = np.where(self.has_alt, 2.366, 1.386)         # median of chi^2 with 3 / 2 dof
        # one scale for the problem's plots (a radar half of whose plots here are another
        # aircraft's would have its own median ruined), between 1 and 4
        scale = float(np.clip(np.median((chi / ref)[ok]), 1.0, 4.0)) if ok.sum() >= 10 else 1.0
        bad = ok & (chi2_distribution.sf(chi / scale, dof) < tail_probability)
        # the grossest first: a block of wrong plots distorts the fit, and the good plots
        # next to them look bad until it is refitted without them
        if bad.any() and per_segment:
            worst = np.zeros(self.segment_labels.size)
            np.maximum.at(worst, self.segment[bad], chi[bad])
            bad &= chi >= 0.1 * worst[self.segment]
        elif bad.any():
            bad &= chi >= 0.1 * chi[bad].max()
        self.active = ok & ~bad
        return int(bad.sum())

    def radar_chi2(self, x, plot_residuals=None):
        """Per radar slot: (chi^2 of the range and azimuth residuals of its active plots,
        degrees of freedom). The dof share every row's part in the parameters:
        rows x (1 - parameters / all data rows). ``plot_residuals``: f at x if already
        computed (rows of plots made inactive since are not counted)."""
        f = self.plot_residuals(x, plot_residuals)
        chi = np.bincount(self.slot, np.einsum("ni,ni->n", f[:, :2], f[:, :2]) * self.active,
                          minlength=self.radar_slots.size)
        rows = np.bincount(self.slot, 2.0 * self.active, minlength=self.radar_slots.size)
        all_rows = 2.0 * self.active.sum() + float((self.has_alt & self.active).sum())
        share = min((self.n_traj + self.n_bias) / max(all_rows, 1.0), 0.9)
        return chi, rows * (1.0 - share)

    def cluster_scores(self, x, cluster):
        """Per cluster of plots (``cluster`` per plot, e.g. the aircraft label; labels
        0..C-1): its part of the reduced gradient g_S = J_b^T u, u = f - J_t A^-1 g_t (each
        segment's trajectory eliminated, its plots all in one cluster). Returns (C, n_bias);
        rows sum to g_S."""
        from radar_bias.estimators.normal import BandedCholesky, normal_equations
        f_plots, f_prior, jac = self.linearise(x)
        ab, _, _, g_t, _ = normal_equations(jac, f_plots, f_prior)
        delta = BandedCholesky(ab).solve(g_t)
        u = f_plots.reshape(self.n, 3) - jac.traj_times(delta)[:3 * self.n].reshape(self.n, 3)
        per_plot = np.einsum("nml,nm->nl", jac.g, u)                     # G_i^T u_i
        n_c = int(cluster.max()) + 1 if cluster.size else 0
        key = np.asarray(cluster, np.int64)[:, None] * self.n_bias + jac.col
        return np.bincount(key.ravel(), per_plot.ravel(), minlength=n_c * self.n_bias).reshape(n_c, self.n_bias)


def db_empty():
    return np.zeros(0)


def bmat_times(jt, jb, db):
    """B db = J_t^T (J_b db) without forming B."""
    return jt.T @ (jb @ db) if db.size else np.zeros(jt.shape[1])


# --------------------------------------------------------------------------- covariance / validity

SUMMARY_KEYS = ("condition_number", "n_parameters", "undetermined_parameters")


def summary(cinfo: dict) -> dict:
    """The JSON-friendly part of ``biases_from_information``'s info (no arrays)."""
    return {k: cinfo[k] for k in SUMMARY_KEYS if k in cinfo}


def radar_groups(information: np.ndarray, n_radars: int, n_est: int) -> np.ndarray:
    """Connected components of radars linked by nonzero information (common aircraft)."""
    from scipy.sparse.csgraph import connected_components
    blocks = np.abs(information).reshape(n_radars, n_est, n_radars, n_est).max(axis=(1, 3))
    scale = np.sqrt(np.outer(np.diag(information).reshape(n_radars, n_est).max(1),
                             np.diag(information).reshape(n_radars, n_est).max(1))) + 1e-300
    link = blocks / scale > 1e-9
    return connected_components(sp.csr_matrix(link), directed=False)[1]


def marginalise_nuisance(information, eta, n_nuisance: int):
    """Information of the first parameters with the last ``n_nuisance`` eliminated:
    S' = S_bb - S_bn S_nn^+ S_nb, eta' = eta_b - S_bn S_nn^+ eta_n. Returns (S', eta',
    S_nn^+ S_nb, S_nn^+) (eta' None when eta is None)."""
    s = np.asarray(information, float)
    nb = s.shape[0] - n_nuisance
    s_bb, s_bn, s_nn = s[:nb, :nb], s[:nb, nb:], s[nb:, nb:]
    nn_inv = np.linalg.pinv(s_nn, rcond=1e-12, hermitian=True)
    k = nn_inv @ s_bn.T
    s_red = s_bb - s_bn @ k
    e_red = None if eta is None else np.asarray(eta, float)[:nb] - s_bn @ (nn_inv @ np.asarray(eta, float)[nb:])
    return 0.5 * (s_red + s_red.T), e_red, k, nn_inv


def combined_estimate(sites, est, info_mat, eta, config, n_alt: int, held: bool):
    """(estimate vector, info) of the pairwise methods' normal equations ``info_mat x = eta``
    over every radar's ``est`` parameters followed by ``n_alt`` altitude nuisance parameters;
    ``held``: exact heights decided, the nuisance stays at 0 (its rows are left out)."""
    m, nb = len(sites), len(sites) * len(est)
    if held:
        _, cinfo = biases_from_information(sites, np.arange(m), est, info_mat[:nb, :nb],
                                           eta=eta[:nb], config=config)
        return np.concatenate([cinfo["estimate"], np.zeros(n_alt)]), cinfo
    _, cinfo = biases_from_information(sites, np.arange(m), est, info_mat, eta=eta,
                                       config=config, n_nuisance=n_alt)
    return np.concatenate([cinfo["estimate"], cinfo["nuisance"] if n_alt else np.zeros(0)]), cinfo


def biases_from_information(sites: list[RadarSite], radar_slots, estimated: list[int],
                            information: np.ndarray, eta: np.ndarray | None = None,
                            estimate: np.ndarray | None = None, config: EstimatorConfig = None,
                            fixed: np.ndarray | None = None, plots_used=None,
                            n_nuisance: int = 0, scores: np.ndarray | None = None):
    """Information matrix (+ information vector or estimate) -> per-radar RadarBias.

    Steps: the last ``n_nuisance`` parameters (the altitude nuisance, shared by all radars)
    are eliminated (``marginalise_nuisance``); parameters with no information are dropped;
    radars are grouped by linking information; in each group that estimates time offsets
    the constraint sum(dt) = 0 is imposed (the common time offset is unobservable); with Z
    an orthonormal basis of the constrained subspace, the estimate and covariance are

        x = Z (Z^T S Z)^+ Z^T eta,    P = Z (Z^T S Z)^+ Z^T

    where ^+ inverts on the eigen-directions (of the diagonally scaled matrix) above 1e-10
    of the largest; directions below are undetermined and make their radars invalid.
    With ``scores`` (one row per aircraft, the gradient of its cost at the estimate) each
    parameter's variance is raised to the cluster sandwich's where that is larger
    (``checks.score_inflation``). A radar is valid iff each of its estimated parameters has
    sigma <= config.max_sigma_*. When ``estimate`` is given instead of ``eta`` it is
    projected onto the constraint. Invalid radars get zeros (never NaN) and a zero
    covariance. Returns (list of RadarBias over all sites, info dict with
    ``condition_number``, ``estimate`` and ``covariance`` over (radar, parameter),
    ``inflation`` per parameter, and with a nuisance ``nuisance`` and
    ``nuisance_covariance``).
    """
    from radar_bias.estimators.checks import score_inflation
    config = config or EstimatorConfig()
    radar_slots = np.asarray(radar_slots, dtype=np.int64)
    n_r, n_e = radar_slots.size, len(estimated)
    nb = n_r * n_e
    info_mat = np.zeros((nb + n_nuisance, nb + n_nuisance)) if information is None \
        else np.asarray(information, float)
    k_nu = nn_inv = None
    est_nu = None
    if n_nuisance:
        full_estimate = None if estimate is None else np.asarray(estimate, float)
        eta_full = None if eta is None else np.asarray(eta, float)
        info_mat, eta, k_nu, nn_inv = marginalise_nuisance(info_mat, eta_full, n_nuisance)
        if full_estimate is not None:
            estimate, est_nu = full_estimate[:nb], full_estimate[nb:]
        if scores is not None:
            sc = np.asarray(scores, float)
            scores = sc[:, :nb] - sc[:, nb:] @ k_nu
    fixed = np.zeros((len(sites), 4)) if fixed is None else fixed
    diag = np.diag(info_mat).copy() if nb else np.zeros(0)
    live = diag > 0
    cov = np.zeros((nb, nb))
    x = np.zeros(nb)
    cond = float("inf")
    undetermined = ~live
    if live.any():
        idx = np.flatnonzero(live)
        s = info_mat[np.ix_(idx, idx)]
        d = 1.0 / np.sqrt(np.diag(s))
        # constraints: per group, the sum of the group's time offsets is zero
        cons = []
        if TIME_OFFSET in estimated:
            groups = radar_groups(info_mat + np.diag(~live * 1.0), n_r, n_e)
            jt = estimated.index(TIME_OFFSET)
            for gid in np.unique(groups):
                members = [k * n_e + jt for k in range(n_r) if groups[k] == gid and live[k * n_e + jt]]
                if len(members) >= 1:
                    row = np.zeros(nb)
                    row[members] = 1.0
                    cons.append(row[idx])
        # work with scaled variables y = x / d so that the matrix is well scaled
        ss = s * np.outer(d, d)
        if cons:
            cmat = np.array(cons) * d[None, :]
            q, _ = np.linalg.qr(cmat.T, mode="complete")
            z = q[:, len(cons):]
        else:
            z = np.eye(idx.size)
        sz = z.T @ ss @ z
        evals, evecs = np.linalg.eigh(0.5 * (sz + sz.T))
        top = evals.max() if evals.size else 0.0
        good = evals > 1e-10 * top if top > 0 else np.zeros(evals.shape, bool)
        cond = float(top / evals[good].min()) if good.any() and evals.min() > 0 else float("inf")
        inv = (evecs[:, good] / evals[good]) @ evecs[:, good].T
        cov_s = z @ inv @ z.T
        bad_dirs = z @ evecs[:, ~good]
        weak = np.sum(bad_dirs ** 2, axis=1) > 1e-6
        cov_l = cov_s * np.outer(d, d)
        if eta is not None:
            x_l = cov_l @ np.asarray(eta, float)[idx]
        else:
            est = np.asarray(estimate, float)[idx] / d
            proj = z @ z.T @ est          # onto the constraint
            x_l = proj * d
        cov[np.ix_(idx, idx)] = cov_l
        x[idx] = x_l
        undetermined[idx[weak]] = True
    nuisance = nuisance_cov = None
    if n_nuisance:
        # x_n = S_nn^+ (eta_n - S_nb x_b), or the given estimate; cov_nn = S_nn^-1 + K^T P K
        if est_nu is None:
            eta_n = np.asarray(eta_full, float)[nb:] if eta_full is not None else np.zeros(n_nuisance)
            est_nu = nn_inv @ eta_n - k_nu @ x
        nuisance = np.asarray(est_nu, float)
        nuisance_cov = nn_inv + k_nu @ cov @ k_nu.T
    inflation = score_inflation(cov, scores) if scores is not None else np.ones(nb)
    cov = cov * np.outer(inflation, inflation)
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    limits = np.tile(config.max_sigmas[estimated], n_r)
    bad_param = undetermined | (sig > limits) | ~np.isfinite(sig)
    out = []
    slot_of = {int(g): k for k, g in enumerate(radar_slots)}
    for i, site in enumerate(sites):
        k = slot_of.get(i)
        if k is None:
            out.append(RadarBias(site.radar_id, valid=False))
            continue
        sl = slice(k * n_e, (k + 1) * n_e)
        valid = not bad_param[sl].any()
        vec = fixed[i].copy()
        c4 = np.zeros((4, 4))
        if valid:
            vec[estimated] = x[sl]
            c4[np.ix_(estimated, estimated)] = cov[sl, sl]
        else:
            vec[:] = 0.0
        used = 0 if plots_used is None else int(plots_used[i])
        out.append(RadarBias(site.radar_id, *[float(v) for v in vec], valid=bool(valid),
                             covariance=c4, plots_used=used))
    info = {"condition_number": cond, "n_parameters": int(nb),
            "undetermined_parameters": int(bad_param.sum()),
            "estimate": x, "covariance": cov, "inflation": inflation}
    if n_nuisance:
        info["nuisance"], info["nuisance_covariance"] = nuisance, nuisance_cov
    return out, info


def overlap_mask(plots: PlotTable, aircraft_id: np.ndarray, window_s: float) -> np.ndarray:
    """Plots whose aircraft is also seen by another radar within +-window_s."""
    keep = np.zeros(len(plots), dtype=bool)
    ok = aircraft_id >= 0
    radars = np.unique(plots.radar[ok])
    if radars.size < 2:
        return keep
    # per radar: sorted (aircraft, time) keys; a plot has overlap if some other radar has a
    # plot of the same aircraft within the window
    for r in radars:
        mine = np.flatnonzero(ok & (plots.radar == r))
        other = np.flatnonzero(ok & (plots.radar != r))
        if mine.size == 0 or other.size == 0:
            continue
        # key that sorts by aircraft then time; times offset per aircraft so that windows
        # never reach across aircraft
        span = 4.0 * (np.ptp(plots.time_s[ok]) + window_s + 1.0)
        ko = aircraft_id[other] * span + plots.time_s[other]
        ko.sort()
        km = aircraft_id[mine] * span + plots.time_s[mine]
        j = np.searchsorted(ko, km - window_s)
        hit = (j < ko.size) & (ko[np.minimum(j, ko.size - 1)] <= km + window_s)
        keep[mine] = hit
    return keep


def resolve_biases(sites, estimated, information, eta, config, n_alt: int, plots_used=None,
                   score_fn=None, decided: str | None = None):
    """The estimate over all sites from the combined information (radar-major, then the
    ``n_alt`` altitude nuisance parameters), with the altitude model chosen as the config
    says (``altitude.choose_altitude_model``: with ``auto``, exact heights unless the data
    reject them; ``decided``: a choice the estimator already made, e.g. on an earlier
    iteration, its nuisance then held at 0 if "geometric"). ``score_fn(x)`` gives the
    per-aircraft scores (C, nb + n_alt) at a full
    parameter vector x (radar-major biases, then the nuisance; zero nuisance when exact
    heights are chosen) for the covariance inflation. Returns (biases, cinfo, altitude
    report dict); ``cinfo["full_estimate"]`` is that x."""
    from radar_bias.estimators.altitude import choose_altitude_model, nuisance_report
    m, n_e = len(sites), len(estimated)
    nb = m * n_e
    model, report = "geometric", {"model": "geometric"}
    if n_alt:
        _, cinfo = biases_from_information(sites, np.arange(m), estimated, information, eta=eta,
                                           config=config, n_nuisance=n_alt)
        model, w = choose_altitude_model(config.altitude_model, cinfo["nuisance"],
                                         cinfo["nuisance_covariance"], config.altitude_test_probability)
        model = decided or model
        fitted = nuisance_report(cinfo["nuisance"], cinfo["nuisance_covariance"], "pressure")
        report = dict(fitted, wald_statistic=w) if model == "pressure" else \
            {"model": "geometric", "wald_statistic": w, "fitted": fitted}
    if model == "pressure":
        info, e, nn = information, eta, n_alt
    else:
        info = None if information is None else np.asarray(information, float)[:nb, :nb]
        e, nn = np.asarray(eta, float)[:nb], 0
    biases, cinfo = biases_from_information(sites, np.arange(m), estimated, info, eta=e,
                                            config=config, plots_used=plots_used, n_nuisance=nn)
    x = np.concatenate([cinfo["estimate"], cinfo["nuisance"] if nn else np.zeros(n_alt)])
    if score_fn is not None:
        scores = np.asarray(score_fn(x), float)
        if len(scores) >= 3:
            biases, cinfo = biases_from_information(sites, np.arange(m), estimated, info, eta=e,
                                                    config=config, plots_used=plots_used,
                                                    n_nuisance=nn, scores=scores[:, :nb + nn])
    cinfo["full_estimate"] = x
    if nn:
        report = dict(nuisance_report(cinfo["nuisance"], cinfo["nuisance_covariance"], "pressure"),
                      wald_statistic=report["wald_statistic"])
    return biases, cinfo, report
