"""A simulated scenario as an ASTERIX feed: CAT048 plots and CAT034 sector crossings.

``scenario_datagrams(scenario)`` turns every radar's reported plots into the datagrams a
radar would send: per antenna sector (the simulator's sectors, the bag's PlotBatches) the
sector's plots as CAT048 records (I010, I140, I020, I040, I090 where the plot has an
altitude, I220 where it has an address) in data blocks of at most ``max_datagram_bytes``,
then a CAT034 sector crossing (a north marker for sector 0) halfway between the sector's
last plot and the next sector's first (at least one 1/128 s tick after the last), each datagram stamped just after its newest time.
Radar i is SAC ``sac`` / SIC ``first_sic + i``; ``sites_document`` gives the sites file
that maps them back (positions, noise, scan periods of the scenario).

Quantisation of the items (what an ASTERIX round trip costs): range 1/256 NM (7.2 m),
azimuth 360/2^16 deg (0.0055 deg), time 1/128 s, altitude 1/4 FL (7.62 m); each error is
uniform within half a step (sigma = step / sqrt 12: 2.1 m, 0.0016 deg, 2.3 ms, 2.2 m).
Plots beyond 256 NM (the range of I040) are left out and counted.

``write_block_file`` / ``write_pcap_file`` write the feed; ``send`` plays it over UDP.
"""
from __future__ import annotations

import math
import time

import numpy as np

from radar_bias.io.asterix import cat034, cat048
from radar_bias.io.asterix.blocks import write_blocks
from radar_bias.io.asterix.pcap import write_pcap
from radar_bias.io.asterix.stream import FL_M
from radar_bias.io.asterix.udp import datagrams_of_blocks

MAX_RHO_M = 0xFFFF / 256.0 * 1852.0
LATENCY_S = 0.01                    # a datagram leaves this long after its newest plot


def _tod_raw(t):
    return np.round(np.mod(np.asarray(t, float), 86400.0) * 128).astype(np.int64) % cat048.TOD_MODULUS


def scenario_datagrams(scenario, sac: int = 0, first_sic: int = 1, max_datagram_bytes: int = 1400):
    """[(send time UNIX s, datagram bytes)] of every radar, in time order; and a count of
    the plots left out ({"beyond_256_nm": n})."""
    out, dropped = [], 0
    plots = scenario.plots
    for i, site in enumerate(scenario.sites):
        sic = first_sic + i
        slices = list(scenario.sector_slices(i))
        sectors = [int(scenario.sector_index[a]) for a, _ in slices]
        for k, (a, b) in enumerate(slices):
            part = plots.select(slice(a, b))
            keep = part.range_m < MAX_RHO_M
            dropped += int(np.count_nonzero(~keep))
            part = part.select(keep)
            if len(part):
                has_alt = np.isfinite(part.altitude_m)
                has_addr = part.target_address > 0
                typ = np.where(has_addr, 5, 2) if site.reports_altitude else np.ones(len(part), np.int64)
                fl = np.round(np.where(has_alt, part.altitude_m, 0.0) / FL_M * 4).astype(np.int64)
                records, lengths = cat048.encode(
                    sac, sic, _tod_raw(part.time_s), np.round(part.range_m / 1852.0 * 256).astype(np.int64),
                    np.round(part.azimuth_rad / (2 * math.pi) * 65536).astype(np.int64) % 65536, typ,
                    fl_raw=(fl, has_alt), address=(part.target_address, has_addr),
                    track_number=(part.track_number, part.track_number > 0))
                blocks = write_blocks(48, records, np.cumsum(lengths), max_datagram_bytes)
                stamp = float(part.time_s.max()) + LATENCY_S
                out += [(stamp, d) for d in datagrams_of_blocks(blocks, max_datagram_bytes)]
            last_t = float(plots.time_s[b - 1])
            nxt = float(plots.time_s[slices[k + 1][0]]) if k + 1 < len(slices) else last_t + 1e-3
            cross_t = 0.5 * (last_t + nxt)
            next_sector = sectors[k + 1] if k + 1 < len(slices) else sectors[k] + 1
            s = next_sector % scenario.sectors_per_scan
            mtype = cat034.NORTH_MARKER if s == 0 else cat034.SECTOR_CROSSING
            # the crossing's time of day one tick after the sector's last plot at least, so that
            # the quantised times still put every plot on its side
            q_last, q_next = _tod_raw([last_t])[0], _tod_raw([nxt])[0]
            q_cross = int(np.clip(_tod_raw([cross_t])[0], q_last + 1, max(q_last + 1, q_next)))
            rec, lens = cat034.encode(sac, sic, mtype, [q_cross % cat048.TOD_MODULUS],
                                      sector_raw=([round(256 * s / scenario.sectors_per_scan) % 256], [True]),
                                      rotation_raw=([round(site.scan_period_s * 128)], [True]))
            out.append((max(cross_t, last_t) + LATENCY_S, write_blocks(34, rec, np.cumsum(lens))[0]))
    out.sort(key=lambda x: x[0])
    return out, {"beyond_256_nm": dropped}


def sites_document(scenario, sac: int = 0, first_sic: int = 1) -> dict:
    """The sites file of a scenario's feed (radar_bias/io/asterix/sites.py layout)."""
    return {"sites": [{"sac": sac, "sic": first_sic + i, "radar_id": s.radar_id,
                       "latitude_deg": float(s.latitude_deg), "longitude_deg": float(s.longitude_deg),
                       "height_m": float(s.height_m), "range_sigma_m": float(s.range_sigma_m),
                       "azimuth_sigma_rad": float(s.azimuth_sigma_rad),
                       "scan_period_s": float(s.scan_period_s),
                       "reports_altitude": bool(s.reports_altitude)}
                      for i, s in enumerate(scenario.sites)]}


def write_block_file(path, datagrams) -> int:
    with open(path, "wb") as fh:
        for _, d in datagrams:
            fh.write(d)
    return len(datagrams)


def write_pcap_file(path, datagrams, dst=("127.0.0.1", 8600)) -> int:
    return write_pcap(path, [t for t, _ in datagrams], [d for _, d in datagrams], dst=dst)


def send(sock, destination, datagrams, rate: float = 1.0, max_datagrams: int | None = None,
         max_seconds: float | None = None, fastest_gap_s: float = 2e-4) -> int:
    """Send (time, payload) datagrams to ``destination`` on ``sock``: at ``rate`` x real time
    (their times relative to the first), or as fast as possible with ``rate`` 0 (a
    ``fastest_gap_s`` pause between datagrams, so that a receiver's buffer keeps up).
    Stops after ``max_datagrams`` or ``max_seconds``. Returns the number sent."""
    if not datagrams:
        return 0
    t0_data, t0 = datagrams[0][0], time.monotonic()
    n = 0
    for t, payload in datagrams:
        if max_datagrams is not None and n >= max_datagrams:
            break
        now = time.monotonic()
        if max_seconds is not None and now - t0 > max_seconds:
            break
        if rate > 0:
            wait = (t - t0_data) / rate - (now - t0)
            if wait > 0:
                time.sleep(wait)
        elif fastest_gap_s > 0:
            time.sleep(fastest_gap_s)
        sock.sendto(payload, destination)
        n += 1
    return n
