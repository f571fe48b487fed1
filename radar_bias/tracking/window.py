"""Windowed smoothing of streamed tracks (tracker node), the smoothed-row layout the tracker
publishes, and the track -> aircraft label map. Pure numpy, no rclpy.

``SmoothingWindow`` (fixed-lag use of the fixed-interval smoother). It holds the labelled
plots of the association (per-radar track ids) of the last ``window_s`` seconds and the
latest cross-radar map (confirmed track -> aircraft label). ``step()`` smooths, with the
chain's RTS smoother (``smoothing.smooth_tracks``), every confirmed track that has plots
not yet published, over the track's plots in [t_end - window_s, t_end] (t_end = the
track's newest plot), and returns as final the rows older than t_end - ``lag_s``; once a
track has had no plot for ``end_s`` (or on ``step(final=True)``) all its rows are final.
A row published at lag L has been smoothed with L seconds of later plots; with L of a
few scans that is, to within the noise, the full fixed-interval smoother (the RTS gain
decays over the filter's correlation time), and every row is published exactly once.

Segments. The smoother's cost is a loop over the longest track's rows with every track of
the step in each numpy call, so a step over a long stretch of data (a fast replay) would
pay per row of its longest track. A step whose ready rows span more than ``segment_s``
cuts each track's ready rows into segments of ``segment_s`` from its first ready row;
segment j (ready rows [a_j, b_j]) is smoothed over [min(e_j - window_s, a_j - (window_s -
lag_s)), e_j], e_j = min(b_j + lag_s, t_end) (the track's newest plot for its last
segment): at least window_s - lag_s of earlier (already published) rows as context before
its first ready row, as a real-time step has, so that no segment starts the filter cold
on rows it publishes; all segments of all tracks go through one batch, so the loop runs
over a segment's rows, not over the step's. Each ready row is published from its own
segment only. A step with no more than ``segment_s`` of ready rows per track is one segment
per track. Against the full fixed-interval smoother (paris-adsb, steps of 1800 s): rows
within 0.06 of their sigma at p95 (0.32 with the steps of 300 s without context before).
"""
from __future__ import annotations

import numpy as np

from radar_bias.model.types import PlotTable

SMOOTHED_COLUMNS = ("time_s", "range_m", "azimuth_rad", "altitude_m", "target_address",
                    "track_number", "track_id", "aircraft_id", "east_m", "north_m", "up_m",
                    "east_mps", "north_mps", "up_mps", "position_covariance",
                    "smoothed_range_m", "smoothed_azimuth_rad", "smoothed_altitude_m")
# rows (with their context) smoothed at once by one step: bounds the smoother's per-row
# arrays however much data a step covers (SmoothingWindow._smooth_rows). Traced peak of
# one smooth_tracks call on network12 rows: 90 MB at 100k rows, 62 MB at 50k (same CPU)
MAX_SMOOTH_ROWS = 50_000
_COV_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def cov_to_upper(cov: np.ndarray) -> np.ndarray:
    """(n, 3, 3) symmetric -> (n * 6,) upper triangles, row by row (ee en eu nn nu uu)."""
    return np.stack([cov[:, i, j] for i, j in _COV_UPPER], axis=1).ravel()


def upper_to_cov(flat: np.ndarray) -> np.ndarray:
    u = np.asarray(flat, dtype=float).reshape(-1, 6)
    cov = np.zeros((len(u), 3, 3))
    for k, (i, j) in enumerate(_COV_UPPER):
        cov[:, i, j] = cov[:, j, i] = u[:, k]
    return cov


class AircraftMap:
    """Latest known aircraft label of every track (sorted arrays; labels are kept for
    tracks that left the sender's window)."""

    def __init__(self):
        self.tracks = np.zeros(0, np.int64)
        self.labels = np.zeros(0, np.int64)

    def update(self, tracks, labels):
        tracks = np.asarray(tracks, np.int64)
        labels = np.asarray(labels, np.int64)
        old = ~np.isin(self.tracks, tracks)
        t = np.concatenate([self.tracks[old], tracks])
        lab = np.concatenate([self.labels[old], labels])
        order = np.argsort(t, kind="stable")
        self.tracks, self.labels = t[order], lab[order]

    def forget(self, keep_tracks):
        keep = np.isin(self.tracks, keep_tracks)
        self.tracks, self.labels = self.tracks[keep], self.labels[keep]

    def lookup(self, track_id) -> np.ndarray:
        """Label per entry, -1 where the track is unknown (never confirmed)."""
        track_id = np.asarray(track_id, np.int64)
        if len(self.tracks) == 0:
            return np.full(len(track_id), -1, np.int64)
        j = np.clip(np.searchsorted(self.tracks, track_id), 0, len(self.tracks) - 1)
        return np.where(self.tracks[j] == track_id, self.labels[j], -1)

    def __len__(self):
        return len(self.tracks)


