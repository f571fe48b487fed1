"""``radar-bias evaluate BAG [--methods M ...] [--params FILE] [--json OUT]``

Compares estimators on a bag with truth. Each method runs in its own process (so one
method's memory cannot leak into the next's figures): the tracking chain, then the
estimator and the CRLB at its estimate. Printed per method: valid radars, RMS error and
RMS error/CRLB per estimated parameter (over the valid radars), the correction error (m,
see evaluation/evaluation.py), the systematic misalignment between radars after correction,
estimator seconds, the estimator's peak traced memory (tracemalloc, numpy included) and the
process's peak RSS. The raw misalignment is printed once. Without truth the accuracy
columns are empty and the misalignment is the comparison.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

METHODS = ("parametric", "geometric", "nonparametric", "least-squares", "maximum-likelihood")
SHORT = {"range_offset_m": "dr", "range_gain": "g", "azimuth_offset_rad": "da",
         "time_offset_s": "dt"}


def add_parser(subparsers):
    p = subparsers.add_parser("evaluate", help="compare every estimator on a bag with truth",
                              description=__doc__)
    p.add_argument("bag", metavar="BAG")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--params", metavar="FILE", default=None,
                   help="params YAML (node names, as for estimate --params)")
    p.add_argument("--json", metavar="OUT", default=None)
    p.add_argument("--worker", metavar="METHOD", default=None, help=argparse_hidden())
    p.add_argument("--worker-out", default=None, help=argparse_hidden())
    p.set_defaults(func=run)
    return p


def argparse_hidden():
    import argparse
    return argparse.SUPPRESS


def measure(bag_path, method, params_path) -> dict:
    """One method on one bag in this process: accuracy, misalignment, time, memory."""
    import resource
    import tracemalloc

    from radar_bias.evaluation import evaluation as ev
    from radar_bias.sim.scenario_bag import read_scenario_bag as read_bag

    est_params, trk_params = ev.load_params(params_path)
    estimator = ev.make_method(method, est_params)
    bag = read_bag(bag_path)
    t0 = time.perf_counter()
    tracked = ev.run_tracking(bag.sites, bag.plots, trk_params)
    track_s = time.perf_counter() - t0
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    tracemalloc.start()
    t0 = time.perf_counter()
    result, _, config = ev.estimate_on_tracked(bag.sites, tracked, estimator, with_bound=False)
    est_s = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    pressure, nuisance = ev.nuisance_of(result)
    bound = ev.bound_for(bag.sites, tracked, config, result.biases, altitude_nuisance=pressure,
                         nuisance=nuisance)
    rows = ev.comparison_rows(result.biases, bound, bag.truth_biases)
    out = {"method": method, "rows": rows, "estimated_parameters": bound.estimated_parameters,
           "track_seconds": track_s, "estimator_seconds": est_s,
           "estimator_peak_traced_mb": peak / 2 ** 20, "rss_before_estimator_mb": rss_before,
           "peak_rss_mb": rss_after, "plots": len(bag.plots),
           "valid_radars": sum(b.valid for b in result.biases), "radars": len(result.biases)}
    heights = ev.fill_heights(tracked.plots, tracked.aircraft_id)
    out["misalignment_raw"] = ev.misalignment(bag.sites, tracked.plots, tracked.aircraft_id,
                                              tracked.frame, None, heights=heights).to_dict()
    out["misalignment_corrected"] = ev.misalignment(bag.sites, tracked.plots, tracked.aircraft_id,
                                                    tracked.frame, result.biases,
                                                    heights=heights).to_dict()
    if bag.truth_biases:
        out["accuracy"] = ev.accuracy_summary(rows)
        out["correction_error"] = ev.correction_error(bag.sites, tracked.plots, tracked.aircraft_id,
                                                      tracked.frame, result.biases, bag.truth_biases,
                                                      heights=heights)
    return out


def run_worker(bag, method, params, timeout_s=1800.0) -> dict:
    """``measure`` in a fresh process; adds the child's wall time and max RSS (wait4)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "out.json")
        cmd = [sys.executable, "-m", "radar_bias.cli", "evaluate", str(bag), "--worker", method,
               "--worker-out", out] + (["--params", str(params)] if params else [])
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            stdout, stderr = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            return {"method": method, "error": f"timeout after {timeout_s:.0f} s"}
        wall = time.perf_counter() - t0
        if proc.returncode != 0 or not os.path.exists(out):
            tail = (stderr or "").strip().splitlines()[-3:]
            return {"method": method, "error": f"exit {proc.returncode}: {' | '.join(tail)}"}
        with open(out) as fh:
            res = json.load(fh)
    res["process_seconds"] = wall
    return res


def format_table(results) -> str:
    params = [p for p in SHORT if any(p in r.get("estimated_parameters", []) for r in results)]
    head = f"{'method':<20}{'valid':>6}"
    for p in params:
        head += f"{'rms ' + SHORT[p] + '/crlb':>13}"
    head += (f"{'rms dr m':>10}{'rms da deg':>12}{'corr err m':>11}{'misalign m':>11}"
             f"{'est s':>8}{'total s':>8}{'est MB':>8}{'RSS MB':>8}")
    lines = [head]
    for r in results:
        if "error" in r:
            lines.append(f"{r['method']:<20} failed: {r['error']}")
            continue
        acc = r.get("accuracy", {}).get("parameters", {})
        line = f"{r['method']:<20}{str(r['valid_radars']) + '/' + str(r['radars']):>6}"
        for p in params:
            v = acc.get(p, {}).get("rms_ratio")
            line += f"{v:>13.2f}" if v is not None else f"{'-':>13}"
        dr = acc.get("range_offset_m", {}).get("rms_error")
        da = acc.get("azimuth_offset_rad", {}).get("rms_error")
        ce = r.get("correction_error", {}).get("rms_m")
        import math
        line += f"{dr:>10.2f}" if dr is not None else f"{'-':>10}"
        line += f"{math.degrees(da):>12.5f}" if da is not None else f"{'-':>12}"
        line += f"{ce:>11.1f}" if ce is not None else f"{'-':>11}"
        line += (f"{r['misalignment_corrected']['systematic_rms_m']:>11.1f}"
                 f"{r['estimator_seconds']:>8.2f}{r['process_seconds']:>8.1f}"
                 f"{r['estimator_peak_traced_mb']:>8.0f}{r['peak_rss_mb']:>8.0f}")
        lines.append(line)
    ok = [r for r in results if "error" not in r]
    if ok:
        raw = ok[0]["misalignment_raw"]
        lines.append(f"raw misalignment between radars: systematic RMS {raw['systematic_rms_m']:.1f} m, "
                     f"RMS with noise {raw['rms_m']:.1f} m ({raw['samples']} samples); "
                     f"{ok[0]['plots']} plots")
    return "\n".join(lines)


def run(args) -> int:
    if args.worker:
        res = measure(args.bag, args.worker, args.params)
        with open(args.worker_out, "w") as fh:
            json.dump(res, fh, default=float)
        return 0
    results = []
    for m in args.methods:
        print(f"evaluate: {m} ...", file=sys.stderr, flush=True)
        results.append(run_worker(args.bag, m, args.params))
    print(format_table(results))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"bag": str(args.bag), "results": results}, fh, indent=1, default=float)
    return 0 if all("error" not in r for r in results) else 1
