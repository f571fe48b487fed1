"""Recorded ADS-B trajectories (OpenSky / ``traffic`` JSON format) as simulation truth.

Input: a JSON list of records (optionally gzip-compressed; JSON-lines accepted too) with
the fields ``timestamp`` (ms since the UNIX epoch, or seconds, or an ISO-8601 string),
``icao24`` (hex Mode S address), ``latitude``, ``longitude`` (deg), ``altitude``
(barometric, ft), and optionally ``onground`` and ``callsign``. Other fields are ignored.

Cleaning (``clean_adsb``), in this order, counted by reason:

1. ``missing``: no finite time, position or altitude;
2. ``onground``: on-ground reports;
3. ``duplicate_time``: a second record of one aircraft at the same time stamp;
4. ``stale``: the position repeats the previous report of that aircraft exactly (the
   transponder did not refresh it, so it is the old position with a new time stamp);
5. ``altitude_bounds``: altitude outside [-1500, 60000] ft;
6. ``altitude_outlier``: more than ``max_altitude_jump_m`` from the running median of
   the aircraft's altitude over ``median_window`` reports;
7. ``position_outlier``: a report reached and left at implied ground speeds both above
   ``max_speed_m_s`` (an isolated jump);
8. ``short_segment``: trajectories are split where two reports are more than
   ``max_gap_s`` apart (never bridged); pieces shorter than ``min_segment_s`` or with
   fewer than 3 reports are dropped.

Altitude is converted from feet to metres. It is a barometric (pressure) altitude; with
``atmosphere`` None it is taken as the height above the WGS-84 ellipsoid as it stands (a
plausible geometric trajectory, the historical behaviour), else as the pressure altitude
on that day and converted to the height above the ellipsoid by
``Atmosphere.height_m`` (ISA hypsometric relation with QNH, temperature deviation and geoid
undulation; radar_bias.model.atmosphere). Radars that report pressure altitude on the same
day then report the aircraft's altitude again, quantised by their own coding: the
physically consistent reading of the recording (docs/design.md section 3 and the data
README).

The recorded altitude is itself quantised (25 ft, held between changes), and the
aircraft's altitude is not: a climb at 9 m/s recorded once a second is a staircase of
7.6-m steps. Taken as the truth, that staircase (linear between the 1-s records) makes a
radar that interrogates at a fixed fraction of the second (an integer scan period over an
aircraft whose azimuth barely moves, every scenario here) report the record of the nearest
second whenever its own coding is at least as fine: an altitude error of (nearest record
time - true time) x vertical rate, constant over the aircraft's climb, not the white
rounding error of real Mode C/S (a smooth altitude sampled at phases that move by
rate x scan period / quantum cycles a scan). So the truth takes the altitude the record was
quantised from (``dequantised_altitude_ft``, ``altitude_smoothing_s``): the local linear
fit of the record over a window of that many seconds, which leaves level flight exactly at
its recorded level and a steady climb on the straight line through the staircase.
"""
from __future__ import annotations

import datetime as _dt
import gzip
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import median_filter

from radar_bias.model.geodesy import WGS84_A
from radar_bias.sim.traffic import TrafficSamples

FEET = 0.3048


@dataclass
class AdsbRecords:
    """ADS-B reports as parallel arrays (one row per report)."""

    time_s: np.ndarray
    icao24: np.ndarray          # str array, lower-case hex
    callsign: np.ndarray        # str array
    latitude_deg: np.ndarray
    longitude_deg: np.ndarray
    altitude_ft: np.ndarray
    onground: np.ndarray        # bool

    def select(self, mask) -> "AdsbRecords":
        return AdsbRecords(**{k: v[mask] for k, v in self.__dict__.items()})

    def __len__(self):
        return len(self.time_s)


def _open_text(path: Path) -> str:
    raw = Path(path).read_bytes()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    return raw.decode("utf-8")


