"""Scenario bags: rosbag2 directories written and read with ``rosbags`` (no rclpy).

Bag layout (the contract of docs/design.md section 4, plus the simulator's truth topics):

| topic | type | messages |
|---|---|---|
| ``/radar/sites`` | radar_bias_msgs/msg/RadarSiteArray | one, before every plot |
| ``/bias/truth`` | radar_bias_msgs/msg/BiasEstimateArray | one, method "truth": the constant part of the true biases |
| ``/radar/<radar_id>/plots`` | radar_bias_msgs/msg/PlotBatch | one per antenna sector (1/``sectors_per_scan`` of a revolution) holding plots; empty sectors are skipped |
| ``/truth/<radar_id>/plots`` | radar_bias_msgs/msg/PlotBatch | one per plot message, same stamp, same array order |

* A PlotBatch's ``header.stamp`` is its newest (reported) plot time and
  ``header.frame_id`` its radar_id; the bag timestamp of a message is its header stamp.
  Messages are in time order, and plots in time order within each topic.
* Plot topics carry reported values (biases and noise applied). Primary radars report
  ``altitude_m`` NaN and ``target_address`` 0; ``track_number`` is 0 (raw plots).
* Truth topics, row by row parallel to the plot message: ``time_s`` = true detection time,
  ``range_m``/``azimuth_rad`` = true slant range/azimuth from that radar (WGS-84, ENU at
  the antenna), ``altitude_m`` = true height above the ellipsoid, ``target_address`` = true
  Mode S address, ``track_number`` = aircraft index + 1. Clutter rows: NaN, 0, 0.
* ``/radar/sites`` and ``/bias/truth`` are stamped 1 ms before the first plot (or at
  the scenario start if earlier).
* Bag metadata ``custom_data["radar_bias/scenario"]`` holds the scenario configuration
  as JSON (so the spatially varying bias field can be rebuilt:
  ``sim.scenario_bag.read_scenario_bag``); ``radar_bias/seed``, ``radar_bias/start_time_s``,
  ``radar_bias/end_time_s``, ``radar_bias/sectors_per_scan`` likewise (strings).

Message types come from the ``.msg`` files of ``radar_bias_msgs`` (one definition):
``$RADAR_BIAS_MSG_DIR``, else ``msg_defs/msg`` of this repository, else
``$AMENT_PREFIX_PATH/*/share/radar_bias_msgs/msg``.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from radar_bias.model.types import PlotTable, RadarBias, RadarSite

PACKAGE = "radar_bias_msgs"
MSG_NAMES = ("RadarSite", "RadarSiteArray", "PlotBatch", "BiasEstimate", "BiasEstimateArray")
PLOT_BATCH = f"{PACKAGE}/msg/PlotBatch"
SITE_ARRAY = f"{PACKAGE}/msg/RadarSiteArray"
BIAS_ARRAY = f"{PACKAGE}/msg/BiasEstimateArray"
SITES_TOPIC = "/radar/sites"
TRUTH_BIAS_TOPIC = "/bias/truth"
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}


def plots_topic(radar_id: str) -> str:
    return f"/radar/{radar_id}/plots"


def truth_plots_topic(radar_id: str) -> str:
    return f"/truth/{radar_id}/plots"


# ---------------------------------------------------------------------------------------
def msg_dir() -> Path:
    """Directory holding the contract .msg files (see module docstring for the order)."""
    env = os.environ.get("RADAR_BIAS_MSG_DIR")
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[2] / "msg_defs" / "msg")
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / PACKAGE / "msg")
    for c in candidates:
        if (c / "PlotBatch.msg").is_file():
            return c
    raise FileNotFoundError(f"radar_bias_msgs .msg files not found in {[str(c) for c in candidates]}")


@functools.lru_cache(maxsize=None)
def _typestore_for(directory: str):
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name in MSG_NAMES:
        text = (Path(directory) / f"{name}.msg").read_text()
        types.update(get_types_from_msg(text, f"{PACKAGE}/msg/{name}"))
    store.register(types)
    return store


def typestore():
    """rosbags Typestore: ROS 2 Jazzy + the radar_bias_msgs types from their .msg files."""
    return _typestore_for(str(msg_dir()))


# ---------------------------------------------------------------------------------------
# messages <-> arrays
def _stamp(store, time_s: float):
    ns = int(round(float(time_s) * 1e9))
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                      nanosec=ns % 1_000_000_000)


def _header(store, time_s: float, frame_id: str = ""):
    return store.types["std_msgs/msg/Header"](stamp=_stamp(store, time_s), frame_id=frame_id)


def stamp_to_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def plot_batch_msg(radar_id: str, time_s, range_m, azimuth_rad, altitude_m, target_address,
                   track_number, stamp_s: float | None = None, store=None):
    """A PlotBatch from arrays; stamp defaults to the newest time (NaN ignored)."""
    store = store or typestore()
    time_s = np.asarray(time_s, dtype=np.float64)
    if stamp_s is None:
        stamp_s = float(np.nanmax(time_s)) if np.isfinite(time_s).any() else 0.0
    return store.types[PLOT_BATCH](
        header=_header(store, stamp_s, radar_id), radar_id=radar_id,
        time_s=np.ascontiguousarray(time_s),
        range_m=np.ascontiguousarray(range_m, dtype=np.float64),
        azimuth_rad=np.ascontiguousarray(azimuth_rad, dtype=np.float64),
        altitude_m=np.ascontiguousarray(altitude_m, dtype=np.float64),
        target_address=np.ascontiguousarray(target_address, dtype=np.uint32),
        track_number=np.ascontiguousarray(track_number, dtype=np.uint32))


def plots_to_msg(plots: PlotTable, site: RadarSite, stamp_s: float | None = None, store=None):
    """PlotBatch from the rows of a PlotTable (all of one radar, ``site``)."""
    return plot_batch_msg(site.radar_id, plots.time_s, plots.range_m, plots.azimuth_rad,
                          plots.altitude_m, plots.target_address, plots.track_number,
                          stamp_s, store)


def msg_to_arrays(msg) -> dict:
    """PlotBatch -> dict of numpy arrays (PlotBatch field names) + radar_id + stamp_s."""
    return {"radar_id": msg.radar_id, "stamp_s": stamp_to_s(msg.header.stamp),
            "time_s": np.asarray(msg.time_s, dtype=np.float64),
            "range_m": np.asarray(msg.range_m, dtype=np.float64),
            "azimuth_rad": np.asarray(msg.azimuth_rad, dtype=np.float64),
            "altitude_m": np.asarray(msg.altitude_m, dtype=np.float64),
            "target_address": np.asarray(msg.target_address, dtype=np.uint32),
            "track_number": np.asarray(msg.track_number, dtype=np.uint32)}


def msg_to_plots(msg, radar_index: int) -> PlotTable:
    """PlotBatch -> PlotTable with the given radar index (truth_id -1)."""
    a = msg_to_arrays(msg)
    return PlotTable.from_arrays(radar=radar_index, time_s=a["time_s"], range_m=a["range_m"],
                                 azimuth_rad=a["azimuth_rad"], altitude_m=a["altitude_m"],
                                 target_address=a["target_address"], track_number=a["track_number"])


_SITE_FIELDS = [f.name for f in dataclasses.fields(RadarSite)]


def sites_to_msg(sites, stamp_s: float = 0.0, store=None):
    store = store or typestore()
    site_t = store.types[f"{PACKAGE}/msg/RadarSite"]
    return store.types[SITE_ARRAY](
        header=_header(store, stamp_s),
        sites=[site_t(**{k: getattr(s, k) for k in _SITE_FIELDS}) for s in sites])


def msg_to_sites(msg) -> list:
    return [RadarSite(**{k: getattr(s, k) for k in _SITE_FIELDS}) for s in msg.sites]


def biases_to_msg(biases, method: str, stamp_s: float = 0.0, store=None):
    store = store or typestore()
    est_t = store.types[f"{PACKAGE}/msg/BiasEstimate"]
    ests = []
    for b in biases:
        d = b.to_dict()
        d["covariance"] = np.asarray(d["covariance"], dtype=np.float64)
        ests.append(est_t(**d))
    return store.types[BIAS_ARRAY](header=_header(store, stamp_s), method=method, estimates=ests)


def msg_to_biases(msg) -> list:
    return [RadarBias.from_dict({"radar_id": e.radar_id, "valid": e.valid,
                                 "range_offset_m": e.range_offset_m, "range_gain": e.range_gain,
                                 "azimuth_offset_rad": e.azimuth_offset_rad,
                                 "time_offset_s": e.time_offset_s,
                                 "covariance": np.asarray(e.covariance), "plots_used": e.plots_used})
            for e in msg.estimates]


def serialize(msg, msgtype: str, store=None) -> bytes:
    return bytes((store or typestore()).serialize_cdr(msg, msgtype))


def deserialize(raw, msgtype: str, store=None):
    return (store or typestore()).deserialize_cdr(raw, msgtype)


# ---------------------------------------------------------------------------------------
def _qos_latched():
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    zero = QosTime(0, 0)
    return [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                zero, zero, QosLiveliness.AUTOMATIC, zero, False)]


def _jsonable(obj):
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def truth_geometry(scenario, radar_index: int, rows=slice(None)):
    """True (range, azimuth, height) of a radar's plots from ``true_ecef`` (NaN clutter)."""
    from radar_bias.model.geodesy import ecef_to_geodetic
    x = scenario.true_ecef[rows]
    r, az, _ = scenario.sites[radar_index].geometry().ecef_to_polar(x)
    _, _, h = ecef_to_geodetic(x)
    return r, az, h


