"""Supervision of the live pipeline (issue 15), separate processes over scenario bags:

* a radar silent for 10 minutes that comes back and a radar whose clock jumps by 2.7 s are
  handled without any restart (watchdog limits 15 s and 20 s, shorter than the 30 s of wall clock the silence lasts at 20x): the silence by the
  association's silence logic, the jump by a rejection with a counter and a resync, in the
  association and the corrector; the estimates stay right;
* a node that keeps failing stops the pipeline, named with its log, after the allowed
  restarts;
* a restarted association gets the plots that were sent while it was down (the replay's
  re-sent window on /radar/<id>/plots_resent, ros.resend.PlotResender): every plot of the
  bag is on /tracks/plots, none twice from one process.
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from ros_helpers import ROOT, node_cmd, processes, require_ros, stop_session, wait_for

require_ros()

from radar_bias.io.bag import iter_raw, read_bag, typestore  # noqa: E402

SILENT, SILENCE = "B", (120.0, 720.0)        # seconds after the first plot: 10 minutes
JUMPER, JUMP_AT, JUMP_S = "A", 300.0, 2.7


def run_pipeline(bag, out, *extra, timeout=200):
    cmd = [sys.executable, "-m", "radar_bias.cli", "pipeline", "--replay", str(bag), "--record", str(out),
           *extra]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        text, _ = proc.communicate(timeout=timeout)
    finally:
        stop_session(proc)
    return proc.returncode, text


def last_statuses(bag):
    from radar_bias.nodes.record import record_typestore
    store = record_typestore()
    last = {}
    for _, mt, _, raw in iter_raw(bag, ["/diagnostics"]):
        for st in store.deserialize_cdr(raw, mt).status:
            last[st.name] = {kv.key: kv.value for kv in st.values} | {"_level": int(st.level) if not isinstance(st.level, bytes) else st.level[0],
                                                                    "_message": st.message}
    return last


def silent_and_jumping_bag(src: Path, dst: Path):
    from rosbags.rosbag2 import Reader, Writer
    store = typestore()
    msgs = list(iter_raw(src))
    t_first = min(ts for topic, _, ts, _ in msgs if topic.endswith("/plots")) * 1e-9
    out = []
    for topic, mt, ts, raw in msgs:
        t = ts * 1e-9 - t_first
        if topic == f"/radar/{SILENT}/plots" and SILENCE[0] <= t < SILENCE[1]:
            continue
        if topic == f"/radar/{JUMPER}/plots" and t >= JUMP_AT:
            m = store.deserialize_cdr(raw, mt)
            m.time_s = m.time_s + JUMP_S
            raw = store.serialize_cdr(m, mt)
        out.append((topic, mt, ts, raw))
    with Reader(src) as reader:
        conns_src = {c.topic: c for c in reader.connections}
    writer = Writer(dst, version=9)
    writer.open()
    conns = {t: writer.add_connection(t, c.msgtype, typestore=store, offered_qos_profiles=c.ext.offered_qos_profiles)
             for t, c in conns_src.items()}
    for topic, _, ts, raw in out:
        writer.write(conns[topic], ts, raw)
    writer.close()
    return t_first


def test_silent_radar_and_clock_jump_need_no_restart(small_bag, tmp_path):
    bag = tmp_path / "silent_jump"
    t_first = silent_and_jumping_bag(small_bag, bag)
    out = tmp_path / "rec"
    code, text = run_pipeline(bag, out, "--rate", "20", "--watchdog-silence", "15", "--watchdog-stall", "20")
    assert code == 0, text[-3000:]
    st = last_statuses(out)
    sup = st["radar_bias/supervisor"]
    assert sup["restarts_total"] == "0" and sup["_level"] == 0, sup
    assert "watchdog" not in text and "restarted" not in text
    assoc = st["radar_bias/association"]
    assert int(assoc["silence_events"]) >= 1
    assert int(assoc["clock_resyncs"]) == 1 and int(assoc["rejected_clock_jump"]) > 0
    log = (Path(str(out) + ".logs") / "association.log").read_text()
    scan = {s.radar_id: s.scan_period_s for s in read_bag(small_bag).sites}
    gap = re.search(rf"radar {SILENT} silent for ([0-9.]+) s of data time .* now back", log)
    assert gap and abs(float(gap.group(1)) - (SILENCE[1] - SILENCE[0])) < 2 * scan[SILENT], log[-3000:]
    jump = re.search(rf"radar {JUMPER}: clock jumped by ([-+0-9.]+) s", log)
    assert jump and abs(float(jump.group(1)) - JUMP_S) < 1e-3
    corr = st["radar_bias/corrector"]
    assert int(corr["rejected_clock_jump"]) > 0
    # corrected times of the jumping radar are on its old time base: input - jump - dt
    store = typestore()
    final = {}
    for _, mt, _, raw in iter_raw(out, ["/bias/estimates"]):
        final = {e.radar_id: e for e in store.deserialize_cdr(raw, mt).estimates}
    assert all(e.valid for e in final.values())
    inp = [store.deserialize_cdr(raw, mt) for _, mt, _, raw in iter_raw(bag, [f"/radar/{JUMPER}/plots"])]
    got = [store.deserialize_cdr(raw, mt) for _, mt, _, raw in iter_raw(out, [f"/radar/{JUMPER}/plots_corrected"])]
    by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in got}
    late = [m for m in inp if m.time_s.size and m.time_s[0] - t_first > JUMP_AT + 60.0]
    checked = 0
    for m in late:
        o = by_stamp.get((m.header.stamp.sec, m.header.stamp.nanosec))
        if o is None:
            continue
        # dt changes as the estimates converge; the jump itself is within 1 ms (test_clock)
        np.testing.assert_allclose(o.time_s, m.time_s - JUMP_S - final[JUMPER].time_offset_s, atol=0.05)
        checked += 1
    assert checked > 0.9 * len(late)
    # the estimates are still right: within 5 sigma of their own covariance of the truth
    truth = {b.radar_id: b for b in read_bag(small_bag).truth_biases}
    for rid, e in final.items():
        sd = np.sqrt(np.diag(np.asarray(e.covariance).reshape(4, 4)))
        for k, p in enumerate(("range_offset_m", "range_gain", "azimuth_offset_rad")):
            assert abs(getattr(e, p) - getattr(truth[rid], p)) < 5 * sd[k], (rid, p)


def test_a_node_that_keeps_failing_stops_the_pipeline(small_bag, tmp_path):
    import yaml
    doc = yaml.safe_load(Path(ROOT, "config/pipeline.yaml").read_text())
    doc["estimator"]["ros__parameters"]["method"] = "kalman-magic"        # fails at every start
    params = tmp_path / "bad.yaml"
    params.write_text(yaml.safe_dump(doc))
    out = tmp_path / "rec"
    code, text = run_pipeline(small_bag, out, "--rate", "0", "--params", str(params), "--restart-attempts",
                              "2", "--restart-backoff", "0.1", timeout=120)
    assert code == 1, text
    assert re.search(r"node estimator restarted .*restart 2\)", text), text
    assert "node estimator exited with code 1 (failed 3 times within 120 s): stopping the pipeline" in text
    assert "unknown method" in text          # its log's tail


def test_a_restarted_association_gets_the_plots_sent_while_it_was_down(small_bag, tmp_path):
    import os
    import signal
    import time
    from collections import Counter
    store = typestore()
    out = tmp_path / "rec"
    lst = lambda xs: "[" + ",".join(f"'{x}'" for x in xs) + "]"   # noqa: E731
    duration = 240.0                          # s of bag time, 24 s of wall clock at 10x
    assoc = node_cmd("association")
    replay = node_cmd("replay", f"bag:={small_bag}", "rate:=10.0", "wait_subscribers:=1",
                      f"duration_s:={duration}", "wait_topics:=['/tracks/plots']", "exit_when_done:=false")
    record = node_cmd("record", f"output:={out}", "topics:=['/tracks/plots']", "end_stages:=['association']",
                      "end_timeout_s:=20.0")
    with processes(record, assoc, replay) as procs:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:         # playing: then 6 s (60 s of data) and kill it
            line = procs[2].stdout.readline()
            if "playing" in line:
                break
        time.sleep(6.0)
        os.killpg(procs[1].pid, signal.SIGKILL)
        procs[1].wait(timeout=10)
        time.sleep(4.0)                           # 40 s of plots while no association runs
        env = dict(os.environ, RADAR_BIAS_INCARNATION="1")
        with processes(assoc, env=env) as again:
            assert wait_for(lambda: procs[0].poll() is not None, 120), "record did not finish"
            assert procs[0].returncode == 0, procs[0].stdout.read()[-3000:]
            log = again[0].stdout.read() if again[0].poll() is not None else ""
    t_first = None
    bag_plots = set()
    for topic, mt, ts, raw in iter_raw(small_bag):
        if not (topic.startswith("/radar/") and topic.endswith("/plots")):
            continue
        t_first = ts if t_first is None else t_first
        if (ts - t_first) * 1e-9 > duration:
            break
        m = store.deserialize_cdr(raw, mt)
        bag_plots |= {(m.radar_id, float(t)) for t in m.time_s}
    from radar_bias.nodes.record import record_typestore
    rstore = record_typestore()
    per_process = {}
    taken = set()
    for _, mt, _, raw in iter_raw(out, ["/tracks/plots"]):
        m = rstore.deserialize_cdr(raw, mt)
        if m.header.frame_id in taken:
            # sent again to a reader that joined (ros.resend.ResendingPublisher: the
            # recorder's match may be reported after it got the first messages); every
            # reader drops it by this id, as here
            continue
        taken.add(m.header.frame_id)
        process = m.header.frame_id.split("/")[1]
        per_process.setdefault(process, Counter()).update(
            (m.radar_ids[i], float(t)) for i, t in zip(m.radar_index, m.time_s))
    assert set(per_process) == {"0", "1"}, (per_process.keys(), log[-2000:])
    for c in per_process.values():
        assert max(c.values()) == 1                   # no plot twice from one process
    tracked = set(per_process["0"]) | set(per_process["1"])
    missing = bag_plots - tracked
    # the window re-sent to the second process goes back 600 s: it holds the whole run
    assert len(missing) == 0, (len(missing), len(bag_plots), sorted(missing)[:5])
