"""Recorded ADS-B altitude is quantised (25 ft, held between changes); the simulation's
truth must be the aircraft's altitude, not the staircase of the record (issue 12,
``paris-pressure.yaml`` time offsets; radar_bias.sim.adsb module docstring).

Radial climbs seen by one Mode S radar with a 4-s scan: the azimuth does not move, so the
beam meets each aircraft at the same fraction of the second scan after scan. With the
staircase as the truth (linear between the 1-s records) the radar's 25-ft rounding gives
back the record of the nearest second, an error of (nearest second - true time) x vertical
rate of one sign over the whole climb; a smooth truth sampled by a radar has the rounding
error of real Mode S, mean zero over a climb to within q / sqrt(12 n).
"""
import gzip
import json

import numpy as np

from radar_bias.model.atmosphere import FEET
from radar_bias.model.geodesy import ecef_to_geodetic
from radar_bias.sim import adsb
from radar_bias.sim.scenario import scenario_from_dict
from radar_bias.sim.simulation import simulate

T0_MS = 1_633_608_000_000
SITE = (48.5, 2.0)
QUANTUM_M = 25.0 * FEET
# vertical rates (m/s) and bearings (deg) of the climbs; the rates are not multiples of
# quantum / scan period (1.9 m/s), where even a smooth altitude is sampled at one phase
CLIMBS = [(3.3, 10.0), (4.4, 55.0), (6.2, 100.0), (7.1, 150.0), (8.4, 200.0), (9.2, 250.0),
          (10.7, 300.0), (12.2, 340.0)]


def _climbing_records(duration_s=400):
    """One radial climb per CLIMBS row from 30 km out at 150 m/s, the altitude recorded
    as ADS-B does: once a second, rounded to 25 ft."""
    records = []
    for k, (rate, bearing) in enumerate(CLIMBS):
        t = np.arange(duration_s)
        dist = 30e3 + 150.0 * t
        lat = SITE[0] + np.degrees(dist * np.cos(np.radians(bearing)) / 6.371e6)
        lon = SITE[1] + np.degrees(dist * np.sin(np.radians(bearing)) / (6.371e6 * np.cos(np.radians(SITE[0]))))
        alt_ft = np.round((1500.0 + rate * t) / FEET / 25.0) * 25.0
        records += [{"timestamp": T0_MS + 1000 * int(t[j]), "icao24": f"4ca{k:03x}", "callsign": f"CLB{k}",
                     "latitude": float(lat[j]), "longitude": float(lon[j]), "altitude": float(alt_ft[j]),
                     "onground": False} for j in range(duration_s)]
    return records


def _scenario(path):
    return scenario_from_dict({
        "name": "climbs", "start_time_s": None, "duration_s": None, "seed": 5,
        "centre": {"latitude_deg": SITE[0], "longitude_deg": SITE[1]},
        "traffic": {"adsb": {"path": str(path), "max_gap_s": 20, "min_segment_s": 60, "step_s": 1.0}},
        "radars": [{"radar_id": "MODE_S", "latitude_deg": SITE[0], "longitude_deg": SITE[1],
                    "height_m": 100.0, "scan_period_s": 4.0, "start_azimuth_deg": 0.0,
                    "detection_probability": 1.0, "range_sigma_m": 40.0,
                    "azimuth_sigma_deg": 0.05}]})


def _climb_error_z(sc):
    """Per aircraft: the mean of (reported - true altitude) over its plots, in units of
    the rounding noise's standard error q / sqrt(12 n)."""
    _, _, h = ecef_to_geodetic(sc.true_ecef)
    err = sc.plots.altitude_m - h
    z = []
    for a in np.unique(sc.plots.truth_id):
        e = err[sc.plots.truth_id == a]
        z.append(e.mean() / (QUANTUM_M / np.sqrt(12.0 * e.size)))
    return np.array(z)


def test_radar_rounding_of_a_recorded_climb_is_noise_not_a_time_shift(tmp_path):
    path = tmp_path / "climbs.json.gz"
    with gzip.open(path, "wt") as fh:
        json.dump(_climbing_records(), fh)
    sc = simulate(_scenario(path))      # the scenarios' default dequantisation
    z = _climb_error_z(sc)
    assert z.size == len(CLIMBS)
    # the rounding error is uniform within half a quantum of a smooth altitude ...
    _, _, h = ecef_to_geodetic(sc.true_ecef)
    assert np.max(np.abs(sc.plots.altitude_m - h)) <= 0.5 * QUANTUM_M + 1e-6
    # ... and averages out over each climb (about 100 plots each): within 3.5 standard
    # errors for every aircraft (chi^2 of 8 such means: RMS within 2)
    assert np.all(np.abs(z) < 3.5), z
    assert np.sqrt(np.mean(z ** 2)) < 2.0, z


def test_dequantised_altitude_is_exact_on_level_flight_and_straight_climbs():
    t = np.arange(0.0, 200.0)
    level = np.full(t.size, 35000.0)
    climb = 2000.0 + 25.0 * t / 1.3                    # ft, one 25-ft step per 1.3 s
    staircase = np.round(climb / 25.0) * 25.0
    seg = np.r_[np.zeros(t.size, int), np.ones(t.size, int)]
    out = adsb.dequantised_altitude_ft(np.r_[t, t], np.r_[level, staircase], seg, 6.0)
    np.testing.assert_array_equal(out[:t.size], level)
    inner = slice(t.size + 3, 2 * t.size - 3)           # full windows inside the segment
    # the staircase's rounding (+-12.5 ft) averaged over the window's 7 records
    assert np.max(np.abs(out[inner] - climb[3:-3])) < 12.5 / np.sqrt(7.0) * 2.0
    assert np.sqrt(np.mean((out[inner] - climb[3:-3]) ** 2)) < 0.5 * np.sqrt(np.mean((staircase - climb) ** 2))
    np.testing.assert_array_equal(adsb.dequantised_altitude_ft(t, staircase, np.zeros(t.size, int), 0.0),
                                  staircase)
