"""A small self-contained radar/traffic generator for the estimator tests and bench.

Not the product's simulator (radar_bias/sim): a minimal stand-in with exactly
the measurement model of docs/design.md section 1, so that the estimators can be tested against
known truth on their own. Aircraft fly at constant speed and height above the ellipsoid,
straight or in a constant-rate turn; each radar's beam rotates with its scan period and a
plot is made when the beam crosses the aircraft.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_bias.model.geodesy import LocalFrame, TWO_PI, geodetic_to_ecef
from radar_bias.model.types import PlotTable, RadarBias, RadarSite
from radar_bias.estimators.base import centroid_frame

T0 = 1.7e9


@dataclass
class Scenario:
    sites: list
    plots: PlotTable
    biases: list
    frame: LocalFrame
    true_enu: np.ndarray       # true position of every plot, common frame
    altitude_sigma_m: float


def default_sites(primary=(3,), spacing_km=120.0):
    lat0, lon0 = 48.8, 2.4
    dlat = spacing_km / 111.0 / 2
    dlon = dlat / np.cos(np.radians(lat0))
    pos = [(lat0 + dlat, lon0 - dlon), (lat0 + dlat, lon0 + dlon),
           (lat0 - dlat, lon0 + dlon), (lat0 - dlat, lon0 - dlon)]
    periods = [4.0, 5.0, 6.0, 10.0]
    out = []
    for i, (la, lo) in enumerate(pos):
        out.append(RadarSite(f"R{i}", la, lo, 50.0 + 20 * i, 40.0 + 10 * i,
                             np.radians(0.06 + 0.01 * i), periods[i], i not in primary))
    return out


def default_biases(sites, gain=True, time=True):
    ro = [80.0, -120.0, 45.0, -60.0, 30.0]
    ao = [0.10, -0.15, 0.05, 0.12, -0.08]
    go = [2e-4, -3e-4, 1e-4, 4e-4, -1e-4]
    to = [0.3, -0.2, 0.1, -0.2, 0.0]
    return [RadarBias(s.radar_id, ro[i], go[i] if gain else 0.0, np.radians(ao[i]),
                      to[i] if time else 0.0) for i, s in enumerate(sites)]


def _path(rng, frame, n_aircraft, duration_s, area_m, turn_fraction):
    """Per aircraft: function t -> (e, n, h) in the frame's tangent plane + height."""
    tracks = []
    for a in range(n_aircraft):
        start = rng.uniform(-area_m, area_m, 2)
        heading = rng.uniform(0, TWO_PI)
        speed = rng.uniform(120, 260)
        height = rng.uniform(3000, 11000)
        climb = rng.choice([0.0, 0.0, rng.uniform(-10, 10)])
        t_start = rng.uniform(0, duration_s * 0.5)
        t_len = rng.uniform(0.4, 0.9) * duration_s
        turn_rate = rng.choice([-1, 1]) * np.radians(rng.uniform(0.5, 3.0)) \
            if rng.uniform() < turn_fraction else 0.0
        turn_start = rng.uniform(0, t_len)
        turn_len = rng.uniform(30, 120)
        tracks.append((start, heading, speed, height, climb, t_start, t_len, turn_rate,
                       turn_start, turn_len))
    return tracks


def _state(track, t):
    start, heading, speed, height, climb, t_start, t_len, rate, ts, tl = track
    s = np.clip(t - t_start, 0, None)
    # heading integrates the turn rate over [ts, ts+tl]
    in_turn = np.clip(s - ts, 0, tl)
    hd = heading + rate * in_turn
    # integrate position: straight before, arc during, straight after (closed form)
    before = np.minimum(s, ts)
    after = np.clip(s - ts - tl, 0, None)
    e = start[0] + speed * before * np.sin(heading)
    n = start[1] + speed * before * np.cos(heading)
    if rate != 0.0:
        e = e + speed / rate * (np.cos(heading) - np.cos(hd))
        n = n + speed / rate * (np.sin(hd) - np.sin(heading))
    else:
        e = e + speed * in_turn * np.sin(heading)
        n = n + speed * in_turn * np.cos(heading)
    e = e + speed * after * np.sin(hd)
    n = n + speed * after * np.cos(hd)
    h = height + climb * np.clip(s, 0, 120.0)
    return e, n, h


