"""record: writes chosen topics to a rosbag2 directory with rosbags (serialized bytes as
received: subscriptions with ``raw=True``; ``/diagnostics`` is also read, for the status
names).

Parameters: ``output`` (directory, must not exist), ``topics`` (list), ``storage``
(sqlite3 | mcap), ``end_stages`` (stop once these stages' end-of-stream markers have come
and every message they announced on a recorded topic has been written, and, when
``/diagnostics`` is recorded, a status of every node of ``status_stages`` and of every stage
that sent a marker is in the bag, that of each end stage received after its marker; or
``end_timeout_s`` after the last marker; empty = record until shut down).

Message types: the contract's by topic name (``/radar/<id>/plots*`` PlotBatch,
``/bias/*`` BiasEstimateArray, ``/radar/sites``, ``/diagnostics``, ``/tracks/*``); any
other topic is typed from the ROS graph once a publisher appears. Latched topics are
subscribed transient local, so their last message is recorded even if it came first.
Bag timestamps are the receive times (node clock, i.e. /clock under use_sim_time).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from radar_bias.ros.diagnostics import OK, WARN, Diagnostics
from radar_bias.ros.params import ParameterGuard, declare
from radar_bias.ros.convert import message_class
from radar_bias.ros.runtime import EndOfStream, spin_node, take_stranded

PKG = "radar_bias_msgs/msg"
KNOWN = {"/radar/sites": f"{PKG}/RadarSiteArray", "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
         "/tracks/plots": f"{PKG}/TrackPlots", "/tracks/aircraft": f"{PKG}/TrackAircraft",
         "/tracks/smoothed": f"{PKG}/TrackSmoothed", "/clock": "rosgraph_msgs/msg/Clock",
         "/pipeline/end": "std_msgs/msg/String"}
LATCHED = ("/radar/sites", "/bias/estimates", "/bias/truth", "/tracks/aircraft", "/pipeline/end")
# read transient local as well (the publishers keep their last statuses for late readers),
# recorded as an ordinary stream: a node whose discovery of the recorder came late in a short
# run would otherwise be missing from the bag
HISTORY_ON_MATCH = LATCHED + ("/diagnostics",)
RECORD_QOS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_ALL,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def topic_type(topic: str) -> str | None:
    if topic in KNOWN:
        return KNOWN[topic]
    if topic.startswith("/radar/") and (topic.endswith("/plots") or topic.endswith("/plots_corrected")):
        return f"{PKG}/PlotBatch"
    if topic.startswith("/truth/") and topic.endswith("/plots"):
        return f"{PKG}/PlotBatch"
    if topic.startswith("/bias/"):
        return f"{PKG}/BiasEstimateArray"
    return None


def record_typestore():
    """Jazzy types + every radar_bias_msgs .msg (contract and internal)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from radar_bias.io.bag import msg_dir
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted(Path(msg_dir()).glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"{PKG}/{f.stem}"))
    store.register(types)
    return store