def write_scenario_bag(path, scenario, storage: str = "sqlite3", seed: int | None = None) -> dict:
    """Write a SimulatedScenario as a rosbag2 directory (layout: module docstring).

    ``path`` must not exist. Returns {topic: message count}.
    """
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {sorted(STORAGES)}")
    store = typestore()
    plots = scenario.plots
    first = float(np.min(plots.time_s)) if len(plots) else scenario.start_time_s
    meta_stamp = min(first - 1e-3, scenario.start_time_s)

    # every message, as (timestamp_ns, order, topic, msgtype, raw) before sorting by time
    pending = [(meta_stamp, 0, SITES_TOPIC, SITE_ARRAY,
                serialize(sites_to_msg(scenario.sites, meta_stamp, store), SITE_ARRAY, store)),
               (meta_stamp, 1, TRUTH_BIAS_TOPIC, BIAS_ARRAY,
                serialize(biases_to_msg(scenario.true_biases, "truth", meta_stamp, store),
                          BIAS_ARRAY, store))]
    for i, site in enumerate(scenario.sites):
        rows = plots.radar == i
        true_r, true_az, true_h = truth_geometry(scenario, i, rows)
        truth_id = plots.truth_id[rows]
        is_target = truth_id >= 0
        true_addr = np.where(is_target, scenario.aircraft_address[np.maximum(truth_id, 0)], 0)
        true_track = np.where(is_target, truth_id + 1, 0)
        true_t = scenario.true_time_s[rows]
        base = np.flatnonzero(rows)[0] if rows.any() else 0
        for a, b in scenario.sector_slices(i):
            part = plots.select(slice(a, b))
            stamp = float(part.time_s.max())
            pending.append((stamp, 2 + 2 * i, plots_topic(site.radar_id), PLOT_BATCH,
                            serialize(plots_to_msg(part, site, stamp, store), PLOT_BATCH, store)))
            s = slice(a - base, b - base)
            truth_msg = plot_batch_msg(site.radar_id, true_t[s], true_r[s], true_az[s], true_h[s],
                                       true_addr[s], true_track[s], stamp, store)
            pending.append((stamp, 3 + 2 * i, truth_plots_topic(site.radar_id), PLOT_BATCH,
                            serialize(truth_msg, PLOT_BATCH, store)))
    pending.sort(key=lambda m: (m[0], m[1]))

    counts = {}
    writer = Writer(Path(path), version=9, storage_plugin=STORAGES[storage])
    if scenario.config is not None:
        writer.set_custom_data("radar_bias/scenario", json.dumps(_jsonable(scenario.config)))
    if seed is not None:
        writer.set_custom_data("radar_bias/seed", str(int(seed)))
    writer.set_custom_data("radar_bias/start_time_s", repr(float(scenario.start_time_s)))
    writer.set_custom_data("radar_bias/end_time_s", repr(float(scenario.end_time_s)))
    writer.set_custom_data("radar_bias/sectors_per_scan", str(int(scenario.sectors_per_scan)))
    writer.open()
    try:
        conns = {}
        for topic, msgtype in dict.fromkeys((m[2], m[3]) for m in pending):
            qos = _qos_latched() if topic in (SITES_TOPIC, TRUTH_BIAS_TOPIC) else ()
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store,
                                                 offered_qos_profiles=qos)
        for stamp, _, topic, _, raw in pending:
            writer.write(conns[topic], int(round(stamp * 1e9)), raw)
            counts[topic] = counts.get(topic, 0) + 1
    finally:
        writer.close()
    return counts