def empty_smoothed_rows() -> dict:
    out = {c: np.zeros(0) for c in SMOOTHED_COLUMNS}
    for c in ("target_address", "track_number"):
        out[c] = np.zeros(0, np.uint32)
    for c in ("track_id", "aircraft_id"):
        out[c] = np.zeros(0, np.int64)
    out["radar"] = np.zeros(0, np.int16)
    return out


class SmoothingWindow:
    """Windowed smoothing of streamed track plots (module docstring)."""

    def __init__(self, sites, frame, config, window_s: float = 300.0, lag_s: float = 60.0,
                 end_s: float = 60.0, max_wait_s: float = 7200.0, segment_s: float = 300.0,
                 max_smooth_rows: int = MAX_SMOOTH_ROWS):
        self.sites, self.frame, self.config = list(sites), frame, config
        self.max_wait_s = float(max_wait_s)
        self.max_smooth_rows = int(max_smooth_rows)
        self.set_timing(window_s, lag_s, end_s, segment_s)
        self.aircraft = AircraftMap()
        self.map_time = -np.inf            # newest plot time covered by the map
        self._pieces = []                  # (PlotTable, track_id) not yet consolidated
        self.plots = PlotTable.empty()
        self.track_id = np.zeros(0, np.int64)
        self.published = np.zeros(0, bool)
        self.newest = -np.inf
        self.rows_published = 0

    def set_timing(self, window_s, lag_s, end_s, segment_s=None):
        segment_s = getattr(self, "segment_s", 300.0) if segment_s is None else segment_s
        if not (np.isfinite(window_s) and window_s > 0 and 0 <= lag_s < window_s and end_s > 0
                and segment_s > 0):
            raise ValueError("need window_s > 0, 0 <= lag_s < window_s, end_s > 0 and segment_s > 0 "
                             f"(got window_s={window_s}, lag_s={lag_s}, end_s={end_s}, "
                             f"segment_s={segment_s})")
        self.window_s, self.lag_s, self.end_s = float(window_s), float(lag_s), float(end_s)
        self.segment_s = float(segment_s)

    def add(self, plots: PlotTable, track_id) -> None:
        if len(plots):
            self._pieces.append((plots, np.asarray(track_id, np.int64)))
            fin = plots.time_s[np.isfinite(plots.time_s)]
            if len(fin):
                self.newest = max(self.newest, float(fin.max()))

    def _consolidate(self):
        if self._pieces:
            self.plots = PlotTable.concat([self.plots] + [p[0] for p in self._pieces])
            self.track_id = np.concatenate([self.track_id] + [p[1] for p in self._pieces])
            self.published = np.concatenate([self.published] + [np.zeros(len(p[0]), bool) for p in self._pieces])
            self._pieces = []

    def rename_tracks(self, canonical) -> None:
        """Apply ``canonical`` (track ids -> ids) to every held row: association shards'
        track identities across borders (tracking.shards.ShardMerge.canonical)."""
        self._consolidate()
        self.track_id = canonical(self.track_id)

    def held_rows(self) -> int:
        return len(self.plots) + sum(len(p[0]) for p in self._pieces)

    def step(self, final: bool = False):
        """Smooth and return the newly final rows: dict of SMOOTHED_COLUMNS + ``radar``."""
        self._consolidate()
        out = empty_smoothed_rows()
        label = self.aircraft.lookup(self.track_id)
        conf = label >= 0
        if conf.any():
            rows_c = np.flatnonzero(conf)
            tracks, inv = np.unique(self.track_id[rows_c], return_inverse=True)
            t = self.plots.time_s[rows_c]
            t_end = np.full(len(tracks), -np.inf)
            np.maximum.at(t_end, inv, t)
            ended = final | (self.newest - t_end > self.end_s)
            until = np.where(ended, np.inf, t_end - self.lag_s)
            ready = ~self.published[rows_c] & (t <= until[inv])
            if ready.any():
                rows, seg, own = self._segments(rows_c, inv, t, t_end, until, ready, len(tracks))
                out = self._smooth_rows(rows, seg, own, label)
                src = out.pop("window_row")
                self.published[src] = True
                self.rows_published += len(src)
        self._prune(final)
        return out

    def _smooth_rows(self, rows, seg, own, label):
        """Smooth the segments (window rows ``rows``, segment ids ``seg``) and return the
        published columns of their own ready rows (``own``), plus ``window_row``.

        Memory: the smoother's per-row arrays (state, covariances, measurements: ~0.5 kB a
        row) are made for at most ``max_smooth_rows`` rows at a time. The segments are
        smoothed in groups of whole aircraft (``label``: all segments of one aircraft's
        tracks in one group, since a plot without altitude borrows it from the other
        radars' plots of its aircraft, ``smoothing.borrowed_altitude``), so each segment
        sees the same rows as in one call; the groups' rows are then put back in the order
        one call gives (radar, segment, time, then row), so the output is that of one call
        over all segments."""
        from radar_bias.tracking.chain import TrackedData
        from radar_bias.tracking.smoothing import smooth_tracks

        lab = label[rows]
        ul, li = np.unique(lab, return_inverse=True)
        size = np.bincount(li, minlength=len(ul))
        group_of_label = (np.cumsum(size) - 1) // max(int(self.max_smooth_rows), 1)
        group = group_of_label[li]
        n_groups = int(group_of_label[-1]) + 1 if len(ul) else 0
        p = self.plots
        # per group: each published row's index into ``rows`` and its smoothed columns
        # (covariance as upper triangles: 48 bytes a row, not 72)
        names = ("at", "enu", "vel", "cov", "rng", "az", "alt")
        parts = {k: [] for k in names}
        for g in range(n_groups):
            pos = np.flatnonzero(group == g) if n_groups > 1 else np.arange(len(rows))
            data = TrackedData(self.sites, p.select(rows[pos]), seg[pos], lab[pos], self.frame)
            sm = smooth_tracks(data, self.config)
            keep = np.flatnonzero(own[pos[sm.plot_index]])   # each ready row from its own segment
            for k, v in zip(names, (pos[sm.plot_index[keep]], sm.enu[keep], sm.vel[keep],
                                    cov_to_upper(sm.cov[keep]).reshape(-1, 6), sm.range_m[keep],
                                    sm.azimuth_rad[keep], sm.altitude_m[keep])):
                parts[k].append(v)
            del sm, data
        if not parts["at"]:
            return dict(empty_smoothed_rows(), window_row=np.zeros(0, np.int64))
        at = np.concatenate(parts.pop("at"))
        src = rows[at]                                       # window row of each published row
        # the order of one smooth_tracks call: radar, segment, time, then row
        order = np.lexsort((at, p.time_s[src], seg[at], p.radar[src])) if n_groups > 1 else None
        del at
        if order is not None:
            src = src[order]

        def column(name):
            """One smoothed column of all groups, in the output order; its per-group parts
            are released first (one column's copies exist at a time, not all of them)."""
            col = np.concatenate(parts.pop(name))
            return col if order is None else col[order]

        out = {"radar": p.radar[src], "time_s": p.time_s[src], "range_m": p.range_m[src],
               "azimuth_rad": p.azimuth_rad[src], "altitude_m": p.altitude_m[src],
               "target_address": p.target_address[src], "track_number": p.track_number[src],
               "track_id": self.track_id[src], "aircraft_id": label[src]}
        enu = column("enu")
        out.update(east_m=enu[:, 0].copy(), north_m=enu[:, 1].copy(), up_m=enu[:, 2].copy())
        del enu
        vel = column("vel")
        out.update(east_mps=vel[:, 0].copy(), north_mps=vel[:, 1].copy(), up_mps=vel[:, 2].copy())
        del vel
        out["position_covariance"] = column("cov").ravel()
        out.update(smoothed_range_m=column("rng"), smoothed_azimuth_rad=column("az"),
                   smoothed_altitude_m=column("alt"), window_row=src)
        return out

    def _segments(self, rows_c, inv, t, t_end, until, ready, n_tracks):
        """The smoothing problems of one step (module docstring): each track's ready rows
        cut into segments of ``segment_s`` of data from its first ready row; segment j with
        ready rows [a_j, b_j] ends at e_j = t_end (the track's last segment) or
        min(b_j + lag_s, t_end) and starts at min(e_j - window_s, a_j - (window_s - lag_s)).
        Returns the window
        rows of every segment laid end to end (a row may serve several segments as
        context), their segment ids (increasing with the track id, so the segments keep
        the tracks' order) and whether each is a ready row of its own segment."""
        first_ready = np.full(n_tracks, np.inf)
        np.minimum.at(first_ready, inv[ready], t[ready])
        k = np.zeros(len(t), np.int64)
        k[ready] = np.floor((t[ready] - first_ready[inv[ready]]) / self.segment_s).astype(np.int64)
        # segments = distinct (track, k) of the ready rows; tracks are unique-sorted ids
        n_k = int(k.max()) + 1
        sid, s_inv = np.unique(inv[ready] * n_k + k[ready], return_inverse=True)
        s_track, s_k = sid // n_k, sid % n_k
        a = np.full(len(sid), np.inf)
        b = np.full(len(sid), -np.inf)
        np.minimum.at(a, s_inv, t[ready])
        np.maximum.at(b, s_inv, t[ready])
        last = np.r_[s_track[1:] != s_track[:-1], True]
        e = np.where(last, t_end[s_track], np.minimum(b + self.lag_s, t_end[s_track]))
        start = np.minimum(e - self.window_s, a - (self.window_s - self.lag_s))
        # rows of each segment's track inside [start, e]: one sorted (track, time) key
        fin = np.isfinite(t)
        t0 = float(np.min(t[fin]))
        span = float(np.max(t[fin])) - t0 + 1.0
        order = np.lexsort((t, inv))
        order = order[fin[order]]                     # NaN times are never smoothed
        key = inv[order] * span + (t[order] - t0)
        # (start may lie before every row: clipped, or it would reach the previous track)
        lo = np.searchsorted(key, s_track * span + np.maximum(start - t0, 0.0), side="left")
        hi = np.searchsorted(key, s_track * span + (e - t0), side="right")
        count = hi - lo
        seg = np.repeat(np.arange(len(sid)), count)
        pos = np.repeat(lo - np.r_[0, np.cumsum(count)[:-1]], count) + np.arange(int(count.sum()))
        local = order[pos]                            # index into rows_c
        own = ready[local] & (k[local] == s_k[seg])
        return rows_c[local], seg.astype(np.int64), own

    def set_aircraft(self, tracks, labels, map_time_s: float = np.inf, merge: bool = False) -> None:
        """New cross-radar map; ``map_time_s`` = newest plot time the sender had processed
        (rows of tracks still unknown to a map that recent never confirmed). ``merge``: keep
        the labels of tracks the map does not have (the sender is a restarted process that
        never saw them)."""
        # the sender's window covers ours: its newest map is the whole truth
        if not merge:
            self.aircraft = AircraftMap()
        self.aircraft.update(tracks, labels)
        self.map_time = max(self.map_time, float(map_time_s))

    def _prune(self, final):
        unconfirmed = self.aircraft.lookup(self.track_id) < 0
        if final:
            done = self.published | unconfirmed
        else:
            t = self.plots.time_s
            # published rows are context only inside the window
            done = self.published & (t < self.newest - self.window_s - self.lag_s - self.end_s)
            # a track confirms within a few scans: unknown to a map that covers a window
            # past its plot, it never will
            done |= unconfirmed & (t < self.map_time - self.window_s)
            # memory bound should the maps stop coming (rows wait for a map, however late)
            done |= t < self.newest - self.max_wait_s
            done |= ~np.isfinite(t)
        if done.any():
            keep = ~done
            self.plots, self.track_id, self.published = (self.plots.select(keep), self.track_id[keep],
                                                          self.published[keep])
