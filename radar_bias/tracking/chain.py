"""The tracking chain: per-radar plots -> confirmed tracks -> cross-radar aircraft.

``TrackingChain`` is incremental: ``add(plots)`` takes plots of any radars in any batch
sizes (each radar's plots in time order) and extends the tracks; ``result()`` returns a
``TrackedData`` over the retained window. ``track_plots`` is the one-shot equivalent.

Batch independence: plots are processed in fixed time chunks ``[k c, (k+1) c)`` with
``c = shortest scan period / chunks_per_scan`` aligned to absolute time, and a chunk is
processed once every radar has sent a later plot (or ``max_latency_s`` has passed, or
``flush``/``result`` is called). So feeding a table in one call or in any batches gives identical tracks, as
long as ``result()`` is only called at the end (it flushes the pending chunk).

Memory: plots (and their labels) older than ``newest time - window_s`` are dropped; live
track states are bounded by the traffic, so memory is bounded by the window, not by how
long the chain has run.

Scoring against the simulator's truth (``score_association``, ``score_crossradar``) uses
``PlotTable.truth_id`` only there; the algorithms never look at it.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from radar_bias.model.geodesy import LocalFrame, ecef_to_geodetic, geodetic_to_ecef
from radar_bias.model.types import PlotTable, RadarSite, validate_plots
from radar_bias.tracking.ekf import FilterParams

MODELS = ("cv", "adaptive")
SMOOTHERS = ("manoeuvre", "filter")


@dataclass
class TrackingConfig:
    """Every setting of association, filtering, cross-radar association and smoothing."""

    # filter (see tracking.FilterParams for the equations)
    model: str = "adaptive"                 # "cv" | "adaptive" (manoeuvre-adaptive q)
    q_horizontal: float = 1.0               # m^2/s^3
    q_vertical: float = 0.5                 # m^2/s^3
    q_scale_max: float = 30.0
    nis_fading: float = 0.3
    altitude_sigma_m: float = 30.0
    assumed_altitude_m: float = 8000.0      # pseudo height for plots without altitude
    assumed_altitude_sigma_m: float = 5000.0
    init_speed_sigma_mps: float = 150.0
    init_vspeed_sigma_mps: float = 20.0
    # plot -> track association
    gate_chi2: float = 16.0                 # Mahalanobis^2 gate (3 dof: P(miss) ~ 1e-3)
    gate_q_scale: float = 1000.0            # manoeuvre gate: q x this when the normal gate fails
    confirm_m: int = 3                      # M of N confirmation
    confirm_n: int = 4
    max_missed_scans: float = 3.0           # confirmed track deleted after this many scans
    min_speed_mps: float = 25.0             # clutter rejection: slower tracks never confirm
    max_speed_mps: float = 400.0
    chunks_per_scan: float = 1.25           # chunk = shortest scan period / this (> 1)
    max_latency_s: float = 30.0             # a silent radar stalls the others at most this long
    use_address: bool = True                # Mode S address association where present
    break_doubtful: bool = True             # new track id after a coasting manoeuvre-gate continuation
    # cross-radar association (bias tolerance, before biases are known)
    max_range_offset_m: float = 500.0
    max_azimuth_offset_rad: float = float(np.radians(0.5))
    max_time_offset_s: float = 0.5
    max_range_gain: float = 1.0e-3
    max_altitude_difference_m: float = 300.0
    pair_sample_s: float = 10.0             # time step of track-to-track comparison
    pair_min_samples: int = 3
    pair_min_fraction: float = 0.8          # of overlapping samples that must be in the gate
    # smoothing: "manoeuvre" = two-pass NIS-driven adaptive q (smoothing.manoeuvre_q_schedule),
    # "filter" = the tracking filter's own model (cv or adaptive) forward, then RTS
    smoother: str = "manoeuvre"
    smoother_half_window: int = 4           # rows each side of the NIS window
    # memory
    window_s: float = 3600.0
    max_range_m: float = 1.0e6

    def validate(self) -> "TrackingConfig":
        def need(cond, why):
            if not cond:
                raise ValueError(f"TrackingConfig: {why}")
        need(self.model in MODELS, f"model must be one of {MODELS}, not {self.model!r}")
        need(self.smoother in SMOOTHERS, f"smoother must be one of {SMOOTHERS}, not {self.smoother!r}")
        need(self.smoother_half_window >= 0, "smoother_half_window must be >= 0")
        for name in ("q_horizontal", "q_vertical", "altitude_sigma_m", "assumed_altitude_sigma_m",
                     "init_speed_sigma_mps", "init_vspeed_sigma_mps", "gate_chi2", "window_s",
                     "pair_sample_s", "max_speed_mps", "max_range_m", "max_latency_s"):
            v = getattr(self, name)
            need(np.isfinite(v) and v > 0, f"{name} must be finite and > 0 (got {v})")
        for name in ("max_range_offset_m", "max_azimuth_offset_rad", "max_time_offset_s",
                     "max_range_gain", "min_speed_mps", "max_altitude_difference_m"):
            v = getattr(self, name)
            need(np.isfinite(v) and v >= 0, f"{name} must be finite and >= 0 (got {v})")
        need(self.q_scale_max >= 1, "q_scale_max must be >= 1")
        need(self.gate_q_scale >= 1, "gate_q_scale must be >= 1")
        need(0 < self.nis_fading <= 1, "nis_fading must be in (0, 1]")
        need(1 <= self.confirm_m <= self.confirm_n, "need 1 <= confirm_m <= confirm_n")
        need(self.max_missed_scans >= 1, "max_missed_scans must be >= 1")
        need(self.chunks_per_scan > 1, "chunks_per_scan must be > 1 (one plot per aircraft per radar per chunk)")
        need(self.min_speed_mps < self.max_speed_mps, "min_speed_mps must be < max_speed_mps")
        need(self.pair_min_samples >= 1, "pair_min_samples must be >= 1")
        need(0 < self.pair_min_fraction <= 1, "pair_min_fraction must be in (0, 1]")
        return self

    def filter_params(self) -> FilterParams:
        names = {f.name for f in fields(FilterParams)}
        return FilterParams(**{n: getattr(self, n) for n in names})


@dataclass
class TrackedData:
    """Plots labelled with their track and aircraft.

    track_id: per plot, globally unique id of one radar's confirmed track, -1 = clutter or
    never confirmed. aircraft_id: per plot, cross-radar aircraft id (every confirmed track
    belongs to one aircraft, possibly seen by one radar only), -1 = none. filtered_enu:
    per plot, the filtered (not smoothed) position in ``frame`` at the plot's time.
    """

    sites: list
    plots: PlotTable
    track_id: np.ndarray
    aircraft_id: np.ndarray
    frame: LocalFrame
    rejected: dict = field(default_factory=dict)
    filtered_enu: np.ndarray | None = None

    def __len__(self):
        return len(self.plots)

    def confirmed(self) -> "TrackedData":
        keep = self.track_id >= 0
        return TrackedData(self.sites, self.plots.select(keep), self.track_id[keep],
                           self.aircraft_id[keep], self.frame, dict(self.rejected),
                           None if self.filtered_enu is None else self.filtered_enu[keep])


def default_frame(sites) -> LocalFrame:
    """ENU frame on the ellipsoid below the mean ECEF position of the antennas."""
    ecef = np.mean([geodetic_to_ecef(np.radians(s.latitude_deg), np.radians(s.longitude_deg),
                                     s.height_m) for s in sites], axis=0)
    lat, lon, _ = ecef_to_geodetic(ecef)
    return LocalFrame(float(lat), float(lon), 0.0)


class TrackingChain:
    """Incremental plot -> track -> aircraft chain over a bounded time window."""

    def __init__(self, sites, config: TrackingConfig | None = None, frame: LocalFrame | None = None):
        from radar_bias.tracking.association import MultiRadarTracker

        self.sites = list(sites)
        self.config = (config or TrackingConfig()).validate()
        self.frame = frame or default_frame(self.sites)
        self.tracker = MultiRadarTracker(self.sites, self.frame, self.config)
        self.rejected = {}
        # processed plots of the window, as lists of per-chunk pieces (concatenated lazily)
        self._pieces = []          # (PlotTable, track_id, filtered_enu)
        self._newest = -np.inf

    # -- input
    def add(self, plots: PlotTable) -> None:
        if len(plots) == 0:
            return
        good, counts = validate_plots(plots.time_s, plots.range_m, plots.azimuth_rad,
                                      plots.altitude_m, self.config.max_range_m)
        unknown = (plots.radar < 0) | (plots.radar >= len(self.sites))
        counts["unknown_radar"] = int(np.count_nonzero(unknown & good))
        self._count(counts)
        plots = plots.select(good & ~unknown)
        self._take(self.tracker.add(plots))
        if len(plots):
            self._newest = max(self._newest, float(np.max(plots.time_s)))
        self._prune()

    def flush(self) -> None:
        """Process every radar's pending (possibly incomplete) chunk."""
        self._take(self.tracker.flush())

    def _take(self, out):
        for table, tid, enu, counts in out:
            self._count(counts)
            if len(table):
                self._pieces.append((table, tid, enu))

    def _count(self, counts):
        for k, v in counts.items():
            self.rejected[k] = self.rejected.get(k, 0) + int(v)

    def _prune(self):
        cutoff = self._newest - self.config.window_s
        kept = []
        for table, tid, enu in self._pieces:
            if table.time_s[-1] < cutoff:
                continue
            if table.time_s[0] < cutoff:
                m = table.time_s >= cutoff
                table, tid, enu = table.select(m), tid[m], enu[m]
            kept.append((table, tid, enu))
        self._pieces = kept
        self.tracker.forget_before(cutoff)

    # -- output
    def result(self) -> TrackedData:
        from radar_bias.tracking.crossradar import associate_tracks

        self.flush()
        self._prune()
        if self._pieces:
            plots = PlotTable.concat([p[0] for p in self._pieces])
            tid = np.concatenate([p[1] for p in self._pieces])
            enu = np.concatenate([p[2] for p in self._pieces])
        else:
            plots, tid, enu = PlotTable.empty(), np.zeros(0, np.int64), np.zeros((0, 3))
        confirmed = self.tracker.confirmed_ids()
        tid = np.where(np.isin(tid, confirmed), tid, -1)
        order = np.lexsort((plots.time_s, plots.radar))
        plots, tid, enu = plots.select(order), tid[order], enu[order]
        data = TrackedData(self.sites, plots, tid, np.full(len(plots), -1, np.int64), self.frame,
                           dict(self.rejected), enu)
        data.aircraft_id = associate_tracks(data, self.config)
        return data

    def memory_plots(self) -> int:
        """Plots held in the window (for tests of bounded memory)."""
        return int(sum(len(p[0]) for p in self._pieces)) + self.tracker.pending_plots()


