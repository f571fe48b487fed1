"""The data the change detector needs from the live stream (estimator node; pure numpy).

``BlockWindows`` takes every smoothed row the estimator takes and keeps

* the rows of the last few blocks (``block_s`` of data time each, on a fixed grid of data
  time, so that the blocks do not depend on the replay rate or on restarts): a block is
  *due* once the newest row is past its end by the settle time, the larger of ``settle_s``
  and 1.25 times the lateness of the rows seen so far (how far behind the newest row a
  message's oldest row came: the tracker publishes a row tens of seconds after its plot in
  real time, but up to its ``step_data_s`` + ``lag_s`` later in a fast replay), and
  ``block_input(t0, t1)`` is the EstimatorInput of its rows alone: the block estimates of
  monitoring/change.py are made of disjoint data; at the end of the stream every block
  with data is due (the last one partial);
* after a confirmed change of a radar's bias at data time t_c (``start_after_change``), the
  rows of every radar since t_c (at most ``post_window_s``): the estimate of that radar
  then comes from ``after_change_input(radar)``, since the accumulated or windowed estimate
  mixes the old bias with the new one.

Rows are those of ``EstimateWindow`` (estimators/live/window.py), with its aircraft map.
"""
from __future__ import annotations

import math

import numpy as np

from radar_bias.estimators.live.window import EstimateWindow


class BlockWindows:
    def __init__(self, sites, frame, block_s: float = 180.0, settle_s: float = 90.0,
                 post_window_s: float = 3600.0):
        self.sites, self.frame = sites, frame
        self.block_s, self.settle_s, self.post_window_s = float(block_s), float(settle_s), float(post_window_s)
        self.recent = EstimateWindow(sites, frame, window_s=self._recent_s())
        self.after: dict[str, tuple] = {}         # radar -> (t_c, EstimateWindow)
        self.next_block = None                    # start of the next block to estimate
        self.newest = -math.inf
        self.lateness_s = 0.0                     # how far behind the newest row rows came

    def _recent_s(self) -> float:
        return 4 * self.block_s + max(self.settle_s, 1.25 * getattr(self, "lateness_s", 0.0))

    def configure(self, block_s: float, settle_s: float, post_window_s: float) -> None:
        if block_s != self.block_s:
            self.next_block = None               # a new grid from the next rows on
        self.block_s, self.settle_s, self.post_window_s = float(block_s), float(settle_s), float(post_window_s)
        self.recent.window_s = self._recent_s()
        for _, w in self.after.values():
            w.window_s = self.post_window_s

    def add(self, radar_ids, radar_index, columns: dict) -> None:
        t = np.asarray(columns["time_s"], float)
        if len(t) and np.isfinite(self.newest) and np.isfinite(t).any():
            late = self.newest - float(np.nanmin(t))
            if late > self.lateness_s:
                self.lateness_s = late
                self.recent.window_s = self._recent_s()   # the recent rows must outlast the settle
        kept = self.recent.add(radar_ids, radar_index, columns)
        for _, w in self.after.values():
            w.add(radar_ids, radar_index, columns)
        if kept:
            self.newest = self.recent.newest
            if self.next_block is None:
                t = np.asarray(columns["time_s"], float)
                first = float(np.nanmin(t)) if np.isfinite(t).any() else self.newest
                self.next_block = math.floor(first / self.block_s) * self.block_s

    def update_aircraft(self, tracks, labels) -> None:
        self.recent.aircraft.update(tracks, labels)
        for _, w in self.after.values():
            w.aircraft.update(tracks, labels)

    def due(self, final: bool = False) -> list[tuple]:
        """[(t0, t1)] of the blocks ready to estimate (all complete ones when ``final``);
        each is returned once."""
        out = []
        if self.next_block is None:
            return out
        settle = max(self.settle_s, 1.25 * self.lateness_s)
        while True:
            t0, t1 = self.next_block, self.next_block + self.block_s
            if not (self.newest >= t1 + settle or (final and self.newest > t0)):
                return out
            out.append((t0, t1))
            self.next_block = t1

    def block_input(self, t0: float, t1: float):
        """EstimatorInput of the rows with t0 <= time < t1 (None if there are none)."""
        self.recent._consolidate()
        rows = self.recent.rows
        if rows is None:
            return None
        sel = (rows["time_s"] >= t0) & (rows["time_s"] < t1)
        if not sel.any():
            return None
        return self.recent.estimator_input(select=sel)

    def start_after_change(self, radar_id: str, change_time_s: float) -> int:
        """Keep every radar's rows from ``change_time_s`` on, for ``radar_id``'s estimate;
        returns the rows it starts with (those of the recent blocks)."""
        w = EstimateWindow(self.sites, self.frame, window_s=self.post_window_s)
        w.aircraft.update(self.recent.aircraft.tracks, self.recent.aircraft.labels)
        self.recent._consolidate()
        rows = self.recent.rows
        n = 0
        if rows is not None:
            sel = rows["time_s"] >= change_time_s
            if sel.any():
                part = {c: v[sel] for c, v in rows.items() if c != "radar"}
                ids = [s.radar_id for s in self.sites]
                w.add(ids, rows["radar"][sel].astype(np.int64), part)
                n = int(sel.sum())
        self.after[radar_id] = (float(change_time_s), w)
        return n

    def after_change_input(self, radar_id: str):
        t_c, w = self.after[radar_id]
        return w.estimator_input() if len(w) else None
