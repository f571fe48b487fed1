"""``radar-bias estimate BAG --method M [--params FILE] [--json OUT]``

Reads a bag (``read_bag``), runs association and smoothing (``core.chain.track_plots``),
runs the chosen estimator on the associated plots, computes the CRLB for the traffic seen
(at the estimated biases), prints a table and optionally writes JSON:

    {"method", "estimates": [{radar_id, valid, range_offset_m, range_gain,
     azimuth_offset_rad, time_offset_s, covariance[16]}], "crlb": {...}, "seconds"}

When the bag carries /bias/truth the table also shows errors and error/CRLB (true time
offsets shifted to sum to zero over the valid radars, the published convention).

--params: YAML of parameters with the nodes' names. Accepted layouts: ROS parameter files
(``<node>: {ros__parameters: {...}}``; the ``estimator`` node's parameters go to the
estimator, every other node's to the tracking chain), or a flat mapping (tracking-chain
names go to the chain, the rest to the estimator). Nested mappings become dotted names
(``parametric: {grid_step_s: 5}`` -> ``parametric.grid_step_s``).
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import fields

import numpy as np

METHODS = ("parametric", "geometric", "nonparametric", "least-squares", "maximum-likelihood")


def add_parser(subparsers):
    p = subparsers.add_parser("estimate", help="estimate radar biases from a bag")
    p.add_argument("bag", metavar="BAG")
    p.add_argument("--method", required=True, choices=METHODS)
    p.add_argument("--params", metavar="FILE", default=None)
    p.add_argument("--json", metavar="OUT", default=None)
    p.set_defaults(func=run)
    return p


def _flatten(d: dict, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def load_params(path, tracking_names) -> tuple[dict, dict]:
    """(estimator params, tracking params) from a YAML file (see module docstring)."""
    import yaml
    if path is None:
        return {}, {}
    with open(path) as fh:
        doc = yaml.safe_load(fh) or {}
    est, trk = {}, {}
    nodes = {k: v for k, v in doc.items() if isinstance(v, dict) and "ros__parameters" in v}
    if nodes:
        for node, body in nodes.items():
            flat = _flatten(body["ros__parameters"])
            (est if node.strip("/").split("/")[-1] == "estimator" else trk).update(flat)
    else:
        for k, v in _flatten(doc).items():
            (trk if k in tracking_names else est).update({k: v})
    trk = {k: v for k, v in trk.items() if k in tracking_names}
    return est, trk


def run(args) -> int:
    from radar_bias.core.bagio import read_bag
    from radar_bias.core.bound import crlb
    from radar_bias.core.model import BIAS_PARAMETERS
    from radar_bias.estimators import EstimatorInput, make_estimator
    try:
        from radar_bias.core.chain import TrackingConfig, track_plots
    except ImportError as exc:   # the tracking chain is a separate component
        print(f"estimate: tracking chain unavailable ({exc})", file=sys.stderr)
        return 1
    t_start = time.perf_counter()
    tracking_names = {f.name for f in fields(TrackingConfig)}
    est_params, trk_params = load_params(args.params, tracking_names)
    est_params.pop("method", None)
    estimator = make_estimator(args.method, est_params)
    bag = read_bag(args.bag)
    tcfg = TrackingConfig(**trk_params).validate() if trk_params else TrackingConfig()
    tracked = track_plots(bag.sites, bag.plots, tcfg)
    data = EstimatorInput(bag.sites, tracked.plots, tracked.aircraft_id, frame=tracked.frame)
    result = estimator.estimate(data)
    cfg = estimator.config
    bound = crlb(bag.sites, tracked.plots, tracked.aircraft_id,
                 grid_step_s=getattr(cfg, "grid_step_s", 10.0),
                 spline_degree=getattr(cfg, "spline_degree", 3),
                 altitude_sigma_m=getattr(cfg, "altitude_sigma_m", 8.0),
                 estimate_gain=cfg.estimate_gain, estimate_time=cfg.estimate_time,
                 frame=tracked.frame, biases=[b for b in result.biases if b.valid])
    seconds = time.perf_counter() - t_start
    est_names = bound.estimated_parameters
    print(_table(result, bound, bag.truth_biases, est_names))
    if args.json:
        out = result.to_dict()
        out["estimates"] = [{k: e[k] for k in ("radar_id", "valid", *BIAS_PARAMETERS, "covariance")}
                            | {"plots_used": e["plots_used"]} for e in out["estimates"]]
        out["crlb"] = bound.to_dict()
        out["seconds"] = float(seconds)
        out["estimator_seconds"] = float(result.seconds)
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


UNITS = {"range_offset_m": (1.0, "m"), "range_gain": (1e6, "ppm"),
         "azimuth_offset_rad": (np.degrees(1.0), "deg"), "time_offset_s": (1.0, "s")}


def _table(result, bound, truth, est_names) -> str:
    from radar_bias.core.model import BIAS_PARAMETERS
    lines = [f"method: {result.method}   estimator seconds: {result.seconds:.2f}"]
    truth_by_id = {b.radar_id: b for b in truth} if truth else None
    mean_dt = 0.0
    if truth_by_id and "time_offset_s" in est_names:
        valid = [truth_by_id[b.radar_id].time_offset_s for b in result.biases
                 if b.valid and b.radar_id in truth_by_id]
        mean_dt = float(np.mean(valid)) if valid else 0.0
    head = f"{'radar':<12}{'valid':<7}{'parameter':<20}{'estimate':>14}{'sigma':>12}{'crlb':>12}"
    if truth_by_id:
        head += f"{'truth':>14}{'error':>12}{'err/crlb':>10}"
    lines.append(head)
    for i, b in enumerate(result.biases):
        for p in est_names:
            j = BIAS_PARAMETERS.index(p)
            scale, unit = UNITS[p]
            sig = np.sqrt(max(b.covariance[j, j], 0.0))
            cr = bound.sigma[i, j]
            row = (f"{b.radar_id:<12}{str(b.valid):<7}{p + ' [' + unit + ']':<20}"
                   f"{getattr(b, p) * scale:>14.6g}{sig * scale:>12.4g}{cr * scale:>12.4g}")
            if truth_by_id and b.radar_id in truth_by_id:
                tv = getattr(truth_by_id[b.radar_id], p) - (mean_dt if p == "time_offset_s" else 0.0)
                err = getattr(b, p) - tv
                ratio = err / cr if (b.valid and cr > 0) else float("nan")
                row += f"{tv * scale:>14.6g}{err * scale:>12.4g}{ratio:>10.2f}"
            lines.append(row)
    return "\n".join(lines)
