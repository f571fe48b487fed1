"""The live pipeline as separate processes (``radar-bias pipeline``) over scenario bags:
it reproduces the known biases of small.yaml (within the CRLB of the traffic) and equals
``radar-bias estimate`` on the same bag; a bag with faults (bad plots, a duplicate, a batch
of an unknown radar, arrays of unequal length, time going backwards, and a radar that falls
silent for two minutes and comes back) is counted by reason without losing good plots."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ros_helpers import ROOT, require_ros, stop_session

require_ros()

from radar_bias.io.bag import iter_raw, read_bag, typestore  # noqa: E402
from radar_bias.model.types import BIAS_PARAMETERS  # noqa: E402

SILENT_RADAR = "B"
SILENCE = (300.0, 420.0)        # seconds after the first plot: 15 of B's 8 s scans
N_SIGMA = 4.0                   # |error| bound in CRLB sigmas (P(false alarm) ~ 6e-5 each)


def run_pipeline(bag, out, *extra, timeout=150):
    """radar-bias pipeline in its own session; SIGINT (the pipeline stops its nodes), then
    SIGKILL, whatever happens."""
    cmd = [sys.executable, "-m", "radar_bias.cli", "pipeline", "--replay", str(bag), "--record", str(out),
           "--rate", "0", *extra]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        text, _ = proc.communicate(timeout=timeout)
    finally:
        stop_session(proc)
    return proc.returncode, text


@pytest.fixture(scope="module")
def offline(small_bag, tmp_path_factory):
    """``radar-bias estimate`` (parametric, the pipeline default) with its CRLB."""
    js = tmp_path_factory.mktemp("offline") / "ls.json"
    subprocess.run([sys.executable, "-m", "radar_bias.cli", "estimate", str(small_bag), "--method",
                    "parametric", "--json", str(js)], cwd=ROOT, check=True, capture_output=True)
    return json.loads(js.read_text())


def final_estimates(bag):
    store = typestore()
    last = None
    methods = []
    for _, mt, _, raw in iter_raw(bag, ["/bias/estimates"]):
        last = store.deserialize_cdr(raw, mt)
        methods.append(last.method)
    assert last is not None, "no /bias/estimates recorded"
    return {e.radar_id: e for e in last.estimates}, methods


def last_status(bag, node):
    from radar_bias.nodes.record import record_typestore
    store = record_typestore()
    last = None
    for _, mt, _, raw in iter_raw(bag, ["/diagnostics"]):
        for st in store.deserialize_cdr(raw, mt).status:
            if st.name == f"radar_bias/{node}":
                last = st
    assert last is not None, f"no diagnostics of {node}"
    return {kv.key: kv.value for kv in last.values}


def crlb_sigma(offline):
    """{radar: {parameter: CRLB sigma}} from the estimate command's JSON (BoundResult.to_dict)."""
    return {e["radar_id"]: e["sigma"] for e in offline["crlb"]["radars"]}


def check_against_truth(estimates, truth, sigma):
    """dr, g, da within N_SIGMA CRLB sigmas of the truth; time offsets relative (sum zero)."""
    ids = sorted(truth)
    dt_true = np.array([truth[r].time_offset_s for r in ids])
    dt_est = np.array([estimates[r].time_offset_s for r in ids])
    for k, r in enumerate(ids):
        e, t = estimates[r], truth[r]
        assert e.valid, r
        for p in ("range_offset_m", "range_gain", "azimuth_offset_rad"):
            err = getattr(e, p) - getattr(t, p)
            assert abs(err) < N_SIGMA * sigma[r][p], (r, p, err, sigma[r][p])
        err_dt = (dt_est[k] - dt_est.mean()) - (dt_true[k] - dt_true.mean())
        assert abs(err_dt) < N_SIGMA * sigma[r]["time_offset_s"], (r, err_dt)


