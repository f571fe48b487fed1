"""Offline evaluation: the tracking chain + an estimator + the CRLB over a bag, the
comparison with the truth, and the misalignment between radars before/after correction.

This is the code behind ``radar-bias estimate``, ``evaluate``, ``tune`` and ``demo``; the
live nodes run the same chain (``tracking.chain``) and estimators (``radar_bias.estimators``).

Parameters use the nodes' names (``load_params``/``split_params``): tracking-chain names
(fields of ``TrackingConfig``) go to the chain, the rest to the estimator; in a ROS
params file (``<node>: {ros__parameters: {...}}``) the ``estimator`` node's parameters go
to the estimator and every other node's to the chain. Nested mappings become dotted names.

Truth comparison (``comparison_rows``): error = estimate - truth per radar and parameter,
and error / CRLB sigma. True time offsets are shifted to sum to zero over the radars
estimated valid (the published convention: a common time offset is unobservable).

Misalignment (``misalignment``): for every aircraft seen by two radars i, j, each plot
of the slower-scanning radar s is compared with the faster radar f's track of the same
aircraft linearly interpolated at the same (corrected) time,

    d_k = p_s(t_k) - p_f(t_k)                  horizontal ENU vector, metres

(only where f has plots on both sides within 1.5 of its scan periods). ``rms_m`` is
sqrt(mean |d_k|^2): noise included. The systematic part averages d over chunks of
``chunk_s`` of one aircraft and pair; with chunk mean m_c, scatter s_c^2 and n_c samples,
|m_c|^2 - s_c^2 / n_c is an unbiased estimate of the squared offset between the two radars'
pictures there, and

    systematic_rms_m = sqrt( sum_c n_c (|m_c|^2 - s_c^2 / n_c) / sum_c n_c )

is the misalignment a controller would see on a map, without the random error.
Chunks whose mean offset |m_c| exceeds both ``outlier_factor`` x the median chunk's and
``outlier_floor_m`` are mis-associations (two aircraft under one label), not misalignment:
they are left out of every figure and counted in ``excluded_chunks``.

Correction error (``correction_error``, needs the truth): per plot, the error of the
position and time the estimated biases assign, relative to the true biases,

    e = p(z; b_est) - p(z; b_true) + v (dt_est - dt_true)

(horizontal; v: the aircraft's velocity; time offsets relative, both shifted to sum to zero).
It weighs every parameter by its effect on the corrected picture, so parameter sets that
estimate different parameters can be compared in metres.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from radar_bias.model.types import BIAS_PARAMETERS, RadarBias

UNITS = {"range_offset_m": (1.0, "m"), "range_gain": (1e6, "ppm"),
         "azimuth_offset_rad": (np.degrees(1.0), "deg"), "time_offset_s": (1.0, "s")}

DEFAULT_HEIGHT_M = 8000.0   # height of plots without altitude on aircraft no SSR reports


# --------------------------------------------------------------------------- parameters

def flatten_params(d: dict, prefix: str = "") -> dict:
    """Nested mapping -> dotted names (``{a: {b: 1}}`` -> ``{"a.b": 1}``)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten_params(v, key + "."))
        else:
            out[key] = v
    return out


def tracking_parameter_names() -> set:
    from radar_bias.tracking.chain import TrackingConfig
    return {f.name for f in fields(TrackingConfig)}


def is_ros_params(doc: dict) -> bool:
    return any(isinstance(v, dict) and "ros__parameters" in v for v in doc.values())


def node_basename(node: str) -> str:
    return node.strip("/").split("/")[-1]


def method_names() -> list:
    import radar_bias.estimators  # noqa: F401  (fills the registry)
    from radar_bias.estimators.base import ESTIMATORS
    return sorted(ESTIMATORS)


def ros_prefix(method: str) -> str:
    """The estimator node's parameter prefix of a method (``least-squares`` ->
    ``least_squares``: ROS parameter names have no '-')."""
    return method.replace("-", "_")


def _estimator_key(key: str) -> str:
    """``least_squares.x`` (node name) -> ``least-squares.x`` (make_estimator's prefix)."""
    head, dot, rest = key.partition(".")
    if dot:
        for m in method_names():
            if head == ros_prefix(m):
                return f"{m}.{rest}"
    return key


