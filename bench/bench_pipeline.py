"""Benchmark of the live pipeline: separate node processes over DDS (EventsExecutor).

1. transport baseline: the default scenario's plot batches (``/radar/sites`` + every
   ``/radar/<id>/plots``, no truth topics) replayed as fast as possible into a no-op
   subscriber taking the raw bytes: plots/s from its first to its last received batch
   (the same raw subscriber measures every stage, so it costs the pipeline little);
2. throughput: the same stream through association -> tracker and corrector (separate
   processes), replayed as fast as possible; plots/s from the first corrected batch to the
   tracker's end-of-stream marker (sent after its final smoothing, which follows the
   association's final flush), its ratio to (1), and dropped messages (replayed - received
   by the association, replayed - corrected);
3. corrector latency: the whole pipeline (association, tracker, estimator, corrector) with
   the first ``--latency-seconds`` of the bag replayed at ``--latency-rate`` x real time; a
   subscriber takes every raw batch and its corrected twin and reports
   t(corrected received) - t(raw received): median, p99, max;
4. agreement: ``radar-bias pipeline`` over the whole bag (rate 0, all nodes) vs
   ``radar-bias estimate`` on the same bag (same method): |live - offline| / CRLB sigma
   per radar and parameter.

Usage: scripts/run python bench/bench_pipeline.py [--bag DIR] [--skip-agreement]
(``--bag`` default: simulate config/scenarios/default.yaml into a temporary directory).
Prints one JSON document. The machine's other load shows in every wall-clock figure: compare
(2) with (1) of the same run, not across runs; ``plots_per_cpu_s`` (CPU seconds of each node
from its first input to its end marker) is the figure the load does not change.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


# ------------------------------------------------------------------ the measuring subscriber
def sink_main(argv):
    """A subscriber node (own process): receive times of every message of ``--topics``
    (PlotBatch) and of the end markers of ``--end-stages``; exits when it has ``--expect``
    messages per topic and every marker (or ``--timeout``), writes ``--out`` (JSON)."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--topics", nargs="+", required=True)
    ap.add_argument("--expect", nargs="+", type=int, required=True)
    ap.add_argument("--end-stages", nargs="*", default=[])
    ap.add_argument("--out", required=True)
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--stamps", action="store_true", help="record header stamps (latency matching)")
    a = ap.parse_args(argv)
    from rclpy.node import Node
    from std_msgs.msg import String

    from radar_bias.io.cdr import PlotBatchView
    from radar_bias.ros import qos
    from radar_bias.ros.runtime import spin_node
    from radar_bias_msgs.msg import PlotBatch

    class Sink(Node):
        def __init__(self):
            super().__init__("bench_sink")
            self.t = {t: [] for t in a.topics}
            self.stamp = {t: [] for t in a.topics}
            self.plots = {t: 0 for t in a.topics}
            self.markers = {}
            self.t0 = time.monotonic()
            for t in a.topics:
                # raw bytes: the measuring subscriber should cost the machine as little as it can
                self.create_subscription(PlotBatch, t, lambda m, t=t: self.on_msg(m, t), qos.STREAM, raw=True)
            self.create_subscription(String, qos.END_TOPIC, self.on_end, qos.END_MARKERS)
            self.create_timer(0.05, self.check)

        def on_msg(self, raw, topic):
            self.t[topic].append(time.time())
            view = PlotBatchView(raw)
            self.plots[topic] += view.lengths["time_s"]
            if a.stamps:
                self.stamp[topic].append(view.sec + 1e-9 * view.nanosec)

        def on_end(self, msg):
            doc = json.loads(msg.data)
            self.markers.setdefault(doc["stage"], (time.time(), doc))

        def check(self):
            complete = all(len(self.t[t]) >= n for t, n in zip(a.topics, a.expect)) and \
                all(s in self.markers for s in a.end_stages) and \
                all(len(self.t[t]) >= n for s in a.end_stages
                    for t, n in self.markers[s][1].get("counts", {}).items() if t in self.t)
            if complete or time.monotonic() - self.t0 > a.timeout:
                Path(a.out).write_text(json.dumps({"t": self.t, "stamp": self.stamp, "plots": self.plots,
                                                   "markers": self.markers, "complete": complete}))
                self.done = True

    sys.exit(spin_node(Sink, [sys.argv[0]]))


