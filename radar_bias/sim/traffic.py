"""Aircraft trajectories: the container shared by synthetic and recorded traffic, and the
synthetic traffic generator.

``TrafficSamples`` is a struct of arrays of sampled true positions: each aircraft has one
or more *segments* (continuous pieces; recorded traffic is split at long gaps), and
positions between two consecutive samples of the same segment are linear in ECEF. The
simulator never interpolates across segments.

Synthetic traffic (``synthetic_traffic``): airways at random headings crossing a disc
around the scenario centre, plus direct routes between random boundary points; legs are
flown with coordinated turns (turn rate omega = g tan(bank) / v, fly-by waypoints with
lead distance R tan(delta/2), R = v / omega) and climbs/descents at a fixed vertical rate.
Airports (``SyntheticTrafficConfig.airports``) add departures and arrivals: a departure
takes off along the runway heading from the runway's height, turns out to a random
direction and climbs on the gradient ``climb_gradient`` (height = elevation + gradient x
distance flown, capped at its cruise level, vertical rate limited) until it leaves the
disc; an arrival enters at the boundary at its cruise level, flies to an initial fix
20 km before a final-approach fix 15 km out on the extended centreline and descends on
``descent_gradient`` (height = elevation + gradient x remaining route distance) to the
runway, where it ends. Speeds scale from the low-level to the cruise speed with the
height above the airport. All aircraft are integrated together, one vectorised step per
time step.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from radar_bias.model.geodesy import LocalFrame, ecef_to_geodetic, geodetic_to_ecef, wrap_angle

G0 = 9.80665


@dataclass
class TrafficSamples:
    """Sampled true trajectories (struct of arrays, grouped by segment, time ascending).

    aircraft: (n,) aircraft index per sample; segment: (n,) segment index per sample
    (segments are contiguous runs); time_s: (n,) UNIX seconds; ecef: (n, 3) metres;
    height_m: (n,) height above the ellipsoid; address: (n_aircraft,) 24-bit Mode S
    address; callsign: list of n_aircraft strings.
    """

    aircraft: np.ndarray
    segment: np.ndarray
    time_s: np.ndarray
    ecef: np.ndarray
    height_m: np.ndarray
    address: np.ndarray
    callsign: list

    def __post_init__(self):
        n = len(self.time_s)
        for f in ("aircraft", "segment", "height_m"):
            if len(getattr(self, f)) != n:
                raise ValueError(f"TrafficSamples.{f} has wrong length")
        if self.ecef.shape != (n, 3):
            raise ValueError("TrafficSamples.ecef must be (n, 3)")
        if n > 1:
            same = self.segment[1:] == self.segment[:-1]
            if np.any(np.diff(self.time_s)[same] <= 0):
                raise ValueError("TrafficSamples: times must increase within a segment")
            starts = np.r_[True, ~same]
            if len(np.unique(self.segment)) != np.count_nonzero(starts):
                raise ValueError("TrafficSamples: segments must be contiguous")

    @property
    def n_aircraft(self) -> int:
        return len(self.address)

    def __len__(self) -> int:
        return len(self.time_s)

    def segment_starts(self) -> np.ndarray:
        """Index of the first sample of each sample's segment, shape (n,)."""
        n = len(self)
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        start = np.r_[True, self.segment[1:] != self.segment[:-1]]
        return np.maximum.accumulate(np.where(start, np.arange(n), 0))

    def select_samples(self, mask) -> "TrafficSamples":
        return TrafficSamples(self.aircraft[mask], self.segment[mask], self.time_s[mask],
                              self.ecef[mask], self.height_m[mask], self.address, self.callsign)

    @classmethod
    def from_geodetic(cls, aircraft, segment, time_s, lat_rad, lon_rad, height_m, address,
                      callsign=None) -> "TrafficSamples":
        ecef = geodetic_to_ecef(lat_rad, lon_rad, height_m).reshape(-1, 3)
        address = np.asarray(address, dtype=np.uint32)
        if callsign is None:
            callsign = [""] * len(address)
        return cls(np.asarray(aircraft, np.int32), np.asarray(segment, np.int64),
                   np.asarray(time_s, float), ecef, np.asarray(height_m, float), address,
                   list(callsign))


