"""asterix_in: live ASTERIX (UDP, unicast or multicast) -> /radar/<id>/plots and /radar/sites.

Listens on ``group``:``port`` (a multicast group is joined on ``interface``; a unicast
address is bound), reads every queued datagram each ``poll_period_s`` and decodes them
together (``io.asterix.stream.AsterixDecoder``: CAT048 plots, CAT034 sector crossings and
positions; time from I140 and the date of ``date`` or the arrival clock). Publishes one
PlotBatch per antenna sector on ``/radar/<id>/plots`` and, beside it, the batch's original
records on ``/asterix/<id>/records`` (AsterixRecords, same header: what ``asterix_out``
re-sends corrected); ``/radar/sites`` (latched) from ``sites_file`` and CAT034 I120,
again whenever a radar is added. Plots of a radar are sent once the data have moved
``reorder_s`` past their sector, or after ``flush_after_s`` of silence (wall clock).

Until the pipeline is wired (every plot topic with ``wait_subscribers`` readers,
/radar/sites with ``wait_sites_subscribers``, each of ``wait_topics`` with a publisher and a
subscriber; or ``wait_timeout_s`` passed) batches are held, so a pipeline that is still
starting loses nothing. With ``idle_end_s`` > 0 the node ends the stream after that long without a
datagram (once one came): everything held is sent and the end-of-stream marker of stage
``end_stage`` goes out (``radar-bias pipeline --asterix-in`` sets the association's and
the corrector's ``source_stage`` to it, as they wait for the replay's otherwise).

Bad bytes are counted by reason (``rejected_<reason>`` on /diagnostics) and skipped.
"""
from __future__ import annotations

import array
import time

import numpy as np
from rclpy.node import Node
from rclpy.serialization import serialize_message

from radar_bias.io.asterix.errors import AsterixError
from radar_bias.io.asterix.sites import SiteTable
from radar_bias.io.asterix.stream import AsterixDecoder, DecoderConfig
from radar_bias.io.asterix.udp import open_receiver, receive
from radar_bias.ros import convert, qos
from radar_bias.ros.diagnostics import OK, WARN, Diagnostics
from radar_bias.ros.params import ParameterGuard, declare
from radar_bias.ros.runtime import EndOfStream, spin_node
from radar_bias_msgs.msg import AsterixRecords, PlotBatch, RadarSite, RadarSiteArray


def records_topic(radar_id: str) -> str:
    return f"/asterix/{radar_id}/records"