def test_pipeline_reproduces_known_biases_and_offline_estimate(small_bag, offline, tmp_path):
    out = tmp_path / "rec"
    code, text = run_pipeline(small_bag, out)
    assert code == 0, text
    estimates, methods = final_estimates(out)
    assert methods[-1] == "parametric"
    truth = {b.radar_id: b for b in read_bag(small_bag).truth_biases}
    sigma = crlb_sigma(offline)
    check_against_truth(estimates, truth, sigma)
    # the live chain is the offline chain: the final estimate equals `radar-bias estimate`
    for e in offline["estimates"]:
        live = estimates[e["radar_id"]]
        for p in BIAS_PARAMETERS:
            assert abs(getattr(live, p) - e[p]) < 0.1 * sigma[e["radar_id"]][p], (e["radar_id"], p)
    # nothing dropped: every plot batch corrected and recorded
    published = {}
    for topic, *_ in iter_raw(small_bag):
        published[topic] = published.get(topic, 0) + 1
    for rid in truth:
        rec = sum(1 for _ in iter_raw(out, [f"/radar/{rid}/plots_corrected"]))
        assert rec == published[f"/radar/{rid}/plots"]
    assoc = last_status(out, "association")
    assert int(assoc["rejected_total"]) == 0 and int(assoc["missing_batches"]) == 0
    assert int(assoc["tracked_plots"]) == len(read_bag(small_bag).plots)


def make_faulty_bag(src: Path, dst: Path) -> dict:
    """Copy ``src`` with faults; returns the expected rejection counts."""
    from rosbags.rosbag2 import Reader, Writer
    store = typestore()
    msgs = list(iter_raw(src))
    t_first = min(ts for topic, _, ts, _ in msgs if topic.endswith("/plots")) * 1e-9
    lo, hi = t_first + SILENCE[0], t_first + SILENCE[1]
    a_topic, c_topic = "/radar/A/plots", "/radar/C_PSR/plots"
    out, expect = [], dict.fromkeys(("nonfinite_range", "negative_range", "azimuth_out_of_range",
                                     "duplicate_batch", "unknown_radar", "unequal_lengths",
                                     "time_backwards"), 0)
    a_seen = c_seen = 0
    for topic, mt, ts, raw in msgs:
        t = ts * 1e-9
        if topic.endswith(f"/{SILENT_RADAR}/plots") and lo <= t < hi:
            continue                              # the radar falls silent
        if topic == a_topic:
            a_seen += 1
            msg = store.deserialize_cdr(raw, mt)
            n = len(msg.time_s)
            if a_seen == 200 and n >= 3:            # three bad plots in a good batch
                msg.range_m = msg.range_m.copy()
                msg.azimuth_rad = msg.azimuth_rad.copy()
                msg.range_m[0], msg.range_m[1], msg.azimuth_rad[2] = np.nan, -10.0, 7.0
                raw = store.serialize_cdr(msg, mt)
                expect["nonfinite_range"] += 1
                expect["negative_range"] += 1
                expect["azimuth_out_of_range"] += 1
            out.append((topic, mt, ts, raw))
            if a_seen == 300 and n:                 # the same batch twice
                out.append((topic, mt, ts, raw))
                expect["duplicate_batch"] += n
            if a_seen == 400 and n:                 # an unknown radar id on A's topic
                msg.radar_id = "ZZ"
                out.append((topic, mt, ts, store.serialize_cdr(msg, mt)))
                expect["unknown_radar"] += n
            if a_seen == 500 and n:                 # time going backwards: 100 s old copy
                old = store.deserialize_cdr(raw, mt)
                old.time_s = old.time_s - 100.0
                old.range_m = old.range_m + 1.0     # not a byte-for-byte duplicate
                out.append((topic, mt, ts, store.serialize_cdr(old, mt)))
                expect["time_backwards"] += n
            continue
        if topic == c_topic:
            c_seen += 1
            if c_seen == 250:                       # arrays of unequal length
                msg = store.deserialize_cdr(raw, mt)
                n = len(msg.time_s)
                if n >= 2:
                    msg.range_m = msg.range_m[:-1]
                    out.append((topic, mt, ts, store.serialize_cdr(msg, mt)))
                    expect["unequal_lengths"] += n
                    continue
        out.append((topic, mt, ts, raw))
    with Reader(src) as reader:
        conns_src = {c.topic: c for c in reader.connections}
    writer = Writer(dst, version=9)
    writer.open()
    conns = {t: writer.add_connection(t, c.msgtype, typestore=store,
                                      offered_qos_profiles=c.ext.offered_qos_profiles)
             for t, c in conns_src.items()}
    for topic, _, ts, raw in out:
        writer.write(conns[topic], ts, raw)
    writer.close()
    return expect


