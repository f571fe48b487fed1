"""The association as N shards by region of the common frame, and the merge of their outputs.

A network too large for one association process is cut into N strips of the common ENU
frame along east, at the quantiles of the radar sites' east coordinates (so that each
strip holds about as many radars' coverage); strip k is [e_k, e_{k+1}) with e_0 = -inf
and e_N = +inf. Shard k (``ShardRegion``) processes the plots whose east coordinate (``plot_east``: a
flat ground projection of the plot's own range and azimuth from its site) lies in its strip
widened by ``overlap_m`` on each side, and *owns* those inside its strip: the strips
partition the plane, so every plot is owned by exactly one shard, and published once.

Tracks across a border. An aircraft that crosses border e_k is tracked by both shards
while it is within ``overlap_m`` of the border (both take the same plots), so each
shard's track is already confirmed and filtered when the plots become its own. Shard k
publishes, besides its own plots, the plots it processed but does not own (its *border
copies*), with its track id. A border copy and the owner's row of the same plot (same
radar, time and range) name two track ids of one track: ``ShardMerge`` unites them
(union-find over track ids, for pairs that share at least ``min_shared`` plots; the
smallest id is the track's canonical id), so the merged
stream has one track where the aircraft crossed, with the owner's plots on each side.
Aircraft maps (cross-radar association) are made per shard over its widened strip, where
both sides of the border are seen, and merged the same way: a shard's label is one of its
track ids, the groups of every shard and the track identities are united, and the label
of an aircraft is its smallest canonical track id.

Track ids are unique across shards: shard k of N takes ids k, k + N, k + 2N, ...
(``tracking.association.TrackIdSource(start=k, step=N)``).

``sharded_track_plots`` runs the whole scheme offline (the tests compare it with one
chain). Pure numpy.
"""
from __future__ import annotations

import numpy as np

from radar_bias.model.types import PlotTable


def strip_edges(frame, sites, count: int) -> np.ndarray:
    """The N - 1 inner borders (east, m, in ``frame``) of ``count`` strips: quantiles of the
    sites' east coordinates."""
    if count < 1:
        raise ValueError("shard count must be >= 1")
    return np.quantile(_site_east(frame, sites), np.arange(1, count) / count)


class ShardRegion:
    """Which plots shard ``index`` of ``count`` processes and owns (module docstring)."""

    def __init__(self, frame, sites, count: int = 1, index: int = 0, overlap_m: float = 30000.0):
        if not 0 <= index < count:
            raise ValueError(f"shard index {index} outside 0..{count - 1}")
        if not (np.isfinite(overlap_m) and overlap_m >= 0):
            raise ValueError("overlap_m must be finite and >= 0")
        self.count, self.index, self.overlap_m = int(count), int(index), float(overlap_m)
        edges = np.r_[-np.inf, strip_edges(frame, sites, count), np.inf]
        self.low, self.high = float(edges[index]), float(edges[index + 1])

    def owns(self, east) -> np.ndarray:
        east = np.asarray(east, float)
        return (east >= self.low) & (east < self.high)

    def processes(self, east) -> np.ndarray:
        """Inside the widened strip; non-finite positions go to shard 0 (whose chain rejects
        or counts them once)."""
        east = np.asarray(east, float)
        inside = (east >= self.low - self.overlap_m) & (east < self.high + self.overlap_m)
        return inside | (~np.isfinite(east) & (self.index == 0))

    def owns_or_invalid(self, east) -> np.ndarray:
        east = np.asarray(east, float)
        return self.owns(east) | (~np.isfinite(east) & (self.index == 0))


def plot_keys(radar, time_s, range_m) -> np.ndarray:
    """One sortable key per plot, equal for the copies of one plot: (radar, time, range)
    as a structured array (the float bits, exact)."""
    key = np.empty(len(time_s), dtype=[("r", "<i8"), ("t", "<i8"), ("m", "<i8")])
    key["r"] = np.asarray(radar, np.int64)
    key["t"] = np.ascontiguousarray(time_s, dtype=np.float64).view(np.int64)
    key["m"] = np.ascontiguousarray(range_m, dtype=np.float64).view(np.int64)
    return key