def split_params(doc: dict | None, tracking_names=None) -> tuple[dict, dict]:
    """(estimator params, tracking params) from a parsed params mapping (either layout).

    ROS layout: the ``estimator`` node's ``method`` and ``<method>.<field>`` parameters go
    to the estimator (its other parameters are the node's own: period, window, ...); the
    tracking-chain names of the other nodes go to the chain, the ``association`` node's
    taking precedence (the ``tracker`` node's ``window_s`` is its smoothing window).
    """
    tracking_names = tracking_parameter_names() if tracking_names is None else tracking_names
    doc = doc or {}
    est, trk = {}, {}
    if is_ros_params(doc):
        nodes = [(node_basename(n), b) for n, b in doc.items()
                 if isinstance(b, dict) and "ros__parameters" in b]
        nodes.sort(key=lambda nb: nb[0] == "association")   # association last = wins
        for name, body in nodes:
            flat = flatten_params(body["ros__parameters"] or {})
            if name == "estimator":
                est.update({_estimator_key(k): v for k, v in flat.items()
                            if k == "method" or "." in k})
            else:
                trk.update(flat)
    else:
        for k, v in flatten_params(doc).items():
            if k in tracking_names:
                trk[k] = v
            else:
                est[_estimator_key(k)] = v
    trk = {k: v for k, v in trk.items() if k in tracking_names}
    return est, trk


def load_params(path, tracking_names=None) -> tuple[dict, dict]:
    """(estimator params, tracking params) from a YAML file (None: both empty)."""
    import yaml
    if path is None:
        return {}, {}
    with open(path) as fh:
        doc = yaml.safe_load(fh) or {}
    return split_params(doc, tracking_names)


# --------------------------------------------------------------------------- offline run

@dataclass
class OfflineRun:
    """One method over one bag: tracked plots, the estimate and the CRLB at it."""

    method: str
    result: object              # EstimateResult
    bound: object               # BoundResult
    tracked: object             # TrackedData
    config: object              # the estimator's config
    seconds: float              # tracking + estimation + bound
    track_seconds: float = 0.0


def tracking_config(trk_params: dict | None):
    from radar_bias.tracking.chain import TrackingConfig
    return TrackingConfig(**trk_params).validate() if trk_params else TrackingConfig()


def run_tracking(sites, plots, trk_params: dict | None = None):
    """The tracking chain over all plots (``tracking.chain.track_plots``)."""
    from radar_bias.tracking.chain import track_plots
    return track_plots(sites, plots, tracking_config(trk_params))


def bound_for(sites, tracked, config, biases, altitude_nuisance: bool = False, nuisance=None):
    """CRLB for the traffic of ``tracked`` with the trajectory model of ``config`` (an
    estimator config), evaluated at ``biases`` (the valid ones); ``altitude_nuisance`` when
    the estimator took the altitudes as pressure altitudes (its ``altitude_model``), and
    ``nuisance`` its fitted (a, dT) (``nuisance_of``), at which the tracks are fitted: held
    at exact heights instead, the SSR heights of a day 160 m and 12 K off bend the tracks
    the primary plots share (CDG_PSR's time-offset bound 0.96 ms with it, 0.49 without, on
    paris-three-primary.yaml, with one undamped track step; 1.18 at the true positions)."""
    from radar_bias.evaluation.bound import crlb
    return crlb(sites, tracked.plots, tracked.aircraft_id,
                altitude_nuisance=altitude_nuisance,
                nuisance=nuisance if altitude_nuisance else None,
                grid_step_s=getattr(config, "grid_step_s", 10.0),
                spline_degree=getattr(config, "spline_degree", 3),
                altitude_sigma_m=getattr(config, "altitude_sigma_m", 8.0),
                max_gap_s=getattr(config, "max_gap_s", 60.0),
                accel_sigma_mps2=getattr(config, "accel_sigma_mps2", 50.0),
                # what the method really estimates (geometric is time-free whatever its flag)
                estimate_gain=BIAS_PARAMETERS.index("range_gain") in config.estimated_parameters,
                estimate_time=BIAS_PARAMETERS.index("time_offset_s") in config.estimated_parameters,
                frame=tracked.frame, biases=[b for b in biases if b.valid],
                workers=getattr(config, "workers", 1))


def nuisance_of(result):
    """(pressure, nuisance) of an estimate: whether its altitude model is ``pressure`` and
    then its fitted (altitude offset m, ISA deviation K), else None."""
    alt = result.info.get("altitude_model", {}) if isinstance(result.info, dict) else {}
    return nuisance_of_report(alt)