def random_addresses(n: int, rng: np.random.Generator) -> np.ndarray:
    """n distinct non-zero 24-bit Mode S addresses."""
    out = np.zeros(0, dtype=np.uint32)
    while len(out) < n:
        cand = rng.integers(1, 1 << 24, size=2 * n + 8, dtype=np.uint32)
        out = np.unique(np.r_[out, cand])
    return rng.permutation(out)[:n]


# ---------------------------------------------------------------------------------------
def _airways(cfg, rng):
    """Airway lines as (unit direction u, perpendicular offset point p, half-length)."""
    heading = rng.uniform(0.0, np.pi, cfg.n_airways)
    u = np.stack([np.sin(heading), np.cos(heading)], axis=-1)
    perp = np.stack([u[:, 1], -u[:, 0]], axis=-1)
    offset = rng.uniform(-0.6, 0.6, cfg.n_airways) * cfg.radius_m
    p = perp * offset[:, None]
    half = np.sqrt(cfg.radius_m ** 2 - offset ** 2)
    return u, p, half


def _line_intersection(p1, u1, p2, u2):
    """Parameters (s1, s2) with p1 + s1 u1 = p2 + s2 u2, or None if parallel."""
    mat = np.array([u1, -u2]).T
    if abs(np.linalg.det(mat)) < 1e-6:
        return None
    return np.linalg.solve(mat, p2 - p1)


def _routes(cfg, rng, n):
    """Waypoint lists (local ENU east/north, metres) for n aircraft."""
    R = cfg.radius_m
    u, p, half = _airways(cfg, rng) if cfg.n_airways > 0 else (None, None, None)
    routes = []
    for _ in range(n):
        if u is not None and rng.random() < cfg.airway_fraction:
            j = rng.integers(cfg.n_airways)
            sign = rng.choice([-1.0, 1.0])
            d = sign * u[j]
            entry = p[j] - d * half[j]
            route = [entry]
            k = rng.integers(cfg.n_airways)
            s = _line_intersection(p[j], d, p[k], u[k]) if k != j else None
            if s is not None and rng.random() < 0.5:
                # turn onto airway k at the crossing, keeping the turn below 120 deg
                cross = p[j] + s[0] * d
                s_along = s[0] + half[j]  # distance from the entry point
                if np.hypot(*cross) < 0.9 * R and s_along > 0.1 * R:
                    dk = u[k] if np.dot(u[k], d) >= -0.5 else -u[k]
                    if np.dot(dk, d) < -0.5:
                        dk = -dk
                    route.append(cross)
                    s_exit = np.roots([1.0, 2 * np.dot(cross, dk), np.dot(cross, cross) - R * R])
                    route.append(cross + dk * np.max(s_exit.real))
                    routes.append(np.array(route))
                    continue
            route.append(p[j] + d * half[j])
        else:
            a_in = rng.uniform(0, 2 * np.pi)
            a_out = a_in + np.pi + rng.normal(0.0, np.radians(50.0))
            entry = R * np.array([np.sin(a_in), np.cos(a_in)])
            exit_ = R * np.array([np.sin(a_out), np.cos(a_out)])
            mid = 0.5 * (entry + exit_) + rng.normal(0.0, 0.2 * R, 2)
            route = [entry, mid, exit_]
        routes.append(np.array(route))
    return routes


def _ray_to_circle(point, direction, radius):
    """Where the ray point + s direction (s >= 0, point inside) leaves the circle."""
    b = float(np.dot(point, direction))
    c = float(np.dot(point, point)) - radius * radius
    return point + direction * (-b + np.sqrt(max(b * b - c, 0.0)))


def _unit(angle):
    return np.array([np.sin(angle), np.cos(angle)])


