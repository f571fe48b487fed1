"""Accuracy and cost of the geometric, least-squares and nonparametric estimators.

    python bench/bench_geometric_nonparam.py [--seeds N] [--scenarios default paris-adsb]
                                             [--field-seeds N] [--methods ...]

Constant-bias scenarios (default.yaml, paris-adsb.yaml): per method and seed the error of
every valid radar's range offset and azimuth offset divided by the CRLB sigma
(radar_bias.core.bound.crlb when it exists, else the estimator's own sigma, flagged);
reports the RMS of error/sigma per parameter over radars and seeds, with the parametric
estimator's figures from the same runs as the baseline. Aircraft labels are the
simulator's truth (association is scored elsewhere).

Field scenario (field.yaml): the nonparametric field against the true bias (constant part
+ range gain + the simulator's varying field, averaged over the scenario's time span) at
the nodes a radar supports; ratio = RMS(error) / RMS(true - its mean over those nodes),
per radar and pooled, for range and azimuth separately.

Prints one JSON document (seconds, plots/s, peak memory via tracemalloc).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from radar_bias.core.scenario import load_scenario          # noqa: E402
from radar_bias.core.simulation import simulate             # noqa: E402
from radar_bias.estimators import EstimatorInput, make_estimator  # noqa: E402

SCENARIOS = ROOT / "config" / "scenarios"


def run_constant(name, seeds, methods):
    cfg = load_scenario(SCENARIOS / f"{name}.yaml")
    per = {m: {"range": [], "azimuth": [], "seconds": [], "peak_mb": [], "invalid": 0,
               "sigma_source": set()} for m in methods}
    n_plots = 0
    for seed in range(seeds):
        scn = simulate(cfg, seed=seed)
        data = EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame)
        n_plots += len(scn.plots)
        truth = {b.radar_id: b for b in scn.true_biases}
        for method in methods:
            est = make_estimator(method)
            tracemalloc.start()
            res = est.estimate(data)
            peak = tracemalloc.get_traced_memory()[1] / 1e6
            tracemalloc.stop()
            per[method]["seconds"].append(res.seconds)
            per[method]["peak_mb"].append(peak)
            for b in res.biases:
                if not b.valid:
                    per[method]["invalid"] += 1
                    continue
                t = truth[b.radar_id]
                sd = np.sqrt(np.diag(b.covariance))
                per[method]["sigma_source"].add("estimator")
                per[method]["range"].append((b.range_offset_m - t.range_offset_m) / sd[0])
                per[method]["azimuth"].append((b.azimuth_offset_rad - t.azimuth_offset_rad) / sd[2])
    out = {}
    for method, d in per.items():
        out[method] = {
            "rms_error_over_sigma_range_offset": float(np.sqrt(np.mean(np.square(d["range"])))),
            "rms_error_over_sigma_azimuth_offset": float(np.sqrt(np.mean(np.square(d["azimuth"])))),
            "max_abs_error_over_sigma": float(np.max(np.abs(np.r_[d["range"], d["azimuth"]]))),
            "sigma": sorted(d["sigma_source"]),
            "invalid_radar_estimates": d["invalid"],
            "seconds_mean": float(np.mean(d["seconds"])),
            "plots_per_s": float(n_plots / max(np.sum(d["seconds"]), 1e-9)),
            "peak_memory_mb_max": float(np.max(d["peak_mb"])),
        }
    return {"scenario": name, "seeds": seeds, "plots_mean": n_plots / seeds, "methods": out}


def true_field_at_nodes(scn, field, n_times=13, height_m=9000.0):
    """True total range/azimuth bias of each radar at the field's nodes (at ``height_m``),
    averaged over the scenario's time span: constant + gain * range + varying part."""
    east, north = field.node_positions()
    enu = np.stack([east.ravel(), north.ravel(), np.zeros(east.size)], axis=1)
    lat, lon, _ = scn.frame.enu_to_geodetic(enu)
    from radar_bias.core.geodesy import geodetic_to_ecef
    ecef = geodetic_to_ecef(lat, lon, np.full(lat.shape, height_m))
    times = np.linspace(scn.start_time_s, scn.end_time_s, n_times)
    out_r, out_a = [], []
    for i, site in enumerate(scn.sites):
        r, az, _ = site.geometry().ecef_to_polar(ecef)
        b = scn.true_biases[i]
        dr = b.range_offset_m + b.range_gain * r
        da = np.full(r.shape, b.azimuth_offset_rad)
        if scn.bias_field is not None:
            vr = np.mean([scn.bias_field(i, r, az, t)[0] for t in times], axis=0)
            va = np.mean([scn.bias_field(i, r, az, t)[1] for t in times], axis=0)
            dr, da = dr + vr, da + va
        out_r.append(dr.reshape(east.shape))
        out_a.append(da.reshape(east.shape))
    return np.array(out_r), np.array(out_a)


