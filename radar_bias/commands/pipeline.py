"""``radar-bias pipeline --replay BAG --record OUT [--rate R] [--params config/pipeline.yaml]``

Runs the live pipeline over a bag, every node as its own process (own process group):

    replay -> /radar/<id>/plots -> association -> /tracks/plots, /tracks/aircraft
           -> tracker -> /tracks/smoothed -> estimator -> /bias/estimates
    /radar/<id>/plots + /bias/estimates -> corrector -> /radar/<id>/plots_corrected
    record: /bias/estimates, every plots_corrected, /diagnostics -> OUT (rosbag2)

Order: record, estimator, tracker, association and corrector start first; the replay
waits until every plot topic has its two subscribers (association, corrector) and every
recorded topic shows a publisher and a subscriber, then plays at ``--rate`` (1 = real
time, 0 = as fast as possible). Each stage passes an end-of-stream marker on
/pipeline/end once it has processed everything of its upstream (runtime.EndOfStream); the
estimator's comes after its final estimate, and the recorder exits once it has written
everything announced. Then the other nodes get SIGINT (then SIGTERM, then SIGKILL) and
the command prints the final estimates. Ctrl-C stops every node. Node logs:
``OUT.logs/<node>.log`` (every start of the node appended, with a header line) and
``OUT.logs/pids.json`` (rewritten at every start).

Supervision (``monitoring.supervision``; this command only wires it to processes and DDS).
A processing node (association, tracker, estimator, corrector) that exits is restarted
with backoff; one that fails more than ``--restart-attempts`` times within
``--restart-window`` seconds keeps failing, and only then the pipeline stops, naming it and
showing its log. The replay and the recorder are not restarted (their exit ends the run).
A watchdog reads every node's /diagnostics heartbeat: a node silent for
``--watchdog-silence`` s, or whose input waits while its progress has not moved for
``--watchdog-stall`` s, is reported at ERROR and killed (then restarted). The command's own
node ``supervisor`` publishes on /diagnostics (``radar_bias/supervisor``) the restarts of
every node, the watchdog's last finding and the nodes given up on; the recorder records it.
A restarted node gets ``RADAR_BIAS_INCARNATION`` (its restart count). The estimator restores
its state file on restart (``--state-file``, default ``OUT.logs/estimator-state.json``), and
the corrector starts from the same file, so that corrected output goes on with the last
valid estimate while the estimator is down; the association and the tracker rebuild from
the stream.

Environment: each run uses its own ``ROS_DOMAIN_ID`` unless the caller set one, and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set, so that runs on one machine do
not hear each other or the network; ``FASTRTPS_DEFAULT_PROFILES_FILE`` defaults to
``config/fastdds.xml`` (reliable writers heartbeat every 50 ms, so that a sample a busy
node missed is repaired at once and not after Fast DDS's default 3 s).

Running nodes on different machines. The nodes talk over DDS only (topics, parameters
and end markers), so any node can run on another host:

* give every process the same ``ROS_DOMAIN_ID`` (e.g. ``export ROS_DOMAIN_ID=42``) and
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (the default LOCALHOST of ``scripts/run``
  keeps traffic on the loopback interface);
* discovery uses UDP multicast on the subnet; where multicast is blocked, list the other
  hosts in ``ROS_STATIC_PEERS="hostA;hostB"`` (IP addresses or names, ``;``-separated) on
  every machine; open UDP ports 7400 + 250 * domain and up (the RTPS ports) in firewalls;
* start each node with its parameters, e.g. on host A ``scripts/run replay --ros-args
  --params-file config/pipeline.yaml -p bag:=/data/x`` and on host B ``scripts/run
  association --ros-args --params-file config/pipeline.yaml``; ``radar-bias param
  get estimator method`` works from any host of the domain;
* the clocks of the hosts do not matter to the estimates (plot times travel in the
  messages); they matter to latency figures only.
"""
from __future__ import annotations

import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

NODES_BEFORE_REPLAY = ("record", "estimator", "tracker", "association", "corrector")


