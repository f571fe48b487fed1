"""Statistics and physics of the scenario simulator (fixed seeds; tolerances from the
configured sigmas and the sample sizes)."""
import copy
from pathlib import Path

import numpy as np
import pytest

from radar_bias.model.geodesy import TWO_PI, ecef_to_geodetic, wrap_angle
from radar_bias.sim.scenario import BiasDriftConfig, BiasFieldConfig, load_scenario, scenario_from_dict
from radar_bias.sim.simulation import simulate

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"
K = 4.0  # tolerance in standard errors


@pytest.fixture(scope="module")
def small_config():
    return load_scenario(SCENARIOS / "small.yaml")


@pytest.fixture(scope="module")
def small(small_config):
    return simulate(small_config, seed=5)


def _truth_polar(scn, i):
    rows = scn.plots.radar == i
    target = rows & (scn.plots.truth_id >= 0)
    r, az, el = scn.sites[i].geometry().ecef_to_polar(scn.true_ecef[target])
    return target, r, az, el


def _check_residuals(scn, cfg, expected_field=None):
    for i, radar in enumerate(cfg.radars):
        target, r, az, _ = _truth_polar(scn, i)
        n = np.count_nonzero(target)
        assert n > 500, radar.radar_id
        b = radar.bias
        d_r = d_az = 0.0
        if expected_field is not None:
            d_r, d_az = expected_field(i, r, az, scn.true_time_s[target])
        res_r = scn.plots.range_m[target] - ((1.0 + b.range_gain) * r + b.range_offset_m + d_r)
        res_az = wrap_angle(scn.plots.azimuth_rad[target] - az - b.azimuth_offset_rad - d_az)
        for res, sigma in ((res_r, radar.range_sigma_m), (res_az, radar.azimuth_sigma_rad)):
            assert abs(res.mean()) < K * sigma / np.sqrt(n), radar.radar_id
            assert abs(res.std() - sigma) < K * sigma / np.sqrt(2 * n), radar.radar_id
        # time stamps: t_reported = t + dt exactly (float rounding of epoch seconds aside)
        dt = scn.plots.time_s[target] - scn.true_time_s[target]
        assert np.allclose(dt, b.time_offset_s, atol=1e-6)


def test_constant_bias_residuals(small, small_config):
    _check_residuals(small, small_config)


def _field_terms(coeffs_fourier, coeffs_poly, r_norm, az):
    out = np.zeros_like(az)
    for k, (a, b) in enumerate(coeffs_fourier, start=1):
        out += a * np.cos(k * az) + b * np.sin(k * az)
    for j, c in enumerate(coeffs_poly, start=1):
        out += c * r_norm ** j
    return out


def test_varying_bias_residuals(small_config):
    cfg = copy.deepcopy(small_config)
    cfg.radars[0].bias.field = BiasFieldConfig(range_fourier_m=[[40.0, -20.0], [10.0, 5.0]],
                                               azimuth_fourier_rad=[[5e-4, -3e-4]],
                                               range_poly_m=[0.0, 25.0],
                                               reference_range_m=200_000.0)
    cfg.radars[1].bias.drift = BiasDriftConfig(range_rate_m_per_s=0.05,
                                               azimuth_amplitude_rad=4e-4, period_s=600.0)
    scn = simulate(cfg, seed=2)
    assert scn.bias_field is not None
    start = scn.start_time_s

    def expected(i, r, az, t):  # written out independently of radar_sim
        if i == 0:
            f = cfg.radars[0].bias.field
            return (_field_terms(f.range_fourier_m, f.range_poly_m, r / 200_000.0, az),
                    _field_terms(f.azimuth_fourier_rad, [], r / 200_000.0, az))
        if i == 1:
            return 0.05 * (t - start), 4e-4 * np.sin(TWO_PI * (t - start) / 600.0)
        return np.zeros_like(r), np.zeros_like(r)

    _check_residuals(scn, cfg, expected)
    # the callable the estimators are scored against agrees with the same formula
    _, r, az, _ = _truth_polar(scn, 0)
    got = scn.bias_field(0, r, az, np.full_like(r, start))
    want = expected(0, r, az, np.full_like(r, start))
    assert np.allclose(got[0], want[0]) and np.allclose(got[1], want[1])


