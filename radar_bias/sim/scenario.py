"""Scenario configuration: YAML file -> typed dataclasses.

A scenario is: a time window, a local frame centre, the traffic (synthetic or recorded
ADS-B), and the radars with their biases. Every quantity is stored in SI units and
radians. In the YAML file a key ``<name>_deg`` (or ``<name>_deg_per_s``) is accepted wherever
the dataclass has a field ``<name>_rad`` (``<name>_rad_per_s``) and is converted (so files stay readable: ``azimuth_sigma_deg:
0.06``); likewise ``<name>_ft`` for a field ``<name>_m`` (``altitude_quantum_ft: 100``).
Unknown keys raise ``ValueError`` naming the key and the place in the file.

Layout of a scenario file (see config/scenarios/default.yaml)::

    name: default
    start_time_s: 1700000000.0      # UNIX epoch (UTC); or start_time_utc: "2023-11-14T22:13:20Z"
    duration_s: 3600
    centre: {latitude_deg: 47.0, longitude_deg: 2.5}
    sectors_per_scan: 8              # PlotBatch messages per antenna revolution
    altitude:                        # what secondary radars report, and the day (optional)
      reported: pressure             # or geometric (default): height above the ellipsoid
      qnh_hpa: 1028                  # the day: radar_bias.model.atmosphere.Atmosphere
      isa_deviation_k: 12
      geoid_undulation_m: 45
    traffic:
      synthetic: {n_aircraft: 150, radius_m: 300000, ...}   # or
      adsb: {path: ../../data/adsb/paris-2021-10-07.json.gz, max_gap_s: 20,
             recorded_altitude: pressure}   # barometric altitude -> height on the day
    radars:
      - radar_id: R1
        latitude_deg: ...
        bias: {range_offset_m: 120, azimuth_offset_deg: 0.1, range_gain: 3e-4,
               time_offset_s: 0.2,
               field: {range_fourier_m: [[a1, b1], [a2, b2]], azimuth_fourier_deg: [...],
                       range_poly_m: [c1, c2], azimuth_poly_deg: [...],
                       reference_range_m: 250000},
               drift: {range_rate_m_per_s: ..., azimuth_amplitude_deg: ..., period_s: ...}}
"""
from __future__ import annotations

import datetime as _dt
import os
import re
from dataclasses import dataclass, field, fields
from dataclasses import field as dataclass_field   # BiasConfig has a field named "field"
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from radar_bias.model.atmosphere import Atmosphere

FEET = 0.3048


# ---------------------------------------------------------------------------------------
# generic dict -> dataclass with unit suffixes and strict keys
def _convert_deg(value):
    if isinstance(value, (list, tuple)):
        return [_convert_deg(v) for v in value]
    return float(np.radians(float(value)))


def _rad_name(key: str) -> str:
    """``x_deg`` / ``x_deg_per_s`` -> ``x_rad`` / ``x_rad_per_s`` (unchanged otherwise)."""
    return re.sub(r"_deg(?=_|$)", "_rad", key, count=1) if re.search(r"_deg(_|$)", key) else ""


def _deg_name(name: str) -> str:
    return re.sub(r"_rad(?=_|$)", "_deg", name, count=1)


def _ft_name(key: str) -> str:
    """``x_ft`` -> ``x_m`` (empty otherwise)."""
    return key[:-3] + "_m" if key.endswith("_ft") else ""