def test_pipeline_counts_faults_and_survives_a_silent_radar(small_bag, offline, tmp_path):
    bag = tmp_path / "faulty"
    expect = make_faulty_bag(small_bag, bag)
    assert all(v > 0 for v in expect.values()), expect
    out = tmp_path / "rec"
    code, text = run_pipeline(bag, out)
    assert code == 0, text
    assoc = last_status(out, "association")
    for reason, n in expect.items():
        assert int(assoc[f"rejected_{reason}"]) == n, (reason, assoc)
    # every good plot went through: the bag's plots minus the rejected ones
    n_plots = 0
    store = typestore()
    for topic, mt, _, raw in iter_raw(bag):
        if topic.startswith("/radar/") and topic.endswith("/plots"):
            n_plots += max(len(store.deserialize_cdr(raw, mt).time_s), 0)
    # the unequal batch's length was counted as its longest array, the bag count uses time_s
    assert int(assoc["tracked_plots"]) == n_plots - sum(expect.values())
    assert int(assoc["silence_events"]) >= 1
    log = (Path(str(out) + ".logs") / "association.log").read_text()
    import re
    gap = re.search(rf"radar {SILENT_RADAR} silent for ([0-9.]+) s of data time .* now back", log)
    assert gap, log[-3000:]
    # the gap seen is the one cut out, to within one scan of B either side
    scan_b = {s.radar_id: s.scan_period_s for s in read_bag(small_bag).sites}[SILENT_RADAR]
    assert abs(float(gap.group(1)) - (SILENCE[1] - SILENCE[0])) < 2 * scan_b
    assert int(assoc.get("rejected_out_of_order", 0)) == 0
    # estimates still right (tolerance from the clean bag's CRLB, widened by the 2 minutes
    # of B that are missing: at most sqrt(900 / 780) more sigma)
    estimates, _ = final_estimates(out)
    truth = {b.radar_id: b for b in read_bag(small_bag).truth_biases}
    sigma = {r: {p: v * np.sqrt(900.0 / 780.0) for p, v in s.items()} for r, s in crlb_sigma(offline).items()}
    check_against_truth(estimates, truth, sigma)
    corr = last_status(out, "corrector")
    assert int(corr["rejected_unequal_lengths"]) == expect["unequal_lengths"]
    assert int(corr["rejected_nonfinite_range"]) == 1


def test_pipeline_with_two_association_shards_equals_one(small_bag, offline, tmp_path):
    """``--association-shards 2``: the tracker merges two regional shards; the stream is
    whole (exit 0, every corrected batch recorded) and the final estimate is the offline
    one within 0.25 CRLB sigma (the one-shard bound of the test above is 0.1; two shards
    group 0 plots differently on small.yaml offline, test_shards, but smooth their
    tracks from other steps)."""
    out = tmp_path / "rec2"
    code, text = run_pipeline(small_bag, out, "--association-shards", "2")
    assert code == 0, text
    estimates, _ = final_estimates(out)
    sigma = crlb_sigma(offline)
    for e in offline["estimates"]:
        live = estimates[e["radar_id"]]
        for p in BIAS_PARAMETERS:
            assert abs(getattr(live, p) - e[p]) < 0.25 * sigma[e["radar_id"]][p], (e["radar_id"], p)
