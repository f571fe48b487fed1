"""tracker: Kalman filtering and windowed RTS smoothing of the association's tracks.

Subscribes ``/tracks/plots`` (TrackPlots) and ``/tracks/aircraft`` (TrackAircraft,
latched), keeps them in a ``tracking.window.SmoothingWindow`` and every ``period_s`` (wall
clock), or as soon as the data have advanced ``step_data_s`` (a fast replay), smooths the
confirmed tracks over their last ``window_s`` seconds (a long step in segments of
``segment_s``, all smoothed in one batch: window.SmoothingWindow) and publishes the
rows that became final (older than ``lag_s`` before their track's newest plot, or the whole
track once it has been silent for ``end_s``) on ``/tracks/smoothed`` (TrackSmoothed). The
filter's noise settings are the tracking chain's (same parameter names as the association
node) and can change at run time.

A restarted association labels again, under new track ids, the plots of the re-sent window
that its predecessor had sent already: those are dropped, and the new tracks and aircraft
labels that continue old ones take the old ids (tracking.dedup.RetrackedPlots; one
association, not shards), so a restart neither repeats rows nor splits tracks. With a
``renames_file`` those renames are written there whenever they grow (and the labels of the
old ids with them) and a restarted tracker takes them back (``RetrackedPlots.load``) and
publishes them again: it renames the restarted association's re-sent stream as its
predecessor did, so a tracker restart after an association restart does not split the
tracks and aircraft that ran across the association's restart either.
"""
from __future__ import annotations

import time
from dataclasses import fields

import numpy as np
from rclpy.node import Node

from radar_bias.io.atomic import write_json
from radar_bias.tracking.chain import TrackingConfig
from radar_bias.model.geodesy import LocalFrame
from radar_bias.model.types import PlotTable
from radar_bias.tracking.ekf import FilterParams
from radar_bias.tracking.window import SmoothingWindow
from radar_bias.model import work
from radar_bias.ros import convert
from radar_bias.ros import qos
from radar_bias.ros.diagnostics import ERROR, OK, WARN, Diagnostics
from radar_bias.ros.malloc import release_free_memory
from radar_bias.ros.params import TRACKING_DOC, ParameterGuard, declare, declare_config
from radar_bias.ros.runtime import EndOfStream, spin_node
from radar_bias_msgs.msg import RadarSiteArray, TrackAircraft, TrackPlots, TrackSmoothed

FILTER_NAMES = tuple(f.name for f in fields(FilterParams))


def map_sequence(msg) -> int:
    """Sequence number of a TrackAircraft message (header.frame_id 'aircraft_map/<n>')."""
    try:
        return int(msg.header.frame_id.rpartition("/")[2])
    except ValueError:
        return 0


def map_incarnation(msg) -> int:
    """Restart count of the association process that sent a TrackAircraft message
    ('aircraft_map/i<k>/<n>'; 0 for 'aircraft_map/<n>')."""
    parts = msg.header.frame_id.split("/")
    if len(parts) == 3 and parts[1].startswith("i"):
        try:
            return int(parts[1][1:])
        except ValueError:
            return 0
    return 0


