"""Accuracy and cost of the geometric, least-squares and nonparametric estimators.

    python bench/bench_geometric_nonparam.py [--seeds N] [--scenarios default paris-adsb]
                                             [--field-seeds N] [--methods ...]

Constant-bias scenarios (default.yaml, paris-adsb.yaml): per method and seed the error of
every valid radar's range offset and azimuth offset divided by the CRLB sigma
(radar_bias.evaluation.bound.crlb when it exists, else the estimator's own sigma, flagged);
reports the RMS of error/sigma per parameter over radars and seeds, with the parametric
estimator's figures from the same runs as the baseline. Aircraft labels are the
simulator's truth (association is scored elsewhere).

Field scenario (field.yaml): the nonparametric field against the true bias (constant part
+ range gain + the simulator's varying field, averaged over the scenario's time span) at
the nodes a radar supports (support >= --min-support); ratio = RMS(error) / RMS(true - its
mean over those nodes), per radar and pooled, for range and azimuth separately. Pooled:
sqrt(sum of squared errors over all radars and nodes / sum of squared variations), so a
radar whose true field is constant (SOUTH) adds its error and no variation: the constant
part of an error counts, the constant part of the truth does not (a constant is not a
spatial variation, and the target is about recovering the variation).
``bound_*_ratio``: the same ratio for the estimator's own standard deviations (its
information matrix, smoothed rows taken as independent).

--diagnose adds, per field seed, the quantities behind the function-space choice (see
radar_bias/estimators/nonparametric.py):
  error_split: the error split per node into the common-displacement (null) part
    D_i^-1 u_n (u_n the mean displacement error over the radars at the node) and the rest;
  truth_null_projection: the true field (with and without its per-radar constant) projected
    on that null space: the error of an estimate that knew nothing along it;
  grid_lipschitz_perfect_data: the error of the seed's literal criterion (values free per
    node of the 25 km grid, first differences in the metric range m / azimuth rad x ground
    range) with PERFECT data, i.e. the truth plus the null displacement that minimises the
    penalty: what that criterion gives at best;
  tensor_bound: the estimator's own bound ratio when the azimuth harmonics may vary with
    range (tensor product of the same range and azimuth terms).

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

from radar_bias.sim.scenario import load_scenario          # noqa: E402
from radar_bias.sim.simulation import simulate             # noqa: E402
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
    from radar_bias.model.geodesy import geodetic_to_ecef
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


def node_displacement_maps(scn, field, height_m=9000.0):
    """D (m, nodes, 2, 2): horizontal displacement per unit (range, azimuth) bias of each
    radar at each node."""
    from radar_bias.estimators.base import SiteFrames
    from radar_bias.estimators.least_squares import position_sensitivity
    east, north = field.node_positions()
    n = east.size
    geo = SiteFrames(scn.sites, scn.frame)
    pos = np.stack([east.ravel(), north.ravel(), np.full(n, height_m)], axis=1)
    return np.stack([position_sensitivity(geo, np.full(n, i), pos, np.zeros((n, 3)),
                                          np.zeros((n, 4)), scn.frame, [0, 2])[0]
                     for i in range(len(scn.sites))])


def null_part(disp_map, values, sup):
    """Common-displacement part D_i^-1 u_n of ``values`` (m, nodes, 2), u_n the mean
    displacement over the radars supported at the node."""
    disp = np.einsum("mnij,mnj->mni", disp_map, values)
    cnt = sup.sum(axis=0)
    u = (disp * sup[..., None]).sum(axis=0) / np.maximum(cnt, 1)[:, None]
    return np.einsum("mnij,nj->mni", np.linalg.inv(disp_map), u)


def pooled_ratios(parts, truth, sup):
    """{range|azimuth: {name: pooled ratio}} of each (m, nodes, 2) array in ``parts``."""
    out = {}
    for k, key in enumerate(("range", "azimuth")):
        var2 = sum(np.sum((truth[i, sup[i], k] - truth[i, sup[i], k].mean()) ** 2)
                   for i in range(truth.shape[0]) if sup[i].any())
        out[key] = {name: float(np.sqrt(sum(np.sum(a[i, sup[i], k] ** 2)
                                            for i in range(truth.shape[0])) / var2))
                    for name, a in parts.items()}
    return out


def grid_lipschitz_perfect_data(scn, field, truth, sup, disp_map):
    """Error of the smoothest node field among those consistent with perfect data: the
    truth plus D^-1 u, u (2 per node) minimising sum over radars and grid edges (both nodes
    supported) of (d range)^2 + (ground range * d azimuth)^2; scipy lsqr."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    from radar_bias.estimators.base import SiteFrames
    m, n = sup.shape
    ny, nx = field.support.shape[1:]
    idx = np.arange(n).reshape(ny, nx)
    edges = np.concatenate([np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
                            np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1)])
    inv = np.linalg.inv(disp_map)
    east, north = field.node_positions()
    xy = np.c_[east.ravel(), north.ravel()]
    site = SiteFrames(scn.sites, scn.frame).site_enu
    blocks, rhs = [], []
    for i in range(m):
        e = edges[sup[i][edges].all(axis=1)]
        ground = np.hypot(*(xy[e].mean(axis=1) - site[i, :2]).T)
        for k, scale in ((0, np.ones(len(e))), (1, ground)):
            sign = np.array([1.0, -1.0])
            rows = np.repeat(np.arange(len(e)), 4)
            cols = (2 * e[:, :, None] + np.arange(2)).reshape(len(e), -1).ravel()
            vals = (sign[None, :, None] * inv[i][e][:, :, k, :] * scale[:, None, None]).ravel()
            blocks.append(sp.csr_matrix((vals, (rows, cols)), shape=(len(e), 2 * n)))
            rhs.append(-(sign[None, :] * truth[i][e][:, :, k]).sum(axis=1) * scale)
    u = spla.lsqr(sp.vstack(blocks).tocsr(), np.concatenate(rhs), atol=1e-12, btol=1e-12,
                  iter_lim=20000)[0].reshape(n, 2)
    return np.einsum("mnij,nj->mni", inv, u)


