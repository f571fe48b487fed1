"""CAT048 monoradar target reports (editions 1.2x-1.32, standard UAP): decode and encode.

Items decoded into arrays (``Cat048Records``, one row per record, raw integers in the
units of the specification; ``-1`` / NaN where the item is absent):

| item | field | unit |
|---|---|---|
| I010 | ``sac``, ``sic`` | data source identifier |
| I140 | ``tod_raw`` | time of day, 1/128 s since midnight UTC |
| I020 | ``typ`` (0 no detection, 1 PSR, 2 SSR, 3 SSR+PSR, 4 Mode S all-call, 5 Mode S roll-call, 6/7 all-call/roll-call + PSR), ``i020`` (first octet: SIM RDP SPI RAB) | |
| I040 | ``rho_raw``, ``theta_raw`` | 1/256 NM, 360/2^16 deg |
| I070 | ``mode3a`` (the 12-bit code, as an integer), ``mode3a_flags`` (V G L) | |
| I090 | ``fl_raw`` (signed 14 bits), ``fl_flags`` (V G) | 1/4 FL |
| I130 | ``srl``, ``srr``, ``sam``, ``prl``, ``pam``, ``rpd``, ``apd`` | 360/2^13 deg, count, dBm, 360/2^13 deg, dBm, 1/256 NM, 360/2^14 deg |
| I220 | ``address`` | 24-bit ICAO address |
| I240 | ``callsign`` | 8 characters of 6 bits |
| I161 | ``track_number`` | 12 bits |

Every other item of the UAP is framed (its bytes are kept and skipped) but not decoded.
``encode`` writes records of the items a simulator has (I010, I140, I020, I040, I070,
I090, I130, I220, I161); ``patch_polar_time`` rewrites I040 and I140 of existing records
in place, every other byte as it was (what ``asterix_out`` sends).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_bias.io.asterix.blocks import (Blocks, Layout, Uap, compound, explicit, extended, fixed,
                                          layout, repetitive, signed, subfield_offsets, uint)
from radar_bias.io.asterix.errors import AsterixError

CATEGORY = 48
I130 = compound("130", fixed("SRL", 1), fixed("SRR", 1), fixed("SAM", 1), fixed("PRL", 1),
                fixed("PAM", 1), fixed("RPD", 1), fixed("APD", 1))
UAP = Uap(CATEGORY, "1.31", (
    fixed("010", 2), fixed("140", 3), extended("020"), fixed("040", 4), fixed("070", 2),
    fixed("090", 2), I130,
    fixed("220", 3), fixed("240", 6), repetitive("250", 8), fixed("161", 2), fixed("042", 4),
    fixed("200", 4), extended("170"),
    fixed("210", 4), extended("030"), fixed("080", 2), fixed("100", 4), fixed("110", 2),
    compound("120", fixed("CAL", 2), repetitive("RDS", 6)), fixed("230", 2),
    fixed("260", 7), fixed("055", 1), fixed("050", 2), fixed("065", 1), fixed("060", 2),
    explicit("SP"), explicit("RE"),
))

TOD_LSB_S = 1.0 / 128.0
RHO_LSB_NM = 1.0 / 256.0
THETA_LSB_DEG = 360.0 / 65536.0
FL_LSB = 0.25
SRL_LSB_DEG = 360.0 / 8192.0
APD_LSB_DEG = 360.0 / 16384.0
TOD_MODULUS = 86400 * 128
TYP_NAMES = ("no detection", "PSR", "SSR", "SSR+PSR", "Mode S all-call", "Mode S roll-call",
             "Mode S all-call+PSR", "Mode S roll-call+PSR")
# 6-bit character set of I240 (ICAO Annex 10): 1-26 letters, 32 space, 48-57 digits; the
# other codes are unassigned (shown as space)
_IA5 = np.full(64, ord(" "), np.uint8)
_IA5[1:27] = np.frombuffer(b"ABCDEFGHIJKLMNOPQRSTUVWXYZ", np.uint8)
_IA5[48:58] = np.frombuffer(b"0123456789", np.uint8)
I130_FIELDS = ("srl", "srr", "sam", "prl", "pam", "rpd", "apd")


@dataclass
class Cat048Records:
    """Decoded CAT048 records as parallel arrays (module docstring); ``layout`` locates
    every item in the buffer they came from."""

    layout: Layout
    sac: np.ndarray
    sic: np.ndarray
    tod_raw: np.ndarray
    typ: np.ndarray
    i020: np.ndarray
    rho_raw: np.ndarray
    theta_raw: np.ndarray
    mode3a: np.ndarray
    mode3a_flags: np.ndarray
    fl_raw: np.ndarray
    fl_flags: np.ndarray
    srl: np.ndarray
    srr: np.ndarray
    sam: np.ndarray
    prl: np.ndarray
    pam: np.ndarray
    rpd: np.ndarray
    apd: np.ndarray
    address: np.ndarray
    callsign: np.ndarray
    track_number: np.ndarray

    def __len__(self):
        return len(self.layout)

    @property
    def has_time(self):
        return self.tod_raw >= 0

    @property
    def has_polar(self):
        return self.rho_raw >= 0


def decode(buf, blocks: Blocks) -> Cat048Records:
    """Decode every record of the CAT048 ``blocks`` in padded ``buf`` (blocks.padded)."""
    lay = layout(buf, blocks, UAP)
    at = lay.at
    o010, o140, o020, o040 = at("010"), at("140"), at("020"), at("040")
    o070, o090, o220, o240, o161 = at("070"), at("090"), at("220"), at("240"), at("161")
    minus = lambda o, v: np.where(o >= 0, v, -1)          # noqa: E731
    sacsic = uint(buf, o010, 2)
    i020 = minus(o020, uint(buf, o020, 1))
    polar = uint(buf, o040, 4)
    m3a = uint(buf, o070, 2)
    fl = uint(buf, o090, 2)
    sub = subfield_offsets(buf, at("130"), I130)
    i130 = {}
    for j, name in enumerate(I130_FIELDS):
        v = uint(buf, sub[:, j], 1)
        if name in ("sam", "pam", "rpd", "apd"):
            v = signed(v, 8)
        i130[name] = np.where(sub[:, j] >= 0, v.astype(float), np.nan)
    callsign = _callsigns(uint(buf, o240, 6), o240 >= 0)
    return Cat048Records(
        layout=lay,
        sac=minus(o010, sacsic >> 8), sic=minus(o010, sacsic & 0xFF),
        tod_raw=minus(o140, uint(buf, o140, 3)),
        typ=minus(o020, i020 >> 5), i020=i020,
        rho_raw=minus(o040, polar >> 16), theta_raw=minus(o040, polar & 0xFFFF),
        mode3a=minus(o070, m3a & 0x0FFF), mode3a_flags=minus(o070, m3a >> 13),
        fl_raw=np.where(o090 >= 0, signed(fl & 0x3FFF, 14), -(1 << 20)), fl_flags=minus(o090, fl >> 14),
        address=minus(o220, uint(buf, o220, 3)), callsign=callsign,
        track_number=minus(o161, uint(buf, o161, 2) & 0x0FFF),
        **i130)


def _callsigns(cs, here):
    """I240's 48 bits -> (n,) bytes strings of up to 8 characters (b"" where absent)."""
    chars = np.stack([(cs >> (42 - 6 * k)) & 63 for k in range(8)], axis=1)
    text = np.ascontiguousarray(_IA5[chars]).view("S8").ravel()
    return np.where(here, np.char.rstrip(text), b"")


