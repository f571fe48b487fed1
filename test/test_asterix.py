"""ASTERIX reader without the recordings: encode/decode round trips (libasterix as the
independent decoder), time of day to UNIX time, batching, sites, pcap, and bad bytes
(each defect counted under its reason; a fuzz test of 10,000 mutations)."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from radar_bias.io.asterix import blocks as B
from radar_bias.io.asterix import cat034, cat048
from radar_bias.io.asterix.errors import RECORD_REASONS, SitesError
from radar_bias.io.asterix.pcap import read_capture, write_pcap
from radar_bias.io.asterix.sites import SiteTable
from radar_bias.io.asterix.stream import AsterixDecoder, DecoderConfig, day0

SITES = SiteTable.from_dict({"sites": [{"sac": 7, "sic": 3, "radar_id": "R1", "latitude_deg": 47.0,
                                        "longitude_deg": 2.0, "height_m": 100.0}]})
DATE = "2024-05-14"


def synthetic_records(n, seed=0, t0_s=8 * 3600.0, scan_s=4.0):
    """n plots of one radar sweeping clockwise: raw item values and the encoded records."""
    rng = np.random.default_rng(seed)
    tod = np.round((t0_s + np.sort(rng.uniform(0, n * 0.05, n))) * 128).astype(np.int64)
    theta = np.round(((tod / 128.0 - t0_s) / scan_s % 1.0) * 65536).astype(np.int64) % 65536
    rho = rng.integers(100, 60000, n)
    typ = rng.choice([1, 2, 5, 7], n)
    has_fl = typ != 1
    fl = rng.integers(-40, 1600, n)
    has_addr = typ >= 4
    addr = rng.integers(1, 1 << 24, n)
    tn = rng.integers(0, 4096, n)
    rpd = rng.integers(-128, 128, n)
    apd = rng.integers(-128, 128, n)
    records, lengths = cat048.encode(7, 3, tod, rho, theta, typ, fl_raw=(fl, has_fl),
                                     address=(addr, has_addr), track_number=(tn, tn > 0),
                                     mode3a=(rng.integers(0, 4096, n), typ != 1),
                                     rpd=(rpd, typ == 7), apd=(apd, typ == 7))
    raw = dict(tod=tod, theta=theta, rho=rho, typ=typ, fl=fl, has_fl=has_fl, addr=addr,
               has_addr=has_addr, tn=tn, rpd=rpd, apd=apd)
    return raw, records, lengths


def datagrams_of(records, lengths, per_block=7, category=48):
    """Records grouped into one data block per datagram."""
    ends = np.cumsum(lengths)
    starts = ends - lengths
    out = []
    for a in range(0, len(lengths), per_block):
        b = min(a + per_block, len(lengths))
        out.append(B.write_block(category, records[starts[a]:ends[b - 1]]))
    return out


def decode_bytes(data: bytes, category_module=cat048):
    buf = B.padded(data)
    blocks = B.frame_blocks(buf, [(0, len(data))], __import__("radar_bias.io.asterix.errors",
                                                              fromlist=["Rejects"]).Rejects())
    return buf, blocks, category_module.decode(buf, blocks)


# ---------------------------------------------------------------------------------------
def test_cat048_encode_decode_round_trip():
    raw, records, lengths = synthetic_records(500)
    data = b"".join(datagrams_of(records, lengths))
    _, _, r = decode_bytes(data)
    assert len(r) == 500 and not r.layout.rejects
    np.testing.assert_array_equal(r.tod_raw, raw["tod"])
    np.testing.assert_array_equal(r.rho_raw, raw["rho"])
    np.testing.assert_array_equal(r.theta_raw, raw["theta"])
    np.testing.assert_array_equal(r.typ, raw["typ"])
    np.testing.assert_array_equal(r.fl_raw[raw["has_fl"]], raw["fl"][raw["has_fl"]])
    assert np.all(r.fl_raw[~raw["has_fl"]] < -(1 << 13))
    np.testing.assert_array_equal(np.where(raw["has_addr"], raw["addr"], -1), r.address)
    np.testing.assert_array_equal(np.where(raw["tn"] > 0, raw["tn"], -1), r.track_number)
    seven = raw["typ"] == 7
    np.testing.assert_array_equal(r.rpd[seven], raw["rpd"][seven])
    np.testing.assert_array_equal(r.apd[seven], raw["apd"][seven])
    assert np.all(np.isnan(r.rpd[~seven]))


def test_cat048_agrees_with_libasterix_on_encoded_records():
    asterix_base = pytest.importorskip("asterix.base")
    gen = pytest.importorskip("asterix.generated")
    raw, records, lengths = synthetic_records(120, seed=3)
    dgs = datagrams_of(records, lengths, per_block=5)
    data = b"".join(dgs)
    buf, blocks, r = decode_bytes(data)
    lens = B.item_lengths(buf, r.layout)
    k = 0
    for dg in dgs:
        for db in asterix_base.RawDatablock.parse(asterix_base.Bits.from_bytes(dg)):
            for rec in gen.Cat_048_1_31.cv_uap.parse(db.get_raw_records()):
                for j, item in enumerate(cat048.UAP.items):
                    theirs = rec.get_item(item.name)
                    o = r.layout.offset[k, j]
                    if theirs is None:
                        assert o < 0
                    else:
                        assert bytes(buf[o:o + lens[k, j]]) == theirs.unparse().to_bytes()
                i040 = rec.get_item("040").variation
                assert i040.get_item("RHO").variation.content.as_quantity("NM") == pytest.approx(
                    r.rho_raw[k] / 256.0)
                k += 1
    assert k == 120


def test_cat034_round_trip_and_position():
    records, lengths = cat034.encode(7, 3, [cat034.SECTOR_CROSSING, cat034.NORTH_MARKER],
                                     [100 * 128, 104 * 128], sector_raw=([32, 0], [True, True]),
                                     rotation_raw=([512, 512], [True, True]),
                                     position=(780.0, 43.571, 16.406))
    _, _, r = decode_bytes(B.write_block(34, records), cat034)
    assert list(r.message_type) == [2, 1] and list(r.sector_raw) == [32, 0]
    assert r.rotation_raw[0] * cat034.ROTATION_LSB_S == 4.0
    assert r.latitude_deg[0] == pytest.approx(43.571, abs=2.2e-5)
    assert r.longitude_deg[1] == pytest.approx(16.406, abs=2.2e-5)
    assert r.height_m[0] == 780.0


# ---------------------------------------------------------------------------------------
def _feed_all(dec, datagrams, times=None):
    items = [(d, None if times is None else float(t)) for d, t in
             zip(datagrams, times if times is not None else [None] * len(datagrams))]
    out = dec.feed(items) + dec.flush()
    return out


def test_units_and_time_from_the_date():
    raw, records, lengths = synthetic_records(300, seed=1)
    dec = AsterixDecoder(SITES, DecoderConfig(date=DATE))
    out = _feed_all(dec, datagrams_of(records, lengths))
    t = np.concatenate([b.time_s for b in out])
    r = np.concatenate([b.range_m for b in out])
    h = np.concatenate([b.altitude_m for b in out])
    order = np.argsort(raw["tod"], kind="stable")
    np.testing.assert_allclose(t, day0(DATE) + raw["tod"][order] / 128.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(r, raw["rho"][order] / 256.0 * 1852.0, rtol=1e-12)
    fl_ok = raw["has_fl"] & (raw["fl"] / 4 >= -15) & (raw["fl"] / 4 <= 1500)
    np.testing.assert_allclose(h, np.where(fl_ok, raw["fl"] * 0.25 * 30.48, np.nan)[order])
    assert np.all(np.diff(t) >= 0)
    az = np.concatenate([b.azimuth_rad for b in out])
    np.testing.assert_allclose(az, raw["theta"][order] * 2 * math.pi / 65536)


def test_midnight_rollover_with_a_date_and_with_arrival_times():
    tod = np.round(np.arange(86390.0, 86410.0, 0.25) % 86400 * 128).astype(np.int64)
    theta = (np.arange(len(tod)) * 800) % 65536
    rec, lens = cat048.encode(7, 3, tod, np.full(len(tod), 5000), theta, 5)
    dgs = datagrams_of(rec, lens, per_block=4)
    # a date: the day of the first record, then the next day after midnight
    out = _feed_all(AsterixDecoder(SITES, DecoderConfig(date=DATE)), dgs)
    t = np.concatenate([b.time_s for b in out])
    expected = day0(DATE) + np.arange(86390.0, 86410.0, 0.25)
    np.testing.assert_allclose(t, expected, atol=1e-6)
    # arrival times (pcap stamps or the receiving clock) half a second after each block
    arrival = day0(DATE) + 86390.0 + np.arange(len(dgs)) + 0.5
    out = _feed_all(AsterixDecoder(SITES, DecoderConfig()), dgs, arrival)
    np.testing.assert_allclose(np.concatenate([b.time_s for b in out]), expected, atol=1e-6)


def test_time_jump_is_rejected_and_a_real_clock_change_is_followed():
    tod = np.round(np.arange(1000.0, 1030.0, 0.5) * 128).astype(np.int64)
    tod[20] += 3600 * 128                      # one corrupt time
    tod[40:] += 7200 * 128                     # the radar's clock really moves
    theta = (np.arange(len(tod)) * 2000) % 65536
    rec, lens = cat048.encode(7, 3, tod, np.full(len(tod), 5000), theta, 5)
    dec = AsterixDecoder(SITES, DecoderConfig(date=DATE, rebase_records=5))
    out = _feed_all(dec, datagrams_of(rec, lens, per_block=3))
    n = sum(len(b) for b in out)
    # the spike and the first rebase_records - 1 records at the new time are rejected
    assert dec.rejects["time_jump"] == 1 + 4
    assert n == len(tod) - 5
    t = np.concatenate([b.time_s for b in out])
    assert np.all(np.diff(t) >= 0)


def test_batches_cut_at_cat034_sector_crossings_else_by_azimuth():
    scan = 4.0
    t = np.arange(0.0, 3 * scan, 0.05) + 3600.0
    theta = np.round(((t - 3600.0) / scan % 1.0) * 65536).astype(np.int64) % 65536
    tod = np.round(t * 128).astype(np.int64)
    rec, lens = cat048.encode(7, 3, tod, np.full(len(t), 9000), theta, 5)
    plots = datagrams_of(rec, lens, per_block=4)
    out = _feed_all(AsterixDecoder(SITES, DecoderConfig(date=DATE, sectors_per_scan=8)), plots)
    assert len(out) == 24
    for b in out:       # each batch within one eighth of the circle
        sector = np.floor(b.azimuth_rad / (2 * math.pi / 8))
        assert np.ptp(sector) == 0
    # with CAT034 sector crossings every 1 s, batches follow them instead
    cross_t = np.arange(3601.0, 3600.0 + 3 * scan, 1.0)
    srec, slens = cat034.encode(7, 3, 2, np.round(cross_t * 128).astype(np.int64))
    service = datagrams_of(srec, slens, per_block=1, category=34)
    # interleave in time order: each crossing after the plots before it
    stream, k = [], 0
    ends = np.cumsum([4] * len(plots))
    for i, p in enumerate(plots):
        stream.append(p)
        last_t = t[min(ends[i], len(t)) - 1]
        while k < len(cross_t) and cross_t[k] <= last_t:
            stream.append(service[k])
            k += 1
    stream += service[k:]
    out = _feed_all(AsterixDecoder(SITES, DecoderConfig(date=DATE, sectors_per_scan=8)), stream)
    assert len(out) == len(cross_t) + 1
    for b, edge in zip(out, cross_t):
        assert b.time_s.max() < day0(DATE) + edge


def test_records_kept_with_their_plots_and_cat034_trailer():
    raw, records, lengths = synthetic_records(60, seed=5)
    dgs = datagrams_of(records, lengths, per_block=6)
    dec = AsterixDecoder(SITES, DecoderConfig(date=DATE, keep_records=True))
    out = _feed_all(dec, dgs)
    for b in out:
        _, _, r = decode_bytes(B.write_block(48, b.records))
        assert len(r) == len(b)
        np.testing.assert_allclose(day0(DATE) + r.tod_raw / 128.0, b.time_s)
        np.testing.assert_array_equal(np.cumsum(r.layout.end - r.layout.start), b.record_end)


def test_sites_file_errors_and_cat034_position_check():
    with pytest.raises(SitesError, match="unknown keys"):
        SiteTable.from_dict({"sites": [{"sac": 1, "sic": 2, "colour": "red"}]})
    with pytest.raises(SitesError, match="given twice"):
        SiteTable.from_dict({"sites": [{"sac": 1, "sic": 2}, {"sac": 1, "sic": 2, "radar_id": "X"}]})
    with pytest.raises(SitesError, match="both latitude_deg"):
        SiteTable.from_dict({"sites": [{"sac": 1, "sic": 2, "latitude_deg": 40.0}]})
    table = SiteTable.from_dict({"sites": [{"sac": 1, "sic": 2, "radar_id": "A", "latitude_deg": 40.0,
                                            "longitude_deg": 3.0, "height_m": 50.0}]})
    assert table.check_position(1, 2, 55.0, 40.0001, 3.0) is None           # 11 m away
    warning = table.check_position(1, 2, 55.0, 40.01, 3.0)                 # 1.1 km away
    assert "1112 m" in warning and table.entry(1, 2).latitude_deg == 40.0
    table.check_position(9, 9, 780.0, 43.571, 16.406)                      # new radar from I120
    site = [s for s in table.sites() if s.radar_id == "S9_9"][0]
    assert (site.latitude_deg, site.longitude_deg, site.height_m) == (43.571, 16.406, 780.0)


def test_pcap_round_trip_and_duplicates_kept_once(tmp_path):
    raw, records, lengths = synthetic_records(40, seed=2)
    dgs = datagrams_of(records, lengths, per_block=4)
    arrival = day0(DATE) + 8 * 3600 + np.arange(len(dgs)) * 0.2
    # every datagram twice, as on two multicast channels
    times = np.repeat(arrival, 2) + np.tile([0.0, 0.0003], len(dgs))
    path = tmp_path / "x.pcap"
    write_pcap(path, times, [d for d in dgs for _ in range(2)], dst=("127.0.0.1", 8600))
    cap = read_capture(path)
    assert len(cap) == 2 * len(dgs) and cap.ports[0] == ("127.0.0.1", 8600)
    dec = AsterixDecoder(SITES, DecoderConfig())
    out = dec.feed(cap) + dec.flush()
    assert dec.rejects["duplicate_datagram"] == len(dgs)
    assert sum(len(b) for b in out) == 40


# ---------------------------------------------------------------------------------------
# bad bytes
def _decoder():
    return AsterixDecoder(SITES, DecoderConfig(date=DATE))


def test_each_defect_counted_under_its_reason_and_good_records_kept():
    raw, records, lengths = synthetic_records(30, seed=4)
    good = datagrams_of(records, lengths, per_block=3)          # 10 datagrams of 3 records
    cases = {
        "truncated_block": good[0][:-2],                          # length overruns the datagram
        "bad_block_length": bytes([48, 0, 2]) + good[0][3:],
        "unknown_category": bytes([99]) + good[0][1:],
        "fspec_without_end": B.write_block(48, b"\xff\xff\xff\xff"),
        "undefined_item": B.write_block(48, b"\x01\x01\x01\x01\x01\x00"),   # FSPEC past FRN 28
        "record_overruns_block": B.write_block(48, b"\xfe\x07\x03"),       # items need more bytes
        "empty_record": B.write_block(48, b"\x00\x00"),
    }
    for reason, bad in cases.items():
        dec = _decoder()
        out = _feed_all(dec, good[:5] + [bad] + good[5:])
        assert dec.rejects.get(reason, 0) >= 1, reason
        assert sum(len(b) for b in out) == 30, reason
    # a bad record after good ones in the same block: the good ones are kept
    block = B.write_block(48, records[:sum(lengths[:2])] + b"\xff\xff\xff")
    dec = _decoder()
    out = _feed_all(dec, [block])
    assert sum(len(b) for b in out) == 2 and dec.rejects["fspec_without_end"] == 1


def test_out_of_range_values():
    tod = np.array([1000, 2000, 86400 * 128 - 1, 3000]) * 1
    rec, lens = cat048.encode(7, 3, tod, [100, 200, 300, 400], [0, 10, 20, 30], 5,
                              fl_raw=(np.array([4000, -100, 200, 200]), np.ones(4, bool)))
    # time of day past 24 h: written by patching (the encoder refuses it)
    data = bytearray(B.write_block(48, rec))
    buf, _, r = decode_bytes(bytes(data))
    o = r.layout.at("140")[3]
    data[o:o + 3] = (86400 * 128 + 5).to_bytes(3, "big")
    dec = _decoder()
    out = _feed_all(dec, [bytes(data)])
    assert dec.rejects["time_out_of_range"] == 1
    assert dec.rejects["flight_level_out_of_range"] == 1          # -25 FL; 1000 FL and 50 FL are fine
    h = np.concatenate([b.altitude_m for b in out])
    assert len(h) == 3 and np.isnan(h).sum() == 1


def _fuzz_base(asterix_dir=None):
    """Datagrams to mutate: real blocks when the recordings are there, else encoded ones."""
    if asterix_dir is not None:
        path = asterix_dir / "barcelona-2023-05-02-0800-cat048.ast"
        data = path.read_bytes()[:40000]
        buf = B.padded(data)
        from radar_bias.io.asterix.errors import Rejects
        blocks = B.frame_blocks(buf, [(0, len(data))], Rejects())
        dgs = [data[a:e] for a, e in zip(blocks.start, blocks.end)]
        sites = SiteTable.from_dict({"sites": [{"sac": 20, "sic": 129, "latitude_deg": 41.3,
                                                "longitude_deg": 2.1}]})
        return dgs, sites, "2023-05-02"
    _, records, lengths = synthetic_records(600, seed=9)
    return datagrams_of(records, lengths, per_block=3), SITES, DATE


def _mutate(rng, dg: bytes) -> bytes:
    b = bytearray(dg)
    kind = rng.integers(7)
    if kind == 0:                                   # flip bits of a few bytes
        for _ in range(rng.integers(1, 4)):
            b[rng.integers(len(b))] ^= 1 << rng.integers(8)
    elif kind == 1:                                 # random byte values
        for _ in range(rng.integers(1, 4)):
            b[rng.integers(len(b))] = rng.integers(256)
    elif kind == 2:                                 # truncate
        b = b[:rng.integers(len(b))]
    elif kind == 3:                                 # random tail
        b += bytes(rng.integers(0, 256, rng.integers(1, 20)).astype(np.uint8))
    elif kind == 4:                                 # block length field
        n = int(rng.integers(0, 0x10000))
        b[1:3] = n.to_bytes(2, "big")
    elif kind == 5:                                 # insert or delete a byte
        i = int(rng.integers(len(b)))
        b = b[:i] + bytes([rng.integers(256)]) + b[i:] if rng.random() < 0.5 else b[:i] + b[i + 1:]
    else:                                           # the FSPEC set to random bits
        b[3] = rng.integers(256)
    return bytes(b)


def _plot_keys(batches):
    return set(zip(*(np.concatenate([getattr(x, k) for x in batches]).tolist()
                     for k in ("time_s", "range_m", "azimuth_rad")))) if batches else set()


def run_fuzz(dgs, sites, date, n_mutations=10_000, seed=12):
    rng = np.random.default_rng(seed)
    per_feed, total = 40, 0
    arrival0 = day0(date) + 8 * 3600.0
    while total < n_mutations:
        start = int(rng.integers(0, len(dgs) - per_feed))
        window = dgs[start:start + per_feed]
        bad = rng.random(per_feed) < 0.5
        fed = [(_mutate(rng, d) if m else d) for d, m in zip(window, bad)]
        # with arrival times, so that repeated payloads are de-duplicated too
        times = arrival0 + start * 0.08 + np.arange(per_feed) * 0.08
        if rng.random() < 0.2:                      # a duplicated packet
            k = int(rng.integers(per_feed))
            fed.insert(k + 1, fed[k])
            times = np.insert(times, k + 1, times[k] + 0.001)
            bad = np.insert(bad, k + 1, True)
        dec = AsterixDecoder(sites, DecoderConfig(date=date))
        out = dec.feed(list(zip(fed, times))) + dec.flush()       # no exception may escape
        total += int(bad.sum())
        # counts add up: every CAT048 record laid out is a plot or counted by reason
        n48 = dec.category_records.get(48, 0)
        plots = sum(len(b) for b in out)
        rejected = sum(dec.rejects.get(k, 0) for k in RECORD_REASONS)
        assert n48 == plots + rejected, (n48, plots, dict(dec.rejects))
        # no good record lost: every plot of the clean datagrams comes out
        clean = [d for d, m in zip(fed, bad) if not m]
        ref = AsterixDecoder(sites, DecoderConfig(date=date))
        want = _plot_keys(ref.feed(list(zip(clean, times[~bad]))) + ref.flush())
        assert want <= _plot_keys(out), len(want - _plot_keys(out))
    return total


def test_fuzz_10000_mutations_of_encoded_blocks():
    dgs, sites, date = _fuzz_base(None)
    assert run_fuzz(dgs, sites, date) >= 10_000


# ---------------------------------------------------------------------------------------
# sockets: the multicast options are checked without sending anything
class _RecordingSocket:
    """Stands in for socket.socket: records setsockopt / bind, sends nothing."""

    def __init__(self, *args):
        self.options, self.bound, self.closed, self.blocking = [], None, False, True

    def setsockopt(self, level, option, value):
        self.options.append((level, option, value))

    def bind(self, address):
        self.bound = address

    def setblocking(self, flag):
        self.blocking = flag

    def close(self):
        self.closed = True


def test_receiver_joins_the_group_on_the_interface():
    import socket
    from radar_bias.io.asterix.udp import open_receiver
    sock = open_receiver("232.1.1.31", 21131, "10.1.2.3", socket_factory=_RecordingSocket)
    assert sock.bound == ("232.1.1.31", 21131) and not sock.blocking
    joins = [v for lvl, opt, v in sock.options if (lvl, opt) == (socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP)]
    assert joins == [socket.inet_aton("232.1.1.31") + socket.inet_aton("10.1.2.3")]
    # by interface name: ip_mreqn with the interface index
    sock = open_receiver("239.0.0.7", 5000, "lo", socket_factory=_RecordingSocket)
    (join,) = [v for lvl, opt, v in sock.options if opt == socket.IP_ADD_MEMBERSHIP]
    assert join[:4] == socket.inet_aton("239.0.0.7") and len(join) == 12
    assert int.from_bytes(join[8:], sys.byteorder) == socket.if_nametoindex("lo")
    # unicast: bound, no membership
    sock = open_receiver("127.0.0.1", 5000, socket_factory=_RecordingSocket)
    assert not [o for o in sock.options if o[1] == socket.IP_ADD_MEMBERSHIP]


def test_sender_multicast_options_read_back_without_sending():
    import socket
    from radar_bias.io.asterix.udp import open_sender, parse_endpoint
    assert parse_endpoint("232.1.1.31:21131") == ("232.1.1.31", 21131)
    with pytest.raises(Exception, match="ADDRESS:PORT"):
        parse_endpoint("232.1.1.31")
    sock, dest = open_sender("232.1.1.31", 21131, "127.0.0.1", ttl=3, loop=False)   # a real socket
    try:
        assert dest == ("232.1.1.31", 21131)
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 3
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP) == 0
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4) == socket.inet_aton("127.0.0.1")
    finally:
        sock.close()


def test_loopback_unicast_round_trip():
    """A few datagrams to 127.0.0.1 (bounded): received, decoded to the plots sent."""
    from radar_bias.io.asterix.udp import open_receiver, open_sender, receive
    rx = open_receiver("127.0.0.1", 0)
    port = rx.getsockname()[1]
    tx, dest = open_sender("127.0.0.1", port)
    raw, records, lengths = synthetic_records(30, seed=6)
    dgs = datagrams_of(records, lengths, per_block=10)
    try:
        for d in dgs:
            tx.sendto(d, dest)
        got, deadline = [], time.monotonic() + 5.0
        while len(got) < len(dgs) and time.monotonic() < deadline:
            got += receive(rx)
            time.sleep(0.01)
    finally:
        tx.close()
        rx.close()
    assert [p for p, _ in got] == dgs
    out = _feed_all(AsterixDecoder(SITES, DecoderConfig(date=DATE)), [p for p, _ in got])
    assert sum(len(b) for b in out) == 30


def test_reencode_writes_only_i040_and_i140():
    raw, records, lengths = synthetic_records(50, seed=8)
    ends = np.cumsum(lengths)
    _, _, r = decode_bytes(B.write_block(48, records))
    t = day0(DATE) + r.tod_raw / 128.0 - 0.25
    rng = r.rho_raw / 256.0 * 1852.0 - 120.0
    az = np.mod(r.theta_raw * 2 * math.pi / 65536 - 0.002, 2 * math.pi)
    out, counts = cat048.reencode(records, ends, t, rng, az)
    assert counts["range_clipped"] == int(np.count_nonzero(rng < 0)) and counts["no_item"] == 0
    _, _, r2 = decode_bytes(B.write_block(48, out))
    np.testing.assert_array_equal(r2.tod_raw, r.tod_raw - 32)
    np.testing.assert_array_equal(r2.rho_raw, np.clip(np.round(rng / 1852 * 256), 0, None))
    np.testing.assert_array_equal(r2.theta_raw, np.round(az / (2 * math.pi) * 65536).astype(int) % 65536)
    # every byte outside I040 and I140 unchanged
    changed = np.flatnonzero(np.frombuffer(out, np.uint8) != np.frombuffer(records, np.uint8))
    allowed = set()
    for k in range(len(r)):
        o140, o040 = r.layout.at("140")[k] - 3, r.layout.at("040")[k] - 3
        allowed |= set(range(o140, o140 + 3)) | set(range(o040, o040 + 4))
    assert set(changed.tolist()) <= allowed


def test_simulated_feed_imports_to_the_bag_it_came_from(small_bag, tmp_path):
    """small.yaml as a pcap (CAT048 + CAT034), imported: the bag's batches and plots, within
    the items' quantisation (half a step: 1/512 NM, 1/256 s, 180/2^16 deg)."""
    import yaml
    from radar_bias.commands.import_asterix import import_files
    from radar_bias.io.bag import read_bag
    from radar_bias.sim import asterix
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate
    repo = Path(__file__).resolve().parents[1]
    scenario = simulate(load_scenario(repo / "config" / "scenarios" / "small.yaml"))
    datagrams, dropped = asterix.scenario_datagrams(scenario)
    cap = tmp_path / "small.pcap"
    asterix.write_pcap_file(cap, datagrams)
    sites = tmp_path / "sites.yaml"
    sites.write_text(yaml.safe_dump(asterix.sites_document(scenario)))
    batches, summary, _ = import_files([cap], sites)
    assert summary["rejected"] == {} and dropped["beyond_256_nm"] == 0
    bag = read_bag(small_bag)
    for i, site in enumerate(bag.sites):
        mine = [b for b in batches if b.radar_id == site.radar_id]
        assert [len(b) for b in mine] == bag.batch_sizes[site.radar_id]
        ref = bag.for_radar(site.radar_id)
        t = np.concatenate([b.time_s for b in mine])
        assert np.max(np.abs(t - ref.time_s)) <= 1 / 256 + 1e-6
        assert np.max(np.abs(np.concatenate([b.range_m for b in mine]) - ref.range_m)) <= 1852 / 512 + 1e-6
        daz = np.concatenate([b.azimuth_rad for b in mine]) - ref.azimuth_rad
        daz = (daz + math.pi) % (2 * math.pi) - math.pi
        assert np.max(np.abs(daz)) <= math.pi / 65536 + 1e-9
        np.testing.assert_array_equal(np.concatenate([b.target_address for b in mine]), ref.target_address)
        h = np.concatenate([b.altitude_m for b in mine])
        np.testing.assert_array_equal(np.isnan(h), np.isnan(ref.altitude_m))
        assert np.nanmax(np.abs(h - ref.altitude_m), initial=0.0) <= 30.48 / 8 + 1e-6