def nuisance_of_report(alt: dict | None):
    """``nuisance_of`` from an estimator's altitude report (``info["altitude_model"]``, or
    ``altitude.report_of_status_values`` of the estimator node's /diagnostics)."""
    from radar_bias.estimators.altitude import ALTITUDE_NUISANCE
    alt = alt or {}
    if alt.get("model") != "pressure":
        return False, None
    if all(k in alt for k in ALTITUDE_NUISANCE):
        return True, np.array([float(alt[k]) for k in ALTITUDE_NUISANCE])
    return True, None


def make_method(method: str, est_params: dict | None = None):
    """The registered estimator ``method`` configured from ``est_params`` (raises
    ValueError on an unknown method or parameter)."""
    from dataclasses import fields
    from radar_bias.estimators import ESTIMATORS, make_estimator
    params = dict(est_params or {})
    params.pop("method", None)
    cls = ESTIMATORS.get(method)
    if cls is not None and "workers" in {f.name for f in fields(cls.config_class)} \
            and not {"workers", f"{method}.workers"} & set(params):
        # offline, no ROS node's threads to fork: every available core unless the user says
        params["workers"] = 0
    return make_estimator(method, params)


def estimate_on_tracked(sites, tracked, method, est_params: dict | None = None,
                        with_bound: bool = True):
    """(EstimateResult, BoundResult or None, estimator config) on already tracked plots.
    ``method``: a name (configured from ``est_params``) or an estimator instance."""
    from radar_bias.estimators import EstimatorInput
    estimator = make_method(method, est_params) if isinstance(method, str) else method
    data = EstimatorInput(sites, tracked.plots, tracked.aircraft_id, frame=tracked.frame)
    result = estimator.estimate(data)
    pressure, nuisance = nuisance_of(result)
    bound = bound_for(sites, tracked, estimator.config, result.biases, altitude_nuisance=pressure,
                      nuisance=nuisance) if with_bound else None
    return result, bound, estimator.config


def run_offline(sites, plots, method: str, est_params: dict | None = None,
                trk_params: dict | None = None, tracked=None) -> OfflineRun:
    """Tracking chain (unless ``tracked`` is given) + estimator + CRLB. Parameters are
    validated before any work."""
    t0 = time.perf_counter()
    estimator = make_method(method, est_params)
    tcfg = tracking_config(trk_params)
    if tracked is None:
        from radar_bias.tracking.chain import track_plots
        tracked = track_plots(sites, plots, tcfg)
    t_track = time.perf_counter() - t0
    result, bound, config = estimate_on_tracked(sites, tracked, estimator)
    return OfflineRun(method, result, bound, tracked, config, time.perf_counter() - t0, t_track)


def estimate_json(run: OfflineRun) -> dict:
    """The ``radar-bias estimate --json`` document of a run."""
    out = run.result.to_dict()
    checks = run.result.info.get("checks", {}) if isinstance(run.result.info, dict) else {}
    out["estimates"] = [{k: e[k] for k in ("radar_id", "valid", *BIAS_PARAMETERS, "covariance")}
                        | {"plots_used": e["plots_used"],
                           "reason": checks.get(e["radar_id"], {}).get("reason", "")}
                        for e in out["estimates"]]
    # the estimator's self-checks per radar (estimators/checks.py) and its altitude model
    out["checks"] = checks
    if isinstance(run.result.info, dict) and "altitude_model" in run.result.info:
        out["altitude_model"] = run.result.info["altitude_model"]
    out["crlb"] = run.bound.to_dict()
    out["seconds"] = float(run.seconds)
    out["estimator_seconds"] = float(run.result.seconds)
    return out


# --------------------------------------------------------------------------- truth comparison

def relative_truth(truth_biases, valid_ids, shift_time: bool = True) -> dict:
    """radar_id -> true RadarBias with time offsets shifted to sum to zero over
    ``valid_ids`` (the radars estimated together)."""
    by_id = {b.radar_id: b for b in truth_biases}
    vals = [by_id[r].time_offset_s for r in valid_ids if r in by_id]
    mean_dt = float(np.mean(vals)) if (vals and shift_time) else 0.0
    out = {}
    for rid, b in by_id.items():
        out[rid] = RadarBias(rid, b.range_offset_m, b.range_gain, b.azimuth_offset_rad,
                             b.time_offset_s - mean_dt, b.valid)
    return out


