"""Diagnostics of a pipeline node: counters published as diagnostic_msgs/DiagnosticArray on
/diagnostics (the ROS convention), one DiagnosticStatus named ``radar_bias/<node>``.

``Diagnostics(node, period_s, status)``: ``count(key, n)`` adds to a counter, ``rate(key)``
gives the counter's rate over the last publishing period; every ``period_s`` (wall clock)
the node's ``status()`` callback returns (level, message, {extra key: value}) and the
array is published with every counter, its rate (``<key>_per_s``) and the extras as
key/value pairs. Levels: OK, WARN (e.g. a silent radar, rejected input), ERROR (e.g. the
estimator failing).

``substatus()`` (optional) returns more statuses of the node, ``[(suffix, level, message,
{key: value})]`` with levels 0/1/2 (monitoring.status), published in the same array as
``radar_bias/<node>/<suffix>`` (the estimator's and the corrector's per-radar statuses).

Heartbeat (what the pipeline's watchdog reads, monitoring.supervision): every status of the
node carries ``pid``, ``incarnation`` (``RADAR_BIAS_INCARNATION``: 0 for the first start,
n after n restarts by the supervisor), ``heartbeat`` (a sequence number), ``progress`` (a
count that grows while the node does work: by default the sum of its ``rate_keys``
counters) and ``input_waiting`` (1 while the node knows of input it has not been able to
process, from the node's ``heartbeat()`` callback if it has one).

Liveness while the executor is busy: the periodic status is a timer callback, so a node
whose executor queue holds a long backlog (a fast replay at high load: 66 s without a status
of the association on a 3-h bag at load 9, and the watchdog killed the busy node and lost
its queued plots) would look silent. A daemon thread therefore publishes, whenever the timer
has not published for ``2 * period_s``, a status ``radar_bias/<node>/liveness`` with the
heartbeat keys only (``input_waiting`` 1: the executor has events it has not reached). The
watchdog reads it like the full status (``heartbeat_of``): a busy node keeps beating, and
one whose progress does not move while input waits is still found by the stall rule.
"""
from __future__ import annotations

import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from radar_bias.ros import qos

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
LEVELS = {0: OK, 1: WARN, 2: ERROR}


_INCARNATION = None


def incarnation() -> int:
    """How many times this node was restarted (0 = first start): ``RADAR_BIAS_INCARNATION``
    (set by ``radar-bias pipeline``), else, when ``RADAR_BIAS_RUN_DIR`` is set (the launch
    file), a start counter per node name kept in that folder."""
    global _INCARNATION
    if _INCARNATION is None:
        _INCARNATION = _incarnation()
    return _INCARNATION


def _incarnation() -> int:
    value = os.environ.get("RADAR_BIAS_INCARNATION")
    if value is not None:
        try:
            return int(value)
        except ValueError:
            return 0
    run_dir = os.environ.get("RADAR_BIAS_RUN_DIR")
    if not run_dir:
        return 0
    import fcntl
    import sys
    name = os.path.basename(sys.argv[0]).removesuffix(".py") or "node"
    if name == "__main__" or name == "-m":
        name = "node"
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, f"{name}.starts"), "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        fh.seek(0)
        starts = len(fh.read().split())
        fh.write(f"{os.getpid()}\n")
    return starts


