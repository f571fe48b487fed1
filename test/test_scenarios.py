"""The issue-12 scenarios simulate (first minutes only) and have the features they are
for: primary radars over real traffic, mountain radars over airport traffic, pressure
altitude, a twelve-radar network; and the synthetic airport traffic takes off from and
lands on its runways."""
from pathlib import Path

import numpy as np
import pytest

from radar_bias.io.bag import write_scenario_bag
from radar_bias.model.atmosphere import FEET, quantise_altitude
from radar_bias.model.geodesy import LocalFrame, ecef_to_geodetic
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.scenario_bag import read_scenario_bag
from radar_bias.sim.simulation import build_traffic, simulate

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"
NEW = ("paris-primary", "alps", "paris-pressure", "network12")
# EUROCONTROL bounds on the biases (docs/design.md section 1)
LIMITS = {"range_offset_m": 100.0, "range_gain": 1852.0 ** -1, "azimuth_offset_rad": np.radians(0.1),
          "time_offset_s": 0.1}


def _short(name, duration_s):
    cfg = load_scenario(SCENARIOS / f"{name}.yaml")
    cfg.duration_s = duration_s
    return cfg, simulate(cfg)


@pytest.mark.parametrize("name", NEW)
def test_new_scenarios_simulate_with_realistic_biases(name):
    cfg, sc = _short(name, 900.0 if "paris" in name else 240.0)
    counts = np.bincount(sc.plots.radar, minlength=len(sc.sites))
    assert np.all(counts > 100), dict(zip([s.radar_id for s in sc.sites], counts))
    for r in cfg.radars:
        for key, limit in LIMITS.items():
            assert abs(getattr(r.bias, key)) < limit, (r.radar_id, key)
    assert len({r.scan_period_s for r in cfg.radars}) >= 3
    assert len({r.range_sigma_m for r in cfg.radars}) >= 3
    primary = [i for i, r in enumerate(cfg.radars) if not r.reports_altitude]
    for i in primary:
        rows = sc.plots.radar == i
        assert np.all(np.isnan(sc.plots.altitude_m[rows])) and np.all(sc.plots.target_address[rows] == 0)
    if name == "paris-primary":
        assert 4 <= len(cfg.radars) <= 5 and len(primary) >= 2 and cfg.traffic.adsb is not None
    if name == "network12":
        assert len(cfg.radars) >= 12 and len(primary) >= 2
        assert sc.traffic.n_aircraft >= 900


def test_alps_radars_on_mountains_see_low_airport_traffic(tmp_path):
    cfg, sc = _short("alps", 600.0)
    # the bag keeps the day and the airports (sim.scenario_bag rebuilds the configuration)
    write_scenario_bag(tmp_path / "alps", sc)
    back = read_scenario_bag(tmp_path / "alps").config
    assert back.altitude == cfg.altitude and back.traffic.synthetic.airports == cfg.traffic.synthetic.airports
    n_geoid = cfg.altitude.geoid_undulation_m
    assert all(1000.0 <= r.height_m - n_geoid <= 2500.0 for r in cfg.radars)
    assert sum(not r.reports_altitude for r in cfg.radars) >= 2
    # traffic near each radar is low: below the antenna, seen at negative elevation
    for i, site in enumerate(sc.sites):
        rows = (sc.plots.radar == i) & (sc.plots.truth_id >= 0)
        rng, _, el = site.geometry().ecef_to_polar(sc.true_ecef[rows])
        near = rng < 60_000.0
        assert np.count_nonzero(near & (el < 0)) > 20, site.radar_id
    assert sc.atmosphere is not None and sc.atmosphere.isa_deviation_k < 0


def test_airport_traffic_takes_off_and_lands():
    cfg = load_scenario(SCENARIOS / "alps.yaml")
    cfg.duration_s = 1800.0
    frame = LocalFrame.from_degrees(*cfg.centre, 0.0)
    traffic, start, end = build_traffic(cfg, frame, np.random.default_rng(2))
    tcfg = cfg.traffic.synthetic
    enu = frame.ecef_to_enu(traffic.ecef)
    first = tcfg.n_aircraft
    landed = took_off = 0
    for ap in tcfg.airports:
        pos = frame.geodetic_to_enu(np.radians(ap.latitude_deg), np.radians(ap.longitude_deg), 0.0)
        for kind, count in (("departure", ap.departures), ("arrival", ap.arrivals)):
            for a in range(first, first + count):
                rows = np.flatnonzero(traffic.aircraft == a)
                if len(rows) < 2:
                    continue
                dt = np.diff(traffic.time_s[rows])
                vz = np.diff(traffic.height_m[rows]) / dt
                assert np.all(np.abs(vz) <= 20.0 + 1e-6)          # at most 4,000 ft/min
                assert np.all(vz >= -1e-9) if kind == "departure" else np.all(vz <= 1e-9)
                end_row = rows[0] if kind == "departure" else rows[-1]
                inside = start - 28.0 < traffic.time_s[end_row] < end + 28.0
                if inside:   # the whole departure (arrival) is in the window: on the runway
                    assert np.hypot(*(enu[end_row, :2] - pos[:2])) < 2_000.0
                    assert abs(traffic.height_m[end_row] - ap.elevation_m) < 50.0
                    landed += kind == "arrival"
                    took_off += kind == "departure"
            first += count
    assert landed > 10 and took_off > 10


def test_paris_pressure_reports_the_recorded_flight_levels():
    """Recorded barometric altitude -> true height on the day -> pressure altitude again:
    the radars report the recording's altitudes (dequantised, then rounded by their own
    coding), the truth is hundreds of metres higher at cruise (warm, high-pressure day)."""
    cfg, sc = _short("paris-pressure", 900.0)
    assert all(r.reports_altitude for r in cfg.radars) and cfg.traffic.adsb.recorded_altitude == "pressure"
    day = sc.atmosphere
    assert day.qnh_hpa > 1020 and day.isa_deviation_k > 5
    for i, r in enumerate(cfg.radars):
        rows = sc.plots.radar == i
        _, _, h = ecef_to_geodetic(sc.true_ecef[rows])
        pressure_alt = day.pressure_altitude_m(h)
        assert np.array_equal(sc.plots.altitude_m[rows], quantise_altitude(pressure_alt, r.altitude_quantum_m))
        high = pressure_alt > 9000.0
        assert np.all(h[high] - pressure_alt[high] > 450.0)
    assert cfg.radars[2].altitude_quantum_m == pytest.approx(100 * FEET)
    # the truth's heights are the recorded altitudes, dequantised (sim.adsb:
    # dequantised_altitude_ft), converted on the day: in level flight the recorded level
    # exactly, in climbs off the 25-ft grid, within a quantum of the record mostly
    tr = sc.traffic
    back = day.pressure_altitude_m(tr.height_m)
    off_grid = np.abs(back / (25 * FEET) - np.round(back / (25 * FEET)))
    climbing = np.r_[np.abs(np.diff(back)) > 1.0, False] & np.r_[tr.aircraft[1:] == tr.aircraft[:-1], False]
    assert np.median(off_grid[~climbing]) < 1e-6
    assert np.median(off_grid[climbing]) > 0.05
