"""CPU cost of the parametric estimator's per-aircraft fits (``ParametricEstimator.
aircraft_contributions``), this checkout against a reference checkout (e.g. /work/main
before the stacked solve), on the same tracked plots, with the change of the estimates.

Inputs: each scenario is simulated (seed 1) and tracked once (``evaluation.run_tracking``,
as ``radar-bias evaluate`` does), pickled, then for each checkout a fresh child process
(that checkout's ``radar_bias`` first on sys.path) runs

* ``blocks``: ``--blocks`` consecutive blocks of ``--block-s`` seconds of the first
  scenario, each estimated alone (the live change detector's per-block estimates);
* ``whole``: the whole data set of every scenario (``radar-bias estimate --method
  parametric`` on its tracks),

with ``workers: 1``, timing every ``aircraft_contributions`` call (process CPU seconds and
wall seconds; the machine is shared, CPU time depends much less on its load) and counting
the plots of the aircraft fitted. Printed JSON: per case and checkout the fit seconds,
plots/s, Gauss-Newton iterations; the ratio reference / this; and the change of the
estimates: max over valid radars and estimated parameters of |b_new - b_ref| / sigma_ref,
and max |sigma_new / sigma_ref - 1|.

    flock /tmp/radar_bias_bench.lock scripts/run python bench/bench_parametric_fit.py \\
        --reference /work/main [--scenarios default,small] [--blocks 19] [--block-s 180]
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(repo: str, data_path: str, out_path: str, n_blocks: int, block_s: float):
    """In a fresh process: the fits and estimates with ``repo``'s code."""
    sys.path.insert(0, repo)
    import numpy as np
    from radar_bias.estimators import EstimatorInput
    from radar_bias.estimators.parametric import ParametricEstimator
    from radar_bias.evaluation.evaluation import make_method
    timing = {"cpu": 0.0, "wall": 0.0, "plots": 0}
    original = ParametricEstimator.aircraft_contributions

    def timed(self, *args, **kwargs):
        c0, w0 = time.process_time(), time.perf_counter()
        out = original(self, *args, **kwargs)
        timing["cpu"] += time.process_time() - c0
        timing["wall"] += time.perf_counter() - w0
        timing["plots"] += int(sum(len(c.rows) for c in out))
        return out

    ParametricEstimator.aircraft_contributions = timed
    with open(data_path, "rb") as fh:
        scenarios = pickle.load(fh)

    def run(sites, tracked, sel):
        est = make_method("parametric", {"workers": 1})
        data = EstimatorInput(sites, tracked.plots.select(sel), tracked.aircraft_id[sel], frame=tracked.frame)
        r = est.estimate(data)
        return {"estimate": [b.vector().tolist() for b in r.biases],
                "sigma": [np.sqrt(np.maximum(np.diag(b.covariance), 0.0)).tolist() for b in r.biases],
                "valid": [bool(b.valid) for b in r.biases],
                "iterations": int(r.info["gauss_newton_iterations"])}

    out = {}
    for name, (sites, tracked) in scenarios.items():
        t = tracked.plots.time_s
        ok = (tracked.aircraft_id >= 0) & np.isfinite(t)
        cases = [("whole", ok)]
        if not out:                                     # blocks of the first scenario
            first = int(t[ok].min() // block_s) + 2
            cases = [(f"block{k}", ok & (t >= k * block_s) & (t < (k + 1) * block_s))
                     for k in range(first, first + n_blocks)] + cases
        for case, sel in cases:
            timing.update(cpu=0.0, wall=0.0, plots=0)
            res = run(sites, tracked, sel)
            out[f"{name}/{case}"] = dict(res, fit_cpu_s=timing["cpu"], fit_wall_s=timing["wall"],
                                         fit_plots=timing["plots"])
    with open(out_path, "w") as fh:
        json.dump(out, fh)


def prepare(scenarios, path):
    sys.path.insert(0, str(ROOT))
    import numpy as np
    from radar_bias.evaluation.evaluation import run_tracking
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate
    data = {}
    for name in scenarios:
        sc = simulate(load_scenario(str(ROOT / "config" / "scenarios" / f"{name}.yaml")), seed=1)
        tracked = run_tracking(sc.sites, sc.plots.select(np.argsort(sc.plots.time_s, kind="stable")))
        data[name] = (sc.sites, tracked)
    with open(path, "wb") as fh:
        pickle.dump(data, fh)


def compare(ref: dict, new: dict) -> dict:
    """Max |b_new - b_ref| / sigma_ref and max |sigma_new / sigma_ref - 1| over the
    parameters with sigma_ref > 0 of radars valid in both."""
    worst_step, worst_sigma, valid_changed = 0.0, 0.0, 0
    for a_est, a_sig, a_ok, b_est, b_sig, b_ok in zip(ref["estimate"], ref["sigma"], ref["valid"],
                                                      new["estimate"], new["sigma"], new["valid"]):
        valid_changed += a_ok != b_ok
        if not (a_ok and b_ok):
            continue
        for x0, s0, x1, s1 in zip(a_est, a_sig, b_est, b_sig):
            if s0 > 0:
                worst_step = max(worst_step, abs(x1 - x0) / s0)
                worst_sigma = max(worst_sigma, abs(s1 / s0 - 1.0))
    return {"max_change_sigma": worst_step, "max_sigma_change": worst_sigma,
            "validity_changed": valid_changed}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", help="checkout with the old code (e.g. /work/main)")
    ap.add_argument("--scenarios", default="default,small")
    ap.add_argument("--blocks", type=int, default=19)
    ap.add_argument("--block-s", type=float, default=180.0)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--child", nargs=3, metavar=("REPO", "DATA", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child, n_blocks=args.blocks, block_s=args.block_s)
        return
    if not args.reference:
        ap.error("--reference is required")
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "tracked.pkl")
        prepare(args.scenarios.split(","), data)
        results = {}
        for label, repo in (("reference", os.path.abspath(args.reference)), ("this", str(ROOT))):
            out = os.path.join(tmp, f"{label}.json")
            subprocess.run([sys.executable, __file__, "--child", repo, data, out,
                            "--blocks", str(args.blocks), "--block-s", str(args.block_s)],
                           check=True, env=env)
            with open(out) as fh:
                results[label] = json.load(fh)
    ref, new = results["reference"], results["this"]
    report = {"reference": os.path.abspath(args.reference), "this": str(ROOT),
              "load_average": os.getloadavg(), "cases": {}}
    groups = {}
    for case in ref:
        group = "blocks" if "/block" in case else case
        g = groups.setdefault(group, {"cases": 0, "reference": [0.0, 0.0, 0, 0], "this": [0.0, 0.0, 0, 0],
                                      "max_change_sigma": 0.0, "max_sigma_change": 0.0,
                                      "validity_changed": 0})
        g["cases"] += 1
        for label, res in (("reference", ref[case]), ("this", new[case])):
            acc = g[label]
            acc[0] += res["fit_cpu_s"]
            acc[1] += res["fit_wall_s"]
            acc[2] += res["fit_plots"]
            acc[3] += res["iterations"]
        d = compare(ref[case], new[case])
        g["max_change_sigma"] = max(g["max_change_sigma"], d["max_change_sigma"])
        g["max_sigma_change"] = max(g["max_sigma_change"], d["max_sigma_change"])
        g["validity_changed"] += d["validity_changed"]
    for group, g in groups.items():
        entry = {"cases": g["cases"]}
        for label in ("reference", "this"):
            cpu, wall, plots, its = g[label]
            entry[label] = {"fit_cpu_s": round(cpu, 3), "fit_wall_s": round(wall, 3), "fit_plots": plots,
                            "plots_per_cpu_s": round(plots / cpu, 1) if cpu else None,
                            "gauss_newton_iterations": its}
        entry["cpu_ratio_reference_over_this"] = round(g["reference"][0] / g["this"][0], 3) \
            if g["this"][0] else None
        entry["wall_ratio_reference_over_this"] = round(g["reference"][1] / g["this"][1], 3) \
            if g["this"][1] else None
        entry["max_change_sigma"] = g["max_change_sigma"]
        entry["max_sigma_change"] = g["max_sigma_change"]
        entry["validity_changed"] = g["validity_changed"]
        report["cases"][group] = entry
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
