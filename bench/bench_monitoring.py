"""Change detection on a bias step (issue 14, Monitoring): detection delay and false alarms.

For each seed: simulate config/scenarios/bias-step.yaml (EAST's azimuth offset +0.08 deg
after 40 min) and default.yaml (the same scenario without the step), run the offline
tracking chain, estimate every block of data alone (parametric, change.block_s = 180 s on
the live node's grid of data time: evaluation/change_run.py) and feed the detectors
(monitoring/change.py, the live node's defaults). Reports per seed the delay from the step
to the suspicion and to the confirmation (data time; the live node adds settle_s = 90 s of
waiting for the tracker's rows, given separately), the events on the other radars and all
events without the step, and the spread of the detector's input z over the no-step runs
(N(0, 1) if the block covariances are honest).

    scripts/run python bench/bench_monitoring.py --seeds 20 [--live]

``--live`` also runs ``radar-bias pipeline`` on seed 1 of both scenarios and reads the
estimator's events from its log (the live detection delay, settle time included).
Prints JSON.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

STEP_RADAR, STEP_AT_S, STEP_DEG = "EAST", 2400.0, 0.08


def one(config_path, seed, block_s):
    from radar_bias.evaluation.change_run import block_estimates, block_z, detect
    from radar_bias.evaluation.evaluation import run_tracking
    from radar_bias.monitoring.change import ChangeConfig
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate
    cfg = load_scenario(str(config_path))
    t0 = time.perf_counter()
    sc = simulate(cfg, seed=seed)
    tracked = run_tracking(sc.sites, sc.plots.select(np.argsort(sc.plots.time_s, kind="stable")))
    blocks = block_estimates(sc.sites, tracked, "parametric", block_s=block_s)
    change = ChangeConfig(block_s=block_s)
    _, events = detect(blocks, change)
    z = block_z(blocks, change)
    return sc.start_time_s, events, z, time.perf_counter() - t0, len(blocks)


def live(bag, out):
    r = subprocess.run([sys.executable, "-m", "radar_bias.cli", "pipeline", "--replay", str(bag),
                        "--record", str(out), "--rate", "0"], cwd=ROOT, capture_output=True, text=True,
                       timeout=900)
    log = (Path(str(out) + ".logs") / "estimator.log").read_text()
    ev = [(m.group(1), m.group(2), m.group(3)) for m in re.finditer(
        r"\]: (\w+): bias change (suspected|confirmed) in (\w+)", log)]
    conf = re.findall(r"bias change confirmed in \w+ .*? at data time ([0-9.]+), detected at ([0-9.]+)", log)
    sus = re.findall(r"bias change suspected in \w+ .*?block ending at data time ([0-9.]+)\)", log)
    return {"returncode": r.returncode, "events": ev, "confirmed": conf, "suspected": sus}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--block-s", type=float, default=180.0)
    ap.add_argument("--live", action="store_true")
    args = ap.parse_args()
    step_cfg = ROOT / "config/scenarios/bias-step.yaml"
    base_cfg = ROOT / "config/scenarios/default.yaml"
    res = {"scenario": "bias-step.yaml (EAST azimuth +0.08 deg at 2400 s) vs default.yaml",
           "block_s": args.block_s, "settle_s_live": 90.0, "seeds": []}
    z_all = []
    t_start = time.perf_counter()
    for seed in range(1, args.seeds + 1):
        start, ev, _, sec1, nb = one(step_cfg, seed, args.block_s)
        step_t = start + STEP_AT_S
        mine = [e for e in ev if e.radar_id == STEP_RADAR]
        sus = [e for e in mine if e.kind == "suspected"]
        conf = [e for e in mine if e.kind == "confirmed"]
        others = [(e.radar_id, e.kind, e.parameter) for e in ev if e.radar_id != STEP_RADAR]
        start0, ev0, z0, sec0, _ = one(base_cfg, seed, args.block_s)
        z_all += [v for zr in z0.values() for v in zr.ravel() if np.isfinite(v)]
        row = {"seed": seed, "blocks": nb,
               "suspected_delay_s": (sus[0].detected_at_s - step_t) if sus else None,
               "confirmed_delay_s": (conf[0].detected_at_s - step_t) if conf else None,
               "confirmed_parameter": conf[0].parameter if conf else None,
               "step_estimate_deg": math.degrees(conf[0].step) if conf else None,
               "change_time_error_s": (conf[0].change_time_s - step_t) if conf else None,
               "events_other_radars_with_step": others,
               "false_alarms_without_step": [(e.radar_id, e.kind, e.parameter) for e in ev0],
               "seconds": round(sec1 + sec0, 1)}
        res["seeds"].append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    s = res["seeds"]
    conf_d = [r["confirmed_delay_s"] for r in s if r["confirmed_delay_s"] is not None]
    sus_d = [r["suspected_delay_s"] for r in s if r["suspected_delay_s"] is not None]
    z = np.array(z_all)
    res["summary"] = {
        "detected": f"{len(conf_d)} of {len(s)}",
        "confirmed_delay_s_max": max(conf_d) if conf_d else None,
        "confirmed_delay_s_median": float(np.median(conf_d)) if conf_d else None,
        "confirmed_delay_live_s_max": (max(conf_d) + res["settle_s_live"]) if conf_d else None,
        "suspected_delay_s_max": max(sus_d) if sus_d else None,
        "false_alarms_without_step": sum(len(r["false_alarms_without_step"]) for r in s),
        "events_other_radars_with_step": sum(len(r["events_other_radars_with_step"]) for r in s),
        "z_without_step": {"n": int(len(z)), "rms": float(np.sqrt(np.mean(z ** 2))),
                           "max_abs": float(np.abs(z).max()), "share_above_4": float(np.mean(np.abs(z) > 4))},
        "seconds": round(time.perf_counter() - t_start, 1)}
    if args.live:
        work = Path(tempfile.mkdtemp(prefix="bench_monitoring_"))
        out = {}
        for name, cfg in (("step", step_cfg), ("no_step", base_cfg)):
            bag = work / f"{name}.bag"
            subprocess.run([sys.executable, "-m", "radar_bias.cli", "simulate", str(cfg), "--out", str(bag),
                            "--seed", "1"], cwd=ROOT, check=True, capture_output=True)
            out[name] = live(bag, work / f"{name}.rec")
        from radar_bias.sim.scenario import load_scenario
        from radar_bias.sim.simulation import simulate
        start = simulate(load_scenario(str(base_cfg)), seed=1).start_time_s
        if out["step"]["confirmed"]:
            out["step"]["confirmed_delay_s"] = float(out["step"]["confirmed"][0][1]) - (start + STEP_AT_S)
            out["step"]["change_time_error_s"] = float(out["step"]["confirmed"][0][0]) - (start + STEP_AT_S)
        res["live_seed1"] = out
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
