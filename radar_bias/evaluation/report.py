"""Report figures and report.md (matplotlib, Agg backend; arrays in, files out; no rclpy).

Figures:

* ``tracks_figure``: the same aircraft seen by several radars over a map-like ENU plane
  (east/north, km, equal aspect): an overview of all traffic with the zoom window, then the
  zoom with the raw plots and the corrected plots. Each radar's plots are dots and a
  quadratic-in-time fit through them (the radar's track without its noise), so the offsets
  between the radars' tracks show even where they are smaller than the plot noise.
* ``convergence_figure``: each radar's estimates over the replay (one panel per radar and
  estimated parameter), the estimate's own 2-sigma band, the truth (when known) and the
  CRLB 2-sigma band around it for the traffic seen up to that time.
* ``field_figure``: estimated vs true range and azimuth bias fields of every radar.
* ``misalignment_figure``: per radar pair, the systematic misalignment before/after.

``choose_track_window`` picks the aircraft and time window for ``tracks_figure``: the
aircraft seen by the most radars at once, for longest, centred on the middle of that
overlap. ``write_report`` writes report.md around the figures.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from radar_bias.model.types import BIAS_PARAMETERS  # noqa: E402

UNITS = {"range_offset_m": (1.0, "m"), "range_gain": (1e6, "ppm"),
         "azimuth_offset_rad": (np.degrees(1.0), "deg"), "time_offset_s": (1.0, "s")}
LABELS = {"range_offset_m": "range offset", "range_gain": "range gain",
          "azimuth_offset_rad": "azimuth offset", "time_offset_s": "time offset"}
DPI = 90
ESTIMATOR_STATUS = "radar_bias/estimator"     # the estimator node's own /diagnostics status


def radar_colors(n: int):
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


# --------------------------------------------------------------------------- track window

@dataclass
class TrackWindow:
    aircraft: int
    t0: float
    t1: float
    radars: list            # radar indices seeing the aircraft in the window
    box: tuple              # (east_min, east_max, north_min, north_max) metres


def choose_track_window(time_s, enu, radar, aircraft_id, scan_period_s, window_s: float = 60.0,
                        margin_m: float = 2000.0, step_s: float = 10.0) -> TrackWindow | None:
    """The aircraft and window of ``window_s`` where the most radars see one aircraft at
    once (a radar counts at time t if it has a plot within one of its scans of t), preferring
    the longest such overlap; None when no aircraft is seen by two radars."""
    aircraft_id = np.asarray(aircraft_id)
    scan = np.asarray(scan_period_s, float)
    best = None   # (n_radars, run length, aircraft, centre)
    for a in np.unique(aircraft_id[aircraft_id >= 0]):
        rows = np.flatnonzero(aircraft_id == a)
        radars = np.unique(radar[rows])
        if len(radars) < 2:
            continue
        t = time_s[rows]
        grid = np.arange(t.min(), t.max() + step_s, step_s)
        count = np.zeros(len(grid), int)
        for i in radars:
            ti = np.sort(t[radar[rows] == i])
            k = np.clip(np.searchsorted(ti, grid), 1, len(ti) - 1) if len(ti) > 1 else np.zeros(len(grid), int)
            near = np.minimum(np.abs(ti[k] - grid), np.abs(ti[np.maximum(k - 1, 0)] - grid))
            count += near <= scan[i]
        top = int(count.max())
        if top < 2:
            continue
        # longest run at the top count
        on = np.r_[False, count == top, False]
        starts = np.flatnonzero(on[1:] & ~on[:-1])
        stops = np.flatnonzero(~on[1:] & on[:-1])
        lengths = stops - starts
        r = int(np.argmax(lengths))
        centre = grid[(starts[r] + stops[r] - 1) // 2]
        key = (top, int(lengths[r]), int(a), float(centre))
        if best is None or key[:2] > best[:2]:
            best = key
    if best is None:
        return None
    _, _, a, centre = best
    t0, t1 = centre - window_s / 2, centre + window_s / 2
    sel = (aircraft_id == a) & (time_s >= t0) & (time_s <= t1) & np.all(np.isfinite(enu[:, :2]), axis=1)
    e, n = enu[sel, 0], enu[sel, 1]
    half = max(e.max() - e.min(), n.max() - n.min()) / 2 + margin_m
    ce, cn = (e.max() + e.min()) / 2, (n.max() + n.min()) / 2
    return TrackWindow(int(a), float(t0), float(t1), sorted(int(i) for i in np.unique(radar[sel])),
                       (ce - half, ce + half, cn - half, cn + half))


def track_fit(time_s, en, t_eval, degree: int = 2):
    """Least-squares polynomial in time (degree <= n-1) through (east, north) -> (k, 2)."""
    tc = np.mean(time_s)
    deg = int(min(degree, len(time_s) - 1))
    ce = np.polyfit(time_s - tc, en[:, 0], deg)
    cn = np.polyfit(time_s - tc, en[:, 1], deg)
    return np.column_stack([np.polyval(ce, t_eval - tc), np.polyval(cn, t_eval - tc)])


# --------------------------------------------------------------------------- figures

def _zoom_panel(ax, title, window, radar_ids, colors, per_radar, truth=None):
    """per_radar: {radar index: (time (k,), enu (k, 2))} of the window's aircraft."""
    tt = np.linspace(window.t0, window.t1, 100)
    for i, (t, en) in sorted(per_radar.items()):
        if len(t) == 0:
            continue
        ax.plot(en[:, 0] / 1e3, en[:, 1] / 1e3, ".", ms=5, color=colors[i], alpha=0.6)
        inside = (t >= window.t0) & (t <= window.t1)
        if inside.sum() >= 2:
            fit = track_fit(t, en, tt[(tt >= t[inside].min()) & (tt <= t[inside].max())])
            ax.plot(fit[:, 0] / 1e3, fit[:, 1] / 1e3, "-", lw=2, color=colors[i],
                    label=radar_ids[i])
    if truth is not None and len(truth[0]):
        ax.plot(truth[1][:, 0] / 1e3, truth[1][:, 1] / 1e3, "k--", lw=1, label="truth")
    e0, e1, n0, n1 = window.box
    ax.set_xlim(e0 / 1e3, e1 / 1e3)
    ax.set_ylim(n0 / 1e3, n1 / 1e3)
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.set_xlabel("east [km]")
    ax.set_ylabel("north [km]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def tracks_figure(path, sites_enu, radar_ids, window: TrackWindow, raw: dict, corrected: dict,
                  overview_enu=None, overview_radar=None, truth=None, misalignment_text=None):
    """Overview + raw zoom + corrected zoom (see module docstring). ``raw``/``corrected``:
    {radar index: (time (k,), enu (k, >=2))} of the chosen aircraft around the window;
    ``overview_enu`` (n, >=2) with ``overview_radar`` (n,): all plots for context;
    ``truth``: (time, enu) of the true track. Returns ``path``."""
    colors = radar_colors(len(radar_ids))
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.6))
    ax = axes[0]
    if overview_enu is not None and len(overview_enu):
        step = max(1, len(overview_enu) // 60000)   # thin for a light file
        ax.plot(overview_enu[::step, 0] / 1e3, overview_enu[::step, 1] / 1e3, ",", color="0.6")
    for i, (t, en) in sorted(raw.items()):
        ax.plot(en[:, 0] / 1e3, en[:, 1] / 1e3, ".", ms=1.5, color=colors[i])
    for i, rid in enumerate(radar_ids):
        ax.plot(sites_enu[i, 0] / 1e3, sites_enu[i, 1] / 1e3, "^", ms=10, color=colors[i],
                mec="k", label=rid)
    e0, e1, n0, n1 = window.box
    ax.add_patch(plt.Rectangle((e0 / 1e3, n0 / 1e3), (e1 - e0) / 1e3, (n1 - n0) / 1e3,
                               fill=False, color="k", lw=1.5))
    ax.annotate("zoom", ((e1) / 1e3, (n1) / 1e3), fontsize=9)
    ax.set_aspect("equal")
    ax.set_title("all plots (grey), radar sites, the zoomed aircraft")
    ax.set_xlabel("east [km]")
    ax.set_ylabel("north [km]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    _zoom_panel(axes[1], "raw: one aircraft as seen by each radar", window, radar_ids, colors, raw, truth)
    _zoom_panel(axes[2], "corrected with the estimated biases", window, radar_ids, colors, corrected, truth)
    if misalignment_text:
        fig.suptitle(misalignment_text, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def convergence_figure(path, radar_ids, parameters, time_s, values, sigmas, valid,
                       truth=None, crlb_time_s=None, crlb_sigma=None, t_origin=None):
    """Estimates over the replay. ``values``/``sigmas`` (k, m, 4) and ``valid`` (k, m) from
    ``EstimateHistory.series``; ``truth`` (m, 4) or None; ``crlb_sigma`` (c, m, 4) at
    ``crlb_time_s`` (c,) (the bound for the traffic seen up to then). One row per radar,
    one column per parameter in ``parameters``. Returns ``path``."""
    m, p = len(radar_ids), len(parameters)
    t_origin = float(time_s[0]) if t_origin is None and len(time_s) else (t_origin or 0.0)
    minutes = (np.asarray(time_s) - t_origin) / 60.0
    fig, axes = plt.subplots(m, p, figsize=(3.6 * p, 2.2 * m + 0.6), squeeze=False, sharex=True)
    colors = radar_colors(m)
    for i, rid in enumerate(radar_ids):
        for c, name in enumerate(parameters):
            ax = axes[i, c]
            j = BIAS_PARAMETERS.index(name)
            scale, unit = UNITS[name]
            v, s = values[:, i, j] * scale, sigmas[:, i, j] * scale
            ok = valid[:, i] & np.isfinite(v)
            if truth is not None:
                ax.axhline(truth[i, j] * scale, color="k", lw=1, ls="--", label="truth")
                if crlb_sigma is not None and len(crlb_time_s):
                    cm = (np.asarray(crlb_time_s) - t_origin) / 60.0
                    cs = crlb_sigma[:, i, j] * scale
                    ax.fill_between(cm, truth[i, j] * scale - 2 * cs, truth[i, j] * scale + 2 * cs,
                                    color="grey", alpha=0.35, label="truth ± 2 CRLB")
            if ok.any():
                ax.fill_between(minutes[ok], v[ok] - 2 * s[ok], v[ok] + 2 * s[ok],
                                color=colors[i], alpha=0.2)
                ax.plot(minutes[ok], v[ok], "-o", ms=2.5, color=colors[i], label="estimate ± 2σ")
            if (~ok & np.isfinite(v)).any():
                ax.plot(minutes[~ok], v[~ok], "x", ms=3, color="0.5", label="not valid")
            if ok.any():
                # zoom on the converged part: final estimate and truth +- a few final sigmas
                ref = [v[ok][-1]] + ([truth[i, j] * scale] if truth is not None else [])
                spread = max(6 * s[ok][-1], 0.2 * np.ptp(ref) if len(ref) > 1 else 0.0,
                             np.ptp(ref) * 1.5, 1e-12)
                tail = v[ok][len(v[ok]) // 3:]
                lo = min(np.min(ref), np.min(tail)) - spread
                hi = max(np.max(ref), np.max(tail)) + spread
                ax.set_ylim(lo, hi)
            if i == 0:
                ax.set_title(f"{LABELS[name]} [{unit}]")
            if c == 0:
                ax.set_ylabel(rid)
            if i == m - 1:
                ax.set_xlabel("replay time [min]")
            ax.grid(alpha=0.3)
            if i == 0 and c == p - 1:
                ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def field_figure(path, radar_ids, east_m, north_m, est_range_m, true_range_m, est_azimuth_rad,
                 true_azimuth_rad, support=None):
    """Estimated vs true bias fields on a grid: arrays (m, ny, nx); nodes without data
    support (``support`` 0) are masked. Columns: range true | estimated, azimuth true |
    estimated, with one colour scale per radar and quantity. Returns ``path``."""
    m = len(radar_ids)
    fig, axes = plt.subplots(m, 4, figsize=(15, 3.3 * m + 0.5), squeeze=False)
    ext = (east_m[0] / 1e3, east_m[-1] / 1e3, north_m[0] / 1e3, north_m[-1] / 1e3)
    for i, rid in enumerate(radar_ids):
        mask = np.zeros_like(est_range_m[i], bool) if support is None else support[i] <= 0
        for c, (true, est, scale, unit, name) in enumerate((
                (true_range_m[i], est_range_m[i], 1.0, "m", "range offset"),
                (true_azimuth_rad[i], est_azimuth_rad[i], np.degrees(1.0), "deg", "azimuth offset"))):
            t_m = np.ma.array(true * scale, mask=mask)
            e_m = np.ma.array(est * scale, mask=mask)
            both = np.ma.concatenate([t_m.compressed(), e_m.compressed()])
            vmin, vmax = (float(both.min()), float(both.max())) if both.size else (0.0, 1.0)
            for k, (arr, what) in enumerate(((t_m, "true"), (e_m, "estimated"))):
                ax = axes[i, 2 * c + k]
                im = ax.imshow(arr, origin="lower", extent=ext, vmin=vmin, vmax=vmax,
                               cmap="viridis", aspect="equal")
                ax.set_title(f"{rid}: {what} {name} [{unit}]", fontsize=9)
                ax.set_xlabel("east [km]", fontsize=8)
                ax.tick_params(labelsize=7)
                fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def misalignment_figure(path, before: dict, after: dict, title="misalignment between radars"):
    """Bar chart per radar pair of the systematic RMS misalignment (``Misalignment.per_pair``
    dicts) before and after correction. Returns ``path``."""
    pairs = sorted(set(before) | set(after))
    x = np.arange(len(pairs))
    b = [before.get(p, {}).get("systematic_rms_m", np.nan) for p in pairs]
    a = [after.get(p, {}).get("systematic_rms_m", np.nan) for p in pairs]
    fig, ax = plt.subplots(figsize=(max(5, 1.1 * len(pairs) + 2), 3.6))
    ax.bar(x - 0.2, b, 0.4, label="raw", color="tab:red")
    ax.bar(x + 0.2, a, 0.4, label="corrected", color="tab:green")
    ax.set_xticks(x, pairs, rotation=30, fontsize=8)
    ax.set_ylabel("systematic RMS [m]")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- report.md

def markdown_table(header: list, rows: list) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def write_report(path, title: str, sections: list) -> str:
    """report.md from ``sections``: list of (heading, markdown body) pairs. Returns path."""
    parts = [f"# {title}", ""]
    for heading, body in sections:
        parts += [f"## {heading}", "", body.rstrip(), ""]
    with open(path, "w") as fh:
        fh.write("\n".join(parts))
    return path


# --------------------------------------------------------------------------- the demo report

def _fmt(value, name):
    scale, _ = UNITS[name]
    return f"{value * scale:.4g}"


def true_field_on_grid(bag, field, time_s: float, height_m: float = 8000.0):
    """True total (range, azimuth) biases of every radar of ``field`` (a fieldio.BiasField)
    on its nodes: constant + gain * range + the scenario's varying part at ``time_s``,
    for an aircraft at ``height_m``. Returns two arrays (m, ny, nx)."""
    east, north = field.node_positions()
    enu = np.stack([east.ravel(), north.ravel(), np.full(east.size, height_m)], axis=1)
    ecef = field.frame.enu_to_ecef(enu)
    truth = {b.radar_id: b for b in bag.truth_biases}
    index = {s.radar_id: i for i, s in enumerate(bag.sites)}
    rng_out = np.zeros((len(field.radar_ids),) + east.shape)
    az_out = np.zeros_like(rng_out)
    for k, rid in enumerate(field.radar_ids):
        i = index[rid]
        r, az, _ = bag.sites[i].geometry().ecef_to_polar(ecef)
        b = truth[rid]
        dr = b.range_offset_m + b.range_gain * r
        da = np.full(r.shape, b.azimuth_offset_rad)
        if bag.bias_field is not None:
            vr, va = bag.bias_field(i, r, az, np.full(r.shape, time_s))
            dr, da = dr + vr, da + va
        rng_out[k] = dr.reshape(east.shape)
        az_out[k] = da.reshape(east.shape)
    return rng_out, az_out


def monitoring_rows(ids, final_biases, statuses=None) -> list[dict]:
    """Per radar, what /diagnostics said of it last (the estimator's ``radar_bias/estimator/<id>``
    status and the corrector's estimate age: monitoring.status), or, without a recording of
    /diagnostics, the same status computed from the final estimate against the EUROCONTROL
    limits."""
    from radar_bias.monitoring.limits import LimitsConfig
    from radar_bias.monitoring.status import LEVEL_NAMES, radar_status
    statuses = statuses or {}
    by_id = {b.radar_id: b for b in final_biases if b.valid}
    rows = []
    for rid in ids:
        st = statuses.get(f"radar_bias/estimator/{rid}")
        if st is None:
            s = radar_status(rid, by_id.get(rid), LimitsConfig())
            level, message, values, source = s.level, s.message, s.values, "final estimate"
        else:
            (level, message, values), source = st, "/diagnostics"
        corr = statuses.get(f"radar_bias/corrector/{rid}")
        rows.append({"radar_id": rid, "level": LEVEL_NAMES.get(level, str(level)), "message": message,
                     "values": dict(values), "source": source,
                     "corrector_estimate_age_s": corr[2].get("estimate_age_s") if corr else None,
                     "corrector_level": LEVEL_NAMES.get(corr[0], str(corr[0])) if corr else None})
    return rows


def monitoring_section(summary) -> str:
    rows = []
    for r in summary["monitoring"]:
        v = r["values"]
        margins = ", ".join(f"{LABELS[p]} {v[f'limit_margin_{p}']}" for p in
                            ("range_offset_m", "range_gain", "azimuth_offset_rad", "time_offset_s")
                            if f"limit_margin_{p}" in v)
        rows.append([r["radar_id"], r["level"], r["message"], margins or "-",
                     v.get("change_state", "-"), v.get("last_change", "-"), v.get("gate", "-"),
                     r["corrector_estimate_age_s"] or "-"])
    body = markdown_table(["radar", "status", "message", "|bias| / limit", "change", "last change",
                           "gate", "estimate age [s]"], rows)
    src = {r["source"] for r in summary["monitoring"]}
    body += ("\n\nPer radar as `/diagnostics` gives it (`radar_bias/estimator/<id>`: OK; WARN when a "
             "bias exceeds its EUROCONTROL limit (100 m, 1 m/NM, 0.1°, 100 ms; a margin above 1), a "
             "change is suspected or was confirmed; ERROR when the safety gate rejected the newest "
             "estimate); estimate age: the corrector's."
             + ("" if src == {"/diagnostics"} else " Without a recording of /diagnostics the status is "
                "computed from the final estimate against the limits."))
    return body


def build_report(out_dir, bag, final_biases, method: str, history=None, corrected=None,
                 est_params=None, trk_params=None, crlb_points: int = 6, field=None,
                 title="radar_bias demo", log=print, statuses=None, altitude_model=None) -> dict:
    """Everything the demo writes, from a scenario or user bag (``BagContents``) and the
    pipeline's output: ``final_biases`` (the estimate the corrector applies at the end),
    ``history`` (``EstimateHistory`` of /bias/estimates) and ``corrected`` (PlotTable of the
    /radar/<id>/plots_corrected, optional). ``field``: an estimated fieldio.BiasField to draw
    next to the true one. ``altitude_model``: the estimator's altitude report
    (``info["altitude_model"]``); by default the one the estimator node's status
    ``radar_bias/estimator`` in ``statuses`` (/diagnostics) carries: the CRLB then has the
    altitude nuisance the estimate had, at its fitted (a, dT), as ``radar-bias evaluate``
    computes it (``evaluation.nuisance_of``). Writes PNGs, report.md and report.json into
    ``out_dir``; returns the report.json content."""
    from radar_bias.estimators.altitude import report_of_status_values
    from radar_bias.evaluation import evaluation as ev
    os.makedirs(out_dir, exist_ok=True)
    sites = bag.sites
    ids = [s.radar_id for s in sites]
    has_truth = bool(bag.truth_biases)
    tracked = ev.run_tracking(sites, bag.plots, trk_params)
    cfg = ev.make_method(method, est_params).config
    if altitude_model is None:
        altitude_model = report_of_status_values((statuses or {}).get(ESTIMATOR_STATUS, (0, "", {}))[2])
    pressure, nuisance = ev.nuisance_of_report(altitude_model)
    bound = ev.bound_for(sites, tracked, cfg, final_biases, altitude_nuisance=pressure, nuisance=nuisance)
    est_names = bound.estimated_parameters
    by_id = {b.radar_id: b for b in final_biases}
    biases = [by_id.get(r, ev.RadarBias(r, valid=False)) for r in ids]
    rows = ev.comparison_rows(biases, bound, bag.truth_biases)
    summary = {"method": method, "radars": ids, "estimated_parameters": est_names,
               "rows": rows, "has_truth": has_truth, "figures": {},
               # the altitude report the CRLB used (None: not known, reported altitudes exact)
               "crlb_altitude_model": altitude_model,
               "monitoring": monitoring_rows(ids, final_biases, statuses)}
    if has_truth:
        summary["accuracy"] = ev.accuracy_summary(rows)

    heights = ev.fill_heights(tracked.plots, tracked.aircraft_id)
    before = ev.misalignment(sites, tracked.plots, tracked.aircraft_id, tracked.frame, None, heights=heights)
    after = ev.misalignment(sites, tracked.plots, tracked.aircraft_id, tracked.frame, biases, heights=heights)
    summary["misalignment"] = {"raw": before.to_dict(), "corrected_final": after.to_dict()}
    cor_enu = cor_aircraft = None
    if corrected is not None and len(corrected):
        match = ev.match_plots(tracked.plots, corrected)
        cor_aircraft = np.where(match >= 0, tracked.aircraft_id[np.maximum(match, 0)], -1)
        cor_heights = ev.fill_heights(corrected, cor_aircraft)
        live = ev.misalignment(sites, corrected, cor_aircraft, tracked.frame, None, heights=cor_heights)
        summary["misalignment"]["pipeline_output"] = live.to_dict()
        summary["matched_corrected_plots"] = float(np.mean(match >= 0))
        cor_enu, cor_t = ev.corrected_enu(sites, corrected, tracked.frame, None, cor_aircraft, cor_heights)
    if has_truth:
        summary["correction_error"] = ev.correction_error(
            sites, tracked.plots, tracked.aircraft_id, tracked.frame, biases, bag.truth_biases,
            heights=heights)
        summary["correction_error_truth"] = ev.correction_error(
            sites, tracked.plots, tracked.aircraft_id, tracked.frame, bag.truth_biases,
            bag.truth_biases, heights=heights)

    # ---- tracks figure
    raw_enu, raw_t = ev.corrected_enu(sites, tracked.plots, tracked.frame, None, tracked.aircraft_id, heights)
    fix_enu, fix_t = ev.corrected_enu(sites, tracked.plots, tracked.frame, biases, tracked.aircraft_id, heights)
    radar = np.asarray(tracked.plots.radar)
    window = choose_track_window(raw_t, raw_enu, radar, tracked.aircraft_id,
                                 [s.scan_period_s for s in sites])
    if window is not None:
        pad = 45.0

        def around(t, enu, rad, air):
            sel = (air == window.aircraft) & (t >= window.t0 - pad) & (t <= window.t1 + pad)
            return {int(i): (t[sel & (rad == i)], enu[sel & (rad == i), :2]) for i in window.radars}

        raw_sel = around(raw_t, raw_enu, radar, tracked.aircraft_id)
        if cor_enu is not None:
            cor_sel = around(cor_t, cor_enu, np.asarray(corrected.radar), cor_aircraft)
            cor_label = "pipeline output"
        else:
            cor_sel = around(fix_t, fix_enu, radar, tracked.aircraft_id)
            cor_label = "final estimate applied"
        truth_track = None
        if bag.truth is not None:
            tid = tracked.plots.truth_id[tracked.aircraft_id == window.aircraft]
            tid = tid[tid >= 0]
            if len(tid):
                a_true = np.bincount(tid).argmax()
                sel = (bag.truth.aircraft == a_true) & (bag.truth.time_s >= window.t0 - pad) \
                    & (bag.truth.time_s <= window.t1 + pad)
                order = np.argsort(bag.truth.time_s[sel])
                truth_track = (bag.truth.time_s[sel][order],
                               tracked.frame.ecef_to_enu(bag.truth.ecef[sel][order])[:, :2])
        sites_enu = np.array([tracked.frame.geodetic_to_enu(np.radians(s.latitude_deg),
                                                            np.radians(s.longitude_deg), s.height_m)
                              for s in sites]).reshape(len(sites), 3)
        text = (f"misalignment between radars (systematic RMS): raw {before.systematic_rms_m:.0f} m"
                f" -> corrected {after.systematic_rms_m:.0f} m ({cor_label} in the right panel)")
        p = tracks_figure(os.path.join(out_dir, "tracks.png"), sites_enu, ids, window, raw_sel,
                          cor_sel, raw_enu, radar, truth_track, text)
        summary["figures"]["tracks"] = os.path.basename(p)
        summary["track_window"] = {"aircraft": window.aircraft, "t0": window.t0, "t1": window.t1,
                                   "radars": [ids[i] for i in window.radars]}
        log(f"  figure {p}")

    # ---- convergence figure
    if history is not None and len(history):
        vals, sig, valid = history.series(ids)
        truth_arr = None
        if has_truth:
            rel = ev.relative_truth(bag.truth_biases, [b.radar_id for b in biases if b.valid],
                                    shift_time="time_offset_s" in est_names)
            truth_arr = np.array([rel[r].vector() if r in rel else np.full(4, np.nan) for r in ids])
        t_plots = tracked.plots.time_s
        # the bound for the traffic seen up to a few of the message times
        idx = np.unique(np.linspace(0, len(history) - 1, max(crlb_points, 1)).round().astype(int))
        c_times = history.time_s[idx]
        c_sig = []
        for tc in c_times:
            keep = t_plots <= tc
            sub = type(tracked)(sites, tracked.plots.select(keep), tracked.track_id[keep],
                                tracked.aircraft_id[keep], tracked.frame)
            c_sig.append(ev.bound_for(sites, sub, cfg, biases, altitude_nuisance=pressure,
                                      nuisance=nuisance).sigma)
        c_sig = np.array(c_sig)
        # no information yet (sigma 0 = not determined): leave the band out there
        c_sig[c_sig <= 0] = np.nan
        c_plot_t = c_times
        p = convergence_figure(os.path.join(out_dir, "convergence.png"), ids, est_names,
                               history.time_s, vals, sig, valid, truth_arr, c_plot_t, c_sig,
                               t_origin=float(np.min(t_plots)) if len(t_plots) else None)
        summary["figures"]["convergence"] = os.path.basename(p)
        summary["estimate_messages"] = len(history)
        log(f"  figure {p}")

    # ---- field figure
    if field is not None and has_truth:
        t_mid = float(np.median(tracked.plots.time_s))
        tr, ta = true_field_on_grid(bag, field, t_mid)
        p = field_figure(os.path.join(out_dir, "field.png"), field.radar_ids, field.east_m,
                         field.north_m, field.range_offset_m, tr, field.azimuth_offset_rad, ta,
                         field.support)
        sup = field.support > 0
        summary["field_rms_error"] = {
            "range_offset_m": float(np.sqrt(np.mean((field.range_offset_m - tr)[sup] ** 2))),
            "azimuth_offset_rad": float(np.sqrt(np.mean((field.azimuth_offset_rad - ta)[sup] ** 2))),
            "true_range_variation_m": float(np.std(tr[sup])),
            "true_azimuth_variation_rad": float(np.std(ta[sup]))}
        summary["figures"]["field"] = os.path.basename(p)
        log(f"  figure {p}")

    p = misalignment_figure(os.path.join(out_dir, "misalignment.png"), before.per_pair, after.per_pair)
    summary["figures"]["misalignment"] = os.path.basename(p)

    write_report(os.path.join(out_dir, "report.md"), title, _sections(summary, bag))
    import json
    with open(os.path.join(out_dir, "report.json"), "w") as fh:
        json.dump(summary, fh, indent=1, default=float)
    return summary


def estimates_table(summary) -> str:
    """Per radar and parameter: truth, estimate, error, CRLB sigma, error/CRLB (plain text)."""
    has_truth = summary["has_truth"]
    head = f"{'radar':<10}{'valid':<7}{'parameter':<22}"
    head += (f"{'truth':>12}{'estimate':>12}{'error':>11}{'crlb':>11}{'err/crlb':>9}" if has_truth
             else f"{'estimate':>12}{'sigma':>11}{'crlb':>11}")
    lines = [head]
    for r in summary["rows"]:
        scale, unit = UNITS[r["parameter"]]
        line = f"{r['radar_id']:<10}{str(r['valid']):<7}{r['parameter'] + ' [' + unit + ']':<22}"
        if has_truth and "truth" in r:
            line += (f"{r['truth'] * scale:>12.5g}{r['estimate'] * scale:>12.5g}"
                     f"{r['error'] * scale:>11.3g}{r['crlb'] * scale:>11.3g}{r['ratio']:>9.2f}")
        else:
            line += f"{r['estimate'] * scale:>12.5g}{r['sigma'] * scale:>11.3g}{r['crlb'] * scale:>11.3g}"
        lines.append(line)
    return "\n".join(lines)


def misalignment_lines(summary) -> str:
    m = summary["misalignment"]
    names = {"raw": "raw plots", "corrected_final": "corrected, final estimate",
             "pipeline_output": "pipeline output (plots_corrected)"}
    out = [f"{'misalignment between radars':<36}{'systematic RMS':>15}{'RMS (with noise)':>18}{'samples':>9}"]
    for k in ("raw", "corrected_final", "pipeline_output"):
        if k in m:
            out.append(f"{names[k]:<36}{m[k]['systematic_rms_m']:>13.1f} m{m[k]['rms_m']:>16.1f} m"
                       f"{m[k]['samples']:>9d}")
    return "\n".join(out)


def _sections(summary, bag):
    ids = summary["radars"]
    secs = []
    intro = (f"Method **{summary['method']}**, radars {', '.join(ids)}; "
             f"{len(bag.plots)} plots. Estimated parameters: {', '.join(summary['estimated_parameters'])}.")
    if not summary["has_truth"]:
        intro += " The bag has no truth: estimates and the misalignment between radars are shown."
    secs.append(("Summary", intro))
    header = (["radar", "valid", "parameter", "truth", "estimate", "error", "CRLB σ", "error/CRLB"]
              if summary["has_truth"] else ["radar", "valid", "parameter", "estimate", "σ", "CRLB σ"])
    rows = []
    for r in summary["rows"]:
        unit = UNITS[r["parameter"]][1]
        name = f"{LABELS[r['parameter']]} [{unit}]"
        if summary["has_truth"] and "truth" in r:
            rows.append([r["radar_id"], r["valid"], name, _fmt(r["truth"], r["parameter"]),
                         _fmt(r["estimate"], r["parameter"]), _fmt(r["error"], r["parameter"]),
                         _fmt(r["crlb"], r["parameter"]), f"{r['ratio']:.2f}"])
        else:
            rows.append([r["radar_id"], r["valid"], name, _fmt(r["estimate"], r["parameter"]),
                         _fmt(r["sigma"], r["parameter"]), _fmt(r["crlb"], r["parameter"])])
    body = markdown_table(header, rows)
    body += ("\n\nCRLB σ: the Cramér–Rao bound for the traffic of this bag at the final estimate "
             "(the best any unbiased estimator can do with these plots).")
    if summary["has_truth"] and "time_offset_s" in summary["estimated_parameters"]:
        body += " True time offsets are shown relative (summing to zero over the valid radars)."
    secs.append(("Final estimates", body))
    if summary.get("monitoring"):
        secs.append(("Monitoring", monitoring_section(summary)))
    m = summary["misalignment"]
    names = {"raw": "raw plots", "corrected_final": "corrected with the final estimate",
             "pipeline_output": "pipeline output (`plots_corrected`)"}
    mrows = [[names[k], f"{m[k]['systematic_rms_m']:.1f}", f"{m[k]['rms_m']:.1f}", m[k]["samples"]]
             for k in ("raw", "corrected_final", "pipeline_output") if k in m]
    body = markdown_table(["plots", "systematic RMS [m]", "RMS incl. noise [m]", "samples"], mrows)
    body += ("\n\nMisalignment: distance between a plot of one radar and another radar's track of "
             "the same aircraft at the same time; the systematic part is what remains after "
             "averaging out the random error over 2-minute pieces (see `radar_bias/evaluation/evaluation.py`).")
    if "correction_error" in summary:
        body += (f"\n\nCorrection error against the truth (position error the estimated biases leave, "
                 f"RMS over plots): {summary['correction_error']['rms_m']:.1f} m.")
    if "misalignment" in summary["figures"]:
        body += f"\n\n![misalignment per radar pair]({summary['figures']['misalignment']})"
    secs.append(("Misalignment between radars", body))
    if "tracks" in summary["figures"]:
        w = summary["track_window"]
        secs.append(("Tracks before and after correction",
                     f"One aircraft seen by {', '.join(w['radars'])}: raw plots (middle) and corrected "
                     f"plots (right), each radar's plots with a smooth fit through them.\n\n"
                     f"![tracks]({summary['figures']['tracks']})"))
    if "convergence" in summary["figures"]:
        secs.append(("Convergence over the replay",
                     f"The {summary['estimate_messages']} `/bias/estimates` messages of the replay, "
                     "each with its own 2σ band; dashed: truth, grey: truth ± 2 CRLB σ for the "
                     f"traffic seen so far.\n\n![convergence]({summary['figures']['convergence']})"))
    if "field" in summary["figures"]:
        fe = summary["field_rms_error"]
        secs.append(("Bias field",
                     f"Estimated (nonparametric) vs true range and azimuth bias of every radar over "
                     f"the plane (nodes without data masked). RMS error over supported nodes: "
                     f"{fe['range_offset_m']:.1f} m range (true variation σ "
                     f"{fe['true_range_variation_m']:.1f} m), "
                     f"{np.degrees(fe['azimuth_offset_rad']):.4f} deg azimuth (true variation σ "
                     f"{np.degrees(fe['true_azimuth_variation_rad']):.4f} deg).\n\n"
                     f"![field]({summary['figures']['field']})"))
    return secs