def test_primary_reports_no_altitude_or_address_and_secondary_does(small, small_config):
    for i, radar in enumerate(small_config.radars):
        p = small.plots.for_radar(i)
        if not radar.reports_altitude:
            assert np.all(np.isnan(p.altitude_m)) and np.all(p.target_address == 0)
            assert np.any(p.truth_id < 0)  # clutter configured on the primary
        else:
            assert np.all(np.isfinite(p.altitude_m))
            assert np.all(p.target_address == small.aircraft_address[p.truth_id])
            target, *_ = _truth_polar(small, i)
            _, _, h = ecef_to_geodetic(small.true_ecef[target])
            assert np.all(np.abs(small.plots.altitude_m[target] - h) <= radar.altitude_quantum_m / 2 + 1e-6)


def test_plots_only_inside_coverage(small, small_config):
    for i, radar in enumerate(small_config.radars):
        target, r, _, el = _truth_polar(small, i)
        assert r.min() >= radar.min_range_m and r.max() <= radar.max_range_m
        assert el.min() >= radar.min_elevation_rad and el.max() <= radar.max_elevation_rad
        t = small.true_time_s[target]
        assert t.min() >= small.start_time_s and t.max() < small.end_time_s
        clutter = (small.plots.radar == i) & (small.plots.truth_id < 0)
        assert np.all(np.isnan(small.true_time_s[clutter]))
        # clutter: reported range within the coverage annulus
        assert np.all((small.plots.range_m[clutter] >= radar.min_range_m)
                      & (small.plots.range_m[clutter] <= radar.max_range_m))


def test_plot_time_is_when_the_beam_crosses_the_aircraft(small, small_config):
    for i, radar in enumerate(small_config.radars):
        target, _, az, _ = _truth_polar(small, i)
        t = small.true_time_s[target]
        beam = radar.start_azimuth_rad + TWO_PI * (t - small.start_time_s) / radar.scan_period_s
        assert np.max(np.abs(wrap_angle(beam - az))) < 1e-3 * radar.azimuth_sigma_rad
        # one look per aircraft per revolution: successive plots of an aircraft are about
        # T apart or more (less only by the aircraft's own azimuth motion, far from 10 %)
        ids = small.plots.truth_id[target]
        order = np.lexsort((t, ids))
        gap = np.diff(t[order])[np.diff(ids[order]) == 0]
        assert gap.min() > 0.9 * radar.scan_period_s


def test_times_in_order_per_radar_and_sectors(small):
    for i in range(len(small.sites)):
        rows = small.plots.radar == i
        assert np.all(np.diff(small.plots.time_s[rows]) >= 0)
        assert np.all(np.diff(small.sector_index[rows]) >= 0)
    # sector slices partition every radar's plots
    n = sum(b - a for i in range(len(small.sites)) for a, b in small.sector_slices(i))
    assert n == len(small.plots)


def test_detection_probability(small_config):
    """One radar at the centre seeing everything: plots / beam crossings ~ P_d."""
    cfg = copy.deepcopy(small_config)
    radar = cfg.radars[0]
    radar.latitude_deg, radar.longitude_deg = cfg.centre
    radar.max_range_m, radar.min_range_m = 1.0e6, 0.0
    radar.min_elevation_rad, radar.max_elevation_rad = -0.5, np.pi / 2
    radar.detection_probability = 0.7
    cfg.radars = [radar]
    cfg.traffic.synthetic.radius_m = 100_000.0   # horizon drop < 1 km: all aircraft visible
    scn = simulate(cfg, seed=9)
    tr = scn.traffic
    inside = (tr.time_s >= scn.start_time_s) & (tr.time_s < scn.end_time_s)
    expected = 0.0
    for a in np.unique(tr.aircraft[inside]):
        t = tr.time_s[inside & (tr.aircraft == a)]
        expected += (t[-1] - t[0]) / radar.scan_period_s
    n_ac = len(np.unique(tr.aircraft[inside]))
    observed = np.count_nonzero(scn.plots.truth_id >= 0)
    p = radar.detection_probability
    # binomial spread plus up to 2 crossings per aircraft from the ends and its own azimuth motion
    tol = K * np.sqrt(expected * p * (1 - p)) + 2 * n_ac * p
    assert abs(observed - p * expected) < tol