def add_parser(subparsers):
    p = subparsers.add_parser("pipeline", help="run the live node pipeline over a bag")
    p.add_argument("--replay", metavar="BAG", help="bag to play")
    p.add_argument("--asterix-in", metavar="GROUP:PORT", default=None,
                   help="instead of a bag: live ASTERIX on this multicast group (or unicast address) "
                        "and port (node asterix_in; needs --sites)")
    p.add_argument("--asterix-out", metavar="GROUP:PORT", default=None,
                   help="also send the corrected plots as CAT048 there (node asterix_out)")
    p.add_argument("--sites", metavar="SITES.yaml", default=None, help="ASTERIX sites file (--asterix-in)")
    p.add_argument("--date", default=None, help="UTC date YYYY-MM-DD of the ASTERIX records (default: "
                   "the arrival clock's)")
    p.add_argument("--interface", default="", help="interface for the multicast join / sending")
    p.add_argument("--asterix-idle-end-s", type=float, default=0.0,
                   help="end the ASTERIX stream after this long without a datagram (0 = live, never)")
    p.add_argument("--record", required=True, metavar="OUT", help="rosbag2 directory to write")
    p.add_argument("--rate", type=float, default=0.0,
                   help="replay rate: 1 = real time, 0 = as fast as possible (default)")
    p.add_argument("--params", metavar="FILE", default=None,
                   help="ROS parameter file (default: config/pipeline.yaml of the package)")
    p.add_argument("--method", default=None, help="estimator method (overrides the file)")
    p.add_argument("--state-file", default=None, help="estimator state file")
    p.add_argument("--timeout", type=float, default=0.0, help="give up after this many s (0 = never)")
    p.add_argument("--storage", default="sqlite3", choices=("sqlite3", "mcap"))
    p.add_argument("--restart-attempts", type=int, default=5,
                   help="restarts of a node tolerated within --restart-window (default 5)")
    p.add_argument("--restart-window", type=float, default=120.0,
                   help="seconds over which restarts are counted (default 120)")
    p.add_argument("--restart-backoff", type=float, default=0.2,
                   help="first restart delay, doubled per failure in the window, at most 10 s")
    p.add_argument("--watchdog-silence", type=float, default=60.0,
                   help="a node without a /diagnostics heartbeat this long is restarted [s]")
    p.add_argument("--watchdog-stall", type=float, default=120.0,
                   help="a node whose input waits without progress this long is restarted [s]")
    p.add_argument("--record-input", action="store_true",
                   help="also record every /radar/<id>/plots (to compare input and corrected output)")
    p.add_argument("--no-supervision", action="store_true",
                   help="stop the pipeline at the first node exit (no restart, no watchdog)")
    p.add_argument("--association-shards", type=int, default=1, metavar="N",
                   help="run the association as N shards by region (tracking.shards), merged by the tracker")
    p.set_defaults(func=run)
    return p


def package_config(name: str) -> str | None:
    """A file of the package's config/: the source tree's, else an installed share/."""
    here = Path(__file__).resolve().parents[2] / "config" / name
    if here.is_file():
        return str(here)
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        cand = Path(prefix) / "share" / "radar_bias" / "config" / name
        if prefix and cand.is_file():
            return str(cand)
    return None


def default_params() -> str | None:
    return package_config("pipeline.yaml")


def pipeline_env(base=None) -> dict:
    env = dict(os.environ if base is None else base)
    if not env.get("ROS_DOMAIN_ID"):
        # 1..101 are valid on every OS; keep clear of 0 (everyone's default)
        env["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # 50 ms reliable-writer heartbeats (config/fastdds.xml): a sample a busy reader missed
    # is repaired within 50 ms instead of Fast DDS's default 3 s
    profile = package_config("fastdds.xml")
    if profile:
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", profile)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def bag_radar_ids(bag: str) -> list[str]:
    from radar_bias.io.bag import SITES_TOPIC, deserialize, iter_raw
    for _, msgtype, _, raw in iter_raw(bag, [SITES_TOPIC]):
        return [s.radar_id for s in deserialize(raw, msgtype).sites]
    raise ValueError(f"{bag}: no /radar/sites message")


def node_command(name: str, params_file: str | None, overrides: dict) -> list[str]:
    cmd = [sys.executable, "-m", f"radar_bias.nodes.{name}", "--ros-args"]
    if params_file:
        cmd += ["--params-file", params_file]
    for k, v in overrides.items():
        if isinstance(v, (list, tuple)):
            v = "[" + ",".join(f"'{x}'" for x in v) + "]"
        elif isinstance(v, bool):
            v = str(v).lower()
        cmd += ["-p", f"{k}:={v}"]
    return cmd


def shard_commands(params_file: str | None, count: int, extra: dict | None = None) -> dict:
    """{node name: command} of ``count`` association shards ``association_<k>``: the
    association's parameters of the file (its section does not apply to a renamed node),
    ``extra`` overrides, and the shard's own."""
    import yaml
    section = {}
    if params_file:
        doc = yaml.safe_load(Path(params_file).read_text()) or {}
        section = dict((doc.get("association") or {}).get("ros__parameters") or {})
    out = {}
    for k in range(count):
        over = {**section, **(extra or {}), "shard_count": count, "shard_index": k}
        out[f"association_{k}"] = node_command("association", params_file, over) + \
            ["-r", f"__node:=association_{k}"]
    return out


class Supervisor:
    """Unsupervised node processes (the benchmarks' runner): each in its own process group,
    none restarted; everything is stopped on ``stop``. ``radar-bias pipeline`` itself uses
    ``monitoring.supervision.ProcessSupervisor``."""

    def __init__(self, env, log_dir: Path):
        self.env, self.log_dir = env, log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs = {}

    def start(self, name, cmd):
        log = open(self.log_dir / f"{name}.log", "w")
        self.logs[name] = log
        from radar_bias.monitoring.supervision import _die_with_parent
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                            start_new_session=True, preexec_fn=_die_with_parent)

    def exited(self):
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, grace_s: float = 5.0):
        from radar_bias.monitoring.supervision import stop_process_groups
        stop_process_groups(list(self.procs.values()), grace_s)
        for log in self.logs.values():
            log.close()


