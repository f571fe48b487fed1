"""Benchmark of the scenario simulator: prints JSON.

For a scenario (default: config/scenarios/default.yaml) measures the simulation alone,
the bag writing, and the whole ``simulate`` + ``write_scenario_bag``; compares against a
baseline in the same run: small.yaml (plots/s ratio, i.e. how throughput scales with
size) and simulation without bag writing (bag overhead ratio). Peak memory: tracemalloc
peak of the Python heap (numpy arrays included; measured in a separate traced run,
since tracing slows the run) and the process's max RSS.

    /tmp/venvtest/bin/python bench/bench_simulate.py [SCENARIO.yaml] [--storage mcap]
"""
from __future__ import annotations

import argparse
import json
import resource
import shutil
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # run from a checkout without installing


def run_once(path, storage, seed=None, write=True, trace_memory=False):
    """One simulate (+ bag write) run. Timings are taken without tracemalloc (which
    slows Python-level allocation a lot); ``trace_memory`` adds the traced peak."""
    from radar_bias.io.bag import write_scenario_bag
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate

    tmp = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    try:
        if trace_memory:
            tracemalloc.start()
        t0 = time.perf_counter()
        scenario = simulate(load_scenario(path), seed=seed)
        t1 = time.perf_counter()
        n_msgs = 0
        if write:
            n_msgs = sum(write_scenario_bag(tmp / "bag", scenario, storage=storage).values())
        t2 = time.perf_counter()
        out = {"scenario": str(path), "plots": len(scenario.plots), "messages": n_msgs,
               "simulate_s": round(t1 - t0, 3), "write_s": round(t2 - t1, 3),
               "seconds": round(t2 - t0, 3), "plots_per_s": round(len(scenario.plots) / (t2 - t0), 1)}
        if trace_memory:
            out["peak_traced_mb"] = round(tracemalloc.get_traced_memory()[1] / 2 ** 20, 1)
            tracemalloc.stop()
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default=str(REPO / "config/scenarios/default.yaml"))
    ap.add_argument("--storage", default="sqlite3", choices=("sqlite3", "mcap"))
    args = ap.parse_args(argv)
    run_once(REPO / "config/scenarios/small.yaml", args.storage)  # warm-up: imports, caches
    baseline = run_once(REPO / "config/scenarios/small.yaml", args.storage)
    no_bag = run_once(args.scenario, args.storage, write=False)
    full = run_once(args.scenario, args.storage)
    full["peak_traced_mb"] = run_once(args.scenario, args.storage, trace_memory=True)["peak_traced_mb"]
    out = {
        "benchmark": "simulate",
        "storage": args.storage,
        "result": full,
        "baseline_small": baseline,
        "baseline_no_bag": no_bag,
        "throughput_ratio_vs_small": round(full["plots_per_s"] / baseline["plots_per_s"], 3),
        "bag_overhead_ratio": round(full["seconds"] / no_bag["seconds"], 3),
        "max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "target_seconds": 30.0,
    }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