def make_scenario(seed=0, sites=None, biases=None, n_aircraft=20, duration_s=1800.0,
                  area_m=120e3, max_range_m=250e3, detection_probability=0.95,
                  altitude_sigma_m=10.0, turn_fraction=0.4, noise_seed=None) -> Scenario:
    """Traffic, phases and detections from ``seed``; measurement noise from ``noise_seed``
    (default: the same generator), so that Monte Carlo trials can share one geometry."""
    rng = np.random.default_rng(seed)
    noise = rng if noise_seed is None else np.random.default_rng(noise_seed)
    sites = sites if sites is not None else default_sites()
    biases = biases if biases is not None else default_biases(sites)
    frame = centroid_frame(sites)
    tracks = _path(rng, frame, n_aircraft, duration_s, area_m, turn_fraction)
    cols = {k: [] for k in ("radar", "time_s", "range_m", "azimuth_rad", "altitude_m",
                            "target_address", "truth_id", "true")}
    for ri, site in enumerate(sites):
        geo = site.geometry()
        b = biases[ri]
        phase = rng.uniform(0, site.scan_period_s)
        n_scans = int(duration_s / site.scan_period_s) + 1
        for a, tr in enumerate(tracks):
            t_start, t_len = tr[5], tr[6]
            k = np.arange(n_scans)
            t = T0 + phase + k * site.scan_period_s
            for _ in range(3):   # beam crosses the aircraft: t = phase + (k + az/2pi) T
                ecef = _ecef(frame, tr, t - T0)
                _, az, _ = geo.ecef_to_polar(ecef)
                t = T0 + phase + (k + az / TWO_PI) * site.scan_period_s
            rel = t - T0
            alive = (rel >= t_start) & (rel <= t_start + t_len) & (rel <= duration_s)
            ecef = _ecef(frame, tr, rel)
            r, az, el = geo.ecef_to_polar(ecef)
            seen = alive & (r < max_range_m) & (el > np.radians(0.2)) \
                & (rng.uniform(size=r.size) < detection_probability)
            if not seen.any():
                continue
            r, az, t_true = r[seen], az[seen], t[seen]
            zr, zaz, zt = b.apply(r, az, t_true)
            zr = zr + noise.normal(0, site.range_sigma_m, r.size)
            zaz = np.mod(zaz + noise.normal(0, site.azimuth_sigma_rad, r.size), TWO_PI)
            h = _state(tr, t_true - T0)[2]
            cols["radar"].append(np.full(r.size, ri))
            cols["time_s"].append(zt)
            cols["range_m"].append(zr)
            cols["azimuth_rad"].append(zaz)
            cols["altitude_m"].append(h + noise.normal(0, altitude_sigma_m, r.size)
                                      if site.reports_altitude else np.full(r.size, np.nan))
            cols["target_address"].append(np.full(r.size, 0x100000 + a if site.reports_altitude else 0))
            cols["truth_id"].append(np.full(r.size, a))
            cols["true"].append(frame.ecef_to_enu(ecef[seen]))
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    true = cat.pop("true")
    plots = PlotTable.from_arrays(**cat)
    order = np.argsort(plots.time_s, kind="stable")
    return Scenario(sites, plots.select(order), biases, frame, true[order], altitude_sigma_m)


def _ecef(frame, track, t):
    e, n, h = _state(track, t)
    lat, lon, _ = frame.enu_to_geodetic(np.stack([e, n, np.zeros_like(e)], axis=-1))
    return geodetic_to_ecef(lat, lon, h)
