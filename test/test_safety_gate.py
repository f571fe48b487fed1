"""The safety gate in the live nodes (issue 12): estimates forced wrong are never applied.

* corrector: a bag replayed through the corrector (at 50x: /bias/estimates is latched
  depth 1, and as fast as possible a later estimate could overwrite an earlier one before
  delivery) carries, besides the plots, a good
  estimate at its head, then an implausible one (A's range offset 5 km) and one that jumps
  (A's azimuth offset +0.3 deg, hundreds of sigma, no confirmed change). Every corrected
  batch equals the batch corrected with the good estimate (a batch that came before the
  corrector had any estimate passes raw); /diagnostics says why, at ERROR.
* estimator: results forced wrong (out of bounds, a jump) are not published; the last
  valid estimate stays and the per-radar status is ERROR with the reason.
"""
from __future__ import annotations

import concurrent.futures
import math
import os

import numpy as np

from ros_helpers import node_cmd, processes, require_ros, wait_for

require_ros()

from radar_bias.io.bag import biases_to_msg, iter_raw, read_bag, serialize, typestore  # noqa: E402
from radar_bias.model.types import RadarBias  # noqa: E402

SIGMA = np.array([1.0, 2e-6, math.radians(0.001), 2e-3])


def _est(b: RadarBias) -> RadarBias:
    return RadarBias(b.radar_id, b.range_offset_m, b.range_gain, b.azimuth_offset_rad, b.time_offset_s,
                     valid=True, covariance=np.diag(SIGMA ** 2), plots_used=1000)