def comparison_rows(biases, bound, truth_biases=None) -> list[dict]:
    """One row per radar and estimated parameter: estimate, its sigma, the CRLB sigma and
    (with truth) truth, error and error/CRLB (NaN where the radar is invalid)."""
    est_names = bound.estimated_parameters
    truth_by_id = None
    if truth_biases:
        truth_by_id = relative_truth(truth_biases, [b.radar_id for b in biases if b.valid],
                                     shift_time="time_offset_s" in est_names)
    rows = []
    bound_index = {rid: i for i, rid in enumerate(bound.radar_ids)}
    for b in biases:
        i = bound_index.get(b.radar_id)
        for p in est_names:
            j = BIAS_PARAMETERS.index(p)
            cr = float(bound.sigma[i, j]) if i is not None else float("nan")
            row = {"radar_id": b.radar_id, "valid": bool(b.valid), "parameter": p,
                   "estimate": float(getattr(b, p)),
                   "sigma": float(np.sqrt(max(b.covariance[j, j], 0.0))), "crlb": cr}
            if truth_by_id and b.radar_id in truth_by_id:
                tv = float(getattr(truth_by_id[b.radar_id], p))
                err = row["estimate"] - tv
                row.update(truth=tv, error=err,
                           ratio=err / cr if (b.valid and cr > 0) else float("nan"))
            rows.append(row)
    return rows


def format_estimate_table(result, bound, truth_biases=None) -> str:
    """The table ``radar-bias estimate`` prints."""
    lines = [f"method: {result.method}   estimator seconds: {result.seconds:.2f}"]
    has_truth = bool(truth_biases)
    head = f"{'radar':<12}{'valid':<7}{'parameter':<20}{'estimate':>14}{'sigma':>12}{'crlb':>12}"
    if has_truth:
        head += f"{'truth':>14}{'error':>12}{'err/crlb':>10}"
    lines.append(head)
    for r in comparison_rows(result.biases, bound, truth_biases):
        scale, unit = UNITS[r["parameter"]]
        line = (f"{r['radar_id']:<12}{str(r['valid']):<7}{r['parameter'] + ' [' + unit + ']':<20}"
                f"{r['estimate'] * scale:>14.6g}{r['sigma'] * scale:>12.4g}{r['crlb'] * scale:>12.4g}")
        if "truth" in r:
            line += f"{r['truth'] * scale:>14.6g}{r['error'] * scale:>12.4g}{r['ratio']:>10.2f}"
        lines.append(line)
    return "\n".join(lines)


def accuracy_summary(rows: list[dict]) -> dict:
    """Per parameter over the valid radars: RMS error (SI), RMS error/CRLB, max |error/CRLB|;
    and over all: RMS error/CRLB, number of valid radars."""
    out = {"parameters": {}}
    ratios_all = []
    for p in BIAS_PARAMETERS:
        rs = [r for r in rows if r["parameter"] == p and r["valid"] and "error" in r]
        if not rs:
            continue
        err = np.array([r["error"] for r in rs])
        ratio = np.array([r["ratio"] for r in rs])
        ratio = ratio[np.isfinite(ratio)]
        ratios_all.extend(ratio.tolist())
        out["parameters"][p] = {
            "rms_error": float(np.sqrt(np.mean(err ** 2))),
            "rms_ratio": float(np.sqrt(np.mean(ratio ** 2))) if len(ratio) else float("nan"),
            "max_abs_ratio": float(np.max(np.abs(ratio))) if len(ratio) else float("nan")}
    out["rms_ratio"] = float(np.sqrt(np.mean(np.square(ratios_all)))) if ratios_all else float("nan")
    out["valid_radars"] = len({r["radar_id"] for r in rows if r["valid"]})
    return out


# --------------------------------------------------------------------------- positions

def fill_heights(plots, aircraft_id, default_height_m: float = DEFAULT_HEIGHT_M) -> np.ndarray:
    """Per plot height: its reported altitude, else the altitude other radars report for the
    same aircraft interpolated at its time, else ``default_height_m``."""
    h = np.asarray(plots.altitude_m, dtype=float).copy()
    missing = ~np.isfinite(h)
    if not missing.any():
        return h
    aircraft_id = np.asarray(aircraft_id)
    for a in np.unique(aircraft_id[missing & (aircraft_id >= 0)]):
        rows = aircraft_id == a
        have = rows & ~missing
        need = np.flatnonzero(rows & missing)
        if have.any():
            t = plots.time_s[have]
            order = np.argsort(t, kind="stable")
            h[need] = np.interp(plots.time_s[need], t[order], h[have][order])
    h[~np.isfinite(h)] = default_height_m
    return h


