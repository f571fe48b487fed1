"""corrector: applies the latest bias estimates to every PlotBatch.

Subscribes ``/bias/estimates`` (latched) and every ``/radar/<id>/plots`` (radars from
``/radar/sites`` or the ``radar_ids`` parameter) and publishes, inside the same callback,
``/radar/<id>/plots_corrected`` with the same header:

    r = (z_r - dr) / (1 + g),   az = (z_az - da) mod 2 pi,   t = t_reported - dt

(``RadarBias.correct``), working on the serialized batch (``io.cdr.PlotBatchView``: the
corrected bytes are the incoming bytes with three columns rewritten). A radar without a valid estimate yet is passed through unchanged
(counted as ``uncorrected_plots``).

Its end-of-stream marker follows the plots' end, and with ``end_after_stage: estimator``
(``radar-bias pipeline``) also the estimator's marker and the final estimate it names, so
that the statuses it publishes after its marker show the estimate applied at the end.

It never depends on the estimator being alive. The estimates it applies are the last ones
that passed its own safety gate (``monitoring.gate.EstimateGuard``, parameters ``gate.*``
as the estimator's: plausible bounds, and no jump of more than ``gate.max_jump_sigma``
from the applied estimate unless ``/bias/changes`` announces a confirmed change of that
radar); a rejected estimate is logged at ERROR and the applied one stays. They come from
the latched ``/bias/estimates`` or, at start (e.g. a restart while the estimator is down),
from the estimator's ``state_file``. /diagnostics gives per radar
(``radar_bias/corrector/<radar_id>``) the applied estimate, where it came from, its age
(``estimate_age_s``: wall time since the estimator accepted it, from the message stamp or
the state file) and the gate's last decision. Plots failing the per-plot input checks
(``model.validate_plots``: NaN, negative or absurd range, azimuth outside [0, 2 pi), ...)
are left out of the corrected batch and counted by reason; a batch with arrays of unequal
length or a radar id that disagrees with its topic is dropped whole and counted. The work
per batch is a handful of numpy operations (O(1) Python per message; ``on_plots`` says
which ones and why).
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node

from rclpy.serialization import serialize_message

from radar_bias.io.cdr import PlotBatchView
from radar_bias.io.estimate_state import EstimateState
from radar_bias.model.geodesy import TWO_PI
from radar_bias.model.types import REJECT_REASONS, validate_plots
from radar_bias.monitoring.gate import EstimateGuard, GateConfig, SafetyGate
from radar_bias.monitoring.status import estimate_values
from radar_bias.ros import convert
from radar_bias.ros import qos
from radar_bias.ros.diagnostics import ERROR, OK, WARN, Diagnostics
from radar_bias.ros.params import GATE_DOC, ParameterGuard, declare, declare_config, prefixed
from radar_bias.ros.runtime import EndOfStream, spin_node
from radar_bias_msgs.msg import BiasEstimateArray, PlotBatch, RadarSiteArray


class Corrector(Node):
    def __init__(self, **node_kwargs):
        super().__init__("corrector", **node_kwargs)
        self.cpu_at_first = None
        self.p = {
            "radar_ids": declare(self, "radar_ids", [], "radars to correct; empty = from /radar/sites",
                                 read_only=True),
            "source_stage": declare(self, "source_stage", "replay", "stage whose end-of-stream marker ends "
                                    "the plot stream (replay, or asterix_in)", read_only=True),
            "max_range_m": declare(self, "max_range_m", 1.0e6, "plots beyond this range are rejected [m]",
                                   value_range=(1.0, 1e7)),
            "diagnostics_period_s": declare(self, "diagnostics_period_s", 1.0, "diagnostics period [s]",
                                            value_range=(0.05, 3600.0)),
            "state_file": declare(self, "state_file", "", "the estimator's state file: the estimates "
                                  "applied at start, before /bias/estimates (empty = none)", read_only=True),
            "end_after_stage": declare(self, "end_after_stage", "", "send the end-of-stream marker only "
                                       "once this stage's marker and the estimate it names are in "
                                       "(estimator: the final statuses show the final estimate; "
                                       "empty = after the plots)", read_only=True),
        }
        declare_config(self, GateConfig, prefix="gate", docs=GATE_DOC)
        gate = GateConfig(**prefixed(self._values(), "gate")).validate()
        self.guard = ParameterGuard(self, self._check, self._apply)
        self.gate = EstimateGuard(SafetyGate(gate))
        self.biases = {}
        self.applied_since = {}              # radar -> wall time the applied estimate was accepted
        self.source = {}                     # radar -> "topic" | "state_file"
        self.epochs = {}                     # radar -> last confirmed change (/bias/changes)
        self.candidates = {}                 # radar -> its newest valid estimate on the topic
        self.candidate_stamp = (0.0,)
        self.estimates_digest = None         # of the newest /bias/estimates (ros.convert.estimates_digest)
        self.t_after_ready = None            # monotonic time the end waits on end_after_stage since
        self.method = ""
        self.pubs, self.subs, self.out_topics = {}, {}, {}
        self.received, self.published = {}, {}
        self.rejected = dict.fromkeys(REJECT_REASONS + ("unequal_lengths", "radar_id_mismatch", "malformed",
                                                        "clock_jump"), 0)
        self.clock = None
        self.clock_index = {}
        self.diag = Diagnostics(self, self.p["diagnostics_period_s"], self._status,
                                rate_keys=("batches", "plots"), substatus=self._radar_statuses,
                                heartbeat=lambda: (self.diag.counters.get("batches", 0),
                                                   self.end.pending(self.p["source_stage"])
                                                   and not self._plots_done()))
        self.end = EndOfStream(self, "corrector")
        if self.p["state_file"]:
            self._restore(self.p["state_file"])
        from std_msgs.msg import String
        self.create_subscription(String, qos.CHANGES_TOPIC, self.on_changes, qos.LATCHED)
        self.create_subscription(BiasEstimateArray, qos.ESTIMATES_TOPIC, self.on_estimates, qos.LATCHED)
        self.create_subscription(RadarSiteArray, qos.SITES_TOPIC, self.on_sites, qos.LATCHED)
        if self.p["radar_ids"]:
            self._add_radars(self.p["radar_ids"])
        self.end_timer = self.create_timer(0.1, self._check_end)

    def _values(self):
        return {name: prm.value for name, prm in self._parameters.items()}

    def _check(self, v):
        if not (np.isfinite(v["max_range_m"]) and v["max_range_m"] > 0):
            raise ValueError("max_range_m must be finite and > 0")
        if not v["diagnostics_period_s"] > 0:
            raise ValueError("diagnostics_period_s must be > 0")
        GateConfig(**prefixed(v, "gate")).validate()

    def _apply(self, v, changed):
        self.p.update({k: v[k] for k in ("max_range_m", "diagnostics_period_s")})
        if "diagnostics_period_s" in changed:
            self.diag.set_period(v["diagnostics_period_s"])
        if any(k.startswith("gate.") for k in changed):
            self.gate.gate = SafetyGate(GateConfig(**prefixed(v, "gate")).validate())

    def _restore(self, path):
        """The estimator's state file: estimates to apply until /bias/estimates brings others."""
        state = EstimateState()
        why = state.load(path)
        if why is not None:
            self.get_logger().info(f"{why}; no estimate applied before /bias/estimates")
            return
        for b in self.gate.seed(list(state.current.values()), state.epochs):
            self.biases[b.radar_id] = b
            self.applied_since[b.radar_id] = state.updated_unix_s.get(b.radar_id, time.time())
            self.source[b.radar_id] = "state_file"
        self.method = state.method
        self.get_logger().info(f"applying {len(self.biases)} estimates ({state.method}) of {path}: "
                               + ", ".join(f"{r} ({time.time() - self.applied_since[r]:.0f} s old)"
                                           for r in sorted(self.biases)))

    def on_sites(self, msg):
        self._add_radars([s.radar_id for s in msg.sites])
        if self.clock is None:
            # clock jumps (tracking/clock.py) resynced as the association does, so that the
            # corrected times stay on the time base the estimates were made on
            from radar_bias.tracking.clock import ClockCheck
            self.clock_index = {s.radar_id: i for i, s in enumerate(msg.sites)}
            self.clock = ClockCheck([s.scan_period_s for s in msg.sites])
            self.clock_newest = [-np.inf] * len(msg.sites)

    def _add_radars(self, ids):
        for rid in ids:
            if rid in self.subs or not rid:
                continue
            topic = qos.plots_topic(rid)
            # KEEP_ALL: a slow reader slows the corrector down instead of losing batches
            self.pubs[rid] = self.create_publisher(PlotBatch, qos.corrected_topic(rid), qos.STREAM)
            self.subs[rid] = self.create_subscription(
                PlotBatch, topic, lambda m, r=rid, t=topic: self.on_plots(m, r, t), qos.STREAM, raw=True)
            self.received[topic] = 0
            self.published[qos.corrected_topic(rid)] = 0
            self.out_topics[rid] = qos.corrected_topic(rid)

    def on_changes(self, msg):
        import json
        try:
            epochs = {str(r): float(v) for r, v in json.loads(msg.data)["epochs"].items()}
        except (ValueError, KeyError, TypeError, AttributeError):
            self.diag.count("bad_change_messages")
            self.get_logger().error(f"malformed {qos.CHANGES_TOPIC} message: {msg.data[:200]!r}")
            return
        newer = [r for r, e in epochs.items() if e > self.epochs.get(r, 0.0)]
        for r, e in epochs.items():
            self.epochs[r] = max(self.epochs.get(r, 0.0), e)
        # an estimate of the new bias may have come first (another topic) and been held back
        again = [self.candidates[r] for r in newer if r in self.candidates]
        if again:
            self._apply_candidates(again, *self.candidate_stamp)

    def on_estimates(self, msg):
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        candidates = [b for b in convert.estimates_from_msg(msg) if b.valid]
        self.candidates.update({b.radar_id: b for b in candidates})
        self.candidate_stamp = (stamp,)
        self.estimates_digest = convert.estimates_digest(msg)
        self._apply_candidates(candidates, stamp)
        self.method = msg.method
        self.diag.count("estimate_updates")

    def _apply_candidates(self, candidates, stamp):
        now = time.time()
        for b in self.gate.review(candidates, self.epochs):
            old = self.biases.get(b.radar_id)
            if old is None or not np.array_equal(old.vector(), b.vector()):
                self.applied_since[b.radar_id] = stamp if 0 < stamp <= now else now
                self.source[b.radar_id] = "topic"
            self.biases[b.radar_id] = b
        for b in candidates:
            st = self.gate.state[b.radar_id]
            if st.error and st.logged != st.last_decision.reason:
                st.logged = st.last_decision.reason
                self.get_logger().error(f"{b.radar_id}: estimate not applied, keeping the applied one: "
                                        f"{st.last_decision.reason}")
            elif not st.error:
                st.logged = None

    def on_plots(self, raw, rid, topic):
        """One serialized PlotBatch in, one out (io.cdr: no message objects on the fast path).

        A batch holds ~5 plots, so the cost is the number of Python and numpy calls, not the
        data: the four float64 arrays are read as one strided (4, n) view, the checks are
        two row-wise min/max reductions (``_all_valid``) with the per-reason counting of
        ``validate_plots`` only when they fail, and the corrected rows are written straight
        into one copy of the incoming bytes."""
        if self.cpu_at_first is None:           # CPU of the stream, start-up excluded
            self.cpu_at_first = time.process_time()
        self.received[topic] += 1
        counters = self.diag.counters           # Diagnostics.count without the call
        counters["batches"] = counters.get("batches", 0) + 1
        try:
            view = PlotBatchView(raw)
        except ValueError as exc:
            self.rejected["malformed"] += 1
            self.get_logger().error(f"{topic}: {exc}; batch dropped")
            return
        n = view.n
        if n is None:
            self.rejected["unequal_lengths"] += max(view.lengths.values())
            self.get_logger().error(f"{topic}: arrays of unequal length; batch dropped")
            return
        if view.radar_id != rid:
            self.rejected["radar_id_mismatch"] += n
            self.get_logger().error(f"{topic}: radar_id {view.radar_id!r}; batch dropped")
            return
        counters["plots"] = counters.get("plots", 0) + n
        f = view.floats()                       # rows: time_s, range_m, azimuth_rad, altitude_m
        b = self.biases.get(rid)
        t_in = f[0]
        ci = self.clock_index.get(rid)
        if ci is not None and n:
            t_in, jump = self.clock.check(ci, f[0], f[2], lambda: max(
                (v for k, v in enumerate(self.clock_newest) if k != ci), default=-np.inf))
            if t_in is None:
                self.rejected["clock_jump"] += n
                return
            if jump:
                self.get_logger().warning(f"radar {rid}: clock jumped by {jump:+.3f} s; resynced "
                                          f"({self.clock.correction_s(ci):+.3f} s subtracted)")
            self.clock_newest[ci] = float(t_in[-1])
        if b is None:
            counters["uncorrected_plots"] = counters.get("uncorrected_plots", 0) + n
        if n == 0 or _all_valid(f, self.p["max_range_m"]):
            out = raw
            if b is not None:
                copy, rows = view.float_copy()
                rows[1], rows[2], rows[0] = b.correct(f[1], f[2], t_in)
                out = bytes(copy)
            elif t_in is not f[0]:              # resynced clock, no estimate yet
                copy, rows = view.float_copy()
                rows[0] = t_in
                out = bytes(copy)
        else:
            t, r, az, h = f
            t = t_in
            good, counts = validate_plots(t, r, az, h, self.p["max_range_m"])
            for k, c in counts.items():
                self.rejected[k] += c
            u = view.uints()
            cols = {"time_s": t[good], "range_m": r[good], "azimuth_rad": az[good],
                    "altitude_m": h[good], "target_address": u[0][good], "track_number": u[1][good]}
            if b is not None:
                cols["range_m"], cols["azimuth_rad"], cols["time_s"] = b.correct(
                    cols["range_m"], cols["azimuth_rad"], cols["time_s"])
            msg = convert.fill_plot_batch(PlotBatch(), rid, cols)
            msg.header.stamp.sec, msg.header.stamp.nanosec = view.sec, view.nanosec
            msg.header.frame_id = view.frame_id
            out = serialize_message(msg)
        self.pubs[rid].publish(out)
        self.published[self.out_topics[rid]] += 1

    def _plots_done(self) -> bool:
        return bool(self.subs) and self.end.ready(self.p["source_stage"], self.received, set(self.received))

    def _after_stage_done(self) -> bool:
        """With ``end_after_stage``: that stage's marker is in and the estimate it names has
        arrived here (markers and estimates travel on different topics), or it has not
        after the end-of-stream timeout (then the end goes on, with a warning)."""
        stage = self.p["end_after_stage"]
        if not stage:
            return True
        if stage not in self.end.markers:
            return False
        extras = self.end.extras.get(stage, {})
        wanted = extras.get("estimates_digest")
        # the confirmed changes the estimate may need to pass the gate (/bias/changes)
        epochs = extras.get("change_epochs") or {}
        changes_in = all(self.epochs.get(r, 0.0) >= float(e) for r, e in epochs.items())
        if (wanted is None or wanted == self.estimates_digest) and changes_in:
            return True
        now = time.monotonic()
        if self.t_after_ready is None:
            self.t_after_ready = now
            self.get_logger().info(f"end of stream: plots done; waiting for the final estimate {wanted} "
                                   f"and the changes {epochs} {stage} announced (holding "
                                   f"{self.estimates_digest}, changes {self.epochs})")
        if now - self.t_after_ready < self.end.timeout_s:
            return False
        self.get_logger().warning(f"end of stream: the final estimate or changes {stage} announced never arrived "
                                  f"in {self.end.timeout_s:.0f} s; ending with the one applied")
        return True

    def _check_end(self):
        if not self.end.sent and self._plots_done() and self._after_stage_done():
            self.end.send(dict(self.published), cpu_s=time.process_time(),
                          stream_cpu_s=time.process_time() - (self.cpu_at_first or 0.0))
            self.diag.publish()     # after the marker: the recorder stops on a status newer than it

    def estimate_age_s(self, radar_id: str) -> float:
        return time.time() - self.applied_since[radar_id]

    def _radar_statuses(self):
        out = []
        for rid in sorted(set(self.subs) | set(self.biases)):
            b = self.biases.get(rid)
            st = self.gate.state.get(rid)
            values = {}
            if b is not None:
                values.update(estimate_values(b))
                values["estimate_age_s"] = f"{self.estimate_age_s(rid):.1f}"
                values["source"] = self.source.get(rid, "")
            if st is not None:
                values["gate_rejections"] = str(sum(st.rejected.values()))
                if st.last_decision is not None and st.last_decision.reason:
                    values["gate_reason"] = st.last_decision.reason
            if st is not None and st.error:
                out.append((rid, 2, f"estimate rejected by the safety gate, applying the previous one: "
                            f"{st.last_decision.reason}", values))
            elif b is None:
                out.append((rid, 1, "no valid estimate: plots pass uncorrected", values))
            else:
                out.append((rid, 0, f"correcting ({values['estimate_age_s']} s old estimate)", values))
        return out

    def _status(self):
        extra = {f"rejected_{k}": v for k, v in self.rejected.items()}
        extra["method"] = self.method
        extra["corrected_radars"] = ",".join(sorted(self.biases))
        extra["estimates_rejected"] = self.gate.rejected_total()
        if self.biases:
            extra["estimate_age_s"] = f"{max(self.estimate_age_s(r) for r in self.biases):.1f}"
        total = sum(self.rejected.values())
        gated = sorted(r for r, st in self.gate.state.items() if st.error)
        if gated:
            return ERROR, f"estimates rejected by the safety gate: {', '.join(gated)}", extra
        if not self.subs:
            return WARN, "waiting for /radar/sites", extra
        if total:
            return WARN, f"{total} plots rejected", extra
        return OK, f"correcting {len(self.biases)} of {len(self.subs)} radars", extra


