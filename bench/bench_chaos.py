"""The chaos run of issue 15 at full length: default.yaml (1 h, 96,701 plots) replayed at 10x
while every 30 s of wall clock a node drawn at random (each of the four processing nodes
once per round; SIGKILL or SIGTERM drawn too) is killed, and the replay's input stops for
10 s half way and resumes (``radar-bias chaos``). Prints the JSON of the run plus a summary:
the corrected output's longest pause with input waiting against the corrector's longest
restart, the input batches that reached a live corrector and are missing from the output,
the final estimates against the run without faults (reference sigmas; target 0.3), and
each node's restarts.

    scripts/run python bench/bench_chaos.py [--bag BAG] [--seed 1] [--rate 10] [--kill-every 30]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bag", default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--kill-every", type=float, default=30.0)
    ap.add_argument("--pause-s", type=float, default=10.0)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_chaos_"))
    bag = args.bag
    if bag is None:
        bag = work / "default"
        subprocess.run([sys.executable, "-m", "radar_bias.cli", "simulate",
                        str(ROOT / "config/scenarios/default.yaml"), "--out", str(bag)],
                       check=True, capture_output=True, cwd=ROOT)
    r = subprocess.run([sys.executable, "-m", "radar_bias.cli", "chaos", "--replay", str(bag), "--out",
                        str(work / "chaos"), "--rate", str(args.rate), "--kill-every", str(args.kill_every),
                        "--pause-at", "0.5", "--pause-s", str(args.pause_s), "--seed", str(args.seed)],
                       cwd=ROOT, capture_output=True, text=True)
    res = json.loads((work / "chaos" / "chaos.json").read_text())
    kills = [f for f in res["faults"] if f["node"] != "replay"]
    rows = res.get("rows", {})
    summary = {
        "kills": len(kills),
        "kills_by_node_signal": sorted({(f["node"], f["signal"]) for f in kills}),
        "input_pause_s": args.pause_s,
        "longest_output_gap_s": res.get("output", {}).get("longest_gap_s"),
        "longest_output_gap_with_input_waiting_s": res.get("output", {}).get("longest_gap_with_input_waiting_s"),
        "longest_corrector_restart_s": res.get("longest_corrector_restart_s"),
        "completeness": res.get("completeness"),
        "final_estimates_largest_abs_sigma": res.get("estimates_vs_reference", {}).get("largest_abs_sigma"),
        "rows_lost_share": (1 - rows["chaos"] / rows["reference"]) if rows.get("reference") else None,
        "restarts": res.get("supervisor"),
        "wall_s": res.get("wall_s"), "exit": r.returncode, "error": res.get("error")}
    res["summary"] = summary
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
