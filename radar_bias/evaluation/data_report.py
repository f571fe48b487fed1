"""What a real recording says about its radars: the report of ``radar-bias report-data``.

Input: a bag written by ``radar-bias import`` (the plots, and the original CAT048 records
on ``/asterix/<id>/records`` for what the contract does not carry: report type, Mode 3/A,
the PSR-SSR differences of I130). Per radar:

* records by report type (I020 TYP, every record of the import, type 0 included);
* the scan period: intervals between successive plots of one Mode S address;
* site monitors: transponders at a fixed position (an address whose plots stay within
  ``monitor_max_spread_m`` and ``monitor_max_spread_deg``); the scatter of their rho/theta
  is the radar's noise at that place, without any tracker;
* the tracking chain on the plots with their Mode S addresses stripped: association
  purity and completeness against the addresses (plots with an address, site monitors
  left out since they never move and are never meant to confirm);
* measurement noise per range band from the tracker with addresses: the smoothed tracks'
  residuals in range and azimuth, corrected for the smoother's own uncertainty,
  sigma^2 = mean(res^2) + mean(H P H^T) (for a smoother var(z - x_s) = R - H P_s H^T),
  3-sigma clipped, set against the EUROCONTROL limits (range sigma < 70 m, azimuth sigma
  < 0.08 deg);
* PSR-SSR range and azimuth differences (I130 RPD, APD) of combined plots.

``build_data_report(bag, out_dir)`` writes report.md, report.json and the pictures.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass

import numpy as np

from radar_bias.evaluation.report import DPI, markdown_table, radar_colors, write_report, plt
from radar_bias.io.asterix import blocks as B
from radar_bias.io.asterix import cat048
from radar_bias.io.bag import ASTERIX_RECORDS, asterix_records_topic, iter_raw, read_bag, typestore
from radar_bias.model.types import PlotTable

RANGE_LIMIT_M = 70.0
AZIMUTH_LIMIT_DEG = 0.08
RANGE_BANDS_NM = (0.0, 10.0, 20.0, 30.0, 45.0, 60.0, 256.0)


@dataclass
class RadarExtras:
    """Per plot of one radar (in the bag's order): what the records say beyond the contract."""

    typ: np.ndarray
    mode3a: np.ndarray
    rpd_m: np.ndarray
    apd_deg: np.ndarray


def load_extras(bag, radar_id, n_plots) -> RadarExtras | None:
    """Decode the radar's /asterix/<id>/records (None if the bag has none or they do not
    line up with the plots)."""
    store = typestore()
    parts = []
    for _, mt, _, raw in iter_raw(bag, [asterix_records_topic(radar_id)]):
        m = store.deserialize_cdr(raw, mt)
        parts.append((bytes(m.records), np.asarray(m.record_end, np.int64)))
    if not parts:
        return None
    data = b"".join(p for p, _ in parts)
    ends = np.concatenate([e + off for (_, e), off in
                           zip(parts, np.cumsum([0] + [len(p) for p, _ in parts[:-1]]))])
    starts = np.concatenate([[0], ends[:-1]])
    buf = B.padded(data)
    r = cat048.decode(buf, B.Blocks(np.full(len(ends), 48, np.uint8), starts - 3, ends,
                                    np.zeros(len(ends), np.int64)))
    if len(r) != n_plots:
        return None
    return RadarExtras(typ=r.typ, mode3a=r.mode3a, rpd_m=r.rpd * cat048.RHO_LSB_NM * 1852.0,
                       apd_deg=r.apd * cat048.APD_LSB_DEG)


def revisit_intervals(time_s, address):
    sel = address > 0
    order = np.lexsort((time_s[sel], address[sel]))
    a, t = address[sel][order], time_s[sel][order]
    dt = np.diff(t)[a[1:] == a[:-1]]
    return dt[(dt > 0) & (dt < 60)]


def site_monitors(p: PlotTable, max_spread_m=300.0, max_spread_deg=0.5, min_plots=50):
    """Addresses at a fixed position: [(address, n, mean range, mean azimuth, sigma range m,
    sigma azimuth deg, rows)]."""
    out = []
    addr = p.target_address
    for a in np.unique(addr[addr > 0]):
        rows = np.flatnonzero(addr == a)
        if len(rows) < min_plots:
            continue
        r = p.range_m[rows]
        az = np.unwrap(p.azimuth_rad[rows])
        if np.ptp(np.percentile(r, [5, 95])) > max_spread_m or \
                np.degrees(np.ptp(np.percentile(az, [5, 95]))) > max_spread_deg:
            continue
        out.append({"address": int(a), "plots": int(len(rows)), "range_m": float(np.mean(r)),
                    "azimuth_deg": float(np.degrees(np.mean(az)) % 360),
                    "range_sigma_m": float(np.std(r, ddof=1)),
                    "azimuth_sigma_deg": float(np.degrees(np.std(az, ddof=1))), "rows": rows})
    return out


def association_vs_addresses(sites, p: PlotTable, exclude=()):
    """The tracking chain on the plots with addresses stripped; purity and completeness of
    its tracks against the addresses (module docstring)."""
    from radar_bias.tracking.chain import TrackingConfig, track_plots
    stripped = p.with_columns(target_address=np.zeros(len(p), np.uint32))
    data = track_plots(sites, stripped, TrackingConfig(use_address=False))
    # track_plots orders by (radar, time): map back to the input rows
    order = np.lexsort((p.time_s, p.radar))
    addr = p.target_address[order]
    tid = data.track_id
    judged = (addr > 0) & ~np.isin(addr, list(exclude))
    in_track = judged & (tid >= 0)
    out = {"plots_judged": int(judged.sum()), "confirmed_tracks": int(len(np.unique(tid[tid >= 0])))}
    if not in_track.any():
        return dict(out, purity=float("nan"), completeness=float("nan"))
    t_ids, inv = np.unique(tid[in_track], return_inverse=True)
    a_ids, ainv = np.unique(addr[in_track], return_inverse=True)
    counts = np.zeros((len(t_ids), len(a_ids)), np.int64)
    np.add.at(counts, (inv, ainv), 1)
    major = a_ids[np.argmax(counts, axis=1)]
    good = major[inv] == addr[in_track]
    out["purity"] = float(good.mean())
    out["completeness"] = float(good.sum() / judged.sum())
    out["tracks_per_address"] = float(len(t_ids) / len(np.unique(addr[judged])))
    return out


def noise_by_range_band(sites, p: PlotTable, exclude=()):
    """Range and azimuth sigma per range band from the smoothed tracks (module docstring)."""
    from radar_bias.tracking.chain import TrackingConfig, track_plots
    from radar_bias.tracking.smoothing import smooth_tracks
    config = TrackingConfig()
    data = track_plots(sites, p, config)
    sm = smooth_tracks(data, config)
    rows = sm.plot_index
    z = data.plots
    keep = ~np.isin(z.target_address[rows], list(exclude))
    res_r = (z.range_m[rows] - sm.range_m)[keep]
    res_a = (((z.azimuth_rad[rows] - sm.azimuth_rad) + math.pi) % (2 * math.pi) - math.pi)[keep]
    # the smoother's covariance seen in (range, azimuth): gradients at the smoothed position
    out = []
    var_r = np.zeros(len(sm))
    var_a = np.zeros(len(sm))
    for k, s in enumerate(sites):
        sel = sm.radar == k
        if not sel.any():
            continue
        site_enu = data.frame.ecef_to_enu(s.geometry().origin_ecef)
        d = sm.enu[sel] - site_enu
        rho = np.linalg.norm(d, axis=1)
        u = d / rho[:, None]
        ground = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1.0)
        g = np.stack([d[:, 1] / ground**2, -d[:, 0] / ground**2, np.zeros(len(d))], axis=1)
        var_r[sel] = np.einsum("ni,nij,nj->n", u, sm.cov[sel], u)
        var_a[sel] = np.einsum("ni,nij,nj->n", g, sm.cov[sel], g)
    var_r, var_a = var_r[keep], var_a[keep]
    rng_nm = (sm.range_m[keep]) / 1852.0
    for lo, hi in zip(RANGE_BANDS_NM[:-1], RANGE_BANDS_NM[1:]):
        b = (rng_nm >= lo) & (rng_nm < hi)
        if b.sum() < 30:
            continue
        # a radar without altitude: a single radar's track leaves the height free, so its
        # slant range is not pinned down (the smoother's range variance is the height's)
        sr = _clipped_sigma(res_r[b], var_r[b]) if sites[0].reports_altitude else None
        sa = _clipped_sigma(res_a[b], var_a[b])
        out.append({"band_nm": [lo, hi], "plots": int(b.sum()), "range_sigma_m": sr,
                    "azimuth_sigma_deg": float(np.degrees(sa)),
                    "range_ok": None if sr is None else bool(sr < RANGE_LIMIT_M),
                    "azimuth_ok": bool(np.degrees(sa) < AZIMUTH_LIMIT_DEG)})
    return out, {"rows": int(keep.sum()), "tracks": int(len(np.unique(sm.track_id)))}, (rng_nm, res_r, res_a)


