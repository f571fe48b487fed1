"""Geodesy against pymap3d (an independent implementation) and round trips."""
import numpy as np
import pymap3d as pm
import pytest

from radar_bias.model import geodesy as g

SITES = [(48.72, 2.38, 120.0), (-33.9, 151.2, 5.0), (64.1, -21.9, 40.0), (0.5, 179.9, 0.0)]


def targets(site, n=2000, seed=0):
    """Random targets up to 400 km slant range, heights 0..15 km above the ellipsoid."""
    rng = np.random.default_rng(seed)
    geo = g.SiteGeometry(*site)
    r = rng.uniform(500.0, 400e3, n)
    az = rng.uniform(0.0, 2 * np.pi, n)
    h = rng.uniform(0.0, 15000.0, n)
    p = geo.plot_to_ecef(r, az, h)
    ok = np.all(np.isfinite(p), axis=1)
    return geo, p[ok], r[ok], az[ok], h[ok]


@pytest.mark.parametrize("site", SITES)
def test_geodetic_ecef_against_pymap3d(site):
    rng = np.random.default_rng(1)
    lat = rng.uniform(-89.9, 89.9, 5000)
    lon = rng.uniform(-180, 180, 5000)
    h = rng.uniform(-500, 20000, 5000)
    mine = g.geodetic_to_ecef(np.radians(lat), np.radians(lon), h)
    ref = np.stack(pm.geodetic2ecef(lat, lon, h), axis=-1)
    assert np.max(np.abs(mine - ref)) < 1e-3
    la, lo, hh = g.ecef_to_geodetic(mine)
    assert np.max(np.abs(la - np.radians(lat))) < 1e-9
    assert np.max(np.abs(g.wrap_angle(lo - np.radians(lon)))) < 1e-9
    assert np.max(np.abs(hh - h)) < 1e-3


@pytest.mark.parametrize("site", SITES)
def test_polar_against_pymap3d(site):
    geo, p, r, az, h = targets(site)
    assert len(p) > 1000
    rng, azm, el = geo.ecef_to_polar(p)
    lat0, lon0, h0 = site
    az_ref, el_ref, r_ref = pm.ecef2aer(p[:, 0], p[:, 1], p[:, 2], np.radians(lat0),
                                        np.radians(lon0), h0, deg=False)
    assert np.max(np.abs(rng - r_ref)) < 1e-3
    assert np.max(np.abs(g.wrap_angle(azm - az_ref))) < 1e-9
    assert np.max(np.abs(el - el_ref)) < 1e-9
    e_ref = np.stack(pm.ecef2enu(p[:, 0], p[:, 1], p[:, 2], *site), axis=-1)
    assert np.max(np.abs(geo.frame.ecef_to_enu(p) - e_ref)) < 1e-3
    assert np.all((azm >= 0) & (azm < 2 * np.pi))


@pytest.mark.parametrize("site", SITES)
def test_plot_with_altitude_round_trip(site):
    geo, p, r, az, h = targets(site)
    rng, azm, _ = geo.ecef_to_polar(p)
    assert np.max(np.abs(rng - r)) < 1e-3
    assert np.max(np.abs(g.wrap_angle(azm - az))) < 1e-9
    _, _, hh = pm.ecef2geodetic(p[:, 0], p[:, 1], p[:, 2])
    assert np.max(np.abs(hh - h)) < 1e-3


def test_unreachable_height_is_nan():
    geo = g.SiteGeometry(48.0, 2.0, 100.0)
    p = geo.plot_to_ecef(np.array([1000.0, 50e3]), np.array([0.3, 0.3]), np.array([12000.0, 9000.0]))
    assert np.all(np.isnan(p[0])) and np.all(np.isfinite(p[1]))


def test_arc_has_fixed_range_and_azimuth():
    geo = g.SiteGeometry(48.0, 2.0, 100.0)
    r, az = np.array([80e3, 250e3]), np.array([1.0, 5.5])
    el = np.radians(np.linspace(-1, 20, 15))
    arc = geo.arc_ecef(r, az, el)
    assert arc.shape == (2, 15, 3)
    rr, aa, ee = geo.ecef_to_polar(arc)
    assert np.max(np.abs(rr - r[:, None])) < 1e-6
    assert np.max(np.abs(g.wrap_angle(aa - az[:, None]))) < 1e-12
    assert np.max(np.abs(ee - el)) < 1e-12


def test_enu_round_trip_and_frame_transform():
    a = g.LocalFrame.from_degrees(48.7, 2.3, 100.0)
    b = g.LocalFrame.from_degrees(49.5, 3.1, 50.0)
    enu = np.random.default_rng(3).uniform(-3e5, 3e5, (100, 3))
    assert np.max(np.abs(a.ecef_to_enu(a.enu_to_ecef(enu)) - enu)) < 1e-6
    rot, t = a.transform_to(b)
    assert np.max(np.abs(enu @ rot.T + t - b.ecef_to_enu(a.enu_to_ecef(enu)))) < 1e-6


def test_jacobian_matches_finite_differences():
    geo = g.SiteGeometry(48.0, 2.0, 100.0)
    _, p, _, _, _ = targets((48.0, 2.0, 100.0), n=50)
    jac = geo.jacobian_ecef(p)
    step = 1.0
    for k in range(3):
        d = np.zeros(3)
        d[k] = step
        rp, ap, _ = geo.ecef_to_polar(p + d)
        rm, am, _ = geo.ecef_to_polar(p - d)
        assert np.allclose(jac[:, 0, k], (rp - rm) / (2 * step), atol=1e-8)
        assert np.allclose(jac[:, 1, k], g.wrap_angle(ap - am) / (2 * step), atol=1e-12)


def test_site_set_solves_plots_of_several_sites_as_each_site_does():
    """SiteSet.plot_to_ecef (every plot with its own antenna, one solve) equals
    SiteGeometry.plot_to_ecef per site, unreachable heights (NaN) included."""
    rng = np.random.default_rng(3)
    n = 3000
    site = rng.integers(0, len(SITES), n)
    r = rng.uniform(500.0, 400e3, n)
    az = rng.uniform(0.0, 2 * np.pi, n)
    h = rng.uniform(0.0, 15000.0, n)
    r[:5], h[:5] = 1000.0, 12000.0                      # out of reach: NaN
    lat, lon, hs = (np.array([s[k] for s in SITES]) for k in range(3))
    got = g.SiteSet(lat, lon, hs).plot_to_ecef(site, r, az, h)
    for i, s in enumerate(SITES):
        rows = site == i
        ref = g.SiteGeometry(*s).plot_to_ecef(r[rows], az[rows], h[rows])
        assert np.array_equal(np.isnan(got[rows]), np.isnan(ref))
        assert np.nanmax(np.abs(got[rows] - ref)) < 1e-6
    assert np.all(np.isnan(got[:5]))
