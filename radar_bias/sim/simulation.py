"""Scenario simulation: traffic + radars + biases -> plots with their truth.

``simulate(config, seed)`` builds the traffic (synthetic or ADS-B), runs every radar
(radar_bias.sim.radar) and returns a ``SimulatedScenario``: the reported plots of
all radars (per radar in time order), the true time and ECEF position of every plot, the
constant true biases, and the varying bias part as a callable.

Altitude: the truth (``true_ecef``, the bag's truth topics) is always the geometric
position (height above the WGS-84 ellipsoid); what secondary radars report is set by the
scenario's ``altitude`` block (``ScenarioConfig.altitude``: geometric height, or pressure
altitude on the day; ``SimulatedScenario.atmosphere`` is that day, None for geometric).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from radar_bias.model.atmosphere import Atmosphere
from radar_bias.model.geodesy import LocalFrame
from radar_bias.model.types import PlotTable, RadarBias, RadarSite
from radar_bias.sim.radar import BiasField, simulate_radar
from radar_bias.sim.scenario import RadarConfig, ScenarioConfig
from radar_bias.sim.traffic import TrafficSamples, synthetic_traffic


@dataclass
class SimulatedScenario:
    """A simulated scenario. Arrays of ``plots``, ``true_time_s``, ``true_ecef`` and
    ``sector_index`` are parallel (one row per plot)."""

    sites: list                      # RadarSite, one per radar
    true_biases: list                # RadarBias: constant part, same order as sites
    plots: PlotTable                 # reported values; truth_id = aircraft index, -1 clutter
    true_time_s: np.ndarray          # NaN for clutter
    true_ecef: np.ndarray            # (n, 3), NaN for clutter
    frame: LocalFrame                # ENU at the scenario centre
    bias_field: BiasField | None     # varying part, None when the biases are constant
    sector_index: np.ndarray         # per plot: global antenna-sector counter of its radar
    sectors_per_scan: int
    start_time_s: float
    end_time_s: float
    aircraft_address: np.ndarray     # (n_aircraft,) true Mode S address
    config: ScenarioConfig | None = None
    atmosphere: Atmosphere | None = None   # the day when radars report pressure altitude
    traffic: TrafficSamples | None = field(default=None, repr=False)

    def sector_slices(self, radar_index: int):
        """Yield (start, stop) row ranges of ``plots`` holding one sector of one radar."""
        rows = np.flatnonzero(self.plots.radar == radar_index)
        if len(rows) == 0:
            return
        sec = self.sector_index[rows]
        cut = np.flatnonzero(np.diff(sec)) + 1
        bounds = np.r_[0, cut, len(rows)]
        for a, b in zip(bounds[:-1], bounds[1:]):
            yield int(rows[a]), int(rows[b - 1]) + 1


def site_of(radar: RadarConfig) -> RadarSite:
    return RadarSite(radar_id=radar.radar_id, latitude_deg=radar.latitude_deg,
                     longitude_deg=radar.longitude_deg, height_m=radar.height_m,
                     range_sigma_m=radar.range_sigma_m, azimuth_sigma_rad=radar.azimuth_sigma_rad,
                     scan_period_s=radar.scan_period_s, reports_altitude=radar.reports_altitude)


def build_traffic(config: ScenarioConfig, frame: LocalFrame, rng: np.random.Generator):
    """Traffic of the scenario and its (start, end) time; fills start/duration for ADS-B."""
    if config.traffic.synthetic is not None:
        start = float(config.start_time_s)
        end = start + float(config.duration_s)
        return synthetic_traffic(config.traffic.synthetic, frame, start, end - start, rng), start, end
    from radar_bias.sim.adsb import load_adsb, resample  # only needed for recorded traffic
    a = config.traffic.adsb
    atmosphere = config.altitude.atmosphere if a.recorded_altitude == "pressure" else None
    traffic = load_adsb(config.resolve(a.path), max_gap_s=a.max_gap_s,
                        min_segment_s=a.min_segment_s, max_altitude_jump_m=a.max_altitude_jump_m,
                        atmosphere=atmosphere, altitude_smoothing_s=a.altitude_smoothing_s)
    if a.step_s > 0:
        traffic = resample(traffic, a.step_s)
    start = float(traffic.time_s.min()) if config.start_time_s is None else float(config.start_time_s)
    end = float(traffic.time_s.max()) if config.duration_s is None else start + float(config.duration_s)
    return traffic, start, end


def simulate(config: ScenarioConfig, seed: int | None = None) -> SimulatedScenario:
    """Simulate a scenario. ``seed`` overrides ``config.seed``; same seed, same output."""
    rng = np.random.default_rng(config.seed if seed is None else seed)
    # independent streams: traffic and each radar, so adding a radar leaves the others alone
    traffic_rng, *radar_rngs = [np.random.default_rng(s) for s in
                                rng.bit_generator.seed_seq.spawn(1 + len(config.radars))]
    lat0, lon0 = config.centre
    frame = LocalFrame.from_degrees(lat0, lon0, 0.0)
    traffic, start, end = build_traffic(config, frame, traffic_rng)
    bias_field = BiasField.from_config(config.radars, start)
    atmosphere = config.altitude.atmosphere if config.altitude.reported == "pressure" else None

    tables, true_t, true_x, sectors, biases = [], [], [], [], []
    for i, (radar, radar_rng) in enumerate(zip(config.radars, radar_rngs)):
        det = simulate_radar(radar, i, traffic, start, end, config.sectors_per_scan,
                             radar_rng, bias_field, atmosphere)
        n = len(det.time_s)
        tables.append(PlotTable.from_arrays(
            radar=i, time_s=det.time_s, range_m=det.range_m, azimuth_rad=det.azimuth_rad,
            altitude_m=det.altitude_m, target_address=det.target_address,
            track_number=np.zeros(n, np.uint32), truth_id=det.truth_id))
        true_t.append(det.true_time_s)
        true_x.append(det.true_ecef)
        sectors.append(det.sector)
        b = radar.bias
        biases.append(RadarBias(radar.radar_id, range_offset_m=b.range_offset_m,
                                range_gain=b.range_gain, azimuth_offset_rad=b.azimuth_offset_rad,
                                time_offset_s=b.time_offset_s, valid=True, plots_used=n))
    return SimulatedScenario(
        sites=[site_of(r) for r in config.radars], true_biases=biases,
        plots=PlotTable.concat(tables) if tables else PlotTable.empty(),
        true_time_s=np.concatenate(true_t), true_ecef=np.concatenate(true_x).reshape(-1, 3),
        frame=frame, bias_field=bias_field, sector_index=np.concatenate(sectors),
        sectors_per_scan=config.sectors_per_scan, start_time_s=start, end_time_s=end,
        aircraft_address=traffic.address, config=config, atmosphere=atmosphere, traffic=traffic)
