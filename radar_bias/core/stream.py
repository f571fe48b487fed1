"""The tracking chain as a stream: labelled plots out as soon as their chunk is processed,
and the cross-radar association of the window on demand.

``StreamingChain`` is a ``TrackingChain`` that also keeps every newly processed piece
(plots with their per-radar track id and filtered position) in an outbox, taken with
``take_new()``. Track ids of tentative tracks are kept as they are: whether a track
confirms is only known later, so consumers hold the plots and learn the confirmed tracks
from ``aircraft_map()``.

``aircraft_map()`` runs the cross-radar association (``crossradar.associate_tracks``) over
the plots of the window *without* flushing the pending chunk (a flush would process a
chunk before every radar has reported into it and break batch independence), and labels
each aircraft by the smallest track id among its tracks. That label is stable while the
window slides (an aircraft keeps its label as long as its oldest track is in the window,
and a track joining an aircraft later takes the aircraft's label), unlike the dense
numbering of ``associate_tracks``.
"""
from __future__ import annotations

import numpy as np

from radar_bias.core.chain import TrackedData, TrackingChain
from radar_bias.core.model import PlotTable


class StreamingChain(TrackingChain):
    """TrackingChain with an outbox of processed pieces (module docstring)."""

    def __init__(self, sites, config=None, frame=None):
        super().__init__(sites, config, frame)
        self._outbox = []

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

    def window_data(self) -> TrackedData:
        """The processed plots of the window as TrackedData (unconfirmed -> -1), no flush."""
        from radar_bias.core.crossradar import associate_tracks
        if self._pieces:
            plots = PlotTable.concat([p[0] for p in self._pieces])
            tid = np.concatenate([p[1] for p in self._pieces])
            enu = np.concatenate([p[2] for p in self._pieces])
        else:
            plots, tid, enu = PlotTable.empty(), np.zeros(0, np.int64), np.zeros((0, 3))
        tid = np.where(np.isin(tid, self.tracker.confirmed_ids()), tid, -1)
        data = TrackedData(self.sites, plots, tid, np.full(len(plots), -1, np.int64), self.frame,
                           dict(self.rejected), enu)
        data.aircraft_id = associate_tracks(data, self.config)
        return data

    def aircraft_map(self):
        """(track_id, aircraft_label) of every confirmed track in the window; the label is
        the smallest track id of the aircraft."""
        data = self.window_data()
        keep = data.track_id >= 0
        return aircraft_labels(data.track_id[keep], data.aircraft_id[keep])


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
