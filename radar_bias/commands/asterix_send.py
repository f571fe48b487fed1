"""``radar-bias asterix-send FILE --to HOST:PORT [--rate R]``: play an ASTERIX recording over UDP.

FILE is a pcap capture (its UDP payloads, paced by their capture times) or a raw block
file (each block paced by the time of day of its first record). ``--rate`` 1 is real time,
10 ten times faster, 0 as fast as possible (a short pause between datagrams so that the
receiver keeps up). ``--max-datagrams`` and ``--max-seconds`` bound the run. A multicast
destination gets ``--ttl`` (default 1: the local network only) and ``--interface``.
"""
from __future__ import annotations

import sys


def add_parser(subparsers):
    p = subparsers.add_parser("asterix-send", help="play an ASTERIX recording over UDP", description=__doc__)
    p.add_argument("file", help="pcap capture or raw ASTERIX block file")
    p.add_argument("--to", required=True, metavar="HOST:PORT", help="destination (unicast or multicast group)")
    p.add_argument("--rate", type=float, default=1.0, help="1 = real time, 0 = as fast as possible")
    p.add_argument("--ttl", type=int, default=1, help="multicast TTL (hops)")
    p.add_argument("--interface", default="", help="outgoing interface address for multicast")
    p.add_argument("--max-datagrams", type=int, default=None)
    p.add_argument("--max-seconds", type=float, default=None)
    p.set_defaults(func=run)
    return p


def timed_datagrams(path):
    """[(time s, payload)] of a capture or block file (module docstring)."""
    import numpy as np

    from radar_bias.io.asterix import blocks as B
    from radar_bias.io.asterix import cat034, cat048
    from radar_bias.io.asterix.errors import Rejects
    from radar_bias.io.asterix.pcap import read_capture
    cap = read_capture(path)
    if np.all(np.isfinite(cap.time_s)):
        return [(float(t), p) for t, p in zip(cap.time_s, cap.payloads())]
    buf = B.padded(cap.data)
    blocks = B.frame_blocks(buf, cap.bounds, Rejects())
    tod = np.full(len(blocks), np.nan)
    for cat, mod in ((48, cat048), (34, cat034)):
        sel = np.flatnonzero(blocks.category == cat)
        if len(sel):
            r = mod.decode(buf, blocks.select(blocks.category == cat))
            ok = r.tod_raw >= 0
            first = np.full(len(sel), np.nan)
            for b, t in zip(r.layout.block[ok][::-1], (r.tod_raw[ok] / 128.0)[::-1]):
                first[b] = t
            tod[sel] = first
    # a block without a readable time goes with the one before it; midnight rollover unwrapped
    valid = np.isfinite(tod)
    if not valid.any():
        tod = np.zeros(len(tod))
    else:
        idx = np.maximum.accumulate(np.where(valid, np.arange(len(tod)), 0))
        idx[:np.argmax(valid)] = np.argmax(valid)
        tod = np.unwrap(tod[idx], period=86400.0)
    return [(float(t), bytes(buf[a:e])) for t, a, e in zip(tod, blocks.start, blocks.end)]


def run(args) -> int:
    from radar_bias.io.asterix.errors import AsterixError
    from radar_bias.io.asterix.udp import open_sender, parse_endpoint
    from radar_bias.sim.asterix import send
    try:
        host, port = parse_endpoint(args.to)
        sock, dest = open_sender(host, port, args.interface, args.ttl)
        datagrams = timed_datagrams(args.file)
    except (AsterixError, OSError) as exc:
        print(f"radar-bias asterix-send: {exc}", file=sys.stderr)
        return 2
    try:
        n = send(sock, dest, datagrams, rate=args.rate, max_datagrams=args.max_datagrams,
                 max_seconds=args.max_seconds)
    finally:
        sock.close()
    print(f"sent {n} of {len(datagrams)} datagrams to {host}:{port}")
    return 0