def asterix_overrides(args):
    """(radar ids, source node name, its parameters, asterix_out parameters or None) of
    ``--asterix-in`` / ``--asterix-out`` (the ASTERIX proxy: nodes asterix_in, asterix_out)."""
    from radar_bias.io.asterix.sites import SiteTable
    from radar_bias.io.asterix.udp import parse_endpoint
    out_params = None
    if args.asterix_out:
        host, port = parse_endpoint(args.asterix_out)
        out_params = {"destination": host, "port": port}
        if args.interface:
            out_params["interface"] = args.interface
    if not args.asterix_in:
        return None, "replay", None, out_params
    if not args.sites:
        raise ValueError("--asterix-in needs --sites (the radar ids of the feed)")
    group, port = parse_endpoint(args.asterix_in)
    ids = [e.radar_id for e in SiteTable.load(args.sites).entries.values()]
    params = {"group": group, "port": port, "sites_file": str(Path(args.sites).resolve()),
              "idle_end_s": float(args.asterix_idle_end_s), "wait_subscribers": 2,
              "wait_sites_subscribers": 4 + bool(out_params), "wait_timeout_s": 120.0}
    # (an empty string is not a valid -p override: leave the file's value)
    params.update({k: v for k, v in (("interface", args.interface), ("date", args.date)) if v})
    return ids, "asterix_in", params, out_params


PROCESSING = ("estimator", "tracker", "association", "corrector")


