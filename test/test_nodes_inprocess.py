"""Pipeline nodes in one process (rclpy, DDS on loopback): the corrector's correction and
its bad-plot counters, the association's bad-input counters and parameter validation,
the estimator's run-time method switch and its state file restored on restart."""
from __future__ import annotations

import json
import time

import numpy as np

from ros_helpers import require_ros

require_ros()

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from radar_bias.model.types import RadarBias, RadarSite  # noqa: E402
from radar_bias.ros import qos  # noqa: E402
from radar_bias.ros import convert
from radar_bias_msgs.msg import (BiasEstimate, BiasEstimateArray, PlotBatch,  # noqa: E402
                                 RadarSite as RadarSiteMsg, RadarSiteArray)

SITE = RadarSite("T1", 47.0, 2.5, 100.0, 40.0, float(np.radians(0.06)), 4.0, True)


class Harness:
    """A helper node that publishes and records, plus an executor spinning everything."""

    def __init__(self, *nodes):
        self.node = rclpy.create_node("test_harness")
        self.executor = SingleThreadedExecutor()
        self.nodes = list(nodes) + [self.node]
        for n in self.nodes:
            self.executor.add_node(n)
        self.got = {}

    def listen(self, msg_type, topic, profile):
        self.got[topic] = []
        self.node.create_subscription(msg_type, topic, self.got[topic].append, profile)

    def spin_until(self, predicate, timeout_s=30.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def close(self):
        for n in self.nodes:
            self.executor.remove_node(n)
            if hasattr(n, "close"):
                n.close()
            n.destroy_node()


def _batch(n, t0, seed, radar_id="T1"):
    rng = np.random.default_rng(seed)
    cols = {"time_s": t0 + np.sort(rng.uniform(0, 0.5, n)), "range_m": rng.uniform(1e4, 2e5, n),
            "azimuth_rad": rng.uniform(0, 2 * np.pi, n), "altitude_m": rng.uniform(1e3, 1e4, n),
            "target_address": rng.integers(1, 2**24, n).astype(np.uint32),
            "track_number": np.zeros(n, np.uint32)}
    return cols, convert.fill_plot_batch(PlotBatch(), radar_id, cols)


def _sites_msg(sites):
    return convert.fill_sites_msg(RadarSiteArray(), RadarSiteMsg, sites)


def _matched(pub, n=1):
    return lambda: pub.get_subscription_count() >= n


def test_corrector_applies_estimates_and_counts_bad_plots(ros):
    from radar_bias.nodes.corrector import Corrector
    corr = Corrector()
    h = Harness(corr)
    try:
        h.listen(PlotBatch, qos.corrected_topic("T1"), qos.PLOTS)
        est_pub = h.node.create_publisher(BiasEstimateArray, qos.ESTIMATES_TOPIC, qos.LATCHED)
        sites_pub = h.node.create_publisher(RadarSiteArray, qos.SITES_TOPIC, qos.LATCHED)
        plots_pub = h.node.create_publisher(PlotBatch, qos.plots_topic("T1"), qos.PLOTS)
        sites_pub.publish(_sites_msg([SITE]))
        bias = RadarBias("T1", range_offset_m=80.0, range_gain=2e-4,
                         azimuth_offset_rad=float(np.radians(0.1)), time_offset_s=0.2)
        est_pub.publish(convert.fill_estimates_msg(BiasEstimateArray(), BiasEstimate, "test", [bias]))
        assert h.spin_until(lambda: "T1" in corr.biases and _matched(plots_pub)()
                            and corr.pubs["T1"].get_subscription_count() >= 1)
        cols, msg = _batch(50, 1.7e9, 0)
        # three bad plots: NaN range, negative range, azimuth beyond 2 pi
        cols["range_m"][3] = np.nan
        cols["range_m"][10] = -5.0
        cols["azimuth_rad"][20] = 7.0
        msg = convert.fill_plot_batch(PlotBatch(), "T1", cols)
        plots_pub.publish(msg)
        # a batch with arrays of unequal length is dropped whole
        broken = convert.fill_plot_batch(PlotBatch(), "T1", _batch(5, 1.7e9 + 1, 1)[0])
        broken.range_m = broken.range_m[:3]
        plots_pub.publish(broken)
        out = h.got[qos.corrected_topic("T1")]
        assert h.spin_until(lambda: len(out) >= 1 and corr.rejected["unequal_lengths"] == 5)
        got = convert.plot_batch_arrays(out[0])
        good = np.ones(50, bool)
        good[[3, 10, 20]] = False
        r, az, t = bias.correct(cols["range_m"][good], cols["azimuth_rad"][good], cols["time_s"][good])
        np.testing.assert_allclose(got["range_m"], r, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got["azimuth_rad"], az, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got["time_s"], t, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(got["target_address"], cols["target_address"][good])
        assert out[0].header.stamp == msg.header.stamp
        assert corr.rejected["nonfinite_range"] == 1 and corr.rejected["negative_range"] == 1
        assert corr.rejected["azimuth_out_of_range"] == 1
        assert len(out) == 1      # the broken batch produced nothing
    finally:
        h.close()


def test_corrector_ends_only_once_it_holds_the_final_estimate(ros):
    # the estimator's end marker may overtake its final estimate (other topic): with
    # end_after_stage the corrector's marker, and the statuses after it, wait for that estimate
    from std_msgs.msg import String
    from radar_bias.nodes.corrector import Corrector
    corr = Corrector(parameter_overrides=[Parameter("end_after_stage", value="estimator"),
                                          Parameter("radar_ids", value=["T1"])])
    h = Harness(corr)
    try:
        h.listen(String, qos.END_TOPIC, qos.END_MARKERS)
        est_pub = h.node.create_publisher(BiasEstimateArray, qos.ESTIMATES_TOPIC, qos.LATCHED)
        end_pub = h.node.create_publisher(String, qos.END_TOPIC, qos.END_MARKERS)
        plots_pub = h.node.create_publisher(PlotBatch, qos.plots_topic("T1"), qos.PLOTS)
        assert h.spin_until(lambda: _matched(plots_pub)() and _matched(end_pub)() and _matched(est_pub)())
        cov = np.diag([400.0, 1e-8, 1e-6, 1e-2])
        first, final = (convert.fill_estimates_msg(BiasEstimateArray(), BiasEstimate, "test",
                                                   [RadarBias("T1", range_offset_m=dr, covariance=cov)])
                        for dr in (10.0, 30.0))
        est_pub.publish(first)
        plots_pub.publish(_batch(5, 1.7e9, 0)[1])
        end_pub.publish(String(data=json.dumps({"stage": "replay", "counts": {qos.plots_topic("T1"): 1}})))
        end_pub.publish(String(data=json.dumps({"stage": "estimator", "counts": {qos.ESTIMATES_TOPIC: 2},
                                                "estimates_digest": convert.estimates_digest(final)})))
        assert h.spin_until(lambda: "estimator" in corr.end.markers and corr.received[qos.plots_topic("T1")] == 1)
        h.spin_until(lambda: corr.end.sent, timeout_s=1.0)
        assert not corr.end.sent and corr.biases["T1"].range_offset_m == 10.0
        est_pub.publish(final)
        assert h.spin_until(lambda: corr.end.sent)
        assert corr.biases["T1"].range_offset_m == 30.0
        ends = h.got[qos.END_TOPIC]
        assert h.spin_until(lambda: any(json.loads(m.data)["stage"] == "corrector" for m in ends))
    finally:
        h.close()


def test_corrector_ends_only_once_it_holds_the_change_its_final_estimate_needs(ros):
    # after a confirmed step the final estimate passes the corrector's gate only with the
    # change (/bias/changes, another topic): the estimator's marker names both, and the
    # corrector ends only once the estimate is applied, not while its gate holds it back
    from std_msgs.msg import String
    from radar_bias.nodes.corrector import Corrector
    corr = Corrector(parameter_overrides=[Parameter("end_after_stage", value="estimator"),
                                          Parameter("radar_ids", value=["T1"])])
    h = Harness(corr)
    try:
        est_pub = h.node.create_publisher(BiasEstimateArray, qos.ESTIMATES_TOPIC, qos.LATCHED)
        end_pub = h.node.create_publisher(String, qos.END_TOPIC, qos.END_MARKERS)
        changes_pub = h.node.create_publisher(String, qos.CHANGES_TOPIC, qos.LATCHED)
        plots_pub = h.node.create_publisher(PlotBatch, qos.plots_topic("T1"), qos.PLOTS)
        assert h.spin_until(lambda: _matched(plots_pub)() and _matched(end_pub)() and _matched(est_pub)()
                            and _matched(changes_pub)())
        cov = np.diag([400.0, 1e-8, 1e-6, 1e-2])            # range offset sigma 20 m
        first, final = (convert.fill_estimates_msg(BiasEstimateArray(), BiasEstimate, "test",
                                                   [RadarBias("T1", range_offset_m=dr, covariance=cov)])
                        for dr in (10.0, 410.0))             # a 20-sigma step
        est_pub.publish(first)
        assert h.spin_until(lambda: "T1" in corr.biases)
        epoch = 1.7e9 + 3.0
        plots_pub.publish(_batch(5, 1.7e9, 0)[1])
        end_pub.publish(String(data=json.dumps({"stage": "replay", "counts": {qos.plots_topic("T1"): 1}})))
        end_pub.publish(String(data=json.dumps({"stage": "estimator", "counts": {qos.ESTIMATES_TOPIC: 2},
                                                "estimates_digest": convert.estimates_digest(final),
                                                "change_epochs": {"T1": epoch}})))
        est_pub.publish(final)
        assert h.spin_until(lambda: corr.estimates_digest == convert.estimates_digest(final)
                            and corr.received[qos.plots_topic("T1")] == 1 and "estimator" in corr.end.markers)
        h.spin_until(lambda: corr.end.sent, timeout_s=1.0)
        # held back by the gate (no confirmed change yet): not the end
        assert not corr.end.sent and corr.biases["T1"].range_offset_m == 10.0
        assert corr.gate.state["T1"].error
        changes_pub.publish(String(data=json.dumps({"epochs": {"T1": epoch}, "changes": []})))
        assert h.spin_until(lambda: corr.end.sent)
        assert corr.biases["T1"].range_offset_m == 410.0 and not corr.gate.state["T1"].error
    finally:
        h.close()


def test_association_counts_bad_input_and_keeps_running(ros):
    from radar_bias.nodes.association import Association
    assoc = Association()
    h = Harness(assoc)
    try:
        sites_pub = h.node.create_publisher(RadarSiteArray, qos.SITES_TOPIC, qos.LATCHED)
        plots_pub = h.node.create_publisher(PlotBatch, qos.plots_topic("T1"), qos.PLOTS)
        sites_pub.publish(_sites_msg([SITE]))
        assert h.spin_until(lambda: assoc.intake is not None and _matched(plots_pub)())
        cols, msg = _batch(20, 1.7e9, 0)
        cols["range_m"][0] = np.nan
        cols["azimuth_rad"][1] = -0.1
        plots_pub.publish(convert.fill_plot_batch(PlotBatch(), "T1", cols))
        plots_pub.publish(convert.fill_plot_batch(PlotBatch(), "T1", cols))          # duplicate
        old, _ = _batch(4, 1.7e9 - 100.0, 1)                                        # backwards
        plots_pub.publish(convert.fill_plot_batch(PlotBatch(), "T1", old))
        wrong = convert.fill_plot_batch(PlotBatch(), "ZZ", _batch(3, 1.7e9 + 5, 2)[0])  # id != topic
        plots_pub.publish(wrong)
        uneq = convert.fill_plot_batch(PlotBatch(), "T1", _batch(6, 1.7e9 + 6, 3)[0])
        uneq.azimuth_rad = uneq.azimuth_rad[:2]
        plots_pub.publish(uneq)
        nxt, _ = _batch(10, 1.7e9 + 8, 4)
        plots_pub.publish(convert.fill_plot_batch(PlotBatch(), "T1", nxt))
        topic = qos.plots_topic("T1")
        assert h.spin_until(lambda: assoc.received.get(topic, 0) >= 6)
        assoc.process(flush=True)
        c = assoc.rejected_counts()
        assert c["duplicate_batch"] == 20 and c["time_backwards"] == 4
        assert c["unknown_radar"] == 3 and c["unequal_lengths"] == 6
        assert c["nonfinite_range"] == 1 and c["azimuth_out_of_range"] == 1
        # every good plot reached the chain: 18 + 10
        assert assoc.chain.memory_plots() == 28
    finally:
        h.close()


def test_association_rejects_bad_parameters_with_reason(ros):
    from radar_bias.nodes.association import Association
    assoc = Association()
    try:
        before = assoc.get_parameter("gate_chi2").value
        res = assoc.set_parameters([Parameter("gate_chi2", value=-1.0)])[0]
        assert not res.successful and "gate_chi2" in res.reason
        # within its own range but inconsistent with another: TrackingConfig.validate says no
        res = assoc.set_parameters([Parameter("confirm_m", value=9)])[0]
        assert not res.successful and "confirm_m" in res.reason
        res = assoc.set_parameters([Parameter("model", value="bogus")])[0]
        assert not res.successful and "model" in res.reason
        res = assoc.set_parameters([Parameter("window_s", value=100.0)])[0]
        assert not res.successful                               # structural: read-only
        assert assoc.get_parameter("gate_chi2").value == before
        assert assoc.config.gate_chi2 == before and assoc.config.confirm_m == 3
        res = assoc.set_parameters([Parameter("gate_chi2", value=25.0)])[0]
        assert res.successful and assoc.config.gate_chi2 == 25.0
    finally:
        assoc.destroy_node()


def test_estimator_switches_method_and_restores_state(ros, tmp_path):
    from radar_bias.nodes.estimator import Estimator
    state = tmp_path / "state.json"
    saved = [RadarBias("T1", range_offset_m=42.0, azimuth_offset_rad=1e-3, valid=True,
                       covariance=np.diag([4.0, 0, 1e-8, 0]), plots_used=1000)]
    state.write_text(json.dumps({"method": "geometric", "estimates": [b.to_dict() for b in saved]}))
    est = Estimator(parameter_overrides=[Parameter("state_file", value=str(state)),
                                         Parameter("method", value="least-squares")])
    h = Harness(est)
    try:
        h.listen(BiasEstimateArray, qos.ESTIMATES_TOPIC, qos.LATCHED)
        got = h.got[qos.ESTIMATES_TOPIC]
        assert h.spin_until(lambda: len(got) >= 1)
        b = convert.estimates_from_msg(got[-1])[0]
        assert got[-1].method == "geometric" and b.valid and b.range_offset_m == 42.0
        assert b.covariance[0, 0] == 4.0
        res = est.set_parameters([Parameter("method", value="maximum-likelihood")])[0]
        assert res.successful and est.p["method"] == "maximum-likelihood"
        res = est.set_parameters([Parameter("method", value="kalman-magic")])[0]
        assert not res.successful and "unknown method" in res.reason
        assert est.p["method"] == "maximum-likelihood"
        res = est.set_parameters([Parameter("maximum_likelihood.max_iterations", value=0)])[0]
        assert not res.successful
    finally:
        h.close()


def test_estimator_logs_where_a_worker_failed_and_keeps_running(ros):
    """A failing estimation is logged with the worker's own innermost frames (the
    "Singular matrix" of a 24-h run was logged with only the node's polling frames, and
    had to be reproduced offline to find where it came from), counted, and the node goes on."""
    import concurrent.futures
    from radar_bias.nodes.estimator import Estimator

    def innermost_solver_step():
        raise np.linalg.LinAlgError("Singular matrix")

    def worker_job():
        return [innermost_solver_step() for _ in range(1)]

    est = Estimator()
    logged = []

    class Log:
        def __getattr__(self, level):
            return lambda msg, *a, **k: logged.append((level, msg))

    est.get_logger = lambda: Log()
    try:
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            est.future = pool.submit(worker_job)
            concurrent.futures.wait([est.future])
        est.last_method = "parametric"
        est.poll()
        errors = [m for lvl, m in logged if lvl == "error"]
        assert est.failures == 1 and "LinAlgError: Singular matrix" in est.last_error
        assert errors and "innermost_solver_step" in errors[-1] and "worker_job" in errors[-1]
        assert est.future is None          # the next period can start a new run
    finally:
        est.destroy_node()





def test_estimator_reports_the_data_time_it_has_processed(ros):
    """processed_data_time_s in the estimator's status (what the replay's flow control reads):
    nan before any estimation, the newest row the last finished run took (a failed one
    too: its rows are not waiting any more), held back by a block still waiting for its
    estimate."""
    import concurrent.futures
    from radar_bias.nodes.estimator import Estimator
    est = Estimator()
    est.get_logger = lambda: type("Quiet", (), {"__getattr__": lambda self, k: (lambda *a, **kw: None)})()
    try:
        assert est._status()[2]["processed_data_time_s"] == "nan"
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            est.run_newest = 1.7e9 + 500.0
            est.future = pool.submit(lambda: 1 / 0)
            concurrent.futures.wait([est.future])
        est.last_method = "parametric"
        est.poll()
        assert float(est._status()[2]["processed_data_time_s"]) == 1.7e9 + 500.0
        est.mon_queue.append(("block", (1.7e9 + 180.0, 1.7e9 + 360.0)))
        assert float(est._status()[2]["processed_data_time_s"]) == 1.7e9 + 360.0
    finally:
        est.destroy_node()


def test_estimator_renames_the_last_map_and_a_restart_takes_the_renames_from_its_journal(
        ros, tmp_path, monkeypatch):
    """/tracks/renames that come after a restarted association's map apply to that map at
    once, and a restarted estimator reads its journal's maps with the renames in between,
    the old labels known from every earlier map (not the last one alone)."""
    from radar_bias.nodes.estimator import Estimator
    from radar_bias.ros import diagnostics
    from radar_bias_msgs.msg import TrackAircraft
    base = 1 << 40

    def message(frame_id, a, b):
        m = TrackAircraft()
        m.header.frame_id = frame_id
        m.track_id = convert._to_array(np.asarray(a, np.int64), "q")
        m.aircraft_id = convert._to_array(np.asarray(b, np.int64), "q")
        return m

    state = str(tmp_path / "state.json")
    monkeypatch.setattr(diagnostics, "_INCARNATION", 0)
    est = Estimator(parameter_overrides=[Parameter("state_file", value=state)])
    try:
        est.on_aircraft(message("aircraft_map/3", [5, 7], [5, 5]))
        # association process 1's map (its own ids), then the tracker's renames of process 1
        est.on_aircraft(message("aircraft_map/i1/1", [base + 3, base + 8], [base + 3, base + 3]))
        np.testing.assert_array_equal(est.aircraft[0], [base + 3, base + 8])
        est.on_renames(message("renames/1", [base + 3, base + 8], [5, 7]))
        np.testing.assert_array_equal(est.aircraft[0], [5, 7])     # applied to the last map
        np.testing.assert_array_equal(est.aircraft[1], [5, 5])     # its label: the old one
        est.on_renames(message("renames/1", [base + 3, base + 8], [5, 7]))   # the same again
        est._flush_journal()
    finally:
        est.close()
        est.destroy_node()
    monkeypatch.setattr(diagnostics, "_INCARNATION", 1)        # the supervisor's restart
    again = Estimator(parameter_overrides=[Parameter("state_file", value=state)])
    try:
        kinds = [k for k, _ in again.journal.records()]
        assert kinds.count(again.JOURNAL_RENAMES) == 1, kinds
        np.testing.assert_array_equal(again.aircraft[0], [5, 7])
        np.testing.assert_array_equal(again.aircraft[1], [5, 5])   # known from the first map
        assert again.renames[0] == 1
    finally:
        again.close()
        again.destroy_node()


def test_replay_publishes_raw_bytes_and_clock_and_record_writes_them(ros, small_bag, tmp_path):
    """replay (rate 0, /clock on) -> record (raw bytes) in one process: the recorded bag holds
    the source bag's messages byte for byte, and /clock carries the bag times."""
    from rosgraph_msgs.msg import Clock
    from radar_bias.io.bag import iter_raw
    from radar_bias.nodes.record import Record
    from radar_bias.nodes.replay import Replay
    topics = ["/radar/sites", "/radar/A/plots"]
    out = tmp_path / "rec"
    rec = Record(parameter_overrides=[Parameter("output", value=str(out)), Parameter("topics", value=topics),
                                      Parameter("end_stages", value=["replay"])])
    h = Harness(rec)
    try:
        h.got["/clock"] = []
        h.node.create_subscription(Clock, "/clock", h.got["/clock"].append,
                                   rclpy.qos.QoSProfile(depth=100000, reliability=rclpy.qos.ReliabilityPolicy.RELIABLE))
        rep = Replay(parameter_overrides=[Parameter("bag", value=str(small_bag)), Parameter("rate", value=0.0),
                                          Parameter("topics", value=topics), Parameter("clock", value=True),
                                          Parameter("duration_s", value=60.0),
                                          Parameter("wait_subscribers", value=1),
                                          Parameter("exit_when_done", value=False)])
        h.nodes.append(rep)
        h.executor.add_node(rep)
        assert h.spin_until(lambda: getattr(rec, "done", False), 60)
        src = [(t, bytes(raw), ts) for t, _, ts, raw in iter_raw(small_bag, topics)]
        t0 = src[0][2]
        src = [m for m in src if (m[2] - t0) * 1e-9 <= 60.0]
        got = [(t, bytes(raw)) for t, _, _, raw in iter_raw(out, topics)]
        assert sorted(got) == sorted((t, raw) for t, raw, _ in src)
        assert h.spin_until(lambda: len(h.got["/clock"]) >= len(src) - 1, 10)
        clock = [c.clock.sec * 10**9 + c.clock.nanosec for c in h.got["/clock"]]
        assert clock == sorted(clock) and set(clock) <= {ts for _, _, ts in src}
    finally:
        h.close()


def test_replay_waits_for_the_slowest_stage_and_not_for_a_silent_one(ros, small_bag):
    """Flow control (monitoring.pacing): with max_lead_s = 60 the replay sends no plot batch
    more than 60 s of data time ahead of the processed_data_time_s a stage reports on
    /diagnostics; a newer report lets it go on; once the stage falls silent for
    pace_timeout_s the replay plays to the end."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from radar_bias.io.bag import iter_raw
    from radar_bias.io.cdr import header_stamp_sec
    from radar_bias.nodes.replay import Replay
    topic = "/radar/A/plots"
    stamps = [header_stamp_sec(bytes(raw)) for _, _, _, raw in iter_raw(small_bag, [topic])]
    t_first = stamps[0]
    h = Harness()
    diag = h.node.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
    got = []
    h.node.create_subscription(PlotBatch, topic, lambda m: got.append(m.header.stamp.sec), qos.STREAM)

    def report(t):
        kv = [KeyValue(key="pid", value="1"), KeyValue(key="processed_data_time_s", value=f"{t:.3f}")]
        diag.publish(DiagnosticArray(status=[DiagnosticStatus(name="radar_bias/estimator", values=kv)]))

    report(t_first)
    rep = Replay(parameter_overrides=[Parameter("bag", value=str(small_bag)), Parameter("rate", value=0.0),
                                      Parameter("topics", value=["/radar/sites", topic]),
                                      Parameter("max_lead_s", value=60.0), Parameter("pace_timeout_s", value=3.0),
                                      Parameter("wait_subscribers", value=1),
                                      Parameter("exit_when_done", value=False)])
    h.nodes.append(rep)
    h.executor.add_node(rep)
    try:
        beat = [time.monotonic()]

        def beating(t):
            def check():
                if time.monotonic() - beat[0] > 0.5:       # the stage keeps reporting
                    beat[0] = time.monotonic()
                    report(t)
                return False
            return check
        assert h.spin_until(lambda: rep.pacer.stages.get("estimator") is not None and rep.state == "playing", 20)
        h.spin_until(beating(t_first), 2.0)                 # held: nothing past the lead goes out
        assert got and max(got) <= t_first + 60 and rep.pacer.holding and rep.state == "playing"
        held_at = len(got)
        h.spin_until(beating(t_first + 600), 2.0)           # the stage got on: so does the replay
        assert len(got) > held_at and max(got) <= t_first + 660 and rep.pacer.holding
        # silent: after pace_timeout_s the replay no longer waits for it
        assert h.spin_until(lambda: rep.state == "done", 30)
        assert h.spin_until(lambda: len(got) == len(stamps), 10)
        assert rep.pacer.held >= 2
    finally:
        h.close()


def test_tracker_keeps_up_with_the_data_between_timer_ticks(ros):
    """Fed a fast stream (no timer tick in between), the tracker smooths whenever the data
    have advanced step_data_s, so the final step has only the tail left; every confirmed
    row is published exactly once."""
    from _tracking_fixture import small_sim
    from radar_bias.tracking.chain import track_plots
    from radar_bias.tracking.stream import aircraft_labels
    from radar_bias.nodes.tracker import Tracker
    from radar_bias_msgs.msg import TrackAircraft, TrackPlots

    sim = small_sim(3)
    ref = track_plots(sim.sites, sim.plots.select(np.argsort(sim.plots.time_s, kind="stable")))
    conf = ref.track_id >= 0
    tracks, labels = aircraft_labels(ref.track_id[conf], ref.aircraft_id[conf])
    tracker = Tracker(parameter_overrides=[Parameter("step_data_s", value=60.0),
                                           Parameter("period_s", value=3600.0)])
    rows = []
    tracker.pub.publish = lambda m: rows.append((len(m.time_s), tracker.end.sent))
    try:
        tracker.on_sites(_sites_msg(sim.sites))
        amap = TrackAircraft()
        amap.header.frame_id = "aircraft_map/1"
        amap.track_id = convert._to_array(tracks, "q")
        amap.aircraft_id = convert._to_array(labels, "q")
        tracker.on_aircraft(amap)
        order = np.argsort(ref.plots.time_s, kind="stable")
        for part in np.array_split(order, 40):               # ~40 messages, in time order
            p = ref.plots.select(part)
            msg = TrackPlots()
            msg.radar_ids = [s.radar_id for s in sim.sites]
            convert.set_frame(msg, ref.frame)
            enu = ref.filtered_enu[part]
            convert.fill_arrays(msg, convert.TRACK_PLOT_FIELDS, {
                "radar_index": p.radar, "time_s": p.time_s, "range_m": p.range_m,
                "azimuth_rad": p.azimuth_rad, "altitude_m": p.altitude_m,
                "target_address": p.target_address, "track_number": p.track_number,
                "track_id": ref.track_id[part], "east_m": enu[:, 0], "north_m": enu[:, 1],
                "up_m": enu[:, 2]})
            tracker.on_tracks(msg)
        before_final = sum(n for n, _ in rows)
        tracker.step(final=True)
        total = sum(n for n, _ in rows)
        assert total == int(conf.sum())
        span = float(np.ptp(ref.plots.time_s))
        assert span > 10 * 60.0
        # only about lag + end + one step of data is left for the final step
        assert total - before_final < 0.25 * total, (before_final, total)
    finally:
        tracker.destroy_node()


class _FakeTime:
    """The association module's ``time`` with a wall clock the test moves (``now``)."""

    def __init__(self, now=1000.0):
        self.now = now

    def monotonic(self):
        return self.now

    def __getattr__(self, name):          # process_time, perf_counter: the real ones
        return getattr(time, name)


def test_association_takes_the_batches_waiting_in_its_readers_before_calling_a_radar_silent(ros, monkeypatch):
    """The loss of the 24-hour run (issue 14), deterministically: radar 0's reader held a
    backlog without new-data events and it was taken by hand in one long callback (the
    chain stepping through the backlog: ~70 s of wall clock there). Meanwhile nothing else
    was taken, so the other radars' batches waited unread in their readers, their last
    arrival grew older than reorder_hold_s and the progress markers (not taken either) still
    said they were complete: the ReorderBuffer left them out as silent, the chain went on
    with radar 0 to max_latency_s behind its newest plot, and the waiting batches then came
    behind it (out_of_order; on the old code here several thousand plots). The node must
    look in a reader before it leaves a radar out: no plot rejected, the offline tracks."""
    import radar_bias.nodes.association as assoc_mod
    from rclpy.duration import Duration
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    from _tracking_fixture import small_sim
    from radar_bias.tracking.chain import track_plots

    fake = _FakeTime()
    monkeypatch.setattr(assoc_mod, "time", fake)
    sim = small_sim(3)
    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    ids = [s.radar_id for s in sim.sites]
    # sector batches of 1 s per radar, in the replay's (time) order
    key = np.floor(plots.time_s - plots.time_s[0]).astype(np.int64) * len(ids) + plots.radar
    batches = []
    for k in np.unique(key):
        sel = np.flatnonzero(key == k)
        p = plots.select(sel)
        cols = {c: getattr(p, c) for c in ("time_s", "range_m", "azimuth_rad", "altitude_m",
                                           "target_address", "track_number")}
        rid = ids[int(p.radar[0])]
        batches.append((float(p.time_s[-1]), rid, convert.fill_plot_batch(PlotBatch(), rid, cols), sel))
    batches.sort(key=lambda b: b[0])
    t0 = plots.time_s[0]
    t_stalled, t_others, t_end = t0 + 200.0, t0 + 300.0, t0 + 600.0
    stalled = ids[0]

    assoc = assoc_mod.Association(parameter_overrides=[
        Parameter("resend_wait_s", value=0.0), Parameter("reorder_hold_s", value=5.0),
        Parameter("max_batch_plots", value=200)])
    h = Harness(assoc)
    try:
        assoc.on_sites(_sites_msg(sim.sites))
        pubs = {r: h.node.create_publisher(PlotBatch, qos.plots_topic(r), qos.STREAM) for r in ids}
        assert h.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()))
        counts = dict.fromkeys(ids, 0)
        # 1. as delivered: radar 0 up to t_stalled (its later batches stay in its reader),
        #    the others up to t_others; the progress markers announce what the replay sent
        backlog, waiting, sent = [], [], []
        for t, rid, msg, sel in batches:
            if t > t_end:
                break
            sent.append(sel)
            if t <= t_others:
                counts[rid] += 1
            if t > t_others:
                (backlog if rid == stalled else waiting).append((rid, msg))
            elif rid == stalled and t > t_stalled:
                backlog.append((rid, msg))
            else:
                fake.now += 0.001
                assoc._take(serialize_message(msg), qos.plots_topic(rid))
        assoc.on_progress(String(data=json.dumps({"counts": {qos.plots_topic(r): n for r, n in counts.items()}})))
        assoc.process()
        # 2. the others' later batches reach their readers (not taken: no spin) ...
        for rid, msg in waiting:
            pubs[rid].publish(msg)
        assert all(p.wait_for_all_acked(Duration(seconds=30)) for p in pubs.values())
        # ... while radar 0's backlog is taken by hand, 50 ms of chain work a batch
        for rid, msg in backlog:
            fake.now += 0.05
            assoc._take(serialize_message(msg), qos.plots_topic(rid))
        assert fake.now - 1000.0 > 2 * assoc.p["reorder_hold_s"]
        # 3. the executor delivers whatever is still in the readers; the end
        n_waiting = sum(1 for _ in waiting)
        others = [qos.plots_topic(r) for r in ids[1:]]
        assert h.spin_until(lambda: sum(assoc.received.get(t, 0) for t in others) >= n_waiting
                            + sum(counts[r] for r in ids[1:]))
        assoc.process(flush=True)
        rejected = assoc.rejected_counts()
        assert rejected.get("out_of_order", 0) == 0, rejected
        assert sum(rejected.values()) == 0, rejected
        # every plot sent went through the chain once: the offline chain's tracks and aircraft
        ref = track_plots(sim.sites, plots.select(np.sort(np.concatenate(sent))))
        assert assoc.chain.memory_plots() == len(ref.plots)
        got = assoc.chain.result()
        np.testing.assert_array_equal(got.plots.time_s, ref.plots.time_s)
        np.testing.assert_array_equal(got.track_id, ref.track_id)
        np.testing.assert_array_equal(got.aircraft_id, ref.aircraft_id)
    finally:
        h.close()