def _clipped_sigma(res, var_model, n_sigma=3.0, iterations=5):
    """sqrt(mean(res^2) + mean(var_model)) over the residuals within n_sigma, iterated;
    the clipping's own shrinkage undone (a normal variable cut at +-k sigma keeps a variance
    factor 1 - 2 k phi(k) / (2 Phi(k) - 1), 0.973 at k = 3)."""
    from math import erf, exp, pi, sqrt
    k = n_sigma
    shrink = 1.0 - 2 * k * exp(-k * k / 2) / sqrt(2 * pi) / erf(k / sqrt(2))
    keep = np.ones(len(res), bool)
    s = float("nan")
    for _ in range(iterations):
        s = float(np.sqrt(np.mean(res[keep] ** 2) / shrink + np.mean(var_model[keep])))
        new = np.abs(res) < n_sigma * s
        if (new == keep).all():
            break
        keep = new
    return s


def build_data_report(bag, out_dir, monitor_max_spread_m=300.0):
    os.makedirs(out_dir, exist_ok=True)
    contents = read_bag(bag)
    sites = contents.sites
    custom = contents.custom
    summary = json.loads(custom.get("radar_bias/asterix_summary", "{}") or "{}")
    result = {"bag": str(bag), "radars": {}}
    sections = []
    colors = radar_colors(len(sites))
    for i, site in enumerate(sites):
        p = contents.for_radar(site.radar_id)
        info = {"plots": len(p)}
        extras = load_extras(bag, site.radar_id, len(p))
        imported = summary.get("radars", {}).get(site.radar_id, {})
        types = imported.get("report_types") or (
            {cat048.TYP_NAMES[k]: int(v) for k, v in enumerate(np.bincount(extras.typ, minlength=8)) if v}
            if extras is not None else {})
        info["report_types"] = types
        dt = revisit_intervals(p.time_s, p.target_address)
        near = dt[dt < 1.5 * np.median(dt)] if len(dt) else dt
        info["scan_period_s"] = float(np.median(near)) if len(near) else imported.get("rotation_period_s")
        monitors = site_monitors(p, monitor_max_spread_m)
        info["site_monitors"] = [{k: v for k, v in m.items() if k != "rows"} for m in monitors]
        exclude = [m["address"] for m in monitors]
        one = PlotTable.from_arrays(radar=0, time_s=p.time_s, range_m=p.range_m, azimuth_rad=p.azimuth_rad,
                                    altitude_m=p.altitude_m, target_address=p.target_address,
                                    track_number=p.track_number)
        info["association_without_addresses"] = association_vs_addresses([site], one, exclude)
        bands, smoothed, (rng_nm, res_r, res_a) = noise_by_range_band([site], one, exclude)
        info["noise_by_range_band"] = bands
        info["smoothed"] = smoothed
        if extras is not None:
            comb = np.isfinite(extras.rpd_m)
            info["psr_ssr"] = {"plots": int(comb.sum()),
                               "range_mean_m": float(np.mean(extras.rpd_m[comb])) if comb.any() else None,
                               "range_sigma_m": float(np.std(extras.rpd_m[comb], ddof=1)) if comb.sum() > 1 else None,
                               "azimuth_mean_deg": float(np.mean(extras.apd_deg[comb])) if comb.any() else None,
                               "azimuth_sigma_deg": float(np.std(extras.apd_deg[comb], ddof=1)) if comb.sum() > 1 else None}
        figs = _figures(out_dir, site.radar_id, types, dt, p, monitors, bands, extras, colors[i])
        result["radars"][site.radar_id] = info
        sections += _sections(site, info, figs)
    with open(os.path.join(out_dir, "report.json"), "w") as fh:
        json.dump(result, fh, indent=1, default=float)
    write_report(os.path.join(out_dir, "report.md"), f"radar_bias real-data report: {os.path.basename(str(bag))}",
                 sections)
    return result


