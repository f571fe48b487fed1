"""estimator: bias estimation on a timer over the whole stream or a sliding window.

With ``method: parametric`` and ``accumulate: true`` (the default) the node sums every
aircraft's contribution to the normal equations over the whole stream
(``estimators.live.accumulate.StreamAccumulator``: an aircraft is fitted once, when it has been
silent for ``close_after_s``; each period solves the sums plus the open aircraft; optional
forgetting ``forget_s``), so the final estimate of a long stream is the offline one and a
period costs the same after 24 hours as after one. Otherwise (another method, or
``accumulate: false``) the method runs on the last ``window_s`` of rows, as below; after a
switch from accumulating, that window starts filling at the switch.

Subscribes ``/tracks/smoothed`` (TrackSmoothed) and ``/tracks/aircraft`` (latched), keeps
the last ``window_s`` seconds in a ``estimators.live.window.EstimateWindow`` and every ``period_s``
(wall clock) runs the method named by ``method`` (parametric | geometric | nonparametric |
least-squares | maximum-likelihood; each method's own settings are parameters
``<method with _>.<field>``, e.g. ``least_squares.iterations``). The estimation runs in a
worker thread so that the node keeps taking messages and answering parameter requests.

Publishes ``/bias/estimates`` (BiasEstimateArray, transient local) after every run. The
published estimates are stable (``io.estimate_state.EstimateState``): a radar's estimate is
replaced only by a new *valid* one that passes the safety gate (``monitoring.monitor``:
plausible bounds ``gate.*``, no jump of more than ``gate.max_jump_sigma`` without a
confirmed change; a rejected estimate is logged at ERROR, the last valid one stays), and
every change is logged. The header stamp is the wall time of the newest accepted estimate.
The valid estimates are saved to ``state_file`` after each run and restored (and published
at once) on start.

Monitoring (``change.*``; monitoring/change.py, estimators/live/blocks.py): every ``change.block_s``
of data time (on a fixed grid), once the data are ``change.settle_s`` past the block, the
method is also run on that block's rows alone, in the same worker; the change detector of
each radar compares it with the earlier blocks. While a radar's change is *suspected* its
published estimate is held; once *confirmed*, the change is announced on ``/bias/changes``
(std_msgs/String JSON, latched: ``{"epochs": {radar: data time of its last confirmed
change}, "changes": [...]}``; the corrector lets that radar's estimate jump once), and the
radar's estimate comes from the rows since the change (every radar's, at most
``change.post_window_s``) instead of the accumulated or windowed one, which mixes the old
bias with the new.

/diagnostics: besides the node's own status, one status per radar,
``radar_bias/estimator/<radar_id>`` (``monitoring.status``): ERROR while its newest estimate
stands rejected by the gate (with the reason), WARN when a bias exceeds its EUROCONTROL
limit (``limits.*``) or the estimator's self-check of the radar failed, OK otherwise; the
values are the applied estimate, its sigmas, the limit margins, the gate's decision and the
estimator's self-checks (``result.info["checks"][radar_id]``, when the method reports them).
The node's own status carries the last run's altitude model (``altitude_model``, and when
it is ``pressure`` the fitted ``altitude_offset_m`` and ``isa_deviation_k``:
``estimators.altitude.nuisance_status_values``), from which the demo report's CRLB is
computed with the same altitude nuisance.

At the end of a replay (the tracker's end-of-stream marker, see runtime.EndOfStream) the
node runs one final estimate over everything received, publishes it and sends its own
marker, which the pipeline waits for.
"""
from __future__ import annotations

import concurrent.futures
import threading
import time
import traceback

import numpy as np
from rclpy.node import Node

from radar_bias.model.geodesy import LocalFrame
from radar_bias.io.estimate_state import EstimateState, describe_change
from radar_bias.estimators.live.window import EstimateWindow
from radar_bias.estimators import ESTIMATORS, METHODS, make_estimator
from radar_bias.estimators.altitude import nuisance_status_values
from radar_bias.ros import convert
from radar_bias.ros import qos
from radar_bias.monitoring.change import ChangeConfig
from radar_bias.monitoring.gate import GateConfig
from radar_bias.monitoring.limits import LimitsConfig
from radar_bias.monitoring.monitor import NetworkMonitor
from radar_bias.monitoring.pacing import PROCESSED_KEY
from radar_bias.ros.diagnostics import ERROR, OK, WARN, Diagnostics
from radar_bias.ros.malloc import release_free_memory
from radar_bias.ros.params import (CHANGE_DOC, GATE_DOC, LIMITS_DOC, ParameterGuard, declare,
                                   declare_config, prefixed)
from radar_bias.ros.runtime import EndOfStream, spin_node
from radar_bias.nodes.tracker import map_incarnation, map_sequence
from radar_bias_msgs.msg import (BiasEstimate, BiasEstimateArray, RadarSiteArray, TrackAircraft,
                                 TrackSmoothed)


def param_prefix(method: str) -> str:
    return method.replace("-", "_")


def method_params(values: dict, method: str) -> dict:
    """Flat parameter dict for ``make_estimator(method, ...)`` from the node's values."""
    return {f"{method}.{k}": v for k, v in prefixed(values, param_prefix(method)).items()}


def monitoring_configs(values: dict):
    """(GateConfig, LimitsConfig, ChangeConfig) from the parameters gate.*, limits.*, change.*
    (validated: ValueError with the reason)."""
    return (GateConfig(**prefixed(values, "gate")).validate(),
            LimitsConfig(**prefixed(values, "limits")).validate(),
            ChangeConfig(**prefixed(values, "change")).validate())


