"""rosbags writes and reads all five contract messages from the .msg files of msg_defs,
and a rosbags-written bag replays through rclpy as raw CDR bytes and arrives intact."""
import time

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, Writer

from radar_bias.io import bag as bagio
from ros_helpers import require_ros, wait_for

PKG = "radar_bias_msgs/msg/"


def sample_messages(store):
    """One message of each contract type, with awkward values (NaN, empty, extremes)."""
    T = {n: store.types[PKG + n] for n in bagio.MSG_NAMES}
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    hdr = Header(stamp=Time(sec=1_700_000_000, nanosec=5), frame_id="R1")
    site = T["RadarSite"](radar_id="R1", latitude_deg=48.7, longitude_deg=2.3, height_m=120.5,
                          range_sigma_m=40.0, azimuth_sigma_rad=1e-3, scan_period_s=4.0,
                          reports_altitude=False)
    sites = T["RadarSiteArray"](header=hdr, sites=[site, site])
    n = 37
    plots = T["PlotBatch"](header=hdr, radar_id="R1",
                           time_s=np.linspace(1.7e9, 1.7e9 + 4, n),
                           range_m=np.linspace(1e3, 4e5, n),
                           azimuth_rad=np.linspace(0, 6.28, n),
                           altitude_m=np.where(np.arange(n) % 3 == 0, np.nan, 1e4),
                           target_address=np.arange(n, dtype=np.uint32) * 1000,
                           track_number=np.full(n, 2**32 - 1, dtype=np.uint32))
    est = T["BiasEstimate"](radar_id="R1", valid=True, range_offset_m=-12.5, range_gain=3e-4,
                            azimuth_offset_rad=-1e-3, time_offset_s=0.25,
                            covariance=np.arange(16, dtype=float), plots_used=123456)
    ests = T["BiasEstimateArray"](header=hdr, method="parametric", estimates=[est])
    return {"RadarSite": site, "RadarSiteArray": sites, "PlotBatch": plots,
            "BiasEstimate": est, "BiasEstimateArray": ests}


def same(a, b):
    if hasattr(a, "__dataclass_fields__"):
        return all(same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    if isinstance(a, np.ndarray):
        return a.dtype == np.asarray(b).dtype and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


def write_bag(path, msgs, store, storage):
    with Writer(path, version=8, storage_plugin=bagio.STORAGES[storage]) as w:
        for i, (name, msg) in enumerate(msgs.items()):
            conn = w.add_connection(f"/test/{name}", PKG + name, typestore=store)
            w.write(conn, 1_000 + i, store.serialize_cdr(msg, PKG + name))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_rosbags_round_trip_all_five(tmp_path, storage):
    store = bagio.typestore()
    # the types come from msg_defs, the one definition
    assert bagio.msg_dir().name == "msg" and (bagio.msg_dir() / "PlotBatch.msg").exists()
    msgs = sample_messages(store)
    path = tmp_path / "bag"
    write_bag(path, msgs, store, storage)
    with Reader(path) as r:
        got = {c.topic.split("/")[-1]: store.deserialize_cdr(raw, c.msgtype)
               for c, _, raw in r.messages()}
    assert set(got) == set(msgs)
    for name, msg in msgs.items():
        assert same(msg, got[name]), name


def test_bag_replays_through_rclpy_as_raw_bytes(tmp_path):
    require_ros()
    import rclpy
    from rclpy.node import Node
    from radar_bias.ros.convert import message_class as get_message

    store = bagio.typestore()
    msgs = sample_messages(store)
    path = tmp_path / "bag"
    write_bag(path, msgs, store, "sqlite3")
    rclpy.init()
    try:
        node = Node("raw_replay_test")
        received = {}
        pubs = {}
        for topic, msgtype, _, _ in bagio.iter_raw(path):
            cls = get_message(msgtype)
            pubs[topic] = node.create_publisher(cls, topic, 10)
            node.create_subscription(cls, topic, lambda m, t=topic: received.__setitem__(t, m), 10)
        wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()) or
                 rclpy.spin_once(node, timeout_sec=0.05), 10)
        for topic, _, _, raw in bagio.iter_raw(path):
            pubs[topic].publish(raw)  # the raw CDR bytes, not a rebuilt message
        deadline = time.monotonic() + 20
        while len(received) < len(msgs) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        assert len(received) == len(msgs)
        p = received["/test/PlotBatch"]
        want = msgs["PlotBatch"]
        for f in ("time_s", "range_m", "azimuth_rad", "altitude_m", "target_address", "track_number"):
            assert np.array_equal(np.asarray(getattr(p, f)), getattr(want, f), equal_nan=True), f
        e = received["/test/BiasEstimate"]
        assert e.plots_used == 123456 and list(e.covariance) == list(range(16))
        assert received["/test/RadarSiteArray"].sites[1].reports_altitude is False
        assert received["/test/BiasEstimateArray"].estimates[0].time_offset_s == 0.25
        node.destroy_node()
    finally:
        rclpy.shutdown()
