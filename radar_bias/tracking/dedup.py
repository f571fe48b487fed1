"""Rows a consumer already holds, by (track id, time) or (``plot_ids``, time): for a stream
that may deliver a row twice (a restarted tracker smooths again what its predecessor
published, perhaps under other track ids).

``RecentRows.fresh(track_id, time_s)`` returns the mask of the rows not seen before (a row
repeated inside one call counts once) and remembers them; ``add`` only remembers (for a
stream that cannot repeat itself yet, at a fraction of the cost); it remembers about the last
``max_rows`` (the oldest are forgotten first). A row's key is a 64-bit mix of its track id
and its time in microseconds (two different rows share a key with probability ~n^2 / 2^65,
below 1e-8 for a million rows); the keys are kept as a sorted array plus a small unsorted
tail merged into it now and then, so that a lookup is a binary search, not a Python set.

``RetrackedPlots``: the labelled plots of a restarted association (tracker side). A
restarted association rebuilds its tracks from the plot streams' re-sent window, so it
labels again, under new track ids, plots its predecessor had already sent. Per radar, the
plots of a newer association process at or before the newest plot time received from the
earlier ones are those (an association publishes each radar's plots in time order): they
are dropped, and matched (radar, time, range) with the plots the consumer still holds, so
that each new track id that took the plots of an old track continues it under the old id
(one to one, by the most plots in common), and each new aircraft label that groups old
tracks takes their old label (``rename_map``). A restart then neither repeats plots nor
splits the tracks and aircraft that run across it. The tracker publishes the renames (new ids -> old
ids, /tracks/renames) so that the estimator reads the association's maps in the same ids
(``rename_aircraft_map``).

The renames outlive the tracker: the node writes ``state(known_label)`` (the association
process they belong to, new ids, old ids and the aircraft label each old id had) to a
small JSON file atomically (``io.atomic.write_json``), and ``load(path)`` gives a
restarted tracker back a ``RetrackedPlots`` that goes on renaming that process's ids, plus
the (old id, label) pairs to seed its aircraft map with. The restarted tracker holds no plot, so nothing is ``covered``: the
association's re-sent stream (its own ids, including the plots it had labelled again) is
taken whole and renamed, and the rows come out in the ids its predecessor published.
Without the file a tracker restarted after an association restart would publish the new
ids, and each aircraft tracked across both restarts would reach the estimator as two.
"""
from __future__ import annotations

import json

import numpy as np

_MIX = np.uint64(0x9E3779B97F4A7C15)


def row_keys(track_id, time_s) -> np.ndarray:
    t_us = np.round(np.asarray(time_s, float) * 1e6).astype(np.int64).view(np.uint64)
    tid = np.asarray(track_id, np.int64).view(np.uint64)
    with np.errstate(over="ignore"):
        return (tid * _MIX) ^ t_us ^ (tid >> np.uint64(29))


def plot_ids(radar, range_m) -> np.ndarray:
    """An int64 per plot from its radar and its range's exact bits: with the plot's time, as
    ``RecentRows``' (id, time), it names a plot whatever track carries it (a restarted
    tracker may carry a plot under another track id than its predecessor did)."""
    bits = np.ascontiguousarray(range_m, dtype=np.float64).view(np.int64)
    return bits ^ (np.asarray(radar, np.int64) << 52)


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