def union_labels(nodes, a, b) -> np.ndarray:
    """Connected components of the graph with ``nodes`` (sorted unique ids) and edges
    (a[i], b[i]) (ids in ``nodes``): per node, the smallest id of its component."""
    nodes = np.asarray(nodes, np.int64)
    lab = nodes.copy()
    if len(a) == 0:
        return lab
    ia = np.searchsorted(nodes, a)
    ib = np.searchsorted(nodes, b)
    while True:                        # label propagation: rounds ~ the components' diameter
        m = np.minimum(lab[ia], lab[ib])
        new = lab.copy()
        np.minimum.at(new, ia, m)
        np.minimum.at(new, ib, m)
        new = new[np.searchsorted(nodes, new)]       # jump to the label's own label
        if np.array_equal(new, lab):
            return lab
        lab = new


class ShardMerge:
    """Track identities and aircraft maps of N shards, merged (module docstring).

    ``add_owned(keys, track_id)`` and ``add_border(keys, track_id)`` take the plot keys of
    owned rows and border copies as they arrive (either may come first); ``canonical(ids)``
    maps track ids to their track's smallest id; ``set_map(shard, tracks, labels)`` stores a
    shard's latest aircraft map and ``aircraft_map()`` returns the merged (tracks, labels).
    ``forget_before(t)`` drops keys of plots older than ``t`` (time bits of the key), so
    memory follows the window."""

    def __init__(self, count: int, edges=None, overlap_m: float = np.inf, min_shared: int = 3):
        """``edges`` (the inner borders, ``strip_edges``) and ``overlap_m``: owned rows
        farther than that from every border cannot have a border copy and are not kept
        (``add_owned`` with ``east``)."""
        self.count = int(count)
        self.min_shared = int(min_shared)
        self.edges = None if edges is None else np.asarray(edges, float)
        self.overlap_m = float(overlap_m)
        self._chunks = []                              # sorted (owned keys, their tracks)
        self._border_k = np.zeros(0, dtype=plot_keys([], [], []).dtype)
        self._border_t = np.zeros(0, np.int64)
        self.pairs = np.zeros((2, 0), np.int64)       # (border track, owner track) seen sharing plots
        self.support = np.zeros(0, np.int64)          # ... how many
        self.maps = {}
        self.owned_tracks = np.zeros(0, np.int64)     # tracks with at least one owned row
        self._alias_nodes = np.zeros(0, np.int64)
        self._alias = np.zeros(0, np.int64)

    def add_owned(self, keys, track_id, east=None):
        track_id = np.asarray(track_id, np.int64)
        self.owned_tracks = np.union1d(self.owned_tracks, track_id)
        if east is not None and self.edges is not None and len(self.edges):
            d = np.min(np.abs(np.asarray(east, float)[:, None] - self.edges[None, :]), axis=1)
            near = ~(d > self.overlap_m)               # NaN east (shard 0's): kept
            keys, track_id = keys[near], track_id[near]
        if not len(keys):
            return
        order = np.argsort(keys, order=("r", "t", "m"))
        keys, track_id = keys[order], track_id[order]
        # the border copies already waiting for these rows
        if len(self._border_k):
            self._match_against(keys, track_id)
        self._chunks.append((keys, track_id))
        if len(self._chunks) > 8:                      # few sorted chunks: amortised merges
            k = np.concatenate([c[0] for c in self._chunks])
            t = np.concatenate([c[1] for c in self._chunks])
            o = np.argsort(k, order=("r", "t", "m"), kind="stable")
            self._chunks = [(k[o], t[o])]

    def add_border(self, keys, track_id):
        self._border_k = np.concatenate([self._border_k, keys])
        self._border_t = np.concatenate([self._border_t, np.asarray(track_id, np.int64)])
        for k, t in list(self._chunks):
            if not len(self._border_k):
                break
            self._match_against(k, t)

    def _match_against(self, ok, ot):
        """Border copies found among the sorted owned keys ``ok`` (their tracks ``ot``): an
        edge each, and the copy is done."""
        j = np.minimum(np.searchsorted(ok, self._border_k), len(ok) - 1)
        hit = ok[j] == self._border_k
        if hit.any():
            self._add_edges(self._border_t[hit], ot[j[hit]])
            self._border_k, self._border_t = self._border_k[~hit], self._border_t[~hit]
            self._rebuild_alias()

    def _add_edges(self, a, b):
        """Shared plots counted per distinct (border track, owner track) pair."""
        pairs = np.concatenate([self.pairs, np.stack([a, b])], axis=1)
        weight = np.concatenate([self.support, np.ones(len(a), np.int64)])
        self.pairs, inv = np.unique(pairs, axis=1, return_inverse=True)
        self.support = np.bincount(inv.ravel(), weight, minlength=self.pairs.shape[1]).astype(np.int64)

    def _rebuild_alias(self):
        """Two tracks are one when they share at least ``min_shared`` plots: a single shared
        plot is as often one plot the two shards gave to different tracks (dense traffic in
        the band) as a real continuation."""
        strong = self.support >= self.min_shared
        a, b = self.pairs[0][strong], self.pairs[1][strong]
        nodes = np.unique(np.concatenate([a, b]))
        self._alias_nodes, self._alias = nodes, union_labels(nodes, a, b)

    def canonical(self, track_id) -> np.ndarray:
        track_id = np.asarray(track_id, np.int64)
        if not len(self._alias_nodes) or not len(track_id):
            return track_id.copy()
        j = np.minimum(np.searchsorted(self._alias_nodes, track_id), len(self._alias_nodes) - 1)
        return np.where(self._alias_nodes[j] == track_id, self._alias[j], track_id)

    def set_map(self, shard: int, tracks, labels):
        self.maps[int(shard)] = (np.asarray(tracks, np.int64), np.asarray(labels, np.int64))

    def aircraft_map(self):
        """(canonical track ids, aircraft label = smallest canonical track id of its group)
        over every shard's latest map. A shard's grouping counts for the tracks that own
        plots only: a track that lives in its overlap band alone is a partial view of an
        aircraft the neighbour owns (and groups with the whole of it)."""
        empty = np.zeros(0, np.int64), np.zeros(0, np.int64)
        if not self.maps:
            return empty
        parts = [(m[0], m[1], np.full(len(m[0]), k, np.int64)) for k, m in self.maps.items()]
        tr, lb, sh = (np.concatenate([p[i] for p in parts]) for i in range(3))
        own = np.isin(tr, self.owned_tracks)
        tr, lb, sh = tr[own], lb[own], sh[own]
        if not len(tr):
            return empty
        # per (shard, label) group: an edge from each of its owned tracks to its smallest
        _, gi = np.unique(np.stack([sh, lb]), axis=1, return_inverse=True)
        gi = gi.ravel()
        rep = np.full(int(gi.max()) + 1, np.iinfo(np.int64).max)
        np.minimum.at(rep, gi, tr)
        a, b = self.canonical(tr), self.canonical(rep[gi])
        nodes = np.unique(np.concatenate([a, b]))
        lab = union_labels(nodes, a, b)
        tracks = np.unique(a)
        return tracks, lab[np.searchsorted(nodes, tracks)]

    def forget_before(self, t: float):
        """Drop the keys of plots older than ``t`` (their matches are made by then)."""
        lim = np.float64(t)
        chunks = []
        for k, tid in self._chunks:
            keep = k["t"].view(np.float64) >= lim
            if keep.any():
                chunks.append((k[keep], tid[keep]))
        self._chunks = chunks
        keep = self._border_k["t"].view(np.float64) >= lim
        self._border_k, self._border_t = self._border_k[keep], self._border_t[keep]

    def forget_tracks(self, keep_tracks):
        """Keep the identities of tracks still in use only."""
        self.owned_tracks = self.owned_tracks[np.isin(self.owned_tracks, keep_tracks)]
        if not self.pairs.shape[1]:
            return
        keep = np.isin(self.pairs[0], keep_tracks) | np.isin(self.pairs[1], keep_tracks)
        if not keep.all():
            self.pairs, self.support = self.pairs[:, keep], self.support[keep]
            self._rebuild_alias()


