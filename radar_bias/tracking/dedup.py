"""Rows a consumer already holds, by (track id, time): for a stream that may deliver a row
twice (a restarted tracker smooths again what its predecessor published).

``RecentRows.fresh(track_id, time_s)`` returns the mask of the rows not seen before (a row
repeated inside one call counts once) and remembers them; ``add`` only remembers (for a
stream that cannot repeat itself yet, at a fraction of the cost); it remembers about the last
``max_rows`` (the oldest are forgotten first). A row's key is a 64-bit mix of its track id
and its time in microseconds (two different rows share a key with probability ~n^2 / 2^65,
below 1e-8 for a million rows); the keys are kept as a sorted array plus a small unsorted
tail merged into it now and then, so that a lookup is a binary search, not a Python set.
"""
from __future__ import annotations

import numpy as np

_MIX = np.uint64(0x9E3779B97F4A7C15)


def row_keys(track_id, time_s) -> np.ndarray:
    t_us = np.round(np.asarray(time_s, float) * 1e6).astype(np.int64).view(np.uint64)
    tid = np.asarray(track_id, np.int64).view(np.uint64)
    with np.errstate(over="ignore"):
        return (tid * _MIX) ^ t_us ^ (tid >> np.uint64(29))


class RecentRows:
    def __init__(self, max_rows: int = 1_000_000, tail_rows: int = 50_000):
        self.max_rows, self.tail_rows = int(max_rows), int(tail_rows)
        self._sorted = np.zeros(0, np.uint64)
        self._order = np.zeros(0, np.int64)       # insertion number of each sorted key
        self._tail = np.zeros(0, np.uint64)
        self._inserted = 0
        self.duplicates = 0

    def _known(self, keys) -> np.ndarray:
        known = np.zeros(len(keys), bool)
        if len(self._sorted):
            j = np.clip(np.searchsorted(self._sorted, keys), 0, len(self._sorted) - 1)
            known |= self._sorted[j] == keys
        if len(self._tail):
            known |= np.isin(keys, self._tail)
        return known

    def fresh(self, track_id, time_s) -> np.ndarray:
        keys = row_keys(track_id, time_s)
        if not len(keys):
            return np.zeros(0, bool)
        new = ~self._known(keys)
        _, first = np.unique(keys, return_index=True)      # a key twice in the call: its first
        once = np.zeros(len(keys), bool)
        once[first] = True
        new &= once
        self.duplicates += int(len(keys) - new.sum())
        if new.any():
            self._tail = np.concatenate([self._tail, keys[new]])
            if len(self._tail) > self.tail_rows:
                self._merge()
        return new

    def add(self, track_id, time_s) -> None:
        if len(track_id):
            self._tail = np.concatenate([self._tail, row_keys(track_id, time_s)])
            if len(self._tail) > self.tail_rows:
                self._merge()

    def _merge(self):
        n = len(self._tail)
        order = np.concatenate([self._order, self._inserted + np.arange(n)])
        keys = np.concatenate([self._sorted, self._tail])
        self._inserted += n
        if len(keys) > self.max_rows:                       # forget the oldest
            keep = order >= self._inserted - self.max_rows
            keys, order = keys[keep], order[keep]
        idx = np.argsort(keys, kind="stable")
        self._sorted, self._order = keys[idx], order[idx]
        self._tail = np.zeros(0, np.uint64)

    def __len__(self):
        return len(self._sorted) + len(self._tail)