def tensor_bound(data, params=None):
    """Bound ratio inputs of the estimator with range-dependent azimuth harmonics."""
    from radar_bias.estimators.nonparametric import NonparametricEstimator, PolarBasis

    class TensorBasis(PolarBasis):
        """Every term of the additive basis times (r / r_ref)^j, j = 0..J."""

        def values(self, r, az, t=None):
            base = PolarBasis.values(self, r, az, t)
            rn = np.asarray(r, dtype=float)[:, None] / self.reference_range_m
            extra = [base[:, self.degree + 1:self.spatial_size] * rn ** j
                     for j in range(1, self.degree + 1)]
            return np.concatenate([base] + extra, axis=1)

        def derivatives(self, r, az):
            d_r, d_az = PolarBasis.derivatives(self, r, az)
            v = PolarBasis.values(self, r, az)
            rn = np.asarray(r, dtype=float)[:, None] / self.reference_range_m
            harm = slice(self.degree + 1, self.spatial_size)
            ex_r = [v[:, harm] * j * rn ** (j - 1) / self.reference_range_m
                    for j in range(1, self.degree + 1)]
            ex_a = [d_az[:, harm] * rn ** j for j in range(1, self.degree + 1)]
            return (np.concatenate([d_r] + ex_r, axis=1), np.concatenate([d_az] + ex_a, axis=1))

        @property
        def size(self):
            return self.spatial_size + self.drift_degree + self.degree * 2 * self.harmonics

        @size.setter
        def size(self, value):
            pass

    class TensorEstimator(NonparametricEstimator):
        def _bases(self, r_ref, span):
            cfg = self.config
            return [TensorBasis(cfg.range_degree, cfg.azimuth_harmonics, r, cfg.drift_degree, span)
                    for r in r_ref]

    return TensorEstimator(NonparametricEstimator.config_class.from_params(params)).estimate(data)


