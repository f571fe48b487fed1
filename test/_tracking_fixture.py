"""Helpers shared by test_association/test_tracking/test_crossradar (not a test module)."""
from __future__ import annotations

import copy
from functools import lru_cache

import numpy as np

from radar_bias.model.geodesy import LocalFrame
from radar_bias.model.types import PlotTable, RadarSite
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate

SMALL = "config/scenarios/small.yaml"


@lru_cache(maxsize=4)
def small_sim(seed: int, azimuth_offset_deg_radar0: float | None = None):
    cfg = load_scenario(SMALL)
    if azimuth_offset_deg_radar0 is not None:
        cfg = copy.deepcopy(cfg)
        cfg.radars[0].bias.azimuth_offset_rad = float(np.radians(azimuth_offset_deg_radar0))
    return simulate(cfg, seed=seed)


def stripped(plots: PlotTable) -> PlotTable:
    return plots.with_columns(target_address=np.zeros(len(plots), np.uint32))


def chain_order(plots: PlotTable) -> np.ndarray:
    """The row order of TrackingChain.result() (radar, then time)."""
    return np.lexsort((plots.time_s, plots.radar))


def primary_site(lat=47.0, lon=2.5, scan=5.0, rsig=40.0, asig_deg=0.06) -> RadarSite:
    return RadarSite("P", lat, lon, 100.0, rsig, float(np.radians(asig_deg)), scan, False)


def plots_from_paths(site: RadarSite, paths, t_end, rng, with_altitude=False):
    """A rotating primary radar observing aircraft paths.

    ``paths``: list of functions t -> ENU position (n, 3) in the site's own frame. A plot's
    time is when the beam (azimuth 2 pi t / T) crosses the aircraft, solved by fixed point.
    """
    geo = site.geometry()
    scan = site.scan_period_s
    out = []
    for label, path in enumerate(paths):
        k = np.arange(0, int(t_end / scan))
        t = k * scan
        for _ in range(4):
            az = np.mod(np.arctan2(path(t)[:, 0], path(t)[:, 1]), 2 * np.pi)
            t = (k + az / (2 * np.pi)) * scan
        ecef = geo.frame.enu_to_ecef(path(t))
        r, az, _ = geo.ecef_to_polar(ecef)
        n = len(t)
        r = r + rng.normal(0, site.range_sigma_m, n)
        az = np.mod(az + rng.normal(0, site.azimuth_sigma_rad, n), 2 * np.pi)
        alt = geo.frame.enu_to_geodetic(path(t))[2] if with_altitude else np.full(n, np.nan)
        out.append(PlotTable.from_arrays(0, t, r, az, alt, truth_id=np.full(n, label, np.int32)))
    return PlotTable.concat(out).sorted_by_time()


def straight(p0, v):
    p0, v = np.asarray(p0, float), np.asarray(v, float)
    return lambda t: p0 + np.asarray(t, float)[:, None] * v


def turning(p0, speed, heading0, turn_rate, t_turn0, t_turn1, height):
    """Straight, then a constant-rate turn between t_turn0 and t_turn1, then straight."""
    def path(t):
        t = np.asarray(t, float)
        h0 = heading0
        # heading (clockwise from north) as a function of time
        tt = np.clip(t, t_turn0, t_turn1) - t_turn0
        heading = h0 + turn_rate * tt
        # integrate: before the turn
        pre = np.minimum(t, t_turn0)
        e = p0[0] + speed * np.sin(h0) * pre
        n = p0[1] + speed * np.cos(h0) * pre
        # turn arc
        rad = speed / turn_rate
        e = e + rad * (np.cos(h0) - np.cos(heading))
        n = n + rad * (np.sin(heading) - np.sin(h0))
        post = np.maximum(t - t_turn1, 0.0)
        h1 = h0 + turn_rate * (t_turn1 - t_turn0)
        e = e + speed * np.sin(h1) * post
        n = n + speed * np.cos(h1) * post
        return np.stack([e, n, np.full_like(t, height)], axis=-1)
    return path
