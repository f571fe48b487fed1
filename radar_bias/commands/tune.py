"""``radar-bias tune BAG --param NAME=V1,V2,... [--param ...] [--method M] [--params BASE]
[--out best.yaml] [--json OUT]``

Sweeps node parameters offline over a bag (the same tracking chain and estimator code the
nodes run; ``radar_bias.evaluation.sweep``), every combination of the given values, and reports
the one that minimises the correction error (bag with truth) or the systematic
misalignment between radars after correction (real data, no truth). NAME is a node
parameter name: a tracking-chain name of the ``association`` node (``gate_chi2``) or an
estimator name (``least_squares.estimate_gain``, or the plain ``estimate_gain`` for the
chosen method). The best set is written to ``--out`` as a ROS params file: BASE
(default config/pipeline.yaml) with the best values and the method set, which both
``radar-bias pipeline --params`` and ``radar-bias estimate --params`` accept.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

DEFAULT_BASE = Path(__file__).resolve().parents[2] / "config" / "pipeline.yaml"


def add_parser(subparsers):
    p = subparsers.add_parser("tune", help="sweep node parameters offline over a bag",
                              description=__doc__)
    p.add_argument("bag", metavar="BAG")
    p.add_argument("--param", action="append", required=True, metavar="NAME=V1,V2,...")
    p.add_argument("--method", default=None,
                   help="estimator (default: the base params' method, else least-squares)")
    p.add_argument("--params", metavar="BASE", default=None,
                   help=f"base params YAML (default {DEFAULT_BASE} if present)")
    p.add_argument("--out", metavar="YAML", default="best.yaml")
    p.add_argument("--json", metavar="OUT", default=None)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    import yaml

    from radar_bias.evaluation import evaluation as ev
    from radar_bias.evaluation import sweep
    from radar_bias.sim.scenario_bag import read_scenario_bag as read_bag

    base_path = args.params or (str(DEFAULT_BASE) if DEFAULT_BASE.exists() else None)
    base_doc = {}
    if base_path:
        with open(base_path) as fh:
            base_doc = yaml.safe_load(fh) or {}
    base_est, base_trk = ev.split_params(base_doc)
    method = args.method or base_est.get("method") or "least-squares"
    try:
        specs = [sweep.parse_param_spec(s) for s in args.param]
        for name, _ in specs:
            sweep.resolve_name(name, method)
        grid = sweep.parameter_grid(specs)
        ev.make_method(method, {k: v for k, v in base_est.items() if k != "method"})
    except (ValueError, KeyError) as exc:
        print(f"radar-bias tune: {exc}", file=sys.stderr)
        return 2
    bag = read_bag(args.bag)
    truth = bag.truth_biases
    print(f"tune: {method}, {len(grid)} points, objective: "
          f"{'correction error vs truth' if truth else 'systematic misalignment between radars'}",
          file=sys.stderr, flush=True)
    result = sweep.run_sweep(bag.sites, bag.plots, method, grid, base_est, base_trk, truth,
                             log=lambda s: print(s, file=sys.stderr, flush=True))
    names = [n for n, _ in specs]
    width = max(12, *(len(n) + 2 for n in names))
    print("".join(f"{n:<{width}}" for n in names) + f"{result.objective:>22}{'valid':>7}"
          f"{'misalign m':>12}")
    for p in result.points:
        mis = p.details.get("misalignment", {}).get("systematic_rms_m", float("nan"))
        print("".join(f"{str(p.params[n]):<{width}}" for n in names)
              + f"{p.objective_m:>22.2f}{p.valid_radars:>7}{mis:>12.1f}")
    try:
        best = result.best()
    except ValueError as exc:
        print(f"radar-bias tune: {exc}", file=sys.stderr)
        return 1
    doc = sweep.params_document(base_doc, method, best.params)
    with open(args.out, "w") as fh:
        fh.write(f"# radar-bias tune {args.bag}: best of {len(grid)} points by "
                 f"{result.objective} = {best.objective_m:.3f}\n")
        yaml.safe_dump(doc, fh, sort_keys=False)
    print(f"best: {best.params} ({result.objective} {best.objective_m:.2f}) -> {args.out}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"method": method, "objective": result.objective,
                       "best": best.params, "points": [
                           {"params": p.params, "objective_m": p.objective_m,
                            "valid_radars": p.valid_radars, **p.details} for p in result.points]},
                      fh, indent=1, default=float)
    return 0