def test_association_counts_and_names_the_radar_of_plots_behind_the_processed_chunk(ros):
    """Plots that come after the chain processed their chunk (here: a radar first heard 100 s
    of data after the other) are rejected out_of_order, counted per radar on /diagnostics."""
    from rclpy.serialization import serialize_message
    from radar_bias.nodes.association import Association
    other = RadarSite("T2", 47.2, 2.7, 100.0, 40.0, float(np.radians(0.06)), 4.0, True)
    assoc = Association(parameter_overrides=[Parameter("resend_wait_s", value=0.0)])
    try:
        assoc.on_sites(_sites_msg([SITE, other]))
        for k in range(30):
            assoc._take(serialize_message(_batch(5, 1.7e9 + 4.0 * k, k)[1]), qos.plots_topic("T1"))
        assoc.process()
        done = assoc.chain.tracker.processed_until()
        assert done > 1.7e9 + 60.0
        late = _batch(6, 1.7e9 + 10.0, 99, radar_id="T2")[1]
        assoc._take(serialize_message(late), qos.plots_topic("T2"))
        assoc.process()
        assert assoc.late_plots == {"T2": 6}
        assert assoc.rejected_counts()["out_of_order"] == 6
        _, _, extra = assoc._status()
        assert extra["out_of_order T2"] == 6
    finally:
        assoc.destroy_node()


