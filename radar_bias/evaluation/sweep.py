"""Parameter sweeps offline: the tracking chain and estimator the nodes run, over a grid of
parameter values, scored by one objective in metres.

Parameter names are the nodes' ROS parameter names (config/pipeline.yaml): tracking-chain
names (``TrackingConfig`` fields, parameters of the ``association`` node) and estimator
names, either ``<method>.<field>`` as the ``estimator`` node declares them
(``least_squares.estimate_gain``) or the plain field (``estimate_gain``, for the swept
method).

Objective (smaller is better), evaluated on ONE association (the tracking chain with the
base parameters) so that every point is scored on the same plots:

* with truth: the RMS correction error (``evaluation.correction_error``): how far the
  estimated biases leave the corrected plots from where the true biases put them;
* without truth: the systematic misalignment between radars after correction
  (``evaluation.misalignment``), which real data allows to measure.

Tracking is re-run only for distinct tracking-parameter sets (cached).
"""
from __future__ import annotations

import copy
import itertools
from dataclasses import dataclass, field, fields

import numpy as np

from radar_bias.evaluation import evaluation as ev
from radar_bias.estimators.base import coerce_value as coerce


def _field_types(cls) -> dict:
    return {f.name: (f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type)))
            for f in fields(cls)}


@dataclass
class ParamName:
    """Where a swept parameter goes: ``kind`` 'tracking' or 'estimator'; ``field`` the
    config field; ``type`` its type name."""

    name: str
    kind: str
    field: str
    type: str


def resolve_name(name: str, method: str) -> ParamName:
    """Classify a node parameter name for ``method``; ValueError if no node has it."""
    from radar_bias.tracking.chain import TrackingConfig
    from radar_bias.estimators.base import ESTIMATORS
    trk = _field_types(TrackingConfig)
    est = _field_types(ESTIMATORS[method].config_class)
    head, dot, rest = name.partition(".")
    if dot:
        if head not in (method, ev.ros_prefix(method)):
            raise ValueError(f"parameter {name!r} belongs to another method than {method!r}")
        if rest not in est:
            raise ValueError(f"unknown parameter {rest!r} of {method}; known: {sorted(est)}")
        return ParamName(name, "estimator", rest, est[rest])
    if name in trk:
        return ParamName(name, "tracking", name, trk[name])
    if name in est:
        return ParamName(name, "estimator", name, est[name])
    raise ValueError(f"unknown parameter {name!r}: not a tracking-chain parameter "
                     f"({', '.join(sorted(trk))}) nor one of {method} ({', '.join(sorted(est))})")


def parse_param_spec(text: str) -> tuple[str, list]:
    """``NAME=V1,V2,...`` -> (NAME, [values]) with YAML scalars (true, 10, 2.5e-4, abc)."""
    import yaml
    name, eq, values = text.partition("=")
    if not eq or not name.strip() or not values.strip():
        raise ValueError(f"--param {text!r}: expected NAME=V1,V2,...")
    return name.strip(), [yaml.safe_load(v.strip()) for v in values.split(",") if v.strip()]


def parameter_grid(specs: list) -> list[dict]:
    """Cartesian product of [(name, values)] -> list of {name: value}."""
    names = [n for n, _ in specs]
    return [dict(zip(names, combo)) for combo in itertools.product(*[v for _, v in specs])]


@dataclass
class SweepPoint:
    params: dict                # swept name -> value
    objective_m: float
    valid_radars: int
    details: dict = field(default_factory=dict)


@dataclass
class SweepResult:
    method: str
    objective: str              # "correction_error_m" | "misalignment_m"
    points: list

    def best(self) -> SweepPoint:
        finite = [p for p in self.points if np.isfinite(p.objective_m)]
        if not finite:
            raise ValueError("no sweep point produced a finite objective")
        # ties (e.g. a parameter without effect): the first, i.e. the first listed value
        return min(finite, key=lambda p: p.objective_m)


def run_sweep(sites, plots, method: str, grid: list[dict], base_est: dict | None = None,
              base_trk: dict | None = None, truth_biases=None, log=None) -> SweepResult:
    """Score every point of ``grid`` (see the module docstring)."""
    base_est = {k: v for k, v in (base_est or {}).items() if k != "method"}
    base_trk = dict(base_trk or {})
    names = {n: resolve_name(n, method) for point in grid for n in point}
    reference = ev.run_tracking(sites, plots, base_trk)
    heights = ev.fill_heights(reference.plots, reference.aircraft_id)
    cache = {}
    points = []
    for k, point in enumerate(grid):
        est = dict(base_est)
        trk = dict(base_trk)
        for n, v in point.items():
            pn = names[n]
            value = coerce(v, pn.type)
            if pn.kind == "tracking":
                trk[pn.field] = value
            else:
                est[f"{method}.{pn.field}"] = value
                est.pop(pn.field, None)
        key = tuple(sorted(trk.items()))
        if key not in cache:
            cache[key] = reference if trk == base_trk else ev.run_tracking(sites, plots, trk)
        tracked = cache[key]
        try:
            result, _, _ = ev.estimate_on_tracked(sites, tracked, method, est, with_bound=False)
        except (ValueError, np.linalg.LinAlgError) as exc:
            points.append(SweepPoint(point, float("nan"), 0, {"error": str(exc)}))
            continue
        details = {"biases": [b.to_dict() for b in result.biases], "seconds": result.seconds}
        mis = ev.misalignment(sites, reference.plots, reference.aircraft_id, reference.frame,
                              result.biases, heights=heights)
        details["misalignment"] = mis.to_dict()
        if truth_biases:
            ce = ev.correction_error(sites, reference.plots, reference.aircraft_id, reference.frame,
                                     result.biases, truth_biases, heights=heights)
            details["correction_error"] = ce
            objective = ce["rms_m"]
        else:
            objective = mis.systematic_rms_m
        valid = sum(b.valid for b in result.biases)
        points.append(SweepPoint(point, float(objective), valid, details))
        if log:
            log(f"[{k + 1}/{len(grid)}] {point} -> {objective:.2f} m ({valid} valid radars)")
    return SweepResult(method, "correction_error_m" if truth_biases else "misalignment_m", points)


def params_document(base_doc: dict | None, method: str, point: dict) -> dict:
    """ROS params-file mapping (``<node>: {ros__parameters: {...}}``) = ``base_doc`` (e.g.
    config/pipeline.yaml) with ``method`` and the values of ``point`` set where the nodes
    read them: estimator fields as ``<method prefix>.<field>`` of the ``estimator`` node,
    tracking-chain names in the ``association`` node and in every other node that already
    has that name (the tracker's filter model)."""
    doc = copy.deepcopy(base_doc) if base_doc and ev.is_ros_params(base_doc) else {}
    for node in ("association", "estimator"):
        doc.setdefault(node, {}).setdefault("ros__parameters", {})
    doc["estimator"]["ros__parameters"]["method"] = method
    prefix = ev.ros_prefix(method)
    for n, v in point.items():
        pn = resolve_name(n, method)
        value = coerce(v, pn.type)
        if pn.kind == "estimator":
            params = doc["estimator"]["ros__parameters"]
            params.setdefault(prefix, {})[pn.field] = value
        else:
            doc["association"]["ros__parameters"][pn.field] = value
            for node, body in doc.items():
                if node in ("association", "estimator") or not isinstance(body, dict):
                    continue
                params = body.get("ros__parameters") or {}
                if pn.field in params and pn.field != "window_s":   # tracker window = smoothing
                    params[pn.field] = value
    return doc
