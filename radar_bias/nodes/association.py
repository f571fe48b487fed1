"""association: per-radar plot -> track and cross-radar association of the live plot streams.

Learns the radars from ``/radar/sites`` (latched) or from the ``sites`` parameter (one
string per radar: ``id,lat_deg,lon_deg,height_m,range_sigma_m,azimuth_sigma_rad,
scan_period_s,reports_altitude``), subscribes to every ``/radar/<id>/plots`` and runs the
core ``StreamingChain`` (tracking/stream.py). Publishes

* ``/tracks/plots`` (TrackPlots): every processed plot with its per-radar track id and
  filtered position, as soon as its chunk is complete;
* ``/tracks/aircraft`` (TrackAircraft, latched): the cross-radar map (confirmed track ->
  aircraft label), after every ``cross_radar_data_period_s`` of data time and at least every
  ``cross_radar_period_s`` of wall clock while plots come in. Each map re-associates the
  tracks with a plot in the last ``cross_radar_window_s`` (tracking.stream.StickyLabels keeps
  the labels of the earlier maps), so its cost does not grow with the hour-long window.

A PlotBatch callback only checks and queues the batch (``tracking.intake.PlotIntake``: unequal
lengths, unknown radar, duplicates, time going backwards); the queue goes through the chain
in one call once it holds ``max_batch_plots`` plots or is ``max_delay_s`` old, so the
executor is never blocked for long and the numpy work is done on batches, not on 5-plot
sectors (the chain's result does not depend on how plots are batched). The queue is a
``tracking.intake.ReorderBuffer``: the per-radar topics are separate streams that DDS may
deliver out of step (a fast replay does), so plots are released to the chain only up to
the newest time every live radar has reached; a radar whose batches stop arriving holds the
others at most ``reorder_hold_s`` (wall clock), and one the replay's progress markers
(/pipeline/progress) show as late in delivery holds them until it catches up, at most
``late_hold_s`` without a batch (then a WARN and ``late_hold_expired``). Before a radar is
left out for silence its reader (and the progress reader) is taken by hand: while the node
is busy in one long callback nothing is taken, so the wall clock alone would call silent a
radar whose batches wait unread (the loss of issue 14). This makes the live tracks
identical to the offline chain's at any replay rate. Plots that come after their chunk
anyway are rejected ``out_of_order`` with a WARN naming the radar and the lag.

A restarted association loses nothing of the plot streams: the sources (replay, asterix_in)
keep the last ``resend_s`` of every plot topic and send it again on the side topic
``/radar/<id>/plots_resent`` when a reader joins it, ending with a marker batch
(ros.resend.PlotResender). From its start until that marker (at most ``resend_wait_s``; at
once when no source publishes the side topic) a radar's live batches are held; then the
window goes through the chain oldest first, followed by the held live batches that are not
in it (a batch is known by its bytes), so the chain sees each radar in time order and its
tracks are rebuilt from the window's plots. After that the side topic is ignored (a later
restart is being served). Association shards do not take the window (a restarted shard
starts from the live stream).
Diagnostics: received batches/plots per second, rejected plots by reason, silent radars.
"""
from __future__ import annotations

import time
from dataclasses import fields

import numpy as np
from rclpy.node import Node

from radar_bias.io.cdr import PlotBatchView
from radar_bias.tracking.chain import TrackingConfig
from radar_bias.tracking.intake import PlotIntake, ReorderBuffer
from radar_bias.model.types import RadarSite
from radar_bias.ros import convert
from radar_bias.ros import qos
from radar_bias.ros.diagnostics import ERROR, OK, WARN, Diagnostics
from radar_bias.ros.malloc import release_free_memory
from radar_bias.ros.params import (TRACKING_DOC, TRACKING_READ_ONLY, ParameterGuard, declare,
                                     declare_config)
from radar_bias.ros.runtime import EndOfStream, spin_node, take_stranded
from radar_bias_msgs.msg import PlotBatch, RadarSiteArray, TrackAircraft, TrackPlots

NODE_PARAMS = ("max_batch_plots", "max_delay_s", "cross_radar_period_s", "cross_radar_max_share",
               "cross_radar_data_period_s",
               "cross_radar_window_s", "silence_scans", "diagnostics_period_s", "reorder_hold_s",
               "late_hold_s", "end_timeout_s")
# a stream announced longer than received, silent this long, is looked for in the reader by
# hand (ros.runtime.take_stranded) [s, wall]
STRANDED_AFTER_S = 0.5