def _airport_routes(cfg, frame: LocalFrame, rng):
    """Departure and arrival waypoint lists of every airport, their kind (1 departure,
    2 arrival) and the airport's height above the ellipsoid."""
    R = cfg.radius_m
    routes, kind, elevation = [], [], []
    for ap in cfg.airports:
        e, n, _ = frame.geodetic_to_enu(np.radians(ap.latitude_deg), np.radians(ap.longitude_deg), 0.0)
        pos = np.array([float(e), float(n)])
        if np.hypot(*pos) > R - 60_000.0:
            raise ValueError(f"airport {ap.name}: {np.hypot(*pos) / 1e3:.0f} km from the centre, "
                             f"needs to be 60 km inside the traffic disc ({R / 1e3:.0f} km)")
        runway = _unit(ap.runway_heading_rad)
        for _ in range(ap.departures):
            out = rng.uniform(0.0, 2 * np.pi)
            p1 = pos + 8_000.0 * runway
            exit1 = _ray_to_circle(p1, _unit(out), R)
            p2 = p1 + _unit(out) * min(rng.uniform(30e3, 50e3), 0.5 * np.hypot(*(exit1 - p1)))
            routes.append(np.array([pos, p1, p2,
                                    _ray_to_circle(p2, _unit(out + rng.normal(0.0, np.radians(20.0))), R)]))
            kind.append(1)
            elevation.append(ap.elevation_m)
        for _ in range(ap.arrivals):
            faf = pos - 15_000.0 * runway
            back = ap.runway_heading_rad + np.pi + rng.uniform(-np.radians(60.0), np.radians(60.0))
            iaf = faf + 20_000.0 * _unit(back)
            entry = _ray_to_circle(iaf, _unit(back + rng.normal(0.0, np.radians(40.0))), R)
            routes.append(np.array([entry, iaf, faf, pos]))
            kind.append(2)
            elevation.append(ap.elevation_m)
    return routes, np.array(kind, dtype=int), np.array(elevation, dtype=float)