def corrected_enu(sites, plots, frame, biases=None, aircraft_id=None, heights=None):
    """ENU positions (n, 3) and times (n,) of plots corrected by ``biases`` (list of
    RadarBias; None or missing radars: uncorrected; invalid estimates are not applied)."""
    from radar_bias.estimators.base import bias_matrix, plots_to_enu
    if heights is None:
        heights = fill_heights(plots, np.full(len(plots), -1) if aircraft_id is None else aircraft_id)
    applied = [b for b in (biases or []) if b.valid]
    return plots_to_enu(sites, plots, frame, bias_matrix(sites, applied), height_m=heights)


@dataclass
class Misalignment:
    """Horizontal misalignment between radars' pictures of the same aircraft (metres)."""

    rms_m: float
    systematic_rms_m: float
    median_m: float
    samples: int
    chunks: int
    per_pair: dict = field(default_factory=dict)   # "A/B" -> {rms_m, systematic_rms_m, samples}
    excluded_chunks: int = 0                       # mis-associated chunks left out

    def to_dict(self) -> dict:
        return {"rms_m": self.rms_m, "systematic_rms_m": self.systematic_rms_m,
                "median_m": self.median_m, "samples": self.samples, "chunks": self.chunks,
                "per_pair": self.per_pair, "excluded_chunks": self.excluded_chunks}


def pair_differences(sites, time_s, enu, radar, aircraft_id, max_gap_scans: float = 1.5):
    """All d_k of the module docstring. Returns (d (k, 2), time (k,), aircraft (k,),
    pair index (k,) into the returned list of (slow radar, fast radar))."""
    scan = np.array([s.scan_period_s for s in sites], dtype=float)
    pairs = []
    pair_index = {}
    out_d, out_t, out_a, out_p = [], [], [], []
    ok = (aircraft_id >= 0) & np.all(np.isfinite(enu[:, :2]), axis=1) & np.isfinite(time_s)
    rows_ok = np.flatnonzero(ok)
    order = rows_ok[np.lexsort((time_s[rows_ok], radar[rows_ok], aircraft_id[rows_ok]))]
    a_sorted = aircraft_id[order]
    bounds = np.flatnonzero(np.diff(a_sorted)) + 1
    for rows in np.split(order, bounds):
        if len(rows) == 0:
            continue
        radars = np.unique(radar[rows])
        if len(radars) < 2:
            continue
        per = {int(i): rows[radar[rows] == i] for i in radars}
        for x in range(len(radars)):
            for y in range(x + 1, len(radars)):
                i, j = int(radars[x]), int(radars[y])
                slow, fast = (i, j) if scan[i] >= scan[j] else (j, i)
                rs, rf = per[slow], per[fast]
                tf = time_s[rf]
                if len(rf) < 2:
                    continue
                ts = time_s[rs]
                k = np.searchsorted(tf, ts)
                inside = (k > 0) & (k < len(tf))
                k = np.clip(k, 1, len(tf) - 1)
                gap = tf[k] - tf[k - 1]
                inside &= gap <= max_gap_scans * scan[fast]
                inside &= gap > 0
                if not inside.any():
                    continue
                k, rs_in = k[inside], rs[inside]
                w = (time_s[rs_in] - tf[k - 1]) / (tf[k] - tf[k - 1])
                pf = enu[rf[k - 1], :2] * (1 - w)[:, None] + enu[rf[k], :2] * w[:, None]
                key = (min(i, j), max(i, j))
                if key not in pair_index:
                    pair_index[key] = len(pairs)
                    pairs.append(key)
                out_d.append(enu[rs_in, :2] - pf)
                out_t.append(time_s[rs_in])
                out_a.append(aircraft_id[rs_in])
                out_p.append(np.full(len(rs_in), pair_index[key]))
    if not out_d:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64), pairs
    return (np.concatenate(out_d), np.concatenate(out_t), np.concatenate(out_a),
            np.concatenate(out_p), pairs)


def systematic_rms(d, chunk_key):
    """sqrt(sum_c n_c (|m_c|^2 - s_c^2/n_c) / sum_c n_c) over chunks with n_c >= 2."""
    if len(d) == 0:
        return float("nan"), 0
    _, c = np.unique(chunk_key, return_inverse=True)
    n = np.bincount(c).astype(float)
    mean = np.stack([np.bincount(c, d[:, 0]), np.bincount(c, d[:, 1])], axis=1) / n[:, None]
    sq = np.bincount(c, np.sum(d ** 2, axis=1))
    scatter = (sq - n * np.sum(mean ** 2, axis=1)) / np.maximum(n - 1, 1)   # s_c^2 (2-D)
    use = n >= 2
    if not use.any():
        return float("nan"), 0
    est = np.sum(mean[use] ** 2, axis=1) - scatter[use] / n[use]
    value = np.sum(n[use] * est) / np.sum(n[use])
    return float(np.sqrt(max(value, 0.0))), int(use.sum())


