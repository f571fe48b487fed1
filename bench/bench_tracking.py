"""Benchmark of the tracking chain: plots/s through association + filtering (TrackingChain.add
+ flush), cross-radar association and smoothing timed separately, on default.yaml and on the
same scenario with 10x the aircraft, addresses stripped; quality scores against truth.

Baseline in the same run: filterpy's ExtendedKalmanFilter stepped per plot (the reference
filter equations, no association) over the first tracks of the default scenario.

Speed is CPU time of this process (time.process_time: one core, BLAS/OpenMP limited to one
thread below; wall time is reported too, it depends on the machine's other load).

``--scenarios a,b``: also run those scenarios of config/scenarios/ (e.g. the issue-12 ones:
network12, alps, paris-primary, paris-pressure) with their Mode S addresses as recorded,
the way ``radar-bias estimate`` sees a bag, reporting speed and quality per scenario
(``--strip-addresses`` removes them there too).

Usage: PYTHONPATH=. taskset -c 0 python bench/bench_tracking.py [--dense-duration 600] [--no-paris]
    [--scenarios network12,alps] [--strip-addresses] [--only-scenarios]
Prints one JSON document.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import copy
import json
import resource
import sys
import time

import numpy as np

from radar_bias.tracking.chain import (TrackingChain, TrackingConfig, score_aircraft, score_association,
                                       score_crossradar)
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate
from radar_bias.tracking.smoothing import smooth_track_filterpy, smooth_tracks, smoothing_error


def run(sim, label, cfg, strip_addresses=True):
    # track_number (unused by the chain) carries the simulator row, to align truth afterwards
    address = np.zeros(len(sim.plots), np.uint32) if strip_addresses else sim.plots.target_address
    plots = sim.plots.with_columns(target_address=address,
                                   track_number=np.arange(len(sim.plots), dtype=np.uint32))
    order = np.lexsort((plots.time_s, plots.radar))
    span = float(sim.end_time_s - sim.start_time_s) + 60.0
    cfg = TrackingConfig(**{**cfg.__dict__, "window_s": max(cfg.window_s, span)})
    chain = TrackingChain(sim.sites, cfg)
    t0, c0 = time.perf_counter(), time.process_time()
    chain.add(plots.select(order))
    chain.flush()
    t_track, c_track = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    data = chain.result()
    t_cross = time.perf_counter() - t0
    t0 = time.perf_counter()
    sm = smooth_tracks(data, cfg)
    t_smooth = time.perf_counter() - t0
    n = len(plots)
    out = {"scenario": label, "plots": n, "aircraft": int(sim.aircraft_address.shape[0]),
           "addresses": "stripped" if strip_addresses else "as recorded",
           "duration_s": float(sim.end_time_s - sim.start_time_s),
           "association_filtering_cpu_s": c_track, "plots_per_s": n / c_track,
           "association_filtering_wall_s": t_track, "plots_per_s_wall": n / t_track,
           "crossradar_s": t_cross, "smoothing_s": t_smooth, "rejected": data.rejected,
           "association": score_association(data), "crossradar": score_crossradar(data),
           "aircraft": score_aircraft(data)}
    if sim.bias_field is None:
        out["smoothing"] = smoothing_error(sm, data.plots, sim.true_ecef[data.plots.track_number],
                                           sim.true_biases)
    return out, data


def filterpy_baseline(sim, data, cfg, max_plots=3000):
    """plots/s (CPU) of filterpy's per-plot EKF + RTS (same model and smoother as the chain:
    two forward passes + RTS for the manoeuvre smoother) on the first tracks."""
    p = data.plots
    done, t = 0, 0.0
    for tid in np.unique(data.track_id[data.track_id >= 0]):
        rows = np.flatnonzero(data.track_id == tid)
        r = int(p.radar[rows[0]])
        t0 = time.process_time()
        smooth_track_filterpy(sim.sites[r], data.frame, p.time_s[rows], p.range_m[rows],
                              p.azimuth_rad[rows], p.altitude_m[rows], cfg)
        t += time.process_time() - t0
        done += len(rows)
        if done >= max_plots:
            break
    return {"plots": done, "seconds": t, "plots_per_s": done / t}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--dense-duration", type=float, default=600.0)
    ap.add_argument("--no-paris", action="store_true", help="skip the paris-adsb scenario")
    ap.add_argument("--scenarios", default="", help="more scenarios (names in config/scenarios/)")
    ap.add_argument("--strip-addresses", action="store_true", help="with --scenarios: no Mode S addresses")
    ap.add_argument("--only-scenarios", action="store_true", help="skip the default.yaml figures")
    args = ap.parse_args(argv)
    cfg = TrackingConfig()
    result = {"config": {"model": cfg.model, "smoother": cfg.smoother, "chunks_per_scan": cfg.chunks_per_scan,
                         "cpu_affinity": sorted(os.sched_getaffinity(0))}}
    for name in [n for n in args.scenarios.split(",") if n]:
        sim = simulate(load_scenario(f"config/scenarios/{name}.yaml"))
        result[name], _ = run(sim, f"{name}.yaml", cfg, strip_addresses=args.strip_addresses)
        del sim
    if args.only_scenarios:
        result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        json.dump(result, sys.stdout, indent=1)
        print()
        return
    base = load_scenario("config/scenarios/default.yaml")
    sim = simulate(base, seed=1)
    result["default"], data = run(sim, "default.yaml", cfg)
    result["baseline_filterpy_ekf_rts"] = filterpy_baseline(sim, data, cfg)
    del data
    dense = copy.deepcopy(base)
    dense.traffic.synthetic.n_aircraft *= 10
    dense.duration_s = args.dense_duration
    sim = simulate(dense, seed=1)
    result["dense_10x"], _ = run(sim, f"default.yaml x10 aircraft, {args.dense_duration:.0f} s", cfg)
    result["cost_per_plot_ratio_dense_over_default"] = (result["default"]["plots_per_s"]
                                                        / result["dense_10x"]["plots_per_s"])
    b = result["baseline_filterpy_ekf_rts"]["plots_per_s"]
    result["speedup_over_filterpy"] = {"default": result["default"]["plots_per_s"] / b,
                                       "dense_10x": result["dense_10x"]["plots_per_s"] / b}
    if not args.no_paris:
        sim = simulate(load_scenario("config/scenarios/paris-adsb.yaml"), seed=1)
        result["paris_adsb"], _ = run(sim, "paris-adsb.yaml", cfg)
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    json.dump(result, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
