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
"""
from __future__ import annotations

import os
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
        self.identity = [KeyValue(key="pid", value=str(os.getpid())),
                         KeyValue(key="incarnation", value=str(incarnation()))]
        self.pub = node.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        self.timer = node.create_timer(period_s, self.publish)

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + int(n)

    def count_many(self, counts: dict, prefix: str = "") -> None:
        for k, v in counts.items():
            self.count(prefix + k, v)

    def set_period(self, period_s: float) -> None:
        self.timer.cancel()
        self.node.destroy_timer(self.timer)
        self.timer = self.node.create_timer(period_s, self.publish)

    def _heartbeat(self):
        progress = sum(self.counters.get(k, 0) for k in self.rate_keys)
        waiting = False
        if self.heartbeat is not None:
            progress, waiting = self.heartbeat()
        self.sequence += 1
        return self.identity + [KeyValue(key="heartbeat", value=str(self.sequence)),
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
