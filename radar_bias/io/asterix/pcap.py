"""Captures: libpcap files in and out, and raw block files, as datagrams.

``read_capture(path)`` returns ``Datagrams``: the UDP payloads of a pcap file (classic
libpcap, either byte order, micro- or nanosecond stamps; link types Ethernet with or
without 802.1Q tags, Linux cooked SLL and SLL2, raw IPv4/IPv6, BSD loopback) with their
capture times, or, for a raw ASTERIX block file (no file header: data blocks back to
back), the whole file as one datagram without a time. IP fragments and non-UDP packets
are counted (``skipped``) and left out: ASTERIX datagrams fit a frame.

``write_pcap(path, times, payloads, dst=...)`` writes UDP datagrams as Ethernet/IPv4/UDP
frames (what ``radar-bias simulate --asterix`` and tests use); it only writes a file.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from radar_bias.io.asterix.errors import CaptureError

_MAGIC = {0xA1B2C3D4: ("<", 1e-6), 0xD4C3B2A1: (">", 1e-6),
          0xA1B23C4D: ("<", 1e-9), 0x4D3CB2A1: (">", 1e-9)}
ETHERNET, RAW, RAW_ALT, NULL, SLL, SLL2, IPV4_LINK, IPV6_LINK = 1, 101, 12, 0, 113, 276, 228, 229


@dataclass
class Datagrams:
    """UDP payloads (or a block file's bytes) and their arrival times (NaN: unknown).
    ``data`` is every payload back to back, ``bounds[k] = (start, end)``."""

    data: bytes
    bounds: list
    time_s: np.ndarray
    source: str = ""
    skipped: dict = field(default_factory=dict)       # packets left out, by reason
    ports: list = field(default_factory=list)          # (dst address, dst port) per datagram

    def __len__(self):
        return len(self.bounds)

    def payloads(self):
        for a, b in self.bounds:
            yield self.data[a:b]


def is_pcap(head: bytes) -> bool:
    return len(head) >= 4 and struct.unpack("<I", head[:4])[0] in _MAGIC


def read_capture(path) -> Datagrams:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CaptureError(f"{path}: {exc}") from None
    if raw[:4] == b"\x0a\x0d\x0d\x0a":
        raise CaptureError(f"{path}: pcapng is not read; convert it with "
                           "'editcap -F libpcap IN OUT' (Wireshark) first")
    if is_pcap(raw):
        return read_pcap_bytes(raw, str(path))
    return Datagrams(data=raw, bounds=[(0, len(raw))], time_s=np.array([np.nan]), source=str(path),
                     ports=[("", 0)])


def _ip_udp(frame: bytes, p: int, skipped: dict):
    """(payload start, payload end, dst address, dst port) of the UDP datagram in the IP
    packet at ``frame[p:]``, or None (counted in ``skipped``)."""
    if p >= len(frame):
        skipped["short_frame"] = skipped.get("short_frame", 0) + 1
        return None
    version = frame[p] >> 4
    if version == 4:
        if len(frame) < p + 20:
            skipped["short_frame"] = skipped.get("short_frame", 0) + 1
            return None
        ihl = (frame[p] & 0x0F) * 4
        proto = frame[p + 9]
        frag = struct.unpack(">H", frame[p + 6:p + 8])[0]
        if frag & 0x3FFF:                                # more fragments, or an offset
            skipped["ip_fragment"] = skipped.get("ip_fragment", 0) + 1
            return None
        dst = ".".join(str(b) for b in frame[p + 16:p + 20])
        q = p + ihl
    elif version == 6:
        if len(frame) < p + 40:
            skipped["short_frame"] = skipped.get("short_frame", 0) + 1
            return None
        proto = frame[p + 6]
        dst = frame[p + 24:p + 40].hex()
        q = p + 40
    else:
        skipped["not_ip"] = skipped.get("not_ip", 0) + 1
        return None
    if proto != 17:
        skipped["not_udp"] = skipped.get("not_udp", 0) + 1
        return None
    if len(frame) < q + 8:
        skipped["short_frame"] = skipped.get("short_frame", 0) + 1
        return None
    dport, length = struct.unpack(">HH", frame[q + 2:q + 6])
    end = min(q + max(length, 8), len(frame))
    return q + 8, end, dst, dport


def read_pcap_bytes(raw: bytes, source: str = "") -> Datagrams:
    if len(raw) < 24:
        raise CaptureError(f"{source}: truncated pcap header")
    endian, tick = _MAGIC[struct.unpack("<I", raw[:4])[0]]
    link = struct.unpack(endian + "I", raw[20:24])[0] & 0x0FFFFFFF
    rec = struct.Struct(endian + "IIII")
    pos, parts, bounds, times, ports, skipped = 24, [], [], [], [], {}
    size = 0
    while pos + 16 <= len(raw):
        sec, frac, incl, _ = rec.unpack_from(raw, pos)
        pos += 16
        frame = raw[pos:pos + incl]
        pos += incl
        if len(frame) < incl:
            skipped["truncated_packet"] = skipped.get("truncated_packet", 0) + 1
            break
        p = _link_header(frame, link, skipped)
        if p is None:
            continue
        got = _ip_udp(frame, p, skipped)
        if got is None:
            continue
        a, b, dst, dport = got
        parts.append(frame[a:b])
        bounds.append((size, size + b - a))
        size += b - a
        times.append(sec + frac * tick)
        ports.append((dst, dport))
    return Datagrams(data=b"".join(parts), bounds=bounds, time_s=np.asarray(times, float),
                     source=source, skipped=skipped, ports=ports)


def _link_header(frame: bytes, link: int, skipped: dict):
    """Offset of the IP header in a frame of link type ``link`` (None: not IP)."""
    if link == ETHERNET:
        p, etype = 14, struct.unpack(">H", frame[12:14])[0] if len(frame) >= 14 else 0
        while etype in (0x8100, 0x88A8) and len(frame) >= p + 4:     # VLAN tags
            etype = struct.unpack(">H", frame[p + 2:p + 4])[0]
            p += 4
    elif link == SLL:
        p, etype = 16, struct.unpack(">H", frame[14:16])[0] if len(frame) >= 16 else 0
    elif link == SLL2:
        p, etype = 20, struct.unpack(">H", frame[0:2])[0] if len(frame) >= 20 else 0
    elif link in (RAW, RAW_ALT, IPV4_LINK, IPV6_LINK):
        return 0
    elif link == NULL:
        return 4
    else:
        skipped["unknown_link_type"] = skipped.get("unknown_link_type", 0) + 1
        return None
    if etype not in (0x0800, 0x86DD):
        skipped["not_ip"] = skipped.get("not_ip", 0) + 1
        return None
    return p


def _checksum(header: bytes) -> int:
    s = sum(struct.unpack(f">{len(header) // 2}H", header))
    while s >> 16:
        s = (s & 0xFFFF) + (s >> 16)
    return ~s & 0xFFFF


def write_pcap(path, times_s, payloads, dst=("127.0.0.1", 8600), src=("127.0.0.1", 8601)) -> int:
    """Write UDP datagrams as Ethernet/IPv4/UDP frames of a libpcap file (microsecond
    stamps). Returns the number of packets. Writing a file sends nothing."""
    dst_ip = bytes(int(x) for x in dst[0].split("."))
    src_ip = bytes(int(x) for x in src[0].split("."))
    if dst_ip[0] >= 224 and dst_ip[0] < 240:      # multicast MAC 01:00:5e + low 23 bits
        dst_mac = bytes((1, 0, 0x5E, dst_ip[1] & 0x7F, dst_ip[2], dst_ip[3]))
    else:
        dst_mac = b"\x00" * 6
    out = [struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 262144, ETHERNET)]
    n = 0
    for t, payload in zip(times_s, payloads):
        udp = struct.pack(">HHHH", src[1], dst[1], 8 + len(payload), 0) + payload
        ip = bytearray(struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), n & 0xFFFF, 0x4000, 32, 17,
                                   0, src_ip, dst_ip))
        ip[10:12] = struct.pack(">H", _checksum(bytes(ip)))
        frame = dst_mac + b"\x02\x00\x00\x00\x00\x01" + b"\x08\x00" + bytes(ip) + udp
        sec = int(np.floor(t))
        usec = int(round((t - sec) * 1e6))
        if usec >= 1_000_000:
            sec, usec = sec + 1, usec - 1_000_000
        out.append(struct.pack("<IIII", sec, usec, len(frame), len(frame)) + frame)
        n += 1
    Path(path).write_bytes(b"".join(out))
    return n
