"""The live pipeline finishes every stream: a batch the replay announced but that never
arrives leads to a bounded wait and a clear error (ERROR status, the loss named in every
downstream end marker, the recorder's exit status 3), not to a pipeline that waits forever;
a sample left in a reader without a new-data event is taken by hand; the bounded wait's
logic (ros.runtime.EndOfStream.wait) without DDS."""
from __future__ import annotations

import json
import time

from ros_helpers import require_ros

require_ros()

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from radar_bias.ros import qos  # noqa: E402

from test_nodes_inprocess import Harness  # noqa: E402


class _Node:
    """Just enough of a node for EndOfStream's bookkeeping (no DDS)."""

    class _Log:
        def __init__(self):
            self.lines = []

        def error(self, m):
            self.lines.append(("error", m))

        def warning(self, m):
            self.lines.append(("warning", m))

        def info(self, m):
            self.lines.append(("info", m))

    def __init__(self):
        self.log = self._Log()

    def get_logger(self):
        return self.log

    def create_publisher(self, *a):
        return None

    def create_subscription(self, *a):
        return None


def test_end_wait_is_bounded_by_quiet_time():
    from radar_bias.ros.runtime import EndOfStream
    end = EndOfStream(_Node(), "association", timeout_s=2.0)
    got = {"/a": 3}
    assert end.wait("replay", got, now=0.0) == "waiting"          # no marker yet
    end.markers["replay"] = {"/a": 5, "/b": 1}
    assert end.wait("replay", got, {"/a"}, now=10.0) == "waiting"
    assert end.wait("replay", got, {"/a"}, now=11.9) == "waiting"
    got["/a"] = 4                                                  # progress restarts the clock
    assert end.wait("replay", got, {"/a"}, now=11.95) == "waiting"
    assert end.wait("replay", got, {"/a"}, now=13.9) == "waiting"
    assert end.wait("replay", got, {"/a"}, now=14.0) == "stalled"
    assert end.missing("replay", got, {"/a"}) == {"/a": 1}
    got["/a"] = 5
    assert end.wait("replay", got, {"/a"}, now=14.1) == "ready"    # /b is not read here
    # a stage that lost messages says so, with its upstream's losses
    end.upstream_incomplete = {"replay": {"/x": 2}}
    end.lost = {"/a": 1}
    assert end.incomplete() == {"replay": {"/x": 2}, "association": {"/a": 1}}


def test_take_stranded_takes_what_the_reader_holds(ros):
    """Samples in a reader that the executor was never asked to take are taken by hand,
    in order, through the subscription's own callback."""
    from std_msgs.msg import String
    from radar_bias.ros.runtime import take_stranded
    node = rclpy.create_node("stranded_test")
    got = []
    sub = node.create_subscription(String, "/stranded_test", lambda m: got.append(m.data), qos.STREAM)
    pub = node.create_publisher(String, "/stranded_test", qos.STREAM)
    try:
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        for i in range(20):
            pub.publish(String(data=str(i)))
        deadline = time.monotonic() + 10      # not spun: the samples wait in the reader
        while len(got) < 20 and time.monotonic() < deadline:
            take_stranded(sub)
            time.sleep(0.05)
        assert got == [str(i) for i in range(20)]
        assert take_stranded(sub) == 0
    finally:
        node.destroy_node()


def test_lost_batches_end_in_a_bounded_error_not_a_hang(ros, small_bag, tmp_path):
    """The replay's marker announces 5 batches more than it sent on one radar's topic: the
    association finishes end_timeout_s after the last batch with an ERROR status naming the
    loss; the tracker and the estimator finish and pass the loss on; the recorder closes
    with exit status 3 (what `radar-bias pipeline` reports as INCOMPLETE)."""
    from std_msgs.msg import String
    from radar_bias.io.bag import iter_raw
    from radar_bias.nodes.association import Association
    from radar_bias.nodes.estimator import Estimator
    from radar_bias.nodes.record import Record
    from radar_bias.nodes.tracker import Tracker
    from radar_bias_msgs.msg import PlotBatch, RadarSiteArray
    from diagnostic_msgs.msg import DiagnosticArray
    from radar_bias.ros.diagnostics import ERROR

    timeout = [Parameter("end_timeout_s", value=1.0)]
    assoc = Association(parameter_overrides=timeout)
    tracker = Tracker(parameter_overrides=timeout)
    est = Estimator(parameter_overrides=timeout + [Parameter("method", value="least-squares")])
    rec = Record(parameter_overrides=[Parameter("output", value=str(tmp_path / "rec")),
                                      Parameter("topics", value=["/bias/estimates"]),
                                      Parameter("end_stages", value=["estimator"])])
    h = Harness(assoc, tracker, est, rec)
    try:
        statuses = {}
        h.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.update(
            {s.name: s for s in m.status}), qos.DIAGNOSTICS)
        markers = {}
        h.node.create_subscription(String, qos.END_TOPIC, lambda m: markers.update(
            {json.loads(m.data)["stage"]: json.loads(m.data)}), qos.END_MARKERS)
        sites_pub = h.node.create_publisher(RadarSiteArray, qos.SITES_TOPIC, qos.LATCHED)
        end_pub = h.node.create_publisher(String, qos.END_TOPIC, qos.END_MARKERS)
        msgs = list(iter_raw(small_bag, None))
        t0 = next(ts for t, _, ts, _ in msgs if t.endswith("/plots"))
        for t, _, ts, raw in msgs:
            if t == qos.SITES_TOPIC:
                sites_pub.publish(bytes(raw))
                break
        plot_msgs = [(t, bytes(raw)) for t, _, ts, raw in msgs
                     if t.startswith("/radar/") and t.endswith("/plots") and (ts - t0) * 1e-9 < 600]
        topics = sorted({t for t, _ in plot_msgs})
        pubs = {t: h.node.create_publisher(PlotBatch, t, qos.STREAM) for t in topics}
        assert h.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), 30)
        counts = dict.fromkeys(topics, 0)
        for t, raw in plot_msgs:
            pubs[t].publish(raw)
            counts[t] += 1
            h.executor.spin_once(timeout_sec=0)
        announced = dict(counts)
        announced[topics[0]] += 5                         # five batches that never come
        end_pub.publish(String(data=json.dumps({"stage": "replay", "counts": announced})))
        t_sent = time.monotonic()
        assert h.spin_until(lambda: "association" in markers, 30), "association hangs"
        waited = time.monotonic() - t_sent
        assert waited < 15.0, waited
        assert markers["association"].get("incomplete") == {"association": {topics[0]: 5}}, (markers, counts, assoc.received)
        assert h.spin_until(lambda: getattr(rec, "done", False), 60), "pipeline hangs"
        assert markers["estimator"]["incomplete"]["association"] == {topics[0]: 5}
        assert rec.exit_code == 3
        assert h.spin_until(lambda: statuses.get("radar_bias/association") is not None and
                            statuses["radar_bias/association"].level == ERROR, 5)
        assert "never arrived" in statuses["radar_bias/association"].message
    finally:
        h.close()