def _build(cls, data: Any, where: str, nested: dict | None = None):
    """Build dataclass ``cls`` from a mapping; ``nested`` maps field -> builder."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(data).__name__}")
    names = {f.name for f in fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key in names:
            name = key
        elif _rad_name(key) in names:
            name = _rad_name(key)
            value = _convert_deg(value)
        elif _ft_name(key) in names:
            name = _ft_name(key)
            value = float(value) * FEET
        else:
            allowed = sorted(names | {_deg_name(n) for n in names if _deg_name(n) != n}
                             | {n[:-2] + "_ft" for n in names if "altitude" in n and n.endswith("_m")})
            raise ValueError(f"{where}: unknown key {key!r} (allowed: {', '.join(allowed)})")
        if name in kwargs:
            raise ValueError(f"{where}: {name} given twice")
        if nested and name in nested and value is not None:
            value = nested[name](value, f"{where}.{key}")
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:  # missing required field
        raise ValueError(f"{where}: {exc}") from None


def _floats(seq, where, pairs=False):
    arr = np.asarray(seq if seq is not None else [], dtype=float)
    if pairs:
        arr = arr.reshape(-1, 2) if arr.size else np.zeros((0, 2))
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(f"{where}: expected a list of [cos, sin] pairs")
    return arr


# ---------------------------------------------------------------------------------------
@dataclass
class BiasFieldConfig:
    """Spatially varying part of a radar's range and azimuth bias (added to the constant).

    d_range(r, az)   = sum_k [a_k cos(k az) + b_k sin(k az)] + sum_j c_j (r / r_ref)^j
    d_azimuth(r, az) = same form with its own coefficients
    with k = 1..K (``*_fourier``: list of [a_k, b_k]) and j = 1..J (``*_poly``).
    The Fourier terms have zero mean over azimuth; the polynomial terms vanish at r = 0.
    """

    range_fourier_m: list = field(default_factory=list)
    azimuth_fourier_rad: list = field(default_factory=list)
    range_poly_m: list = field(default_factory=list)
    azimuth_poly_rad: list = field(default_factory=list)
    reference_range_m: float = 250_000.0

    def __post_init__(self):
        self.range_fourier_m = _floats(self.range_fourier_m, "range_fourier", pairs=True)
        self.azimuth_fourier_rad = _floats(self.azimuth_fourier_rad, "azimuth_fourier", pairs=True)
        self.range_poly_m = _floats(self.range_poly_m, "range_poly")
        self.azimuth_poly_rad = _floats(self.azimuth_poly_rad, "azimuth_poly")
        if not self.reference_range_m > 0:
            raise ValueError("reference_range_m must be > 0")


@dataclass
class BiasDriftConfig:
    """Slow drift of the range and azimuth offsets in time (t from the scenario start):

    d(t) = rate * t + amplitude * sin(2 pi t / period_s + phase_rad)
    """

    range_rate_m_per_s: float = 0.0
    azimuth_rate_rad_per_s: float = 0.0
    range_amplitude_m: float = 0.0
    azimuth_amplitude_rad: float = 0.0
    period_s: float = 7200.0
    phase_rad: float = 0.0

    def __post_init__(self):
        if not self.period_s > 0:
            raise ValueError("drift period_s must be > 0")


@dataclass
class BiasStepConfig:
    """A step of a radar's biases (antenna work, a time-server change): from ``at_s``
    seconds after the scenario start on, these are added to the constant biases."""

    at_s: float
    range_offset_m: float = 0.0
    range_gain: float = 0.0
    azimuth_offset_rad: float = 0.0
    time_offset_s: float = 0.0


@dataclass
class BiasConfig:
    """The true biases of one radar (docs/design.md section 1). ``steps``: changes during
    the scenario (``/bias/truth`` holds the biases before any step)."""

    range_offset_m: float = 0.0
    range_gain: float = 0.0
    azimuth_offset_rad: float = 0.0
    time_offset_s: float = 0.0
    field: BiasFieldConfig | None = None
    drift: BiasDriftConfig | None = None
    steps: list = dataclass_field(default_factory=list)

    @classmethod
    def from_dict(cls, d, where):
        return _build(cls, d, where, nested={
            "field": lambda v, w: _build(BiasFieldConfig, v, w),
            "drift": lambda v, w: _build(BiasDriftConfig, v, w),
            "steps": lambda v, w: [_build(BiasStepConfig, x, f"{w}[{i}]") for i, x in enumerate(v)]})

    def step_offsets(self, time_s):
        """(range offset, gain, azimuth offset, time offset) added by the steps at true times
        ``time_s`` (seconds after the scenario start): arrays, or zeros without steps."""
        t = np.asarray(time_s, float)
        out = [np.zeros(t.shape) for _ in range(4)]
        for st in self.steps:
            on = t >= st.at_s
            for k, name in enumerate(("range_offset_m", "range_gain", "azimuth_offset_rad", "time_offset_s")):
                out[k] = out[k] + getattr(st, name) * on
        return out


@dataclass
class RadarConfig:
    """One simulated radar: site, antenna, coverage, detection, noise, biases."""

    radar_id: str
    latitude_deg: float
    longitude_deg: float
    height_m: float = 50.0
    scan_period_s: float = 4.0
    start_azimuth_rad: float = 0.0        # beam azimuth at the scenario start time
    max_range_m: float = 250_000.0
    min_range_m: float = 1_000.0
    min_elevation_rad: float = 0.0        # radar horizon (geometric, no refraction)
    max_elevation_rad: float = float(np.radians(45.0))  # cone of silence above
    detection_probability: float = 0.95
    range_sigma_m: float = 50.0
    azimuth_sigma_rad: float = float(np.radians(0.06))
    reports_altitude: bool = True         # secondary (Mode S) vs primary
    altitude_quantum_m: float = 25.0 * FEET   # Mode S 25 ft coding (Mode C: 100 ft)
    altitude_sigma_m: float = 0.0
    clutter_per_scan: float = 0.0         # mean false plots per revolution (primary only)
    bias: BiasConfig = field(default_factory=BiasConfig)

    def __post_init__(self):
        if not 0.0 < self.detection_probability <= 1.0:
            raise ValueError(f"radar {self.radar_id}: detection_probability must be in (0, 1]")
        if not (self.scan_period_s > 0 and self.range_sigma_m > 0 and self.azimuth_sigma_rad > 0):
            raise ValueError(f"radar {self.radar_id}: scan period and sigmas must be > 0")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError(f"radar {self.radar_id}: need 0 <= min_range_m < max_range_m")
        if self.clutter_per_scan < 0:
            raise ValueError(f"radar {self.radar_id}: clutter_per_scan must be >= 0")
        if self.clutter_per_scan > 0 and self.reports_altitude:
            raise ValueError(f"radar {self.radar_id}: clutter is for primary radars only")

    @classmethod
    def from_dict(cls, d, where):
        return _build(cls, d, where, nested={"bias": BiasConfig.from_dict})


@dataclass
class AirportConfig:
    """An airport of synthetic traffic: departures and arrivals on one runway direction.

    ``elevation_m`` is the runway's height above the WGS-84 ellipsoid (like a radar's
    ``height_m``; about MSL elevation + geoid undulation); ``runway_heading_rad`` the
    direction of take-off and of the final approach.
    """

    name: str
    latitude_deg: float
    longitude_deg: float
    elevation_m: float = 0.0
    runway_heading_rad: float = 0.0
    departures: int = 0
    arrivals: int = 0

    def __post_init__(self):
        if self.departures < 0 or self.arrivals < 0:
            raise ValueError(f"airport {self.name}: departures and arrivals must be >= 0")


@dataclass
class SyntheticTrafficConfig:
    """Synthetic traffic over a disc of radius ``radius_m`` around the scenario centre.

    A fraction of the aircraft fly airways (straight lines at random headings crossing
    the area, possibly turning onto a second airway at their intersection), the rest fly
    direct routes between random boundary points through one random waypoint. Legs are
    joined by coordinated turns at ``bank_angle_rad``; aircraft climb or descend between
    levels at ``vertical_rate_m_s``. ``airports`` add departures and arrivals on top of the
    ``n_aircraft`` en-route aircraft (climbing on ``climb_gradient`` from the runway,
    descending on ``descent_gradient`` to it; radar_bias.sim.traffic).
    """

    n_aircraft: int = 150
    radius_m: float = 300_000.0
    n_airways: int = 8
    airway_fraction: float = 0.6
    speed_min_m_s: float = 120.0
    speed_max_m_s: float = 260.0
    cruise_levels_m: list = field(default_factory=lambda: [fl * 100 * FEET for fl in
                                                           (250, 290, 330, 350, 370, 390)])
    low_level_m: float = 3000.0
    climb_fraction: float = 0.3           # departures/arrivals changing level a lot
    vertical_rate_m_s: float = 10.0
    bank_angle_rad: float = float(np.radians(25.0))
    step_s: float = 1.0
    airports: list = field(default_factory=list)
    climb_gradient: float = 0.07          # height gained per metre flown (about 4 deg)
    descent_gradient: float = 0.052       # 3 deg approach path

    def __post_init__(self):
        self.airports = [a if isinstance(a, AirportConfig) else _build(AirportConfig, a, f"airports[{i}]")
                         for i, a in enumerate(self.airports or [])]
        if not (0 < self.climb_gradient < 0.3 and 0 < self.descent_gradient < 0.3):
            raise ValueError("synthetic traffic: climb/descent gradients must be in (0, 0.3)")
        if self.n_aircraft < 0 or self.radius_m <= 0 or not 0 < self.speed_min_m_s <= self.speed_max_m_s:
            raise ValueError("synthetic traffic: bad n_aircraft / radius_m / speeds")
        if not self.cruise_levels_m:
            raise ValueError("synthetic traffic: cruise_levels_m is empty")


@dataclass
class AdsbTrafficConfig:
    """Recorded ADS-B in the OpenSky/``traffic`` JSON format (see radar_bias.sim.adsb)."""

    path: str
    max_gap_s: float = 20.0               # gaps longer than this are not bridged
    min_segment_s: float = 60.0
    step_s: float = 1.0
    max_altitude_jump_m: float = 300.0    # outlier test against a running median
    # what the recorded (barometric) altitude is taken as: "geometric" = height above the
    # ellipsoid as it stands; "pressure" = pressure altitude on the scenario's day
    # (ScenarioConfig.altitude), converted to the height above the ellipsoid
    recorded_altitude: str = "geometric"
    # the recorded altitude is quantised (25 ft) and the aircraft's is not: the truth is
    # the record's local linear fit over this window (s; 0 = the staircase itself;
    # sim.adsb.dequantised_altitude_ft)
    altitude_smoothing_s: float = 16.0

    def __post_init__(self):
        if self.altitude_smoothing_s < 0:
            raise ValueError("adsb.altitude_smoothing_s must be >= 0")
        if self.recorded_altitude not in ("geometric", "pressure"):
            raise ValueError("adsb.recorded_altitude must be 'geometric' or 'pressure'")


@dataclass
class AltitudeConfig:
    """What secondary radars report as altitude, and the day's atmosphere.

    ``reported``: "geometric" (the height above the WGS-84 ellipsoid, the simulator's
    historical behaviour) or "pressure" (the Mode C/S pressure altitude of that height on
    the day: ``radar_bias.model.atmosphere.Atmosphere``). Either way the value is then
    quantised by the radar's ``altitude_quantum_m`` (25 ft Mode S, 100 ft Mode C) after
    the optional ``altitude_sigma_m`` noise. The day (``qnh_hpa``, ``isa_deviation_k``,
    ``geoid_undulation_m``) is also what recorded ADS-B barometric altitude is converted
    with when ``adsb.recorded_altitude: pressure``.
    """

    reported: str = "geometric"
    qnh_hpa: float = 1013.25
    isa_deviation_k: float = 0.0
    geoid_undulation_m: float = 0.0

    def __post_init__(self):
        if self.reported not in ("geometric", "pressure"):
            raise ValueError("altitude.reported must be 'geometric' or 'pressure'")
        self.atmosphere   # validates the day

    @property
    def atmosphere(self) -> Atmosphere:
        return Atmosphere(qnh_hpa=float(self.qnh_hpa), isa_deviation_k=float(self.isa_deviation_k),
                          geoid_undulation_m=float(self.geoid_undulation_m))


@dataclass
class TrafficConfig:
    synthetic: SyntheticTrafficConfig | None = None
    adsb: AdsbTrafficConfig | None = None

    def __post_init__(self):
        if (self.synthetic is None) == (self.adsb is None):
            raise ValueError("traffic: give exactly one of 'synthetic' or 'adsb'")


@dataclass
class ScenarioConfig:
    name: str
    radars: list
    traffic: TrafficConfig
    start_time_s: float | None = None     # None with ADS-B: start of the recording
    duration_s: float | None = 3600.0     # None with ADS-B: to the end of the recording
    centre_latitude_deg: float | None = None   # None: mean of the radar sites
    centre_longitude_deg: float | None = None
    sectors_per_scan: int = 8
    seed: int = 0
    altitude: AltitudeConfig = field(default_factory=AltitudeConfig)
    source_path: str | None = None        # the YAML file, for resolving relative paths

    def __post_init__(self):
        if not self.radars:
            raise ValueError("scenario: no radars")
        ids = [r.radar_id for r in self.radars]
        if len(set(ids)) != len(ids):
            raise ValueError(f"scenario: duplicate radar_id in {ids}")
        if self.sectors_per_scan < 1:
            raise ValueError("scenario: sectors_per_scan must be >= 1")
        if self.traffic.synthetic is not None and self.start_time_s is None:
            self.start_time_s = 1.7e9
        if self.traffic.synthetic is not None and self.duration_s is None:
            raise ValueError("scenario: synthetic traffic needs duration_s")

    @property
    def centre(self):
        lat = self.centre_latitude_deg
        lon = self.centre_longitude_deg
        if lat is None:
            lat = float(np.mean([r.latitude_deg for r in self.radars]))
        if lon is None:
            lon = float(np.mean([r.longitude_deg for r in self.radars]))
        return lat, lon

    def resolve(self, path: str) -> Path:
        """A path from the file: absolute, ~ and $VARS expanded, else relative to the file."""
        p = Path(os.path.expandvars(os.path.expanduser(path)))
        if p.is_absolute() or self.source_path is None:
            return p
        return Path(self.source_path).parent / p


def _parse_utc(text: str) -> float:
    t = _dt.datetime.fromisoformat(str(text).replace("Z", "+00:00"))
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.timezone.utc)
    return t.timestamp()


def scenario_from_dict(data: dict, source_path: str | None = None) -> ScenarioConfig:
    if not isinstance(data, dict):
        raise ValueError("scenario file: top level must be a mapping")
    data = dict(data)
    if "start_time_utc" in data:
        if "start_time_s" in data:
            raise ValueError("scenario: give start_time_s or start_time_utc, not both")
        data["start_time_s"] = _parse_utc(data.pop("start_time_utc"))
    centre = data.pop("centre", None)
    if centre is not None:
        if not isinstance(centre, dict) or set(centre) - {"latitude_deg", "longitude_deg"}:
            raise ValueError("scenario.centre: expected {latitude_deg, longitude_deg}")
        data["centre_latitude_deg"] = centre.get("latitude_deg")
        data["centre_longitude_deg"] = centre.get("longitude_deg")
    radars = data.get("radars")
    if not isinstance(radars, list):
        raise ValueError("scenario.radars: expected a list")

    def traffic(v, w):
        return _build(TrafficConfig, v, w, nested={
            "synthetic": lambda x, ww: _build(SyntheticTrafficConfig, x, ww),
            "adsb": lambda x, ww: _build(AdsbTrafficConfig, x, ww)})

    data["radars"] = [RadarConfig.from_dict(r, f"radars[{i}]") for i, r in enumerate(radars)]
    data["source_path"] = source_path
    return _build(ScenarioConfig, data, "scenario", nested={
        "traffic": traffic, "altitude": lambda v, w: _build(AltitudeConfig, v, w)})


def load_scenario(path) -> ScenarioConfig:
    """Read a scenario YAML file. Raises ValueError on unknown keys or bad values."""
    path = Path(path)
    with open(path) as fh:
        data = yaml.safe_load(fh)
    return scenario_from_dict(data, source_path=str(path.resolve()))
