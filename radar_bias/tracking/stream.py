"""The tracking chain as a stream: labelled plots out as soon as their chunk is processed,
and the cross-radar association of the window on demand.

``StreamingChain`` is a ``TrackingChain`` that also keeps every newly processed piece
(plots with their per-radar track id and filtered position) in an outbox, taken with
``take_new()``. Track ids of tentative tracks are kept as they are: whether a track
confirms is only known later, so consumers hold the plots and learn the confirmed tracks
from ``aircraft_map()``.

``aircraft_map(window_s)`` runs the cross-radar association (``crossradar.associate_tracks``)
over the tracks that have a plot in the last ``window_s`` seconds, each with all its plots
in the chain's window, *without* flushing the pending chunk (a flush would process a chunk
before every radar has reported into it and break batch independence). A live map is
needed every few seconds of wall clock, and associating the whole window every time costs
O(window) (0.2 s for an hour of the default scenario), so the association node passes a
recent window (tracks that ended before it keep the labels they were given while they were
recent, with their whole history) and ``StickyLabels`` keeps the labels consistent
with the earlier maps: a track keeps its aircraft label while the window's grouping agrees
with it, groups that meet are merged under the older label (also for tracks that have left
the recent window), and a group that splits off gets a label of its own. A label is a track
id of the aircraft (its smallest when the aircraft is first seen): stable while the window
slides, unlike the dense numbering of ``associate_tracks``. With ``window_s`` covering
everything and one call, the labels are exactly the smallest track id per aircraft of the
offline chain.
"""
from __future__ import annotations

from dataclasses import fields

import numpy as np

from radar_bias.tracking.chain import TrackedData, TrackingChain
from radar_bias.model.types import PlotTable
from radar_bias.tracking.window import AircraftMap

# the plot columns the cross-radar association reads (crossradar.associate_tracks)
CROSS_RADAR_COLUMNS = ("radar", "time_s", "altitude_m", "target_address")


class StreamingChain(TrackingChain):
    """TrackingChain with an outbox of processed pieces (module docstring)."""

    def __init__(self, sites, config=None, frame=None):
        super().__init__(sites, config, frame)
        self._outbox = []
        self.labels = StickyLabels()

    def _take(self, out):
        super()._take(out)
        for table, tid, enu, _ in out:
            if len(table):
                self._outbox.append((table, tid, enu))

    def take_new(self):
        """(PlotTable, track_id, filtered_enu) of every plot processed since the last call
        (track_id of tentative tracks included; -1 never occurs here)."""
        pieces, self._outbox = self._outbox, []
        if not pieces:
            return PlotTable.empty(), np.zeros(0, np.int64), np.zeros((0, 3))
        return (PlotTable.concat([p[0] for p in pieces]), np.concatenate([p[1] for p in pieces]),
                np.concatenate([p[2] for p in pieces]))

    def window_data(self, since: float = -np.inf, columns=None) -> TrackedData:
        """The processed plots of the window's confirmed tracks as TrackedData with their
        cross-radar aircraft ids, no flush. With ``since``: only the tracks that have a plot
        at or after it, each with all its plots (its whole overlap with the others is the
        evidence, as in the offline chain). Plots of unconfirmed tracks are left out (the
        association would label them -1): on the whole window of a network that is a
        tenth of the plots, and only the kept rows are copied, column by column. With
        ``columns`` (names of PlotTable columns): only those are copied; the others are
        read-only placeholders of zeros that take no memory (not data: for a caller that
        reads only ``columns``, as ``aircraft_map`` does)."""
        from radar_bias.tracking.crossradar import associate_tracks
        pieces = self._pieces
        if pieces:
            tid = np.concatenate([p[1] for p in pieces])
            keep = np.isin(tid, self.tracker.confirmed_ids())
            if np.isfinite(since):
                recent = np.unique(np.concatenate([p[1] for p in pieces if p[0].time_s[-1] >= since]
                                                  or [np.zeros(0, np.int64)]))
                keep &= np.isin(tid, recent)
            tid = tid[keep]
            bounds = np.cumsum([0] + [len(p[1]) for p in pieces])
            masks = [keep[lo:hi] for lo, hi in zip(bounds[:-1], bounds[1:])]
            del keep
            n_kept = len(tid)
            counts = [int(np.count_nonzero(m)) for m in masks]

            def gather(column):
                """The kept rows of one column of every piece, written straight into the
                output (no per-piece copies: on the whole window those are as large as
                the column and leave the heap fragmented once freed)."""
                first = column(pieces[0])
                out = np.empty((n_kept,) + first.shape[1:], first.dtype)
                at = 0
                for piece, m, k in zip(pieces, masks, counts):
                    if k:
                        np.compress(m, column(piece), axis=0, out=out[at:at + k])
                        at += k
                return out

            plots = PlotTable(**{f.name: gather(lambda piece, name=f.name: getattr(piece[0], name))
                                 if columns is None or f.name in columns else
                                 np.broadcast_to(np.zeros(1, getattr(pieces[0][0], f.name).dtype), (n_kept,))
                                 for f in fields(PlotTable)})
            enu = gather(lambda piece: piece[2])
        else:
            plots, tid, enu = PlotTable.empty(), np.zeros(0, np.int64), np.zeros((0, 3))
        none = np.full(len(plots), -1, np.int64) if columns is None else \
            np.broadcast_to(np.int64(-1), (len(plots),))
        data = TrackedData(self.sites, plots, tid, none, self.frame, dict(self.rejected), enu)
        data.aircraft_id = associate_tracks(data, self.config)
        return data

    def aircraft_map(self, window_s: float = np.inf):
        """(track_id, aircraft_label) of every confirmed track of the chain's window, the
        grouping decided on the plots of the last ``window_s`` seconds (module docstring)."""
        data = self.window_data(self._newest - window_s, columns=CROSS_RADAR_COLUMNS)
        keep = data.track_id >= 0
        tracks, first = np.unique(data.track_id[keep], return_index=True)
        self.labels.regroup(tracks, data.aircraft_id[keep][first], fresh=lambda: int(self.tracker.ids.take(1)[0]))
        self.labels.forget(self.tracker.confirmed_ids())
        return self.labels.tracks.copy(), self.labels.labels.copy()


