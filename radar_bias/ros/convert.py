"""Messages <-> numpy arrays for the nodes (rclpy message classes; no computation here).

Sequence fields of rclpy messages are ``array.array``; converting through the buffer
protocol keeps this O(1) Python work per message, not per plot.
"""
from __future__ import annotations

import array

import numpy as np

from radar_bias.model.types import RadarBias, RadarSite

PLOT_FIELDS = {"time_s": "d", "range_m": "d", "azimuth_rad": "d", "altitude_m": "d",
               "target_address": "I", "track_number": "I"}
_NP = {"d": np.float64, "I": np.uint32}
SITE_FIELDS = ("radar_id", "latitude_deg", "longitude_deg", "height_m", "range_sigma_m",
               "azimuth_sigma_rad", "scan_period_s", "reports_altitude")


def _to_array(values, code):
    out = array.array(code)
    out.frombytes(np.ascontiguousarray(values, dtype=_NP[code]).tobytes())
    return out


def plot_batch_arrays(msg, copy: bool = True) -> dict:
    """PlotBatch -> {field: numpy array} (lengths are NOT checked here). ``copy=False``
    gives read-only views of the message's buffers (they keep the buffers alive)."""
    out = {}
    for name, code in PLOT_FIELDS.items():
        buf = getattr(msg, name)
        a = np.frombuffer(buf, dtype=_NP[code]) if len(buf) else np.zeros(0, _NP[code])
        out[name] = a.copy() if copy else a
    return out


def fill_plot_batch(msg, radar_id: str, columns: dict, stamp=None):
    """Fill a PlotBatch from numpy columns (missing columns: NaN altitude, zero ids)."""
    n = len(columns["time_s"])
    msg.radar_id = radar_id
    msg.header.frame_id = radar_id
    for name, code in PLOT_FIELDS.items():
        col = columns.get(name)
        if col is None:
            col = np.full(n, np.nan) if name == "altitude_m" else np.zeros(n, _NP[code])
        setattr(msg, name, _to_array(col, code))
    if stamp is not None:
        msg.header.stamp = stamp
    elif n:
        t = float(np.nanmax(columns["time_s"]))
        msg.header.stamp.sec = int(np.floor(t))
        msg.header.stamp.nanosec = int(round((t - np.floor(t)) * 1e9)) % 1_000_000_000
    return msg


def sites_from_msg(msg) -> list[RadarSite]:
    return [RadarSite(**{f: getattr(s, f) for f in SITE_FIELDS}) for s in msg.sites]


def fill_sites_msg(msg, site_cls, sites) -> object:
    msg.sites = [site_cls(**{f: getattr(s, f) for f in SITE_FIELDS}) for s in sites]
    return msg


def estimates_from_msg(msg) -> list[RadarBias]:
    return [RadarBias(radar_id=e.radar_id, valid=e.valid, range_offset_m=e.range_offset_m,
                      range_gain=e.range_gain, azimuth_offset_rad=e.azimuth_offset_rad,
                      time_offset_s=e.time_offset_s,
                      covariance=np.asarray(e.covariance, dtype=float).reshape(4, 4),
                      plots_used=e.plots_used) for e in msg.estimates]


def estimates_digest(msg) -> str:
    """A short digest of a BiasEstimateArray's content (method, stamp, every field of every
    estimate): which sample a reader holds, where the stamp does not say (the estimator's
    end marker names its final estimate so). Not of the CDR bytes: their alignment
    padding is not initialised, so the same message serialises to different bytes."""
    import hashlib
    h = hashlib.blake2b(digest_size=8)
    h.update(f"{msg.method}|{msg.header.stamp.sec}|{msg.header.stamp.nanosec}".encode())
    for e in msg.estimates:
        h.update(f"|{e.radar_id}|{bool(e.valid)}|{int(e.plots_used)}|".encode())
        h.update(np.array([e.range_offset_m, e.range_gain, e.azimuth_offset_rad, e.time_offset_s,
                           *e.covariance], dtype="<f8").tobytes())
    return h.hexdigest()


def fill_estimates_msg(msg, estimate_cls, method: str, biases) -> object:
    msg.method = method
    out = []
    for b in biases:
        d = b.to_dict()  # NaN-free by construction
        e = estimate_cls()
        e.radar_id = d["radar_id"]
        e.valid = d["valid"]
        e.range_offset_m = d["range_offset_m"]
        e.range_gain = d["range_gain"]
        e.azimuth_offset_rad = d["azimuth_offset_rad"]
        e.time_offset_s = d["time_offset_s"]
        e.covariance = d["covariance"]
        e.plots_used = d["plots_used"]
        out.append(e)
    msg.estimates = out
    return msg


def message_class(msgtype: str):
    """'pkg/msg/Name' -> the rclpy message class (rosidl_runtime_py is not in the wheels)."""
    import importlib

    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


# ---------------------------------------------------------------- internal track messages
TRACK_PLOT_FIELDS = {"radar_index": "H", "time_s": "d", "range_m": "d", "azimuth_rad": "d",
                     "altitude_m": "d", "target_address": "I", "track_number": "I",
                     "track_id": "q", "east_m": "d", "north_m": "d", "up_m": "d"}
TRACK_SMOOTHED_FIELDS = {"radar_index": "H", "time_s": "d", "range_m": "d", "azimuth_rad": "d",
                         "altitude_m": "d", "target_address": "I", "track_number": "I",
                         "track_id": "q", "aircraft_id": "q", "east_m": "d", "north_m": "d",
                         "up_m": "d", "east_mps": "d", "north_mps": "d", "up_mps": "d",
                         "position_covariance": "d", "smoothed_range_m": "d",
                         "smoothed_azimuth_rad": "d", "smoothed_altitude_m": "d"}
_NP.update({"H": np.uint16, "q": np.int64})


def fill_arrays(msg, spec: dict, columns: dict):
    """Set the array fields named in ``spec`` ({field: array code}) from numpy columns."""
    for name, code in spec.items():
        setattr(msg, name, _to_array(columns[name], code))
    return msg


def read_arrays(msg, spec: dict) -> dict:
    """{field: numpy array} of the array fields in ``spec`` (copies)."""
    return {name: np.frombuffer(getattr(msg, name), dtype=_NP[code]).copy()
            if len(getattr(msg, name)) else np.zeros(0, _NP[code]) for name, code in spec.items()}


def set_frame(msg, frame) -> None:
    msg.frame_latitude_rad = float(frame.lat_rad)
    msg.frame_longitude_rad = float(frame.lon_rad)
    msg.frame_height_m = float(frame.height_m)


def stamp_from_s(stamp, t: float) -> None:
    sec = int(np.floor(t))
    stamp.sec = sec
    stamp.nanosec = min(int(round((t - sec) * 1e9)), 999_999_999)
