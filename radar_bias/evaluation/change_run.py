"""The change detector over a whole bag, offline: what the estimator node's monitoring does
live (estimators/live/blocks.py, monitoring/change.py), on the offline tracking chain.

``block_estimates(sites, tracked, method)``: the method on the plots of each ``block_s`` of
data time alone (the live node's fixed grid of data time). ``detect(blocks, config)``: the
per-radar detectors fed in order; returns the events. Used by bench/bench_monitoring.py
(detection delay of a step, false alarms over seeds without one) and its test.
"""
from __future__ import annotations

import math

import numpy as np

from radar_bias.monitoring.change import ChangeConfig
from radar_bias.monitoring.monitor import NetworkMonitor


def block_estimates(sites, tracked, method: str = "parametric", est_params: dict | None = None,
                    block_s: float = 180.0):
    """[(t0, t1, [RadarBias])] of every complete block of ``tracked`` (a TrackedData)."""
    from radar_bias.estimators import EstimatorInput
    from radar_bias.evaluation.evaluation import make_method
    estimator = make_method(method, est_params)
    t = tracked.plots.time_s
    ok = (tracked.aircraft_id >= 0) & np.isfinite(t)
    t_lo, t_hi = float(t[ok].min()), float(t[ok].max())
    k0 = math.floor(t_lo / block_s)
    out = []
    for k in range(k0, math.floor(t_hi / block_s)):
        t0, t1 = k * block_s, (k + 1) * block_s
        sel = ok & (t >= t0) & (t < t1)
        if sel.sum() < 50:
            continue
        data = EstimatorInput(sites, tracked.plots.select(sel), tracked.aircraft_id[sel], frame=tracked.frame)
        out.append((t0, t1, estimator.estimate(data).biases))
    return out


def detect(blocks, config: ChangeConfig | None = None):
    """(NetworkMonitor, [ChangeEvent]) after feeding the blocks in order."""
    mon = NetworkMonitor(change=config or ChangeConfig())
    events = []
    for t0, t1, biases in blocks:
        events += mon.add_block(biases, t0, t1)
    return mon, events


def block_z(blocks, config: ChangeConfig | None = None) -> dict:
    """{radar: (n_tested_blocks, 4) raw normalised differences z} (before the learnt scale;
    NaN where a parameter was not tested): the detector's input, N(0, 1) when the block
    covariances are honest and nothing changes."""
    mon, _ = detect(blocks, config)
    return {r: np.array(d.z_history) if d.z_history else np.zeros((0, 4)) for r, d in mon.detectors.items()}
