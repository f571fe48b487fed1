"""Pressure altitude (radar_bias.model.atmosphere) against the ICAO standard atmosphere
tables and an independent numerical integration of the hypsometric equation, and the
simulator's pressure-altitude reporting."""
import numpy as np
import pytest
from scipy.integrate import quad

from radar_bias.model.atmosphere import (FEET, G0, R_AIR, Atmosphere, geometric_from_geopotential,
                                         geopotential_from_geometric, isa_pressure_altitude_m,
                                         isa_pressure_pa, isa_temperature_k, quantise_altitude)
from radar_bias.model.geodesy import ecef_to_geodetic
from radar_bias.sim.scenario import scenario_from_dict
from radar_bias.sim.simulation import simulate

# ICAO Doc 7488 (Manual of the ICAO Standard Atmosphere), geopotential altitude (m):
# pressure (hPa) and temperature (K) as tabulated, 5 or 6 significant digits
ISA_TABLE = [(0.0, 1013.25, 288.15), (1000.0, 898.746, 281.65), (3000.0, 701.085, 268.65),
             (5000.0, 540.199, 255.65), (8000.0, 356.0, 236.15), (11000.0, 226.32, 216.65),
             (15000.0, 120.446, 216.65), (20000.0, 54.7489, 216.65), (32000.0, 8.68019, 228.65),
             (-500.0, 1074.78, 291.40)]


@pytest.mark.parametrize("h,p_hpa,t_k", ISA_TABLE)
def test_isa_table(h, p_hpa, t_k):
    assert isa_pressure_pa(h) / 100 == pytest.approx(p_hpa, rel=2e-5 if p_hpa != 356.0 else 1e-3)
    assert isa_temperature_k(h) == pytest.approx(t_k, abs=1e-9)
    assert isa_pressure_altitude_m(isa_pressure_pa(h)) == pytest.approx(h, abs=1e-6)


def test_standard_day_is_the_geopotential_of_the_height():
    day = Atmosphere()
    z = np.array([0.0, 3000.0, 11000.0, 12500.0])
    # geopotential 11 km is 19 m below the geometric 11 km (ISA earth radius 6,356,766 m)
    assert geopotential_from_geometric(11000.0) == pytest.approx(10981.0, abs=0.1)
    assert np.allclose(day.pressure_altitude_m(z), geopotential_from_geometric(z), atol=1e-6)
    assert np.allclose(geometric_from_geopotential(geopotential_from_geometric(z)), z, atol=1e-6)


def test_qnh_and_geoid_shift_the_sea_level():
    # 10 hPa above standard: sea level is ~83 m (27 ft/hPa) below the 1013.25 hPa level,
    # R T dp / (g0 p) at the mid pressure
    high = Atmosphere(qnh_hpa=1023.25, geoid_undulation_m=45.0)
    assert high.msl_pressure_altitude_m == pytest.approx(-R_AIR * 288.15 * 1000.0 / (G0 * 101825.0), abs=0.1)
    # mean sea level (ellipsoid height N) has the pressure altitude of QNH
    assert high.pressure_altitude_m(45.0) == pytest.approx(high.msl_pressure_altitude_m, abs=1e-6)
    assert isa_pressure_pa(high.pressure_altitude_m(45.0)) == pytest.approx(102325.0, rel=1e-9)
    assert Atmosphere(qnh_hpa=1003.25).msl_pressure_altitude_m == pytest.approx(
        R_AIR * 287.88 * 1000.0 / (G0 * 100825.0), abs=0.1)


@pytest.mark.parametrize("qnh,dt", [(1030.0, 15.0), (995.0, -20.0), (1013.25, 8.0)])
def test_hypsometric_relation_against_numerical_integration(qnh, dt):
    """H(H_p) from the closed form against integrating dH = -R T dp / (g0 p), with the
    day's temperature T = T_isa(H_p(p)) + dT, from p = QNH (sea level) to p(H_p)."""
    day = Atmosphere(qnh_hpa=qnh, isa_deviation_k=dt, geoid_undulation_m=0.0)
    for hp in (500.0, 3000.0, 10668.0, 11000.0, 12500.0):
        p_top = float(isa_pressure_pa(hp))
        integral, _ = quad(lambda p: R_AIR * (isa_temperature_k(isa_pressure_altitude_m(p)) + dt) / (G0 * p),
                           p_top, 100.0 * qnh, points=[float(isa_pressure_pa(11000.0))], epsabs=1e-9)
        assert float(day.geopotential_of_pressure_altitude(hp)) == pytest.approx(integral, abs=1e-4)