class Diagnostics:
    def __init__(self, node, period_s: float = 1.0, status=None, rate_keys=(), substatus=None,
                 heartbeat=None):
        self.node = node
        self.name = f"radar_bias/{node.get_name()}"
        self.status = status or (lambda: (OK, "running", {}))
        self.substatus = substatus
        self.heartbeat = heartbeat
        self.counters: dict[str, int] = {}
        self.rate_keys = tuple(rate_keys)
        self._last = {}
        self._last_t = time.monotonic()
        self.rates = {}
        self.sequence = 0
        self._sequence_lock = threading.Lock()   # the liveness thread counts beats too
        self.identity = [KeyValue(key="pid", value=str(os.getpid())),
                         KeyValue(key="incarnation", value=str(incarnation()))]
        self.pub = node.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        self.period_s = float(period_s)
        self.timer = node.create_timer(period_s, self.publish)
        self._published_at = time.monotonic()
        self._progress = 0                 # of the last full status (the liveness fallback)
        self._stop = threading.Event()
        self.liveness_beats = 0
        self._liveness = threading.Thread(target=self._liveness_loop, name=f"{self.name}-liveness",
                                          daemon=True)
        self._liveness.start()

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + int(n)

    def count_many(self, counts: dict, prefix: str = "") -> None:
        for k, v in counts.items():
            self.count(prefix + k, v)

    def set_period(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self.timer.cancel()
        self.node.destroy_timer(self.timer)
        self.timer = self.node.create_timer(period_s, self.publish)

    def stop(self) -> None:
        """End the liveness thread (also ends by itself once publishing fails at shutdown)."""
        self._stop.set()

    def _liveness_loop(self) -> None:
        while not self._stop.wait(max(0.5 * self.period_s, 0.05)):
            if not self.node.context.ok():
                return
            if time.monotonic() - self._published_at < 2.0 * self.period_s:
                continue
            try:
                progress, _ = self.heartbeat() if self.heartbeat is not None else (self._counted(), False)
            except Exception:                 # the node's state changed under this thread
                progress = self._progress
            beat = self.identity + [KeyValue(key="heartbeat", value=str(self._next_sequence())),
                                    KeyValue(key="progress", value=str(int(progress))),
                                    KeyValue(key="input_waiting", value="1")]
            late = time.monotonic() - self._published_at
            st = DiagnosticStatus(level=OK, name=f"{self.name}/liveness", values=beat,
                                  message=f"executor busy: last full status {late:.1f} s ago")
            try:
                self.pub.publish(DiagnosticArray(status=[st]))
            except Exception:                 # the context is shut down: the node is ending
                return
            self.liveness_beats += 1

    def _next_sequence(self) -> int:
        """The heartbeat's sequence number, strictly increasing across both publishers."""
        with self._sequence_lock:
            self.sequence += 1
            return self.sequence

    def _counted(self) -> int:
        return sum(self.counters.get(k, 0) for k in self.rate_keys)

    def _heartbeat(self):
        progress = self._counted()
        waiting = False
        if self.heartbeat is not None:
            progress, waiting = self.heartbeat()
        self._progress = int(progress)
        return self.identity + [KeyValue(key="heartbeat", value=str(self._next_sequence())),
                                KeyValue(key="progress", value=str(int(progress))),
                                KeyValue(key="input_waiting", value=str(int(bool(waiting))))]

    def publish(self) -> None:
        now = time.monotonic()
        dt = max(now - self._last_t, 1e-9)
        for k in self.rate_keys:
            self.rates[k] = (self.counters.get(k, 0) - self._last.get(k, 0)) / dt
        self._last = dict(self.counters)
        self._last_t = now
        try:
            level, message, extra = self.status()
        except Exception as exc:  # a diagnostics bug must not take the node down
            level, message, extra = ERROR, f"status failed: {exc}", {}
        hardware_id = self.node.get_fully_qualified_name()
        st = DiagnosticStatus(level=level, name=self.name, message=message, hardware_id=hardware_id)
        try:
            beat = self._heartbeat()
        except Exception as exc:
            beat = self.identity + [KeyValue(key="heartbeat_error", value=str(exc))]
        values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counters.items())]
        values += [KeyValue(key=f"{k}_per_s", value=f"{v:.1f}") for k, v in self.rates.items()]
        values += [KeyValue(key=k, value=str(v)) for k, v in extra.items()]
        st.values = values + beat
        statuses = [st]
        if self.substatus is not None:
            try:
                subs = self.substatus()
            except Exception as exc:
                subs = [("substatus", 2, f"substatus failed: {exc}", {})]
            for suffix, lvl, msg, vals in subs:
                statuses.append(DiagnosticStatus(
                    level=LEVELS.get(lvl, lvl) if isinstance(lvl, int) else lvl,
                    name=f"{self.name}/{suffix}", message=msg, hardware_id=hardware_id,
                    values=[KeyValue(key=k, value=str(v)) for k, v in vals.items()]))
        msg = DiagnosticArray(status=statuses)
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)
        self._published_at = time.monotonic()


def heartbeat_of(status) -> tuple[str, int, int, bool] | None:
    """(node, pid, progress, input waiting) of a node's heartbeat: its status
    ``radar_bias/<node>`` or the liveness beat ``radar_bias/<node>/liveness``; None for
    any other status or one without a valid pid."""
    name = status.name
    if not name.startswith("radar_bias/"):
        return None
    parts = name.split("/")
    if len(parts) == 3 and parts[2] == "liveness":
        parts = parts[:2]
    if len(parts) != 2:
        return None
    v = {kv.key: kv.value for kv in status.values}
    try:
        pid, progress = int(v["pid"]), int(v.get("progress", 0))
    except (KeyError, ValueError):
        return None
    return parts[1], pid, progress, v.get("input_waiting", "0") == "1"
