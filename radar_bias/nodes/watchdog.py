"""watchdog: the heartbeat watchdog as a node, for deployments without ``radar-bias pipeline``
(``launch/pipeline.launch.py`` starts it; the launch file's respawn then restarts what it
kills).

Reads /diagnostics; for every node named in ``nodes`` it follows the heartbeat of its
process (``pid``, ``progress``, ``input_waiting``; ros.diagnostics) with a
``monitoring.supervision.Watchdog``: a node silent for ``silence_s``, or whose input waits
with no progress for ``stall_s``, is reported at ERROR (log and ``radar_bias/watchdog`` on
/diagnostics) and its process is sent SIGTERM, then SIGKILL after ``kill_grace_s``. It can
only signal processes of its own host (the pid of a heartbeat); on a multi-host layout run
one watchdog per host with the nodes of that host.
"""
from __future__ import annotations

import os
import signal
import time

from rclpy.node import Node

from radar_bias.monitoring.supervision import Watchdog as WatchdogCore, WatchdogConfig
from radar_bias.ros import qos
from radar_bias.ros.diagnostics import ERROR, OK, Diagnostics, heartbeat_of
from radar_bias.ros.params import ParameterGuard, declare
from radar_bias.ros.runtime import spin_node


class Watchdog(Node):
    def __init__(self, **kw):
        super().__init__("watchdog", **kw)
        from diagnostic_msgs.msg import DiagnosticArray
        self.p = {
            "nodes": declare(self, "nodes", [], "nodes to watch (their /diagnostics status names "
                             "radar_bias/<node>)", read_only=True),
            "silence_s": declare(self, "silence_s", 60.0, "no heartbeat this long: restart [s]",
                                 value_range=(0.1, 86400.0), read_only=True),
            "stall_s": declare(self, "stall_s", 120.0, "input waits and no progress this long: "
                               "restart [s]", value_range=(0.1, 86400.0), read_only=True),
            "kill_grace_s": declare(self, "kill_grace_s", 2.0, "SIGKILL this long after SIGTERM [s]",
                                    value_range=(0.0, 600.0), read_only=True),
        }
        self.guard = ParameterGuard(self, lambda v: None, lambda v, c: None)
        self.core = WatchdogCore(WatchdogConfig(silence_s=self.p["silence_s"], stall_s=self.p["stall_s"],
                                                kill_grace_s=max(self.p["kill_grace_s"], 1e-3)))
        self.kills = {}            # pid -> SIGKILL deadline
        self.findings = []
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, qos.DIAGNOSTICS)
        self.diag = Diagnostics(self, 1.0, self._status)
        self.create_timer(0.5, self.check)

    def on_diagnostics(self, msg):
        now = time.monotonic()
        for st in msg.status:
            beat = heartbeat_of(st)
            if beat is None or beat[0] not in self.p["nodes"]:
                continue
            node, pid = beat[0], beat[1]
            known = self.core.nodes.get(node)
            if known is None or known.pid != pid:
                self.core.started(node, pid, now)          # a new process of the node
            self.core.beat(*beat, now)

    def check(self):
        now = time.monotonic()
        for node, reason in self.core.check(now):
            pid = self.core.nodes[node].pid
            self.findings.append((now, node, reason))
            self.get_logger().error(f"node {node} (pid {pid}) {reason}: terminating it for a restart")
            self._signal(pid, signal.SIGTERM)
            self.kills[pid] = now + self.p["kill_grace_s"]
        for pid, deadline in list(self.kills.items()):
            if now >= deadline:
                self._signal(pid, signal.SIGKILL)
                del self.kills[pid]

    def _signal(self, pid, sig):
        try:
            os.kill(pid, sig)
        except (ProcessLookupError, PermissionError) as exc:
            self.get_logger().warning(f"cannot signal pid {pid}: {exc}")

    def _status(self):
        now = time.monotonic()
        recent = [(n, r) for t, n, r in self.findings if now - t < 30.0]
        extra = {"watched": ",".join(self.p["nodes"]), "findings": len(self.findings)}
        if recent:
            return ERROR, "; ".join(f"{n} {r}" for n, r in recent[-3:]), extra
        return OK, f"watching {len(self.core.nodes)} of {len(self.p['nodes'])} nodes", extra


def main(args=None):
    return spin_node(Watchdog, args)


if __name__ == "__main__":
    raise SystemExit(main())
