"""``radar-bias demo [--scenario config/scenarios/default.yaml | --bag BAG]
[--method M] [--out report/] [--rate R] [--params FILE]``

The product's main job in one command:

1. simulate the scenario into ``OUT/scenario_bag`` (unless ``--bag`` names a bag: a
   scenario bag or a user's own contract bag, with or without truth);
2. run the live pipeline over it: ``radar-bias pipeline --replay BAG --record
   OUT/pipeline_record [--rate R] [--method M] [--params FILE]`` as a subprocess (its
   progress line shows while it runs), which records /bias/estimates, every
   /radar/<id>/plots_corrected and /diagnostics;
3. print per radar the true bias, the final estimate, the error, the CRLB sigma and
   error/CRLB (without truth: estimate, its sigma and the CRLB), and the misalignment between
   radars before and after correction;
4. write ``OUT/report.md`` with the figures (evaluation/report.py): raw vs corrected tracks of
   one aircraft seen by several radars, estimates converging over the replay with CRLB
   bands, the misalignment per radar pair, and for a scenario with a varying bias field
   (field.yaml) the nonparametric field estimated offline on the same bag next to the
   true one.

Run it in the project environment (``scripts/run radar-bias demo`` or ``scripts/demo``):
the pipeline's nodes need rclpy.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SCENARIO = ROOT / "config" / "scenarios" / "default.yaml"


def add_parser(subparsers):
    p = subparsers.add_parser("demo", help="simulate, run the live pipeline, write the report",
                              description=__doc__)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", default=None, help=f"scenario YAML (default {DEFAULT_SCENARIO})")
    src.add_argument("--bag", default=None, help="replay this bag instead of simulating")
    p.add_argument("--method", default=None,
                   help="estimator method (default: the params file's, parametric)")
    p.add_argument("--params", default=None, help="node params YAML (default config/pipeline.yaml)")
    p.add_argument("--out", default="report", help="report directory (replaced)")
    p.add_argument("--rate", type=float, default=None,
                   help="replay rate passed to the pipeline (0 = as fast as possible; default: "
                        "the bag's span / --replay-seconds, so that the estimates converge visibly)")
    p.add_argument("--replay-seconds", type=float, default=60.0,
                   help="wall time of the replay when --rate is not given")
    p.add_argument("--period", type=float, default=4.0,
                   help="estimator period_s [s, wall] for the demo (more estimates to draw)")
    p.add_argument("--timeout", type=float, default=1200.0, help="pipeline timeout [s]")
    p.set_defaults(func=run)
    return p


def pipeline_available() -> bool:
    try:
        import radar_bias.commands.pipeline  # noqa: F401
    except ImportError:
        return False
    return True


def run_pipeline(bag, record, rate: float, method: str | None, params: str | None,
                 timeout_s: float) -> int:
    """The live pipeline over ``bag`` recording into ``record`` (the one call to the live
    part); its output goes to this terminal. Returns its exit code."""
    cmd = [sys.executable, "-m", "radar_bias.cli", "pipeline", "--replay", str(bag),
           "--record", str(record), "--rate", str(rate), "--timeout", str(timeout_s)]
    if method:
        cmd += ["--method", method]
    if params:
        cmd += ["--params", str(params)]
    return subprocess.call(cmd)


def bag_span(path) -> tuple[float, float]:
    """(first, last) message time of a bag in seconds, from its metadata."""
    from rosbags.rosbag2 import Reader
    with Reader(Path(path)) as reader:
        return reader.start_time * 1e-9, reader.end_time * 1e-9


def run(args) -> int:
    from radar_bias.evaluation import evaluation as ev
    from radar_bias.evaluation import report
    from radar_bias.io.bag import write_scenario_bag
    from radar_bias.sim.scenario_bag import read_scenario_bag as read_bag

    t_start = time.perf_counter()
    if not pipeline_available():
        print("radar-bias demo: the live pipeline (radar-bias pipeline) is not installed; "
              "nothing to show", file=sys.stderr)
        return 3
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    params = args.params
    if params is None:
        from radar_bias.commands.pipeline import default_params
        params = default_params()
    est_params, trk_params = ev.load_params(params)
    method = args.method or est_params.get("method") or "parametric"

    # 1. the bag
    if args.bag:
        bag_path = Path(args.bag)
        print(f"demo: bag {bag_path}", flush=True)
    else:
        from radar_bias.sim.scenario import load_scenario
        from radar_bias.sim.simulation import simulate
        scenario_path = args.scenario or str(DEFAULT_SCENARIO)
        bag_path = out / "scenario_bag"
        print(f"demo: simulating {scenario_path} ...", flush=True)
        config = load_scenario(scenario_path)
        scenario = simulate(config, seed=config.seed)
        write_scenario_bag(bag_path, scenario, seed=config.seed)
        print(f"demo: {len(scenario.plots)} plots of {len(scenario.sites)} radars over "
              f"{scenario.end_time_s - scenario.start_time_s:.0f} s -> {bag_path} "
              f"({time.perf_counter() - t_start:.1f} s)", flush=True)

    # 2. the live pipeline, with the demo's estimator period
    import yaml
    doc = {}
    if params:
        with open(params) as fh:
            doc = yaml.safe_load(fh) or {}
    doc.setdefault("estimator", {}).setdefault("ros__parameters", {})["period_s"] = float(args.period)
    params = str(out / "pipeline_params.yaml")
    with open(params, "w") as fh:
        yaml.safe_dump(doc, fh, sort_keys=False)
    if args.rate is None:
        t0_bag, t1_bag = bag_span(bag_path)
        args.rate = max((t1_bag - t0_bag) / max(args.replay_seconds, 1.0), 1.0)
    record = out / "pipeline_record"
    print(f"demo: live pipeline ({method}, rate {args.rate:g}) ...", flush=True)
    t0 = time.perf_counter()
    code = run_pipeline(bag_path, record, args.rate, method, params, args.timeout)
    t_pipeline = time.perf_counter() - t0
    if code != 0 or not (record / "metadata.yaml").exists():
        print(f"radar-bias demo: the pipeline failed (exit {code}); logs in {record}.logs",
              file=sys.stderr)
        return 1
    print(f"demo: pipeline done in {t_pipeline:.1f} s", flush=True)

    # 3./4. numbers and report
    bag = read_bag(bag_path)
    rec = ev.read_record(record, bag.sites)
    if len(rec.estimates) == 0:
        print("radar-bias demo: the pipeline recorded no /bias/estimates", file=sys.stderr)
        return 1
    final = rec.estimates.final()
    field = None
    if bag.bias_field is not None and bag.truth_biases:
        print("demo: the scenario has a varying bias field: nonparametric field offline ...",
              flush=True)
        off = ev.run_offline(bag.sites, bag.plots, "nonparametric", est_params, trk_params)
        field = off.result.info.get("field")
    print("demo: report ...", flush=True)
    summary = report.build_report(out, bag, final, method, rec.estimates, rec.corrected,
                                  est_params, trk_params, field=field,
                                  title=f"radar_bias demo: {bag_path.name}",
                                  log=lambda s: print(s, flush=True), statuses=rec.statuses)
    summary["pipeline_seconds"] = t_pipeline
    summary["diagnostics_messages"] = rec.diagnostics
    print()
    print(f"final estimates ({method}, {len(rec.estimates)} /bias/estimates messages):")
    print(report.estimates_table(summary))
    print()
    print(report.misalignment_lines(summary))
    if "correction_error" in summary:
        print(f"correction error vs truth (RMS over plots): {summary['correction_error']['rms_m']:.1f} m")
    print()
    print(f"report: {out / 'report.md'} ({', '.join(summary['figures'].values())}); "
          f"total {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":  # pragma: no cover
    os.execv(sys.executable, [sys.executable, "-m", "radar_bias.cli", "demo", *sys.argv[1:]])
