"""CAT021 ADS-B target reports (edition 2.1 UAP; later 2.x editions decode where their
items agree): decode the items a reference needs.

Decoded into arrays (``Cat021Records``; -1 / NaN where absent):

| item | field | unit |
|---|---|---|
| I010 | ``sac``, ``sic`` | data source identifier |
| I040 | ``i040`` | target report descriptor, first octet (ATP ARC RC RAB) |
| I071 / I073 | ``tod_raw`` | time of applicability / of message reception of position, 1/128 s (I071, else I073) |
| I130 | ``latitude_deg``, ``longitude_deg`` | position, 180/2^23 deg |
| I131 | (preferred when present) | high-resolution position, 180/2^30 deg |
| I140 | ``geometric_height_ft`` | 6.25 ft |
| I145 | ``flight_level`` | 1/4 FL |
| I080 | ``address`` | 24-bit ICAO address |
| I090 | ``nuc_p_nic`` | quality indicators, first octet: NUCr/NACv (3 bits), NUCp/NIC (4 bits) |
| I170 | ``callsign`` | 8 characters of 6 bits |
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_bias.io.asterix.blocks import (Blocks, Layout, Uap, compound, explicit, extended, fixed,
                                          layout, repetitive, signed, uint)
from radar_bias.io.asterix.cat048 import _callsigns

CATEGORY = 21
_1 = lambda name: fixed(name, 1)     # noqa: E731
UAP = Uap(CATEGORY, "2.1", (
    fixed("010", 2), extended("040"), fixed("161", 2), fixed("015", 1), fixed("071", 3),
    fixed("130", 6), fixed("131", 8),
    fixed("072", 3), fixed("150", 2), fixed("151", 2), fixed("080", 3), fixed("073", 3),
    fixed("074", 4), fixed("075", 3),
    fixed("076", 4), fixed("140", 2), extended("090"), fixed("210", 1), fixed("070", 2),
    fixed("230", 2), fixed("145", 2),
    fixed("152", 2), fixed("200", 1), fixed("155", 2), fixed("157", 2), fixed("160", 4),
    fixed("165", 2), fixed("077", 3),
    fixed("170", 6), fixed("020", 1),
    compound("220", fixed("WS", 2), fixed("WD", 2), fixed("TMP", 2), fixed("TRB", 1)),
    fixed("146", 2), fixed("148", 2),
    compound("110", extended("TIS"), repetitive("TID", 15)), fixed("016", 1),
    fixed("008", 1), extended("271", parts=2), fixed("132", 1), repetitive("250", 8), fixed("260", 7),
    fixed("400", 1), compound("295", *[_1(f"S{k}") for k in range(31)]),
    None, None, None, None, None, explicit("RE"), explicit("SP"),
))
POS_LSB_DEG = 180.0 / (1 << 23)
HIRES_LSB_DEG = 180.0 / (1 << 30)


@dataclass
class Cat021Records:
    layout: Layout
    sac: np.ndarray
    sic: np.ndarray
    i040: np.ndarray
    tod_raw: np.ndarray
    latitude_deg: np.ndarray
    longitude_deg: np.ndarray
    geometric_height_ft: np.ndarray
    flight_level: np.ndarray
    address: np.ndarray
    nuc_p_nic: np.ndarray
    callsign: np.ndarray

    def __len__(self):
        return len(self.layout)


def decode(buf, blocks: Blocks) -> Cat021Records:
    lay = layout(buf, blocks, UAP)
    at = lay.at
    minus = lambda o, v: np.where(o >= 0, v, -1)          # noqa: E731
    o130, o131 = at("130"), at("131")
    lat = signed(uint(buf, o130, 3), 24) * POS_LSB_DEG
    lon = signed(uint(buf, np.where(o130 >= 0, o130 + 3, -1), 3), 24) * POS_LSB_DEG
    hlat = signed(uint(buf, o131, 4), 32) * HIRES_LSB_DEG
    hlon = signed(uint(buf, np.where(o131 >= 0, o131 + 4, -1), 4), 32) * HIRES_LSB_DEG
    lat = np.where(o131 >= 0, hlat, np.where(o130 >= 0, lat, np.nan))
    lon = np.where(o131 >= 0, hlon, np.where(o130 >= 0, lon, np.nan))
    tod = np.where(at("071") >= 0, uint(buf, at("071"), 3), minus(at("073"), uint(buf, at("073"), 3)))
    o140, o145, o090, o170 = at("140"), at("145"), at("090"), at("170")
    sacsic = uint(buf, at("010"), 2)
    return Cat021Records(
        layout=lay, sac=minus(at("010"), sacsic >> 8), sic=minus(at("010"), sacsic & 0xFF),
        i040=minus(at("040"), uint(buf, at("040"), 1)), tod_raw=tod,
        latitude_deg=lat, longitude_deg=lon,
        geometric_height_ft=np.where(o140 >= 0, signed(uint(buf, o140, 2), 16) * 6.25, np.nan),
        flight_level=np.where(o145 >= 0, signed(uint(buf, o145, 2), 16) * 0.25, np.nan),
        address=minus(at("080"), uint(buf, at("080"), 3)),
        nuc_p_nic=minus(o090, uint(buf, o090, 1)),
        callsign=_callsigns(uint(buf, o170, 6), o170 >= 0))