# ------------------------------------------------------------------ orchestration
def plot_counts(bag):
    from radar_bias.io.bag import iter_raw, typestore
    store = typestore()
    msgs, plots = {}, {}
    for topic, mt, _, raw in iter_raw(bag):
        if topic.startswith("/radar/") and topic.endswith("/plots"):
            msgs[topic] = msgs.get(topic, 0) + 1
            plots[topic] = plots.get(topic, 0) + len(store.deserialize_cdr(raw, mt).time_s)
    return msgs, plots


def run_stage(bag, nodes, sink_topics, sink_expect, end_stages, workdir, name, replay_extra=None,
              sink_stamps=False, timeout=180.0):
    """Start ``nodes`` + the sink + the replay; wait for the sink; stop everything."""
    from radar_bias.commands.pipeline import Supervisor, node_command, pipeline_env, shard_commands
    env = pipeline_env({k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"})
    logs = Path(workdir) / f"{name}.logs"
    logs.mkdir()
    sup = Supervisor(env, logs)
    out = Path(workdir) / f"{name}.json"
    params = str(ROOT / "config" / "pipeline.yaml")
    shards = [n for n in nodes if n.startswith("association_")]
    peak = PeakMemory(sup.procs, [n for n in nodes])
    try:
        for n, over in nodes.items():
            if n in shards:
                sup.start(n, shard_commands(params, len(shards))[n])
            else:
                sup.start(n, node_command(n, params, over))
        peak.start()
        sup.start("sink", [sys.executable, str(Path(__file__).resolve()), "sink", "--topics", *sink_topics,
                           "--expect", *map(str, sink_expect), "--end-stages", *end_stages,
                           "--out", str(out), "--timeout", str(timeout)] + (["--stamps"] if sink_stamps else []))
        topics = ["/radar/sites"] + [t for t in sink_topics if t.endswith("/plots")]
        replay = {"bag": str(bag), "rate": 0.0, "topics": sorted(set(topics) | set(replay_topics(bag))),
                  "wait_subscribers": len([n for n in nodes if n in ("association", "corrector") or n in shards])
                  + int(any(t.endswith("/plots") for t in sink_topics)),
                  "exit_when_done": False, **(replay_extra or {})}
        if "wait_topics" not in replay:
            replay["wait_topics"] = [t for t in sink_topics if not t.endswith("/plots")] + \
                (["/tracks/plots"] if "tracker" in nodes else [])
        sup.start("replay", node_command("replay", params, replay))
        t0 = time.monotonic()
        while sup.procs["sink"].poll() is None:
            crashed = {n: c for n, c in sup.exited().items() if n != "sink"}
            if crashed:
                raise RuntimeError(f"{name}: node(s) exited: {crashed} (logs in {logs})")
            if time.monotonic() - t0 > timeout + 30:
                raise RuntimeError(f"{name}: timeout")
            time.sleep(0.1)
    finally:
        peak.stop.set()
        sup.stop()
    doc = json.loads(out.read_text())
    doc["peak_rss_mb"] = dict(peak.hwm)
    return doc


class PeakMemory(threading.Thread):
    """Peak resident memory (VmHWM) of each node process, read while it runs."""

    def __init__(self, procs, names):
        super().__init__(daemon=True)
        self.procs, self.names, self.hwm, self.stop = procs, names, {}, threading.Event()

    def run(self):
        while not self.stop.is_set():
            for n in self.names:
                p = self.procs.get(n)
                if p is None or p.poll() is not None:
                    continue
                try:
                    for line in Path(f"/proc/{p.pid}/status").read_text().splitlines():
                        if line.startswith("VmHWM"):
                            self.hwm[n] = max(self.hwm.get(n, 0.0), int(line.split()[1]) / 1024.0)
                except OSError:
                    pass
            self.stop.wait(0.25)


def replay_topics(bag):
    from rosbags.rosbag2 import Reader
    with Reader(Path(bag)) as r:
        return [c.topic for c in r.connections
                if c.topic == "/radar/sites" or (c.topic.startswith("/radar/") and c.topic.endswith("/plots"))]


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "sink":
        return sink_main(sys.argv[2:])
    ap = argparse.ArgumentParser()
    ap.add_argument("--bag", default=None)
    ap.add_argument("--latency-rate", type=float, default=10.0)
    ap.add_argument("--latency-seconds", type=float, default=600.0)
    ap.add_argument("--skip-agreement", action="store_true")
    ap.add_argument("--method", default="least-squares")
    ap.add_argument("--association-shards", type=int, default=1,
                    help="throughput stage: the association as N shards (tracking/shards.py)")
    ap.add_argument("--stage-timeout", type=float, default=180.0,
                    help="throughput stage: seconds the sink waits for the end markers (a loaded "
                         "machine needs more for network12)")
    ap.add_argument("--stages", default="transport,throughput,latency,agreement",
                    help="comma-separated subset of transport,throughput,latency,agreement")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_pipeline_"))
    bag = args.bag
    if bag is None:
        bag = work / "default"
        subprocess.run([sys.executable, "-m", "radar_bias.cli", "simulate",
                        str(ROOT / "config/scenarios/default.yaml"), "--out", str(bag)],
                       check=True, capture_output=True, cwd=ROOT)
    msgs, plots = plot_counts(bag)
    topics = sorted(msgs)
    n_plots = int(sum(plots.values()))
    result = {"bag": str(bag), "plot_batches": int(sum(msgs.values())), "plots": n_plots,
              "executor": os.environ.get("RADAR_BIAS_EXECUTOR", "events")}

    stages = set(args.stages.split(","))
    if args.skip_agreement:
        stages.discard("agreement")
    # 1. transport baseline (always: the throughput is reported relative to it)
    base = run_stage(bag, {}, topics, [msgs[t] for t in topics], [], work, "transport")
    t_all = np.concatenate([np.asarray(base["t"][t]) for t in topics])
    base_s = float(t_all.max() - t_all.min())
    result["transport"] = {"plots_per_s": n_plots / base_s, "seconds": base_s,
                           "received_batches": int(sum(len(base["t"][t]) for t in topics)),
                           "complete": base["complete"]}

    corrected = [t + "_corrected" for t in topics]
    radar_ids = [t.split("/")[2] for t in topics]
    if "throughput" in stages:
        result["throughput"] = throughput(bag, work, topics, corrected, radar_ids, msgs, n_plots,
                                          result["transport"]["plots_per_s"], args.association_shards,
                                          timeout=args.stage_timeout)
    if "latency" in stages:
        result["corrector_latency_ms"] = latency(bag, work, topics, corrected, radar_ids, args)
    if "agreement" in stages:
        result["agreement"] = agreement(bag, work, args.method)
    result["peak_rss_children_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    print(json.dumps(result, indent=1))


def throughput(bag, work, topics, corrected, radar_ids, msgs, n_plots, transport_plots_per_s, shards=1,
               timeout=180.0):
    """Replay as fast as possible through association (or its shards) -> tracker and corrector."""
    assoc = ["association"] if shards <= 1 else [f"association_{k}" for k in range(shards)]
    nodes = {**{a: {} for a in assoc}, "tracker": {} if shards <= 1 else {"association_shards": shards},
             "corrector": {"radar_ids": radar_ids}}
    thr = run_stage(bag, nodes, corrected, [msgs[t] for t in topics], assoc + ["tracker", "corrector"],
                    work, "throughput", timeout=timeout)
    if shards > 1:      # the shards as one stage: the last marker, their CPU summed
        marks = [thr["markers"][a] for a in assoc if a in thr["markers"]]
        if len(marks) == len(assoc):
            last = max(m[0] for m in marks)
            summed = {k: sum(m[1].get(k) or 0.0 for m in marks)
                      for k in ("cpu_s", "stream_cpu_s", "chain_s", "cross_radar_s")}
            thr["markers"]["association"] = (last, {**marks[0][1], **summed})
            thr["shard_stream_cpu_s"] = [m[1].get("stream_cpu_s") for m in marks]
    t_first = min(min(thr["t"][t]) for t in corrected if thr["t"][t])
    t_corr_last = max(max(thr["t"][t]) for t in corrected if thr["t"][t])
    t_tracker = thr["markers"]["tracker"][0] if "tracker" in thr["markers"] else float("nan")
    t_assoc = thr["markers"]["association"][0] if "association" in thr["markers"] else float("nan")
    secs = max(t_tracker, t_corr_last) - t_first
    received_corr = int(sum(len(thr["t"][t]) for t in corrected))
    return {
        "plots_per_s": n_plots / secs, "seconds": secs,
        "association_done_s": t_assoc - t_first, "tracker_done_s": t_tracker - t_first,
        "corrector_done_s": t_corr_last - t_first,
        "corrector_plots_per_s": n_plots / (t_corr_last - t_first),
        "ratio_to_transport": (n_plots / secs) / transport_plots_per_s,
        "dropped_batches_corrector": int(sum(msgs.values())) - received_corr,
        "complete": thr["complete"],
        # the association sends its end marker only once every replayed batch has arrived
        "dropped_batches_association": 0 if "association" in thr["markers"] else None,
        "tracker_messages": thr["markers"].get("tracker", [0, {}])[1].get("counts", {}),
        # CPU seconds of each node process (whole life, start-up included): the load-free figure
        "cpu_s": {s: thr["markers"][s][1].get("cpu_s") for s in ("association", "tracker", "corrector")
                  if s in thr["markers"]},
        # CPU seconds from each node's first input to its end marker, and plots per such second:
        # what each stage does with a core of its own (the machine's other load left out)
        "stream_cpu_s": {s: thr["markers"][s][1].get("stream_cpu_s") for s in ("association", "tracker", "corrector")
                         if s in thr["markers"]},
        "plots_per_cpu_s": {s: n_plots / thr["markers"][s][1]["stream_cpu_s"]
                            for s in ("association", "tracker", "corrector")
                            if s in thr["markers"] and thr["markers"][s][1].get("stream_cpu_s")},
        "association_chain_s": thr["markers"].get("association", [0, {}])[1].get("chain_s"),
        "association_cross_radar_s": thr["markers"].get("association", [0, {}])[1].get("cross_radar_s"),
        "tracker_smooth_s": thr["markers"].get("tracker", [0, {}])[1].get("smooth_s"),
        "association_shards": shards,
        "shard_stream_cpu_s": thr.get("shard_stream_cpu_s"),
        # peak RSS (VmHWM) of every node process, and their sum
        "peak_rss_mb": {k: round(v, 1) for k, v in thr.get("peak_rss_mb", {}).items()},
        "summed_peak_rss_mb": round(sum(thr.get("peak_rss_mb", {}).values()), 1),
    }


def latency(bag, work, topics, corrected, radar_ids, args):
    """Corrector latency at a finite replay rate, the whole pipeline running."""
    nodes = {"association": {}, "tracker": {}, "estimator": {"period_s": 10.0},
             "corrector": {"radar_ids": radar_ids}}
    lat = run_stage(bag, nodes, topics + corrected, [0] * (2 * len(topics)), ["corrector"], work, "latency",
                    replay_extra={"rate": args.latency_rate, "duration_s": args.latency_seconds,
                                  "wait_topics": corrected},
                    sink_stamps=True, timeout=args.latency_seconds / args.latency_rate + 120)
    lats = []
    for t, c in zip(topics, corrected):
        raw = dict(zip(lat["stamp"][t], lat["t"][t]))
        for s, tc in zip(lat["stamp"][c], lat["t"][c]):
            if s in raw:
                lats.append(tc - raw[s])
    lats = np.asarray(lats) * 1e3
    return {
        "rate": args.latency_rate, "bag_seconds": args.latency_seconds, "batches": int(len(lats)),
        "median": float(np.median(lats)) if len(lats) else None,
        "p99": float(np.quantile(lats, 0.99)) if len(lats) else None,
        "max": float(lats.max()) if len(lats) else None}


def agreement(bag, work, method):
    from radar_bias.commands.pipeline import final_estimates
    from radar_bias.model.types import BIAS_PARAMETERS
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    t0 = time.monotonic()
    rec = work / "live"
    p = subprocess.run([sys.executable, "-m", "radar_bias.cli", "pipeline", "--replay", str(bag), "--record",
                        str(rec), "--rate", "0", "--method", method, "--timeout", "900"],
                       cwd=ROOT, env=env, capture_output=True, text=True)
    live_s = time.monotonic() - t0
    if p.returncode != 0:
        return {"error": p.stdout[-2000:] + p.stderr[-2000:]}
    js = work / "offline.json"
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "radar_bias.cli", "estimate", str(bag), "--method", method,
                    "--json", str(js)], cwd=ROOT, check=True, capture_output=True)
    offline_s = time.monotonic() - t0
    off = json.loads(js.read_text())
    sigma = {r["radar_id"]: r["sigma"] for r in off["crlb"]["radars"]}
    _, live = final_estimates(rec)
    live = {b.radar_id: b for b in live}
    out = {"method": method, "pipeline_seconds": live_s, "estimate_seconds": offline_s, "radars": {}}
    worst = 0.0
    for e in off["estimates"]:
        rid = e["radar_id"]
        row = {}
        for prm in BIAS_PARAMETERS:
            if prm in sigma[rid] and sigma[rid][prm] > 0:
                z = abs(getattr(live[rid], prm) - e[prm]) / sigma[rid][prm]
                row[prm] = {"live": getattr(live[rid], prm), "offline": e[prm], "diff_over_crlb": z}
                worst = max(worst, z)
        out["radars"][rid] = row
    out["max_diff_over_crlb"] = worst
    out["within_one_crlb_sigma"] = bool(worst < 1.0)
    return out


if __name__ == "__main__":
    main()