# ---------------------------------------------------------------------------------------
def iter_raw(path, topics=None):
    """Yield (topic, msgtype, timestamp_ns, raw CDR bytes) in bag time order."""
    with Reader(Path(path)) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, timestamp, raw in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, timestamp, raw


def bag_custom_data(path) -> dict:
    """The ``custom_data`` mapping of a rosbag2 directory's metadata.yaml ({} if none)."""
    import yaml
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        return {}
    info = yaml.safe_load(meta.read_text()).get("rosbag2_bagfile_information", {})
    return dict(info.get("custom_data") or {})


@dataclass
class BagTruth:
    """Per-plot truth from the /truth/ topics, parallel to BagContents.plots (NaN/0 for
    clutter): true time, true range/azimuth from the plot's radar, true height, address,
    aircraft index (-1 clutter) and the true ECEF position."""

    time_s: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    height_m: np.ndarray
    address: np.ndarray
    aircraft: np.ndarray
    ecef: np.ndarray


@dataclass
class BagContents:
    sites: list
    plots: PlotTable                  # per radar (site order) in time order
    truth_biases: list | None
    truth: BagTruth | None
    batch_sizes: dict                 # radar_id -> plots per PlotBatch message
    custom: dict                      # bag custom_data
    config: object | None = None      # ScenarioConfig, filled by sim.scenario_bag.read_scenario_bag
    bias_field: object | None = None  # varying bias part, likewise

    def for_radar(self, radar_id: str) -> PlotTable:
        return self.plots.for_radar([s.radar_id for s in self.sites].index(radar_id))


