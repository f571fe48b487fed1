"""A long stream through the live pipeline: memory and latency per simulated hour.

A scenario (default ``config/scenarios/default.yaml``) is stretched to ``--hours`` of data
at the same traffic density (``duration_s`` x hours, ``n_aircraft`` x hours: synthetic
aircraft enter uniformly over the duration), simulated into a temporary bag (or ``--bag``),
and replayed as fast as possible (``--rate 0``) through association, tracker, estimator
(parametric, whole-stream accumulation) and corrector, every node its own process. While
it runs, this script samples every node's resident memory (``/proc/<pid>/status`` VmRSS)
and CPU time once a second, and a stamp sink (own process) records the receive time and
header stamp of the first radar's raw and corrected batches, of ``/tracks/smoothed`` and of
``/bias/estimates``. The receive times of the raw batches map wall time to data time, so
that every sample falls in a simulated hour. Per simulated hour the JSON gives:

* ``rss_mb``: per node, the largest RSS in that hour (flat after the first windows: the
  association's ``window_s`` is an hour, the tracker's a few minutes);
* ``corrector_latency_ms``: median and p99 of (corrected batch received - raw batch
  received), the same batch (matched by stamp);
* ``tracker_lag_s``: median and max of (data time of the replay when a smoothed message
  arrives - its stamp): how far the smoothed rows trail the stream, in data seconds;
* ``estimates``: estimates published in that hour.

Each list has one entry per simulated hour and a last one for the end of stream (after the
replay's end marker: final flush, maps, smoothing and estimate); ``end_of_stream_s`` gives
each stage's end marker after the replay's.

``rss_growth_mb`` per node: largest RSS of the last simulated hour minus that of the
second (hour 1 still fills the windows). Usage:

    scripts/run python bench/bench_long_stream.py [--hours 24] [--scenario FILE] [--bag DIR]

Runs under ``flock /tmp/radar_bias_bench.lock`` on a shared machine; prints one JSON document.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
NODES = ("association", "tracker", "estimator", "corrector") + tuple(f"association_{k}" for k in range(8))
_STAMP = struct.Struct("<iI")       # std_msgs/Header stamp, right after the CDR encapsulation


def sink_main(argv):
    """Receive time and header stamp of every message of the topics (raw bytes); exits when
    the estimator's end marker is in (or ``--timeout``), writes ``--out`` (JSON)."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--radar", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--timeout", type=float, default=7200.0)
    a = ap.parse_args(argv)
    from rclpy.node import Node
    from std_msgs.msg import String

    from radar_bias.ros import qos
    from radar_bias.ros.runtime import spin_node
    from radar_bias_msgs.msg import BiasEstimateArray, PlotBatch, TrackSmoothed

    topics = {"raw": (PlotBatch, qos.plots_topic(a.radar), qos.STREAM),
              "corrected": (PlotBatch, qos.corrected_topic(a.radar), qos.STREAM),
              "smoothed": (TrackSmoothed, qos.TRACK_SMOOTHED_TOPIC, qos.STREAM),
              "estimates": (BiasEstimateArray, qos.ESTIMATES_TOPIC, qos.LATCHED)}

    class Sink(Node):
        def __init__(self):
            super().__init__("bench_long_sink")
            self.rec = {k: [] for k in topics}
            self.markers = {}
            self.t0 = time.monotonic()
            for k, (cls, topic, profile) in topics.items():
                self.create_subscription(cls, topic, lambda m, k=k: self.on_msg(m, k), profile, raw=True)
            self.create_subscription(String, qos.END_TOPIC, self.on_end, qos.END_MARKERS)
            self.create_timer(0.2, self.check)

        def on_msg(self, raw, key):
            sec, nsec = _STAMP.unpack_from(raw, 4)
            self.rec[key].append((time.time(), sec + 1e-9 * nsec))

        def on_end(self, msg):
            doc = json.loads(msg.data)
            self.markers.setdefault(doc["stage"], (time.time(), doc))

        def check(self):
            if "estimator" in self.markers or time.monotonic() - self.t0 > a.timeout:
                Path(a.out).write_text(json.dumps({"rec": self.rec, "markers": self.markers,
                                                   "complete": "estimator" in self.markers}))
                self.done = True

    sys.exit(spin_node(Sink, [sys.argv[0]]))


def stretched_scenario(path: Path, hours: float, out: Path) -> Path:
    """The scenario over ``hours`` at the same density (module docstring)."""
    doc = yaml.safe_load(path.read_text())
    doc["duration_s"] = float(doc.get("duration_s", 3600.0)) * hours
    syn = doc.get("traffic", {}).get("synthetic")
    if syn is None:
        raise SystemExit(f"{path}: --hours needs synthetic traffic")
    syn["n_aircraft"] = int(round(syn["n_aircraft"] * hours))
    doc["name"] = f"{doc.get('name', path.stem)}-{hours:g}h"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