def forced_wrong_bag(src, dst):
    """src plus /bias/estimates: good at the head, out of bounds at 1/3, a jump at 2/3."""
    from rosbags.rosbag2 import Reader, Writer
    store = typestore()
    truth = {b.radar_id: _est(b) for b in read_bag(src).truth_biases}
    good = list(truth.values())
    bounds = [RadarBias(**{**vars(b), "range_offset_m": 5000.0}) if b.radar_id == "A" else b for b in good]
    jump = [RadarBias(**{**vars(b), "azimuth_offset_rad": b.azimuth_offset_rad + math.radians(0.3)})
            if b.radar_id == "A" else b for b in good]
    msgs = list(iter_raw(src))
    plots_ts = [ts for t, _, ts, _ in msgs if t.endswith("/plots")]
    t_lo, t_hi = min(plots_ts), max(plots_ts)
    mt = "radar_bias_msgs/msg/BiasEstimateArray"
    inject = [(t_lo - 1, good), (t_lo + (t_hi - t_lo) // 3, bounds), (t_lo + 2 * (t_hi - t_lo) // 3, jump)]
    out = [m[:4] for m in msgs] + [("/bias/estimates", mt, ts, serialize(biases_to_msg(b, "forced"), mt, store))
                                   for ts, b in inject]
    out.sort(key=lambda m: (m[2], m[0] != "/radar/sites"))
    with Reader(src) as reader:
        conns_src = {c.topic: c for c in reader.connections}
    writer = Writer(dst, version=9)
    writer.open()
    conns = {t: writer.add_connection(t, c.msgtype, typestore=store, offered_qos_profiles=c.ext.offered_qos_profiles)
             for t, c in conns_src.items()}
    conns["/bias/estimates"] = writer.add_connection("/bias/estimates", mt, typestore=store,
                                                     offered_qos_profiles=conns_src["/radar/sites"].ext.offered_qos_profiles)
    for topic, _, ts, raw in out:
        writer.write(conns[topic], ts, raw)
    writer.close()
    return truth


def test_corrector_never_applies_a_forced_wrong_estimate(small_bag, tmp_path):
    bag = tmp_path / "forced"
    good = forced_wrong_bag(small_bag, bag)
    ids = sorted(good)
    out = tmp_path / "rec"
    topics = [f"/radar/{r}/plots_corrected" for r in ids] + ["/diagnostics"]
    lst = lambda xs: "[" + ",".join(f"'{x}'" for x in xs) + "]"   # noqa: E731
    env = dict(os.environ)
    with processes(node_cmd("corrector", f"radar_ids:={lst(ids)}"),
                   node_cmd("record", f"output:={out}", f"topics:={lst(topics)}",
                            "end_stages:=['corrector']", "status_stages:=['corrector']"),
                   node_cmd("replay", f"bag:={bag}", "rate:=50.0", "wait_subscribers:=1",
                            f"wait_topics:={lst(topics[:-1])}", "exit_when_done:=false"), env=env) as procs:
        assert wait_for(lambda: procs[1].poll() is not None, 120), "record did not finish"
        assert procs[1].returncode == 0, procs[1].stdout.read()[-3000:]
        procs[0].terminate()
        log = procs[0].communicate(timeout=20)[0]
    store = typestore()
    raw_in = {r: [store.deserialize_cdr(raw, mt) for _, mt, _, raw in iter_raw(bag, [f"/radar/{r}/plots"])]
              for r in ids}
    for r in ids:
        got = [store.deserialize_cdr(raw, mt) for _, mt, _, raw in iter_raw(out, [f"/radar/{r}/plots_corrected"])]
        assert len(got) == len(raw_in[r]), r
        corrected_seen = False
        for m_in, m_out in zip(raw_in[r], got):
            rng, az, t = good[r].correct(m_in.range_m, m_in.azimuth_rad, m_in.time_s)
            if np.allclose(m_out.range_m, rng, atol=1e-6, rtol=0) and np.allclose(m_out.azimuth_rad, az, atol=1e-12, rtol=0):
                np.testing.assert_allclose(m_out.time_s, t, atol=1e-6, rtol=0)
                corrected_seen = True
                continue
            # not corrected with the good estimate: only a batch before any estimate came, raw
            assert not corrected_seen, (r, "a batch not corrected with the good estimate")
            np.testing.assert_array_equal(m_out.range_m, m_in.range_m)
            np.testing.assert_array_equal(m_out.azimuth_rad, m_in.azimuth_rad)
        assert corrected_seen, r
    # the two wrong estimates are in the log at ERROR with their reasons, and on /diagnostics
    assert "range_offset_m = 5000 m outside the plausible bound" in log, log[-3000:]
    assert "azimuth_offset_rad moved" in log and "without a confirmed change" in log
    from radar_bias.nodes.record import record_typestore
    rstore = record_typestore()
    last = {}
    for _, mt, _, raw in iter_raw(out, ["/diagnostics"]):
        for st in rstore.deserialize_cdr(raw, mt).status:
            last[st.name] = st
    a = last["radar_bias/corrector/A"]
    assert a.level == 2 and "safety gate" in a.message and "azimuth_offset_rad moved" in a.message
    vals = {kv.key: kv.value for kv in a.values}
    assert vals["gate_rejections"] == "2" and float(vals["range_offset_m"]) == round(good["A"].range_offset_m, 2)
    assert float(vals["estimate_age_s"]) >= 0
    assert last["radar_bias/corrector"].level == 2
    for r in ids[1:]:
        assert last[f"radar_bias/corrector/{r}"].level == 0


def test_estimator_never_publishes_a_forced_wrong_estimate(ros):
    from test_nodes_inprocess import Harness
    from radar_bias.estimators.base import EstimateResult
    from radar_bias.nodes.estimator import Estimator
    from radar_bias.ros import convert, qos
    from radar_bias_msgs.msg import BiasEstimateArray
    from diagnostic_msgs.msg import DiagnosticArray

    est = Estimator()
    est.state.set_radars(["A", "B"])
    h = Harness(est)
    try:
        h.listen(BiasEstimateArray, qos.ESTIMATES_TOPIC, qos.LATCHED)
        h.listen(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        good = [_est(RadarBias("A", 60.0, 1e-4, math.radians(0.1), 0.1)),
                _est(RadarBias("B", -40.0, -1e-4, math.radians(-0.05), -0.1))]

        def run(biases):
            fut = concurrent.futures.Future()
            fut.set_result((EstimateResult("parametric", biases, {}, 0.1), 0.1))
            est.future = fut
            n = len(h.got[qos.ESTIMATES_TOPIC])
            est.poll()
            assert h.spin_until(lambda: len(h.got[qos.ESTIMATES_TOPIC]) > n)
            return {b.radar_id: b for b in convert.estimates_from_msg(h.got[qos.ESTIMATES_TOPIC][-1])}

        pub = run(good)
        assert pub["A"].valid and pub["A"].range_offset_m == 60.0
        wrong = [RadarBias(**{**vars(good[0]), "range_gain": 0.05}), good[1]]        # out of bounds
        assert run(wrong)["A"].range_gain == 1e-4
        moved = [RadarBias(**{**vars(good[0]), "time_offset_s": 0.5}), good[1]]      # 141 sigma
        pub = run(moved)
        assert pub["A"].time_offset_s == 0.1 and pub["B"].valid
        st = est.monitor.guard.state["A"]
        assert st.error and st.rejected == {"bounds": 1, "jump": 1}

        def status():
            for m in reversed(h.got["/diagnostics"]):
                for s in m.status:
                    if s.name == "radar_bias/estimator/A":
                        return s
        est.diag.publish()
        assert h.spin_until(lambda: status() is not None and "time_offset_s moved" in status().message)
        s = status()
        assert s.level == b"\x02" and "safety gate" in s.message
        # a consistent estimate clears it
        ok = [RadarBias(**{**vars(good[0]), "range_offset_m": 60.5}), good[1]]
        assert run(ok)["A"].range_offset_m == 60.5
        assert not est.monitor.guard.state["A"].error
    finally:
        h.close()


def test_corrector_applies_the_state_file_without_an_estimator(ros, tmp_path):
    """A corrector (re)started while no estimator runs corrects with the state file's
    estimates and gives their age; a later estimate on the topic replaces them."""
    import json
    import time
    from test_nodes_inprocess import SITE, Harness, _batch, _matched, _sites_msg
    from rclpy.parameter import Parameter
    from radar_bias.nodes.corrector import Corrector
    from radar_bias.ros import convert, qos
    from radar_bias_msgs.msg import BiasEstimate, BiasEstimateArray, PlotBatch, RadarSiteArray

    saved = _est(RadarBias("T1", 80.0, 2e-4, math.radians(0.1), 0.2))
    state = tmp_path / "state.json"
    state.write_text(json.dumps({"method": "parametric", "saved_unix_s": time.time() - 100.0,
                                 "estimates": [saved.to_dict()]}))
    corr = Corrector(parameter_overrides=[Parameter("state_file", value=str(state))])
    h = Harness(corr)
    try:
        assert corr.source == {"T1": "state_file"} and 99.0 < corr.estimate_age_s("T1") < 200.0
        h.listen(PlotBatch, qos.corrected_topic("T1"), qos.PLOTS)
        sites_pub = h.node.create_publisher(RadarSiteArray, qos.SITES_TOPIC, qos.LATCHED)
        plots_pub = h.node.create_publisher(PlotBatch, qos.plots_topic("T1"), qos.PLOTS)
        sites_pub.publish(_sites_msg([SITE]))
        assert h.spin_until(lambda: "T1" in corr.pubs and _matched(plots_pub)()
                            and corr.pubs["T1"].get_subscription_count() >= 1)
        cols, msg = _batch(20, 1.7e9, 0)
        plots_pub.publish(msg)
        out = h.got[qos.corrected_topic("T1")]
        assert h.spin_until(lambda: len(out) == 1)
        r, az, t = saved.correct(cols["range_m"], cols["azimuth_rad"], cols["time_s"])
        np.testing.assert_allclose(convert.plot_batch_arrays(out[0])["range_m"], r, rtol=0, atol=1e-9)
        statuses = {n: (lvl, m, v) for n, lvl, m, v in corr._radar_statuses()}
        assert statuses["T1"][0] == 0 and statuses["T1"][2]["source"] == "state_file"
        # a consistent newer estimate on the topic takes over
        newer = _est(RadarBias("T1", 80.5, 2e-4, math.radians(0.1), 0.2))
        est_pub = h.node.create_publisher(BiasEstimateArray, qos.ESTIMATES_TOPIC, qos.LATCHED)
        est_pub.publish(convert.fill_estimates_msg(BiasEstimateArray(), BiasEstimate, "parametric", [newer]))
        assert h.spin_until(lambda: corr.source.get("T1") == "topic")
        assert corr.biases["T1"].range_offset_m == 80.5 and corr.estimate_age_s("T1") < 100.0
    finally:
        h.close()