def read_bag(path) -> BagContents:
    """Read a scenario (or any contract) bag into arrays."""
    store = typestore()
    sites, truth_biases = None, None
    plot_parts, truth_parts = {}, {}
    custom = {}
    with Reader(Path(path)) as reader:
        custom = bag_custom_data(path)
        for conn, _, raw in reader.messages():
            topic = conn.topic
            if topic == SITES_TOPIC and sites is None:
                sites = msg_to_sites(store.deserialize_cdr(raw, conn.msgtype))
            elif topic == TRUTH_BIAS_TOPIC and truth_biases is None:
                truth_biases = msg_to_biases(store.deserialize_cdr(raw, conn.msgtype))
            elif conn.msgtype == PLOT_BATCH and topic.startswith("/radar/") and topic.endswith("/plots"):
                msg = store.deserialize_cdr(raw, conn.msgtype)
                plot_parts.setdefault(msg.radar_id, []).append(msg_to_arrays(msg))
            elif conn.msgtype == PLOT_BATCH and topic.startswith("/truth/"):
                msg = store.deserialize_cdr(raw, conn.msgtype)
                truth_parts.setdefault(msg.radar_id, []).append(msg_to_arrays(msg))
    if sites is None:
        raise ValueError(f"{path}: no {SITES_TOPIC} message")
    ids = [s.radar_id for s in sites]
    unknown = set(plot_parts) - set(ids)
    if unknown:
        raise ValueError(f"{path}: plots of radars not in {SITES_TOPIC}: {sorted(unknown)}")

    cols = ("time_s", "range_m", "azimuth_rad", "altitude_m", "target_address", "track_number")

    def gather(parts, i, rid):
        msgs = parts.get(rid, [])
        out = {c: np.concatenate([m[c] for m in msgs]) if msgs else np.zeros(0) for c in cols}
        out["radar"] = np.full(len(out["time_s"]), i, np.int16)
        return out

    plot_cols = [gather(plot_parts, i, rid) for i, rid in enumerate(ids)]
    have_truth = bool(truth_parts)
    truth_cols = [gather(truth_parts, i, rid) for i, rid in enumerate(ids)] if have_truth else None
    merged = {c: np.concatenate([p[c] for p in plot_cols]) for c in cols + ("radar",)}
    truth = None
    truth_id = np.full(len(merged["time_s"]), -1, np.int32)
    if have_truth:
        tm = {c: np.concatenate([p[c] for p in truth_cols]) for c in cols + ("radar",)}
        if len(tm["time_s"]) != len(merged["time_s"]):
            raise ValueError(f"{path}: truth topics are not parallel to the plot topics")
        truth_id = tm["track_number"].astype(np.int64) - 1
        ecef = np.full((len(truth_id), 3), np.nan)
        for i, site in enumerate(sites):
            rows = (tm["radar"] == i) & (truth_id >= 0)
            if rows.any():
                ecef[rows] = site.geometry().plot_to_ecef(tm["range_m"][rows], tm["azimuth_rad"][rows],
                                                         tm["altitude_m"][rows])
        truth = BagTruth(time_s=tm["time_s"], range_m=tm["range_m"], azimuth_rad=tm["azimuth_rad"],
                         height_m=tm["altitude_m"], address=tm["target_address"],
                         aircraft=truth_id.astype(np.int32), ecef=ecef)
    plots = PlotTable(radar=merged["radar"], time_s=merged["time_s"], range_m=merged["range_m"],
                      azimuth_rad=merged["azimuth_rad"], altitude_m=merged["altitude_m"],
                      target_address=merged["target_address"].astype(np.uint32),
                      track_number=merged["track_number"].astype(np.uint32),
                      truth_id=truth_id.astype(np.int32))
    return BagContents(sites=sites, plots=plots, truth_biases=truth_biases, truth=truth,
                       batch_sizes={rid: [len(m["time_s"]) for m in plot_parts.get(rid, [])]
                                    for rid in ids},
                       custom=custom)
