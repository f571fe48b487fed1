"""Benchmark of every registered estimator against the CRLB, over seeds of scenarios.

For each scenario and seed: simulate (radar_bias.sim.simulation), run each method on the
plots labelled with the simulator's aircraft (the estimator alone, not the tracking chain),
compute the CRLB at the true positions, and collect error/CRLB-sigma for every radar and
estimated parameter. Reported per method and scenario: the RMS of error/CRLB over all
estimated parameters (``rms_error_over_crlb``), per parameter
(``rms_error_over_crlb_by_parameter``, e.g. the issue-5 target of <= 3 for range and
azimuth offsets of geometric and least-squares) and per radar and parameter
(``rms_error_over_crlb_by_radar``, to see which radar drives the error). Also, on the first seed of the first scenario, the parametric method's
Hooke-Jeeves solver against its Gauss-Newton default on the same data (the same aircraft
subset for both), and peak memory (tracemalloc) of each method.

    python bench/bench_estimators.py [--seeds 20] [--scenarios all | default,paris-adsb,...]
        [--methods all] [--duration-s S] [--hj-aircraft 20] [--out FILE]
        [--labels truth|chain] [--primary RADAR,...] [--params k=v,...] [--first-seed N]
        [--jobs N]

``--labels chain`` runs each method on the tracking chain's labels (``radar-bias estimate``),
``--primary`` makes radars primary (issue 12: default.yaml with SOUTH primary). The CRLB
carries the altitude nuisance for scenarios that report pressure altitude. Also reported
per method: RMS of error / published sigma per parameter (the covariance's honesty), the
valid estimates beyond 5 of their sigmas, the altitude model chosen per seed.

Scenarios (config/scenarios/<name>.yaml; ``--scenarios`` takes a comma list of them, or
``all``, the default): default, paris-adsb (the original two), paris-primary (two primary
radars among five over the real Paris traffic), alps (mountain radars, airport traffic,
two primary, pressure altitude), paris-pressure (pressure altitude on a warm high-pressure
day), network12 (twelve radars, two primary, ~1.1 M plots per hour: slow, about a minute
of simulation per seed). ``--duration-s`` cuts every scenario to its first S seconds
(quick looks; the figures of the README use the full scenarios).

Prints one JSON document (also written to --out).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from radar_bias.evaluation.bound import crlb                       # noqa: E402
from radar_bias.model.types import BIAS_PARAMETERS             # noqa: E402
from radar_bias.sim.scenario import load_scenario            # noqa: E402
from radar_bias.sim.simulation import simulate               # noqa: E402
from radar_bias.estimators import ESTIMATORS, EstimatorInput, make_estimator  # noqa: E402
from radar_bias.estimators.base import centroid_frame        # noqa: E402
from radar_bias.estimators.parallel import map_tasks        # noqa: E402

FULL = {"estimate_gain": True, "estimate_time": True}
SCENARIOS = ("default", "paris-adsb", "paris-primary", "alps", "paris-pressure", "network12")


def params_for(method):
    cls = ESTIMATORS[method]
    names = {f for f in cls.config_class.__dataclass_fields__}
    return {k: v for k, v in FULL.items() if k in names}


def truth_of(sc, relative_time):
    t = np.array([b.vector() for b in sc.true_biases])
    if relative_time:
        t[:, 3] -= t[:, 3].mean()
    return t


def run_method(method, data, sc, bound, measure_memory=False, extra=None):
    est = make_estimator(method, {**params_for(method), **(extra or {})})
    t0 = time.perf_counter()
    res = est.estimate(data)
    sec = time.perf_counter() - t0
    peak = None
    if measure_memory:   # a second, traced run: tracemalloc slows numpy code, so not timed
        tracemalloc.start()
        est.estimate(data)
        peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
        tracemalloc.stop()
    cfg = est.config
    names = [BIAS_PARAMETERS[i] for i in cfg.estimated_parameters]
    truth = truth_of(sc, "time_offset_s" in names)
    z, zs, z_param, z_radar, err_r, err_a = [], [], [], [], [], []
    for i, b in enumerate(res.biases):
        if not b.valid:
            continue
        own = np.sqrt(np.maximum(np.diag(np.asarray(b.covariance).reshape(4, 4)), 0.0))
        for p in names:
            j = BIAS_PARAMETERS.index(p)
            if bound.sigma[i, j] > 0:
                z.append((b.vector()[j] - truth[i, j]) / bound.sigma[i, j])
                # error over the published sigma: the covariance's honesty
                zs.append((b.vector()[j] - truth[i, j]) / own[j] if own[j] > 0 else float("nan"))
                z_param.append(p)
                z_radar.append(b.radar_id)
        err_r.append(abs(b.range_offset_m - truth[i, 0]))
        err_a.append(abs(np.degrees(b.azimuth_offset_rad - truth[i, 2])))
    alt = res.info.get("altitude_model", {}).get("model") if isinstance(res.info, dict) else None
    return {"seconds": sec, "peak_mib": peak, "z": z, "zs": zs, "z_param": z_param, "z_radar": z_radar,
            "valid": sum(b.valid for b in res.biases), "altitude_model": alt,
            "invalid": sum(not b.valid for b in res.biases),
            "max_range_err_m": max(err_r) if err_r else None,
            "max_azimuth_err_deg": max(err_a) if err_a else None}, res


def hooke_jeeves_comparison(sc, n_aircraft):
    ids = np.unique(sc.plots.truth_id[sc.plots.truth_id >= 0])
    if n_aircraft:
        ids = ids[:n_aircraft]
    keep = np.isin(sc.plots.truth_id, ids)
    plots = sc.plots.select(keep)
    frame = centroid_frame(sc.sites)
    data = EstimatorInput(sc.sites, plots, plots.truth_id, frame=frame)
    bound = crlb(sc.sites, plots, plots.truth_id, frame=frame, positions=frame.ecef_to_enu(sc.true_ecef[keep]),
                 biases=sc.true_biases, estimate_gain=True, estimate_time=True)
    out = {"aircraft": int(ids.size), "plots": int(len(plots))}
    truth = truth_of(sc, True)
    for solver in ("gauss-newton", "hooke-jeeves"):
        est = make_estimator("parametric", {**FULL, "solver": solver})
        t0 = time.perf_counter()
        res = est.estimate(data)
        sec = time.perf_counter() - t0
        z = [(b.vector()[j] - truth[i, j]) / bound.sigma[i, j] for i, b in enumerate(res.biases)
             if b.valid for j in range(4) if bound.sigma[i, j] > 0]
        out[solver] = {"seconds": sec, "rms_z": float(np.sqrt(np.mean(np.square(z)))) if z else None,
                       "evaluations": res.info.get("hooke_jeeves_evaluations")}
    out["time_ratio_hj_over_gn"] = out["hooke-jeeves"]["seconds"] / out["gauss-newton"]["seconds"]
    return out


def rms(values):
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None


def summarise(a):
    """One method's figures over all seeds of a scenario."""
    z = np.asarray(a["z"], dtype=float)
    par = np.asarray(a["z_param"], dtype=object)
    rad = np.asarray(a["z_radar"], dtype=object)
    by_param = {p: rms(z[par == p]) for p in BIAS_PARAMETERS if np.any(par == p)}
    by_radar = {r: {p: rms(z[(rad == r) & (par == p)]) for p in by_param
                    if np.any((rad == r) & (par == p))} for r in dict.fromkeys(rad.tolist())}
    max_by_param = {p: float(np.max(np.abs(z[par == p]))) for p in by_param}
    zs = np.asarray(a.get("zs", []), dtype=float)
    sig_by_param = {p: rms(zs[(par == p) & np.isfinite(zs)]) for p in by_param} if zs.size else {}
    models = a.get("altitude_models", [])
    return {"errors": a.get("errors", []),
            "rms_error_over_crlb": rms(z),
            "rms_error_over_crlb_by_parameter": by_param,
            # honesty of the published covariance: RMS of error / published sigma, and how
            # many valid estimates lie beyond 5 of their sigmas
            "rms_error_over_sigma_by_parameter": sig_by_param,
            "max_abs_error_over_sigma": float(np.nanmax(np.abs(zs))) if zs.size else None,
            "valid_beyond_5_sigma": int(np.sum(np.abs(zs) > 5.0)) if zs.size else 0,
            "invalid_radar_estimates": int(sum(a.get("invalid", []))),
            "altitude_models": {m: models.count(m) for m in sorted(set(models), key=str)},
            "max_abs_z_by_parameter": max_by_param,
            "rms_error_over_crlb_by_radar": by_radar,
            "n_z": int(z.size), "max_abs_z": float(np.max(np.abs(z))) if z.size else None,
            "mean_seconds": float(np.mean(a["seconds"])) if a["seconds"] else None,
            "max_seconds": float(np.max(a["seconds"])) if a["seconds"] else None,
            "peak_mib_seed0": a["peak_mib"], "max_range_err_m": a["max_range_err_m"],
            "max_azimuth_err_deg": a["max_azimuth_err_deg"],
            "min_valid_radars": int(min(a["valid"])) if a["valid"] else 0}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--scenarios", default="all", help=f"comma list of {', '.join(SCENARIOS)} (or any "
                    "file name of config/scenarios/), or 'all'")
    ap.add_argument("--duration-s", type=float, default=None, help="cut each scenario to this duration")
    ap.add_argument("--methods", default="all")
    ap.add_argument("--hj-aircraft", type=int, default=20, help="0 = all aircraft")
    ap.add_argument("--no-hj", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--labels", choices=("truth", "chain"), default="truth",
                    help="aircraft labels: the simulator's, or the tracking chain's (radar-bias estimate)")
    ap.add_argument("--primary", default="", help="comma list of radar ids made primary (no altitude, no address)")
    ap.add_argument("--params", default="", help="estimator parameters for every method, k=v,...")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--no-memory", action="store_true",
                    help="skip the traced second run of each method on the first seed (slow on big scenarios)")
    ap.add_argument("--jobs", type=int, default=1, help="seeds run in this many forked processes "
                    "(0 = one per CPU); per-method seconds then share the cores")
    args = ap.parse_args(argv)
    extra = {}
    for kv in filter(None, args.params.split(",")):
        k, v = kv.split("=", 1)
        extra[k] = v
    methods = sorted(ESTIMATORS) if args.methods == "all" else args.methods.split(",")
    report = {"methods": methods, "scenarios": {}}
    names = list(SCENARIOS) if args.scenarios == "all" else args.scenarios.split(",")
    for si, name in enumerate(names):
        cfg = load_scenario(ROOT / "config" / "scenarios" / f"{name}.yaml")
        if args.duration_s is not None:
            cfg.duration_s = float(args.duration_s)
        for r in cfg.radars:
            if r.radar_id in args.primary.split(","):
                r.reports_altitude = False
        pressure = getattr(cfg.altitude, "reported", "geometric") == "pressure"
        acc = {m: {"z": [], "z_param": [], "z_radar": [], "seconds": [], "peak_mib": None, "max_range_err_m": 0.0,
                   "max_azimuth_err_deg": 0.0, "valid": []} for m in methods}
        def run_seed(seed):
            """{method: result dict or the error text} of one seed (a forked worker's task)."""
            sc = simulate(cfg, seed=seed)
            frame = centroid_frame(sc.sites)
            plots, labels, true_ecef = sc.plots, sc.plots.truth_id, sc.true_ecef
            if args.labels == "chain":
                from radar_bias.tracking.chain import track_plots
                tracked = track_plots(sc.sites, sc.plots, frame=frame)
                order = np.lexsort((sc.plots.time_s, sc.plots.radar))    # the chain's row order
                plots, labels, true_ecef = tracked.plots, tracked.aircraft_id, sc.true_ecef[order]
            data = EstimatorInput(sc.sites, plots, labels, frame=frame)
            # the bound of the model the altitudes call for: with the altitude nuisance for
            # pressure altitudes, exact heights otherwise
            bound = crlb(sc.sites, plots, plots.truth_id, frame=frame,
                         positions=frame.ecef_to_enu(true_ecef), biases=sc.true_biases,
                         estimate_gain=True, estimate_time=True, altitude_nuisance=pressure)
            out = {}
            for m in methods:
                try:
                    out[m], _ = run_method(m, data, sc, bound, measure_memory=(seed == args.first_seed and not args.no_memory),
                                           extra=extra)
                except Exception as exc:     # one method's failure must not hide the others
                    if tracemalloc.is_tracing():
                        tracemalloc.stop()
                    out[m] = f"seed {seed}: {type(exc).__name__}: {exc}"
            print(f"# {name} seed {seed} done", file=sys.stderr, flush=True)
            return out

        seeds = list(range(args.first_seed, args.first_seed + args.seeds))
        # seeds are independent: --jobs forked processes, results merged in seed order
        for seed, per_method in zip(seeds, map_tasks(run_seed, seeds, workers=args.jobs,
                                                      min_tasks_per_worker=1)):
            for m in methods:
                r = per_method[m]
                if isinstance(r, str):
                    acc[m].setdefault("errors", []).append(r)
                    continue
                a = acc[m]
                a["z"] += r["z"]
                a.setdefault("zs", []).extend(r["zs"])
                a.setdefault("invalid", []).append(r["invalid"])
                a.setdefault("altitude_models", []).append(r["altitude_model"])
                a["z_param"] += r["z_param"]
                a["z_radar"] += r["z_radar"]
                a["seconds"].append(r["seconds"])
                a["valid"].append(r["valid"])
                if r["peak_mib"] is not None:
                    a["peak_mib"] = r["peak_mib"]
                if r["max_range_err_m"] is not None:
                    a["max_range_err_m"] = max(a["max_range_err_m"], r["max_range_err_m"])
                    a["max_azimuth_err_deg"] = max(a["max_azimuth_err_deg"], r["max_azimuth_err_deg"])
        if si == 0 and not args.no_hj and "parametric" in methods:
            sc = simulate(cfg, seed=args.first_seed)
            report["hooke_jeeves_vs_gauss_newton"] = hooke_jeeves_comparison(sc, args.hj_aircraft)
        report["scenarios"][name] = {m: summarise(a) for m, a in acc.items()}
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