def _figures(out_dir, rid, types, dt, p, monitors, bands, extras, color):
    figs = {}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), dpi=DPI)
    ax = axes[0]
    names = list(types)
    ax.barh(range(len(names)), [types[n] for n in names], color=color)
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel("records")
    ax.set_title(f"{rid}: records by report type (I020)")
    ax = axes[1]
    if len(dt):
        ax.hist(dt, bins=np.arange(0, min(40.0, dt.max()) + 0.25, 0.25), color=color)
    ax.set_xlabel("interval between plots of one address [s]")
    ax.set_title("scan period")
    ax = axes[2]
    if monitors:
        m = monitors[0]
        r = p.range_m[m["rows"]]
        az = np.degrees(np.unwrap(p.azimuth_rad[m["rows"]]))
        ax.scatter((az - az.mean()) * np.radians(1) * r.mean(), r - r.mean(), s=3, color=color)
        ax.set_xlabel(f"cross-range [m] (azimuth sigma {m['azimuth_sigma_deg']:.3f} deg)")
        ax.set_ylabel(f"range - mean [m] (sigma {m['range_sigma_m']:.1f} m)")
        ax.set_title(f"site monitor {m['address']:06X} at {m['range_m'] / 1852:.2f} NM, {m['azimuth_deg']:.2f} deg")
        ax.set_aspect("equal", adjustable="datalim")
    else:
        ax.set_title("no site monitor found")
    fig.tight_layout()
    figs["overview"] = f"{rid}_overview.png"
    fig.savefig(os.path.join(out_dir, figs["overview"]))
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(15, 4), dpi=DPI)
    labels = [f"{b['band_nm'][0]:.0f}-{b['band_nm'][1]:.0f}" for b in bands]
    axes[0].bar(labels, [b["range_sigma_m"] or 0.0 for b in bands], color=color)
    axes[0].axhline(RANGE_LIMIT_M, color="k", ls="--", label="EUROCONTROL limit 70 m")
    axes[0].set_ylabel("range sigma [m]")
    axes[0].set_xlabel("range band [NM]")
    axes[0].legend()
    axes[1].bar(labels, [b["azimuth_sigma_deg"] for b in bands], color=color)
    axes[1].axhline(AZIMUTH_LIMIT_DEG, color="k", ls="--", label="EUROCONTROL limit 0.08 deg")
    axes[1].set_ylabel("azimuth sigma [deg]")
    axes[1].set_xlabel("range band [NM]")
    axes[1].legend()
    ax = axes[2]
    if extras is not None and np.isfinite(extras.rpd_m).any():
        comb = np.isfinite(extras.rpd_m)
        ax.scatter(extras.apd_deg[comb] + np.random.default_rng(0).uniform(-0.01, 0.01, comb.sum()),
                   extras.rpd_m[comb] + np.random.default_rng(1).uniform(-3.6, 3.6, comb.sum()), s=1,
                   color=color, alpha=0.3)
        ax.set_xlabel("PSR - SSR azimuth [deg] (I130 APD, jittered by its step)")
        ax.set_ylabel("PSR - SSR range [m] (I130 RPD)")
        ax.set_title("PSR-SSR differences of combined plots")
    else:
        ax.set_title("no I130 PSR-SSR differences")
    fig.tight_layout()
    figs["noise"] = f"{rid}_noise.png"
    fig.savefig(os.path.join(out_dir, figs["noise"]))
    plt.close(fig)
    return figs


