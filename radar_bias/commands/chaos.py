"""``radar-bias chaos --replay BAG --out DIR [--rate 10] [--kill-every 30] [--pause-at 0.5 --pause-s 10]``

Fault injection into the supervised live pipeline, and what came of it (issue 15):

1. a run without faults (``radar-bias pipeline --rate 0``; the final estimates do not depend
   on the rate) gives the reference estimates, unless ``--reference REC`` names one;
2. the run under faults: ``radar-bias pipeline --rate R --record-input`` while, every
   ``--kill-every`` seconds of wall clock from the start of the replay, a node drawn at random
   (``--nodes``, default the four processing nodes; ``--seed``; drawn in shuffled rounds, so
   that every node is hit once per round) gets SIGKILL or SIGTERM (drawn too), and at ``--pause-at`` (share of the bag's duration, on the replay's wall schedule)
   the replay's input stops (SIGSTOP) for ``--pause-s`` seconds and resumes (SIGCONT);
3. the judgement (``evaluation/resilience.py``): the corrected output's longest pause with
   input waiting against the corrector's own restarts, every input batch that reached a live
   corrector in the corrected output, the final estimates against the reference in its
   sigmas, and the restarts the supervisor counted.

Writes ``DIR/chaos.json`` (and prints it); exit status 0 if the run finished, whatever the
figures (they are for the caller to judge: test/test_chaos.py, bench/bench_chaos.py).
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

PROCESSING = ("association", "tracker", "estimator", "corrector")


def add_parser(subparsers):
    p = subparsers.add_parser("chaos", help="kill nodes of a live pipeline run and judge the outcome")
    p.add_argument("--replay", required=True, metavar="BAG")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--kill-every", type=float, default=30.0, help="seconds of wall clock between faults")
    p.add_argument("--nodes", default=",".join(PROCESSING), help="comma-separated nodes to kill")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--pause-at", type=float, default=0.5,
                   help="stop the replay's input at this share of the bag (negative: never)")
    p.add_argument("--pause-s", type=float, default=10.0, help="for this many seconds of wall clock")
    p.add_argument("--reference", default=None, metavar="REC", help="a recording without faults")
    p.add_argument("--params", default=None)
    p.add_argument("--timeout", type=float, default=1800.0)
    p.set_defaults(func=run)
    return p


def _pipeline(bag, record, rate, params, extra=()):
    cmd = [sys.executable, "-m", "radar_bias.cli", "pipeline", "--replay", str(bag), "--record", str(record),
           "--rate", str(rate), *extra] + (["--params", params] if params else [])
    log = open(str(record) + ".out", "w")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True), log


def _pids(log_dir):
    try:
        return json.loads((Path(log_dir) / "pids.json").read_text())
    except (OSError, ValueError):
        return {}


def run(args) -> int:
    from radar_bias.commands.pipeline import bag_duration_s, bag_radar_ids, final_estimates
    from radar_bias.evaluation import resilience as rs
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    nodes = [n for n in args.nodes.split(",") if n]
    rng = random.Random(args.seed)
    ref = args.reference
    if ref is None:
        ref = out / "reference"
        proc, log = _pipeline(args.replay, ref, 0, args.params)
        code = proc.wait(timeout=args.timeout)
        log.close()
        if code != 0:
            print(f"chaos: the run without faults failed ({code}); see {ref}.out", file=sys.stderr)
            return 1
    rec = out / "chaos"
    log_dir = Path(str(rec) + ".logs")
    duration = bag_duration_s(args.replay)
    proc, log = _pipeline(args.replay, rec, args.rate, args.params, ["--record-input"])
    faults = []
    t_play = None
    paused = None
    pause_wall = (duration * args.pause_at / args.rate) if args.pause_at >= 0 and args.rate > 0 else None
    next_kill = None
    round_left = []
    t0 = time.monotonic()
    try:
        while proc.poll() is None:
            time.sleep(0.05)
            now = time.monotonic()
            if now - t0 > args.timeout:
                print("chaos: timeout", file=sys.stderr)
                break
            if t_play is None:
                try:
                    if "playing" in (log_dir / "replay.log").read_text(errors="replace"):
                        t_play = now
                        next_kill = now + args.kill_every
                except OSError:
                    pass
                continue
            pids = _pids(log_dir)
            for f in faults:            # when the supervisor's new process of a killed node shows
                if "pid" in f and "respawn_s" not in f and pids.get(f["node"]) not in (None, f["pid"]):
                    f["respawn_s"] = time.time()
            if pause_wall is not None and paused is None and now - t_play >= pause_wall and pids.get("replay"):
                os.killpg(pids["replay"], signal.SIGSTOP)
                paused = (time.time(), now)
                faults.append({"time_s": time.time(), "node": "replay", "signal": "SIGSTOP"})
            if paused is not None and paused[1] is not None and now - paused[1] >= args.pause_s:
                os.killpg(pids["replay"], signal.SIGCONT)
                faults.append({"time_s": time.time(), "node": "replay", "signal": "SIGCONT"})
                paused = (paused[0], None)
            if next_kill is not None and now >= next_kill:
                next_kill += args.kill_every
                if not round_left:
                    round_left = rng.sample(nodes, len(nodes))
                node = round_left.pop()
                sig = rng.choice((signal.SIGKILL, signal.SIGTERM))
                pid = pids.get(node)
                if pid:
                    try:
                        os.killpg(pid, sig)
                        faults.append({"time_s": time.time(), "node": node, "signal": sig.name, "pid": pid})
                    except ProcessLookupError:
                        pass
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        log.close()
    result = {"bag": str(args.replay), "rate": args.rate, "kill_every_s": args.kill_every, "seed": args.seed,
              "pipeline_exit": proc.returncode, "faults": faults,
              "wall_s": round(time.monotonic() - t0, 1)}
    if proc.returncode not in (0, 3):
        result["error"] = f"the pipeline under faults exited with {proc.returncode}; see {rec}.out"
    else:
        ids = bag_radar_ids(args.replay)
        streams = rs.read_streams(rec, ids)
        foreign = rs.foreign_traffic(args.replay, streams)
        if foreign:
            # another pipeline on the same ROS_DOMAIN_ID: the figures would be meaningless
            result["error"] = f"more input batches recorded than the bag has: {foreign}"
        restarts = rs.corrector_restarts(faults, [x[0] for x in streams["out"]])
        result["corrector_restarts"] = restarts
        result["longest_corrector_restart_s"] = max((r["restart_s"] for r in restarts if r["restart_s"]),
                                                    default=0.0)
        result["output"] = rs.output_gaps(streams)
        result["completeness"] = rs.completeness(streams, faults)
        _, a = final_estimates(ref)
        _, b = final_estimates(rec)
        result["estimates_vs_reference"] = rs.estimate_differences(a, b)
        result["supervisor"] = _supervisor_status(rec)
        result["rows"] = {"reference": _estimator_rows(ref), "chaos": _estimator_rows(rec)}
    (out / "chaos.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0 if "error" not in result else 1


def _last_status(record, name):
    from radar_bias.io.bag import iter_raw, typestore
    store = typestore()
    last = None
    for _, mt, _, raw in iter_raw(record, ["/diagnostics"]):
        for st in store.deserialize_cdr(raw, mt).status:
            if st.name == name:
                last = {kv.key: kv.value for kv in st.values}
    return last or {}


def _supervisor_status(record):
    v = _last_status(record, "radar_bias/supervisor")
    return {k: v[k] for k in v if k.startswith(("restarts_", "watchdog_"))}


def _estimator_rows(record):
    v = _last_status(record, "radar_bias/estimator")
    return int(v.get("rows_in", 0))