def misalignment(sites, plots, aircraft_id, frame, biases=None, chunk_s: float = 120.0,
                 max_gap_scans: float = 1.5, heights=None, outlier_factor: float = 10.0,
                 outlier_floor_m: float = 500.0) -> Misalignment:
    """Misalignment between radars after correcting ``plots`` by ``biases`` (None: raw).

    ``aircraft_id``: cross-radar aircraft of each plot (-1: none), e.g. from the tracking
    chain. See the module docstring for the definition.
    """
    aircraft_id = np.asarray(aircraft_id, dtype=np.int64)
    if heights is None:
        heights = fill_heights(plots, aircraft_id)
    enu, t = corrected_enu(sites, plots, frame, biases, aircraft_id, heights)
    d, tk, ak, pk, pairs = pair_differences(sites, t, enu, np.asarray(plots.radar), aircraft_id,
                                            max_gap_scans)
    if len(d) == 0:
        return Misalignment(float("nan"), float("nan"), float("nan"), 0, 0, {})
    dist = np.hypot(d[:, 0], d[:, 1])
    # chunk of one aircraft and pair: (aircraft, pair, time // chunk_s) as one integer key
    chunk = np.floor((tk - np.min(tk)) / chunk_s).astype(np.int64)
    key = (ak * (len(pairs) + 1) + pk) * (int(chunk.max()) + 1) + chunk
    keep = ~mis_associated(d, key, outlier_factor, outlier_floor_m)
    excluded = int(np.unique(key[~keep]).size)
    d, dist, key, pk = d[keep], dist[keep], key[keep], pk[keep]
    if len(d) == 0:
        return Misalignment(float("nan"), float("nan"), float("nan"), 0, 0, {}, excluded)
    sysm, nchunks = systematic_rms(d, key)
    per_pair = {}
    for p, (i, j) in enumerate(pairs):
        m = pk == p
        s, _ = systematic_rms(d[m], key[m])
        per_pair[f"{sites[i].radar_id}/{sites[j].radar_id}"] = {
            "rms_m": float(np.sqrt(np.mean(dist[m] ** 2))), "systematic_rms_m": s,
            "samples": int(m.sum())}
    return Misalignment(float(np.sqrt(np.mean(dist ** 2))), sysm, float(np.median(dist)),
                        len(d), nchunks, per_pair, excluded)


def mis_associated(d, chunk_key, factor: float, floor_m: float) -> np.ndarray:
    """Per sample: does its chunk's mean offset exceed factor x the median chunk's mean
    offset and floor_m (see the module docstring)?"""
    _, c = np.unique(chunk_key, return_inverse=True)
    n = np.bincount(c).astype(float)
    mean = np.hypot(np.bincount(c, d[:, 0]) / n, np.bincount(c, d[:, 1]) / n)
    bad = (mean > factor * np.median(mean)) & (mean > floor_m)
    return bad[c]


def track_velocity(time_s, enu, group, lag: int = 2) -> np.ndarray:
    """Horizontal velocity (n, 2) per plot by differences over ``lag`` neighbours on each
    side within its group (e.g. a radar's track), NaN for groups of one plot."""
    group = np.asarray(group)
    n = len(time_s)
    v = np.full((n, 2), np.nan)
    ok = (group >= 0) & np.all(np.isfinite(enu[:, :2]), axis=1)
    rows = np.flatnonzero(ok)
    order = rows[np.lexsort((time_s[rows], group[rows]))]
    g = group[order]
    start = np.r_[0, np.flatnonzero(np.diff(g)) + 1]
    stop = np.r_[start[1:], len(order)]
    pos = np.arange(len(order))
    seg = np.repeat(np.arange(len(start)), stop - start)
    lo = np.maximum(pos - lag, start[seg])
    hi = np.minimum(pos + lag, stop[seg] - 1)
    dt = time_s[order[hi]] - time_s[order[lo]]
    good = dt > 0
    dv = (enu[order[hi], :2] - enu[order[lo], :2]) / np.where(good, dt, 1.0)[:, None]
    v[order[good]] = dv[good]
    return v