class Record(Node):
    def __init__(self, **node_kwargs):
        super().__init__("record", **node_kwargs)
        self.p = {
            "output": declare(self, "output", "", "rosbag2 directory to write (must not exist)",
                              read_only=True),
            "topics": declare(self, "topics", [], "topics to record", read_only=True),
            "storage": declare(self, "storage", "sqlite3", "sqlite3 | mcap", read_only=True),
            "end_stages": declare(self, "end_stages", [], "stop after these stages' end markers",
                                  read_only=True),
            "status_stages": declare(self, "status_stages", [], "with /diagnostics recorded, stop "
                                     "only once a status of each of these nodes is in the bag",
                                     read_only=True),
            "end_timeout_s": declare(self, "end_timeout_s", 10.0, "stop this long after the last "
                                     "marker even if messages are missing [s]", value_range=(0.0, 3600.0)),
        }
        self.guard = ParameterGuard(self, lambda v: None, lambda v, c: self.p.update(
            end_timeout_s=v["end_timeout_s"]))
        if not self.p["output"] or not self.p["topics"]:
            raise SystemExit("record: parameters 'output' and 'topics' are required")
        if self.p["storage"] not in ("sqlite3", "mcap"):
            raise SystemExit("record: storage must be sqlite3 or mcap")
        from rosbags.rosbag2 import StoragePlugin, Writer
        self.store = record_typestore()
        plugin = StoragePlugin.SQLITE3 if self.p["storage"] == "sqlite3" else StoragePlugin.MCAP
        self.writer = Writer(Path(self.p["output"]), version=9, storage_plugin=plugin)
        self.writer.open()
        self.closed = False
        self.conns, self.subs = {}, {}
        self.received = {}
        self.statuses = set()            # names of the diagnostic statuses recorded
        self.end = EndOfStream(self, "record", on_marker=self._on_marker)
        self.marker_at = {}              # stage -> monotonic time its marker came
        self.status_at = {}              # status name -> monotonic time of its newest message
        self.diag = Diagnostics(self, 1.0, self._status, rate_keys=("messages",))
        self.t_all_markers = None
        for t in self.p["topics"]:
            self._subscribe(t, topic_type(t))
        self.timer = self.create_timer(0.1, self.tick)

    def _subscribe(self, topic, msgtype):
        if msgtype is None or topic in self.subs:
            return
        from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                        QosReliability, QosTime)
        latched = topic in LATCHED
        zero = QosTime(0, 0)
        offered = [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                       zero, zero, QosLiveliness.AUTOMATIC, zero, False)] if latched else ()
        self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.store,
                                                       offered_qos_profiles=offered)
        profile = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL) if topic in HISTORY_ON_MATCH else RECORD_QOS
        self.received[topic] = 0
        self.subs[topic] = self.create_subscription(
            message_class(msgtype), topic, lambda raw, t=topic: self.on_message(raw, t), profile, raw=True)

    def on_message(self, raw, topic):
        if self.closed:
            return
        self.writer.write(self.conns[topic], self.get_clock().now().nanoseconds, bytes(raw))
        self.received[topic] += 1
        self.diag.count("messages")
        if topic == "/diagnostics":         # ~1 message a second per node: cheap to read
            from diagnostic_msgs.msg import DiagnosticArray
            from rclpy.serialization import deserialize_message
            try:
                names = [st.name for st in deserialize_message(bytes(raw), DiagnosticArray).status]
                self.statuses.update(names)
                now = time.monotonic()
                self.status_at.update(dict.fromkeys(names, now))
            except Exception as exc:        # noqa: BLE001 - a bad message must not stop the recorder
                self.get_logger().error(f"unreadable /diagnostics message: {exc}")

    def _statuses_missing(self) -> list[str]:
        """Nodes named by ``status_stages`` or by an end marker whose status is not in the
        bag yet (the recorder may discover a node late, even after the run; /diagnostics is
        transient local, so the statuses come once it does)."""
        if "/diagnostics" not in self.subs:
            return []
        wanted = (set(self.p["status_stages"]) | set(self.end.markers)) - {"record"}
        return sorted(s for s in wanted if f"radar_bias/{s}" not in self.statuses)

    def _on_marker(self):
        now = time.monotonic()
        for stage in self.end.markers:
            self.marker_at.setdefault(stage, now)

    def _statuses_stale(self) -> list[str]:
        """End stages without a status received after their marker: a stage's statuses
        published with its end (the estimator's final estimate, the corrector's applied one)
        may travel behind the marker; the next periodic one comes within its period."""
        if "/diagnostics" not in self.subs:
            return []
        return sorted(s for s in self.p["end_stages"] if s in self.marker_at
                      and self.status_at.get(f"radar_bias/{s}", -1.0) <= self.marker_at[s])

    def tick(self):
        for t in self.p["topics"]:
            if t not in self.subs:
                types = dict(self.get_topic_names_and_types()).get(t)
                if types:
                    self._subscribe(t, types[0])
        stages = self.p["end_stages"]
        if not stages or self.closed:
            return
        if all(s in self.end.markers for s in stages):
            if self.t_all_markers is None:
                self.t_all_markers = time.monotonic()
            complete = all(self.end.ready(s, self.received, set(self.received)) for s in stages)
            no_status = self._statuses_missing() + self._statuses_stale()
            if not complete and time.monotonic() - self.t_all_markers > 0.5:
                for t, sub in self.subs.items():      # samples left without a new-data event
                    if any(self.end.missing(s, self.received, {t}) for s in stages):
                        take_stranded(sub)
                complete = all(self.end.ready(s, self.received, set(self.received)) for s in stages)
            if (complete and not no_status) or time.monotonic() - self.t_all_markers > self.p["end_timeout_s"]:
                if not complete:
                    missing = {s: self.end.missing(s, self.received, set(self.received)) for s in stages}
                    self.get_logger().error(f"closing with messages missing: {missing}")
                    self.exit_code = 3
                incomplete = self.end.incomplete()
                if incomplete:
                    # a stage finished without part of its input: the run is not whole
                    self.get_logger().error(f"INCOMPLETE stream {json.dumps(incomplete)}")
                    self.exit_code = 3
                if no_status:
                    self.get_logger().warning(f"closing without a /diagnostics status (since its end "
                                              f"marker, for an end stage) of {no_status}")
                self.close()
                self.done = True

    def close(self):
        if not self.closed:
            self.closed = True
            self.writer.close()
            self.get_logger().info(f"wrote {self.p['output']}: {self.received}")

    def _status(self):
        return (OK if self.subs else WARN), f"recording {len(self.subs)} topics", \
            {f"recorded {t}": n for t, n in self.received.items()}


def main(args=None):
    return spin_node(Record, args)


if __name__ == "__main__":
    raise SystemExit(main())