def track_plots(sites, plots: PlotTable, config: TrackingConfig | None = None,
                frame: LocalFrame | None = None, feed_s: float = 300.0) -> TrackedData:
    """One-shot: the whole table through a fresh chain (window covering all of it).

    The plots are fed in slices of ``feed_s`` seconds of data, in time order (each slice
    per radar in time order), as a live stream would bring them: the chain's result does
    not depend on how its input is batched (module docstring), and the per-plot work
    arrays of the association (measurements, covariances, positions) then exist for one
    slice at a time instead of for every plot of the bag.
    """
    config = config or TrackingConfig()
    fin = plots.time_s[np.isfinite(plots.time_s)]
    if len(fin):
        span = float(fin.max() - fin.min())
        if span >= config.window_s:
            config = TrackingConfig(**{**config.__dict__, "window_s": span + 1.0})
    chain = TrackingChain(sites, config, frame)
    order = np.lexsort((plots.time_s, plots.radar))
    t = plots.time_s[order]
    finite = np.isfinite(t)
    if not finite.any() or feed_s <= 0:
        chain.add(plots.select(order))
        return chain.result()
    # slice index per plot (non-finite times go with the first slice: rejected there)
    piece = np.where(finite, np.floor((np.where(finite, t, fin.min()) - fin.min()) / feed_s), 0).astype(np.int64)
    by_piece = order[np.argsort(piece, kind="stable")]     # stable: radar, then time, inside
    bounds = np.r_[0, np.cumsum(np.bincount(piece))]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        if hi > lo:
            chain.add(plots.select(by_piece[lo:hi]))
    return chain.result()


