"""Diagnostics of a pipeline node: counters published as diagnostic_msgs/DiagnosticArray on
/diagnostics (the ROS convention), one DiagnosticStatus named ``radar_bias/<node>``.

``Diagnostics(node, period_s, status)``: ``count(key, n)`` adds to a counter, ``rate(key)``
gives the counter's rate over the last publishing period; every ``period_s`` (wall clock)
the node's ``status()`` callback returns (level, message, {extra key: value}) and the
array is published with every counter, its rate (``<key>_per_s``) and the extras as
key/value pairs. Levels: OK, WARN (e.g. a silent radar, rejected input), ERROR (e.g. the
estimator failing).
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from radar_bias.ros import qos

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


class Diagnostics:
    def __init__(self, node, period_s: float = 1.0, status=None, rate_keys=()):
        self.node = node
        self.name = f"radar_bias/{node.get_name()}"
        self.status = status or (lambda: (OK, "running", {}))
        self.counters: dict[str, int] = {}
        self.rate_keys = tuple(rate_keys)
        self._last = {}
        self._last_t = time.monotonic()
        self.rates = {}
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
        st = DiagnosticStatus(level=level, name=self.name, message=message,
                              hardware_id=self.node.get_fully_qualified_name())
        values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counters.items())]
        values += [KeyValue(key=f"{k}_per_s", value=f"{v:.1f}") for k, v in self.rates.items()]
        values += [KeyValue(key=k, value=str(v)) for k, v in extra.items()]
        st.values = values
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)
