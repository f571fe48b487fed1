"""Consistency of smoothed tracks per radar against the simulator's truth, primary radars
included: per radar, the normalised error e' P^-1 e of every smoothed row (e = smoothed -
truth seen with the radar's bias at the true height; chi-square(3) if consistent: mean 3,
P(> 16) = 0.1%), the horizontal error, and the smoothed row's distance from its own plot
in plot sigmas (a diverged smoother is thousands of sigmas off).

Two smoothing inputs: the tracking chain (addresses stripped) and the nonparametric
estimator's own (truth association, one track per aircraft and radar, gaps up to 60 s,
through the cone of silence: where the old smoother diverged). Baseline in the same run:
the same smoother with no altitudes borrowed from other radars (primary heights from the
pinned prior only).

Usage: PYTHONPATH=. python bench/bench_primary_smoothing.py [--scenario config/scenarios/paris-adsb.yaml] [--seed 0]
Prints one JSON document.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import radar_bias.tracking.smoothing as smoothing
from radar_bias.tracking.chain import TrackingChain, TrackingConfig
from radar_bias.model.geodesy import ecef_to_geodetic, wrap_angle
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate


def reference_enu(sim, frame, radar, true_ecef):
    """Truth seen from each row's radar with its bias applied, at the true height."""
    ref = np.full((len(radar), 3), np.nan)
    ok = np.all(np.isfinite(true_ecef), axis=1)
    for k, site in enumerate(sim.sites):
        m = (radar == k) & ok
        geo = site.geometry()
        r, az, _ = geo.ecef_to_polar(true_ecef[m])
        _, _, h = ecef_to_geodetic(true_ecef[m])
        rb, azb, _ = sim.true_biases[k].apply(r, az, np.zeros(len(r)))
        ref[m] = frame.ecef_to_enu(geo.plot_to_ecef(rb, azb, h))
    return ref


def score(sim, sm, plots, true_ecef):
    ref = reference_enu(sim, sm.frame, sm.radar, true_ecef)
    e = sm.enu - ref
    ok = np.all(np.isfinite(e), axis=1)
    out = {}
    for k, site in enumerate(sim.sites):
        m = (sm.radar == k) & ok
        if not m.any():
            continue
        nees = np.einsum("ni,nij,nj->n", e[m], np.linalg.inv(sm.cov[m]), e[m])
        horiz = np.hypot(e[m, 0], e[m, 1])
        rows = sm.plot_index[m]
        own = np.maximum(np.abs(sm.range_m[m] - plots.range_m[rows]) / site.range_sigma_m,
                         np.abs(wrap_angle(sm.azimuth_rad[m] - plots.azimuth_rad[rows])) / site.azimuth_sigma_rad)
        pct = lambda x, q: float(np.percentile(x, q))
        out[site.radar_id] = {
            "rows": int(m.sum()), "primary": not site.reports_altitude,
            "nees_mean": float(nees.mean()), "nees_median": float(np.median(nees)),
            "nees_p99": pct(nees, 99), "nees_max": float(nees.max()), "nees_frac_above_16": float(np.mean(nees > 16)),
            "horizontal_error_m": {"p50": pct(horiz, 50), "p99": pct(horiz, 99), "max": float(horiz.max())},
            "own_plot_residual_sigma": {"p99": pct(own, 99), "max": float(own.max()), "rows_above_6": int(np.sum(own > 6))}}
    return out


def chain_input(sim, cfg):
    plots = sim.plots.with_columns(target_address=np.zeros(len(sim.plots), np.uint32),
                                   track_number=np.arange(len(sim.plots), dtype=np.uint32))
    cfg = TrackingConfig(**{**cfg.__dict__, "window_s": float(sim.end_time_s - sim.start_time_s) + 60.0})
    chain = TrackingChain(sim.sites, cfg)
    chain.add(plots.select(np.lexsort((plots.time_s, plots.radar))))
    data = chain.result()
    return data, sim.true_ecef[data.plots.track_number]


def estimator_input(sim):
    from radar_bias.tracking.chain import TrackedData
    from radar_bias.estimators.base import segment_tracks
    m = len(sim.sites)
    air = sim.plots.truth_id.astype(np.int64)
    key = np.where(air >= 0, air * m + sim.plots.radar, -1)
    data = TrackedData(sim.sites, sim.plots, segment_tracks(key, sim.plots.time_s, 60.0), air, sim.frame)
    return data, sim.true_ecef


def no_borrowing(data, config):
    return np.asarray(data.plots.altitude_m, float), np.full(len(data.plots), float(config.altitude_sigma_m))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="config/scenarios/paris-adsb.yaml")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    sim = simulate(load_scenario(args.scenario), seed=args.seed)
    cfg = TrackingConfig()
    result = {"scenario": args.scenario, "seed": args.seed}
    borrow = smoothing.borrowed_altitude
    for name, (data, true_ecef) in (("chain", chain_input(sim, cfg)), ("estimator_tracks", estimator_input(sim))):
        for variant, fn in (("borrowed_altitude", borrow), ("baseline_no_borrowing", no_borrowing)):
            smoothing.borrowed_altitude = fn
            c0 = time.process_time()
            sm = smoothing.smooth_tracks(data, cfg)
            cpu = time.process_time() - c0
            result[f"{name}/{variant}"] = {"smoothing_cpu_s": cpu, "rows": len(sm),
                                           "radars": score(sim, sm, data.plots, true_ecef[sm.plot_index])}
    smoothing.borrowed_altitude = borrow
    json.dump(result, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
