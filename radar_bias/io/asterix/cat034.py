"""CAT034 monoradar service messages (editions 1.27-1.29): decode and encode.

Decoded into arrays (``Cat034Records``; -1 / NaN where absent):

| item | field | unit |
|---|---|---|
| I010 | ``sac``, ``sic`` | data source identifier |
| I000 | ``message_type`` | 1 north marker, 2 sector crossing, 3 geographical filtering, 4 jamming strobe, 5-7 solar storm / SSR / Mode S jamming |
| I030 | ``tod_raw`` | time of day, 1/128 s |
| I020 | ``sector_raw`` | sector azimuth, 360/2^8 deg |
| I041 | ``rotation_raw`` | antenna rotation period, 1/128 s |
| I050 | ``i050_present`` | system configuration and status (subfields framed, kept raw) |
| I060 | ``i060_present`` | system processing mode (likewise) |
| I120 | ``height_m``, ``latitude_deg``, ``longitude_deg`` | m, 180/2^23 deg |

The position of I120 is the data source's (the radar's) 3-D position in WGS-84; the
height is that of the antenna as the radar states it (in practice above mean sea level or
the ellipsoid, by site convention: ``sites`` compares it with a tolerance).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_bias.io.asterix.blocks import (Blocks, Layout, Uap, compound, explicit, fixed, layout,
                                          repetitive, signed, uint)
from radar_bias.io.asterix.cat048 import _be, encode_records
from radar_bias.io.asterix.errors import AsterixError

CATEGORY = 34
UAP = Uap(CATEGORY, "1.29", (
    fixed("010", 2), fixed("000", 1), fixed("030", 3), fixed("020", 1), fixed("041", 2),
    compound("050", fixed("COM", 1), None, None, fixed("PSR", 1), fixed("SSR", 1), fixed("MDS", 2)),
    compound("060", fixed("COM", 1), None, None, fixed("PSR", 1), fixed("SSR", 1), fixed("MDS", 1)),
    repetitive("070", 2), fixed("100", 8), fixed("110", 1), fixed("120", 8), fixed("090", 2),
    explicit("RE"), explicit("SP"),
))
NORTH_MARKER, SECTOR_CROSSING = 1, 2
SECTOR_LSB_DEG = 360.0 / 256.0
ROTATION_LSB_S = 1.0 / 128.0
LATLON_LSB_DEG = 180.0 / (1 << 23)


@dataclass
class Cat034Records:
    layout: Layout
    sac: np.ndarray
    sic: np.ndarray
    message_type: np.ndarray
    tod_raw: np.ndarray
    sector_raw: np.ndarray
    rotation_raw: np.ndarray
    height_m: np.ndarray
    latitude_deg: np.ndarray
    longitude_deg: np.ndarray

    def __len__(self):
        return len(self.layout)


def decode(buf, blocks: Blocks) -> Cat034Records:
    lay = layout(buf, blocks, UAP)
    at = lay.at
    minus = lambda o, v: np.where(o >= 0, v, -1)          # noqa: E731
    o010, o120 = at("010"), at("120")
    sacsic = uint(buf, o010, 2)
    here = o120 >= 0
    h = signed(uint(buf, o120, 2), 16)
    lat = signed(uint(buf, np.where(here, o120 + 2, -1), 3), 24) * LATLON_LSB_DEG
    lon = signed(uint(buf, np.where(here, o120 + 5, -1), 3), 24) * LATLON_LSB_DEG
    return Cat034Records(
        layout=lay, sac=minus(o010, sacsic >> 8), sic=minus(o010, sacsic & 0xFF),
        message_type=minus(at("000"), uint(buf, at("000"), 1)),
        tod_raw=minus(at("030"), uint(buf, at("030"), 3)),
        sector_raw=minus(at("020"), uint(buf, at("020"), 1)),
        rotation_raw=minus(at("041"), uint(buf, at("041"), 2)),
        height_m=np.where(here, h.astype(float), np.nan),
        latitude_deg=np.where(here, lat, np.nan), longitude_deg=np.where(here, lon, np.nan))


def encode(sac, sic, message_type, tod_raw, sector_raw=None, rotation_raw=None, position=None):
    """CAT034 records: ``sector_raw`` / ``rotation_raw`` as (values, present) pairs or
    None; ``position`` (height_m, latitude_deg, longitude_deg) written as I120 in every
    record when given. Returns (records bytes, lengths)."""
    tod_raw = np.asarray(tod_raw, np.int64)
    n = len(tod_raw)
    if n and (tod_raw.min() < 0 or tod_raw.max() >= 86400 * 128):
        raise AsterixError("time of day outside [0, 24 h)")
    yes = np.ones(n, bool)
    b = lambda v: np.broadcast_to(np.asarray(v, np.int64), (n,))     # noqa: E731
    cols = [(0, _be((b(sac) << 8) | b(sic), 2), yes), (1, _be(b(message_type), 1), yes),
            (2, _be(tod_raw, 3), yes)]
    if sector_raw is not None:
        values, here = sector_raw
        cols.append((3, _be(np.asarray(values, np.int64) & 0xFF, 1), np.asarray(here, bool)))
    if rotation_raw is not None:
        values, here = rotation_raw
        cols.append((4, _be(values, 2), np.asarray(here, bool)))
    if position is not None:
        h, lat, lon = position
        lat_raw = int(round(lat / LATLON_LSB_DEG)) & 0xFFFFFF
        lon_raw = int(round(lon / LATLON_LSB_DEG)) & 0xFFFFFF
        raw = ((int(round(h)) & 0xFFFF) << 48) | (lat_raw << 24) | lon_raw
        cols.append((10, np.repeat(np.frombuffer(raw.to_bytes(8, "big"), np.uint8)[None, :], n, 0), yes))
    return encode_records(cols, n)
