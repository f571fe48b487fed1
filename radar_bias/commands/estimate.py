"""``radar-bias estimate BAG --method M [--params FILE] [--json OUT]``

Reads a bag (``read_bag``), runs association and smoothing (``tracking.chain.track_plots``),
runs the chosen estimator on the associated plots, computes the CRLB for the traffic seen
(at the estimated biases), prints a table and optionally writes JSON:

    {"method", "estimates": [{radar_id, valid, range_offset_m, range_gain,
     azimuth_offset_rad, time_offset_s, covariance[16]}], "crlb": {...}, "seconds"}

When the bag carries /bias/truth the table also shows errors and error/CRLB (true time
offsets shifted to sum to zero over the valid radars, the published convention).

--params: YAML of parameters with the nodes' names. Accepted layouts: ROS parameter files
(``<node>: {ros__parameters: {...}}``; the ``estimator`` node's parameters go to the
estimator, every other node's to the tracking chain), or a flat mapping (tracking-chain
names go to the chain, the rest to the estimator). Nested mappings become dotted names
(``parametric: {grid_step_s: 5}`` -> ``parametric.grid_step_s``).

The work is done by ``radar_bias.evaluation.evaluation`` (shared with evaluate, tune and demo).
"""
from __future__ import annotations

import json
import sys

METHODS = ("parametric", "geometric", "nonparametric", "least-squares", "maximum-likelihood")


def add_parser(subparsers):
    p = subparsers.add_parser("estimate", help="estimate radar biases from a bag")
    p.add_argument("bag", metavar="BAG")
    p.add_argument("--method", required=True, choices=METHODS)
    p.add_argument("--params", metavar="FILE", default=None)
    p.add_argument("--json", metavar="OUT", default=None)
    p.set_defaults(func=run)
    return p


def load_params(path, tracking_names) -> tuple[dict, dict]:
    """(estimator params, tracking params) from a YAML file (see module docstring)."""
    from radar_bias.evaluation.evaluation import load_params as _load
    return _load(path, tracking_names)


def run(args) -> int:
    from radar_bias.sim.scenario_bag import read_scenario_bag as read_bag
    try:
        from radar_bias.evaluation.evaluation import (estimate_json, format_estimate_table,
                                                run_offline, tracking_parameter_names)
    except ImportError as exc:   # the tracking chain is a separate component
        print(f"estimate: tracking chain unavailable ({exc})", file=sys.stderr)
        return 1
    est_params, trk_params = load_params(args.params, tracking_parameter_names())
    bag = read_bag(args.bag, truth=False)   # the plots and /bias/truth; per-plot truth unused
    run_ = run_offline(bag.sites, bag.plots, args.method, est_params, trk_params)
    print(format_estimate_table(run_.result, run_.bound, bag.truth_biases))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(estimate_json(run_), fh, indent=1)
    return 0
