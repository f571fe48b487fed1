"""Starting and stopping a node process: one executor, clean shutdown on SIGINT/SIGTERM."""
from __future__ import annotations

import os
import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


def make_executor():
    """EventsExecutor (about 10x the default executor's message rate here) unless
    RADAR_BIAS_EXECUTOR=single asks for the default one."""
    if os.environ.get("RADAR_BIAS_EXECUTOR", "events") != "single":
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:  # older rclpy
            pass
    return SingleThreadedExecutor()


def spin_node(node_factory, args=None) -> int:
    """Create the node, spin it until shutdown, return the process exit code.

    SIGTERM is turned into a normal shutdown so that a supervisor (``radar-bias
    pipeline``) can stop nodes and still get their final output.
    """
    rclpy.init(args=sys.argv if args is None else args)
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    node = None
    code = 0
    try:
        node = node_factory()
        executor = make_executor()
        executor.add_node(node)
        # EventsExecutor.spin() of these wheels never returns to Python (timers do not
        # fire, shutdown is not seen); spin_once in a loop works and keeps its speed.
        while rclpy.ok() and not getattr(node, "done", False):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            code = getattr(node, "exit_code", 0)
            close = getattr(node, "close", None)
            if close:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


class EndOfStream:
    """End-of-stream protocol of the live pipeline on /pipeline/end (std_msgs/String, JSON).

    A stage that has sent everything publishes ``{"stage": name, "counts": {topic: number of
    messages it published there}}``. A downstream stage waits for its upstream stage's
    marker *and* for having received that many messages on each topic it reads (markers
    and data travel on different topics, so their order is not guaranteed), then finishes
    its own work and publishes its marker. ``ready(stage, received)`` tells whether the
    marker of ``stage`` has come and ``received`` (a {topic: count} dict) covers it.
    """

    def __init__(self, node, stage: str, on_marker=None):
        from std_msgs.msg import String
        from radar_bias.ros import qos
        self.node, self.stage, self._string = node, stage, String
        self.on_marker = on_marker       # called after each marker (finish without a timer's delay)
        self.markers: dict[str, dict] = {}
        self.pub = node.create_publisher(String, qos.END_TOPIC, qos.END_MARKERS)
        self.sub = node.create_subscription(String, qos.END_TOPIC, self._on_marker, qos.END_MARKERS)
        self.sent = False

    def _on_marker(self, msg):
        import json
        try:
            doc = json.loads(msg.data)
            self.markers[str(doc["stage"])] = dict(doc.get("counts", {}))
        except (ValueError, KeyError, TypeError):
            self.node.get_logger().error(f"malformed end marker: {msg.data[:200]!r}")
            return
        if self.on_marker is not None:
            self.on_marker()

    def ready(self, stage: str, received: dict, topics=None) -> bool:
        counts = self.markers.get(stage)
        if counts is None:
            return False
        wanted = counts if topics is None else {t: n for t, n in counts.items() if t in topics}
        return all(received.get(t, 0) >= n for t, n in wanted.items())

    def missing(self, stage: str, received: dict, topics=None) -> dict:
        counts = self.markers.get(stage, {})
        wanted = counts if topics is None else {t: n for t, n in counts.items() if t in topics}
        return {t: n - received.get(t, 0) for t, n in wanted.items() if received.get(t, 0) < n}

    def send(self, counts: dict, **extra) -> None:
        import json
        self.pub.publish(self._string(data=json.dumps({"stage": self.stage, "counts": counts, **extra})))
        self.sent = True
        self.node.get_logger().info(f"end of stream: {self.stage} {counts}")