def batch_columns(view: PlotBatchView) -> dict:
    """The six columns of a PlotBatch view, in two numpy views instead of six.

    When the six arrays share one length (``view.n``), CDR puts the four float64 ones
    8 n + 8 bytes apart and the two uint32 ones 4 n + 4 apart, so each group is one strided
    (rows, n) view (``view.floats()``, ``view.uints()``; io.cdr) and its rows are the
    columns; unequal lengths go through ``view.columns()`` (the lengths as sent)."""
    if view.n is None:
        return view.columns()
    f, u = view.floats(), view.uints()
    return {"time_s": f[0], "range_m": f[1], "azimuth_rad": f[2], "altitude_m": f[3],
            "target_address": u[0], "track_number": u[1]}


def map_frame_id(sequence: int) -> str:
    """'aircraft_map/<n>' (first process) or 'aircraft_map/i<k>/<n>' (k-th restart): the tracker
    merges the maps of a new process with what it knows instead of replacing them."""
    from radar_bias.ros.diagnostics import incarnation
    k = incarnation()
    return f"aircraft_map/{sequence}" if k == 0 else f"aircraft_map/i{k}/{sequence}"


def sites_from_strings(items) -> list[RadarSite]:
    """Parse the ``sites`` parameter (module docstring); raises ValueError with the reason."""
    out = []
    for s in items:
        parts = [p.strip() for p in s.split(",")]
        if len(parts) != 8:
            raise ValueError(f"site {s!r}: need 8 comma-separated fields")
        out.append(RadarSite(parts[0], *map(float, parts[1:7]),
                             reports_altitude=parts[7].lower() in ("1", "true", "yes")))
    return out


def check_node_params(v: dict) -> None:
    if not v["max_batch_plots"] >= 1:
        raise ValueError("max_batch_plots must be >= 1")
    for k in ("max_delay_s", "cross_radar_period_s", "cross_radar_data_period_s", "cross_radar_window_s",
              "silence_scans", "diagnostics_period_s", "reorder_hold_s", "late_hold_s", "end_timeout_s"):
        if not (np.isfinite(v[k]) and v[k] > 0):
            raise ValueError(f"{k} must be finite and > 0")
    if not 0.0 < v["cross_radar_max_share"] <= 1.0:
        raise ValueError("cross_radar_max_share must be in (0, 1]")


