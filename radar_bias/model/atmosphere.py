"""Pressure altitude: what a Mode C/S transponder reports, and its relation to the height
above the WGS-84 ellipsoid on a given day.

A transponder reports **pressure altitude** H_p: the altitude at which the ICAO standard
atmosphere (ISA, ICAO Doc 7488) has the static pressure the aircraft measures, referred to
1013.25 hPa, quantised to 100 ft (Mode C, Gillham code) or 25 ft (Mode S). It is a
geopotential altitude of the *standard* atmosphere, not a height of the real one.

ISA (geopotential altitude H, layers with base H_b, base temperature T_b, base pressure
p_b and lapse rate beta = dT/dH):

    T_isa(H) = T_b + beta (H - H_b)
    p(H)     = p_b (T_isa(H) / T_b) ^ (-g0 / (beta R))         beta != 0
    p(H)     = p_b exp(-g0 (H - H_b) / (R T_b))                beta = 0

with p0 = 101325 Pa, T0 = 288.15 K, beta = -6.5 K/km up to 11 km, 0 to 20 km, +1 K/km to
32 km, g0 = 9.80665 m/s^2, R = 287.05287 J/(kg K).

**The day** (``Atmosphere``): the pressure at mean sea level ``qnh_hpa`` (the BADA
convention: p(MSL) = QNH), a temperature deviation ``isa_deviation_k`` = dT uniform in
pressure altitude (T(H_p) = T_isa(H_p) + dT) and the geoid undulation ``geoid_undulation_m``
= N (height of mean sea level above the ellipsoid). Hydrostatic balance dp = -rho g0 dH
with rho = p / (R T) gives the hypsometric relation between the true geopotential altitude
H and the pressure altitude of the same pressure:

    dH / dH_p = T(H_p) / T_isa(H_p) = 1 + dT / T_isa(H_p)

so, integrating from mean sea level (where H = 0 and H_p = H_p0 = ISA altitude of QNH):

    H(H_p) = (H_p - H_p0) + dT [F(H_p) - F(H_p0)],   F(H_p) = int_0^H_p dH' / T_isa(H')
    F = ln(T_isa(H_p) / T_b) / beta + F(H_b)          in a layer with beta != 0
    F = (H_p - H_b) / T_b + F(H_b)                    in an isothermal layer

Warm air (dT > 0) and high pressure (QNH > 1013.25 hPa, H_p0 < 0) both put an aircraft
higher than its pressure altitude says: at FL350 on a day with QNH 1030 hPa and dT = +15 K
the geometric height is about 800 m above the pressure altitude. The geometric height
above mean sea level z follows from the geopotential H with the ISA earth radius
r0 = 6,356,766 m, z = r0 H / (r0 - H) (about 19 m at 11 km), and the height above the
ellipsoid is h = z + N.

The inverse (``Atmosphere.pressure_altitude_m``: ellipsoid height -> pressure altitude)
solves H(H_p) = H by Newton's method on the monotonic, C1 function above (converges to
well below a millimetre in four steps). Above 32 km (no aircraft) the last layer is
extended. Everything is vectorised.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FEET = 0.3048
G0 = 9.80665                 # m/s^2, standard gravity
R_AIR = 287.05287            # J/(kg K), specific gas constant of dry air (ISA)
P0_PA = 101_325.0
T0_K = 288.15
R0_EARTH_M = 6_356_766.0     # ISA earth radius for geopotential <-> geometric
MODE_C_STEP_M = 100 * FEET   # Gillham code
MODE_S_STEP_M = 25 * FEET

# ISA layers up to 32 km: base geopotential altitude (m), lapse rate (K/m)
_LAYER_BASE_M = np.array([-5_000.0, 11_000.0, 20_000.0])
_LAYER_LAPSE = np.array([-0.0065, 0.0, 0.001])


def _layer_tables():
    """Base temperature, pressure and F(H_b) of each layer, computed from H = 0 up and
    down (the first layer extends below sea level with the tropospheric lapse rate)."""
    t_base = np.empty(3)
    p_base = np.empty(3)
    f_base = np.empty(3)
    t_base[0] = T0_K + _LAYER_LAPSE[0] * (_LAYER_BASE_M[0] - 0.0)
    p_base[0] = P0_PA * (t_base[0] / T0_K) ** (-G0 / (_LAYER_LAPSE[0] * R_AIR))
    f_base[0] = np.log(t_base[0] / T0_K) / _LAYER_LAPSE[0]   # F(0) = 0
    for k in (1, 2):
        h0, h1, beta = _LAYER_BASE_M[k - 1], _LAYER_BASE_M[k], _LAYER_LAPSE[k - 1]
        t1 = t_base[k - 1] + beta * (h1 - h0)
        t_base[k] = t1
        if beta != 0.0:
            p_base[k] = p_base[k - 1] * (t1 / t_base[k - 1]) ** (-G0 / (beta * R_AIR))
            f_base[k] = f_base[k - 1] + np.log(t1 / t_base[k - 1]) / beta
        else:
            p_base[k] = p_base[k - 1] * np.exp(-G0 * (h1 - h0) / (R_AIR * t_base[k - 1]))
            f_base[k] = f_base[k - 1] + (h1 - h0) / t_base[k - 1]
    return t_base, p_base, f_base


_T_BASE, _P_BASE, _F_BASE = _layer_tables()


def _layer(h):
    return np.clip(np.searchsorted(_LAYER_BASE_M, h, side="right") - 1, 0, 2)


def isa_temperature_k(geopotential_m):
    """ISA temperature (K) at a geopotential altitude: T_b + beta (H - H_b)."""
    h = np.asarray(geopotential_m, dtype=float)
    k = _layer(h)
    return _T_BASE[k] + _LAYER_LAPSE[k] * (h - _LAYER_BASE_M[k])


def isa_pressure_pa(geopotential_m):
    """ISA static pressure (Pa) at a geopotential altitude (module docstring)."""
    h = np.asarray(geopotential_m, dtype=float)
    k = _layer(h)
    beta = _LAYER_LAPSE[k]
    t = _T_BASE[k] + beta * (h - _LAYER_BASE_M[k])
    safe_beta = np.where(beta != 0.0, beta, 1.0)
    power = _P_BASE[k] * (t / _T_BASE[k]) ** (-G0 / (safe_beta * R_AIR))
    expo = _P_BASE[k] * np.exp(-G0 * (h - _LAYER_BASE_M[k]) / (R_AIR * _T_BASE[k]))
    return np.where(beta != 0.0, power, expo)


def isa_pressure_altitude_m(pressure_pa):
    """Pressure altitude (geopotential m in ISA) of a static pressure: inverse of
    ``isa_pressure_pa``, T = T_b (p / p_b) ^ (-beta R / g0), H = H_b + (T - T_b) / beta
    (isothermal layer: H = H_b - R T_b ln(p / p_b) / g0)."""
    p = np.asarray(pressure_pa, dtype=float)
    # layers by pressure: bases are decreasing in pressure
    k = np.clip(np.searchsorted(-_P_BASE, -p, side="right") - 1, 0, 2)
    beta = _LAYER_LAPSE[k]
    safe_beta = np.where(beta != 0.0, beta, 1.0)
    t = _T_BASE[k] * (p / _P_BASE[k]) ** (-safe_beta * R_AIR / G0)
    h_power = _LAYER_BASE_M[k] + (t - _T_BASE[k]) / safe_beta
    h_iso = _LAYER_BASE_M[k] - R_AIR * _T_BASE[k] * np.log(p / _P_BASE[k]) / G0
    return np.where(beta != 0.0, h_power, h_iso)


def _f_integral(hp):
    """F(H_p) = int_0^H_p dH / T_isa(H) (1/K * m), piecewise closed form."""
    k = _layer(hp)
    beta = _LAYER_LAPSE[k]
    t = _T_BASE[k] + beta * (hp - _LAYER_BASE_M[k])
    safe_beta = np.where(beta != 0.0, beta, 1.0)
    inside = np.where(beta != 0.0, np.log(t / _T_BASE[k]) / safe_beta,
                      (hp - _LAYER_BASE_M[k]) / _T_BASE[k])
    return _F_BASE[k] + inside


def height_per_isa_kelvin_m(pressure_altitude_m):
    """F(H_p) = int_0^H_p dH / T_isa(H): metres of true altitude per kelvin of ISA
    deviation at a pressure altitude (about 35 m/K at FL330), the shape of the
    temperature term of the hypsometric relation (module docstring)."""
    return _f_integral(np.asarray(pressure_altitude_m, dtype=float))


def geopotential_from_geometric(z_m):
    """Geopotential altitude H = r0 z / (r0 + z) of a geometric height above MSL z."""
    z = np.asarray(z_m, dtype=float)
    return R0_EARTH_M * z / (R0_EARTH_M + z)


def geometric_from_geopotential(h_m):
    """Geometric height above MSL z = r0 H / (r0 - H) of a geopotential altitude H."""
    h = np.asarray(h_m, dtype=float)
    return R0_EARTH_M * h / (R0_EARTH_M - h)


def quantise_altitude(altitude_m, step_m):
    """Round to the nearest multiple of ``step_m`` (Mode C 100 ft, Mode S 25 ft); a step
    of 0 leaves the values unchanged."""
    a = np.asarray(altitude_m, dtype=float)
    return np.round(a / step_m) * step_m if step_m > 0 else a


@dataclass(frozen=True)
class Atmosphere:
    """The day's atmosphere, as far as pressure altitude is concerned (module docstring).

    ``qnh_hpa``: pressure at mean sea level; ``isa_deviation_k``: temperature minus ISA
    temperature at the same pressure, uniform; ``geoid_undulation_m``: height of mean sea
    level above the WGS-84 ellipsoid (about +45 m around Paris, +50 m in the western Alps).
    The standard day (1013.25 hPa, 0 K, 0 m) makes pressure altitude the ISA geopotential
    altitude of the ellipsoid height.
    """

    qnh_hpa: float = 1013.25
    isa_deviation_k: float = 0.0
    geoid_undulation_m: float = 0.0

    def __post_init__(self):
        if not 800.0 <= self.qnh_hpa <= 1100.0:
            raise ValueError(f"qnh_hpa {self.qnh_hpa} outside [800, 1100]")
        if not -60.0 <= self.isa_deviation_k <= 60.0:
            raise ValueError(f"isa_deviation_k {self.isa_deviation_k} outside [-60, 60]")
        if not -150.0 <= self.geoid_undulation_m <= 150.0:
            raise ValueError(f"geoid_undulation_m {self.geoid_undulation_m} outside [-150, 150]")

    @property
    def msl_pressure_altitude_m(self) -> float:
        """H_p0: the pressure altitude of mean sea level, the ISA altitude of QNH
        (about -8.3 m per hPa above 1013.25)."""
        return float(isa_pressure_altitude_m(100.0 * self.qnh_hpa))

    def geopotential_of_pressure_altitude(self, pressure_altitude_m):
        """True geopotential altitude above MSL H(H_p) (module docstring)."""
        hp = np.asarray(pressure_altitude_m, dtype=float)
        hp0 = self.msl_pressure_altitude_m
        return (hp - hp0) + self.isa_deviation_k * (_f_integral(hp) - _f_integral(np.asarray(hp0)))

    def height_m(self, pressure_altitude_m):
        """Height above the ellipsoid of a pressure altitude: h = z(H(H_p)) + N."""
        return geometric_from_geopotential(self.geopotential_of_pressure_altitude(pressure_altitude_m)) \
            + self.geoid_undulation_m

    def pressure_altitude_m(self, height_m):
        """Pressure altitude (what an ideal altimeter at 1013.25 hPa reads) of a height
        above the ellipsoid: Newton's method on H(H_p) = H, dH/dH_p = 1 + dT / T_isa(H_p)."""
        h = np.asarray(height_m, dtype=float)
        target = geopotential_from_geometric(h - self.geoid_undulation_m)
        hp = target + self.msl_pressure_altitude_m
        for _ in range(6):
            resid = self.geopotential_of_pressure_altitude(hp) - target
            hp = hp - resid / (1.0 + self.isa_deviation_k / isa_temperature_k(hp))
        return hp

    def to_dict(self) -> dict:
        return {"qnh_hpa": self.qnh_hpa, "isa_deviation_k": self.isa_deviation_k,
                "geoid_undulation_m": self.geoid_undulation_m}


STANDARD_DAY = Atmosphere()