def test_synthetic_traffic_is_realistic(small, small_config):
    tr = small.traffic
    tcfg = small_config.traffic.synthetic
    same = tr.segment[1:] == tr.segment[:-1]
    dt = np.diff(tr.time_s)[same]
    vel = (np.diff(tr.ecef, axis=0)[same]) / dt[:, None]
    speed = np.linalg.norm(vel, axis=1)
    assert speed.min() > tcfg.speed_min_m_s * 0.97 and speed.max() < tcfg.speed_max_m_s * 1.03
    # crossing flows: headings in the local frame cover all quadrants
    enu = small.frame.ecef_to_enu(tr.ecef)
    step = np.diff(enu, axis=0)            # every consecutive pair, masked by `same` below
    heading = np.mod(np.arctan2(step[:, 0], step[:, 1]), TWO_PI)
    counts = np.histogram(heading[same], bins=8, range=(0, TWO_PI))[0]
    assert np.all(counts > 0.02 * np.count_nonzero(same))
    # coordinated turns: rate <= g tan(bank) / v (+ slack for the ellipsoid projection)
    both = same[1:] & same[:-1]
    turn = np.abs(wrap_angle(np.diff(heading)))[both] / dt.max()
    all_speed = np.linalg.norm(np.diff(tr.ecef, axis=0), axis=1) / np.r_[np.diff(tr.time_s)]
    limit = 9.80665 * np.tan(tcfg.bank_angle_rad) / all_speed[:-1][both]
    assert np.all(turn <= 1.05 * limit + 1e-4)
    assert np.any(turn > 0.5 * limit)  # there are turns
    # climbs and descents between the low level and the cruise levels
    assert tr.height_m.min() >= tcfg.low_level_m - 1 and tr.height_m.max() <= max(tcfg.cruise_levels_m) + 1
    vz = np.diff(tr.height_m)[same] / dt
    assert np.abs(vz).max() <= tcfg.vertical_rate_m_s + 1e-6 and np.abs(vz).max() > 0.5 * tcfg.vertical_rate_m_s


def test_seed_reproducible(small_config, small):
    again = simulate(small_config, seed=5)
    assert np.array_equal(again.plots.range_m, small.plots.range_m)
    other = simulate(small_config, seed=6)
    assert len(other.plots) != len(small.plots) or not np.array_equal(other.plots.range_m, small.plots.range_m)


def test_config_rejects_unknown_keys_and_converts_degrees(small_config):
    base = {"name": "x", "duration_s": 60, "traffic": {"synthetic": {"n_aircraft": 2}},
            "radars": [{"radar_id": "A", "latitude_deg": 47.0, "longitude_deg": 2.0,
                        "azimuth_sigma_deg": 0.06, "bias": {"azimuth_offset_deg": 0.1}}]}
    cfg = scenario_from_dict(copy.deepcopy(base))
    assert cfg.radars[0].azimuth_sigma_rad == pytest.approx(np.radians(0.06))
    assert cfg.radars[0].bias.azimuth_offset_rad == pytest.approx(np.radians(0.1))
    bad = copy.deepcopy(base)
    bad["radars"][0]["bias"]["range_ofset_m"] = 3.0
    with pytest.raises(ValueError, match="range_ofset_m"):
        scenario_from_dict(bad)
    bad = copy.deepcopy(base)
    bad["traffic"]["synthetic"]["n_plane"] = 3
    with pytest.raises(ValueError, match="n_plane"):
        scenario_from_dict(bad)
    bad = copy.deepcopy(base)
    bad["radars"][0]["reports_altitude"] = True
    bad["radars"][0]["clutter_per_scan"] = 2.0
    with pytest.raises(ValueError, match="primary"):
        scenario_from_dict(bad)


@pytest.mark.parametrize("name", sorted(p.stem for p in SCENARIOS.glob("*.yaml")))
def test_shipped_scenarios_load(name):
    cfg = load_scenario(SCENARIOS / f"{name}.yaml")
    assert len(cfg.radars) >= 3
    assert any(not r.reports_altitude for r in cfg.radars) or cfg.altitude.reported == "pressure"