class Sampler(threading.Thread):
    """RSS and CPU of every node process, once a second."""

    def __init__(self, procs):
        super().__init__(daemon=True)
        self.procs, self.samples, self.stop = procs, [], threading.Event()
        self.tck = os.sysconf("SC_CLK_TCK")

    def run(self):
        while not self.stop.is_set():
            now = time.time()
            for name, proc in list(self.procs.items()):
                if name not in NODES or proc.poll() is not None:
                    continue
                try:
                    status = Path(f"/proc/{proc.pid}/status").read_text()
                    stat = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                rss = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS"))
                self.samples.append((now, name, rss / 1024.0, (int(stat[11]) + int(stat[12])) / self.tck))
            self.stop.wait(1.0)


def bag_plots(bag, duration_s: float = 0.0) -> int:
    """Plots of the bag (of its first ``duration_s`` seconds, as the replay plays them)."""
    from radar_bias.io.bag import iter_raw
    from radar_bias.io.cdr import PlotBatchView
    n, t0 = 0, None
    for topic, _, stamp_ns, raw in iter_raw(bag):
        t0 = stamp_ns if t0 is None else t0
        if duration_s > 0 and (stamp_ns - t0) * 1e-9 > duration_s:
            break
        if topic.startswith("/radar/") and topic.endswith("/plots"):
            n += PlotBatchView(raw).lengths["time_s"]
    return int(n)


