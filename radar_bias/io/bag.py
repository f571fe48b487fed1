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
MSG_NAMES = ("RadarSite", "RadarSiteArray", "PlotBatch", "BiasEstimate", "BiasEstimateArray",
             "AsterixRecords")     # the last is internal (ASTERIX records beside the plots)
PLOT_BATCH = f"{PACKAGE}/msg/PlotBatch"
ASTERIX_RECORDS = f"{PACKAGE}/msg/AsterixRecords"
SITE_ARRAY = f"{PACKAGE}/msg/RadarSiteArray"
BIAS_ARRAY = f"{PACKAGE}/msg/BiasEstimateArray"
SITES_TOPIC = "/radar/sites"
TRUTH_BIAS_TOPIC = "/bias/truth"
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}


def plots_topic(radar_id: str) -> str:
    return f"/radar/{radar_id}/plots"


def truth_plots_topic(radar_id: str) -> str:
    return f"/truth/{radar_id}/plots"


def asterix_records_topic(radar_id: str) -> str:
    return f"/asterix/{radar_id}/records"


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
    from radar_bias.io.cdr import encode_plot_batch

    for i, site in enumerate(scenario.sites):
        rows = plots.radar == i
        true_r, true_az, true_h = truth_geometry(scenario, i, rows)
        truth_id = plots.truth_id[rows]
        is_target = truth_id >= 0
        true_addr = np.where(is_target, scenario.aircraft_address[np.maximum(truth_id, 0)], 0)
        true_track = np.where(is_target, truth_id + 1, 0)
        true_t = scenario.true_time_s[rows]
        base = np.flatnonzero(rows)[0] if rows.any() else 0
        # each sector's message written straight from slices of the radar's columns
        # (io.cdr.encode_plot_batch: the bytes a serialised message object would have)
        rid = site.radar_id
        f_plot = np.stack([plots.time_s[rows], plots.range_m[rows], plots.azimuth_rad[rows],
                           plots.altitude_m[rows]])
        u_plot = np.stack([plots.target_address[rows], plots.track_number[rows]]).astype(np.uint32)
        f_true = np.stack([true_t, true_r, true_az, true_h])
        u_true = np.stack([true_addr, true_track]).astype(np.uint32)
        topic, truth_topic = plots_topic(rid), truth_plots_topic(rid)
        for a, b in scenario.sector_slices(i):
            s = slice(a - base, b - base)
            stamp = float(f_plot[0, s].max())
            ns = int(round(stamp * 1e9))
            sec, nsec = ns // 1_000_000_000, ns % 1_000_000_000
            pending.append((stamp, 2 + 2 * i, topic, PLOT_BATCH,
                            encode_plot_batch(rid, sec, nsec, rid, f_plot[:, s], u_plot[:, s])))
            pending.append((stamp, 3 + 2 * i, truth_topic, PLOT_BATCH,
                            encode_plot_batch(rid, sec, nsec, rid, f_true[:, s], u_true[:, s])))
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


def asterix_records_msg(radar_id: str, stamp_s: float, records: bytes, record_end, trailer: bytes = b"",
                        category: int = 48, store=None):
    """An AsterixRecords message (the original records beside a PlotBatch)."""
    store = store or typestore()
    return store.types[ASTERIX_RECORDS](
        header=_header(store, stamp_s, radar_id), radar_id=radar_id, category=int(category),
        records=np.frombuffer(records, np.uint8).copy(),
        record_end=np.ascontiguousarray(record_end if record_end is not None else [], dtype=np.uint32),
        trailer=np.frombuffer(trailer, np.uint8).copy())