def _sections(site, info, figs):
    out = []
    types = info["report_types"]
    total = sum(types.values()) or 1
    body = [f"{info['plots']} plots; scan period {info['scan_period_s']:.3f} s (median interval between "
            "plots of one Mode S address, else CAT034 I041)." if info["scan_period_s"] else f"{info['plots']} plots.", "",
            markdown_table(["report type (I020 TYP)", "records", "share"],
                           [[k, v, f"{100 * v / total:.1f}%"] for k, v in types.items()]), "",
            f"![overview]({figs['overview']})"]
    out.append((f"{site.radar_id}: records and scan", "\n".join(body)))
    mon = info["site_monitors"]
    body = ["Transponders at a fixed position (their rho/theta scatter is the radar's noise there, "
            "no tracker involved; I040 steps are 7.2 m and 0.0055 deg, so a scatter below them is not "
            "resolved):", ""]
    body.append(markdown_table(["address", "plots", "range [NM]", "azimuth [deg]", "range sigma [m]",
                                "azimuth sigma [deg]"],
                               [[f"{m['address']:06X}", m["plots"], f"{m['range_m'] / 1852:.3f}",
                                 f"{m['azimuth_deg']:.3f}", f"{m['range_sigma_m']:.1f}",
                                 f"{m['azimuth_sigma_deg']:.4f}"] for m in mon]) if mon else "none found")
    out.append((f"{site.radar_id}: site monitor", "\n".join(body)))
    a = info["association_without_addresses"]
    if a["plots_judged"]:
        text = (f"The tracking chain on the plots with their addresses stripped, judged against the addresses "
                f"({a['plots_judged']} plots with an address, site monitors left out): purity "
                f"{a['purity']:.4f}, completeness {a['completeness']:.4f}, "
                f"{a.get('tracks_per_address', float('nan')):.2f} tracks per address.")
    else:
        text = "No plot has a Mode S address: the association is not judged."
    out.append((f"{site.radar_id}: tracking without Mode S addresses", text))
    def yes(ok):
        return "-" if ok is None else ("yes" if ok else "NO")
    rows = [[f"{b['band_nm'][0]:.0f}-{b['band_nm'][1]:.0f}", b["plots"],
             "n/a (no altitude)" if b["range_sigma_m"] is None else f"{b['range_sigma_m']:.1f}",
             yes(b["range_ok"]), f"{b['azimuth_sigma_deg']:.4f}", yes(b["azimuth_ok"])]
            for b in info["noise_by_range_band"]]
    body = ["Residuals of the plots about their smoothed tracks (tracker with addresses), corrected for "
            "the smoother's own uncertainty (sigma^2 = mean(res^2) + mean(H P H^T)), 3-sigma clipped; "
            "EUROCONTROL limits: range sigma < 70 m, azimuth sigma < 0.08 deg.", "",
            markdown_table(["range band [NM]", "plots", "range sigma [m]", "< 70 m", "azimuth sigma [deg]",
                            "< 0.08 deg"], rows), "", f"![noise]({figs['noise']})"]
    out.append((f"{site.radar_id}: measurement noise by range band", "\n".join(body)))
    ps = info.get("psr_ssr")
    if ps and ps["plots"]:
        out.append((f"{site.radar_id}: PSR-SSR differences (I130)",
                    f"{ps['plots']} combined plots: range PSR-SSR mean {ps['range_mean_m']:.1f} m, sigma "
                    f"{ps['range_sigma_m']:.1f} m; azimuth mean {ps['azimuth_mean_deg']:.4f} deg, sigma "
                    f"{ps['azimuth_sigma_deg']:.4f} deg."))
    return out
