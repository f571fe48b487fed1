"""replay: plays a rosbag2 directory onto its topics (the raw CDR bytes, not re-built messages).

Parameters: ``bag`` (required), ``rate`` (1.0 = real time, 10 = ten times faster, 0 = as
fast as possible), ``topics`` (empty = every topic), ``clock`` (publish /clock for
``use_sim_time``), ``wait_subscribers`` (before the first message, wait until every plot
topic has that many matched subscribers), ``wait_topics`` (topics that must also show a
publisher and a subscriber in the graph, e.g. the corrected topics a recorder reads),
``start_delay_s``, ``exit_when_done``, ``duration_s`` (play only the first seconds),
``progress_every`` (progress markers for the consumers' reorder buffers), ``resend_s`` (the
last this many seconds of each plot topic are sent again, on its side topic
``/radar/<id>/plots_resent``, to a joining association: ros.resend.PlotResender),
``max_lead_s`` / ``pace_timeout_s`` / ``pace_headroom`` (flow control, monitoring.pacing: a
plot batch is held while its data time is more than ``max_lead_s`` ahead of the slowest
stage's ``processed_data_time_s`` on /diagnostics, and released at ``pace_headroom`` times
that stage's measured rate rather than all at once; 0 = off).

Publishing is done from a timer in slices of at most ~50 ms of work, so the executor stays
responsive; at a finite rate every message goes out when its bag time (relative to the
first message) divided by the rate has passed. Plot topics are published reliable
KEEP_ALL, so with the pipeline's KEEP_ALL subscribers a busy consumer slows the replay
down instead of losing messages. Latched topics of the bag (/radar/sites, /bias/truth)
are published transient local. At the end the node publishes its end-of-stream marker
(message counts per topic, runtime.EndOfStream).
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy._rclpy_pybind11 import RCLError
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from radar_bias.io.bag import iter_raw
from radar_bias.io.cdr import header_stamp_sec
from radar_bias.monitoring.pacing import PROCESSED_KEY, ReplayPacer
from radar_bias.ros import qos
from radar_bias.ros.convert import message_class
from radar_bias.ros.diagnostics import OK, WARN, Diagnostics
from radar_bias.ros.params import ParameterGuard, declare
from radar_bias.ros.runtime import EndOfStream, spin_node

LATCHED_TOPICS = ("/radar/sites", "/bias/truth", "/bias/estimates")
PUBLISH_QOS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_ALL,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def _first_seconds(messages, duration_s):
    t0 = None
    for m in messages:
        t0 = m[2] if t0 is None else t0
        if (m[2] - t0) * 1e-9 > duration_s:
            return
        yield m


def _is_plot_topic(topic: str) -> bool:
    return topic.startswith("/radar/") and topic.endswith("/plots")


class Replay(Node):
    def __init__(self, **node_kwargs):
        super().__init__("replay", **node_kwargs)
        self.p = {
            "bag": declare(self, "bag", "", "rosbag2 directory to play", read_only=True),
            "rate": declare(self, "rate", 1.0, "playback rate (1 = real time, 0 = as fast as possible)",
                            value_range=(0.0, 1e6)),
            "topics": declare(self, "topics", [], "topics to play; empty = all", read_only=True),
            "clock": declare(self, "clock", False, "publish /clock from the bag time", read_only=True),
            "wait_subscribers": declare(self, "wait_subscribers", 1, "matched subscribers every plot "
                                        "topic needs before playing", value_range=(0, 1000)),
            "wait_topics": declare(self, "wait_topics", [], "topics needing a publisher and a "
                                   "subscriber in the graph before playing", read_only=True),
            "wait_timeout_s": declare(self, "wait_timeout_s", 60.0, "longest wait for subscribers [s]",
                                      value_range=(0.0, 3600.0)),
            "start_delay_s": declare(self, "start_delay_s", 0.5, "pause after the wait [s]",
                                     value_range=(0.0, 3600.0)),
            "exit_when_done": declare(self, "exit_when_done", True, "exit after the end marker"),
            "duration_s": declare(self, "duration_s", 0.0, "play only this many seconds of bag time "
                                  "after the first message (0 = all)", read_only=True,
                                  value_range=(0.0, 1e9)),
            "ack_timeout_s": declare(self, "ack_timeout_s", 600.0, "with exit_when_done, wait this long "
                                     "at most for every reader to acknowledge every sample [s]",
                                     value_range=(0.0, 86400.0)),
            "progress_every": declare(self, "progress_every", 20, "publish a progress marker (messages "
                                      "sent per topic) every this many messages (0 = never)",
                                      value_range=(0, 10**6)),
            "resend_s": declare(self, "resend_s", 600.0, "the last batches of each plot topic, this "
                                "much bag time, are sent again on /radar/<id>/plots_resent to a "
                                "reader that joins (a restarted association) [s]",
                                value_range=(0.0, 86400.0), read_only=True),
            "max_lead_s": declare(self, "max_lead_s", 0.0, "hold a plot batch whose data time is this "
                                  "far ahead of the slowest stage's processed data time "
                                  "(monitoring.pacing; 0 = no pacing) [s]", value_range=(0.0, 1e9)),
            "pace_timeout_s": declare(self, "pace_timeout_s", 60.0, "a stage whose status has not "
                                      "come for this long no longer holds the replay [s]",
                                      value_range=(0.1, 86400.0)),
            "pace_headroom": declare(self, "pace_headroom", 2.0, "while pacing, release plots at this "
                                     "multiple of the slowest stage's measured rate, not in bursts "
                                     "(monitoring.pacing; 0 = the max_lead_s hold alone; else > 1)",
                                     value_range=(0.0, 1000.0)),
        }
        self.guard = ParameterGuard(self, self._check, self._apply)
        self.pacer = ReplayPacer(self.p["max_lead_s"], self.p["pace_timeout_s"],
                                 self.p["pace_headroom"]).validate()
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, qos.DIAGNOSTICS)
        self._held_log = 0.0
        if not self.p["bag"]:
            raise SystemExit("replay: parameter 'bag' is required")
        self.messages = iter_raw(self.p["bag"], self.p["topics"] or None)
        if self.p["duration_s"] > 0:
            self.messages = _first_seconds(self.messages, self.p["duration_s"])
        self.pubs = {}
        self.resenders = {}           # plot topic -> ros.resend.PlotResender
        self.counts = {}
        self.sent = 0
        from std_msgs.msg import String
        self._string = String
        self.progress_pub = self.create_publisher(String, qos.PROGRESS_TOPIC, qos.STREAM)
        self.clock_pub = None
        if self.p["clock"]:
            from rosgraph_msgs.msg import Clock
            self._clock_cls = Clock
            self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.end = EndOfStream(self, "replay")
        self.diag = Diagnostics(self, 1.0, self._status, rate_keys=("messages",))
        self._next = next(self.messages, None)
        self._prepare_publishers()
        # latched messages at the head of the bag (the sites) go out before the wait, since
        # the nodes learn from them which plot topics to subscribe to
        while self._next is not None and self._next[0] in LATCHED_TOPICS:
            self.pubs[self._next[0]].publish(bytes(self._next[3]))
            self.counts[self._next[0]] += 1
            self._next = next(self.messages, None)
        self.state = "waiting"
        self.t_wait = time.monotonic()
        self.t0_wall = self.t0_bag = None
        self.t_done = None
        self._last_progress_log = 0.0
        self.timer = self.create_timer(0.002, self.tick)

    def _check(self, v):
        if not v["rate"] >= 0:
            raise ValueError("rate must be >= 0")
        if not (v["pace_headroom"] == 0 or v["pace_headroom"] > 1):
            raise ValueError("pace_headroom must be 0 (the hold alone) or > 1")

    def _apply(self, v, changed):
        if "rate" in changed and self.t0_wall is not None and self._next is not None:
            # keep the current position: restart the clock at the next message
            self.t0_wall, self.t0_bag = time.monotonic(), self._next[2]
        self.p.update({k: v[k] for k in ("rate", "wait_subscribers", "wait_timeout_s",
                                         "start_delay_s", "exit_when_done", "progress_every",
                                         "ack_timeout_s", "max_lead_s", "pace_timeout_s",
                                         "pace_headroom")})
        self.pacer.max_lead_s, self.pacer.stage_timeout_s = self.p["max_lead_s"], self.p["pace_timeout_s"]
        self.pacer.headroom = self.p["pace_headroom"]

    def on_diagnostics(self, msg):
        """The stages' processed data times (monitoring.pacing)."""
        now = time.monotonic()
        for st in msg.status:
            parts = st.name.split("/")
            if len(parts) != 2 or parts[0] != "radar_bias":
                continue
            for kv in st.values:
                if kv.key == PROCESSED_KEY:
                    try:
                        self.pacer.report(parts[1], float(kv.value), now)
                    except ValueError:
                        pass
                    break

    def _paced(self, topic, raw) -> bool:
        """Whether a plot batch may go now (flow control); logs a hold every 10 s."""
        if self.pacer.max_lead_s <= 0 or not _is_plot_topic(topic):
            return True
        try:
            t = header_stamp_sec(raw)
        except ValueError:
            return True                       # not ours to judge: the consumers count it
        now = time.monotonic()
        if self.pacer.may_send(t, now):
            return True
        if now - self._held_log >= 10.0:
            self._held_log = now
            self.get_logger().info(f"paced: data time {t} is over max_lead_s = {self.p['max_lead_s']:g} s "
                                   f"ahead of {self.pacer.slowest(now)}; waiting")
        return False

    def _prepare_publishers(self):
        """Publishers for every connection of the bag (read once from the metadata)."""
        from rosbags.rosbag2 import Reader
        from pathlib import Path
        with Reader(Path(self.p["bag"])) as reader:
            for c in reader.connections:
                if self.p["topics"] and c.topic not in self.p["topics"]:
                    continue
                if c.topic in self.pubs:
                    continue
                profile = qos.LATCHED if c.topic in LATCHED_TOPICS else PUBLISH_QOS
                self.pubs[c.topic] = self.create_publisher(message_class(c.msgtype), c.topic, profile)
                self.counts[c.topic] = 0
                if _is_plot_topic(c.topic) and self.p["resend_s"] > 0:
                    from radar_bias.ros.resend import PlotResender
                    self.resenders[c.topic] = PlotResender(self, c.topic, c.topic.split("/")[2],
                                                           self.p["resend_s"])

    def _progress(self):
        """Progress marker on /pipeline/progress: messages sent so far per plot topic. A
        consumer that has fewer on a topic knows that stream is late *in delivery* (not
        silent) and waits for it (tracking.intake.ReorderBuffer)."""
        import json
        counts = {t: n for t, n in self.counts.items() if t.endswith("/plots")}
        self.progress_pub.publish(self._string(data=json.dumps({"counts": counts})))

    def _ready(self) -> bool:
        n = self.p["wait_subscribers"]
        plots = [p for t, p in self.pubs.items() if _is_plot_topic(t)]
        if any(p.get_subscription_count() < n for p in plots):
            return False
        for t in self.p["wait_topics"]:
            if self.count_publishers(t) < 1 or self.count_subscribers(t) < 1:
                return False
        return True

    def tick(self):
        now = time.monotonic()
        if self.state == "waiting":
            if self._ready() or now - self.t_wait > self.p["wait_timeout_s"]:
                if not self._ready():
                    self.get_logger().warning("subscribers missing after wait_timeout_s; playing anyway")
                self.state, self.t_wait = "delay", now
            return
        if self.state == "delay":
            if now - self.t_wait >= self.p["start_delay_s"]:
                self.state = "playing"
                self.t0_wall = now
                self.t0_bag = self._next[2] if self._next else 0
                self.get_logger().info(f"playing {self.p['bag']} at rate {self.p['rate']}")
            return
        if self.state == "playing":
            deadline = now + 0.05
            rate = self.p["rate"]
            while self._next is not None:
                topic, _, stamp_ns, raw = self._next
                if rate > 0 and (stamp_ns - self.t0_bag) * 1e-9 / rate > time.monotonic() - self.t0_wall:
                    break
                if not self._paced(topic, raw):
                    break
                if self.clock_pub is not None:
                    c = self._clock_cls()
                    c.clock.sec, c.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
                    self.clock_pub.publish(c)
                try:
                    raw = bytes(raw)
                    self.pubs[topic].publish(raw)
                except RCLError as exc:
                    # a reliable KEEP_ALL writer whose readers stall refuses the sample
                    # ("cannot publish data"): keep it and try again on the next tick, so
                    # a slow consumer slows the replay down instead of ending it
                    self.diag.count("publish_retries")
                    self.get_logger().warning(f"publish on {topic} refused ({exc}); retrying",
                                              throttle_duration_sec=5.0)
                    break
                self.counts[topic] += 1
                resender = self.resenders.get(topic)
                if resender is not None:
                    resender.keep(stamp_ns * 1e-9, raw)
                self.sent += 1
                if self.p["progress_every"] and self.sent % self.p["progress_every"] == 0:
                    self._progress()
                self.diag.count("messages")
                if now - self._last_progress_log >= 2.0:   # read by `radar-bias pipeline`
                    self._last_progress_log = now
                    self.get_logger().info(f"progress: {self.sent} messages, bag time "
                                           f"{(stamp_ns - self.t0_bag) * 1e-9:.1f} s")
                self._next = next(self.messages, None)
                if time.monotonic() > deadline:
                    break
            if self._next is None:
                self._progress()
                self.state = "done"
                self.seconds = time.monotonic() - self.t0_wall
                # the marker goes out at once: consumers wait for the counts it announces, so
                # it may overtake the tail (waiting for acknowledgements here would cost up to
                # a heartbeat period, ~3 s, before every consumer could finish)
                self.end.send(dict(self.counts), seconds=self.seconds)
                self.get_logger().info(f"replay done: {sum(self.counts.values())} messages in "
                                       f"{self.seconds:.2f} s")
                self.t_done = time.monotonic()
            return
        if self.state == "done" and self.p["exit_when_done"] and time.monotonic() - self.t_done > 1.0:
            # A reliable writer's unacknowledged samples die with it: a slow reader's backlog
            # beyond its own history (Fast DDS keeps it in the writer) would be lost without a
            # word if the process left now. Wait until every reader has acknowledged, bounded.
            from rclpy.duration import Duration
            unacked = [t for t, p in self.pubs.items() if not p.wait_for_all_acked(Duration(seconds=0.02))]
            if not unacked:
                self.done = True
            elif time.monotonic() - self.t_done > self.p["ack_timeout_s"]:
                self.get_logger().error(f"exiting with samples not acknowledged by every reader after "
                                        f"ack_timeout_s = {self.p['ack_timeout_s']} s on {unacked}: "
                                        "those readers lose them")
                self.exit_code = 3
                self.done = True

    def _status(self):
        extra = {f"published {t}": n for t, n in self.counts.items()}
        extra["state"] = self.state
        extra["paced_holds"] = self.pacer.held
        return (OK if self.state in ("playing", "done") else WARN), self.state, extra


def main(args=None):
    return spin_node(Replay, args)


if __name__ == "__main__":
    raise SystemExit(main())