def octal(code) -> np.ndarray:
    """Mode 3/A codes as their usual 4-digit octal strings."""
    return np.array([f"{int(c):04o}" if c >= 0 else "" for c in np.asarray(code)])


# ---------------------------------------------------------------------------------------
# encoding
def _be(values, nbytes):
    """(n, nbytes) big-endian bytes of unsigned integers."""
    v = np.asarray(values, np.int64)
    return np.stack([(v >> (8 * (nbytes - 1 - k))) & 0xFF for k in range(nbytes)], axis=1).astype(np.uint8)


def encode_records(columns, n: int):
    """Records from item columns: ``columns`` is a list of (frn index, (n, size) uint8
    bytes, (n,) presence) in FRN order. Returns (concatenated records, record lengths).

    Each record is its FSPEC (as many bytes as its highest present FRN needs, FX set on
    all but the last) then its present items; built as one (n, width) byte matrix and a
    mask of the bytes each record has, so the concatenation is ``matrix[mask]``."""
    top_frn = max(c[0] for c in columns) if columns else 0
    nfs = top_frn // 7 + 1
    bits = np.zeros((n, nfs), np.int64)
    highest = np.full(n, -1, np.int64)
    for k, _, here in columns:
        bits[:, k // 7] |= np.where(here, 1 << (7 - k % 7), 0)
        highest = np.where(here, k // 7, highest)
    if (highest < 0).any():
        raise AsterixError("a record with no item")
    fspec_mask = np.arange(nfs)[None, :] <= highest[:, None]
    fx = np.arange(nfs)[None, :] < highest[:, None]
    fspec = (bits | fx).astype(np.uint8)
    mats, masks = [fspec], [fspec_mask]
    for _, data, here in columns:
        mats.append(data)
        masks.append(np.repeat(np.asarray(here, bool)[:, None], data.shape[1], axis=1))
    mat, mask = np.concatenate(mats, axis=1), np.concatenate(masks, axis=1)
    return mat[mask].tobytes(), mask.sum(axis=1)


def encode(sac, sic, tod_raw, rho_raw, theta_raw, typ, fl_raw=None, address=None,
           track_number=None, mode3a=None, rpd=None, apd=None):
    """CAT048 records (not yet in blocks) from raw item values; ``fl_raw`` may hold
    ``None``-like entries as any value with ``fl_present`` False: pass masked arrays as
    (values, present) pairs for the optional items. Returns (records bytes, lengths)."""
    n = len(tod_raw)
    tod_raw = np.asarray(tod_raw, np.int64)
    rho_raw = np.asarray(rho_raw, np.int64)
    theta_raw = np.asarray(theta_raw, np.int64)
    if n and (tod_raw.min() < 0 or tod_raw.max() >= TOD_MODULUS):
        raise AsterixError("time of day outside [0, 24 h)")
    if n and (rho_raw.min() < 0 or rho_raw.max() > 0xFFFF):
        raise AsterixError("rho outside [0, 256 NM)")
    yes = np.ones(n, bool)
    sacsic = (np.broadcast_to(np.asarray(sac, np.int64), (n,)) << 8) | np.broadcast_to(np.asarray(sic, np.int64), (n,))
    cols = [(0, _be(sacsic, 2), yes), (1, _be(tod_raw, 3), yes),
            (2, _be(np.broadcast_to(np.asarray(typ, np.int64), (n,)) << 5, 1), yes),
            (3, _be((rho_raw << 16) | (theta_raw & 0xFFFF), 4), yes)]
    if mode3a is not None:
        values, here = mode3a
        cols.append((4, _be(np.asarray(values, np.int64) & 0x0FFF, 2), np.asarray(here, bool)))
    if fl_raw is not None:
        values, here = fl_raw
        values = np.asarray(values, np.int64)
        if np.any(here & ((values < -(1 << 13)) | (values >= (1 << 13)))):
            raise AsterixError("flight level outside the 14 bits of I090")
        cols.append((5, _be(values & 0x3FFF, 2), np.asarray(here, bool)))
    if rpd is not None or apd is not None:
        # I130 with the RPD and APD subfields: primary 0b00000110, then the two bytes
        r_values, here = rpd
        a_values, _ = apd
        data = np.stack([np.full(n, 0x06, np.uint8), (np.asarray(r_values, np.int64) & 0xFF).astype(np.uint8),
                         (np.asarray(a_values, np.int64) & 0xFF).astype(np.uint8)], axis=1)
        cols.append((6, data, np.asarray(here, bool)))
    if address is not None:
        values, here = address
        cols.append((7, _be(values, 3), np.asarray(here, bool)))
    if track_number is not None:
        values, here = track_number
        cols.append((10, _be(np.asarray(values, np.int64) & 0x0FFF, 2), np.asarray(here, bool)))
    return encode_records(cols, n)


def patch_polar_time(records: bytearray, o140, o040, tod_raw, rho_raw, theta_raw) -> None:
    """Write new I140 and I040 values into ``records`` at the items' offsets (one per row),
    in place: every other byte stays as it was."""
    buf = np.frombuffer(records, np.uint8)
    for offs, values, nbytes in ((o140, tod_raw, 3), (o040, (np.asarray(rho_raw, np.int64) << 16)
                                                      | np.asarray(theta_raw, np.int64), 4)):
        data = _be(values, nbytes)
        idx = np.asarray(offs, np.int64)[:, None] + np.arange(nbytes)[None, :]
        buf[idx] = data


def reencode(records: bytes, record_end, time_s, range_m, azimuth_rad):
    """The records with I140, I040 rewritten from corrected (UNIX time, slant range,
    azimuth) rows, every other byte as received: (bytes, {"range_clipped": n, "no_item": n}).

    rho = round(range / 1852 m * 256) (clipped to the 16 bits of I040), theta =
    round(azimuth / 2 pi * 2^16) mod 2^16, time of day = round((t mod 86400 s) * 128)
    mod 86400 * 128: a decoded value re-encodes to the same bytes."""
    from radar_bias.io.asterix.blocks import Blocks, padded
    ends = np.asarray(record_end, np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    buf = padded(records)
    lay = layout(buf, Blocks(np.full(len(ends), CATEGORY, np.uint8), starts - 3, ends,
                             np.zeros(len(ends), np.int64)), UAP)
    counts = {"range_clipped": 0, "no_item": 0, "malformed": int(sum(lay.rejects.values()))}
    if len(lay) != len(ends):
        raise AsterixError(f"{len(ends) - len(lay)} of {len(ends)} records do not parse")
    o140, o040 = lay.at("140"), lay.at("040")
    both = (o140 >= 0) & (o040 >= 0)
    counts["no_item"] = int(np.count_nonzero(~both))
    t = np.asarray(time_s, float)
    tod = np.round(np.mod(t, 86400.0) * 128).astype(np.int64) % TOD_MODULUS
    rho = np.round(np.asarray(range_m, float) / 1852.0 * 256.0)
    clipped = (rho < 0) | (rho > 0xFFFF) | ~np.isfinite(rho)
    counts["range_clipped"] = int(np.count_nonzero(clipped & both))
    rho = np.clip(np.nan_to_num(rho, nan=0.0), 0, 0xFFFF).astype(np.int64)
    theta = np.round(np.asarray(azimuth_rad, float) / (2 * np.pi) * 65536.0).astype(np.int64) % 65536
    out = bytearray(records)
    patch_polar_time(out, o140[both], o040[both], tod[both], rho[both], theta[both])
    return bytes(out), counts
