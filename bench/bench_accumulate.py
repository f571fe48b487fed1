"""Whole-stream accumulation (estimators/live/accumulate.py) against the batch parametric fit.

Tracks a bag offline (``tracking.chain.track_plots``, the labels ``radar-bias estimate``
uses), then feeds the tracked plots to a ``StreamAccumulator`` in time order, ``--piece-s``
of data per period (as the estimator node gets them from the tracker), one ``step`` per
period, and ``finish`` at the end. Reports:

* ``max_diff_over_sigma``: max over radars and parameters of |accumulated - batch| / sigma
  (sigma: the batch fit's own standard deviation) -- the target is <= 0.3;
* the per-period cost along the stream: seconds and aircraft fitted per step, and rows
  held, in each tenth of the stream (flat = independent of the stream's length);
* the same for the sliding window the node used before (``--window-s``): the final
  estimate of the last window only, against the batch fit (the baseline).

Usage: scripts/run python bench/bench_accumulate.py BAG [--piece-s 300] [--window-s 3600]
Prints one JSON document.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def rows_of(tracked, sel):
    p = tracked.plots.select(sel)
    n = len(p)
    z = np.zeros(n)
    lab = tracked.aircraft_id[sel].astype(np.int64)
    return {"time_s": p.time_s, "range_m": p.range_m, "azimuth_rad": p.azimuth_rad,
            "altitude_m": p.altitude_m, "target_address": p.target_address,
            "track_number": p.track_number, "track_id": lab, "aircraft_id": lab,
            "east_m": z, "north_m": z, "up_m": z, "east_mps": z, "north_mps": z, "up_mps": z,
            "position_covariance": np.zeros(6 * n), "smoothed_range_m": z,
            "smoothed_azimuth_rad": z, "smoothed_altitude_m": z}, p.radar


def diff_over_sigma(a_biases, b_biases):
    worst, rows = 0.0, {}
    for a, b in zip(a_biases, b_biases):
        sig = np.sqrt(np.maximum(np.diag(np.asarray(b.covariance).reshape(4, 4)), 0.0))
        ok = sig > 0
        z = np.abs(a.vector() - b.vector())[ok] / sig[ok]
        rows[b.radar_id] = [float(v) for v in z]
        if b.valid and a.valid and z.size:
            worst = max(worst, float(z.max()))
    return worst, rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("--piece-s", type=float, default=300.0)
    ap.add_argument("--window-s", type=float, default=3600.0)
    a = ap.parse_args()
    from radar_bias.estimators import EstimatorInput, make_estimator
    from radar_bias.estimators.live.accumulate import StreamAccumulator
    from radar_bias.sim.scenario_bag import read_scenario_bag
    from radar_bias.tracking.chain import track_plots

    t0 = time.perf_counter()
    bag = read_scenario_bag(a.bag)
    tracked = track_plots(bag.sites, bag.plots)
    t_track = time.perf_counter() - t0
    est = make_estimator("parametric")
    t0 = time.perf_counter()
    batch = est.estimate(EstimatorInput(bag.sites, tracked.plots, tracked.aircraft_id, frame=tracked.frame))
    t_batch = time.perf_counter() - t0

    ok = tracked.aircraft_id >= 0
    t = tracked.plots.time_s
    order = np.flatnonzero(ok)[np.argsort(t[ok], kind="stable")]
    ids = [s.radar_id for s in bag.sites]
    acc = StreamAccumulator(bag.sites, tracked.frame, est)
    steps = []
    t_start, t_end = float(t[order].min()), float(t[order].max())
    bounds = np.arange(t_start, t_end + a.piece_s, a.piece_s)
    cut = np.searchsorted(t[order], bounds)
    for k in range(len(bounds) - 1):
        sel = order[cut[k]:cut[k + 1]]
        if sel.size == 0:
            continue
        cols, radar = rows_of(tracked, sel)
        acc.add(ids, radar, cols)
        f0, c0 = acc.fits, time.perf_counter()
        acc.step()
        steps.append((bounds[k + 1] - t_start, time.perf_counter() - c0, acc.fits - f0, acc.held_rows()))
    c0 = time.perf_counter()
    live = acc.finish()
    t_finish = time.perf_counter() - c0
    worst, rows = diff_over_sigma(live.biases, batch.biases)

    # the sliding window's final estimate (the node's behaviour before): last window_s only
    last = ok & (t >= t_end - a.window_s)
    win = est.estimate(EstimatorInput(bag.sites, tracked.plots.select(last), tracked.aircraft_id[last],
                                      frame=tracked.frame))
    worst_win, _ = diff_over_sigma(win.biases, batch.biases)

    s = np.array(steps)
    tenths = np.array_split(np.arange(len(s)), 10)
    profile = [{"data_s_end": float(s[i[-1], 0]), "step_s_mean": float(s[i, 1].mean()),
                "fits_per_step": float(s[i, 2].mean()), "held_rows_max": int(s[i, 3].max())}
               for i in tenths if len(i)]
    print(json.dumps({
        "bag": a.bag, "plots": int(len(bag.plots)), "hours": (t_end - t_start) / 3600.0,
        "track_s": t_track, "batch_fit_s": t_batch, "accumulate_finish_s": t_finish,
        "steps": len(steps), "piece_s": a.piece_s,
        "accumulated_aircraft": acc.closed, "rejected_aircraft": acc.rejected,
        "max_diff_over_sigma": worst, "diff_over_sigma": rows,
        "sliding_window_max_diff_over_sigma": worst_win, "window_s": a.window_s,
        "per_period": profile}, indent=1))


if __name__ == "__main__":
    main()
