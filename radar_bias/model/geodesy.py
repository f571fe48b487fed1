"""WGS-84 geodesy: geodetic <-> ECEF <-> local ENU, and the radar's polar view.

Conventions (docs/design.md section 1):

* angles in radians, lengths in metres;
* ENU at a site: x east, y north, z up along the ellipsoid normal at the antenna;
* azimuth = atan2(east, north) mod 2*pi (clockwise from true north);
* elevation = atan2(up, hypot(east, north));
* slant range = Euclidean distance antenna -> target;
* no atmospheric refraction; reported altitude is height above the ellipsoid.

Every function is vectorised: scalars or arrays of any (broadcastable) shape in,
arrays out, with the Cartesian axis last (shape ``(..., 3)``).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B = WGS84_A * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)

TWO_PI = 2.0 * np.pi


def geodetic_to_ecef(lat_rad, lon_rad, height_m):
    """Geodetic (lat, lon, h) -> ECEF, shape (..., 3).

    N = a / sqrt(1 - e^2 sin^2 lat)
    x = (N + h) cos lat cos lon,  y = (N + h) cos lat sin lon,  z = (N (1 - e^2) + h) sin lat
    """
    lat = np.asarray(lat_rad, dtype=float)
    lon = np.asarray(lon_rad, dtype=float)
    h = np.asarray(height_m, dtype=float)
    slat, clat = np.sin(lat), np.cos(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * slat * slat)
    return np.stack(
        np.broadcast_arrays(
            (n + h) * clat * np.cos(lon),
            (n + h) * clat * np.sin(lon),
            (n * (1.0 - WGS84_E2) + h) * slat,
        ),
        axis=-1,
    )


def ecef_to_geodetic(xyz):
    """ECEF (..., 3) -> (lat_rad, lon_rad, height_m).

    Bowring's parametric-latitude start followed by one refinement of the latitude:
    at rounding level (latitude within 4e-16 rad, height within 5e-9 m over 2e5 random
    points from -1 km to 25 km; the start alone is within 1e-12 rad).
    """
    xyz = np.asarray(xyz, dtype=float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    # Bowring (1976) initial value
    beta = np.arctan2(z * WGS84_A, p * WGS84_B)
    lat = np.arctan2(z + WGS84_EP2 * WGS84_B * np.sin(beta) ** 3,
                     p - WGS84_E2 * WGS84_A * np.cos(beta) ** 3)
    for _ in range(1):
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
        lat = np.arctan2(z + WGS84_EP2 * WGS84_B * np.sin(beta) ** 3,
                         p - WGS84_E2 * WGS84_A * np.cos(beta) ** 3)
    slat, clat = np.sin(lat), np.cos(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * slat * slat)
    # height formula that is well conditioned at every latitude
    h = p * clat + z * slat - WGS84_A * WGS84_A / n
    return lat, lon, h


def enu_rotation(lat_rad, lon_rad):
    """Rotation matrix R (3x3) with enu = R @ (ecef - origin)."""
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    so, co = np.sin(lon_rad), np.cos(lon_rad)
    return np.array([
        [-so, co, 0.0],
        [-sl * co, -sl * so, cl],
        [cl * co, cl * so, sl],
    ])


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class LocalFrame:
    """A local east-north-up frame tangent to the ellipsoid at (lat, lon, h)."""

    lat_rad: float
    lon_rad: float
    height_m: float

    @classmethod
    def from_degrees(cls, latitude_deg, longitude_deg, height_m=0.0):
        return cls(np.radians(latitude_deg), np.radians(longitude_deg), float(height_m))

    # computed once per frame (the filters ask for them at every step); read-only arrays
    @functools.cached_property
    def origin_ecef(self) -> np.ndarray:
        return _read_only(geodetic_to_ecef(self.lat_rad, self.lon_rad, self.height_m))

    @functools.cached_property
    def rotation(self) -> np.ndarray:
        return _read_only(enu_rotation(self.lat_rad, self.lon_rad))

    def ecef_to_enu(self, xyz):
        return (np.asarray(xyz, dtype=float) - self.origin_ecef) @ self.rotation.T

    def enu_to_ecef(self, enu):
        return np.asarray(enu, dtype=float) @ self.rotation + self.origin_ecef

    def geodetic_to_enu(self, lat_rad, lon_rad, height_m):
        return self.ecef_to_enu(geodetic_to_ecef(lat_rad, lon_rad, height_m))

    def enu_to_geodetic(self, enu):
        return ecef_to_geodetic(self.enu_to_ecef(enu))

    def transform_to(self, other: "LocalFrame"):
        """(R, t) such that enu_other = enu_self @ R.T + t (exact rigid motion)."""
        rot = other.rotation @ self.rotation.T
        t = (self.origin_ecef - other.origin_ecef) @ other.rotation.T
        return rot, t


def enu_to_polar(enu):
    """Local ENU (..., 3) -> (slant range, azimuth in [0, 2pi), elevation)."""
    enu = np.asarray(enu, dtype=float)
    e, n, u = enu[..., 0], enu[..., 1], enu[..., 2]
    ground = np.hypot(e, n)
    rng = np.sqrt(ground * ground + u * u)
    az = np.mod(np.arctan2(e, n), TWO_PI)
    el = np.arctan2(u, ground)
    return rng, az, el


def polar_to_enu(range_m, azimuth_rad, elevation_rad):
    """(slant range, azimuth, elevation) -> local ENU (..., 3)."""
    r = np.asarray(range_m, dtype=float)
    az = np.asarray(azimuth_rad, dtype=float)
    el = np.asarray(elevation_rad, dtype=float)
    ce = np.cos(el)
    return np.stack(np.broadcast_arrays(r * ce * np.sin(az), r * ce * np.cos(az), r * np.sin(el)),
                    axis=-1)


def wrap_angle(a):
    """Wrap an angle difference into [-pi, pi)."""
    return np.mod(np.asarray(a, dtype=float) + np.pi, TWO_PI) - np.pi


def polar_jacobian(enu):
    """Jacobian of (range, azimuth) w.r.t. the local ENU position, shape (..., 2, 3).

    dr/dp = p / r
    daz/dp = (n, -e, 0) / (e^2 + n^2)      since az = atan2(e, n)
    """
    enu = np.asarray(enu, dtype=float)
    e, n, u = enu[..., 0], enu[..., 1], enu[..., 2]
    g2 = e * e + n * n
    r = np.sqrt(g2 + u * u)
    jac = np.zeros(enu.shape[:-1] + (2, 3))
    jac[..., 0, 0] = e / r
    jac[..., 0, 1] = n / r
    jac[..., 0, 2] = u / r
    jac[..., 1, 0] = n / g2
    jac[..., 1, 1] = -e / g2
    return jac


class SiteGeometry:
    """The geometry of one radar antenna: its ENU frame and polar measurements.

    Positions handed in and out are ECEF unless the method name says ENU.
    """

    def __init__(self, latitude_deg: float, longitude_deg: float, height_m: float):
        self.frame = LocalFrame.from_degrees(latitude_deg, longitude_deg, height_m)
        self.origin_ecef = self.frame.origin_ecef
        self.rotation = self.frame.rotation

    def ecef_to_polar(self, xyz):
        """ECEF target position -> (slant range, azimuth, elevation) at this antenna."""
        return enu_to_polar(self.frame.ecef_to_enu(xyz))

    def polar_to_ecef(self, range_m, azimuth_rad, elevation_rad):
        return self.frame.enu_to_ecef(polar_to_enu(range_m, azimuth_rad, elevation_rad))

    def jacobian_ecef(self, xyz):
        """d(range, azimuth)/d(ECEF position), shape (..., 2, 3)."""
        return polar_jacobian(self.frame.ecef_to_enu(xyz)) @ self.rotation

    def elevation_for_height(self, range_m, azimuth_rad, height_m, iterations=6):
        """Elevation at which a beam of given slant range and azimuth reaches ``height_m``
        above the ellipsoid.

        Starts from the spherical-earth solution (law of cosines with the local radius) and
        refines by Newton's method on h(el) - height, with dh/del = (dp/del) . normal(p).
        Returns NaN where no elevation in [-pi/2, pi/2] reaches that height (for instance a
        target height above antenna + range).
        """
        r = np.asarray(range_m, dtype=float)
        az = np.asarray(azimuth_rad, dtype=float)
        h = np.asarray(height_m, dtype=float)
        r, az, h = np.broadcast_arrays(r, az, h)
        lat0 = self.frame.lat_rad
        # Gaussian mean radius of curvature at the site as the sphere's radius
        s2 = np.sin(lat0) ** 2
        m_rad = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
        n_rad = WGS84_A / np.sqrt(1 - WGS84_E2 * s2)
        radius = np.sqrt(m_rad * n_rad)
        r_site = radius + self.frame.height_m
        r_tgt = radius + h
        with np.errstate(invalid="ignore", divide="ignore"):
            sin_el = (r_tgt ** 2 - r_site ** 2 - r ** 2) / (2.0 * r_site * r)
        el = np.arcsin(np.clip(sin_el, -1.0, 1.0))
        bad = ~(np.abs(sin_el) <= 1.0)
        shape = el.shape
        r, az, h, el, bad = (np.ravel(a).copy() for a in (r, az, h, el, bad))
        # Newton steps on the points not yet converged only (most need two), and the final
        # check of the height reached only where a point did not converge: a point whose
        # last step was below 1e-12 rad is within r * 1e-12 (< 1e-6 m) of its height
        active = np.arange(el.size)
        doubtful = np.zeros(el.size, bool)
        for _ in range(iterations):
            ra, aa, ea = r[active], az[active], el[active]
            pos = self.polar_to_ecef(ra, aa, ea)
            lat, lon, hh = ecef_to_geodetic(pos)
            normal = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)],
                              axis=-1)
            dp_del = polar_to_enu(ra, aa, ea + np.pi / 2.0) @ self.rotation  # r * d(unit)/d(el)
            slope = np.sum(dp_del * normal, axis=-1)
            with np.errstate(invalid="ignore", divide="ignore"):
                step = (hh - h[active]) / slope
            finite = np.isfinite(step)
            doubtful[active[~finite]] = True
            step = np.where(finite, step, 0.0)
            el[active] = np.clip(ea - step, -np.pi / 2, np.pi / 2)
            # Newton converges quadratically from the spherical start: two steps reach
            # 1e-12 rad (um at 400 km) almost everywhere
            active = active[np.abs(step) > 1e-12]
            if active.size == 0:
                break
        check = np.flatnonzero(doubtful)
        check = np.union1d(check, active) if active.size else check
        if check.size:
            # verify: points that did not reach the height are unsolvable
            _, _, hh = ecef_to_geodetic(self.polar_to_ecef(r[check], az[check], el[check]))
            bad[check] |= np.abs(hh - h[check]) > 1e-3
        return np.where(bad, np.nan, el).reshape(shape)

    def plot_to_ecef(self, range_m, azimuth_rad, height_m):
        """Plot with reported altitude -> ECEF position (NaN where unsolvable)."""
        el = self.elevation_for_height(range_m, azimuth_rad, height_m)
        return self.polar_to_ecef(range_m, azimuth_rad, el)

    def arc_ecef(self, range_m, azimuth_rad, elevations_rad):
        """Plots without altitude: positions consistent with (range, azimuth) as the
        elevation varies. ``range_m``/``azimuth_rad`` shape (n,), ``elevations_rad``
        shape (k,) -> (n, k, 3)."""
        r = np.asarray(range_m, dtype=float)[..., None]
        az = np.asarray(azimuth_rad, dtype=float)[..., None]
        return self.polar_to_ecef(r, az, np.asarray(elevations_rad, dtype=float))


class SiteSet:
    """Several antennas at once: ``plot_to_ecef`` for plots of any of them in one
    vectorised solve (each plot with its own site), the same Newton iteration as
    ``SiteGeometry.elevation_for_height`` (same start, same steps, same checks)."""

    def __init__(self, latitude_deg, longitude_deg, height_m):
        lat = np.radians(np.asarray(latitude_deg, dtype=float))
        lon = np.radians(np.asarray(longitude_deg, dtype=float))
        self.height_m = np.asarray(height_m, dtype=float)
        self.lat_rad = lat
        self.origin_ecef = geodetic_to_ecef(lat, lon, self.height_m).reshape(-1, 3)
        self.rotation = np.array([enu_rotation(a, b) for a, b in zip(lat, lon)]).reshape(-1, 3, 3)
        s2 = np.sin(lat) ** 2
        m_rad = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
        n_rad = WGS84_A / np.sqrt(1 - WGS84_E2 * s2)
        self.radius = np.sqrt(m_rad * n_rad)          # Gaussian mean radius at each site

    @classmethod
    def of(cls, sites):
        return cls([s.latitude_deg for s in sites], [s.longitude_deg for s in sites],
                   [s.height_m for s in sites])

    def _to_ecef(self, site, enu):
        return np.einsum("ni,nij->nj", enu, self.rotation[site]) + self.origin_ecef[site]

    def elevation_for_height(self, site, range_m, azimuth_rad, height_m, iterations=6):
        """Per plot (``site`` index per plot): the elevation reaching ``height_m`` above the
        ellipsoid, NaN where none does (``SiteGeometry.elevation_for_height``)."""
        site = np.asarray(site, dtype=np.int64)
        r, az, h = (np.asarray(a, dtype=float) for a in (range_m, azimuth_rad, height_m))
        radius = self.radius[site]
        r_site = radius + self.height_m[site]
        r_tgt = radius + h
        with np.errstate(invalid="ignore", divide="ignore"):
            sin_el = (r_tgt ** 2 - r_site ** 2 - r ** 2) / (2.0 * r_site * r)
        el = np.arcsin(np.clip(sin_el, -1.0, 1.0))
        bad = ~(np.abs(sin_el) <= 1.0)
        active = np.arange(el.size)
        doubtful = np.zeros(el.size, bool)
        for _ in range(iterations):
            sa, ra, aa, ea = site[active], r[active], az[active], el[active]
            pos = self._to_ecef(sa, polar_to_enu(ra, aa, ea))
            lat, lon, hh = ecef_to_geodetic(pos)
            normal = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)],
                              axis=-1)
            dp_del = np.einsum("ni,nij->nj", polar_to_enu(ra, aa, ea + np.pi / 2.0), self.rotation[sa])
            slope = np.sum(dp_del * normal, axis=-1)
            with np.errstate(invalid="ignore", divide="ignore"):
                step = (hh - h[active]) / slope
            finite = np.isfinite(step)
            doubtful[active[~finite]] = True
            step = np.where(finite, step, 0.0)
            el[active] = np.clip(ea - step, -np.pi / 2, np.pi / 2)
            active = active[np.abs(step) > 1e-12]
            if active.size == 0:
                break
        check = np.flatnonzero(doubtful)
        check = np.union1d(check, active) if active.size else check
        if check.size:
            _, _, hh = ecef_to_geodetic(self._to_ecef(site[check], polar_to_enu(r[check], az[check], el[check])))
            bad[check] |= np.abs(hh - h[check]) > 1e-3
        return np.where(bad, np.nan, el)

    def plot_to_ecef(self, site, range_m, azimuth_rad, height_m):
        """Plots with altitude (each of its own site) -> ECEF (NaN where unsolvable)."""
        site = np.asarray(site, dtype=np.int64)
        el = self.elevation_for_height(site, range_m, azimuth_rad, height_m)
        return self._to_ecef(site, polar_to_enu(range_m, azimuth_rad, el))
