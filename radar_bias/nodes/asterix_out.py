"""asterix_out: /radar/<id>/plots_corrected -> CAT048 over UDP, the records as received with
the corrected range, azimuth and time.

radar_bias as a drop-in correcting proxy: ``asterix_in`` publishes, beside each PlotBatch,
the batch's original records (``/asterix/<id>/records``, AsterixRecords, same header); the
corrector keeps a batch's header and row order. This node keeps the records of recent
batches keyed by (radar, header stamp) (at most ``cache_batches`` per radar, for
``max_wait_s``), and when the corrected batch with that key arrives it writes the corrected
rho, theta and time of day into I040 and I140 of a copy of the records (every other byte
as received: ``io.asterix.cat048.reencode``), packs them into data blocks and datagrams
of at most ``max_datagram_bytes``, follows them with the batch's trailer (the radar's
CAT034 messages up to the batch's end, as received) and sends them to
``destination``:``port``. If the corrector left a row out (a plot failing its checks),
rows are matched on the columns it does not change (address, track number).
Records whose corrected batch does not come within ``max_wait_s`` are sent as received
when ``send_uncorrected`` (a proxy should not drop data), else dropped; both are counted.

A multicast destination gets ``ttl`` (hops), ``interface`` (outgoing interface address)
and ``loop`` (copies to this host's receivers) socket options.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node

from radar_bias.io.asterix import cat048
from radar_bias.io.asterix.blocks import write_blocks
from radar_bias.io.asterix.errors import AsterixError
from radar_bias.io.asterix.udp import datagrams_of_blocks, open_sender
from radar_bias.io.cdr import PlotBatchView
from radar_bias.ros import qos
from radar_bias.ros.diagnostics import OK, WARN, Diagnostics
from radar_bias.ros.params import ParameterGuard, declare
from radar_bias.ros.runtime import EndOfStream, spin_node
from radar_bias_msgs.msg import AsterixRecords, PlotBatch, RadarSiteArray


def records_topic(radar_id: str) -> str:
    return f"/asterix/{radar_id}/records"


class AsterixOut(Node):
    def __init__(self, **node_kwargs):
        super().__init__("asterix_out", **node_kwargs)
        d = lambda *a, **k: declare(self, *a, **k)      # noqa: E731
        self.p = {
            "destination": d("destination", "127.0.0.1", "address to send to (a multicast group in "
                             "production)", read_only=True),
            "port": d("port", 8601, "UDP port to send to", read_only=True, value_range=(1, 65535)),
            "interface": d("interface", "", "outgoing interface address for a multicast destination",
                           read_only=True),
            "ttl": d("ttl", 1, "multicast TTL (hops)", read_only=True, value_range=(0, 255)),
            "loop": d("loop", False, "multicast loopback to this host's receivers", read_only=True),
            "radar_ids": d("radar_ids", [], "radars to send; empty = from /radar/sites", read_only=True),
            "max_datagram_bytes": d("max_datagram_bytes", 1400, "largest datagram [bytes]",
                                    value_range=(64, 65507)),
            "cache_batches": d("cache_batches", 2000, "records of this many recent batches kept per radar",
                               value_range=(1, 10**6)),
            "max_wait_s": d("max_wait_s", 5.0, "longest wait for a corrected batch [s, wall]",
                            value_range=(0.01, 3600.0)),
            "send_uncorrected": d("send_uncorrected", True, "send records whose corrected batch never "
                                  "came as received"),
        }
        self.guard = ParameterGuard(self, lambda v: None, self._apply)
        try:
            self.sock, self.dest = open_sender(self.p["destination"], self.p["port"], self.p["interface"],
                                               self.p["ttl"], self.p["loop"])
        except AsterixError as exc:
            raise SystemExit(f"asterix_out: {exc}")
        self.cache = {}                  # radar -> {stamp (sec, nanosec): (records msg, wall time)}
        self.early = {}                  # radar -> {stamp: (corrected PlotBatchView, wall time)}
        self.subs = {}
        self.received = {}
        self.diag = Diagnostics(self, 1.0, self._status, rate_keys=("datagrams", "records"))
        self.end = EndOfStream(self, "asterix_out")
        self.create_subscription(RadarSiteArray, qos.SITES_TOPIC, self.on_sites, qos.LATCHED)
        if self.p["radar_ids"]:
            self._add(self.p["radar_ids"])
        self.timer = self.create_timer(0.1, self.tick)
        self.get_logger().info(f"sending to {self.dest[0]}:{self.dest[1]}")

    def _apply(self, v, changed):
        self.p.update({k: v[k] for k in ("max_datagram_bytes", "cache_batches", "max_wait_s",
                                         "send_uncorrected")})

    def on_sites(self, msg):
        self._add([s.radar_id for s in msg.sites])

    def _add(self, ids):
        for rid in ids:
            if rid in self.subs:
                continue
            self.cache[rid] = {}
            self.early[rid] = {}
            self.subs[rid] = (
                self.create_subscription(AsterixRecords, records_topic(rid),
                                         lambda m, r=rid: self.on_records(m, r), qos.STREAM),
                self.create_subscription(PlotBatch, qos.corrected_topic(rid),
                                         lambda m, r=rid: self.on_corrected(m, r), qos.STREAM, raw=True))
            self.received[records_topic(rid)] = 0
            self.received[qos.corrected_topic(rid)] = 0

    # -----------------------------------------------------------------------------------
    def on_records(self, msg, rid):
        self.received[records_topic(rid)] += 1
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if len(msg.record_end) == 0:                 # only a trailer: nothing to correct
            self._send([bytes(msg.trailer)] if len(msg.trailer) else [])
            return
        early = self.early[rid].pop(key, None)       # its corrected batch came first
        if early is not None:
            self._pair(rid, msg, early[0])
            return
        cache = self.cache[rid]
        cache[key] = (msg, time.monotonic())
        while len(cache) > self.p["cache_batches"]:
            old = next(iter(cache))
            self._expire(rid, old, cache.pop(old)[0])

    def on_corrected(self, raw, rid):
        self.received[qos.corrected_topic(rid)] += 1
        try:
            view = PlotBatchView(raw)
        except ValueError as exc:
            self.diag.count("malformed_corrected")
            self.get_logger().error(f"{rid}: corrected batch: {exc}", throttle_duration_sec=5.0)
            return
        key = (view.sec, view.nanosec)
        got = self.cache[rid].pop(key, None)
        if got is None:
            # the two topics are not ordered with respect to each other: keep it for its records
            early = self.early[rid]
            early[key] = (view, time.monotonic())
            while len(early) > self.p["cache_batches"]:
                early.pop(next(iter(early)))
                self.diag.count("corrected_without_records")
            return
        self._pair(rid, got[0], view)

    def _pair(self, rid, msg, view):
        """Send the records of ``msg`` with the corrected rows of ``view``."""
        records, ends = bytes(msg.records), np.asarray(msg.record_end, np.int64)
        if view.n is None:
            self.diag.count("malformed_corrected")
            return
        t, r, az, h = view.floats()
        if view.n != len(ends):
            rows = _match_rows(msg, view, records, ends)
            if rows is None:
                self.diag.count("unmatched_batches")
                self._expire(rid, None, msg)
                return
            starts = np.concatenate([[0], ends[:-1]])
            records = b"".join(records[starts[k]:ends[k]] for k in rows)
            ends = np.cumsum((ends - starts)[rows])
            self.diag.count("rows_left_out", len(starts) - len(rows))
        try:
            out, counts = cat048.reencode(records, ends, t, r, az)
        except AsterixError as exc:
            self.diag.count("reencode_failed")
            self.get_logger().error(f"{rid}: {exc}", throttle_duration_sec=5.0)
            return
        for k, v in counts.items():
            self.diag.count(k, v)
        blocks = write_blocks(48, out, ends, self.p["max_datagram_bytes"])
        if len(msg.trailer):
            blocks.append(bytes(msg.trailer))
        self._send(blocks)
        self.diag.count("records", len(ends))
        self.diag.count("corrected_batches")

    def _expire(self, rid, key, msg):
        if not self.p["send_uncorrected"]:
            self.diag.count("records_dropped", len(msg.record_end))
            return
        blocks = write_blocks(48, bytes(msg.records), np.asarray(msg.record_end), self.p["max_datagram_bytes"])
        if len(msg.trailer):
            blocks.append(bytes(msg.trailer))
        self._send(blocks)
        self.diag.count("records_sent_uncorrected", len(msg.record_end))

    def _send(self, blocks):
        for dg in datagrams_of_blocks(blocks, self.p["max_datagram_bytes"]):
            try:
                self.sock.sendto(dg, self.dest)
                self.diag.count("datagrams")
            except OSError as exc:
                self.diag.count("send_errors")
                self.get_logger().error(f"send to {self.dest}: {exc}", throttle_duration_sec=5.0)

    def tick(self):
        now = time.monotonic()
        for rid, cache in self.cache.items():
            old = [k for k, (_, t) in cache.items() if now - t > self.p["max_wait_s"]]
            for k in old:
                self._expire(rid, k, cache.pop(k)[0])
            early = self.early[rid]
            for k in [k for k, (_, t) in early.items() if now - t > self.p["max_wait_s"]]:
                early.pop(k)
                self.diag.count("corrected_without_records")
        if (not self.end.sent and self.subs and self.end.ready("corrector", self.received,
                                                               {qos.corrected_topic(r) for r in self.subs})
                and not any(self.cache.values()) and not any(self.early.values())):
            self.end.send(dict(self.diag.counters))
            self.diag.publish()

    def _status(self):
        extra = {"destination": f"{self.dest[0]}:{self.dest[1]}",
                 "cached_batches": sum(len(c) for c in self.cache.values())}
        bad = sum(self.diag.counters.get(k, 0) for k in ("send_errors", "reencode_failed",
                                                          "unmatched_batches", "range_clipped"))
        if bad:
            return WARN, f"{bad} batches or records not sent as corrected", extra
        return OK, "sending", extra

    def close(self):
        try:
            self.sock.close()
        except OSError:
            pass


def _match_rows(msg, view, records, ends):
    """Rows of the records the corrected rows are (in order), matched on the columns the
    corrector leaves unchanged; None if they do not match."""
    from radar_bias.io.asterix import blocks as B
    starts = np.concatenate([[0], ends[:-1]])
    buf = B.padded(records)
    r = cat048.decode(buf, B.Blocks(np.full(len(ends), 48, np.uint8), starts - 3, ends,
                                    np.zeros(len(ends), np.int64)))
    addr = np.maximum(r.address, 0)
    tn = np.maximum(r.track_number, 0)
    u = view.uints()
    rows, k = [], 0
    for j in range(view.n):
        while k < len(ends) and not (addr[k] == u[0][j] and tn[k] == u[1][j]):
            k += 1
        if k == len(ends):
            return None
        rows.append(k)
        k += 1
    return rows


def main(args=None):
    return spin_node(AsterixOut, args)


if __name__ == "__main__":
    raise SystemExit(main())