def correction_error(sites, plots, aircraft_id, frame, estimated, truth_biases,
                     velocity=None, heights=None) -> dict:
    """RMS and median of |e| (module docstring) over the plots of tracked aircraft, metres.

    ``velocity`` (n, 2): per plot horizontal velocity (default: ``track_velocity`` of the
    truth-corrected positions grouped by radar and aircraft). Invalid estimates count as
    zero (uncorrected)."""
    from radar_bias.estimators.base import bias_matrix
    aircraft_id = np.asarray(aircraft_id, dtype=np.int64)
    if heights is None:
        heights = fill_heights(plots, aircraft_id)
    est_valid = [b for b in estimated if b.valid]
    ids = [s.radar_id for s in sites]
    truth = relative_truth(truth_biases, [r for r in ids if any(b.radar_id == r for b in truth_biases)])
    truth_list = list(truth.values())
    b_est = bias_matrix(sites, est_valid)
    # time offsets of the estimate relative as well (sum zero over the radars with plots)
    with_plots = np.isin(np.arange(len(sites)), np.unique(plots.radar))
    if with_plots.any():
        b_est[with_plots, 3] -= np.mean(b_est[with_plots, 3])
    b_true = bias_matrix(sites, truth_list)
    p_est, _ = corrected_enu(sites, plots, frame, [_row_bias(ids[i], b_est[i]) for i in range(len(ids))],
                             aircraft_id, heights)
    p_true, _ = corrected_enu(sites, plots, frame, truth_list, aircraft_id, heights)
    if velocity is None:
        group = np.where(aircraft_id >= 0, aircraft_id * len(sites) + plots.radar, -1)
        velocity = track_velocity(plots.time_s, p_true, group)
    ddt = (b_est[plots.radar, 3] - b_true[plots.radar, 3])
    e = p_est[:, :2] - p_true[:, :2] + np.nan_to_num(velocity) * ddt[:, None]
    keep = (aircraft_id >= 0) & np.all(np.isfinite(e), axis=1)
    dist = np.hypot(e[keep, 0], e[keep, 1])
    if len(dist) == 0:
        return {"rms_m": float("nan"), "median_m": float("nan"), "plots": 0}
    return {"rms_m": float(np.sqrt(np.mean(dist ** 2))), "median_m": float(np.median(dist)),
            "plots": int(len(dist))}


def _row_bias(radar_id, row) -> RadarBias:
    return RadarBias(radar_id, float(row[0]), float(row[1]), float(row[2]), float(row[3]), True)


# --------------------------------------------------------------------------- recorded pipeline

ESTIMATES_TOPIC = "/bias/estimates"
DIAGNOSTICS_TOPIC = "/diagnostics"


