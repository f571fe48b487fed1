"""The supervisor's DDS side (``radar-bias pipeline``): heartbeats in, its own status out.

``SupervisorNode`` (node name ``supervisor``) reads every DiagnosticArray on /diagnostics
and hands the heartbeat of each ``radar_bias/<node>`` status (``pid``, ``progress``,
``input_waiting``; ros.diagnostics) to a ``monitoring.supervision.Watchdog``; it publishes
``radar_bias/supervisor`` on /diagnostics: the restarts of each node, the watchdog's
findings and the nodes given up on (ERROR while a watchdog finding or a give-up is less
than ``alarm_hold_s`` old, WARN once any node was restarted, OK otherwise). The restart
policy and the processes themselves are ``monitoring.supervision.ProcessSupervisor``'s.
"""
from __future__ import annotations

import time

from rclpy.node import Node

from radar_bias.ros import qos
from radar_bias.ros.diagnostics import ERROR, OK, WARN, Diagnostics, heartbeat_of


class SupervisorNode(Node):
    def __init__(self, watchdog, supervisor, alarm_hold_s: float = 30.0, **kw):
        super().__init__("supervisor", **kw)
        from diagnostic_msgs.msg import DiagnosticArray
        self.watchdog, self.supervisor = watchdog, supervisor
        self.alarm_hold_s = float(alarm_hold_s)
        self.findings: list = []          # (monotonic time, node, reason)
        self.beats = 0
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, qos.DIAGNOSTICS)
        self.diag = Diagnostics(self, 1.0, self._status, rate_keys=("heartbeats",))

    def on_diagnostics(self, msg):
        now = time.monotonic()
        for st in msg.status:
            beat = heartbeat_of(st)
            if beat is None or beat[0] not in self.watchdog.nodes:
                continue
            self.watchdog.beat(*beat, now)
            self.diag.count("heartbeats")

    def note(self, node: str, reason: str) -> None:
        self.findings.append((time.monotonic(), node, reason))
        self.diag.count(f"watchdog_{node}")

    def _status(self):
        sup = self.supervisor
        extra = {}
        for name, n in sup.restarts().items():
            extra[f"restarts_{name}"] = n
            extra[f"incarnation_{name}"] = sup.nodes[name].incarnation
        for _, node, reason in self.findings[-5:]:
            extra[f"watchdog_{node}_last"] = reason
        gave = sup.given_up()
        now = time.monotonic()
        recent = [(node, reason) for t, node, reason in self.findings if now - t < self.alarm_hold_s]
        total = sum(sup.restarts().values())
        extra["restarts_total"] = total
        if gave:
            return ERROR, f"gave up on {', '.join(gave)}", extra
        if recent:
            return ERROR, "watchdog: " + "; ".join(f"{n} {r}" for n, r in recent[-3:]), extra
        if total:
            return WARN, "restarted: " + ", ".join(f"{n} x{c}" for n, c in sup.restarts().items() if c), extra
        return OK, f"supervising {len(sup.nodes)} nodes", extra
