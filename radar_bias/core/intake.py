"""Message-level checks of incoming plot batches, before the per-plot checks of the chain.

A live stream can carry faults that no single plot shows: a batch whose arrays have
unequal lengths, a batch for a radar nobody announced, the same batch twice, plots older
than what the radar already sent (time going backwards), or a radar that falls silent.
``PlotIntake.accept`` turns one batch (a dict of PlotBatch columns) into a ``PlotTable`` of
the plots that may go on, and counts every rejected plot by reason, so that one bad plot
never costs the good plots of its batch:

* ``unequal_lengths``: the batch's arrays disagree in length. Which plots are whole cannot
  be known, so the whole batch is rejected (counted in plots: the longest array).
* ``unknown_radar``: the radar id is not one of the sites (the batch is rejected).
* ``duplicate_batch``: the batch is byte-for-byte one of the radar's last ``history``
  batches (time and range columns compared through a hash).
* ``time_backwards``: plots reported earlier than the newest plot already accepted from the
  same radar minus ``backwards_tolerance_s`` (the chain needs each radar in time order);
  the later plots of the batch are kept. Within a batch, plots are stably sorted by time
  (counted as ``unsorted_batches``, not as rejections: no plot is lost).

Per-plot checks (NaN, negative range, azimuth outside [0, 2 pi), ...) are
``model.validate_plots``, which the chain applies; this module leaves them alone.
``silent_radars()`` lists the radars whose newest plot lags the newest plot of the others
by more than ``silence_scans`` scan periods (for diagnostics; the chain's
``max_latency_s`` keeps the other radars going meanwhile).
"""
from __future__ import annotations

import hashlib
from collections import deque

import numpy as np

from radar_bias.core.model import PlotTable

BATCH_COLUMNS = ("time_s", "range_m", "azimuth_rad", "altitude_m", "target_address", "track_number")
INTAKE_REASONS = ("unequal_lengths", "unknown_radar", "duplicate_batch", "time_backwards")


class PlotIntake:
    """Per-radar state of the message-level checks (module docstring)."""

    def __init__(self, sites, history: int = 16, backwards_tolerance_s: float = 0.0,
                 silence_scans: float = 3.0):
        self.sites = list(sites)
        self.index = {s.radar_id: i for i, s in enumerate(self.sites)}
        self.history = [deque(maxlen=history) for _ in self.sites]
        self.newest = np.full(len(self.sites), -np.inf)
        self.last_heard = np.full(len(self.sites), np.nan)   # caller's clock (e.g. wall time)
        self.backwards_tolerance_s = float(backwards_tolerance_s)
        self.silence_scans = float(silence_scans)
        self.counts = dict.fromkeys(INTAKE_REASONS, 0)
        self.unsorted_batches = 0
        self.batches = np.zeros(len(self.sites), np.int64)
        self.plots = np.zeros(len(self.sites), np.int64)

    def _reject(self, reason, n):
        self.counts[reason] += int(n)
        return PlotTable.empty()

    def accept(self, radar_id: str, columns: dict, now: float | None = None) -> PlotTable:
        """Good plots of one batch as a PlotTable (radar = site index); counts the rest."""
        lengths = {len(columns[c]) for c in BATCH_COLUMNS}
        if len(lengths) != 1:
            return self._reject("unequal_lengths", max(lengths))
        n = lengths.pop()
        i = self.index.get(radar_id)
        if i is None:
            return self._reject("unknown_radar", n)
        if now is not None:
            self.last_heard[i] = now
        self.batches[i] += 1
        if n == 0:
            return PlotTable.empty()
        t = np.asarray(columns["time_s"], dtype=np.float64)
        digest = hashlib.blake2b(t.tobytes() + np.asarray(columns["range_m"], np.float64).tobytes(),
                                 digest_size=16).digest()
        if digest in self.history[i]:
            return self._reject("duplicate_batch", n)
        self.history[i].append(digest)
        cols = {c: np.asarray(columns[c]) for c in BATCH_COLUMNS}
        finite = np.isfinite(t)
        if np.any(np.diff(t[finite]) < 0):
            # NaN times sort last; the chain rejects them per plot
            order = np.argsort(np.where(finite, t, np.inf), kind="stable")
            cols = {c: v[order] for c, v in cols.items()}
            t = cols["time_s"]
            self.unsorted_batches += 1
        back = np.isfinite(t) & (t < self.newest[i] - self.backwards_tolerance_s)
        if back.any():
            self.counts["time_backwards"] += int(back.sum())
            cols = {c: v[~back] for c, v in cols.items()}
            t = cols["time_s"]
        fin = t[np.isfinite(t)]
        if len(fin):
            self.newest[i] = max(self.newest[i], float(fin.max()))
        self.plots[i] += len(t)
        return PlotTable.from_arrays(radar=i, **cols)

    def silent_radars(self) -> list[str]:
        """Radars heard before whose newest plot is more than ``silence_scans`` of their scan
        periods older than the newest plot of any radar (data time, so the test works at
        any replay rate)."""
        period = np.array([s.scan_period_s for s in self.sites])
        heard = np.isfinite(self.newest)
        if not heard.any():
            return []
        lag = np.max(self.newest[heard]) - self.newest
        silent = heard & (lag > self.silence_scans * period)
        return [self.sites[i].radar_id for i in np.flatnonzero(silent)]

    def never_heard(self) -> list[str]:
        return [self.sites[i].radar_id for i in np.flatnonzero(~np.isfinite(self.last_heard))]
