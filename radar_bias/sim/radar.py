"""Rotating-antenna radar model: when the beam sees each aircraft, what the radar reports.

For radar i with scan period T and beam azimuth phi0 at the scenario start t0, the beam
points at  beam(t) = phi0 + 2 pi (t - t0) / T  (clockwise). An aircraft at true azimuth
az(t) is illuminated when beam(t) - az(t) = 2 pi m for an integer m. With

    f(t) = (phi0 - az_unwrapped(t)) / (2 pi) + (t - t0) / T

the detections are the crossings of f through integers, found on the sampled trajectory
between consecutive samples of one segment (linear interpolation of f, then two Newton
steps on the straight chord between the samples; vectorised over all samples at once). The true position at the crossing time is the linear interpolation of
the ECEF samples.

Coverage: min_range <= slant range <= max_range and min_elevation <= elevation <=
max_elevation, with range, azimuth and elevation in the antenna's ENU frame on WGS-84
(so the earth's curvature gives the radar horizon). Detection is Bernoulli(P_d).

Reported values (docs/design.md section 1), with w ~ N(0, sigma^2):

    z_r  = (1 + g) r + dr + d_r(r, az, t) + w_r
    z_az = az + da + d_az(r, az, t) + w_az            (mod 2 pi)
    z_h  = round((A(h) + w_h) / q) q                   secondary only, else NaN
    t_reported = t + dt

where A(h) is the reported kind of altitude of the true height above the ellipsoid h:
h itself (``altitude.reported: geometric``) or the Mode C/S pressure altitude of h on the
scenario's day (``altitude.reported: pressure``, ``radar_bias.model.atmosphere``), and q
the radar's quantisation step (25 ft Mode S, 100 ft Mode C).

where (dr, g, da, dt) are the constant biases and d_r, d_az the spatially varying field
plus drift (``BiasField``). Primary radars report no altitude and address 0, and may add
clutter: Poisson(clutter_per_scan) false plots per revolution, uniform in ground area of
the coverage annulus, at the beam azimuth.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_bias.model.atmosphere import Atmosphere, quantise_altitude
from radar_bias.model.geodesy import TWO_PI, SiteGeometry, ecef_to_geodetic, wrap_angle
from radar_bias.sim.scenario import BiasFieldConfig, BiasDriftConfig, RadarConfig
from radar_bias.sim.traffic import TrafficSamples


# ---------------------------------------------------------------------------------------
class RadarBiasField:
    """Spatially varying range/azimuth bias of one radar plus a slow drift in time.

    d(r, az, t) = sum_k [a_k cos(k az) + b_k sin(k az)] + sum_j c_j (r / r_ref)^j
                  + rate * (t - t0) + amplitude * sin(2 pi (t - t0) / period + phase)
    """

    def __init__(self, field: BiasFieldConfig | None, drift: BiasDriftConfig | None,
                 start_time_s: float):
        self.field = field
        self.drift = drift
        self.start_time_s = float(start_time_s)

    @staticmethod
    def _series(fourier, poly, r_norm, az):
        out = np.zeros(np.broadcast(r_norm, az).shape)
        for k, (a, b) in enumerate(fourier, start=1):
            out = out + a * np.cos(k * az) + b * np.sin(k * az)
        for j, c in enumerate(poly, start=1):
            out = out + c * r_norm ** j
        return out

    def __call__(self, range_m, azimuth_rad, time_s):
        r = np.asarray(range_m, dtype=float)
        az = np.asarray(azimuth_rad, dtype=float)
        t = np.asarray(time_s, dtype=float)
        shape = np.broadcast(r, az, t).shape
        d_range = np.zeros(shape)
        d_az = np.zeros(shape)
        if self.field is not None:
            f = self.field
            rn = r / f.reference_range_m
            d_range = d_range + self._series(f.range_fourier_m, f.range_poly_m, rn, az)
            d_az = d_az + self._series(f.azimuth_fourier_rad, f.azimuth_poly_rad, rn, az)
        if self.drift is not None:
            d = self.drift
            tau = t - self.start_time_s
            wave = np.sin(TWO_PI * tau / d.period_s + d.phase_rad)
            d_range = d_range + d.range_rate_m_per_s * tau + d.range_amplitude_m * wave
            d_az = d_az + d.azimuth_rate_rad_per_s * tau + d.azimuth_amplitude_rad * wave
        return d_range, d_az


class BiasField:
    """The varying bias part of all radars: ``field(radar_index, range_m, azimuth_rad,
    time_s) -> (d_range_m, d_azimuth_rad)``, evaluated at the TRUE geometry and time."""

    def __init__(self, per_radar: list):
        self.per_radar = per_radar

    @classmethod
    def from_config(cls, radars: list, start_time_s: float) -> "BiasField | None":
        if all(r.bias.field is None and r.bias.drift is None for r in radars):
            return None
        return cls([RadarBiasField(r.bias.field, r.bias.drift, start_time_s) for r in radars])

    def __call__(self, radar_index, range_m, azimuth_rad, time_s):
        return self.per_radar[int(radar_index)](range_m, azimuth_rad, time_s)


# ---------------------------------------------------------------------------------------
@dataclass
class RadarDetections:
    """Output of one radar, arrays of equal length in detection order."""

    time_s: np.ndarray          # reported time
    range_m: np.ndarray         # reported
    azimuth_rad: np.ndarray     # reported
    altitude_m: np.ndarray      # reported (NaN for primary)
    target_address: np.ndarray  # reported (0 for primary)
    truth_id: np.ndarray        # aircraft index, -1 clutter
    true_time_s: np.ndarray     # NaN for clutter
    true_ecef: np.ndarray       # (n, 3), NaN for clutter
    sector: np.ndarray          # global sector counter: floor(S * beam(t_true) / 2 pi)


def beam_turns(radar: RadarConfig, time_s, start_time_s: float):
    """Beam azimuth in turns (revolutions, unbounded) at time t: beam(t) / (2 pi)."""
    return radar.start_azimuth_rad / TWO_PI + (np.asarray(time_s) - start_time_s) / radar.scan_period_s


def beam_crossings(radar: RadarConfig, geometry: SiteGeometry, traffic: TrafficSamples,
                   start_time_s: float):
    """All times the beam crosses each sampled aircraft (no coverage test yet).

    Returns (sample index k of the interval start, interpolation weight alpha in [0, 1),
    crossing time). The position is (1 - alpha) x_k + alpha x_{k+1}.
    """
    n = len(traffic)
    if n < 2:
        return np.zeros(0, int), np.zeros(0), np.zeros(0)
    enu = geometry.frame.ecef_to_enu(traffic.ecef)
    az = np.mod(np.arctan2(enu[:, 0], enu[:, 1]), TWO_PI)   # the azimuth only (enu_to_polar's)
    del enu
    # unwrap azimuth within each segment
    step = np.r_[0.0, wrap_angle(np.diff(az))]
    starts = traffic.segment_starts()
    step[starts == np.arange(n)] = 0.0
    csum = np.cumsum(step)
    az_unwrapped = az[starts] + csum - csum[starts]
    f = (radar.start_azimuth_rad - az_unwrapped) / TWO_PI + (traffic.time_s - start_time_s) / radar.scan_period_s
    same = traffic.segment[1:] == traffic.segment[:-1]
    f0, f1 = f[:-1], f[1:]
    fl0 = np.floor(f0)
    count = np.where(same, np.floor(f1) - fl0, 0).astype(np.int64)
    # f decreasing only if the aircraft outruns the beam in azimuth (inside ~1 km): skip
    count = np.maximum(count, 0)
    k = np.repeat(np.arange(n - 1), count)
    first = np.cumsum(count) - count
    m = np.repeat(fl0, count) + 1 + (np.arange(len(k)) - np.repeat(first, count))
    alpha = (m - f0[k]) / (f1[k] - f0[k])
    # f is linear in t but az(t) along the straight chord is not: refine alpha by Newton
    # steps on g(alpha) = f(alpha) - m with the chord's slope (matters close to the radar)
    t_k, span = traffic.time_s[k], traffic.time_s[k + 1] - traffic.time_s[k]
    x0, dx = traffic.ecef[k], traffic.ecef[k + 1] - traffic.ecef[k]
    slope = f1[k] - f0[k]
    for _ in range(2):
        _, az_a, _ = geometry.ecef_to_polar(x0 + alpha[:, None] * dx)
        t_a = t_k + alpha * span
        beam_minus_az = radar.start_azimuth_rad + TWO_PI * (t_a - start_time_s) / radar.scan_period_s - az_a
        g = wrap_angle(beam_minus_az - TWO_PI * m) / TWO_PI
        alpha = np.clip(alpha - g / slope, 0.0, 1.0)
    t = t_k + alpha * span
    return k, alpha, t


def simulate_radar(radar: RadarConfig, radar_index: int, traffic: TrafficSamples,
                   start_time_s: float, end_time_s: float, sectors_per_scan: int,
                   rng: np.random.Generator, bias_field: BiasField | None = None,
                   atmosphere: Atmosphere | None = None) -> RadarDetections:
    """Detections of one radar over [start, end) (true time), biases and noise applied.

    ``atmosphere``: None, the radar reports the height above the ellipsoid; else the
    pressure altitude of that height on this day."""
    geometry = SiteGeometry(radar.latitude_deg, radar.longitude_deg, radar.height_m)
    k, alpha, t_true = beam_crossings(radar, geometry, traffic, start_time_s)
    pos = traffic.ecef[k] + alpha[:, None] * (traffic.ecef[k + 1] - traffic.ecef[k])
    rng_true, az_true, el_true = geometry.ecef_to_polar(pos)
    covered = ((t_true >= start_time_s) & (t_true < end_time_s)
               & (rng_true >= radar.min_range_m) & (rng_true <= radar.max_range_m)
               & (el_true >= radar.min_elevation_rad) & (el_true <= radar.max_elevation_rad))
    detected = covered & (rng.random(len(t_true)) < radar.detection_probability)
    k, pos, t_true = k[detected], pos[detected], t_true[detected]
    rng_true, az_true = rng_true[detected], az_true[detected]
    n = len(k)

    bias = radar.bias
    d_range = d_az = 0.0
    if bias_field is not None:
        d_range, d_az = bias_field(radar_index, rng_true, az_true, t_true)
    if bias.steps:      # steps of the biases during the scenario (BiasConfig.steps)
        s_dr, s_g, s_da, s_dt = bias.step_offsets(t_true - start_time_s)
        d_range = d_range + s_dr + s_g * rng_true
        d_az = d_az + s_da
        t_true_reported = t_true + s_dt
    else:
        t_true_reported = t_true
    z_r = ((1.0 + bias.range_gain) * rng_true + bias.range_offset_m + d_range
           + rng.normal(0.0, radar.range_sigma_m, n))
    z_az = np.mod(az_true + bias.azimuth_offset_rad + d_az
                  + rng.normal(0.0, radar.azimuth_sigma_rad, n), TWO_PI)
    aircraft = traffic.aircraft[k].astype(np.int32)
    if radar.reports_altitude:
        _, _, h_true = ecef_to_geodetic(pos)
        a_true = h_true if atmosphere is None else atmosphere.pressure_altitude_m(h_true)
        a_noisy = a_true + (rng.normal(0.0, radar.altitude_sigma_m, n) if radar.altitude_sigma_m > 0 else 0.0)
        z_h = quantise_altitude(a_noisy, radar.altitude_quantum_m)
        address = traffic.address[aircraft].astype(np.uint32)
    else:
        z_h = np.full(n, np.nan)
        address = np.zeros(n, dtype=np.uint32)

    det = RadarDetections(time_s=t_true_reported + bias.time_offset_s, range_m=z_r, azimuth_rad=z_az,
                          altitude_m=z_h, target_address=address, truth_id=aircraft,
                          true_time_s=t_true, true_ecef=pos,
                          sector=np.floor(beam_turns(radar, t_true, start_time_s)
                                          * sectors_per_scan).astype(np.int64))
    if radar.clutter_per_scan > 0 and not radar.reports_altitude:
        det = _concat(det, _clutter(radar, start_time_s, end_time_s, sectors_per_scan, rng))
    order = np.argsort(det.time_s, kind="stable")
    return RadarDetections(**{name: getattr(det, name)[order] for name in det.__dataclass_fields__})


def _clutter(radar, start_time_s, end_time_s, sectors_per_scan, rng) -> RadarDetections:
    """False plots: Poisson(clutter_per_scan * scans) at uniform times (the beam azimuth
    then), ground-area-uniform range in the coverage annulus."""
    scans = (end_time_s - start_time_s) / radar.scan_period_s
    n = rng.poisson(radar.clutter_per_scan * scans)
    t = np.sort(rng.uniform(start_time_s, end_time_s, n))
    turns = beam_turns(radar, t, start_time_s)
    az = np.mod(TWO_PI * turns + rng.normal(0.0, radar.azimuth_sigma_rad, n), TWO_PI)
    r = np.sqrt(rng.uniform(radar.min_range_m ** 2, radar.max_range_m ** 2, n))
    return RadarDetections(time_s=t + radar.bias.time_offset_s, range_m=r, azimuth_rad=az,
                           altitude_m=np.full(n, np.nan), target_address=np.zeros(n, np.uint32),
                           truth_id=np.full(n, -1, np.int32), true_time_s=np.full(n, np.nan),
                           true_ecef=np.full((n, 3), np.nan),
                           sector=np.floor(turns * sectors_per_scan).astype(np.int64))


def _concat(a: RadarDetections, b: RadarDetections) -> RadarDetections:
    return RadarDetections(**{name: np.concatenate([getattr(a, name), getattr(b, name)])
                              for name in a.__dataclass_fields__})