def test_warm_high_pressure_day_at_cruise():
    day = Atmosphere(qnh_hpa=1028.0, isa_deviation_k=12.0, geoid_undulation_m=45.0)
    hp = np.array([0.0, 3000.0, 10668.0])       # sea-level-ish, FL100, FL350
    diff = day.height_m(hp) - hp
    # rule of thumb: 4 % per 10 K of the height above sea level, plus 8.3 m/hPa, plus N
    expected = 45.0 + 8.3 * 14.75 + 0.04 * 1.2 * hp
    assert np.all(np.abs(diff - expected) < 0.1 * expected)
    assert 500.0 < diff[2] < 800.0 and np.all(np.diff(diff) > 0)  # smooth, growing with height
    assert np.allclose(day.pressure_altitude_m(day.height_m(hp)), hp, atol=1e-6)
    assert np.allclose(day.height_m(day.pressure_altitude_m(np.linspace(-500, 19000, 97))),
                       np.linspace(-500, 19000, 97), atol=1e-6)


def test_quantisation_steps():
    assert quantise_altitude(1234.0, 100 * FEET) == pytest.approx(40 * 30.48)
    assert quantise_altitude(1234.0, 25 * FEET) == pytest.approx(162 * 7.62)
    assert quantise_altitude(1234.5, 0.0) == 1234.5


def _scenario(altitude=None, quantum_ft=None):
    radar = {"radar_id": "A", "latitude_deg": 47.0, "longitude_deg": 2.5, "height_m": 100.0,
             "max_range_m": 200000, "scan_period_s": 4.0}
    if quantum_ft is not None:
        radar["altitude_quantum_ft"] = quantum_ft
    data = {"name": "x", "duration_s": 300, "seed": 3, "centre": {"latitude_deg": 47.0, "longitude_deg": 2.5},
            "traffic": {"synthetic": {"n_aircraft": 20, "radius_m": 150000}},
            "radars": [radar, {"radar_id": "B", "latitude_deg": 47.3, "longitude_deg": 2.9,
                               "reports_altitude": False}]}
    if altitude is not None:
        data["altitude"] = altitude
    return scenario_from_dict(data)


def test_simulator_reports_pressure_altitude():
    day = {"reported": "pressure", "qnh_hpa": 1028.0, "isa_deviation_k": 12.0, "geoid_undulation_m": 45.0}
    geo = simulate(_scenario())
    pres = simulate(_scenario(day, quantum_ft=100))
    assert geo.atmosphere is None and pres.atmosphere == Atmosphere(1028.0, 12.0, 45.0)
    # same traffic and detections; only the reported altitude differs
    assert np.array_equal(geo.plots.range_m, pres.plots.range_m)
    sec = pres.plots.radar == 0
    _, _, h = ecef_to_geodetic(pres.true_ecef[sec])
    reported = pres.plots.altitude_m[sec]
    expected = quantise_altitude(pres.atmosphere.pressure_altitude_m(h), 100 * FEET)
    assert np.array_equal(reported, expected)
    assert np.allclose(reported / (100 * FEET), np.round(reported / (100 * FEET)))
    assert np.all(np.abs(reported - pres.atmosphere.pressure_altitude_m(h)) <= 50 * FEET + 1e-9)
    # the geometric default still reports the ellipsoid height in 25-ft steps
    assert np.all(np.abs(geo.plots.altitude_m[sec] - h) <= 12.5 * FEET + 1e-9)
    # at cruise the pressure altitude is hundreds of metres below the geometric height
    high = h > 9000.0
    assert high.any() and np.all(h[high] - reported[high] > 400.0)
    assert np.all(np.isnan(pres.plots.altitude_m[pres.plots.radar == 1]))


def test_bad_altitude_config_is_rejected():
    with pytest.raises(ValueError, match="reported"):
        _scenario({"reported": "baro"})
    with pytest.raises(ValueError, match="qnh_hpa"):
        _scenario({"reported": "pressure", "qnh_hpa": 2000.0})
    with pytest.raises(ValueError, match="qnh"):
        _scenario({"qhn_hpa": 1020.0})