def run(args) -> int:
    from radar_bias.monitoring.supervision import (NodeSpec, ProcessSupervisor, RestartPolicy, Watchdog,
                                                   WatchdogConfig)
    out = Path(args.record)
    if out.exists():
        print(f"pipeline: {out} exists", file=sys.stderr)
        return 2
    if bool(args.replay) == bool(args.asterix_in):
        print("pipeline: give --replay BAG or --asterix-in GROUP:PORT", file=sys.stderr)
        return 2
    try:
        ast_ids, source, source_params, out_params = asterix_overrides(args)
        radar_ids = ast_ids if ast_ids is not None else bag_radar_ids(args.replay)
        policy = RestartPolicy(attempts=args.restart_attempts, window_s=args.restart_window,
                               backoff_initial_s=args.restart_backoff).validate()
        watchdog = Watchdog(WatchdogConfig(silence_s=args.watchdog_silence, stall_s=args.watchdog_stall))
    except (ValueError, OSError) as exc:
        print(f"pipeline: {exc}", file=sys.stderr)
        return 2
    params = args.params or default_params()
    env = pipeline_env()
    log_dir = Path(str(out) + ".logs")
    if log_dir.exists():
        shutil.rmtree(log_dir)
    log_dir.mkdir(parents=True)
    corrected = [f"/radar/{r}/plots_corrected" for r in radar_ids]
    topics = ["/bias/estimates", *corrected, "/diagnostics"]
    record_topics = topics + ([f"/radar/{r}/plots" for r in radar_ids] if args.record_input else [])
    # the estimator restores this file on a restart, the corrector starts from it
    state_file = args.state_file or str(log_dir / "estimator-state.json")
    supervised = not args.no_supervision
    overrides = {
        "record": {"output": str(out), "topics": record_topics, "end_stages": ["estimator", "corrector"],
                   "storage": args.storage},
        "estimator": {"state_file": state_file},
        # a restarted tracker takes back the renames its predecessor learnt (tracking.dedup)
        "tracker": {"renames_file": str(log_dir / "tracker-renames.json")}, "association": {},
        "corrector": {"radar_ids": radar_ids, "state_file": state_file, "end_after_stage": "estimator"},
        "replay": {"bag": args.replay, "rate": float(args.rate), "wait_subscribers": 2,
                   "wait_topics": topics[:-1] + ["/tracks/plots", "/tracks/smoothed"],
                   "exit_when_done": False},
    }
    if source_params is not None:
        overrides["asterix_in"] = dict(source_params, wait_topics=overrides["replay"]["wait_topics"])
        overrides["association"]["source_stage"] = overrides["corrector"]["source_stage"] = "asterix_in"
    extra_nodes = ()
    if out_params is not None:
        overrides["asterix_out"] = dict(out_params, radar_ids=radar_ids)
        extra_nodes = ("asterix_out",)
    overrides["record"]["status_stages"] = [n for n in NODES_BEFORE_REPLAY + extra_nodes + (source,)
                                            if n != "record"] + (["supervisor"] if supervised else [])
    shards = max(int(getattr(args, "association_shards", 1) or 1), 1)
    if shards > 1:
        overrides["tracker"]["association_shards"] = shards
        overrides["replay"]["wait_subscribers"] = shards + 1
        overrides["record"]["status_stages"] = [n for n in overrides["record"]["status_stages"]
                                                if n != "association"] + [f"association_{k}" for k in range(shards)]
    if args.method:
        overrides["estimator"]["method"] = args.method
    order = NODES_BEFORE_REPLAY + extra_nodes + (source,)
    commands = {n: node_command(n, params, overrides[n]) for n in order}
    role = {n: n for n in order}
    if shards > 1:          # association_0 .. association_<N-1> in the association's place
        shard_cmds = shard_commands(params, shards, overrides["association"])
        i = order.index("association")
        order = order[:i] + tuple(shard_cmds) + order[i + 1:]
        commands.update(shard_cmds)
        role.update({n: "association" for n in shard_cmds})
    specs = [NodeSpec(n, commands[n], restart=supervised and role[n] in PROCESSING,
                      watch=supervised and role[n] in PROCESSING) for n in order]
    sup = ProcessSupervisor(specs, env, log_dir, policy, watchdog if supervised else None)
    print(f"pipeline: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} "
          f"ROS_AUTOMATIC_DISCOVERY_RANGE={env['ROS_AUTOMATIC_DISCOVERY_RANGE']}, logs in {log_dir}",
          flush=True)
    interrupted = []
    old_int = signal.signal(signal.SIGINT, lambda *_: interrupted.append(signal.SIGINT))
    old_term = signal.signal(signal.SIGTERM, lambda *_: interrupted.append(signal.SIGTERM))
    code = 0
    t0 = time.monotonic()
    progress = ReplayProgress(log_dir / "replay.log", bag_duration_s(args.replay) if args.replay else 0.0)
    listener = _Listener(env, watchdog, sup) if supervised else None
    try:
        sup.start_all(order)
        _write_pids(log_dir, sup)
        while True:
            if interrupted:
                print("pipeline: interrupted; stopping every node", file=sys.stderr)
                code = 130
                break
            if listener is not None:
                listener.spin(0.1)
            else:
                time.sleep(0.1)
            if sup.exited("record") == 0:
                break
            if sup.exited("record") == 3:     # the recorder closed on a stream with losses
                code = 3
                _report_incomplete(log_dir)
                break
            code = _handle(sup.poll(), sup, log_dir)
            if code:
                break
            for name, reason in (watchdog.check(time.monotonic()) if supervised else []):
                print(f"pipeline: ERROR watchdog: node {name} {reason}; restarting it", file=sys.stderr)
                listener.node.note(name, reason)
                sup.kill(name, reason)
            progress.show(time.monotonic() - t0)
            if args.timeout and time.monotonic() - t0 > args.timeout:
                print(f"pipeline: timeout after {args.timeout} s", file=sys.stderr)
                code = 124
                break
    finally:
        sup.stop(order=order)
        if listener is not None:
            listener.close()
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
    progress.close()
    restarts = {n: c for n, c in sup.restarts().items() if c}
    if restarts:
        print("pipeline: restarts: " + ", ".join(f"{n} {c}" for n, c in restarts.items()))
    if code in (0, 3):
        print(f"pipeline: {'done' if code == 0 else 'INCOMPLETE'} in {time.monotonic() - t0:.1f} s, "
              f"recorded {out}")
        _print_final(out)
    return code


def _report_incomplete(log_dir: Path):
    """The recorder's ERROR lines: which stage lost which messages (exit status 3)."""
    print("pipeline: ERROR: the stream was not processed whole:", file=sys.stderr)
    try:
        lines = (log_dir / "record.log").read_text(errors="replace").splitlines()
    except OSError:
        return
    for line in lines:
        if "[ERROR]" in line:
            print(f"    {line}", file=sys.stderr)


