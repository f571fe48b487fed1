"""A radar's clock against its own antenna: clock jumps detected, rejected and resynced.

A rotating antenna sees a target when its beam crosses the target's azimuth, so a plot's
time t and azimuth az satisfy

    t - az T / (2 pi) = phi  (mod T)                   T: the scan period

with a phase phi that is constant up to the azimuth noise (a millisecond or so) and a slow
drift of the rotation rate. A time-stamping fault that shifts the radar's clock by J
seconds shifts phi by J mod T, whatever the traffic and whatever the other radars do, at
any replay rate. ``ClockCheck`` tracks phi per radar (learnt from its first plots, then
followed by an exponential average) and, for each batch:

* first plot's phase within ``tolerance_s`` of phi: the batch goes on (times corrected by
  the radar's current correction, 0 until a resync);
* otherwise the batch is a jump candidate: its plots are rejected (counted as
  ``clock_jump``) until ``confirm_batches`` batches in a row agree on the new phase; then
  the clock is *resynced*: the jump J is the phase step, unwrapped by whole scans so that
  the corrected time is nearest the network's time (the newest plot of the other radars),
  and from then on J is subtracted from the radar's times (``correction_s``), so that the
  tracks and the estimates continue on the old time base. A jump back is another jump.

Jumps smaller than ``tolerance_s`` (default 0.5 s) are time-offset changes, left to the
estimator and the change detector; a jump of a whole number of scans leaves the phase alone
(it looks like missed scans) and is not caught here. A radar whose plots do not follow the
rotation (phase spread above ``max_spread_s`` over its first plots, e.g. times of the sector
rather than of the plot) is not checked.
"""
from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


class _Radar:
    __slots__ = ("period", "phase", "learn", "enabled", "correction", "cand", "cand_n", "resyncs",
                 "rejected")

    def __init__(self, period):
        self.period = float(period)
        self.phase = None
        self.learn = []              # phases of the first plots
        self.enabled = True
        self.correction = 0.0
        self.cand = None             # phase offset of the jump candidate
        self.cand_n = 0
        self.resyncs = 0
        self.rejected = 0


class ClockCheck:
    def __init__(self, scan_periods, tolerance_s: float = 0.5, confirm_batches: int = 3,
                 learn_plots: int = 40, max_spread_s: float | None = None, follow: float = 0.05):
        self.radars = [_Radar(p) for p in scan_periods]
        self.tolerance_s = float(tolerance_s)
        self.confirm_batches = int(confirm_batches)
        self.learn_plots = int(learn_plots)
        self.max_spread_s = max_spread_s
        self.follow = float(follow)
        self.events: list[tuple] = []      # (radar index, jump J in s, first corrected time)

    @staticmethod
    def _wrap(x, period):
        return (x + 0.5 * period) % period - 0.5 * period

    def check(self, i: int, time_s: np.ndarray, azimuth_rad: np.ndarray, network=None):
        """One batch of radar ``i``: returns (times to use, or None to reject the batch,
        jump J if this batch resynced the clock else 0). ``network()``: the newest plot time
        of the other radars (for unwrapping a jump by whole scans; called only then)."""
        r = self.radars[i]
        n = len(time_s)
        if n == 0 or not r.enabled:
            return (time_s if r.correction == 0.0 else time_s - r.correction), 0.0
        T = r.period
        t0, a0 = float(time_s[0]), float(azimuth_rad[0])
        if not (math.isfinite(t0) and math.isfinite(a0)):
            return (time_s if r.correction == 0.0 else time_s - r.correction), 0.0
        corr = r.correction
        if r.phase is None:
            ph = np.mod(np.asarray(time_s, float) - corr - np.asarray(azimuth_rad, float) * T / TWO_PI, T)
            r.learn.extend(ph[np.isfinite(ph)].tolist())
            if len(r.learn) >= self.learn_plots:
                ph = np.asarray(r.learn)
                ref = math.atan2(np.mean(np.sin(ph * TWO_PI / T)), np.mean(np.cos(ph * TWO_PI / T))) * T / TWO_PI
                dev = np.abs(self._wrap(ph - ref, T))
                spread = float(np.median(dev))
                limit = self.max_spread_s if self.max_spread_s is not None else 0.1 * self.tolerance_s
                r.learn = []
                if spread > limit:
                    r.enabled = False
                else:
                    r.phase = ref % T
            return (time_s if corr == 0.0 else time_s - corr), 0.0
        dev = self._wrap(t0 - corr - a0 * T / TWO_PI - r.phase, T)
        if abs(dev) <= self.tolerance_s:
            r.phase = (r.phase + self.follow * dev) % T
            r.cand, r.cand_n = None, 0
            return (time_s if corr == 0.0 else time_s - corr), 0.0
        # a jump candidate: the batch's own phase (median over its plots)
        devs = self._wrap(np.asarray(time_s, float) - corr - np.asarray(azimuth_rad, float) * T / TWO_PI
                          - r.phase, T)
        d = float(np.median(devs[np.isfinite(devs)])) if np.isfinite(devs).any() else dev
        if r.cand is not None and abs(self._wrap(d - r.cand, T)) <= self.tolerance_s:
            r.cand_n += 1
            r.cand += (self._wrap(d - r.cand, T)) / r.cand_n      # mean over the candidate batches
        else:
            r.cand, r.cand_n = d, 1
        if r.cand_n < self.confirm_batches:
            r.rejected += n
            return None, 0.0
        # resync: J = d + k T, k from the network's time (else the smallest jump)
        k = 0
        network_s = network() if network is not None else -math.inf
        if math.isfinite(network_s):
            k = round((t0 - corr - d - network_s) / T)
        jump = d + k * T
        r.correction = corr + jump
        r.cand, r.cand_n = None, 0
        r.resyncs += 1
        self.events.append((i, jump, t0 - r.correction))
        return time_s - r.correction, jump

    def correction_s(self, i: int) -> float:
        return self.radars[i].correction

    def rejected(self, i: int) -> int:
        return self.radars[i].rejected

    def resyncs(self, i: int) -> int:
        return self.radars[i].resyncs