class Tracker(Node):
    def __init__(self, **node_kwargs):
        super().__init__("tracker", **node_kwargs)
        self.cpu_at_first = None
        self.p = {
            "window_s": declare(self, "window_s", 180.0, "smoothing window per track [s, data time]",
                                value_range=(1.0, 86400.0)),
            "lag_s": declare(self, "lag_s", 30.0, "rows are final this long before their track's "
                             "newest plot [s]", value_range=(0.0, 86400.0)),
            "end_s": declare(self, "end_s", 60.0, "a track silent this long is final [s]",
                             value_range=(0.1, 86400.0)),
            "period_s": declare(self, "period_s", 1.0, "how often to look for new rows [s, wall]",
                                value_range=(0.01, 3600.0)),
            "min_step_s": declare(self, "min_step_s", 10.0, "smooth only once the data has advanced "
                                  "this much since the last step [s, data time]",
                                  value_range=(0.0, 3600.0)),
            "step_data_s": declare(self, "step_data_s", 1800.0, "smooth at once (not waiting for the "
                                   "timer) when the data has advanced this much [s, data time]",
                                   value_range=(1.0, 86400.0)),
            "segment_s": declare(self, "segment_s", 300.0, "a step longer than this smooths each "
                                 "track in segments of this much data, all in one batch [s, data time]",
                                 value_range=(1.0, 86400.0)),
            "diagnostics_period_s": declare(self, "diagnostics_period_s", 1.0, "diagnostics period [s]",
                                            value_range=(0.05, 3600.0)),
            "end_timeout_s": declare(self, "end_timeout_s", 30.0, "after the association's end "
                                     "marker, finish with an error once no announced message has "
                                     "arrived for this long [s, wall]", value_range=(0.1, 86400.0)),
            "max_rows_per_message": declare(self, "max_rows_per_message", 500,
                                            "rows per TrackSmoothed message", value_range=(1, 10**7)),
            "resend_s": declare(self, "resend_s", 600.0, "/tracks/smoothed of this much data are sent "
                                "again to a reader that joins (a restarted estimator) [s, data time]",
                                value_range=(0.0, 86400.0), read_only=True),
            "renames_file": declare(self, "renames_file", "", "JSON file of the renames learnt after an "
                                    "association restart (tracking.dedup.RetrackedPlots.state), taken "
                                    "back by a restarted tracker; empty = none", read_only=True),
            "association_shards": declare(self, "association_shards", 1, "association shards to merge "
                                          "(tracking.shards: border copies, per-shard maps; the merged "
                                          "map is republished on /tracks/aircraft)", read_only=True,
                                          value_range=(1, 64)),
            "shard_overlap_m": declare(self, "shard_overlap_m", 30000.0, "the association shards' "
                                       "overlap (their shard_overlap_m) [m]", read_only=True,
                                       value_range=(0.0, 1e6)),
        }
        self.filter = declare_config(self, FilterParams, docs=TRACKING_DOC)
        self.config = TrackingConfig(**self.filter).validate()
        self.guard = ParameterGuard(self, self._check, self._apply)
        self.window = None
        self.last_step_data = -float("inf")
        self.received = {qos.TRACK_PLOTS_TOPIC: 0, qos.TRACK_AIRCRAFT_TOPIC: 0}
        self.published = {qos.TRACK_SMOOTHED_TOPIC: 0}
        self.smooth_seconds = 0.0
        self.unknown_radar_rows = 0
        self.diag = Diagnostics(self, self.p["diagnostics_period_s"], self._status,
                                rate_keys=("plots_in", "rows_out"),
                                # the smoother's steps count too: one step over a large
                                # window takes minutes without a message (model.work)
                                heartbeat=lambda: (self.diag.counters.get("plots_in", 0)
                                                   + self.diag.counters.get("rows_out", 0) + work.done(),
                                                   self.end.pending("association")))
        self.map_incarnation = 0
        self.retracked = None             # tracking.dedup.RetrackedPlots (one association)
        self.renames_seed = None          # (old ids, labels) of a restored renames_file
        self.renames_saved = None         # the renames_file's content as last written
        self.renames_pub = self.create_publisher(TrackAircraft, qos.TRACK_RENAMES_TOPIC, qos.LATCHED)
        from radar_bias.ros.resend import ResendingPublisher, SeenMessages
        self.pub = ResendingPublisher(self, TrackSmoothed, qos.TRACK_SMOOTHED_TOPIC, qos.STREAM,
                                      resend_s=self.p["resend_s"])
        self.seen = SeenMessages()        # track plots sent again (we or another reader joined)
        self.end = EndOfStream(self, "tracker", on_marker=self._check_end,
                               timeout_s=self.p["end_timeout_s"])
        self.sites = None
        self.waiting = []          # TrackPlots that came before /radar/sites
        self.create_subscription(RadarSiteArray, qos.SITES_TOPIC, self.on_sites, qos.LATCHED)
        self.tracks_sub = self.create_subscription(TrackPlots, qos.TRACK_PLOTS_TOPIC, self.on_tracks,
                                                   qos.STREAM)
        self.merge = None                 # tracking.shards.ShardMerge with association shards
        self.n_shards = self.p["association_shards"]
        if self.n_shards > 1:
            self.merge = None                       # made with the frame (first TrackPlots)
            self.shard_stamp = {}
            self.received[qos.TRACK_PLOTS_BORDER_TOPIC] = 0
            self.border_sub = self.create_subscription(TrackPlots, qos.TRACK_PLOTS_BORDER_TOPIC,
                                                       self.on_border, qos.STREAM)
            for k in range(self.n_shards):
                topic = qos.shard_aircraft_topic(k)
                self.received[topic] = 0
                self.create_subscription(TrackAircraft, topic, lambda m, k=k: self.on_shard_map(m, k),
                                         qos.LATCHED)
            self.map_pub = self.create_publisher(TrackAircraft, qos.TRACK_AIRCRAFT_TOPIC, qos.LATCHED)
            self.published[qos.TRACK_AIRCRAFT_TOPIC] = 0
        else:
            self.create_subscription(TrackAircraft, qos.TRACK_AIRCRAFT_TOPIC, self.on_aircraft, qos.LATCHED)
        self.timer = self.create_timer(self.p["period_s"], self.step)
        # the end of stream is looked for more often than the smoothing period
        self.end_timer = self.create_timer(0.05, self._check_end)

    def _config_from(self, v):
        return TrackingConfig(**{n: v[n] for n in FILTER_NAMES}).validate()

    def _check(self, v):
        self._config_from(v)
        if not 0 <= v["lag_s"] < v["window_s"]:
            raise ValueError("need 0 <= lag_s < window_s")
        if v["max_rows_per_message"] < 1:
            raise ValueError("max_rows_per_message must be >= 1")
        for k in ("period_s", "end_s", "diagnostics_period_s", "step_data_s", "end_timeout_s", "segment_s"):
            if not (np.isfinite(v[k]) and v[k] > 0):
                raise ValueError(f"{k} must be finite and > 0")

    def _apply(self, v, changed):
        self.config = self._config_from(v)
        for k in self.p:
            self.p[k] = v[k]
        self.end.timeout_s = v["end_timeout_s"]
        if self.window is not None:
            self.window.config = self.config
            self.window.set_timing(v["window_s"], v["lag_s"], v["end_s"], v["segment_s"])
        if "period_s" in changed:
            self.timer.cancel()
            self.timer = self.create_timer(v["period_s"], self.step)
        if "diagnostics_period_s" in changed:
            self.diag.set_period(v["diagnostics_period_s"])

    def on_sites(self, msg):
        if self.sites is not None:
            return
        try:
            self.sites = convert.sites_from_msg(msg)
        except ValueError as exc:
            self.get_logger().error(f"bad /radar/sites message: {exc}")
            return
        self.index = {s.radar_id: i for i, s in enumerate(self.sites)}
        if self.n_shards == 1:
            self.retracked = self._restore_renames()
        self.get_logger().info(f"{len(self.sites)} radars: {', '.join(self.index)}")
        for m in self.waiting:
            self.on_tracks(m, counted=True)
        self.waiting = []


    def _restore_renames(self):
        """A RetrackedPlots: a restart's (RADAR_BIAS_INCARNATION > 0) from the renames file,
        published again at once; a new run's empty (and the file of an earlier run gone)."""
        import os
        from radar_bias.ros.diagnostics import incarnation
        from radar_bias.tracking.dedup import RetrackedPlots
        path = self.p["renames_file"]
        if path and incarnation() == 0 and os.path.exists(path):
            os.unlink(path)
        if not path or incarnation() == 0 or not os.path.exists(path):
            return RetrackedPlots(len(self.sites))
        try:
            r, self.renames_seed = RetrackedPlots.load(path, len(self.sites))
        except ValueError as exc:
            self.diag.count("renames_file_errors")
            self.get_logger().error(f"{exc}: starting without the renames")
            return RetrackedPlots(len(self.sites))
        self.get_logger().info(f"restart: {len(r.new_ids)} renames of association process "
                               f"{r.incarnation} taken back from {path}")
        if r.continues:
            self._publish_renames(r)
        return r

    def _save_renames(self):
        """Write the renames file if its content changed (renames grew, labels moved)."""
        if not self.p["renames_file"] or self.retracked is None or not self.retracked.continues:
            return
        doc = self.retracked.state(self.window.aircraft.lookup)
        if doc == self.renames_saved:
            return
        try:
            write_json(self.p["renames_file"], doc)
        except OSError as exc:
            self.diag.count("renames_file_errors")
            self.get_logger().error(f"cannot write the renames file: {exc}", throttle_duration_sec=10.0)
            return
        self.renames_saved = doc

    def on_tracks(self, msg, counted=False):
        if self.cpu_at_first is None:           # CPU of the stream, start-up excluded
            self.cpu_at_first = time.process_time()
        if not counted:
            if self.seen.duplicate(msg):
                self.diag.count("duplicate_messages")
                return
            self.received[qos.TRACK_PLOTS_TOPIC] += 1
        if self.sites is None:
            self.waiting.append(msg)
            return
        if self.window is None:
            frame = LocalFrame(msg.frame_latitude_rad, msg.frame_longitude_rad, msg.frame_height_m)
            self.window = SmoothingWindow(self.sites, frame, self.config, self.p["window_s"],
                                          self.p["lag_s"], self.p["end_s"], segment_s=self.p["segment_s"])
            if self.renames_seed is not None:       # the labels the old ids had (renames_file)
                self.window.set_aircraft(*self.renames_seed, map_time_s=-np.inf, merge=True)
                self.renames_seed = None
            if self.n_shards > 1:
                from radar_bias.tracking.shards import ShardMerge, strip_edges
                self.merge = ShardMerge(self.n_shards, strip_edges(frame, self.sites, self.n_shards),
                                        self.p["shard_overlap_m"])
                for k, m in getattr(self, "early_maps", {}).items():
                    self.on_shard_map(m, k)
                for m in getattr(self, "waiting_border", []):
                    self.received[qos.TRACK_PLOTS_BORDER_TOPIC] -= 1
                    self.on_border(m)
                self.waiting_border = []
        a = convert.read_arrays(msg, convert.TRACK_PLOT_FIELDS)
        if len({len(v) for v in a.values()}) != 1:
            self.diag.count("rejected_unequal_lengths", max(len(v) for v in a.values()))
            self.get_logger().error("TrackPlots with arrays of unequal length rejected")
            return
        lut = np.array([self.index.get(r, -1) for r in msg.radar_ids] or [-1])
        ri = a["radar_index"].astype(np.int64)
        radar = np.where(ri < len(msg.radar_ids), lut[np.minimum(ri, len(lut) - 1)], -1)
        good = radar >= 0
        if not good.all():
            self.diag.count("rejected_unknown_radar", int((~good).sum()))
        track_id = a["track_id"][good]
        if self.retracked is not None:
            from radar_bias.ros.resend import message_id
            mid = message_id(msg)
            keep, track_id, grew = self.retracked.take(
                mid[0] if mid else 0, radar[good], a["time_s"][good], a["range_m"][good], track_id,
                held=self._held_plots)
            if grew:      # plots of the new ids already held (none in order) continue the old too
                self.window.rename_tracks(self.retracked.rename)
                self._publish_renames()
                self._save_renames()
                self.get_logger().info(f"association process {self.retracked.incarnation}: "
                                       f"{len(self.retracked.new_ids)} of its tracks continue earlier ones "
                                       f"({self.retracked.dropped} plots it sent again dropped)",
                                       throttle_duration_sec=2.0)
            if not keep.all():
                self.diag.count("retracked_plots_dropped", int((~keep).sum()))
                good = np.flatnonzero(good)[keep]
                track_id = track_id[keep]
        plots = PlotTable.from_arrays(radar=radar[good], time_s=a["time_s"][good],
                                      range_m=a["range_m"][good], azimuth_rad=a["azimuth_rad"][good],
                                      altitude_m=a["altitude_m"][good],
                                      target_address=a["target_address"][good],
                                      track_number=a["track_number"][good])
        self.window.add(plots, track_id)
        if self.merge is not None:
            from radar_bias.tracking.shards import plot_east, plot_keys
            self.merge.add_owned(plot_keys(plots.radar, plots.time_s, plots.range_m), a["track_id"][good],
                                 plot_east(self.sites, self.window.frame, self.config, plots))
        self.diag.count("plots_in", len(plots))
        # a fast replay moves minutes of data per timer tick: keep up with the data, so that
        # little is left for the final step
        if self.window.newest - self.last_step_data >= self.p["step_data_s"]:
            self.step()

    def _publish_renames(self, r=None):
        """The renames of the current association process, for the estimator (it reads
        that process's maps in the ids the rows carry)."""
        r = self.retracked if r is None else r
        msg = TrackAircraft()
        msg.header.frame_id = f"renames/{r.incarnation}"
        msg.track_id = convert._to_array(r.new_ids, "q")
        msg.aircraft_id = convert._to_array(r.old_ids, "q")
        self.renames_pub.publish(msg)

    def _held_plots(self):
        w = self.window
        w.rename_tracks(lambda t: t)          # consolidates the pieces
        return w.plots.radar, w.plots.time_s, w.plots.range_m, w.track_id

    def on_aircraft(self, msg):
        tracks = np.frombuffer(msg.track_id, np.int64) if len(msg.track_id) else np.zeros(0, np.int64)
        labels = np.frombuffer(msg.aircraft_id, np.int64) if len(msg.aircraft_id) else np.zeros(0, np.int64)
        if len(tracks) != len(labels):
            self.diag.count("rejected_aircraft_maps")
            self.get_logger().error("TrackAircraft with arrays of unequal length rejected")
            return
        self.received[qos.TRACK_AIRCRAFT_TOPIC] = max(self.received[qos.TRACK_AIRCRAFT_TOPIC],
                                                      map_sequence(msg))
        k = map_incarnation(msg)
        if k != self.map_incarnation:
            # a restarted association: its maps know only its own tracks (new ids); the
            # earlier tracks keep the labels of the last map of the process before
            self.get_logger().warning(f"aircraft maps of association process {k} (was "
                                      f"{self.map_incarnation}): merging them with the known labels")
        self.map_incarnation = k
        self.aircraft = (tracks.copy(), labels.copy(),
                         msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)

    # -- association shards (tracking.shards)
    def on_border(self, msg):
        """Border copies of a shard: the plot keys name the owner's track (ShardMerge)."""
        from radar_bias.tracking.shards import plot_keys
        self.received[qos.TRACK_PLOTS_BORDER_TOPIC] += 1
        if self.sites is None or self.merge is None:
            self.waiting_border = getattr(self, "waiting_border", []) + [msg]
            return
        a = convert.read_arrays(msg, convert.TRACK_PLOT_FIELDS)
        if len({len(v) for v in a.values()}) != 1:
            self.diag.count("rejected_unequal_lengths", max(len(v) for v in a.values()))
            return
        lut = np.array([self.index.get(r, -1) for r in msg.radar_ids] or [-1])
        radar = lut[np.minimum(a["radar_index"].astype(np.int64), len(lut) - 1)]
        self.merge.add_border(plot_keys(radar, a["time_s"], a["range_m"]), a["track_id"])
        self.diag.count("border_copies", len(radar))

    def on_shard_map(self, msg, shard):
        tracks = np.frombuffer(msg.track_id, np.int64) if len(msg.track_id) else np.zeros(0, np.int64)
        labels = np.frombuffer(msg.aircraft_id, np.int64) if len(msg.aircraft_id) else np.zeros(0, np.int64)
        if len(tracks) != len(labels):
            self.diag.count("rejected_aircraft_maps")
            return
        topic = qos.shard_aircraft_topic(shard)
        self.received[topic] = max(self.received[topic], map_sequence(msg))
        if self.merge is None:                      # before the first TrackPlots: the latest only
            self.early_maps = {**getattr(self, "early_maps", {}), shard: msg}
            return
        self.merge.set_map(shard, tracks.copy(), labels.copy())
        self.shard_stamp[shard] = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self._merged_map()

    def _merged_map(self):
        """The shards' maps merged (track identities across borders united), kept for the
        next step and republished on /tracks/aircraft for the estimator."""
        tracks, labels = self.merge.aircraft_map()
        # rows of tracks still unknown to a map this recent never confirmed: the oldest shard's
        stamp = min(self.shard_stamp.values()) if len(self.shard_stamp) == self.n_shards else 0.0
        self.aircraft = (tracks, labels, stamp)
        msg = TrackAircraft()
        convert.stamp_from_s(msg.header.stamp, max(stamp, 0.0))
        msg.header.frame_id = f"aircraft_map/{self.published[qos.TRACK_AIRCRAFT_TOPIC] + 1}"
        msg.track_id = convert._to_array(tracks, "q")
        msg.aircraft_id = convert._to_array(labels, "q")
        self.map_pub.publish(msg)
        self.published[qos.TRACK_AIRCRAFT_TOPIC] += 1

    def step(self, final=False):
        if self.window is None:
            self._check_end()
            return
        if self.merge is not None:
            # one track id per track across the shards' borders (ids learnt so far)
            self.window.rename_tracks(self.merge.canonical)
        if getattr(self, "aircraft", None) is not None:
            tracks, labels, stamp = self.aircraft
            if self.retracked is not None and self.map_incarnation > 0:
                # the restarted association's ids that continue old tracks and aircraft
                tracks, labels = self.retracked.rename_map(tracks, labels, self.window.aircraft.lookup)
            self.window.set_aircraft(tracks, labels, stamp, merge=self.map_incarnation > 0)
            self.aircraft = None
            self._save_renames()          # the old ids' labels as this map left them
        if not final and self.window.newest - self.last_step_data < self.p["min_step_s"]:
            self._check_end()
            return
        self.last_step_data = self.window.newest
        t0 = time.perf_counter()
        rows = self.window.step(final)
        self.smooth_seconds += time.perf_counter() - t0
        n = len(rows["time_s"])
        rows["radar_index"] = rows["radar"]
        # bounded messages (large samples fragment badly in DDS); rows of a track may span two
        for a in range(0, n, self.p["max_rows_per_message"]):
            part = {k: (v[6 * a:6 * (a + self.p["max_rows_per_message"])] if k == "position_covariance"
                        else v[a:a + self.p["max_rows_per_message"]]) for k, v in rows.items()}
            msg = TrackSmoothed()
            msg.radar_ids = [s.radar_id for s in self.sites]
            convert.set_frame(msg, self.window.frame)
            convert.stamp_from_s(msg.header.stamp, float(np.nanmax(part["time_s"])))
            convert.fill_arrays(msg, convert.TRACK_SMOOTHED_FIELDS, part)
            self.pub.publish(msg)
            self.published[qos.TRACK_SMOOTHED_TOPIC] += 1
        self.diag.count("rows_out", n)
        del rows
        part = msg = None
        release_free_memory()             # the step's arrays (~0.2-0.5 kB a row) are free now
        if self.merge is not None:
            # identities and plot keys only while a row or a shard's map still names them
            self.merge.forget_before(self.window.newest - self.window.max_wait_s)
            in_use = [self.window.track_id] + [m[0] for m in self.merge.maps.values()] + \
                [m[1] for m in self.merge.maps.values()]
            self.merge.forget_tracks(np.concatenate(in_use))
        if not final:
            self._check_end()

    def _check_end(self):
        if self.end.sent or (self.sites is None and (self.waiting or self.end.incarnation > 0)):
            # a restart near the end: the sites first (the re-sent plots wait for them)
            return
        subs = [self.tracks_sub]
        if self.n_shards > 1:
            # the shards' markers summed into one (each counts its own messages)
            names = [f"association_{k}" for k in range(self.n_shards)]
            if "association" not in self.end.markers and all(n in self.end.markers for n in names):
                total = {}
                for n in names:
                    for t, c in self.end.markers[n].items():
                        total[t] = total.get(t, 0) + int(c)
                self.end.markers["association"] = total
            subs.append(self.border_sub)
        if self.end.settle("association", self.received, subscriptions=subs) != "waiting":
            if self.window is not None:
                if self.merge is not None:
                    self._merged_map()
                self.step(final=True)
            self.end.send(dict(self.published), cpu_s=time.process_time(),
                          stream_cpu_s=time.process_time() - (self.cpu_at_first or 0.0), smooth_s=self.smooth_seconds)
            self.diag.publish()

    def _status(self):
        extra = {"smooth_seconds": f"{self.smooth_seconds:.3f}",
                 "received_batches": self.received[qos.TRACK_PLOTS_TOPIC],
                 "published_batches": self.published[qos.TRACK_SMOOTHED_TOPIC]}
        if self.end.lost:
            return ERROR, f"stream incomplete: {self.end.incomplete()}", extra
        if self.window is None:
            return WARN, "waiting for tracks", extra
        extra["window_rows"] = self.window.held_rows()
        extra["known_tracks"] = len(self.window.aircraft)
        return OK, "smoothing", extra


def main(args=None):
    return spin_node(Tracker, args)


if __name__ == "__main__":
    raise SystemExit(main())