def declare_monitoring(node) -> None:
    declare_config(node, GateConfig, prefix="gate", docs=GATE_DOC)
    declare_config(node, LimitsConfig, prefix="limits", docs=LIMITS_DOC)
    declare_config(node, ChangeConfig, prefix="change", docs=CHANGE_DOC)


def radar_checks(info: dict) -> dict:
    """{radar_id: {check: value}} of an estimator result's self-checks
    (``info["checks"]``), {} when the method reports none."""
    checks = info.get("checks") if isinstance(info, dict) else None
    return {str(r): dict(c) for r, c in checks.items()} if isinstance(checks, dict) else {}


class Estimator(Node):
    def __init__(self, **node_kwargs):
        super().__init__("estimator", **node_kwargs)
        self.p = {
            "method": declare(self, "method", "parametric", "estimator: " + " | ".join(METHODS)),
            "period_s": declare(self, "period_s", 30.0, "estimation period [s, wall]",
                                value_range=(0.05, 86400.0)),
            "period_data_s": declare(self, "period_data_s", 1800.0, "accumulate: a period also once "
                                     "the rows have advanced this much (a fast replay), so that the "
                                     "rows held do not depend on the replay rate [s, data time]",
                                     value_range=(1.0, 86400.0)),
            "window_s": declare(self, "window_s", 3600.0, "sliding window of smoothed tracks [s, data time]",
                                value_range=(1.0, 7 * 86400.0)),
            "min_rows": declare(self, "min_rows", 200, "no estimate before this many smoothed rows",
                                value_range=(1, 10**9)),
            "state_file": declare(self, "state_file", "", "JSON file of the last valid estimates "
                                  "(restored on start); empty = none", read_only=True),
            "diagnostics_period_s": declare(self, "diagnostics_period_s", 1.0, "diagnostics period [s]",
                                            value_range=(0.05, 3600.0)),
            "accumulate": declare(self, "accumulate", True, "parametric: sum every aircraft's "
                                  "contribution over the whole stream (estimators.live.accumulate) "
                                  "instead of refitting the window"),
            "close_after_s": declare(self, "close_after_s", 600.0, "accumulate: an aircraft without "
                                     "a row this long before the stream is complete (the slowest "
                                     "radar's newest row) is closed [s, data time]",
                                     value_range=(1.0, 86400.0)),
            "radar_silent_s": declare(self, "radar_silent_s", 1800.0, "accumulate: a radar this far "
                                      "behind the newest row no longer holds aircraft open [s, data time]",
                                      value_range=(1.0, 86400.0)),
            "forget_s": declare(self, "forget_s", 0.0, "accumulate: exponential forgetting time "
                                "constant of closed aircraft (0 = off) [s, data time]",
                                value_range=(0.0, 1e9)),
            "relinearise_sigma": declare(self, "relinearise_sigma", 0.5, "accumulate: refit an open "
                                         "aircraft when the estimate moved by this many sigma",
                                         value_range=(1e-3, 1e3)),
            "end_timeout_s": declare(self, "end_timeout_s", 30.0, "after the tracker's end marker, "
                                     "finish with an error once no announced message has arrived "
                                     "for this long [s, wall]", value_range=(0.1, 86400.0)),
            "journal_period_s": declare(self, "journal_period_s", 0.5, "with a state_file: write the "
                                        "messages taken to <state_file>.journal this often, so that "
                                        "a restarted process rebuilds its data (0 = off) [s, wall]",
                                        value_range=(0.0, 3600.0), read_only=True),
            "journal_max_bytes": declare(self, "journal_max_bytes", 512 * 2**20, "journal size at which "
                                         "rows older than window_s are dropped from it",
                                         value_range=(2**20, 2**40), read_only=True),
        }
        for m in METHODS:
            if m in ESTIMATORS:
                declare_config(self, ESTIMATORS[m].config_class, prefix=param_prefix(m))
        declare_monitoring(self)
        values = {name: prm.value for name, prm in self._parameters.items()}
        self._check(values)
        self.guard = ParameterGuard(self, self._check, self._apply)
        self.monitor = NetworkMonitor(*monitoring_configs(values))
        self.state = EstimateState()
        self.window = None
        self.accumulator = None
        self.acc_pending = []          # rows / maps for the accumulator, taken by the worker
        self.acc_pending_since = None  # monotonic time the oldest of them came
        self.acc_behind_runs = 0       # steps behind the stream (open aircraft not refitted)
        self.acc_lock = threading.Lock()
        self.acc_info = {}
        self.data_newest = self.run_data = -float("inf")   # newest row, and at the last run [s, data]
        self.sites = None
        self.before_sites = []         # TrackSmoothed that came before /radar/sites
        from radar_bias.ros.resend import SeenMessages
        from radar_bias.tracking.dedup import RecentRows
        self.seen = SeenMessages()      # messages taken (the tracker may send some again)
        self.recent_rows = RecentRows()
        self.aircraft = None
        self.received = {qos.TRACK_SMOOTHED_TOPIC: 0, qos.TRACK_AIRCRAFT_TOPIC: 0}
        self.published = {qos.ESTIMATES_TOPIC: 0}
        self.last_digest = None        # of the last /bias/estimates message (ros.convert.estimates_digest)
        self.runs = self.failures = 0
        self.last_error = ""
        self.last_seconds = 0.0
        self.altitude_report = None     # the last run's info["altitude_model"], for /diagnostics
        self.last_method = ""
        self.worker = concurrent.futures.ThreadPoolExecutor(max_workers=1)
        self.future = None
        # monitoring jobs (block estimates, estimates since a change) on the same worker
        self.blocks = None
        self.mon_queue = []
        self.mon_future = None
        self.block_runs = 0
        # flow control (monitoring.pacing): the data time up to which the input is processed
        self.run_newest = float("nan")           # newest row time the running estimation took
        self.processed_newest = float("nan")     # ... the last finished one took
        self.post_final_done = False
        self.final_waiting = False
        self.changes = []
        self.final_pending = False
        self.diag = Diagnostics(self, self.p["diagnostics_period_s"], self._status, rate_keys=("rows_in",),
                                substatus=self._radar_statuses, heartbeat=self._heartbeat)
        self.pub = self.create_publisher(BiasEstimateArray, qos.ESTIMATES_TOPIC, qos.LATCHED)
        from std_msgs.msg import String
        self._string = String
        self.changes_pub = self.create_publisher(String, qos.CHANGES_TOPIC, qos.LATCHED)
        self.end = EndOfStream(self, "estimator", timeout_s=self.p["end_timeout_s"])
        self.journal = None
        self.journal_bound_at = 0.0      # journal bytes at which the next bound runs (_bound_journal)
        if self.p["state_file"] and self.p["journal_period_s"] > 0:
            from radar_bias.io.journal import MessageJournal
            self.journal = MessageJournal(self.p["state_file"] + ".journal")
        if self.p["state_file"]:
            why = self.state.load(self.p["state_file"])
            if why is None:
                kept = self.monitor.guard.seed(list(self.state.current.values()), self.state.epochs)
                self.state.current = {b.radar_id: b for b in kept}
                self.get_logger().info(f"restored {len(self.state.current)} estimates "
                                       f"({self.state.method}) from {self.p['state_file']}")
                self.publish()
            else:
                self.get_logger().info(why)
        self.create_subscription(RadarSiteArray, qos.SITES_TOPIC, self.on_sites, qos.LATCHED)
        self.smoothed_sub = self.create_subscription(TrackSmoothed, qos.TRACK_SMOOTHED_TOPIC,
                                                     self.on_smoothed, qos.STREAM)
        self.create_subscription(TrackAircraft, qos.TRACK_AIRCRAFT_TOPIC, self.on_aircraft, qos.LATCHED)
        # the tracker's renames after an association restart (tracking.dedup): that process's
        # maps are read in the ids the rows carry
        self.renames = (None, np.zeros(0, np.int64), np.zeros(0, np.int64))
        self.last_map = None           # the last TrackAircraft as received (renamed on use)
        from radar_bias.tracking.window import AircraftMap
        self.maps_before_window = AircraftMap()   # every map merged, until the window holds them
        self.create_subscription(TrackAircraft, qos.TRACK_RENAMES_TOPIC, self.on_renames, qos.LATCHED)
        self.timer = self.create_timer(self.p["period_s"], self.start_run)
        self.poll_timer = self.create_timer(0.05, self.poll)
        if self.journal is not None:
            self._open_journal()
            self.journal_timer = self.create_timer(self.p["journal_period_s"], self._flush_journal)

    # -- parameters
    def _check(self, v):
        from radar_bias.estimators.live.accumulate import AccumulatorConfig
        AccumulatorConfig(close_after_s=v["close_after_s"], forget_s=v["forget_s"],
                          relinearise_sigma=v["relinearise_sigma"],
                          radar_silent_s=v["radar_silent_s"]).validate()
        if v["method"] not in ESTIMATORS:
            raise ValueError(f"unknown method {v['method']!r}; known: {sorted(ESTIMATORS)}")
        for k in ("period_s", "window_s", "diagnostics_period_s", "end_timeout_s", "period_data_s"):
            if not (np.isfinite(v[k]) and v[k] > 0):
                raise ValueError(f"{k} must be finite and > 0")
        if v["min_rows"] < 1:
            raise ValueError("min_rows must be >= 1")
        for m in ESTIMATORS:          # every method's settings must build (validate())
            make_estimator(m, method_params(v, m))
        monitoring_configs(v)

    def _apply(self, v, changed):
        old_method = self.p["method"]
        self.values = v
        for k in self.p:
            self.p[k] = v[k]
        self.end.timeout_s = v["end_timeout_s"]
        if self.window is not None:
            self.window.window_s = v["window_s"]
        if self.accumulator is not None and self.future is None:
            self.accumulator.config = self._acc_config()
        if "period_s" in changed:
            self.timer.cancel()
            self.timer = self.create_timer(v["period_s"], self.start_run)
        if "diagnostics_period_s" in changed:
            self.diag.set_period(v["diagnostics_period_s"])
        if v["method"] != old_method:
            self.get_logger().info(f"method {old_method} -> {v['method']}")
        if any(k.split(".")[0] in ("gate", "limits", "change") for k in changed):
            self.monitor.configure(*monitoring_configs(v))
            c = self.monitor.change_config
            if self.blocks is not None:
                self.blocks.configure(c.block_s, c.settle_s, c.post_window_s)

    # -- the journal of the messages taken (a restart rebuilds the data from it)
    JOURNAL_SMOOTHED, JOURNAL_AIRCRAFT, JOURNAL_RENAMES = 1, 2, 3

    def _open_journal(self):
        """A restart (RADAR_BIAS_INCARNATION > 0) takes the journal's messages again; a new
        run starts an empty journal."""
        from rclpy.serialization import deserialize_message
        from radar_bias.ros.diagnostics import incarnation
        if incarnation() == 0:
            self.journal.reset()
            return
        n = rows = 0
        for kind, payload in list(self.journal.records()):
            if kind == self.JOURNAL_AIRCRAFT:
                self.on_aircraft(deserialize_message(payload, TrackAircraft), journal=False)
            elif kind == self.JOURNAL_RENAMES:
                self.on_renames(deserialize_message(payload, TrackAircraft), journal=False)
            elif kind == self.JOURNAL_SMOOTHED:
                msg = deserialize_message(payload, TrackSmoothed)
                rows += len(msg.time_s)
                self.on_smoothed(msg, journal=False)
            n += 1
        self.diag.count("journal_rows_restored", rows)
        self.get_logger().info(f"restart: took {n} messages ({rows} rows) again from {self.journal.path}")

    def _journal(self, kind, msg):
        if self.journal is not None:
            from rclpy.serialization import serialize_message
            self.journal.append(kind, serialize_message(msg))

    def _flush_journal(self):
        try:
            self.journal.flush()
        except OSError as exc:
            self.diag.count("journal_errors")
            self.get_logger().error(f"cannot write the journal: {exc}", throttle_duration_sec=10.0)
            return
        if self.journal.bytes > max(self.p["journal_max_bytes"], self.journal_bound_at):
            self._bound_journal()

    def _bound_journal(self):
        """Keep the newest renames and aircraft map and the rows of the last window_s.

        The stamps are read from the CDR bytes (``io.cdr.header_stamp_sec``), and the next
        bound waits until the journal has grown by half again: when the window holds more
        than ``journal_max_bytes`` (a 48-radar network's 15 minutes), nothing can be dropped,
        and bounding at every flush kept the executor busy for minutes (the watchdog then
        restarted the estimator, which met the same journal)."""
        from radar_bias.io.cdr import header_stamp_sec
        records = list(self.journal.records())
        maps = [r for r in records if r[0] == self.JOURNAL_RENAMES][-1:] + \
            [r for r in records if r[0] == self.JOURNAL_AIRCRAFT][-1:]
        stamps = [header_stamp_sec(p) if k == self.JOURNAL_SMOOTHED else None for k, p in records]
        newest = max((s for s in stamps if s is not None), default=0)
        keep = [r for r, s in zip(records, stamps)
                if s is not None and s >= newest - self.p["window_s"]]
        self.journal.keep(maps + keep)
        self.journal_bound_at = 1.5 * self.journal.bytes
        self.get_logger().warning(f"journal over {self.p['journal_max_bytes']} bytes: kept the last "
                                  f"{self.p['window_s']:g} s of rows ({self.journal.bytes} bytes; next "
                                  f"bound at {self.journal_bound_at:.0f})")

    # -- input
    def on_sites(self, msg):
        if self.sites is not None:
            return
        try:
            self.sites = convert.sites_from_msg(msg)
        except ValueError as exc:
            self.get_logger().error(f"bad /radar/sites message: {exc}")
            return
        self.state.set_radars([s.radar_id for s in self.sites])
        waiting, self.before_sites = self.before_sites, []
        for m in waiting:
            self.received[qos.TRACK_SMOOTHED_TOPIC] -= 1       # counted when it came
            self.on_smoothed(m, journal=False, held=True)      # journaled when it came

    def on_renames(self, msg, journal=True):
        """The tracker's renames of association process k (journaled: a restarted estimator
        reads the journal's maps as its predecessor did). Renames that grew apply at once to
        the last map of that process, not only to the next one."""
        try:
            k = int(msg.header.frame_id.rpartition("/")[2])
        except ValueError:
            self.diag.count("rejected_renames")
            return
        new = np.frombuffer(msg.track_id, np.int64) if len(msg.track_id) else np.zeros(0, np.int64)
        old = np.frombuffer(msg.aircraft_id, np.int64) if len(msg.aircraft_id) else np.zeros(0, np.int64)
        if len(new) != len(old) or np.any(np.diff(new) <= 0):
            self.diag.count("rejected_renames")
            return
        k0, new0, old0 = self.renames
        if k0 == k and np.array_equal(new0, new) and np.array_equal(old0, old):
            return                     # the same renames again (a restarted tracker's, latched)
        if journal:
            self._journal(self.JOURNAL_RENAMES, msg)
        self.renames = (k, new.copy(), old.copy())
        if self.last_map is not None and map_incarnation(self.last_map) == k:
            self.on_aircraft(self.last_map, journal=False)

    def on_aircraft(self, msg, journal=True):
        """An aircraft map; a restarted association's is read in the tracker's ids, its labels
        taking the old labels of the tracks they continue: known from every map taken so far
        (the window's merge of them, or before the window, ``maps_before_window``: a restart
        takes its journal's maps before the sites, and the last map alone lacks the labels of
        the tracks that left the association's window)."""
        if journal:
            self._journal(self.JOURNAL_AIRCRAFT, msg)
        tracks = np.frombuffer(msg.track_id, np.int64) if len(msg.track_id) else np.zeros(0, np.int64)
        labels = np.frombuffer(msg.aircraft_id, np.int64) if len(msg.aircraft_id) else np.zeros(0, np.int64)
        if len(tracks) != len(labels):
            self.diag.count("rejected_aircraft_maps")
            return
        self.last_map = msg
        known = self.window.aircraft if self.window is not None else self.maps_before_window
        k, new_ids, old_ids = self.renames
        if k is not None and k == map_incarnation(msg) and len(new_ids):
            from radar_bias.tracking.dedup import rename_aircraft_map
            tracks, labels = rename_aircraft_map(tracks, labels, new_ids, old_ids, k, known.lookup)
            self.diag.count("renamed_maps")
        self.received[qos.TRACK_AIRCRAFT_TOPIC] = max(self.received[qos.TRACK_AIRCRAFT_TOPIC],
                                                      map_sequence(msg))
        self.aircraft = (tracks.copy(), labels.copy())
        known.update(*self.aircraft)
        if self.blocks is not None:
            self.blocks.update_aircraft(*self.aircraft)
        if self.accumulator is not None:
            with self.acc_lock:
                self.acc_pending.append(("map", self.aircraft))

    def on_smoothed(self, msg, journal=True, held=False):
        if not held and self.seen.duplicate(msg):   # sent again by the tracker for a joining reader
            self.diag.count("duplicate_messages")
            return
        if journal:
            self._journal(self.JOURNAL_SMOOTHED, msg)
        self.received[qos.TRACK_SMOOTHED_TOPIC] += 1
        if self.sites is None:
            # a (re)started estimator may get rows before the latched sites: keep them
            self.diag.count("rows_before_sites", len(msg.time_s))
            self.before_sites.append(msg)
            return
        if self.window is None:
            frame = LocalFrame(msg.frame_latitude_rad, msg.frame_longitude_rad, msg.frame_height_m)
            self.window = EstimateWindow(self.sites, frame, self.p["window_s"])
            self.window.aircraft = self.maps_before_window        # every map so far
            from radar_bias.tracking.window import AircraftMap
            self.maps_before_window = AircraftMap()
        a = convert.read_arrays(msg, convert.TRACK_SMOOTHED_FIELDS)
        n = len(a["time_s"])
        if any(len(v) != (6 * n if k == "position_covariance" else n) for k, v in a.items()):
            self.diag.count("rejected_unequal_lengths", n)
            self.get_logger().error("TrackSmoothed with arrays of unequal length rejected")
            return
        a = self._fresh_rows(msg, a)
        n = len(a["time_s"])
        self._monitor_rows(list(msg.radar_ids), a)
        if self._accumulating():
            if self.accumulator is None:
                self.accumulator = self._make_accumulator(self.window.frame)
                if len(self.window.aircraft):       # every map so far (the window's merge)
                    self.acc_pending.append(("map", (self.window.aircraft.tracks.copy(),
                                                     self.window.aircraft.labels.copy())))
            with self.acc_lock:
                if self.acc_pending_since is None:
                    self.acc_pending_since = time.monotonic()
                self.acc_pending.append(("rows", (list(msg.radar_ids), a["radar_index"], a)))
            self.diag.count("rows_in", n)
            newest = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            self.data_newest = max(self.data_newest, newest)
            if self.data_newest - self.run_data >= self.p["period_data_s"] and self.future is None:
                self.start_run()
            return
        kept = self.window.add(list(msg.radar_ids), a["radar_index"], a)
        self.diag.count("rows_in", kept)

    # -- whole-stream accumulation (parametric)
    def _accumulating(self) -> bool:
        return self.p["method"] == "parametric" and self.p["accumulate"]

    def _make_accumulator(self, frame):
        from radar_bias.estimators.live.accumulate import AccumulatorConfig, StreamAccumulator
        est = make_estimator("parametric", method_params(self._values(), "parametric"))
        return StreamAccumulator(self.sites, frame, est, self._acc_config())

    def _acc_config(self):
        from radar_bias.estimators.live.accumulate import AccumulatorConfig
        return AccumulatorConfig(close_after_s=self.p["close_after_s"], forget_s=self.p["forget_s"],
                                 relinearise_sigma=self.p["relinearise_sigma"],
                                 radar_silent_s=self.p["radar_silent_s"]).validate()

    def _run_accumulator(self, final):
        """Worker thread: take the rows that came in, then one accumulator step."""
        from radar_bias.estimators.live.accumulate import open_refresh_due
        acc = self.accumulator
        with self.acc_lock:
            pending, self.acc_pending = self.acc_pending, []
            since, self.acc_pending_since = self.acc_pending_since, None
        waited = 0.0 if since is None else time.monotonic() - since
        # behind the stream: no refits of open aircraft this step (they would cost more than
        # the closes, and the rows waiting meanwhile are memory)
        refresh = open_refresh_due(waited, self.p["period_s"])
        self.acc_behind_runs += 0 if refresh else 1     # written by the worker only
        for kind, item in pending:
            if kind == "map":
                acc.aircraft.update(*item)
            else:
                acc.add(*item)
        t0 = time.perf_counter()
        result = acc.finish() if final else acc.step(refresh_open=refresh)
        self.acc_info = {k: result.info.get(k, 0) for k in
                         ("accumulated_aircraft", "reclosed_aircraft", "open_aircraft", "held_rows",
                          "open_refits_skipped")}
        seconds = time.perf_counter() - t0
        release_free_memory()         # the period's temporaries (docs: ros/malloc.py)
        return result, seconds

    def _fresh_rows(self, msg, a):
        """The rows not held yet: a restarted tracker smooths again rows its predecessor
        published (its messages then come from a process with incarnation > 0)."""
        from radar_bias.ros.resend import message_id
        from radar_bias.tracking.dedup import plot_ids
        mid = message_id(msg)
        # rows by plot (radar, range, time), not by track: a tracker restarted after the
        # association was may carry a plot under the association's newer track id
        ids = plot_ids(a["radar_index"], a["range_m"])
        if mid is not None and mid[0] > 0:
            fresh = self.recent_rows.fresh(ids, a["time_s"])
            if not fresh.all():
                self.diag.count("duplicate_rows", int((~fresh).sum()))
                a = {k: (v.reshape(-1, 6)[fresh].ravel() if k == "position_covariance" else v[fresh])
                     for k, v in a.items()}
        else:
            self.recent_rows.add(ids, a["time_s"])
        return a

    # -- estimation
    def start_run(self, final=False):
        if self.future is not None or self.window is None:
            return False
        method = self.p["method"]
        if self._accumulating() and self.accumulator is not None:
            if not final and self.diag.counters.get("rows_in", 0) < self.p["min_rows"]:
                return False
            self.last_method = method
            self.run_data = self.data_newest
            self.run_newest = self.data_newest
            self.future = self.worker.submit(self._run_accumulator, final)
            return True
        if not final and len(self.window) < self.p["min_rows"]:
            return False
        try:
            estimator = make_estimator(method, method_params(self._values(), method))
            data = self.window.estimator_input()
        except Exception as exc:   # a bad window must not take the node down
            self._failed(method, exc)
            return False
        self.last_method = method
        self.run_newest = self.window.newest
        self.future = self.worker.submit(self._run, estimator, data)
        return True

    def _values(self):
        return {name: prm.value for name, prm in self._parameters.items()}

    @staticmethod
    def _run(estimator, data):
        t0 = time.perf_counter()
        result = estimator.estimate(data)
        seconds = time.perf_counter() - t0
        del data
        release_free_memory()
        return result, seconds

    def _failed(self, method, exc):
        self.failures += 1
        self.last_error = f"{method}: {type(exc).__name__}: {exc}"
        # the innermost frames: where the worker failed (a future re-raises with the worker's
        # traceback; its outermost frames are this node's polling, which says nothing)
        where = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__, limit=-6))
        self.get_logger().error(f"estimation failed: {self.last_error}\n{where}")

    # -- monitoring: block estimates, change detection, estimates since a change
    def _change_config(self):
        return self.monitor.change_config

    def _monitor_rows(self, radar_ids, a):
        cfg = self._change_config()
        if not cfg.enabled:
            return
        if self.blocks is None:
            from radar_bias.estimators.live.blocks import BlockWindows
            self.blocks = BlockWindows(self.sites, self.window.frame, cfg.block_s, cfg.settle_s,
                                       cfg.post_window_s)
            if len(self.window.aircraft):           # every map so far (the window's merge)
                self.blocks.update_aircraft(self.window.aircraft.tracks, self.window.aircraft.labels)
        self.blocks.add(radar_ids, a["radar_index"], a)
        for t0, t1 in self.blocks.due():
            self.mon_queue.append(("block", (t0, t1)))

    def _poll_monitor(self, final=False):
        """Take a finished monitoring job, start the next one."""
        if self.mon_future is not None and self.mon_future.done():
            fut, self.mon_future = self.mon_future, None
            try:
                kind, meta, result, seconds = fut.result()
            except Exception as exc:
                self._failed(f"{self.last_method} (monitoring)", exc)
            else:
                if kind == "block":
                    self._on_block(meta, result)
                elif kind == "after":
                    self._on_after_change(meta, result)
        if self.mon_future is None and self.mon_queue:
            kind, meta = self.mon_queue.pop(0)
            method = self.p["method"]
            try:
                estimator = make_estimator(method, method_params(self._values(), method))
                data = (self.blocks.block_input(*meta) if kind == "block"
                        else self.blocks.after_change_input(meta))
            except Exception as exc:
                self._failed(f"{method} (monitoring)", exc)
                return
            if data is not None:
                self.mon_future = self.worker.submit(self._mon_job, kind, meta, estimator, data)

    @staticmethod
    def _mon_job(kind, meta, estimator, data):
        t0 = time.perf_counter()
        return kind, meta, estimator.estimate(data), time.perf_counter() - t0

    def _on_block(self, meta, result):
        t0, t1 = meta
        self.block_runs += 1
        for e in self.monitor.add_block(result.biases, t0, t1):
            step = e.step if e.parameter != "azimuth_offset_rad" else np.degrees(e.step)
            unit = {"azimuth_offset_rad": " deg", "range_offset_m": " m", "time_offset_s": " s"}.get(e.parameter, "")
            if e.kind == "suspected":
                self.get_logger().warning(f"{e.radar_id}: bias change suspected in {e.parameter} "
                                          f"(step {step:+.4g}{unit}, statistic {e.statistic:.1f}, block "
                                          f"ending at data time {t1:.0f}); its estimate is held")
                self.diag.count("changes_suspected")
            else:
                n = self.blocks.start_after_change(e.radar_id, e.change_time_s)
                self.get_logger().warning(f"{e.radar_id}: bias change confirmed in {e.parameter} "
                                          f"(step {step:+.4g}{unit}) at data time {e.change_time_s:.0f}, "
                                          f"detected at {t1:.0f}; its estimate now comes from the "
                                          f"data since the change ({n} rows so far)")
                self.diag.count("changes_confirmed")
                self.changes.append(e)
                self.state.epochs = {**self.state.epochs, **self.monitor.epochs()}
                self._publish_changes()
                self.mon_queue.append(("after", e.radar_id))

    def _on_after_change(self, radar_id, result):
        mine = [b for b in result.biases if b.radar_id == radar_id]
        changes = self.state.merge(result.method, self.monitor.guard.review(mine, self.monitor.epochs()))
        for rid, old, new in changes:
            if old is None or not np.array_equal(old.vector(), new.vector()):
                self.get_logger().info(describe_change(rid, old, new) + " (data since its change)")
        st = self.monitor.guard.state.get(radar_id)
        if st is not None and st.error and st.logged != st.last_decision.reason:
            st.logged = st.last_decision.reason
            self.get_logger().error(f"{radar_id}: estimate since the change not applied: "
                                    f"{st.last_decision.reason}")
        if changes:
            self._save_state()
            self.publish()

    def _announced_epochs(self) -> dict:
        """radar -> epoch of its last confirmed change, as announced on /bias/changes (only
        radars with one)."""
        return {r: e for r, e in self.monitor.epochs().items() if e > 0.0} if self.changes else {}

    def _publish_changes(self):
        import json
        doc = {"epochs": self.monitor.epochs(),
               "changes": [{"radar_id": e.radar_id, "parameter": e.parameter, "step": e.step,
                            "change_time_s": e.change_time_s, "detected_at_s": e.detected_at_s}
                           for e in self.changes]}
        self.changes_pub.publish(self._string(data=json.dumps(doc)))

    def _save_state(self):
        if self.p["state_file"] and self.state.current:
            try:
                self.state.save(self.p["state_file"])
            except OSError as exc:
                self.diag.count("state_save_errors")
                self.get_logger().error(f"cannot save state: {exc}")

    def poll(self):
        self._poll_monitor()
        if self.final_waiting and self.future is None and not self.mon_queue and self.mon_future is None \
                and not self.end.sent:
            self.final_pending = self.final_waiting = False
            # the marker names the final estimate and the confirmed changes (the corrector
            # ends once it holds both: an estimate after a step passes its gate only with
            # the change, and the two travel on different topics),
            # and the statuses follow it (the recorder stops on a status newer than the marker)
            self.end.send(dict(self.published), runs=self.runs,
                          rows=0 if self.window is None else len(self.window),
                          estimates_digest=self.last_digest, change_epochs=self._announced_epochs())
            self.diag.publish()
        if self.future is not None and self.future.done():
            fut, self.future = self.future, None
            if np.isfinite(self.run_newest):
                self.processed_newest = float(np.fmax(self.processed_newest, self.run_newest))
            try:
                result, seconds = fut.result()
            except Exception as exc:
                self._failed(self.last_method, exc)
            else:
                self.runs += 1
                self.last_seconds = seconds
                self.last_error = ""
                if isinstance(result.info, dict) and result.info.get("altitude_model"):
                    self.altitude_report = result.info["altitude_model"]
                changes = self.state.merge(result.method, self._gated(result))
                for rid, old, new in changes:
                    if old is None or not np.array_equal(old.vector(), new.vector()):
                        self.get_logger().info(describe_change(rid, old, new))
                invalid = [b.radar_id for b in result.biases if not b.valid]
                if invalid:
                    self.get_logger().info(f"{result.method}: not valid this run (kept the last "
                                           f"valid estimate): {', '.join(invalid)}")
                if self.p["state_file"] and self.state.current:
                    try:
                        self.state.save(self.p["state_file"])
                    except OSError as exc:
                        self.diag.count("state_save_errors")
                        self.get_logger().error(f"cannot save state: {exc}")
                self.publish()
            if self.final_pending and self.blocks is not None and self.blocks.after and \
                    not self.post_final_done:
                # the radars that changed: their final estimate from the data since the change
                self.post_final_done = True
                self.mon_queue.extend(("after", r) for r in self.blocks.after)
            if self.final_pending:
                self.final_waiting = True      # the marker once the monitoring jobs are done
        self._check_end()

    def _gated(self, result):
        """The estimates of a run that pass the monitor (safety gate, held changes); each
        new rejection is logged at ERROR with its reason."""
        after = set(self.blocks.after) if self.blocks is not None else set()
        biases = [b for b in result.biases if b.radar_id not in after]
        accepted = self.monitor.review(biases, radar_checks(result.info))
        for b in biases:
            st = self.monitor.guard.state.get(b.radar_id)
            if st is not None and st.error and st.last_decision.reason != st.logged:
                st.logged = st.last_decision.reason
                self.get_logger().error(f"{b.radar_id}: {result.method} estimate not applied, the "
                                        f"last valid one stays: {st.last_decision.reason}")
            elif st is not None and not st.error:
                st.logged = None
        return accepted

    def _heartbeat(self):
        """(progress, input waiting): rows taken plus runs finished; input waits once the
        tracker's marker is in and no run is in flight (a long estimation is not a stall:
        it runs in the worker thread while this thread keeps beating)."""
        waiting = (self.end.pending("tracker") and self.future is None and self.mon_future is None
                   and not self.final_pending)
        return self.diag.counters.get("rows_in", 0) + self.runs + self.failures + self.block_runs, waiting

    def _processed_data_time(self) -> float:
        """Data time up to which the input is processed (monitoring.pacing): the newest row
        the last finished estimation took, or the end of the oldest block still waiting for
        its estimate if that is earlier; nan before the first estimation."""
        t = self.processed_newest
        blocks = [meta[1] for kind, meta in self.mon_queue if kind == "block"]
        return min(t, min(blocks)) if blocks and np.isfinite(t) else t

    def _radar_statuses(self):
        ids = list(self.state.radar_ids) + [r for r in self.monitor.guard.state if r not in self.state.radar_ids]
        return [(s.radar_id, s.level, s.message, s.values) for s in self.monitor.statuses(ids)]

    def publish(self):
        msg = convert.fill_estimates_msg(BiasEstimateArray(), BiasEstimate,
                                         self.state.method or self.p["method"], self.state.published())
        newest = self.state.newest_update_unix_s()
        if newest > 0:      # the stamp says how old the newest estimate is, not when it was resent
            msg.header.stamp.sec = int(newest)
            msg.header.stamp.nanosec = int((newest - int(newest)) * 1e9) % 1_000_000_000
        else:
            msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(msg)
        self.published[qos.ESTIMATES_TOPIC] += 1
        self.last_digest = convert.estimates_digest(msg)

    def _check_end(self):
        if self.end.sent or self.final_pending or self.future is not None or \
                (self.sites is None and (self.before_sites or self.end.incarnation > 0)):
            # a restart near the end: the sites first (the re-sent rows wait for them)
            return
        state = self.end.settle("tracker", self.received, {qos.TRACK_SMOOTHED_TOPIC},
                                [self.smoothed_sub])
        if state == "waiting":
            return
        if self.blocks is not None:
            for t0, t1 in self.blocks.due(final=True):     # the last complete blocks
                self.mon_queue.append(("block", (t0, t1)))
        if self.mon_queue or self.mon_future is not None:
            return                                          # their results first
        # the last map: the association's (or, with association shards, the tracker's merge)
        maps = max([m.get(qos.TRACK_AIRCRAFT_TOPIC, 0) for m in self.end.markers.values()] or [0])
        if self.received[qos.TRACK_AIRCRAFT_TOPIC] < maps:
            # the last cross-radar map (latched) is still on its way: bounded like the rest
            now = time.monotonic()
            self.maps_wait_since = getattr(self, "maps_wait_since", None) or now
            if now - self.maps_wait_since < self.end.timeout_s:
                return
            self.end.lost[qos.TRACK_AIRCRAFT_TOPIC] = maps - self.received[qos.TRACK_AIRCRAFT_TOPIC]
            self.get_logger().error(f"end of stream: the association's last aircraft map ({maps}) "
                                    f"never arrived; final estimate with map "
                                    f"{self.received[qos.TRACK_AIRCRAFT_TOPIC]}")
        self.get_logger().info("end of stream: final estimate")
        if self.start_run(final=True):
            self.final_pending = True
        else:
            self.end.send(dict(self.published), runs=self.runs,
                          rows=0 if self.window is None else len(self.window))

    def _status(self):
        extra = {"method": self.p["method"], "runs": self.runs, "failures": self.failures,
                 "last_run_seconds": f"{self.last_seconds:.3f}", "running": self.future is not None,
                 "valid_radars": ",".join(sorted(self.state.current)),
                 "window_rows": 0 if self.window is None else len(self.window),
                 # the worker owns the accumulator: its figures as of its last step
                 "accumulated_aircraft": self.acc_info.get("accumulated_aircraft", 0),
                 "accumulator_open_aircraft": self.acc_info.get("open_aircraft", 0),
                 # aircraft closed a second time: closed before all their rows came (split)
                 "accumulator_reclosed_aircraft": self.acc_info.get("reclosed_aircraft", 0),
                 "accumulator_rows": self.acc_info.get("held_rows", 0),
                 "accumulator_behind_runs": self.acc_behind_runs,
                 "received_batches": self.received[qos.TRACK_SMOOTHED_TOPIC]}
        # the altitude model of the last run and its fitted (a, dT): the report's CRLB uses them
        extra.update(nuisance_status_values(self.altitude_report))
        extra["gate_rejections"] = self.monitor.guard.rejected_total()
        extra["block_runs"] = self.block_runs
        extra[PROCESSED_KEY] = f"{self._processed_data_time():.3f}"
        extra["changes_confirmed"] = len(self.changes)
        if self.end.incomplete():
            extra["incomplete"] = str(self.end.incomplete())
            return ERROR, f"stream incomplete: {self.end.incomplete()}", extra
        if self.last_error:
            extra["last_error"] = self.last_error
            return ERROR, f"estimation failed: {self.last_error[:120]}", extra
        gated = sorted(r for r, st in self.monitor.guard.state.items() if st.error)
        if gated:
            return ERROR, f"estimates rejected by the safety gate: {', '.join(gated)}", extra
        if not self.state.current:
            return WARN, "no valid estimate yet", extra
        return OK, f"{len(self.state.current)} radars estimated ({self.state.method})", extra

    def close(self):
        self.worker.shutdown(wait=False, cancel_futures=True)
        if self.journal is not None:
            try:
                self.journal.flush()
            except OSError:
                pass


def main(args=None):
    return spin_node(Estimator, args)


if __name__ == "__main__":
    raise SystemExit(main())