# ---------------------------------------------------------------- scoring (truth only here)

def _majority(labels_by_group, labels):
    """For group ids g (>= 0) and labels y: majority label per group, as a dict-free array
    aligned with the input (the majority of each element's own group)."""
    g = labels_by_group
    ug, gi = np.unique(g, return_inverse=True)
    uy, yi = np.unique(labels, return_inverse=True)
    counts = np.zeros((len(ug), len(uy)), np.int64)
    np.add.at(counts, (gi, yi), 1)
    return uy[np.argmax(counts, axis=1)][gi]


def score_association(data: TrackedData) -> dict:
    """Purity and completeness of the plot -> track labels against ``truth_id``.

    purity: among plots in confirmed tracks (track_id >= 0), the fraction whose truth_id
        equals the majority truth_id of their track (clutter plots, truth -1, count as
        wrong unless the track's majority is clutter, which itself counts as wrong).
    completeness: among plots of true aircraft (truth_id >= 0), the fraction that lie in
        a confirmed track whose majority truth_id is their own aircraft.
    clutter_in_tracks: fraction of clutter plots (truth -1) that ended in a confirmed track.
    tracks_per_aircraft: confirmed tracks / distinct aircraft per radar (1.0 = no breaks).
    """
    truth = data.plots.truth_id
    in_track = data.track_id >= 0
    out = {"plots": int(len(truth)), "plots_in_tracks": int(in_track.sum())}
    if in_track.any():
        maj = _majority(data.track_id[in_track], truth[in_track])
        good = (maj == truth[in_track]) & (truth[in_track] >= 0)
        out["purity"] = float(good.mean())
        ok = np.zeros(len(truth), bool)
        ok[np.flatnonzero(in_track)[good]] = True
    else:
        out["purity"] = float("nan")
        ok = np.zeros(len(truth), bool)
    real = truth >= 0
    out["completeness"] = float(ok[real].mean()) if real.any() else float("nan")
    clutter = ~real
    out["clutter_in_tracks"] = float(in_track[clutter].mean()) if clutter.any() else 0.0
    n_tracks = len(np.unique(data.track_id[in_track]))
    pairs = np.unique(np.stack([data.plots.radar[real], truth[real]]), axis=1).shape[1] if real.any() else 0
    out["tracks_per_aircraft"] = float(n_tracks / pairs) if pairs else float("nan")
    return out