def test_association_and_tracker_heartbeats_count_the_steps_of_long_computations(ros):
    """The watchdog's progress of the association and the tracker includes
    ``model.work``: a node inside one long cross-radar map or smoothing step (minutes at
    ARTAS size, no message taken meanwhile) is working, not stalled."""
    from radar_bias.nodes.association import Association
    from radar_bias.nodes.tracker import Tracker
    from radar_bias.model import work

    nodes = [Association(), Tracker()]
    try:
        for node in nodes:
            before = node.diag.heartbeat()[0]
            work.tick(7)
            assert node.diag.heartbeat()[0] == before + 7, type(node).__name__
    finally:
        for node in nodes:
            node.diag.stop()
            node.destroy_node()


def test_association_wall_clock_maps_leave_the_chain_most_of_the_time():
    """A wall-clock cross-radar map waits the last map's duration / cross_radar_max_share
    from its start (on a 48-radar network one map took minutes, and a map every 2.5 s of
    wall clock would leave the chain no time); a fast map keeps the period."""
    from types import SimpleNamespace
    from radar_bias.nodes.association import Association

    now = [100.0]
    maps = []
    node = SimpleNamespace(chain=SimpleNamespace(_newest=50.0), map_data=0.0, map_wall=100.0,
                           clock=lambda: now[0], last_map_s=0.1,
                           p={"cross_radar_period_s": 5.0, "cross_radar_max_share": 0.25})
    node.publish_aircraft = lambda: (maps.append(now[0]), setattr(node, "map_wall", now[0]))
    for t in (101.0, 102.6):
        now[0] = t
        Association.on_cross_timer(node)
    assert maps == [102.6]                       # a fast map: every half period, as before
    node.last_map_s = 120.0                      # the map at 102.6 took two minutes ...
    for t in (105.2, 200.0, 500.0, 582.5, 583.0):
        now[0] = t
        node.chain._newest += 10.0
        Association.on_cross_timer(node)
    assert maps == [102.6, 583.0]                # ... the next waits 480 s from its start


