"""The window of smoothed tracks an estimator runs on in the live pipeline (estimator node).

``EstimateWindow`` accumulates the tracker's published smoothed rows of the last
``window_s`` seconds, relabels them with the newest cross-radar map (a track may join an
aircraft after its rows were published) and builds the ``EstimatorInput`` (raw plots +
aircraft ids + ``SmoothedTracks``) for any estimator. Pure numpy, no rclpy.
"""
from __future__ import annotations

import numpy as np

from radar_bias.estimators.base import EstimatorInput
from radar_bias.model.types import PlotTable
from radar_bias.tracking.smoothing import SmoothedTracks
from radar_bias.tracking.window import SMOOTHED_COLUMNS, AircraftMap, empty_smoothed_rows, upper_to_cov


class EstimateWindow:
    """Published smoothed rows of the last ``window_s`` seconds (module docstring)."""

    def __init__(self, sites, frame, window_s: float = 3600.0):
        self.sites, self.frame = list(sites), frame
        self.index = {s.radar_id: i for i, s in enumerate(self.sites)}
        self.window_s = float(window_s)
        self.aircraft = AircraftMap()
        self._parts = []
        self.rows = None
        self.newest = -np.inf
        self.radar_newest = np.full(len(self.sites), -np.inf)   # newest row of each radar
        self.unknown_radar_rows = 0

    def add(self, radar_ids, radar_index, columns: dict) -> int:
        """Append rows (``radar_index`` into ``radar_ids``); returns the rows kept."""
        lut = np.array([self.index.get(r, -1) for r in radar_ids] or [-1], np.int64)
        ri = np.asarray(radar_index, np.int64)
        radar = np.where((ri >= 0) & (ri < len(radar_ids)), lut[np.clip(ri, 0, len(lut) - 1)], -1)
        good = radar >= 0
        self.unknown_radar_rows += int((~good).sum())
        if not good.any():
            return 0
        part = {c: np.asarray(columns[c])[good] for c in SMOOTHED_COLUMNS if c != "position_covariance"}
        part["position_covariance"] = np.asarray(columns["position_covariance"], float).reshape(-1, 6)[good]
        part["radar"] = radar[good].astype(np.int16)
        self._parts.append(part)
        self.newest = max(self.newest, float(np.nanmax(part["time_s"])))
        t = np.where(np.isfinite(part["time_s"]), part["time_s"], -np.inf)
        np.maximum.at(self.radar_newest, part["radar"].astype(np.int64), t)
        return int(good.sum())

    def _consolidate(self):
        if self._parts:
            parts = ([self.rows] if self.rows is not None else []) + self._parts
            self.rows = {c: np.concatenate([p[c] for p in parts]) for c in parts[0]}
            self._parts = []
        if self.rows is not None:
            keep = self.rows["time_s"] >= self.newest - self.window_s
            if not keep.all():
                self.rows = {c: v[keep] for c, v in self.rows.items()}
                # labels of tracks that left the window are no longer needed
                self.aircraft.forget(np.unique(self.rows["track_id"]))

    def __len__(self):
        self._consolidate()
        return 0 if self.rows is None else len(self.rows["time_s"])

    def labels(self) -> np.ndarray:
        """Aircraft label of every held row (newest map; the tracker's label if the map does
        not know the track; -1 if neither does)."""
        self._consolidate()
        if self.rows is None:
            return np.zeros(0, np.int64)
        label = self.aircraft.lookup(self.rows["track_id"])
        return np.where(label >= 0, label, self.rows["aircraft_id"])

    def drop(self, select) -> None:
        """Forget the held rows where ``select`` (a mask over them) is True."""
        self._consolidate()
        if self.rows is not None and np.any(select):
            self.rows = {c: v[~select] for c, v in self.rows.items()}

    def estimator_input(self, select=None):
        """EstimatorInput over the window (or the rows where ``select``): raw plots, dense
        aircraft ids, SmoothedTracks."""
        self._consolidate()
        r = self.rows if self.rows is not None else empty_smoothed_rows() | {
            "position_covariance": np.zeros((0, 6))}
        if select is not None and self.rows is not None:
            r = {c: v[select] for c, v in r.items()}
        label = self.aircraft.lookup(r["track_id"])
        label = np.where(label >= 0, label, r["aircraft_id"])
        order = np.lexsort((r["time_s"], r["track_id"], r["radar"]))
        r = {c: v[order] for c, v in r.items()}
        label = label[order]
        dense = np.full(len(label), -1, np.int64)
        ok = label >= 0
        if ok.any():
            dense[ok] = np.unique(label[ok], return_inverse=True)[1].ravel()
        plots = PlotTable.from_arrays(radar=r["radar"], time_s=r["time_s"], range_m=r["range_m"],
                                      azimuth_rad=r["azimuth_rad"], altitude_m=r["altitude_m"],
                                      target_address=r["target_address"], track_number=r["track_number"])
        n = len(plots)
        smoothed = SmoothedTracks(
            track_id=r["track_id"], radar=r["radar"].astype(np.int64), aircraft_id=dense,
            time_s=r["time_s"], enu=np.column_stack([r["east_m"], r["north_m"], r["up_m"]]).reshape(n, 3),
            cov=upper_to_cov(r["position_covariance"]),
            range_m=r["smoothed_range_m"], azimuth_rad=r["smoothed_azimuth_rad"],
            altitude_m=r["smoothed_altitude_m"],
            vel=np.column_stack([r["east_mps"], r["north_mps"], r["up_mps"]]).reshape(n, 3),
            plot_index=np.arange(n), sites=self.sites, frame=self.frame)
        return EstimatorInput(self.sites, plots, dense, frame=self.frame, smoothed=smoothed)