def run_field(seeds, min_support):
    cfg = load_scenario(SCENARIOS / "field.yaml")
    rows = []
    for seed in range(seeds):
        scn = simulate(cfg, seed=seed)
        data = EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame)
        tracemalloc.start()
        res = make_estimator("nonparametric").estimate(data)
        peak = tracemalloc.get_traced_memory()[1] / 1e6
        tracemalloc.stop()
        f = res.info["field"]
        tr, ta = true_field_at_nodes(scn, f)
        per = {}
        err2 = {"range": 0.0, "azimuth": 0.0}
        var2 = {"range": 0.0, "azimuth": 0.0}
        for i, rid in enumerate(f.radar_ids):
            sup = f.support[i] >= min_support
            if not sup.any():
                continue
            d = {}
            for key, est, true in (("range", f.range_offset_m[i], tr[i]),
                                   ("azimuth", f.azimuth_offset_rad[i], ta[i])):
                e = est[sup] - true[sup]
                v = true[sup] - true[sup].mean()
                err2[key] += float(np.sum(e ** 2))
                var2[key] += float(np.sum(v ** 2))
                d[f"{key}_rms_error"] = float(np.sqrt(np.mean(e ** 2)))
                d[f"{key}_rms_variation"] = float(np.sqrt(np.mean(v ** 2)))
                # a radar whose true bias does not vary over space has no ratio (None)
                d[f"{key}_ratio"] = (d[f"{key}_rms_error"] / d[f"{key}_rms_variation"]
                                     if d[f"{key}_rms_variation"] > 1e-9 * max(np.abs(true).max(), 1e-30)
                                     else None)
            d["nodes"] = int(sup.sum())
            per[rid] = d
        rows.append({"seed": seed, "seconds": res.seconds, "peak_memory_mb": peak,
                     "plots": len(scn.plots),
                     "pooled_range_ratio": float(np.sqrt(err2["range"] / var2["range"])),
                     "pooled_azimuth_ratio": float(np.sqrt(err2["azimuth"] / var2["azimuth"])),
                     "per_radar": per})
    return {"scenario": "field", "seeds": seeds, "runs": rows,
            "pooled_range_ratio_mean": float(np.mean([r["pooled_range_ratio"] for r in rows])),
            "pooled_azimuth_ratio_mean": float(np.mean([r["pooled_azimuth_ratio"] for r in rows]))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--scenarios", nargs="*", default=["default", "paris-adsb"])
    ap.add_argument("--methods", nargs="*", default=["geometric", "least-squares", "parametric"])
    ap.add_argument("--field-seeds", type=int, default=3)
    ap.add_argument("--min-support", type=float, default=20.0)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    out = {"constant": [run_constant(s, args.seeds, args.methods) for s in args.scenarios]}
    if args.field_seeds > 0:
        out["field"] = run_field(args.field_seeds, args.min_support)
    out["seconds_total"] = time.perf_counter() - t0
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