def _handle(events, sup, log_dir) -> int:
    """Print the supervisor's events; the exit code of the command if the run must end."""
    code = 0
    for e in events:
        log = log_dir / f"{e.node}.log"
        if e.kind == "exited":
            print(f"pipeline: node {e.node} exited with code {e.code} (log {log})", file=sys.stderr)
        elif e.kind == "restarted":
            print(f"pipeline: node {e.node} restarted ({e.detail}; restart {sup.restarts()[e.node]})",
                  file=sys.stderr)
            _write_pids(log_dir, sup)
        elif e.kind == "gave_up":
            why = "" if e.detail == "not restartable" else f" ({e.detail})"
            print(f"pipeline: node {e.node} exited with code {e.code}{why}: stopping the pipeline "
                  f"(log {log})", file=sys.stderr)
            _tail(log)
            code = 1
    return code


def _write_pids(log_dir, sup):
    doc = {n: sup.pid(n) for n in sup.nodes}
    tmp = log_dir / ".pids.json"
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, log_dir / "pids.json")


class _Listener:
    """rclpy in this process, on the nodes' domain: the supervisor node (ros.heartbeat)."""

    def __init__(self, env, watchdog, sup):
        for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE"):
            if k in env:
                os.environ[k] = env[k]
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        from radar_bias.ros.heartbeat import SupervisorNode
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = SupervisorNode(watchdog, sup, context=self.context)
        from rclpy.executors import SingleThreadedExecutor   # a few messages a second: any executor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, timeout_s):
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=left)

    def close(self):
        import rclpy
        try:
            self.node.diag.publish()
            self.executor.remove_node(self.node)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)


def bag_duration_s(bag) -> float:
    from rosbags.rosbag2 import Reader
    try:
        with Reader(bag) as reader:
            return reader.duration * 1e-9
    except Exception:   # progress is informative only
        return 0.0


class ReplayProgress:
    """One progress line (bag time replayed / bag duration), from the replay node's
    periodic ``progress:`` log lines."""

    PATTERN = re.compile(r"progress: (\d+) messages, bag time ([0-9.]+) s")

    def __init__(self, log_path: Path, duration_s: float, every_s: float = 2.0):
        self.log_path, self.duration_s, self.every_s = log_path, duration_s, every_s
        self.last_shown = 0.0
        self.last_messages = -1
        self.shown = False

    def show(self, elapsed_s: float):
        if elapsed_s - self.last_shown < self.every_s:
            return
        self.last_shown = elapsed_s
        try:
            with open(self.log_path, "rb") as fh:
                fh.seek(0, os.SEEK_END)
                fh.seek(max(fh.tell() - 4096, 0))
                tail = fh.read().decode(errors="replace")
        except OSError:
            return
        found = self.PATTERN.findall(tail)
        if not found:
            return
        messages, bag_s = int(found[-1][0]), float(found[-1][1])
        if messages == self.last_messages:
            return
        self.last_messages = messages
        share = f"{100 * bag_s / self.duration_s:5.1f}% " if self.duration_s > 0 else ""
        line = (f"pipeline: replay {share}({bag_s:.0f} of {self.duration_s:.0f} s of data, "
                f"{messages} messages), {elapsed_s:.0f} s elapsed")
        end = "\r" if sys.stdout.isatty() else "\n"
        print(line, end=end, flush=True)
        self.shown = True

    def close(self):
        if self.shown and sys.stdout.isatty():
            print()


def _tail(path: Path, lines: int = 15):
    try:
        text = path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return
    for line in text:
        print(f"    {line}", file=sys.stderr)


def final_estimates(bag) -> tuple[str, list]:
    """(method, [RadarBias]) of the last /bias/estimates message of a recorded bag."""
    from radar_bias.io.bag import deserialize, iter_raw, msg_to_biases
    last = None
    for _, msgtype, _, raw in iter_raw(bag, ["/bias/estimates"]):
        last = deserialize(raw, msgtype)
    if last is None:
        return "", []
    return last.method, msg_to_biases(last)


def _print_final(out):
    import numpy as np
    method, biases = final_estimates(out)
    print(f"final estimates ({method}):")
    for b in biases:
        print(f"  {b.radar_id:<12} valid={str(b.valid):<5} range_offset_m={b.range_offset_m:9.2f} "
              f"range_gain={b.range_gain:10.3e} azimuth_offset_deg={np.degrees(b.azimuth_offset_rad):9.5f} "
              f"time_offset_s={b.time_offset_s:8.4f}")