_min, _max = np.minimum.reduce, np.maximum.reduce
_fmin, _fmax = np.fmin.reduce, np.fmax.reduce


def _all_valid(f, max_range_m) -> bool:
    """Whether every plot of the (4, n > 0) float rows passes ``model.validate_plots``, from
    each row's min and max: finite time, 0 <= range <= max_range_m, 0 <= azimuth < 2 pi
    (a NaN makes min and max NaN, which fails every comparison) and altitude NaN or within
    [-1 km, 30 km] (NaN-ignoring fmin/fmax, only when the altitudes hold a NaN). Four
    reductions instead of a dozen elementwise operations."""
    t_lo, r_lo, a_lo, h_lo = _min(f, 1).tolist()
    t_hi, r_hi, a_hi, h_hi = _max(f, 1).tolist()
    if not (t_lo > -_INF and t_hi < _INF and r_lo >= 0.0 and r_hi <= max_range_m
            and a_lo >= 0.0 and a_hi < TWO_PI):
        return False
    if h_lo >= -1000.0 and h_hi <= 30000.0:
        return True
    h = f[3]                                    # a NaN (no altitude) or out of bounds
    return not (_fmin(h) < -1000.0 or _fmax(h) > 30000.0)


_INF = float("inf")


def main(args=None):
    return spin_node(Corrector, args)


if __name__ == "__main__":
    raise SystemExit(main())