def score_aircraft(data: TrackedData) -> dict:
    """Grouping of plots under cross-radar aircraft labels against ``truth_id``.

    aircraft_purity: among plots with an aircraft label (aircraft_id >= 0), the fraction
        whose truth_id is the majority truth_id of their label (a plot of another aircraft,
        or clutter, grouped under it counts as wrong);
    misgrouped_plots: how many are not;
    labels_per_aircraft: distinct labels / distinct true aircraft among labelled plots
        (1.0 = every aircraft under one label).
    """
    truth = data.plots.truth_id
    lab = data.aircraft_id >= 0
    out = {"labelled_plots": int(lab.sum())}
    if not lab.any():
        return dict(out, aircraft_purity=float("nan"), misgrouped_plots=0, labels_per_aircraft=float("nan"))
    maj = _majority(data.aircraft_id[lab], truth[lab])
    good = (maj == truth[lab]) & (truth[lab] >= 0)
    real = truth[lab] >= 0
    n_true = len(np.unique(truth[lab][real])) if real.any() else 0
    return dict(out, aircraft_purity=float(good.mean()), misgrouped_plots=int((~good).sum()),
                labels_per_aircraft=float(len(np.unique(data.aircraft_id[lab])) / n_true) if n_true else float("nan"))


def score_crossradar(data: TrackedData, sample_s: float = 10.0) -> dict:
    """Cross-radar pairing against truth, over overlapping aircraft-time.

    On a time grid of step ``sample_s``, a sample (aircraft a, radar i, radar j, t) exists
    where both radars i != j hold a confirmed track whose majority truth is a and whose
    time span covers t. It is correct when the two tracks carry the same aircraft_id.
    pairing_correct = correct samples / samples. false_pairing: among sample pairs of
    tracks of *different* true aircraft sharing an aircraft_id, their time as a fraction
    of all overlapping aircraft-time.
    """
    d = data.confirmed()
    if len(d) == 0:
        return {"pairing_correct": float("nan"), "samples": 0}
    tid = d.track_id
    ut, inv = np.unique(tid, return_inverse=True)
    maj = _majority(tid, d.plots.truth_id)
    t_first = np.full(len(ut), np.inf)
    t_last = np.full(len(ut), -np.inf)
    np.minimum.at(t_first, inv, d.plots.time_s)
    np.maximum.at(t_last, inv, d.plots.time_s)
    truth_t = np.zeros(len(ut), np.int64)
    radar_t = np.zeros(len(ut), np.int64)
    ac_t = np.zeros(len(ut), np.int64)
    truth_t[inv] = maj
    radar_t[inv] = d.plots.radar
    ac_t[inv] = d.aircraft_id
    good = bad = false = 0
    # loop over true aircraft (not plots)
    for a in np.unique(truth_t[truth_t >= 0]):
        idx = np.flatnonzero(truth_t == a)
        for ii, i in enumerate(idx):
            for j in idx[ii + 1:]:
                if radar_t[i] == radar_t[j]:
                    continue
                overlap = min(t_last[i], t_last[j]) - max(t_first[i], t_first[j])
                if overlap <= 0:
                    continue
                n = int(np.floor(overlap / sample_s)) + 1
                if ac_t[i] == ac_t[j]:
                    good += n
                else:
                    bad += n
    for c in np.unique(ac_t):
        idx = np.flatnonzero(ac_t == c)
        for ii, i in enumerate(idx):
            for j in idx[ii + 1:]:
                if truth_t[i] == truth_t[j] or radar_t[i] == radar_t[j]:
                    continue
                overlap = min(t_last[i], t_last[j]) - max(t_first[i], t_first[j])
                if overlap > 0:
                    false += int(np.floor(overlap / sample_s)) + 1
    total = good + bad
    return {"pairing_correct": float(good / total) if total else float("nan"), "samples": int(total),
            "false_pairing": float(false / total) if total else float("nan"),
            "aircraft": int(len(np.unique(ac_t)))}