def sharded_track_plots(sites, plots: PlotTable, config, count: int, overlap_m: float = 30000.0,
                        map_window_s: float = np.inf):
    """The shard scheme offline: ``count`` streaming chains on their widened strips, their
    owned rows and border copies merged (``ShardMerge``). Returns (plots, canonical track
    id, aircraft label; -1 for plots of tracks no map confirmed), one row per input plot
    processed, in the owners' output order."""
    from radar_bias.tracking.association import TrackIdSource
    from radar_bias.tracking.chain import TrackingConfig, default_frame
    from radar_bias.tracking.stream import StreamingChain

    fin = plots.time_s[np.isfinite(plots.time_s)]
    if len(fin) and float(np.ptp(fin)) >= config.window_s:
        config = TrackingConfig(**{**config.__dict__, "window_s": float(np.ptp(fin)) + 1.0})
    frame = default_frame(sites)
    east = plot_east(sites, frame, config, plots)
    merge = ShardMerge(count)
    owned_parts = []
    order = np.lexsort((plots.time_s, plots.radar))
    for k in range(count):
        region = ShardRegion(frame, sites, count, k, overlap_m)
        chain = StreamingChain(sites, config, frame)
        chain.tracker.ids = TrackIdSource(start=k, step=count)
        mine = plots.select(order)
        chain.add(mine.select(region.processes(east[order])))
        chain.flush()
        out, tid, _ = chain.take_new()
        own_out = region.owns_or_invalid(plot_east(sites, frame, config, out))
        keys = plot_keys(out.radar, out.time_s, out.range_m)
        merge.add_owned(keys[own_out], tid[own_out])
        merge.add_border(keys[~own_out], tid[~own_out])
        owned_parts.append((out.select(own_out), tid[own_out]))
        tracks, labels = chain.aircraft_map(map_window_s)
        merge.set_map(k, tracks, labels)
    out = PlotTable.concat([p[0] for p in owned_parts])
    tid = merge.canonical(np.concatenate([p[1] for p in owned_parts]))
    tracks, labels = merge.aircraft_map()
    j = np.minimum(np.searchsorted(tracks, tid), max(len(tracks) - 1, 0))
    label = np.where((len(tracks) > 0) & (tracks[j] == tid), labels[j], -1) if len(tracks) else \
        np.full(len(tid), -1, np.int64)
    return out, np.where(label >= 0, tid, -1), label