def write_contract_bag(path, sites, batches, storage: str = "sqlite3", records=None,
                       custom: dict | None = None) -> dict:
    """Write a contract bag: ``/radar/sites`` (stamped 1 ms before the first plot) and one
    ``/radar/<id>/plots`` message per batch, in time order. ``batches`` are (radar_id,
    {PlotBatch field: array}) pairs; ``records``, if given, is parallel to them: raw
    AsterixRecords CDR bytes (or None) written to ``/asterix/<id>/records`` with the same
    timestamp. ``path`` must not exist. Returns {topic: message count}."""
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {sorted(STORAGES)}")
    store = typestore()
    stamps = [float(np.max(a["time_s"])) for _, a in batches]
    first = min((float(np.min(a["time_s"])) for _, a in batches if len(a["time_s"])), default=0.0)
    meta = first - 1e-3
    pending = [(meta, 0, SITES_TOPIC, SITE_ARRAY, serialize(sites_to_msg(sites, meta, store), SITE_ARRAY, store))]
    for k, ((rid, a), stamp) in enumerate(zip(batches, stamps)):
        msg = plot_batch_msg(rid, a["time_s"], a["range_m"], a["azimuth_rad"], a["altitude_m"],
                             a["target_address"], a["track_number"], stamp, store)
        pending.append((stamp, 1 + 2 * k, plots_topic(rid), PLOT_BATCH, serialize(msg, PLOT_BATCH, store)))
        if records is not None and records[k] is not None:
            pending.append((stamp, 2 + 2 * k, asterix_records_topic(rid), ASTERIX_RECORDS, records[k]))
    pending.sort(key=lambda m: (m[0], m[1]))
    counts = {}
    writer = Writer(Path(path), version=9, storage_plugin=STORAGES[storage])
    for k, v in (custom or {}).items():
        writer.set_custom_data(k, str(v))
    writer.open()
    try:
        conns = {}
        for topic, msgtype in dict.fromkeys((m[2], m[3]) for m in pending):
            qos = _qos_latched() if topic == SITES_TOPIC else ()
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store, offered_qos_profiles=qos)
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


class BagTruth:
    """Per-plot truth from the /truth/ topics, parallel to BagContents.plots (NaN/0 for
    clutter): true time, true range/azimuth from the plot's radar, true height, address,
    aircraft index (-1 clutter), and the true ECEF position (``ecef``: computed from the
    plot's site, range, azimuth and height on first use, then kept)."""

    def __init__(self, time_s, range_m, azimuth_rad, height_m, address, aircraft, radar=None,
                 sites=None, ecef=None):
        self.time_s, self.range_m, self.azimuth_rad = time_s, range_m, azimuth_rad
        self.height_m, self.address, self.aircraft = height_m, address, aircraft
        self.radar, self.sites = radar, sites
        if ecef is not None:
            self._ecef = ecef

    @property
    def ecef(self) -> np.ndarray:
        try:
            return self._ecef
        except AttributeError:
            pass
        ecef = np.full((len(self.aircraft), 3), np.nan)
        for i, site in enumerate(self.sites or []):
            rows = (self.radar == i) & (self.aircraft >= 0)
            if rows.any():
                ecef[rows] = site.geometry().plot_to_ecef(self.range_m[rows], self.azimuth_rad[rows],
                                                         self.height_m[rows])
        self._ecef = ecef
        return ecef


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
    bad_batches: int = 0              # PlotBatch messages skipped (malformed, unequal arrays)

    def for_radar(self, radar_id: str) -> PlotTable:
        return self.plots.for_radar([s.radar_id for s in self.sites].index(radar_id))


class _Columns:
    """The plot messages of one topic kind, per radar: each PlotBatch read as views into
    its CDR bytes (``io.cdr.PlotBatchView``: no message object, no copy per message) and
    concatenated once per radar at the end."""

    def __init__(self):
        self.floats, self.uints = {}, {}

    def add(self, radar_id, view) -> None:
        self.floats.setdefault(radar_id, []).append(view.floats())
        self.uints.setdefault(radar_id, []).append(view.uints())

    def sizes(self, radar_id) -> list:
        return [f.shape[1] for f in self.floats.get(radar_id, [])]

    def gather(self, ids):
        """(float64 (4, N), uint32 (2, N), radar int16 (N,)) over the radars in site order."""
        f_parts, u_parts, r_parts = [], [], []
        for i, rid in enumerate(ids):
            fl = self.floats.pop(rid, [])
            if fl:
                f_parts.append(np.concatenate(fl, axis=1))
                u_parts.append(np.concatenate(self.uints.pop(rid), axis=1))
                r_parts.append(np.full(f_parts[-1].shape[1], i, np.int16))
        if not f_parts:
            return np.zeros((4, 0)), np.zeros((2, 0), np.uint32), np.zeros(0, np.int16)
        return np.concatenate(f_parts, axis=1), np.concatenate(u_parts, axis=1), np.concatenate(r_parts)