def _timestamps(values) -> np.ndarray:
    """Timestamps -> UNIX seconds: numbers > 1e11 are ms, other numbers s, strings ISO."""
    try:  # fast path: all numeric (or null)
        num = _floats(values)
        return np.where(np.abs(num) > 1e11, num / 1000.0, num)
    except (TypeError, ValueError):
        pass
    out = np.full(len(values), np.nan)
    for i, v in enumerate(values):  # mixed/ISO strings: parse one by one at load time
        if isinstance(v, (int, float)) and v is not None:
            out[i] = float(v) / 1000.0 if abs(v) > 1e11 else float(v)
        elif isinstance(v, str):
            try:
                t = _dt.datetime.fromisoformat(v.replace("Z", "+00:00"))
            except ValueError:
                continue
            if t.tzinfo is None:
                t = t.replace(tzinfo=_dt.timezone.utc)
            out[i] = t.timestamp()
    return out


def _column(records, key, default=None):
    return [r.get(key, default) for r in records]


def _floats(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def read_adsb_json(path) -> AdsbRecords:
    """Read a file of the OpenSky/``traffic`` JSON format into arrays (no cleaning)."""
    text = _open_text(Path(path))
    try:
        records = json.loads(text)
    except json.JSONDecodeError:
        records = [json.loads(line) for line in text.splitlines() if line.strip()]
    if isinstance(records, dict):  # column-oriented {"field": [values]}
        keys = list(records)
        n = len(records[keys[0]]) if keys else 0
        records = [{k: records[k][i] for k in keys} for i in range(n)]
    if not isinstance(records, list):
        raise ValueError(f"{path}: expected a JSON list of ADS-B records")
    for key in ("timestamp", "icao24", "latitude", "longitude", "altitude"):
        if records and all(key not in r for r in records[:1000]):
            raise ValueError(f"{path}: records have no {key!r} field")
    icao = np.array([str(v or "").strip().lower() for v in _column(records, "icao24", "")])
    return AdsbRecords(
        time_s=_timestamps(_column(records, "timestamp")),
        icao24=icao,
        callsign=np.array([str(v or "").strip() for v in _column(records, "callsign", "")]),
        latitude_deg=_floats(_column(records, "latitude")),
        longitude_deg=_floats(_column(records, "longitude")),
        altitude_ft=_floats(_column(records, "altitude")),
        onground=np.array([bool(v) for v in _column(records, "onground", False)]),
    )


def _group_starts(keys: np.ndarray) -> np.ndarray:
    return np.r_[True, keys[1:] != keys[:-1]] if len(keys) else np.zeros(0, bool)


def clean_adsb(rec: AdsbRecords, max_gap_s: float = 20.0, min_segment_s: float = 60.0,
               max_altitude_jump_m: float = 300.0, median_window: int = 15,
               max_speed_m_s: float = 400.0):
    """Clean ADS-B reports (see the module docstring).

    Returns (cleaned records sorted by aircraft then time, segment id per row,
    {reason: rows removed}).
    """
    counts = {}

    def drop(mask_bad, reason):
        nonlocal rec
        counts[reason] = int(np.count_nonzero(mask_bad))
        rec = rec.select(~mask_bad)

    drop(~(np.isfinite(rec.time_s) & np.isfinite(rec.latitude_deg) & np.isfinite(rec.longitude_deg)
           & np.isfinite(rec.altitude_ft) & (rec.icao24 != "")), "missing")
    drop(rec.onground, "onground")
    rec = rec.select(np.lexsort((rec.time_s, rec.icao24)))
    new_ac = _group_starts(rec.icao24)
    same_ac = ~new_ac
    drop(same_ac & np.r_[False, np.diff(rec.time_s) == 0], "duplicate_time")
    same_ac = ~_group_starts(rec.icao24)
    stale = same_ac & np.r_[False, (np.diff(rec.latitude_deg) == 0) & (np.diff(rec.longitude_deg) == 0)]
    drop(stale, "stale")
    drop((rec.altitude_ft < -1500.0) | (rec.altitude_ft > 60000.0), "altitude_bounds")

    # running median of altitude per aircraft (loop over aircraft, not reports)
    alt_m = rec.altitude_ft * FEET
    med = np.empty_like(alt_m)
    bounds = np.r_[np.flatnonzero(_group_starts(rec.icao24)), len(rec)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        med[a:b] = median_filter(alt_m[a:b], size=min(median_window, b - a), mode="nearest")
    drop(np.abs(alt_m - med) > max_altitude_jump_m, "altitude_outlier")

    # isolated position jumps: implied speed to the previous and the next report too high
    same_ac = ~_group_starts(rec.icao24)
    lat = np.radians(rec.latitude_deg)
    lon = np.radians(rec.longitude_deg)
    dist = WGS84_A * np.hypot(np.diff(lat), np.diff(lon) * np.cos(0.5 * (lat[1:] + lat[:-1])))
    speed = np.where(same_ac[1:], dist / np.maximum(np.diff(rec.time_s), 1e-3), 0.0)
    fast_in = np.r_[False, speed > max_speed_m_s]
    fast_out = np.r_[speed > max_speed_m_s, False]
    drop(fast_in & fast_out, "position_outlier")

    # segments: split at aircraft changes and long gaps; drop short pieces
    seg_start = _group_starts(rec.icao24) | np.r_[True, np.diff(rec.time_s) > max_gap_s]
    segment = np.cumsum(seg_start) - 1
    if len(rec):
        first = np.flatnonzero(seg_start)
        last = np.r_[first[1:], len(rec)] - 1
        span = rec.time_s[last] - rec.time_s[first]
        size = last - first + 1
        keep_seg = (span >= min_segment_s) & (size >= 3)
        keep = keep_seg[segment]
        counts["short_segment"] = int(np.count_nonzero(~keep))
        rec = rec.select(keep)
        segment = np.cumsum(_group_starts(segment[keep])) - 1 if keep.any() else segment[keep]
    else:
        counts["short_segment"] = 0
    return rec, segment.astype(np.int64), counts


def dequantised_altitude_ft(time_s, altitude_ft, segment, window_s: float) -> np.ndarray:
    """The altitude a quantised record was taken from: at each report, the value at its
    time of the least-squares line through the segment's reports within +-window_s / 2,

        a_hat(t_k) = mean(a) + cov(t, a) / var(t) (t_k - mean(t))   (over |t_j - t_k| <= w/2)

    (the mean alone where the window holds a single time). Exact on level flight and on
    a straight climb; a level-off's corner is rounded over the window (vertical
    acceleration rate / window). ``segment`` (n,): the reports' segment labels, sorted by
    segment then time (``clean_adsb``); windows never cross segments. ``window_s`` <= 0:
    the record unchanged."""
    t = np.asarray(time_s, dtype=float)
    a = np.asarray(altitude_ft, dtype=float)
    if window_s <= 0 or t.size == 0:
        return a.copy()
    seg = np.asarray(segment)
    # times made strictly separate per segment, so one sorted array serves all windows
    span = (t.max() - t.min()) + 10.0 * window_s + 1.0
    _, seg_rank = np.unique(seg, return_inverse=True)
    key = seg_rank * span + (t - t.min())
    if np.any(np.diff(key) < 0):
        raise ValueError("dequantised_altitude_ft: reports must be sorted by segment, then time")
    lo = np.searchsorted(key, key - 0.5 * window_s, side="left")
    hi = np.searchsorted(key, key + 0.5 * window_s, side="right")
    tc = t - t.mean()           # centred: the sums below stay well conditioned

    def window_sum(v):
        c = np.concatenate([[0.0], np.cumsum(v)])
        return c[hi] - c[lo]
    n = (hi - lo).astype(float)
    st, sa = window_sum(tc), window_sum(a)
    stt, sta = window_sum(tc * tc), window_sum(tc * a)
    mt, ma = st / n, sa / n
    var_t = stt / n - mt * mt
    cov_ta = sta / n - mt * ma
    slope = np.where(var_t > 1e-9, cov_ta / np.where(var_t > 1e-9, var_t, 1.0), 0.0)
    return ma + slope * (tc - mt)


def records_to_traffic(rec: AdsbRecords, segment: np.ndarray, atmosphere=None,
                       altitude_smoothing_s: float = 0.0) -> TrafficSamples:
    """Cleaned records -> TrafficSamples (aircraft index = rank of icao24); ``atmosphere``
    (an ``Atmosphere``): the recorded altitude is pressure altitude on that day;
    ``altitude_smoothing_s`` > 0: the altitude is the record dequantised over that window
    (``dequantised_altitude_ft``, module docstring)."""
    icaos, aircraft = np.unique(rec.icao24, return_inverse=True)
    address = np.array([int(a, 16) & 0xFFFFFF if all(c in "0123456789abcdef" for c in a) else 0
                        for a in icaos], dtype=np.uint32)
    callsign = []
    for i in range(len(icaos)):
        names = rec.callsign[aircraft == i]
        names = names[names != ""]
        callsign.append(str(names[0]) if len(names) else "")
    altitude_m = dequantised_altitude_ft(rec.time_s, rec.altitude_ft, segment, altitude_smoothing_s) * FEET
    height_m = altitude_m if atmosphere is None else atmosphere.height_m(altitude_m)
    return TrafficSamples.from_geodetic(aircraft, segment, rec.time_s, np.radians(rec.latitude_deg),
                                        np.radians(rec.longitude_deg), height_m, address, callsign)


def load_adsb(path, max_gap_s: float = 20.0, min_segment_s: float = 60.0,
              max_altitude_jump_m: float = 300.0, report: dict | None = None,
              atmosphere=None, altitude_smoothing_s: float = 0.0) -> TrafficSamples:
    """Read and clean an ADS-B JSON file; ``report`` (a dict) receives the removal counts;
    ``atmosphere``, ``altitude_smoothing_s``: see ``records_to_traffic``."""
    rec = read_adsb_json(path)
    n_in = len(rec)
    rec, segment, counts = clean_adsb(rec, max_gap_s=max_gap_s, min_segment_s=min_segment_s,
                                      max_altitude_jump_m=max_altitude_jump_m)
    if report is not None:
        report.update(counts, records_in=n_in, records_kept=len(rec))
    return records_to_traffic(rec, segment, atmosphere, altitude_smoothing_s)


def resample(traffic: TrafficSamples, step_s: float) -> TrafficSamples:
    """Linear interpolation of each segment onto a regular grid (multiples of step_s)
    inside the segment; never across segments (gaps stay gaps)."""
    starts = np.flatnonzero(np.r_[True, traffic.segment[1:] != traffic.segment[:-1]]) if len(traffic) else []
    stops = np.r_[starts[1:], len(traffic)] if len(traffic) else []
    parts = {k: [] for k in ("aircraft", "segment", "time_s", "ecef", "height_m")}
    for a, b in zip(starts, stops):
        t = traffic.time_s[a:b]
        grid = np.arange(np.ceil(t[0] / step_s) * step_s, t[-1] + 1e-9, step_s)
        if len(grid) < 2:
            continue
        parts["time_s"].append(grid)
        parts["ecef"].append(np.stack([np.interp(grid, t, traffic.ecef[a:b, j]) for j in range(3)],
                                      axis=-1))
        parts["height_m"].append(np.interp(grid, t, traffic.height_m[a:b]))
        parts["aircraft"].append(np.full(len(grid), traffic.aircraft[a]))
        parts["segment"].append(np.full(len(grid), traffic.segment[a]))
    if not parts["time_s"]:
        return traffic.select_samples(np.zeros(len(traffic), bool))
    return TrafficSamples(np.concatenate(parts["aircraft"]).astype(np.int32),
                          np.concatenate(parts["segment"]).astype(np.int64),
                          np.concatenate(parts["time_s"]), np.concatenate(parts["ecef"]),
                          np.concatenate(parts["height_m"]), traffic.address, traffic.callsign)


def interpolate(traffic: TrafficSamples, aircraft: int, time_s) -> np.ndarray:
    """ECEF position of one aircraft at the given times, NaN outside its segments (so a
    gap longer than the cleaning's max_gap_s is never bridged)."""
    time_s = np.asarray(time_s, dtype=float)
    out = np.full(time_s.shape + (3,), np.nan)
    rows = np.flatnonzero(traffic.aircraft == aircraft)
    if len(rows) == 0:
        return out
    seg = traffic.segment[rows]
    for s in np.unique(seg):
        r = rows[seg == s]
        t = traffic.time_s[r]
        inside = (time_s >= t[0]) & (time_s <= t[-1])
        for j in range(3):
            out[inside, j] = np.interp(time_s[inside], t, traffic.ecef[r, j])
    return out