class RetrackedPlots:
    """Drops and relabels a restarted association's repeated plots (module docstring)."""

    def __init__(self, n_radars: int):
        self.incarnation = None
        self.newest = np.full(n_radars, -np.inf)     # newest plot time per radar, every process
        self.covered = np.full(n_radars, -np.inf)    # ... of the processes before the current one
        self._pairs = np.zeros((0, 2), np.int64)     # (new id, old id) per matched plot
        self.new_ids = np.zeros(0, np.int64)         # sorted; old_ids[i] continues new_ids[i]
        self.old_ids = np.zeros(0, np.int64)
        self.continues = False                       # the current process's ids continue older ones
        self.dropped = 0

    def take(self, incarnation: int, radar, time_s, range_m, track_id, held=None):
        """(mask of the plots to keep, their track ids renamed, whether the renames grew) for
        one message of association process ``incarnation``; ``held()`` -> (radar, time_s,
        range_m, track_id) of the plots the consumer holds, asked only when some repeat."""
        radar = np.asarray(radar, np.int64)
        time_s = np.asarray(time_s, float)
        track_id = np.asarray(track_id, np.int64)
        keep = np.ones(len(time_s), bool)
        grew = False
        if self.incarnation is None or incarnation > self.incarnation:
            if self.incarnation is not None:          # a restart: what came before is covered
                self.covered = self.newest.copy()
                self._pairs = np.zeros((0, 2), np.int64)
                self.new_ids = self.old_ids = np.zeros(0, np.int64)
                self.continues = True
            self.incarnation = incarnation
        elif incarnation < self.incarnation:          # a late message of an earlier process
            self._note(radar, time_s)
            return keep, track_id, False
        if len(time_s) and np.isfinite(self.covered).any():
            keep = ~(time_s <= self.covered[radar])
            if not keep.all():
                self.dropped += int((~keep).sum())
                if held is not None:
                    grew = self._learn(radar[~keep], time_s[~keep], np.asarray(range_m, float)[~keep],
                                       track_id[~keep], held)
        self._note(radar, time_s)
        return keep, self.rename(track_id), grew

    def _note(self, radar, time_s):
        fin = np.isfinite(time_s)
        np.maximum.at(self.newest, radar[fin], time_s[fin])

    def _learn(self, radar, time_s, range_m, new_tid, held) -> bool:
        from radar_bias.tracking.shards import plot_keys
        h_radar, h_time, h_range, h_tid = held()
        if not len(h_tid):
            return False
        hk = plot_keys(h_radar, h_time, h_range)
        order = np.argsort(hk, kind="stable")
        hk = hk[order]
        k = plot_keys(radar, time_s, range_m)
        j = np.clip(np.searchsorted(hk, k), 0, len(hk) - 1)
        hit = hk[j] == k
        if not hit.any():
            return False
        old_tid = np.asarray(h_tid, np.int64)[order[j[hit]]]
        self._pairs = np.concatenate([self._pairs, np.stack([new_tid[hit], old_tid], axis=1)])
        pairs, counts = np.unique(self._pairs, axis=0, return_counts=True)
        # per new id its old id with the most plots, then per old id its new id with the most
        # (ties: the smaller id); the pairs chosen both ways are the renames
        by_new = np.lexsort((pairs[:, 1], -counts, pairs[:, 0]))
        best_old = pairs[by_new]
        first = np.r_[True, best_old[1:, 0] != best_old[:-1, 0]]
        a, cnt = best_old[first], counts[by_new][first]
        by_old = np.lexsort((a[:, 0], -cnt, a[:, 1]))
        b = a[by_old]
        first = np.r_[True, b[1:, 1] != b[:-1, 1]]
        chosen = b[first]
        order = np.argsort(chosen[:, 0])
        new_ids, old_ids = chosen[order, 0], chosen[order, 1]
        grew = not np.array_equal(new_ids, self.new_ids) or not np.array_equal(old_ids, self.old_ids)
        self.new_ids, self.old_ids = new_ids, old_ids
        return grew

    def rename(self, track_id) -> np.ndarray:
        """Track ids with every learnt new id replaced by the old one it continues."""
        return rename_ids(track_id, self.new_ids, self.old_ids)

    def rename_map(self, tracks, labels, known_label):
        """An aircraft map of the current process in the ids the consumer holds
        (``rename_aircraft_map``), once a restart was seen."""
        if not self.continues:
            return np.asarray(tracks, np.int64), np.asarray(labels, np.int64)
        return rename_aircraft_map(tracks, labels, self.new_ids, self.old_ids, self.incarnation, known_label)

    # -- the renames across a restart of the consumer (module docstring)
    def state(self, known_label) -> dict:
        """What a restarted consumer needs to go on renaming the current process's ids:
        that process, its renames and the label each old id has (``known_label(ids)``, -1
        where none)."""
        return {"association_incarnation": self.incarnation, "continues": bool(self.continues),
                "new_ids": self.new_ids.tolist(), "old_ids": self.old_ids.tolist(),
                "old_labels": np.asarray(known_label(self.old_ids), np.int64).tolist()}

    @classmethod
    def load(cls, path: str, n_radars: int):
        """(RetrackedPlots that goes on renaming the saved process's ids, (old ids, their
        labels) known to the predecessor) from a file holding a ``state()``; ValueError if ``path``
        is unreadable or inconsistent (the file is a ``state()`` written by the node with
        ``io.atomic.write_json``: tracking does no file writing). Nothing is covered: the new consumer holds no plot."""
        try:
            with open(path) as fh:
                doc = json.load(fh)
            k = doc["association_incarnation"]
            new_ids = np.asarray(doc["new_ids"], np.int64).reshape(-1)
            old_ids = np.asarray(doc["old_ids"], np.int64).reshape(-1)
            old_labels = np.asarray(doc["old_labels"], np.int64).reshape(-1)
            continues = bool(doc["continues"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"renames file {path} unreadable: {exc}") from exc
        if len(new_ids) != len(old_ids) or len(old_labels) != len(old_ids) or np.any(np.diff(new_ids) <= 0):
            raise ValueError(f"renames file {path}: inconsistent arrays")
        r = cls(n_radars)
        r.incarnation = None if k is None else int(k)
        r.new_ids, r.old_ids, r.continues = new_ids, old_ids, continues
        known = old_labels >= 0
        return r, (old_ids[known], old_labels[known])


def rename_ids(track_id, new_ids, old_ids) -> np.ndarray:
    """``track_id`` with each of ``new_ids`` (sorted) replaced by its ``old_ids`` entry."""
    track_id = np.asarray(track_id, np.int64)
    if not len(new_ids) or not len(track_id):
        return track_id
    j = np.clip(np.searchsorted(new_ids, track_id), 0, len(new_ids) - 1)
    return np.where(new_ids[j] == track_id, old_ids[j], track_id)


def rename_aircraft_map(tracks, labels, new_ids, old_ids, incarnation: int, known_label):
    """An aircraft map (tracks -> labels) of association process ``incarnation`` with its
    tracks renamed (``rename_ids``) and each label that process made replaced by the old
    label most of its renamed tracks had (``known_label(track ids)`` -> label or -1), where
    they had one. A label is one of the process's track ids, whose high bits are its
    incarnation (nodes/association.py), so a regrouping of older labels is left alone; and a
    known label of the process itself is no vote (the consumer learnt it from the process's
    earlier maps: counted, the process's new tracks would outvote the old tracks they join,
    and the aircraft would be split between its old label and the new one)."""
    tracks = rename_ids(tracks, new_ids, old_ids)
    labels = np.asarray(labels, np.int64).copy()
    if not len(tracks):
        return tracks, labels
    old = np.asarray(known_label(tracks), np.int64)
    has = (old >= 0) & ((old >> 40) != incarnation) & ((labels >> 40) == incarnation)
    if has.any():
        pairs, counts = np.unique(np.stack([labels[has], old[has]], axis=1), axis=0, return_counts=True)
        best = pairs[np.lexsort((pairs[:, 1], -counts, pairs[:, 0]))]
        first = np.r_[True, best[1:, 0] != best[:-1, 0]]
        new_l, old_l = best[first, 0], best[first, 1]
        j = np.clip(np.searchsorted(new_l, labels), 0, len(new_l) - 1)
        labels = np.where(new_l[j] == labels, old_l[j], labels)
    return tracks, labels