def read_bag(path, truth: bool = True) -> BagContents:
    """Read a scenario (or any contract) bag into arrays.

    PlotBatch messages are read as views into their CDR bytes (``io.cdr.PlotBatchView``),
    not deserialised into message objects; one whose arrays differ in length (or whose
    bytes are malformed) is skipped and counted in ``bad_batches``. ``truth=False`` leaves
    the /truth/ plot topics unread (``truth`` None, ``plots.truth_id`` -1): what
    ``radar-bias estimate`` needs, at half the reading.
    """
    from radar_bias.io.cdr import PlotBatchView

    store = typestore()
    sites, truth_biases = None, None
    plot_cols, truth_cols = _Columns(), _Columns()
    bad = 0
    custom = bag_custom_data(path)
    with Reader(Path(path)) as reader:
        conns = []
        for c in reader.connections:
            is_truth = c.msgtype == PLOT_BATCH and c.topic.startswith("/truth/")
            if c.topic in (SITES_TOPIC, TRUTH_BIAS_TOPIC) or (is_truth and truth) or (
                    c.msgtype == PLOT_BATCH and c.topic.startswith("/radar/") and c.topic.endswith("/plots")):
                conns.append(c)
        for conn, _, raw in reader.messages(connections=conns):
            topic = conn.topic
            if topic == SITES_TOPIC:
                if sites is None:
                    sites = msg_to_sites(store.deserialize_cdr(raw, conn.msgtype))
                continue
            if topic == TRUTH_BIAS_TOPIC:
                if truth_biases is None:
                    truth_biases = msg_to_biases(store.deserialize_cdr(raw, conn.msgtype))
                continue
            try:
                view = PlotBatchView(raw)
            except ValueError:
                bad += 1
                continue
            if view.n is None:
                bad += 1
                continue
            (truth_cols if topic.startswith("/truth/") else plot_cols).add(view.radar_id, view)
    if sites is None:
        raise ValueError(f"{path}: no {SITES_TOPIC} message")
    ids = [s.radar_id for s in sites]
    unknown = set(plot_cols.floats) - set(ids)
    if unknown:
        raise ValueError(f"{path}: plots of radars not in {SITES_TOPIC}: {sorted(unknown)}")
    batch_sizes = {rid: plot_cols.sizes(rid) for rid in ids}
    have_truth = bool(truth_cols.floats)
    floats, uints, radar = plot_cols.gather(ids)
    truth_out = None
    truth_id = np.full(radar.shape[0], -1, np.int32)
    if have_truth:
        t_floats, t_uints, t_radar = truth_cols.gather(ids)
        if t_floats.shape[1] != floats.shape[1] or not np.array_equal(t_radar, radar):
            raise ValueError(f"{path}: truth topics are not parallel to the plot topics")
        truth_id = t_uints[1].astype(np.int32) - 1
        truth_out = BagTruth(time_s=t_floats[0], range_m=t_floats[1], azimuth_rad=t_floats[2],
                             height_m=t_floats[3], address=t_uints[0], aircraft=truth_id,
                             radar=t_radar, sites=sites)
    plots = PlotTable(radar=radar, time_s=floats[0], range_m=floats[1], azimuth_rad=floats[2],
                      altitude_m=floats[3], target_address=uints[0], track_number=uints[1],
                      truth_id=truth_id)
    return BagContents(sites=sites, plots=plots, truth_biases=truth_biases, truth=truth_out,
                       batch_sizes=batch_sizes, custom=custom, bad_batches=bad)