class Association(Node):
    def __init__(self, **node_kwargs):
        super().__init__("association", **node_kwargs)
        self.clock = time.monotonic       # wall clock of the holds and timers [s] (tests inject one)
        self.cpu_at_first = None
        p = {}
        p["sites"] = declare(self, "sites", [], "radars as 'id,lat,lon,h,range_sigma,az_sigma_rad,"
                             "scan_s,alt'; empty = learn them from /radar/sites", read_only=True)
        p["source_stage"] = declare(self, "source_stage", "replay", "stage whose end-of-stream marker ends "
                                    "the plot stream (replay, or asterix_in)", read_only=True)
        p["max_batch_plots"] = declare(self, "max_batch_plots", 2000,
                                       "queued plots that trigger a chain step", value_range=(1, 10**7))
        p["max_delay_s"] = declare(self, "max_delay_s", 0.2, "longest a queued plot waits [s, wall]",
                                   value_range=(1e-3, 60.0))
        p["cross_radar_period_s"] = declare(self, "cross_radar_period_s", 5.0,
                                            "longest wall-clock time between cross-radar maps "
                                            "while plots come in [s, wall]",
                                            value_range=(0.01, 3600.0))
        p["cross_radar_max_share"] = declare(self, "cross_radar_max_share", 0.25,
                                             "wall-clock maps take at most this share of the "
                                             "node's time (a map that took M s waits M / share "
                                             "before the next one) [1]", value_range=(0.01, 1.0))
        p["cross_radar_data_period_s"] = declare(self, "cross_radar_data_period_s", 600.0,
                                                 "a cross-radar map after this much data time [s]",
                                                 value_range=(1.0, 86400.0))
        p["cross_radar_window_s"] = declare(self, "cross_radar_window_s", 600.0,
                                            "tracks with a plot this recent are re-associated "
                                            "by each map [s, data time]", value_range=(10.0, 1e6))
        p["silence_scans"] = declare(self, "silence_scans", 3.0,
                                     "a radar is silent after this many scan periods without a batch",
                                     value_range=(1.0, 1000.0))
        p["reorder_hold_s"] = declare(self, "reorder_hold_s", 30.0,
                                      "a radar whose batches stopped arriving holds the others "
                                      "back at most this long [s, wall]", value_range=(0.0, 3600.0))
        p["late_hold_s"] = declare(self, "late_hold_s", 120.0,
                                   "a radar late in delivery (the source announced batches that have "
                                   "not arrived) holds the others back at most this long without a "
                                   "batch [s, wall]", value_range=(0.0, 86400.0))
        p["end_timeout_s"] = declare(self, "end_timeout_s", 30.0,
                                     "after the replay's end marker, finish with an error once "
                                     "no announced batch has arrived for this long [s, wall]",
                                     value_range=(0.1, 86400.0))
        p["diagnostics_period_s"] = declare(self, "diagnostics_period_s", 1.0,
                                            "diagnostics period [s]", value_range=(0.05, 3600.0))
        p["resend_wait_s"] = declare(self, "resend_wait_s", 10.0, "at start, hold the live plots at most this "
                                     "long for the sources' re-sent window (/radar/<id>/plots_resent) "
                                     "[s, wall]", value_range=(0.0, 3600.0), read_only=True)
        p["resend_s"] = declare(self, "resend_s", 600.0, "/tracks/plots of this much data are sent "
                                "again to a reader that joins (a restarted tracker) [s, data time]",
                                value_range=(0.0, 86400.0), read_only=True)
        p["shard_count"] = declare(self, "shard_count", 1, "association shards by region (tracking.shards; "
                                   "the tracker's association_shards merges them)", read_only=True,
                                   value_range=(1, 64))
        p["shard_index"] = declare(self, "shard_index", 0, "this shard's region, 0 .. shard_count - 1 "
                                   "(strips of the common frame along east)", read_only=True,
                                   value_range=(0, 63))
        p["shard_overlap_m"] = declare(self, "shard_overlap_m", 30000.0, "a shard also tracks the plots "
                                       "this far beyond its strip (border copies) [m]", read_only=True,
                                       value_range=(0.0, 1e6))
        if not p["shard_index"] < p["shard_count"]:
            raise SystemExit(f"association: shard_index {p['shard_index']} >= shard_count {p['shard_count']}")
        self.p = p
        self.tracking = declare_config(self, TrackingConfig, docs=TRACKING_DOC,
                                       read_only=TRACKING_READ_ONLY)
        self.config = TrackingConfig(**self.tracking).validate()
        self.guard = ParameterGuard(self, self._check, self._apply)
        self.chain = None
        self.intake = None
        self.buffer = None
        self.held_after_pop = 0
        self.pending_since = None
        self.received = {}            # topic -> messages
        self.plots_in = 0
        self.published = {qos.TRACK_PLOTS_TOPIC: 0, qos.TRACK_AIRCRAFT_TOPIC: 0}
        self.process_seconds = 0.0
        self.cross_seconds = 0.0
        self.last_map_s = 0.0             # wall seconds of the last cross-radar map
        self.diag = Diagnostics(self, p["diagnostics_period_s"], self._status,
                                rate_keys=("batches", "plots", "tracked_plots"), heartbeat=self._heartbeat)
        from radar_bias.ros.resend import ResendingPublisher
        # a restarted tracker gets the last resend_s of track plots again (it rebuilds from them)
        self.tracks_pub = ResendingPublisher(self, TrackPlots, qos.TRACK_PLOTS_TOPIC, qos.STREAM,
                                             resend_s=p["resend_s"])
        self.region = None                    # tracking.shards.ShardRegion when sharded
        self.maps_topic = qos.TRACK_AIRCRAFT_TOPIC
        if p["shard_count"] > 1:
            # message ids (incarnation, sequence) must not collide between the shards' streams
            self.tracks_pub.incarnation = (self.tracks_pub.incarnation << 8) | p["shard_index"]
            self.maps_topic = qos.shard_aircraft_topic(p["shard_index"])
            self.border_pub = self.create_publisher(TrackPlots, qos.TRACK_PLOTS_BORDER_TOPIC, qos.STREAM)
            self.published = {qos.TRACK_PLOTS_TOPIC: 0, self.maps_topic: 0, qos.TRACK_PLOTS_BORDER_TOPIC: 0}
        self.aircraft_pub = self.create_publisher(TrackAircraft, self.maps_topic, qos.LATCHED)
        self.end = EndOfStream(self, self.get_name(), on_marker=self._check_end,
                               timeout_s=p["end_timeout_s"])
        self.stranded = 0             # batches taken by hand (ros.runtime.take_stranded)
        self.looked = 0               # ... of them found waiting before a radar was left out
        self._looking = False         # inside such a look: queue only (no chain step, no end)
        self.late_plots = {}          # radar id -> plots that came after their chunk
        self.last_stranded_look = 0.0
        self.subs = {}
        self.resent_subs = {}
        self.catching_up = {}         # radar id -> (held live batches, ids taken) until its window came
        self.catchup_t0 = self.clock()
        self.silent = set()
        self.announced = {}
        from std_msgs.msg import String
        self.progress_sub = self.create_subscription(String, qos.PROGRESS_TOPIC, self.on_progress, qos.STREAM)
        self.create_subscription(RadarSiteArray, qos.SITES_TOPIC, self.on_sites, qos.LATCHED)
        if p["sites"]:
            self._start(sites_from_strings(p["sites"]), "parameter sites")
        self.flush_timer = self.create_timer(p["max_delay_s"], self.on_flush_timer)
        self.map_wall = self.clock()
        self.map_data = -np.inf              # newest plot time of the last map
        self.cross_timer = self.create_timer(p["cross_radar_period_s"], self.on_cross_timer)

    # -- parameters
    def _check(self, v):
        check_node_params(v)
        TrackingConfig(**{f.name: v[f.name] for f in fields(TrackingConfig)}).validate()

    def _apply(self, v, changed):
        self.config = TrackingConfig(**{f.name: v[f.name] for f in fields(TrackingConfig)}).validate()
        if self.chain is not None:
            from radar_bias.tracking.ekf import MultiRadarModel
            t = self.chain.tracker
            self.chain.config = t.config = self.config
            t.params = self.config.filter_params()
            t.model = MultiRadarModel(t.sites, self.chain.frame, t.params)
        for k in NODE_PARAMS:
            self.p[k] = v[k]
        if "max_delay_s" in changed:
            self.flush_timer.cancel()
            self.flush_timer = self.create_timer(v["max_delay_s"], self.on_flush_timer)
        if "cross_radar_period_s" in changed:
            self.cross_timer.cancel()
            self.cross_timer = self.create_timer(v["cross_radar_period_s"], self.on_cross_timer)
        if "diagnostics_period_s" in changed:
            self.diag.set_period(v["diagnostics_period_s"])
        self.end.timeout_s = self.p["end_timeout_s"]
        if self.intake is not None:
            self.intake.silence_scans = self.p["silence_scans"]
            self.buffer.hold_s = self.p["reorder_hold_s"]
            self.buffer.late_hold_s = self.p["late_hold_s"]

    # -- sites
    def on_sites(self, msg):
        try:
            sites = convert.sites_from_msg(msg)
        except ValueError as exc:
            self.diag.count("bad_sites_messages")
            self.get_logger().error(f"bad /radar/sites message: {exc}")
            return
        if self.chain is None:
            self._start(sites, "/radar/sites")
        elif [s.radar_id for s in sites] != [s.radar_id for s in self.chain.sites]:
            # the chain's radar set is structural; a restart takes a new one
            self.diag.count("sites_changed_ignored")
            self.get_logger().error("/radar/sites changed; keeping the radars of the running chain")

    def _heartbeat(self):
        """(progress, input waiting) for the watchdog: batches taken, plots tracked and the
        steps of the long computations (``model.work``: a cross-radar map over a large
        window runs for minutes without taking a batch); input waits at the end of stream,
        or while batches the replay announced are missing."""
        from radar_bias.model import work
        c = self.diag.counters
        waiting = self.end.pending(self.p["source_stage"]) or (self.intake is not None and bool(self.delayed().any()))
        return c.get("batches", 0) + c.get("tracked_plots", 0) + work.done(), waiting

    def _start(self, sites, source):
        from radar_bias.ros.diagnostics import incarnation
        from radar_bias.tracking.stream import StreamingChain
        self.chain = StreamingChain(sites, self.config)
        # a restarted association must not reuse the track ids (and aircraft labels, which
        # are track ids) of its earlier processes: the tracker and estimator still hold them
        self.chain.tracker.ids.next_id = incarnation() << 40
        if self.p["shard_count"] > 1:
            from radar_bias.tracking.association import TrackIdSource
            from radar_bias.tracking.shards import ShardRegion
            self.region = ShardRegion(self.chain.frame, sites, self.p["shard_count"], self.p["shard_index"],
                                      self.p["shard_overlap_m"])
            # unique across shards (k, k + N, ...) and across restarts (the incarnation above)
            self.chain.tracker.ids = TrackIdSource(start=self.chain.tracker.ids.next_id + self.p["shard_index"],
                                                   step=self.p["shard_count"])
            self.get_logger().info(f"shard {self.p['shard_index']} of {self.p['shard_count']}: east "
                                   f"[{self.region.low:.0f}, {self.region.high:.0f}) m, overlap "
                                   f"{self.p['shard_overlap_m']:.0f} m")
        self.intake = PlotIntake(sites, silence_scans=self.p["silence_scans"])
        self.buffer = ReorderBuffer(len(sites), self.p["reorder_hold_s"], self.p["late_hold_s"])
        self.radar_ids = [s.radar_id for s in sites]
        self.catchup_t0 = self.clock()
        for rid in self.radar_ids:
            topic = qos.plots_topic(rid)
            # a shard's re-tracked window would reach the tracker twice (it does not drop
            # repeated plots of shards): a restarted shard starts from the live stream
            if self.p["resend_wait_s"] > 0 and self.p["shard_count"] == 1:
                self.catching_up[rid] = ([], set())
                self.resent_subs[rid] = self.create_subscription(
                    PlotBatch, qos.resent_topic(rid), lambda m, t=topic: self.on_resent(m, t), qos.STREAM,
                    raw=True)
            self.subs[rid] = self.create_subscription(
                PlotBatch, topic, lambda m, t=topic: self.on_plots(m, t), qos.STREAM, raw=True)
        self.get_logger().info(f"tracking {len(sites)} radars from {source}: {', '.join(self.radar_ids)}")

    # -- plots
    def on_plots(self, raw, topic):
        if self.catching_up:
            held = self.catching_up.get(topic.split("/")[2])
            if held is not None:            # the re-sent window first (module docstring)
                held[0].append(raw)
                return
        self._take(raw, topic)

    def on_resent(self, raw, topic):
        """A batch of the sources' re-sent window (ros.resend.PlotResender), for ``topic``."""
        from radar_bias.ros.resend import RESEND_END, batch_id
        rid = topic.split("/")[2]
        held = self.catching_up.get(rid)
        if held is None:
            self.diag.count("resent_ignored")
            return
        try:
            view = PlotBatchView(raw)
        except ValueError:
            self._take(raw, topic)          # counted and logged there
            return
        if view.n == 0 and view.frame_id == RESEND_END:
            self._caught_up(rid, "window complete")
            return
        key = batch_id(raw)
        if key in held[1]:
            self.diag.count("duplicate_batches")
            return
        held[1].add(key)
        self.diag.count("resent_batches")
        self._take(raw, topic)

    def _caught_up(self, rid, why):
        """End of a radar's catch-up: its held live batches that the window did not have."""
        from radar_bias.ros.resend import batch_id
        held, seen = self.catching_up.pop(rid)
        n_resent = len(seen)
        topic = qos.plots_topic(rid)
        dup = 0
        for raw in held:
            if batch_id(raw) in seen:
                dup += 1
                continue
            self._take(raw, topic)
        self.diag.count("duplicate_batches", dup)
        self.get_logger().info(f"{topic}: {why}: {n_resent} batches re-sent, {len(held) - dup} live "
                               f"ones held meanwhile ({dup} of them in the window)")

    def _watch_catch_up(self):
        """Give up waiting for a window that does not come: no source publishes the side
        topic (after a second, for discovery), or ``resend_wait_s`` passed."""
        waited = self.clock() - self.catchup_t0
        for rid in list(self.catching_up):
            if waited >= self.p["resend_wait_s"]:
                self.get_logger().warning(f"{qos.resent_topic(rid)}: no complete re-sent window after "
                                          f"{waited:.1f} s; going on without it")
                self._caught_up(rid, "wait over")
            elif waited >= 1.0 and self.count_publishers(qos.resent_topic(rid)) == 0:
                self._caught_up(rid, "no source re-sends")

    def _take(self, raw, topic):
        """One serialized PlotBatch (io.cdr views, no message object). A batch holds ~5
        plots, so the Python calls are the cost: the counters are bumped in place and
        ``PlotIntake.accept`` is told the common length the parse already checked."""
        if self.cpu_at_first is None:           # CPU of the stream, start-up excluded
            self.cpu_at_first = time.process_time()
        received = self.received
        received[topic] = received.get(topic, 0) + 1
        counters = self.diag.counters           # Diagnostics.count without the call
        counters["batches"] = counters.get("batches", 0) + 1
        try:
            view = PlotBatchView(raw)
        except ValueError as exc:
            self.diag.count("malformed_batches")
            self.get_logger().error(f"{topic}: {exc}; rejected")
            return
        cols = batch_columns(view)
        rid = topic.split("/")[2]
        counters["plots"] = counters.get("plots", 0) + len(cols["time_s"])
        intake = self.intake
        if view.radar_id != rid:
            n = max(len(c) for c in cols.values())
            intake.counts["unknown_radar"] += n
            self.get_logger().error(f"{topic}: batch carries radar_id {view.radar_id!r}; rejected")
            return
        n_gaps = len(intake.gaps)
        n_jumps = len(intake.clock.events)
        now = self.clock()
        cols = intake.accept(rid, cols, now=now, n=view.n)
        if len(intake.clock.events) > n_jumps:
            _, jump, _ = intake.clock.events[-1]
            self.diag.count("clock_resyncs")
            self.get_logger().warning(
                f"radar {rid}: clock jumped by {jump:+.3f} s (plot times left the antenna's rotation "
                f"phase); resynced: {intake.clock.correction_s(intake.index[rid]):+.3f} s is now "
                f"subtracted from its times ({intake.clock.rejected(intake.index[rid])} plots rejected "
                "while the jump was confirmed)")
        if len(intake.gaps) > n_gaps:
            _, before, after = intake.gaps[-1]
            self.diag.count("silence_events")
            self.get_logger().warning(
                f"radar {rid} silent for {after - before:.1f} s of data time "
                f"({(after - before) / intake.sites[intake.index[rid]].scan_period_s:.1f} scans), "
                "now back")
        if intake.last_rejected:
            self.get_logger().error(f"{topic}: rejected {intake.last_rejected}")
        if cols is not None and len(cols["time_s"]):
            buffer = self.buffer
            buffer.push(intake.index[rid], cols, now, top=intake.last_top)
            if self.pending_since is None:
                self.pending_since = now
            if self._looking:          # taken inside ReorderBuffer.pop (_look_in_reader)
                return
            if buffer.pending - self.held_after_pop >= self.p["max_batch_plots"]:
                self.process()
        if self._looking:
            return
        if self.p["source_stage"] in self.end.markers and not self.end.sent:   # the last batches: finish now
            self._check_end()

    def on_progress(self, msg):
        import json
        try:
            counts = json.loads(msg.data)["counts"]
        except (ValueError, KeyError, TypeError):
            self.diag.count("bad_progress_markers")
            return
        for t, n in counts.items():
            self.announced[t] = max(self.announced.get(t, 0), int(n))

    def delayed(self):
        """Per radar: batches announced by the replay's progress markers not yet received, or
        its re-sent window not complete yet (its older plots are still to come)."""
        return np.array([self.announced.get(qos.plots_topic(r), 0) > self.received.get(qos.plots_topic(r), 0)
                         or r in self.catching_up for r in self.radar_ids], bool)

    def on_flush_timer(self):
        if self.catching_up:
            self._watch_catch_up()
        if self.buffer is not None and self.buffer.pending and \
                self.clock() - self.pending_since >= 0.5 * self.p["max_delay_s"]:
            self.process()
        self._take_stranded()
        self._watch_silence()
        self._check_end()

    def _take_stranded(self):
        """Batches announced (progress or end markers) but not received, on a topic quiet
        for STRANDED_AFTER_S: look in the reader by hand (ros.runtime.take_stranded)."""
        if self.intake is None:
            return
        now = self.clock()
        if now - self.last_stranded_look < STRANDED_AFTER_S:
            return
        self.last_stranded_look = now
        announced = dict(self.announced)
        for t, n in self.end.markers.get(self.p["source_stage"], {}).items():
            announced[t] = max(announced.get(t, 0), int(n))
        for i, rid in enumerate(self.radar_ids):
            topic = qos.plots_topic(rid)
            heard = self.intake.last_heard[i]
            if announced.get(topic, 0) > self.received.get(topic, 0) and \
                    not now - heard < STRANDED_AFTER_S:          # NaN (never heard): look too
                n = take_stranded(self.subs[rid])
                if n:
                    self.stranded += n
                    self.diag.count("stranded_batches", n)
                    self.get_logger().warning(
                        f"{topic}: took {n} batches that were in the reader without a new-data "
                        f"event (ros.runtime.take_stranded); {self.stranded} so far")

    def _look_in_reader(self, i):
        """ReorderBuffer.pop is about to leave radar ``i`` out of the watermark (no batch for
        reorder_hold_s, not announced as late): take what waits in its reader first
        (ros.runtime.take_stranded; and the progress markers, for ``delayed``). A long
        callback (a chain step over a backlog, a take of another stranded reader) takes
        nothing of any reader meanwhile, so the wall clock alone would call every radar
        silent whose batches wait unread (tracking.intake.ReorderBuffer)."""
        rid = self.radar_ids[i]
        self._looking = True
        try:
            take_stranded(self.progress_sub)
            n = take_stranded(self.subs[rid])
        finally:
            self._looking = False
        if n:
            self.looked += n
            self.diag.count("batches_found_waiting", n)
            self.get_logger().info(f"{qos.plots_topic(rid)}: {n} batches were waiting in the reader "
                                   f"after {self.p['reorder_hold_s']:g} s without one taken; taken "
                                   "before going on without the radar", throttle_duration_sec=5.0)

    def _warn_late(self, table):
        """WARN, per radar, about plots whose chunk the chain has already processed (the chain
        rejects them as out_of_order), with how far behind the processed data they are."""
        done = self.chain.tracker.processed_until()
        late = table.time_s < done
        if not late.any():
            return
        for r in np.unique(table.radar[late]):
            sel = late & (table.radar == r)
            rid = self.radar_ids[int(r)]
            n = int(sel.sum())
            self.late_plots[rid] = self.late_plots.get(rid, 0) + n
            self.get_logger().warning(
                f"radar {rid}: {n} plots came after their chunk was processed, up to "
                f"{done - float(np.min(table.time_s[sel])):.1f} s of data time behind it; rejected "
                f"out_of_order ({self.late_plots[rid]} so far)", throttle_duration_sec=2.0)

    def _watch_silence(self):
        if self.intake is None:
            return
        silent = set(self.intake.silent_radars(self.delayed()))
        for rid in sorted(silent - self.silent):
            self.get_logger().warning(f"radar {rid} silent (no plot for {self.p['silence_scans']} scans "
                                      f"of data time); the others go on after max_latency_s")
        for rid in sorted(self.silent - silent):
            self.get_logger().info(f"radar {rid} back")
        self.silent = silent

    def process(self, flush=False):
        if self.chain is None:
            return
        t0 = time.perf_counter()
        table = self.buffer.pop(self.clock(), flush=flush, delayed=self.delayed(), look=self._look_in_reader)
        for i in self.buffer.late_expired:
            rid = self.radar_ids[i]
            self.diag.count("late_hold_expired")
            self.get_logger().warning(
                f"radar {rid}: announced batches not arrived for late_hold_s = "
                f"{self.p['late_hold_s']:g} s (reader empty); the others go on without it, its "
                "later batches may be rejected out_of_order")
        self.held_after_pop = self.buffer.pending
        self.pending_since = self.clock() if self.buffer.pending else None
        if len(table) and self.region is not None:
            # this shard's widened strip only (tracking.shards)
            table = table.select(self.region.processes(self._east(table)))
        if len(table):
            self._warn_late(table)
            before = dict(self.chain.rejected)
            self.chain.add(table)
            bad = {k: v - before.get(k, 0) for k, v in self.chain.rejected.items()
                   if v != before.get(k, 0) and k != "out_of_order"}       # that one: _warn_late
            if bad:
                self.get_logger().error(f"rejected plots: {bad}")
        if flush:
            self.chain.flush()
        plots, tid, enu = self.chain.take_new()
        self._publish_plots(plots, tid, enu)
        self.process_seconds += time.perf_counter() - t0
        if not flush and self.chain._newest - self.map_data >= self.p["cross_radar_data_period_s"]:
            self.publish_aircraft()

    def _east(self, plots):
        from radar_bias.tracking.shards import plot_east
        return plot_east(self.chain.sites, self.chain.frame, self.config, plots)

    def _publish_plots(self, plots, tid, enu):
        if self.region is not None and len(plots):
            # owned plots on /tracks/plots, the others (overlap band) as border copies
            own = self.region.owns_or_invalid(self._east(plots))
            self._publish_plots_on(plots.select(~own), tid[~own], enu[~own], qos.TRACK_PLOTS_BORDER_TOPIC)
            plots, tid, enu = plots.select(own), tid[own], enu[own]
        self._publish_plots_on(plots, tid, enu, qos.TRACK_PLOTS_TOPIC)

    def _publish_plots_on(self, plots, tid, enu, topic):
        step = 1000
        for a in range(0, len(plots), step):    # bounded messages (~90 kB; large samples stall in DDS)
            sl = slice(a, a + step)
            self.publish_tracks(plots.select(sl), tid[sl], enu[sl], topic)

    def publish_tracks(self, plots, tid, enu, topic=qos.TRACK_PLOTS_TOPIC):
        msg = TrackPlots()
        msg.radar_ids = self.radar_ids
        convert.set_frame(msg, self.chain.frame)
        convert.stamp_from_s(msg.header.stamp, float(np.nanmax(plots.time_s)))
        convert.fill_arrays(msg, convert.TRACK_PLOT_FIELDS, {
            "radar_index": plots.radar, "time_s": plots.time_s, "range_m": plots.range_m,
            "azimuth_rad": plots.azimuth_rad, "altitude_m": plots.altitude_m,
            "target_address": plots.target_address, "track_number": plots.track_number,
            "track_id": tid, "east_m": enu[:, 0], "north_m": enu[:, 1], "up_m": enu[:, 2]})
        (self.tracks_pub if topic == qos.TRACK_PLOTS_TOPIC else self.border_pub).publish(msg)
        self.published[topic] += 1
        self.diag.count("tracked_plots" if topic == qos.TRACK_PLOTS_TOPIC else "border_copies", len(plots))

    def on_cross_timer(self):
        """A map at least every cross_radar_period_s of wall clock while data advance, but
        no sooner than last map's duration / cross_radar_max_share after its start: on a
        large network a map takes minutes (48 radars, 15 min of data: > 2 min at load 10),
        and maps every few seconds would leave the chain no time to take the plots."""
        spacing = max(0.5 * self.p["cross_radar_period_s"], self.last_map_s / self.p["cross_radar_max_share"])
        if self.chain is not None and self.chain._newest > self.map_data and \
                self.clock() - self.map_wall >= spacing:
            self.publish_aircraft()

    def publish_aircraft(self, final=False):
        if self.chain is None:
            return
        t0 = time.perf_counter()
        self.map_wall, self.map_data = self.clock(), self.chain._newest
        # the final map re-associates the whole window: the offline chain's grouping
        window = np.inf if final else self.p["cross_radar_window_s"]
        tracks, labels = self.chain.aircraft_map(window)
        msg = TrackAircraft()
        # stamp: the newest plot (data time) the map covers
        convert.stamp_from_s(msg.header.stamp, max(self.chain._newest, 0.0))
        # sequence number: a latched depth-1 reader may skip maps, the end check needs the last
        msg.header.frame_id = map_frame_id(self.published[self.maps_topic] + 1)
        msg.track_id = convert._to_array(tracks, "q")
        msg.aircraft_id = convert._to_array(labels, "q")
        self.aircraft_pub.publish(msg)
        self.published[self.maps_topic] += 1
        del msg, tracks, labels
        if final:
            release_free_memory()     # the whole window's map: hundreds of MB of temporaries
        self.last_map_s = time.perf_counter() - t0
        self.cross_seconds += self.last_map_s

    # -- end of stream
    def _check_end(self):
        if self.end.sent or self.chain is None or self.catching_up:
            return
        topics = {qos.plots_topic(r) for r in self.radar_ids}
        state = self.end.settle(self.p["source_stage"], self.received, topics, list(self.subs.values()))
        if state != "waiting":
            self.process(flush=True)
            self.publish_aircraft(final=True)
            self.end.send(dict(self.published), cpu_s=time.process_time(),
                          stream_cpu_s=time.process_time() - (self.cpu_at_first or 0.0), chain_s=self.process_seconds,
                          cross_radar_s=self.cross_seconds)
            self.diag.publish()       # final counters, before the recorder stops

    def rejected_counts(self) -> dict:
        """Rejected plots by reason: message-level (intake) plus per-plot (chain)."""
        out = dict(self.intake.counts)
        for k, v in self.chain.rejected.items():
            out[k] = out.get(k, 0) + v
        return out

    def _status(self):
        if self.chain is None:
            return WARN, "waiting for /radar/sites", {}
        rejected = self.rejected_counts()
        extra = {f"rejected_{k}": v for k, v in rejected.items()}
        extra["rejected_total"] = sum(rejected.values())
        extra["unsorted_batches"] = self.intake.unsorted_batches
        extra["process_seconds"] = f"{self.process_seconds:.3f}"
        extra["live_tracks"] = self.chain.tracker.live_tracks()
        extra["window_plots"] = self.chain.memory_plots()
        extra["queued_plots"] = self.buffer.pending
        for i, r in enumerate(self.radar_ids):
            if self.intake.clock.resyncs(i):
                extra[f"clock_correction_s {r}"] = f"{self.intake.clock.correction_s(i):.4f}"
        for t, n in self.received.items():
            extra[f"received {t}"] = n
        extra["stranded_batches"] = self.stranded
        extra["batches_found_waiting"] = self.looked
        extra["late_hold_expired"] = self.diag.counters.get("late_hold_expired", 0)
        for r, n in self.late_plots.items():
            extra[f"out_of_order {r}"] = n
        missing = {}
        if self.p["source_stage"] in self.end.markers:
            missing = self.end.missing(self.p["source_stage"], self.received,
                                       {qos.plots_topic(r) for r in self.radar_ids})
            extra["missing_batches"] = sum(missing.values())
        silent = self.intake.silent_radars(self.delayed())
        extra["silent_radars"] = ",".join(silent)
        if self.end.lost:
            return ERROR, (f"stream incomplete: {sum(self.end.lost.values())} announced batches "
                           f"never arrived ({', '.join(sorted(self.end.lost))})"), extra
        if missing and not self.end.sent:
            return WARN, (f"end of stream: waiting for {extra['missing_batches']} announced batches "
                          f"({self.end.quiet_s():.0f} s without one; error after "
                          f"{self.p['end_timeout_s']:.0f} s)"), extra
        if silent:
            return WARN, f"silent radars: {', '.join(silent)}", extra
        if extra["rejected_total"]:
            return WARN, f"{extra['rejected_total']} plots rejected", extra
        return OK, "tracking", extra


def main(args=None):
    return spin_node(Association, args)


if __name__ == "__main__":
    raise SystemExit(main())