class AsterixIn(Node):
    def __init__(self, **node_kwargs):
        super().__init__("asterix_in", **node_kwargs)
        d = lambda *a, **k: declare(self, *a, **k)      # noqa: E731
        self.p = {
            "group": d("group", "127.0.0.1", "multicast group to join, or unicast address to bind", read_only=True),
            "port": d("port", 8600, "UDP port", read_only=True, value_range=(1, 65535)),
            "interface": d("interface", "", "interface address or name for the multicast join "
                           "('' = the system's choice)", read_only=True),
            "rcvbuf_bytes": d("rcvbuf_bytes", 4 << 20, "socket receive buffer [bytes]", read_only=True,
                              value_range=(0, 1 << 30)),
            "sites_file": d("sites_file", "", "sites YAML: SAC/SIC -> radar id, position, noise", read_only=True),
            "date": d("date", "", "UTC date YYYY-MM-DD of the records ('' = the arrival clock's)", read_only=True),
            "sectors_per_scan": d("sectors_per_scan", 8, "batches per scan for radars without CAT034",
                                  value_range=(1, 256)),
            "reorder_s": d("reorder_s", 1.0, "reorder buffer per radar [s, data time]", value_range=(0.0, 60.0)),
            "max_time_jump_s": d("max_time_jump_s", 60.0, "a time this far from the radar's is rejected [s]",
                                 value_range=(0.1, 86400.0)),
            "dedup_window_s": d("dedup_window_s", 2.0, "identical payloads this close are one datagram [s]",
                                value_range=(0.0, 60.0)),
            "poll_period_s": d("poll_period_s", 0.02, "socket read period [s]", value_range=(0.001, 1.0)),
            "flush_after_s": d("flush_after_s", 2.0, "send a radar's held plots after this much silence [s, wall]",
                               value_range=(0.0, 3600.0)),
            "publish_records": d("publish_records", True, "publish /asterix/<id>/records (for asterix_out)",
                                 read_only=True),
            "wait_subscribers": d("wait_subscribers", 0, "hold batches until each plot topic has this many "
                                  "subscribers", value_range=(0, 100)),
            "wait_sites_subscribers": d("wait_sites_subscribers", 0, "... and /radar/sites this many",
                                        value_range=(0, 100)),
            "wait_topics": d("wait_topics", [], "... and these topics a publisher and a subscriber", read_only=True),
            "wait_timeout_s": d("wait_timeout_s", 30.0, "longest hold for subscribers [s]", value_range=(0.0, 3600.0)),
            "idle_end_s": d("idle_end_s", 0.0, "end the stream after this long without a datagram "
                            "(0 = never) [s]", value_range=(0.0, 86400.0)),
            "end_stage": d("end_stage", "asterix_in", "stage name of the end-of-stream marker", read_only=True),
            "resend_s": d("resend_s", 600.0, "the last batches of each plot topic, this much data time, are "
                          "sent again on /radar/<id>/plots_resent to a reader that joins (a restarted "
                          "association) [s]", read_only=True, value_range=(0.0, 86400.0)),
        }
        self.guard = ParameterGuard(self, self._check, self._apply)
        try:
            self.sites = SiteTable.load(self.p["sites_file"]) if self.p["sites_file"] else SiteTable()
            self.decoder = AsterixDecoder(self.sites, self._config(self.p))
            self.sock = open_receiver(self.p["group"], self.p["port"], self.p["interface"],
                                      self.p["rcvbuf_bytes"])
        except AsterixError as exc:
            raise SystemExit(f"asterix_in: {exc}")
        self.get_logger().info(f"listening on {self.p['group']}:{self.p['port']}"
                               + (f" via {self.p['interface']}" if self.p["interface"] else ""))
        self.sites_pub = self.create_publisher(RadarSiteArray, qos.SITES_TOPIC, qos.LATCHED)
        self.pubs, self.rec_pubs, self.counts = {}, {}, {}
        self.resenders = {}           # radar id -> ros.resend.PlotResender
        self.published_sites = None
        self.held = []
        self._wired = False
        self.t_start = time.monotonic()
        self.last_datagram = None
        self.ended = False
        self.end = EndOfStream(self, self.p["end_stage"])
        self.diag = Diagnostics(self, 1.0, self._status, rate_keys=("datagrams", "plots"))
        self._publish_sites()
        self.timer = self.create_timer(self.p["poll_period_s"], self.tick)

    @staticmethod
    def _config(v) -> DecoderConfig:
        return DecoderConfig(date=v["date"] or None, sectors_per_scan=int(v["sectors_per_scan"]),
                             reorder_s=float(v["reorder_s"]), max_time_jump_s=float(v["max_time_jump_s"]),
                             dedup_window_s=float(v["dedup_window_s"]),
                             keep_records=bool(v["publish_records"])).validate()

    def _check(self, v):
        try:
            self._config(v)
        except AsterixError as exc:
            raise ValueError(str(exc)) from None

    def _apply(self, v, changed):
        self.p.update(v)
        cfg = self._config(v)
        self.decoder.config = cfg

    # -----------------------------------------------------------------------------------
    def _publish_sites(self):
        sites = self.sites.sites()
        key = tuple((s.radar_id, s.latitude_deg, s.longitude_deg, s.height_m) for s in sites)
        if key == self.published_sites or not sites:
            return
        msg = convert.fill_sites_msg(RadarSiteArray(), RadarSite, sites)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.sites_pub.publish(msg)
        self.published_sites = key
        self.counts[qos.SITES_TOPIC] = self.counts.get(qos.SITES_TOPIC, 0) + 1
        for s in sites:
            self._publishers_for(s.radar_id)
        self.get_logger().info("sites: " + ", ".join(s.radar_id for s in sites))

    def _publishers_for(self, rid):
        if rid not in self.pubs:
            self.pubs[rid] = self.create_publisher(PlotBatch, qos.plots_topic(rid), qos.STREAM)
            if self.p["resend_s"] > 0:
                from radar_bias.ros.resend import PlotResender
                self.resenders[rid] = PlotResender(self, qos.plots_topic(rid), rid, self.p["resend_s"])
            self.counts.setdefault(qos.plots_topic(rid), 0)
            if self.p["publish_records"]:
                self.rec_pubs[rid] = self.create_publisher(AsterixRecords, records_topic(rid), qos.STREAM)
                self.counts.setdefault(records_topic(rid), 0)
        return self.pubs[rid]

    def tick(self):
        now = time.monotonic()
        got = receive(self.sock)
        batches = []
        if got:
            self.last_datagram = now
            self.diag.count("datagrams", len(got))
            self.diag.count("bytes", sum(len(p) for p, _ in got))
            try:
                batches = self.decoder.feed(got)
            except AsterixError as exc:                  # a caller's mistake, not bad bytes
                self.get_logger().error(str(exc), throttle_duration_sec=10.0)
            warnings = self.decoder.warnings + self.sites.warnings
            for w in warnings:
                self.get_logger().warning(w, once=True)
            self._publish_sites()
        elif (self.last_datagram is not None and self.p["flush_after_s"] > 0
              and now - self.last_datagram > self.p["flush_after_s"] and self.decoder.radars
              and any(st.pending and len(st.pending["time_s"]) for st in self.decoder.radars.values())):
            batches = self.decoder.flush()
        self.held += [b for b in batches if len(b)]
        if self.held and self._ready(now):
            for b in self.held:
                self._publish(b)
            self.held = []
        idle = self.p["idle_end_s"]
        if (idle > 0 and not self.ended and self.last_datagram is not None
                and now - self.last_datagram > idle):
            for b in [b for b in self.held + self.decoder.flush() if len(b)]:
                self._publish(b)
            self.held = []
            self.ended = True
            self.end.send(dict(self.counts), datagrams=self.decoder.datagrams)
            self.diag.publish()

    def _ready(self, now) -> bool:
        """Whether the pipeline is wired (as the replay waits before playing): every plot
        topic with ``wait_subscribers`` readers, /radar/sites with ``wait_sites_subscribers``
        (a reader that matched it late would drop what came before the sites), every
        ``wait_topics`` with a publisher and a subscriber; or ``wait_timeout_s`` passed."""
        if self._wired:
            return True
        if now - self.t_start > self.p["wait_timeout_s"]:
            self.get_logger().warning("subscribers missing after wait_timeout_s; publishing anyway")
            self._wired = True
            return True
        n = self.p["wait_subscribers"]
        if any(p.get_subscription_count() < n for p in self.pubs.values()):
            return False
        if self.sites_pub.get_subscription_count() < self.p["wait_sites_subscribers"]:
            return False
        if any(self.count_publishers(t) < 1 or self.count_subscribers(t) < 1 for t in self.p["wait_topics"]):
            return False
        self._wired = True
        return True

    def _publish(self, b):
        if not self.sites.known(b.sac, b.sic):
            return
        pub = self._publishers_for(b.radar_id)
        msg = convert.fill_plot_batch(PlotBatch(), b.radar_id, b.arrays())
        if self.p["publish_records"]:       # the records first: asterix_out waits for them
            rec = AsterixRecords()
            rec.header = msg.header
            rec.radar_id = b.radar_id
            rec.category = 48
            rec.records = _u8(b.records)
            rec.record_end = _u32(b.record_end)
            rec.trailer = _u8(b.trailer)
            self.rec_pubs[b.radar_id].publish(rec)
            self.counts[records_topic(b.radar_id)] += 1
        resender = self.resenders.get(b.radar_id)
        if resender is None:
            pub.publish(msg)
        else:
            # the same bytes live and in the re-send window (a batch is known by its bytes)
            raw = serialize_message(msg)
            pub.publish(raw)
            resender.keep(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, raw)
        self.counts[qos.plots_topic(b.radar_id)] += 1
        self.diag.count("batches")
        self.diag.count("plots", len(b))

    def _status(self):
        extra = {f"rejected_{k}": v for k, v in sorted(self.decoder.rejects.items())}
        extra["radars"] = ",".join(s.radar_id for s in self.sites.sites())
        extra["held_batches"] = len(self.held)
        if self.decoder.rejects:
            return WARN, f"{sum(self.decoder.rejects.values())} rejected", extra
        if self.last_datagram is None:
            return WARN, f"no datagram yet on {self.p['group']}:{self.p['port']}", extra
        return OK, "receiving", extra

    def close(self):
        try:
            self.sock.close()
        except OSError:
            pass


def _u8(data: bytes):
    out = array.array("B")
    out.frombytes(data)
    return out


def _u32(values):
    out = array.array("I")
    out.frombytes(np.ascontiguousarray(values if values is not None else [], np.uint32).tobytes())
    return out


def main(args=None):
    return spin_node(AsterixIn, args)


if __name__ == "__main__":
    raise SystemExit(main())