def test_pcap_link_types_linux_cooked_and_vlan(tmp_path):
    """UDP payloads out of Linux cooked (SLL, SLL2) and 802.1Q-tagged Ethernet frames."""
    import struct
    payload = B.write_block(48, synthetic_records(3, seed=1)[1])
    ip_udp = (struct.pack(">BBHHHBBH4s4s", 0x45, 0, 28 + len(payload), 1, 0x4000, 32, 17, 0,
                          bytes([10, 0, 0, 1]), bytes([232, 1, 1, 31]))
              + struct.pack(">HHHH", 5000, 21131, 8 + len(payload), 0) + payload)
    frames = {113: b"\x00\x00\x00\x01\x00\x06" + b"\x02" * 8 + b"\x08\x00" + ip_udp,          # SLL
              276: b"\x08\x00\x00\x00" + b"\x00\x00\x00\x02" + b"\x00\x01\x06\x00" + b"\x02" * 8 + ip_udp,
              1: b"\x01\x00\x5e\x01\x01\x1f" + b"\x02" * 6 + b"\x81\x00\x00\x07\x08\x00" + ip_udp}
    for link, frame in frames.items():
        path = tmp_path / f"l{link}.pcap"
        path.write_bytes(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, link)
                         + struct.pack("<IIII", 1715673600, 250000, len(frame), len(frame)) + frame)
        cap = read_capture(path)
        assert list(cap.payloads()) == [payload], link
        assert cap.ports == [("232.1.1.31", 21131)] and cap.time_s[0] == 1715673600.25
