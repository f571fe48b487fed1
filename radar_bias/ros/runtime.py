"""Starting and stopping a node process: one executor, clean shutdown on SIGINT/SIGTERM."""
from __future__ import annotations

import os
import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from radar_bias.ros.malloc import limit_arenas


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
    pipeline``) can stop nodes and still get their final output. Before any thread starts,
    glibc's malloc arenas are capped (``ros.malloc.limit_arenas``: a worker thread's
    temporaries and the main thread's then share their free space).
    """
    limit_arenas()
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


def take_stranded(subscription) -> int:
    """Take, by hand, every sample waiting in ``subscription``'s reader and run its callback.

    The EventsExecutor takes exactly as many samples as the middleware's new-data events
    announced; a sample for which no event is left (e.g. one Fast DDS counted while it was
    still behind a gap awaiting repair, or any other miscount) would wait in the reader for
    ever, and the end of stream with it (docs/design.md section 8). A node calls this when
    its upstream announced more messages than it received and the topic has been quiet for
    a while. Taking samples whose events are still queued is harmless: the executor's
    later takes find nothing and return. Returns the number of samples taken."""
    n = 0
    handle = subscription.handle
    while True:
        with handle:
            taken = handle.take_message(subscription.msg_type, subscription.raw)
        if taken is None:
            return n
        n += 1
        subscription.callback(taken[0])


class EndOfStream:
    """End-of-stream protocol of the live pipeline on /pipeline/end (std_msgs/String, JSON).

    A stage that has sent everything publishes ``{"stage": name, "counts": {topic: number of
    messages it published there}}``. A downstream stage waits for its upstream stage's
    marker *and* for having received that many messages on each topic it reads (markers
    and data travel on different topics, so their order is not guaranteed), then finishes
    its own work and publishes its marker. ``ready(stage, received)`` tells whether the
    marker of ``stage`` has come and ``received`` (a {topic: count} dict) covers it.

    The wait is bounded: ``wait(stage, received, topics)`` returns ``"ready"``, ``"waiting"``
    or ``"stalled"`` -- the marker is in, messages are missing and no message has arrived
    for ``timeout_s`` (wall clock). A stage that stalls finishes with what it has and says
    so: its marker carries ``"incomplete": {stage: {topic: missing}}`` (merged with its
    upstream's, ``incomplete()``), so that the recorder and ``radar-bias pipeline`` report
    the loss as an error instead of waiting for it forever.

    After a restart by the supervisor the counts no longer match: a restarted stage missed
    what was sent while it was down (it will never receive as many as announced), and a
    restarted upstream announces only what its new process sent (fewer than received).
    Markers carry the sender's ``incarnation`` (``RADAR_BIAS_INCARNATION``); when this stage
    or the marker's sender is a restarted process, ``ready`` is true once the marker is in
    and nothing new has arrived for ``restart_quiet_s`` (the messages lost to the restart
    are the supervisor's to report).
    """

    restart_quiet_s = 1.0

    def __init__(self, node, stage: str, on_marker=None, timeout_s: float = 30.0):
        from std_msgs.msg import String
        from radar_bias.ros import qos
        self.node, self.stage, self._string = node, stage, String
        self.on_marker = on_marker       # called after each marker (finish without a timer's delay)
        self.markers: dict[str, dict] = {}
        self.extras: dict[str, dict] = {}        # stage -> the marker's other fields
        self.pub = node.create_publisher(String, qos.END_TOPIC, qos.END_MARKERS)
        self.sub = node.create_subscription(String, qos.END_TOPIC, self._on_marker, qos.END_MARKERS)
        self.sent = False
        self.timeout_s = float(timeout_s)
        self._progress = None          # (messages received, wall time they were first seen)
        self.lost: dict[str, int] = {}  # this stage's own missing messages, if it stalled
        self.upstream_incomplete: dict[str, dict] = {}
        from radar_bias.ros.diagnostics import incarnation
        self.incarnation = incarnation()
        self.incarnations: dict[str, int] = {}     # stage -> incarnation of its marker's sender
        self._seen: dict[str, tuple] = {}          # stage -> (messages received, time first seen)

    def _on_marker(self, msg):
        import json
        try:
            doc = json.loads(msg.data)
            self.markers[str(doc["stage"])] = dict(doc.get("counts", {}))
            self.upstream_incomplete.update(dict(doc.get("incomplete", {})))
            self.incarnations[str(doc["stage"])] = int(doc.get("incarnation", 0))
            self.extras[str(doc["stage"])] = {k: v for k, v in doc.items()
                                              if k not in ("stage", "counts", "incarnation", "incomplete")}
        except (ValueError, KeyError, TypeError):
            self.node.get_logger().error(f"malformed end marker: {msg.data[:200]!r}")
            return
        if self.on_marker is not None:
            self.on_marker()

    def ready(self, stage: str, received: dict, topics=None) -> bool:
        import time
        counts = self.markers.get(stage)
        if counts is None:
            return False
        wanted = self._wanted(counts, topics)
        if self.incarnation > 0 or self.incarnations.get(stage, 0) > 0:
            # quiet: nothing new on the topics the marker counts (received reaches its
            # final value) for restart_quiet_s
            total = sum(received.get(t, 0) for t in wanted)
            now = time.monotonic()
            seen = self._seen.get(stage)
            if seen is None or seen[0] != total:
                self._seen[stage] = seen = (total, now)
            return now - seen[1] >= self.restart_quiet_s
        return all(received.get(t, 0) >= n for t, n in wanted.items())

    @staticmethod
    def _wanted(counts: dict, topics=None) -> dict:
        """The counts to wait for. A latched topic (KEEP_LAST 1, transient local) delivers
        only its newest sample to a reader that matches after several were published, so
        one message there is all a reader can be owed."""
        from radar_bias.ros import qos
        return {t: (min(n, 1) if t in qos.LATCHED_TOPICS else n) for t, n in counts.items()
                if topics is None or t in topics}

    def pending(self, upstream: str) -> bool:
        """The upstream stage's marker is in and this stage has not sent its own yet (the
        heartbeat's ``input_waiting``: a stage stuck at its end of stream is stalled)."""
        return upstream in self.markers and not self.sent

    def missing(self, stage: str, received: dict, topics=None) -> dict:
        wanted = self._wanted(self.markers.get(stage, {}), topics)
        return {t: n - received.get(t, 0) for t, n in wanted.items() if received.get(t, 0) < n}

    def wait(self, stage: str, received: dict, topics=None, now: float | None = None) -> str:
        """"ready", "waiting" (no marker yet, or messages still coming) or "stalled" (marker
        in, messages missing, none received for ``timeout_s``); see the class docstring."""
        import time
        if self.ready(stage, received, topics):
            return "ready"
        if stage not in self.markers:
            return "waiting"
        now = time.monotonic() if now is None else now
        total = sum(received.values())
        if self._progress is None or self._progress[0] != total:
            self._progress = (total, now)
            return "waiting"
        return "stalled" if now - self._progress[1] >= self.timeout_s else "waiting"

    def settle(self, stage: str, received: dict, topics=None, subscriptions=()) -> str:
        """``wait`` plus the remedies: once the marker is in and nothing has come for half a
        second, the ``subscriptions`` are searched by hand (``take_stranded``); on a stall,
        once more, and if messages are still missing, this stage's ``lost`` is set and
        logged as an error. Returns "ready", "waiting" or "stalled"."""
        state = self.wait(stage, received, topics)
        if state == "ready" or stage not in self.markers:
            return state
        if self.quiet_s() >= 0.5 and subscriptions:
            taken = sum(take_stranded(s) for s in subscriptions)
            if taken:
                self.node.get_logger().warning(f"end of stream: took {taken} messages that were in "
                                               "the reader without a new-data event")
                state = self.wait(stage, received, topics)
        if state == "stalled":
            self.lost = self.missing(stage, received, topics)
            self.node.get_logger().error(
                f"end of stream: {sum(self.lost.values())} messages announced by {stage} never "
                f"arrived within {self.timeout_s:g} s: {self.lost}; finishing without them")
        return state

    def quiet_s(self, now: float | None = None) -> float:
        """Seconds since the last received message while waiting (0 before ``wait``)."""
        import time
        if self._progress is None:
            return 0.0
        return (time.monotonic() if now is None else now) - self._progress[1]

    def incomplete(self) -> dict:
        """{stage: {topic: missing messages}} of every upstream marker and this stage."""
        out = dict(self.upstream_incomplete)
        if self.lost:
            out[self.stage] = dict(self.lost)
        return out

    def send(self, counts: dict, **extra) -> None:
        import json
        doc = {"stage": self.stage, "counts": counts, "incarnation": self.incarnation, **extra}
        incomplete = self.incomplete()
        if incomplete:
            doc["incomplete"] = incomplete
        self.pub.publish(self._string(data=json.dumps(doc)))
        self.sent = True
        if incomplete:
            self.node.get_logger().error(f"end of stream: {self.stage} {counts}, INCOMPLETE: "
                                         f"messages that never arrived {incomplete}")
        else:
            self.node.get_logger().info(f"end of stream: {self.stage} {counts}")
