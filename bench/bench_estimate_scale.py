"""Offline scale of ``radar-bias estimate``: wall seconds and peak memory per stage on the
twelve-radar, ~1.1 M-plot hour (config/scenarios/network12.yaml) next to default.yaml, in
one run (the default scenario is the baseline; ratios network / default).

For each scenario: simulate it into a bag (``radar-bias simulate``, timed, its peak RSS
measured; or reuse ``--bag-dir``), then for each method one fresh child process runs the
stages of ``radar-bias estimate`` one after the other and reports, per stage, wall
seconds and the peak resident memory of that stage (the kernel's high-water mark, reset
before each stage through /proc/self/clear_refs):

* ``read_bag``: ``sim.scenario_bag.read_scenario_bag(truth=False)``, as the command reads;
* ``tracking``: ``tracking.chain.track_plots`` (association, filtering, cross-radar);
* ``estimator``: the method's ``estimate``;
* ``crlb``: ``evaluation.evaluation.bound_for``.

with CPU seconds too (the machine is shared: wall time depends on its load, CPU time much
less), plus the whole child's peak RSS (the largest stage peak), plots, bytes of peak RSS
per plot, and the accuracy
against the bag's truth (max |error| / CRLB sigma over the valid radars, max range-offset
error). Then the real command ``radar-bias estimate BAG --method M`` once per method and
scenario, in its own process, wall seconds and peak RSS (getrusage of the child).

    python bench/bench_estimate_scale.py [--scenarios default,network12]
        [--methods parametric,least-squares] [--bag-dir DIR] [--no-command] [--out FILE]

Prints one JSON document. Run it under ``flock /tmp/radar_bias_bench.lock``; wall-clock
figures depend on the machine's other load (reported: load average before and after).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from radar_bias.cli import BLAS_THREAD_VARIABLES   # noqa: E402  (no numpy import)


def _reset_peak():
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _status_kib(field):
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


def child(bag: str, method: str) -> dict:
    """The stages of ``radar-bias estimate`` in this process (see the module docstring)."""
    import numpy as np

    from radar_bias.evaluation.evaluation import (bound_for, comparison_rows, make_method,
                                                  nuisance_of, tracking_config)
    from radar_bias.sim.scenario_bag import read_scenario_bag
    from radar_bias.tracking.chain import track_plots
    from radar_bias.estimators import EstimatorInput

    stages = {}
    resettable = _reset_peak()

    def stage(name, fn):
        _reset_peak()
        rss0 = _status_kib("VmRSS")
        t0, c0 = time.perf_counter(), time.process_time()
        k0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = fn()
        k1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        # forked workers (estimators.parallel): their CPU, and the largest one's peak RSS
        # (it counts the pages it shares with this process, so parent + workers over-counts)
        stages[name] = {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
                        "worker_cpu_seconds": (k1.ru_utime + k1.ru_stime) - (k0.ru_utime + k0.ru_stime),
                        "worker_peak_rss_mib": k1.ru_maxrss / 1024.0 if k1.ru_utime > k0.ru_utime else 0.0,
                        "peak_rss_mib": _status_kib("VmHWM") / 1024.0,
                        "rss_before_mib": rss0 / 1024.0, "rss_after_mib": _status_kib("VmRSS") / 1024.0}
        return out

    t_all = time.perf_counter()
    bag_data = stage("read_bag", lambda: read_scenario_bag(bag, truth=False))
    sites = bag_data.sites
    tracked = stage("tracking", lambda: track_plots(sites, bag_data.plots, tracking_config(None)))
    estimator = make_method(method)
    data = EstimatorInput(sites, tracked.plots, tracked.aircraft_id, frame=tracked.frame)
    result = stage("estimator", lambda: estimator.estimate(data))
    # the bound with the altitude nuisance the estimator fitted, as `radar-bias evaluate`
    pressure, nuisance = nuisance_of(result)
    bound = stage("crlb", lambda: bound_for(sites, tracked, estimator.config, result.biases,
                                            altitude_nuisance=pressure, nuisance=nuisance))
    total = time.perf_counter() - t_all
    # the high-water mark was reset before each stage, so the process peak is the largest
    # stage peak (ru_maxrss follows the same counter)
    peak = max(st["peak_rss_mib"] for st in stages.values())
    rows = comparison_rows(result.biases, bound, bag_data.truth_biases)
    ratios = [abs(r["ratio"]) for r in rows if "ratio" in r and np.isfinite(r.get("ratio", np.nan))]
    range_err = [abs(r["error"]) for r in rows if r["parameter"] == "range_offset_m" and r["valid"]
                 and "error" in r]
    n = len(bag_data.plots)
    return {"plots": n, "radars": len(sites), "stages": stages, "seconds": total,
            "cpu_seconds": sum(st["cpu_seconds"] + st["worker_cpu_seconds"] for st in stages.values()),
            "workers": getattr(estimator.config, "workers", 1),
            "peak_rss_mib": peak, "bytes_per_plot": peak * 2 ** 20 / max(n, 1),
            "stage_peak_resettable": resettable,
            "valid_radars": int(sum(b.valid for b in result.biases)),
            "max_abs_error_over_crlb": max(ratios) if ratios else None,
            "rms_error_over_crlb": float(np.sqrt(np.mean(np.square(ratios)))) if ratios else None,
            "max_range_offset_error_m": max(range_err) if range_err else None,
            "estimates": [{"radar_id": b.radar_id, "valid": bool(b.valid),
                           "range_offset_m": b.range_offset_m, "range_gain": b.range_gain,
                           "azimuth_offset_rad": b.azimuth_offset_rad, "time_offset_s": b.time_offset_s}
                          for b in result.biases]}


def _measured_peak(cmd) -> dict:
    """Run a command in a wrapper process: wall seconds and the command's own peak RSS
    (getrusage of the wrapper's only child)."""
    wrapper = ("import resource, subprocess, sys, time, json; t0 = time.perf_counter(); "
               "p = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
               "u = resource.getrusage(resource.RUSAGE_CHILDREN); "
               "print(json.dumps({'seconds': time.perf_counter() - t0, 'returncode': p.returncode, "
               "'cpu_seconds': u.ru_utime + u.ru_stime, 'peak_rss_mib': u.ru_maxrss / 1024.0, "
               "'stdout': p.stdout[-3000:], 'stderr': p.stderr[-2000:]}))")
    proc = subprocess.run([sys.executable, "-c", wrapper, *cmd], capture_output=True, text=True)
    return json.loads(proc.stdout)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenarios", default="default,network12")
    ap.add_argument("--methods", default="parametric,least-squares")
    ap.add_argument("--bag-dir", default=None, help="reuse/keep bags here (<scenario>.bag)")
    ap.add_argument("--no-command", action="store_true", help="skip the radar-bias estimate runs")
    ap.add_argument("--child", nargs=2, metavar=("BAG", "METHOD"), help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(*args.child)))
        return
    report = {"load_before": os.getloadavg(), "cpus": os.cpu_count(), "scenarios": {}}
    tmp = None
    bag_dir = Path(args.bag_dir) if args.bag_dir else Path(tmp := tempfile.mkdtemp(prefix="rb_scale_"))
    bag_dir.mkdir(parents=True, exist_ok=True)
    for name in args.scenarios.split(","):
        entry = report["scenarios"].setdefault(name, {})
        bag = bag_dir / f"{name}.bag"
        if not bag.exists():
            sim = _measured_peak(["radar-bias", "simulate", str(ROOT / "config" / "scenarios" / f"{name}.yaml"),
                                  "--out", str(bag)])
            entry["simulate"] = {k: sim[k] for k in ("seconds", "cpu_seconds", "peak_rss_mib", "returncode")}
            entry["simulate"]["output"] = sim["stdout"].strip()
        entry["bag_mib"] = sum(f.stat().st_size for f in bag.iterdir()) / 2 ** 20
        for method in args.methods.split(","):
            # the child runs as the command does: one BLAS thread (radar_bias.cli)
            env = dict(os.environ)
            for var in BLAS_THREAD_VARIABLES:
                env.setdefault(var, "1")
            proc = subprocess.run([sys.executable, __file__, "--child", str(bag), method],
                                  capture_output=True, text=True, env=env)
            if proc.returncode != 0:
                entry[method] = {"error": proc.stderr[-3000:]}
                continue
            entry[method] = {"stages": json.loads(proc.stdout.strip().splitlines()[-1])}
            if not args.no_command:
                cmd = _measured_peak(["radar-bias", "estimate", str(bag), "--method", method])
                entry[method]["command"] = {k: cmd[k] for k in ("seconds", "cpu_seconds", "peak_rss_mib", "returncode")}
                if cmd["returncode"] != 0:
                    entry[method]["command"]["stderr"] = cmd["stderr"]
            print(f"# {name} {method} done", file=sys.stderr, flush=True)
    names = args.scenarios.split(",")
    if len(names) >= 2:
        base, big = report["scenarios"][names[0]], report["scenarios"][names[-1]]
        ratios = {}
        for method in args.methods.split(","):
            b, g = base.get(method, {}).get("stages"), big.get(method, {}).get("stages")
            if b and g:
                ratios[method] = {"plots": g["plots"] / b["plots"], "seconds": g["seconds"] / b["seconds"],
                                  "cpu_seconds": g["cpu_seconds"] / b["cpu_seconds"],
                                  "peak_rss": g["peak_rss_mib"] / b["peak_rss_mib"],
                                  "bytes_per_plot": g["bytes_per_plot"] / b["bytes_per_plot"]}
        report[f"ratio_{names[-1]}_over_{names[0]}"] = ratios
    report["load_after"] = os.getloadavg()
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    if tmp:
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
