"""The data model shared by every stage: radar sites, bias sets, plot tables.

Plots are kept as a struct of numpy arrays (``PlotTable``), never as one Python object
per plot. The fields mirror the contract's PlotBatch (docs/design.md section 4); the radar is
an integer index into a list of ``RadarSite`` so that tables of many radars can be
concatenated, sorted and masked in one numpy operation.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field, fields, replace
from typing import Sequence

import numpy as np

from radar_bias.model.geodesy import SiteGeometry, TWO_PI

RADAR_ID_RE = re.compile(r"^[A-Za-z0-9_]+$")
BIAS_PARAMETERS = ("range_offset_m", "range_gain", "azimuth_offset_rad", "time_offset_s")


@dataclass(frozen=True)
class RadarSite:
    """One radar, as in RadarSite.msg."""

    radar_id: str
    latitude_deg: float
    longitude_deg: float
    height_m: float
    range_sigma_m: float
    azimuth_sigma_rad: float
    scan_period_s: float
    reports_altitude: bool = True

    def __post_init__(self):
        if not RADAR_ID_RE.match(self.radar_id):
            raise ValueError(f"radar_id {self.radar_id!r} must match [A-Za-z0-9_]+")
        if not (-90.0 <= self.latitude_deg <= 90.0 and -180.0 <= self.longitude_deg <= 360.0):
            raise ValueError(f"radar {self.radar_id}: position out of range")
        if not (self.range_sigma_m > 0 and self.azimuth_sigma_rad > 0 and self.scan_period_s > 0):
            raise ValueError(f"radar {self.radar_id}: sigmas and scan period must be > 0")

    def geometry(self) -> SiteGeometry:
        return SiteGeometry(self.latitude_deg, self.longitude_deg, self.height_m)


@dataclass
class RadarBias:
    """Systematic errors of one radar, as in BiasEstimate.msg.

    Measurement model: z_r = (1 + g) r + dr, z_az = az + da, t_reported = t + dt.
    """

    radar_id: str
    range_offset_m: float = 0.0
    range_gain: float = 0.0
    azimuth_offset_rad: float = 0.0
    time_offset_s: float = 0.0
    valid: bool = True
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((4, 4)))
    plots_used: int = 0

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, p) for p in BIAS_PARAMETERS])

    def apply(self, range_m, azimuth_rad, time_s):
        """True (range, azimuth, time) -> as reported under this bias."""
        return ((1.0 + self.range_gain) * np.asarray(range_m) + self.range_offset_m,
                np.mod(np.asarray(azimuth_rad) + self.azimuth_offset_rad, TWO_PI),
                np.asarray(time_s) + self.time_offset_s)

    def correct(self, range_m, azimuth_rad, time_s):
        """Reported (range, azimuth, time) -> corrected: the inverse of ``apply``."""
        return ((np.asarray(range_m) - self.range_offset_m) / (1.0 + self.range_gain),
                np.mod(np.asarray(azimuth_rad) - self.azimuth_offset_rad, TWO_PI),
                np.asarray(time_s) - self.time_offset_s)

    def to_dict(self) -> dict:
        cov = np.nan_to_num(np.asarray(self.covariance, dtype=float).reshape(16), nan=0.0)
        out = {"radar_id": self.radar_id, "valid": bool(self.valid)}
        for p in BIAS_PARAMETERS:
            v = float(getattr(self, p))
            out[p] = v if np.isfinite(v) else 0.0
        out["covariance"] = [float(c) for c in cov]
        out["plots_used"] = int(self.plots_used)
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "RadarBias":
        cov = np.asarray(d.get("covariance", np.zeros(16)), dtype=float).reshape(4, 4)
        return cls(radar_id=d["radar_id"], valid=bool(d.get("valid", True)), covariance=cov,
                   plots_used=int(d.get("plots_used", 0)),
                   **{p: float(d.get(p, 0.0)) for p in BIAS_PARAMETERS})


# column name -> dtype; order is the PlotBatch order plus the radar index and truth label
PLOT_COLUMNS = {
    "radar": np.int16,
    "time_s": np.float64,
    "range_m": np.float64,
    "azimuth_rad": np.float64,
    "altitude_m": np.float64,
    "target_address": np.uint32,
    "track_number": np.uint32,
    "truth_id": np.int32,  # simulator's aircraft index; -1 for clutter or unknown
}


@dataclass
class PlotTable:
    """Plots of one or many radars as parallel arrays (a struct of arrays)."""

    radar: np.ndarray
    time_s: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    altitude_m: np.ndarray
    target_address: np.ndarray
    track_number: np.ndarray
    truth_id: np.ndarray

    def __post_init__(self):
        n = None
        for f in fields(self):
            arr = np.asarray(getattr(self, f.name), dtype=PLOT_COLUMNS[f.name])
            if arr.ndim != 1:
                raise ValueError(f"PlotTable.{f.name} must be 1-D")
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise ValueError(f"PlotTable arrays of unequal length ({f.name}: {arr.shape[0]} != {n})")
            object.__setattr__(self, f.name, arr)

    @classmethod
    def empty(cls) -> "PlotTable":
        return cls(**{k: np.zeros(0, dtype=v) for k, v in PLOT_COLUMNS.items()})

    @classmethod
    def from_arrays(cls, radar, time_s, range_m, azimuth_rad, altitude_m=None,
                    target_address=None, track_number=None, truth_id=None) -> "PlotTable":
        n = len(time_s)
        radar = np.broadcast_to(np.asarray(radar, dtype=np.int16), (n,)).copy()
        nan = np.full(n, np.nan)
        zeros = np.zeros(n, dtype=np.uint32)
        return cls(radar=radar, time_s=time_s, range_m=range_m, azimuth_rad=azimuth_rad,
                   altitude_m=nan if altitude_m is None else altitude_m,
                   target_address=zeros if target_address is None else target_address,
                   track_number=zeros.copy() if track_number is None else track_number,
                   truth_id=np.full(n, -1, np.int32) if truth_id is None else truth_id)

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def select(self, index) -> "PlotTable":
        """Rows by boolean mask or integer index array."""
        return PlotTable(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def sorted_by_time(self) -> "PlotTable":
        return self.select(np.argsort(self.time_s, kind="stable"))

    def with_columns(self, **columns) -> "PlotTable":
        return replace(self, **columns)

    @staticmethod
    def concat(tables: Sequence["PlotTable"]) -> "PlotTable":
        tables = [t for t in tables if len(t)]
        if not tables:
            return PlotTable.empty()
        return PlotTable(**{f.name: np.concatenate([getattr(t, f.name) for t in tables])
                            for f in fields(PlotTable)})

    def for_radar(self, radar_index: int) -> "PlotTable":
        return self.select(self.radar == radar_index)

    @property
    def has_altitude(self) -> np.ndarray:
        return np.isfinite(self.altitude_m)


# Reasons a plot is rejected at the input, in the order they are tested.
REJECT_REASONS = ("nonfinite_time", "nonfinite_range", "negative_range", "nonfinite_azimuth",
                  "azimuth_out_of_range", "altitude_out_of_range")


def validate_plots(time_s, range_m, azimuth_rad, altitude_m, max_range_m=1.0e6):
    """Per-plot input check. Returns (good mask, {reason: count}).

    A plot is kept only if its time, range and azimuth are finite, 0 <= range <= max_range,
    0 <= azimuth < 2 pi, and its altitude is NaN (none) or within [-1 km, 30 km].
    """
    t = np.asarray(time_s, dtype=float)
    r = np.asarray(range_m, dtype=float)
    a = np.asarray(azimuth_rad, dtype=float)
    h = np.asarray(altitude_m, dtype=float)
    tests = (
        ~np.isfinite(t),
        ~np.isfinite(r),
        (r < 0) | (r > max_range_m),
        ~np.isfinite(a),
        (a < 0) | (a >= TWO_PI),
        np.isfinite(h) & ((h < -1000.0) | (h > 30000.0)) | np.isinf(h),
    )
    bad = np.zeros(t.shape, dtype=bool)
    counts = {}
    for reason, test in zip(REJECT_REASONS, tests):
        new = test & ~bad
        counts[reason] = int(np.count_nonzero(new))
        bad |= new
    return ~bad, counts


def bias_table(biases: Sequence[RadarBias]) -> dict:
    return {b.radar_id: b for b in biases}