def diagnose(scn, data, res, tr, ta, min_support):
    f = res.info["field"]
    m = len(f.radar_ids)
    truth = np.stack([tr.reshape(m, -1), ta.reshape(m, -1)], axis=-1)
    est = np.stack([f.range_offset_m.reshape(m, -1), f.azimuth_offset_rad.reshape(m, -1)], axis=-1)
    sup = f.support.reshape(m, -1) >= min_support
    dmap = node_displacement_maps(scn, f)
    err = est - truth
    err_null = null_part(dmap, err, sup)
    varying = truth.copy()
    for i in range(m):
        if sup[i].any():
            varying[i] -= truth[i, sup[i]].mean(axis=0)
    tb = tensor_bound(data)
    tsig = tb.info["field_sigma"]
    tsig = np.stack([tsig["range_offset_m"].reshape(m, -1), tsig["azimuth_offset_rad"].reshape(m, -1)], -1)
    return pooled_ratios({"error": err, "error_null_part": err_null, "error_rest": err - err_null,
                          "truth_null_projection": null_part(dmap, truth, sup),
                          "truth_varying_null_projection": null_part(dmap, varying, sup),
                          "grid_lipschitz_perfect_data": grid_lipschitz_perfect_data(
                              scn, f, truth, sup, dmap),
                          "tensor_bound": tsig}, truth, sup)


def run_field(seeds, min_support, diagnostics=False):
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
        sig = res.info["field_sigma"]
        per = {}
        err2 = {"range": 0.0, "azimuth": 0.0}
        var2 = {"range": 0.0, "azimuth": 0.0}
        bound2 = {"range": 0.0, "azimuth": 0.0}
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
                s_key = "range_offset_m" if key == "range" else "azimuth_offset_rad"
                bound2[key] += float(np.sum(sig[s_key][i][sup] ** 2))
                d[f"{key}_rms_error"] = float(np.sqrt(np.mean(e ** 2)))
                d[f"{key}_rms_variation"] = float(np.sqrt(np.mean(v ** 2)))
                # a radar whose true bias does not vary over space has no ratio (None)
                d[f"{key}_ratio"] = (d[f"{key}_rms_error"] / d[f"{key}_rms_variation"]
                                     if d[f"{key}_rms_variation"] > 1e-9 * max(np.abs(true).max(), 1e-30)
                                     else None)
            d["nodes"] = int(sup.sum())
            per[rid] = d
        row = {"seed": seed, "seconds": res.seconds, "peak_memory_mb": peak,
               "plots": len(scn.plots), "plots_per_s": len(scn.plots) / max(res.seconds, 1e-9),
               "pooled_range_ratio": float(np.sqrt(err2["range"] / var2["range"])),
               "pooled_azimuth_ratio": float(np.sqrt(err2["azimuth"] / var2["azimuth"])),
               "bound_range_ratio": float(np.sqrt(bound2["range"] / var2["range"])),
               "bound_azimuth_ratio": float(np.sqrt(bound2["azimuth"] / var2["azimuth"])),
               "per_radar": per}
        if diagnostics:
            row["diagnose"] = diagnose(scn, data, res, tr, ta, min_support)
        rows.append(row)
    return {"scenario": "field", "seeds": seeds, "runs": rows,
            "pooled_range_ratio_mean": float(np.mean([r["pooled_range_ratio"] for r in rows])),
            "pooled_azimuth_ratio_mean": float(np.mean([r["pooled_azimuth_ratio"] for r in rows])),
            "pooled_range_ratio_max": float(np.max([r["pooled_range_ratio"] for r in rows])),
            "pooled_azimuth_ratio_max": float(np.max([r["pooled_azimuth_ratio"] for r in rows])),
            "target_ratio": 0.30}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--scenarios", nargs="*", default=["default", "paris-adsb"])
    ap.add_argument("--methods", nargs="*", default=["geometric", "least-squares", "parametric"])
    ap.add_argument("--field-seeds", type=int, default=3)
    ap.add_argument("--min-support", type=float, default=20.0)
    ap.add_argument("--diagnose", action="store_true",
                    help="add the null-space / perfect-data / tensor-space diagnostics")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    out = {"constant": [run_constant(s, args.seeds, args.methods) for s in args.scenarios]}
    if args.field_seeds > 0:
        out["field"] = run_field(args.field_seeds, args.min_support, args.diagnose)
    out["seconds_total"] = time.perf_counter() - t0
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