def test_estimator_journal_bound_reads_stamps_from_cdr_and_does_not_repeat_itself(tmp_path):
    """The journal bound keeps the newest map and the rows of the last window_s, reading
    each stamp from the CDR bytes (io.cdr.header_stamp_sec = the deserialized stamp); when
    the window itself is over journal_max_bytes (nothing to drop: a 48-radar network's
    15 minutes) the next bound waits until the journal grew by half, instead of reading the
    whole journal at every flush (minutes of a blocked executor, then watchdog restarts)."""
    from types import SimpleNamespace
    from rclpy.serialization import serialize_message
    from radar_bias.io.cdr import header_stamp_sec
    from radar_bias.io.journal import MessageJournal
    from radar_bias.nodes.estimator import Estimator
    from radar_bias_msgs.msg import TrackAircraft, TrackSmoothed

    def smoothed(sec, n=2000):
        m = TrackSmoothed()
        m.header.stamp.sec = sec
        m.time_s = np.full(n, float(sec)).tolist()
        return serialize_message(m)

    payloads = [smoothed(s) for s in range(0, 7200, 60)]
    assert [header_stamp_sec(p) for p in payloads] == list(range(0, 7200, 60))
    warned = []
    node = SimpleNamespace(journal=MessageJournal(str(tmp_path / "j")), journal_bound_at=0.0,
                           p={"journal_max_bytes": 2**20, "window_s": 3600.0},
                           JOURNAL_SMOOTHED=1, JOURNAL_AIRCRAFT=2, JOURNAL_RENAMES=3,
                           get_logger=lambda: SimpleNamespace(warning=warned.append, error=warned.append),
                           diag=SimpleNamespace(count=lambda *a: None))
    node._bound_journal = lambda: Estimator._bound_journal(node)
    old_map, new_map = serialize_message(TrackAircraft()), serialize_message(TrackAircraft(track_id=[7]))
    node.journal.append(2, old_map)
    for p in payloads:
        node.journal.append(1, p)
    node.journal.append(2, new_map)
    Estimator._flush_journal(node)                     # 120 x 16 kB: over 1 MiB, bound
    kept = list(node.journal.records())
    assert kept[0] == (2, new_map)
    assert [header_stamp_sec(p) for _, p in kept[1:]] == list(range(3540, 7200, 60))
    assert len(warned) == 1 and node.journal_bound_at == 1.5 * node.journal.bytes
    # everything left is within the window: more flushes do not bound again ...
    for s in range(7200, 7200 + 60 * 20, 60):
        node.journal.append(1, smoothed(s))
        Estimator._flush_journal(node)
    assert node.journal.bytes > 2**20 and len(warned) == 1
    # ... until the journal has grown by half
    grown = 0
    while len(warned) == 1:
        node.journal.append(1, smoothed(9000 + grown))
        Estimator._flush_journal(node)
        grown += 1
    assert grown > 5 and len(warned) == 2