def synthetic_traffic(cfg, frame: LocalFrame, start_time_s: float, duration_s: float,
                      rng: np.random.Generator, margin_s: float = 30.0) -> TrafficSamples:
    """Generate synthetic trajectories sampled every ``cfg.step_s`` seconds.

    Aircraft enter at the disc boundary at times spread so that the traffic density is
    roughly stationary over [start, start + duration]; samples are kept from
    start - margin to start + duration + margin. Aircraft 0..n_aircraft-1 are the en-route
    traffic, then each airport's departures and arrivals (module docstring).
    """
    n = int(cfg.n_aircraft)
    dt = float(cfg.step_s)
    routes = _routes(cfg, rng, n)
    flight = np.zeros(n, dtype=int)          # 0 en route, 1 departure, 2 arrival
    elevation = np.zeros(n)                  # airport height (0 en route: speeds as before)
    airports = getattr(cfg, "airports", None) or []
    if airports:
        a_routes, a_kind, a_elev = _airport_routes(cfg, frame, rng)
        routes = routes + a_routes
        flight = np.r_[flight, a_kind]
        elevation = np.r_[elevation, a_elev]
        n = len(routes)
    if n == 0:
        empty = np.zeros(0)
        return TrafficSamples(np.zeros(0, np.int32), np.zeros(0, np.int64), empty,
                              np.zeros((0, 3)), empty, np.zeros(0, np.uint32), [])
    n_wp = max(len(r) for r in routes)
    wps = np.full((n, n_wp, 2), np.nan)
    n_legs = np.array([len(r) for r in routes])
    for i, r in enumerate(routes):
        wps[i, :len(r)] = r

    # speeds: cruise speed per aircraft, slower at low level (scaled linearly with height)
    v_cruise = rng.uniform(max(cfg.speed_min_m_s, 0.75 * cfg.speed_max_m_s), cfg.speed_max_m_s, n)
    v_low = rng.uniform(cfg.speed_min_m_s, np.minimum(v_cruise, max(cfg.speed_min_m_s, 160.0)))
    levels = np.asarray(cfg.cruise_levels_m, dtype=float)
    cruise = rng.choice(levels, n)
    route_len = np.array([np.sum(np.hypot(*np.diff(r, axis=0).T)) for r in routes])
    t_cross = route_len / v_cruise

    # entry times: uniform so that aircraft already en route at the start exist
    t_end = start_time_s + duration_s
    entry = rng.uniform(start_time_s - 0.7 * np.median(t_cross), t_end - 0.05 * duration_s, n)

    # vertical profile: from h_a to h_b starting at t_change
    kind = rng.random(n)
    climb = kind < cfg.climb_fraction / 2
    descend = (kind >= cfg.climb_fraction / 2) & (kind < cfg.climb_fraction)
    level_change = (~climb & ~descend) & (rng.random(n) < 0.3)
    h_a = cruise.copy()
    h_b = cruise.copy()
    h_a[climb] = cfg.low_level_m
    h_b[descend] = cfg.low_level_m
    idx = np.searchsorted(levels, cruise)
    h_b[level_change] = levels[np.clip(idx[level_change] + rng.choice([-1, 1], np.count_nonzero(level_change)),
                                       0, len(levels) - 1)]
    t_change = entry + rng.uniform(0.2, 0.7, n) * t_cross
    t_change[climb] = entry[climb] + rng.uniform(0.0, 60.0, np.count_nonzero(climb))
    departure, arrival = flight == 1, flight == 2
    if airports:
        h_a[departure] = elevation[departure]
        h_b[departure] = cruise[departure]
        cruise = np.maximum(cruise, elevation + 1_000.0)
        # an arrival entering closer than its top of descent enters on the descent path
        h_a[arrival] = h_b[arrival] = np.minimum(cruise, elevation + cfg.descent_gradient * route_len)[arrival]

    t_grid0 = np.floor(np.min(entry) / dt) * dt
    n_steps = int(np.ceil((t_end + margin_s - t_grid0) / dt)) + 1
    k_entry = np.ceil((entry - t_grid0) / dt).astype(int)

    pos = wps[:, 0].copy()
    first_leg = wps[:, 1] - wps[:, 0]
    heading = np.arctan2(first_leg[:, 0], first_leg[:, 1])
    h = h_a.copy()
    target_wp = np.ones(n, dtype=int)
    active = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    omega_factor = G0 * np.tan(cfg.bank_angle_rad)

    # lead distance of each waypoint (fly-by): R tan(delta / 2) with delta the leg change
    legs = np.diff(wps, axis=1)
    leg_heading = np.arctan2(legs[..., 0], legs[..., 1])
    delta = np.abs(wrap_angle(np.diff(leg_heading, axis=1)))  # at waypoints 1..n_wp-2
    delta = np.nan_to_num(delta, nan=0.0)
    # route distance from each waypoint to the last (arrivals descend on it)
    leg_len = np.nan_to_num(np.hypot(legs[..., 0], legs[..., 1]), nan=0.0)
    rest = np.concatenate([np.cumsum(leg_len[:, ::-1], axis=1)[:, ::-1], np.zeros((n, 1))], axis=1)
    flown = np.zeros(n)
    prev_dist = np.full(n, np.inf)
    # vertical rate of departures and arrivals: their gradient at cruise speed, with room to
    # catch up where a fly-by corner shortens the remaining route, at most 20 m/s (4,000 ft/min)
    airport_rate = np.clip(1.25 * max(cfg.climb_gradient, cfg.descent_gradient) * v_cruise,
                           cfg.vertical_rate_m_s, max(cfg.vertical_rate_m_s, 20.0))

    # the samples kept (scenario window plus margin), step by step: only the active aircraft
    # (a dense steps x aircraft history would be mostly empty)
    times = t_grid0 + dt * np.arange(n_steps)
    keep_t = (times >= start_time_s - margin_s) & (times <= t_end + margin_s)
    h_ac, h_k, h_e, h_n, h_h = [], [], [], [], []
    rows = np.arange(n)
    for k in range(n_steps):
        t = t_grid0 + k * dt
        active |= (k == k_entry) & ~done
        v = v_low + (v_cruise - v_low) * np.clip((h - elevation) / (cruise - elevation), 0.0, 1.0)
        # steer toward the current waypoint with the coordinated-turn rate limit
        tgt = wps[rows, np.minimum(target_wp, n_wp - 1)]
        to_tgt = tgt - pos
        want = np.arctan2(to_tgt[:, 0], to_tgt[:, 1])
        omega = omega_factor / v
        turn = np.clip(wrap_angle(want - heading), -omega * dt, omega * dt)
        mid_heading = heading + 0.5 * turn
        step = np.where(active, v * dt, 0.0)
        pos = pos + step[:, None] * np.stack([np.sin(mid_heading), np.cos(mid_heading)], axis=-1)
        heading = np.where(active, heading + turn, heading)
        h_target = np.where(t < t_change, h_a, h_b)
        rate = cfg.vertical_rate_m_s
        if airports:
            flown += step
            remaining = np.hypot(*(tgt - pos).T) + rest[rows, np.minimum(target_wp, n_wp - 1)]
            profile = np.where(departure, elevation + cfg.climb_gradient * flown,
                               elevation + cfg.descent_gradient * remaining)
            h_target = np.where(flight > 0, np.minimum(cruise, profile), h_target)
            rate = np.where(flight > 0, airport_rate, rate)
        h = np.where(active, h + np.clip(h_target - h, -rate * dt, rate * dt), h)
        if keep_t[k]:
            act = np.flatnonzero(active)
            h_ac.append(act.astype(np.int32))
            h_k.append(np.full(act.size, k, np.int64))
            h_e.append(pos[act, 0])
            h_n.append(pos[act, 1])
            h_h.append(h[act])
        # waypoint switching (fly-by lead), and leaving at the last waypoint
        dist = np.hypot(*(tgt - pos).T)
        last = target_wp >= n_legs - 1
        wp_inner = np.clip(target_wp - 1, 0, max(n_wp - 3, 0))
        lead = np.where(last, 0.0, (v / omega) * np.tan(0.5 * delta[rows, wp_inner])
                        if delta.shape[1] else 0.0)
        lead = np.minimum(lead, 40_000.0)  # very sharp route corners: start turning early, not absurdly early
        reached = active & (dist < np.maximum(lead, 1.5 * v * dt))
        finished = reached & last
        if airports:   # an arrival that overshot the runway point ends there, not in an orbit
            finished |= active & last & arrival & (dist < 5_000.0) & (dist > prev_dist)
            prev_dist = np.where(last, dist, np.inf)
        target_wp = np.where(reached & ~last, target_wp + 1, target_wp)
        done |= finished
        active &= ~finished
        if done.all():
            break

    # flatten aircraft-major (then time), as the samples of each aircraft must be
    cat = (lambda parts, dtype: np.concatenate(parts) if parts else np.zeros(0, dtype))
    ac, kk = cat(h_ac, np.int32), cat(h_k, np.int64)
    order = np.lexsort((kk, ac))
    ac, kk = ac[order], kk[order]
    east, north, height = cat(h_e, float)[order], cat(h_n, float)[order], cat(h_h, float)[order]
    del h_ac, h_k, h_e, h_n, h_h
    lat, lon = np.empty(len(east)), np.empty(len(east))
    for a in range(0, len(east), 500_000):       # in pieces: bounded temporaries
        sl = slice(a, a + 500_000)
        lat[sl], lon[sl], _ = frame.enu_to_geodetic(np.stack([east[sl], north[sl], np.zeros_like(east[sl])],
                                                             axis=-1))
    return TrafficSamples.from_geodetic(ac, ac.astype(np.int64), times[kk], lat, lon, height,
                                        random_addresses(n, rng),
                                        [f"SIM{i:04d}" for i in range(n)])