def per_hour(values_t, values, hours_of, n_hours, reduce):
    """reduce(values) per simulated hour, then for the end of stream (None where empty)."""
    out = []
    h = hours_of(np.asarray(values_t))
    for k in range(n_hours + 1):
        sel = np.asarray(values)[h == k] if len(values) else np.zeros(0)
        out.append(reduce(sel) if len(sel) else None)
    return out


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "sink":
        return sink_main(sys.argv[2:])
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--scenario", default=str(ROOT / "config/scenarios/default.yaml"))
    ap.add_argument("--bag", default=None, help="a bag to replay instead of simulating")
    ap.add_argument("--rate", type=float, default=0.0)
    ap.add_argument("--timeout", type=float, default=7200.0)
    ap.add_argument("--keep", action="store_true", help="keep the work directory")
    ap.add_argument("--duration-s", type=float, default=0.0,
                    help="replay only the first seconds of the bag (0 = all)")
    ap.add_argument("--association-shards", type=int, default=1)
    ap.add_argument("--params", default=str(ROOT / "config" / "pipeline.yaml"),
                    help="ROS parameter file of the nodes (e.g. one with replay max_lead_s: 0)")
    args = ap.parse_args()
    from radar_bias.commands.pipeline import (Supervisor, bag_radar_ids, node_command, pipeline_env,
                                              shard_commands)

    work = Path(tempfile.mkdtemp(prefix="bench_long_"))
    result = {"hours": args.hours, "rate": args.rate}
    bag = args.bag
    if bag is None:
        scen = stretched_scenario(Path(args.scenario), args.hours, work / "scenario.yaml")
        bag = work / "long.bag"
        t0 = time.monotonic()
        p = subprocess.run([sys.executable, "-m", "radar_bias.cli", "simulate", str(scen), "--out", str(bag)],
                           capture_output=True, text=True, cwd=ROOT)
        if p.returncode:
            raise SystemExit(p.stdout + p.stderr)
        result["simulate"] = {"scenario": str(scen), "seconds": time.monotonic() - t0,
                              "summary": p.stdout.strip().splitlines()[-1]}
    result["bag"] = str(bag)
    radar_ids = bag_radar_ids(str(bag))
    env = pipeline_env({k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
                       if not os.environ.get("ROS_DOMAIN_ID") else None)
    logs = work / "logs"
    logs.mkdir()
    sup = Supervisor(env, logs)
    params = str(Path(args.params).resolve())
    result["params"] = params
    sink_out = work / "sink.json"
    sampler = Sampler(sup.procs)
    try:
        shards = max(args.association_shards, 1)
        if shards > 1:
            for name, cmd in shard_commands(params, shards).items():
                sup.start(name, cmd)
        else:
            sup.start("association", node_command("association", params, {}))
        sup.start("tracker", node_command("tracker", params, {"association_shards": shards} if shards > 1 else {}))
        sup.start("estimator", node_command("estimator", params, {}))
        sup.start("corrector", node_command("corrector", params, {"radar_ids": radar_ids}))
        sup.start("sink", [sys.executable, str(Path(__file__).resolve()), "sink", "--radar", radar_ids[0],
                           "--out", str(sink_out), "--timeout", str(args.timeout)])
        sup.start("replay", node_command("replay", params, {
            "bag": str(bag), "rate": args.rate, "wait_subscribers": 2 + shards, "exit_when_done": False,
            "duration_s": args.duration_s,
            "topics": ["/radar/sites"] + [f"/radar/{r}/plots" for r in radar_ids],
            "wait_topics": [f"/radar/{radar_ids[0]}/plots_corrected", "/tracks/smoothed", "/bias/estimates"]}))
        sampler.start()
        t0 = time.monotonic()
        while sup.procs["sink"].poll() is None:
            crashed = {n: c for n, c in sup.exited().items() if n != "sink"}
            if crashed:
                raise RuntimeError(f"node(s) exited: {crashed} (logs in {logs})")
            if time.monotonic() - t0 > args.timeout + 60:
                raise RuntimeError("timeout")
            time.sleep(0.5)
    finally:
        sampler.stop.set()
        sup.stop()
    sink = json.loads(sink_out.read_text())
    rec = {k: np.asarray(v, float).reshape(-1, 2) for k, v in sink["rec"].items()}
    raw = rec["raw"]
    if len(raw) < 2:
        raise SystemExit("no raw batches received")
    order = np.argsort(raw[:, 0])
    wall, data = raw[order, 0], np.maximum.accumulate(raw[order, 1])
    data0 = float(data[0])
    n_hours = int(np.ceil((data[-1] - data0) / 3600.0 + 1e-9))

    def data_at(w):
        return np.interp(w, wall, data)

    # after the replay's end marker: the end of stream (final flush, maps, smoothing and
    # estimate), reported apart from the hours
    t_end = sink["markers"]["replay"][0] if "replay" in sink["markers"] else np.inf

    def hours_of(w):
        w = np.asarray(w, float)
        h = np.clip(((data_at(w) - data0) // 3600.0).astype(int), 0, n_hours - 1)
        return np.where(w > t_end, n_hours, h)

    samples = sampler.samples
    rss = {}
    for node in NODES:
        s = [(w, r) for w, n, r, _ in samples if n == node]
        if s:
            w, r = zip(*s)
            rss[node] = per_hour(w, r, hours_of, n_hours, lambda x: round(float(np.max(x)), 1))
    cpu = {n: max(c for _, m, _, c in samples if m == n) for n in NODES if any(m == n for _, m, _, _ in samples)}
    # corrector latency per hour (raw and corrected twins matched by stamp)
    cor = rec["corrected"]
    recv = dict(zip(raw[:, 1].tolist(), raw[:, 0].tolist()))
    lat = [(w, (w - recv[s]) * 1e3) for w, s in cor.tolist() if s in recv]
    lat_w, lat_v = (zip(*lat) if lat else ((), ()))
    sm = rec["smoothed"]
    lag_v = (data_at(sm[:, 0]) - sm[:, 1]) if len(sm) else np.zeros(0)
    est = rec["estimates"]
    result.update({
        "complete": sink["complete"], "simulated_hours": n_hours, "radars": radar_ids,
        "wall_s": float(wall[-1] - wall[0]), "data_s": float(data[-1] - data0),
        "node_cpu_s": cpu,
        "rss_mb": rss,
        # last simulated hour minus the second (the first still fills the windows)
        "rss_growth_mb": {n: (round(v[-2] - v[1], 1) if len(v) > 3 and v[-2] is not None and v[1] is not None
                              else None) for n, v in rss.items()},
        "end_of_stream_s": {k: round(v[0] - t_end, 2) for k, v in sink["markers"].items()},
        "corrector_latency_ms": {
            "median": per_hour(lat_w, lat_v, hours_of, n_hours, lambda x: round(float(np.median(x)), 3)),
            "p99": per_hour(lat_w, lat_v, hours_of, n_hours, lambda x: round(float(np.quantile(x, 0.99)), 3))},
        "tracker_lag_s": {
            "median": per_hour(sm[:, 0], lag_v, hours_of, n_hours, lambda x: round(float(np.median(x)), 1)),
            "max": per_hour(sm[:, 0], lag_v, hours_of, n_hours, lambda x: round(float(np.max(x)), 1))},
        # the estimator stamps with the wall clock: per hour, how many it published
        "estimates": per_hour(est[:, 0], est[:, 1], hours_of, n_hours, len) if len(est) else [],
        "end_markers": {k: v[1] for k, v in sink["markers"].items()},
    })
    n_plots = bag_plots(bag, args.duration_s)
    result["association_shards"] = shards
    result["plots"] = n_plots
    # first raw batch of the first radar to the estimator's end marker
    if "estimator" in sink["markers"]:
        result["plots_per_s"] = n_plots / (sink["markers"]["estimator"][0] - float(wall[0]))
    if not args.keep and args.bag is None:
        import shutil
        shutil.rmtree(work / "long.bag", ignore_errors=True)
    result["work"] = str(work)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