def plot_east(sites, frame, config, plots: PlotTable) -> np.ndarray:
    """East coordinate (m, common frame) that decides a plot's shard: the site's east plus
    the plot's slant range times sin(azimuth), a flat-earth ground projection. It only has
    to be the same function of the plot's own values in every shard and in the merger (a
    few kilometres of projection error move a border, not a plot's ownership between
    shards), and it costs a few operations per plot instead of the height-dependent
    elevation. NaN for an unknown radar or a non-finite plot."""
    if len(plots) == 0:
        return np.zeros(0)
    site_east = _site_east(frame, sites)
    radar = plots.radar.astype(np.int64)
    ok = (radar >= 0) & (radar < len(sites))
    east = np.full(len(plots), np.nan)
    east[ok] = site_east[radar[ok]] + plots.range_m[ok] * np.sin(plots.azimuth_rad[ok])
    return east


def _site_east(frame, sites) -> np.ndarray:
    from radar_bias.model.geodesy import geodetic_to_ecef
    lat = np.radians([s.latitude_deg for s in sites])
    lon = np.radians([s.longitude_deg for s in sites])
    h = np.array([s.height_m for s in sites], float)
    return np.atleast_1d(frame.ecef_to_enu(geodetic_to_ecef(lat, lon, h))[..., 0])