class StickyLabels(AircraftMap):
    """Aircraft label per track (``window.AircraftMap``: sorted ``tracks``, parallel
    ``labels``, ``lookup``, ``forget``), kept consistent across successive cross-radar
    groupings of recent windows by ``regroup`` (module docstring)."""

    def regroup(self, tracks, group, fresh) -> None:
        """New grouping ``group`` (any ids) of the distinct ``tracks``; ``fresh()`` returns
        an id never used as a label (for a group that splits off an older one whose
        smallest track id is taken)."""
        tracks = np.asarray(tracks, np.int64)
        if len(tracks) == 0:
            return
        _, gi = np.unique(np.asarray(group, np.int64), return_inverse=True)
        gi = gi.ravel()
        n_groups = int(gi.max()) + 1
        prev = self.lookup(tracks)
        # 1. a group holding tracks of several older labels merges them (everywhere) into
        #    the smallest; repeated until no group spans two labels (merges can chain)
        while True:
            has = prev >= 0
            low = np.full(n_groups, np.iinfo(np.int64).max)
            np.minimum.at(low, gi[has], prev[has])
            moved = has & (prev != low[gi])
            if not moved.any():
                break
            src, dst = prev[moved], low[gi[moved]]
            order = np.argsort(src)
            src, dst = src[order], dst[order]
            first = np.r_[True, src[1:] != src[:-1]]
            # several targets for one label: the smallest (next round unifies the rest)
            src_u = src[first]
            dst_u = np.minimum.reduceat(dst, np.flatnonzero(first))
            j = np.clip(np.searchsorted(src_u, self.labels), 0, len(src_u) - 1)
            hit = src_u[j] == self.labels
            self.labels = np.where(hit, dst_u[j], self.labels)
            j = np.clip(np.searchsorted(src_u, prev), 0, len(src_u) - 1)
            prev = np.where((prev >= 0) & (src_u[j] == prev), dst_u[j], prev)
        # 2. per group: its older label (at most one now), or none
        has = prev >= 0
        old = np.full(n_groups, -1, np.int64)
        old[gi[has]] = prev[has]
        support = np.bincount(gi[has], minlength=n_groups)
        min_member = np.full(n_groups, np.iinfo(np.int64).max)
        np.minimum.at(min_member, gi, tracks)
        label = old.copy()
        # a label claimed by several groups (a split): the group with the most of its
        # tracks keeps it (then the one with the smallest track), the others start anew
        claimed = np.flatnonzero(old >= 0)
        order = claimed[np.lexsort((min_member[claimed], -support[claimed], old[claimed]))]
        if len(order):
            dup = np.r_[False, old[order][1:] == old[order][:-1]]
            label[order[dup]] = -1
        in_use = set(self.labels[~np.isin(self.tracks, tracks)].tolist()) | set(label[label >= 0].tolist())
        for g in np.flatnonzero(label < 0):          # per new aircraft (not per plot)
            cand = int(min_member[g])
            if cand in in_use:
                cand = fresh()
            label[g] = cand
            in_use.add(cand)
        # 3. write: the window's tracks take their group's label; the others keep theirs
        all_tracks = np.union1d(self.tracks, tracks)
        all_labels = np.full(len(all_tracks), -1, np.int64)
        all_labels[np.searchsorted(all_tracks, self.tracks)] = self.labels
        all_labels[np.searchsorted(all_tracks, tracks)] = label[gi]
        self.tracks, self.labels = all_tracks, all_labels


def aircraft_labels(track_id, aircraft_id):
    """Per distinct track: (track ids, label = min track id of its aircraft group)."""
    track_id = np.asarray(track_id, np.int64)
    aircraft_id = np.asarray(aircraft_id, np.int64)
    if len(track_id) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    tracks, first = np.unique(track_id, return_index=True)
    group = aircraft_id[first]
    ug, gi = np.unique(group, return_inverse=True)
    label = np.full(len(ug), np.iinfo(np.int64).max)
    np.minimum.at(label, gi, tracks)
    return tracks, label[gi]