@dataclass
class EstimateHistory:
    """The /bias/estimates messages of a recording, in time order."""

    time_s: np.ndarray          # (k,) data time of each message (see read_record)
    method: list                # (k,) method of each message
    biases: list                # (k,) list of RadarBias per message
    stamp_s: np.ndarray | None = None   # (k,) header stamps as published

    def __len__(self):
        return len(self.time_s)

    def final(self) -> list:
        """Per radar the last valid estimate (what the corrector applies at the end);
        radars never valid: their last message's entry."""
        out = {}
        for biases in self.biases:
            for b in biases:
                if b.valid or b.radar_id not in out or not out[b.radar_id].valid:
                    out[b.radar_id] = b
        return list(out.values())

    def series(self, radar_ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(values (k, m, 4), sigmas (k, m, 4), valid (k, m)) in ``radar_ids`` order; NaN
        where a message has no entry for a radar."""
        k, m = len(self.time_s), len(radar_ids)
        vals = np.full((k, m, 4), np.nan)
        sig = np.full((k, m, 4), np.nan)
        valid = np.zeros((k, m), bool)
        index = {r: i for i, r in enumerate(radar_ids)}
        for n, biases in enumerate(self.biases):
            for b in biases:
                i = index.get(b.radar_id)
                if i is None:
                    continue
                vals[n, i] = b.vector()
                sig[n, i] = np.sqrt(np.maximum(np.diag(b.covariance), 0.0))
                valid[n, i] = b.valid
        return vals, sig, valid


@dataclass
class PipelineRecord:
    """What ``radar-bias pipeline --record`` wrote: estimates over time, corrected plots
    (radar index into ``sites``), and the number of /diagnostics messages."""

    estimates: EstimateHistory
    corrected: object           # PlotTable
    diagnostics: int
    topics: dict                # topic -> message count
    statuses: dict = field(default_factory=dict)   # status name -> (level, message, {key: value}), the last


def read_record(path, sites) -> PipelineRecord:
    """Read a pipeline recording (rosbag2 directory) against the radars ``sites``.

    The estimates' times are put on the data clock: a message recorded at (recorder) time
    T gets the data time of the corrected plots recorded around T (each PlotBatch header
    carries its newest plot time), interpolated; so the history is in data time whether the
    nodes stamped by wall clock or by /clock. Without corrected plots: the header stamps."""
    from radar_bias.io.bag import (BIAS_ARRAY, PLOT_BATCH, iter_raw, msg_to_biases,
                                       msg_to_plots, stamp_to_s, typestore)
    from radar_bias.model.types import PlotTable
    store = typestore()
    index = {s.radar_id: i for i, s in enumerate(sites)}
    times, methods, biases, parts = [], [], [], []
    est_log, cor_log, cor_data = [], [], []
    counts = {}
    diagnostics = 0
    statuses = {}
    for topic, msgtype, log_ns, raw in iter_raw(path):
        counts[topic] = counts.get(topic, 0) + 1
        if topic == ESTIMATES_TOPIC and msgtype == BIAS_ARRAY:
            msg = store.deserialize_cdr(raw, msgtype)
            times.append(stamp_to_s(msg.header.stamp))
            est_log.append(log_ns * 1e-9)
            methods.append(msg.method)
            biases.append(msg_to_biases(msg))
        elif msgtype == PLOT_BATCH and topic.endswith("/plots_corrected"):
            msg = store.deserialize_cdr(raw, msgtype)
            if msg.radar_id in index:
                parts.append(msg_to_plots(msg, index[msg.radar_id]))
            cor_log.append(log_ns * 1e-9)
            cor_data.append(stamp_to_s(msg.header.stamp))
        elif topic == DIAGNOSTICS_TOPIC:
            diagnostics += 1
            try:
                for st in store.deserialize_cdr(raw, msgtype).status:
                    level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                    statuses[st.name] = (level, st.message, {kv.key: kv.value for kv in st.values})
            except Exception:   # noqa: BLE001 - a bad diagnostics message does not spoil the record
                pass
    stamps = np.asarray(times, float)
    data_t = stamps
    if cor_log and est_log:
        o = np.argsort(cor_log, kind="stable")
        xl = np.asarray(cor_log)[o]
        yd = np.maximum.accumulate(np.asarray(cor_data)[o])
        data_t = np.interp(np.asarray(est_log), xl, yd)
    order = np.argsort(np.asarray(est_log if est_log else times, float), kind="stable")
    history = EstimateHistory(data_t[order], [methods[i] for i in order],
                              [biases[i] for i in order], stamps[order])
    corrected = PlotTable.concat(parts) if parts else PlotTable.empty()
    if len(corrected):
        corrected = corrected.select(np.lexsort((corrected.time_s, corrected.radar)))
    return PipelineRecord(history, corrected, diagnostics, counts, statuses)


def match_plots(raw, corrected, max_time_s: float = 1.0, max_shift_m: float = 1500.0) -> np.ndarray:
    """For each corrected plot, the row of ``raw`` it came from (-1 if none): nearest raw
    plot of the same radar in (time, horizontal position), where a correction moves a plot
    by less than ``max_time_s`` and ``max_shift_m``. Two plots of one radar that close in
    both are one aircraft, so the match is unique in practice."""
    from scipy.spatial import cKDTree
    out = np.full(len(corrected), -1, np.int64)

    def features(t):
        # the polar position as a planar point: robust to the 0/2pi wrap of azimuth
        x = t.range_m * np.sin(t.azimuth_rad) / max_shift_m
        y = t.range_m * np.cos(t.azimuth_rad) / max_shift_m
        return np.column_stack([t.time_s / max_time_s, x, y])

    for i in np.unique(corrected.radar):
        rr = np.flatnonzero(raw.radar == i)
        cr = np.flatnonzero(corrected.radar == i)
        if len(rr) == 0:
            continue
        f_raw = features(raw.select(rr))
        f_cor = features(corrected.select(cr))
        ok = np.all(np.isfinite(f_cor), axis=1)
        good_raw = np.all(np.isfinite(f_raw), axis=1)
        tree = cKDTree(f_raw[good_raw])
        dist, k = tree.query(f_cor[ok], distance_upper_bound=np.sqrt(3.0))
        hit = np.isfinite(dist)
        rows = np.flatnonzero(ok)[hit]
        out[cr[rows]] = rr[np.flatnonzero(good_raw)[k[hit]]]
    return out
