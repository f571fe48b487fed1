"""Internal streams that a restarted reader can catch up on.

``ResendingPublisher`` publishes on a pipeline stream (reliable KEEP_ALL, volatile: the
back-pressure of the live pipeline is unchanged) and keeps the messages of the last
``resend_s`` of data time (header stamp; at most ``max_messages``). When a new reader
matches (a restarted downstream node: its predecessor's messages in flight and those sent
while it was down would otherwise be lost), it publishes them again. Every message
carries ``header.frame_id = "msg/<incarnation>/<sequence>"`` (the publisher's restart count
and its own count), so that ``SeenMessages`` on the reader side drops the ones it already
took; a reader that matched long ago sees the resent ones as duplicates and drops them too.
"""
from __future__ import annotations

from collections import deque

from rclpy.event_handler import PublisherEventCallbacks

from radar_bias.ros.diagnostics import incarnation


# messages a ResendingPublisher keeps for a joining reader (its ring; SeenMessages' bound
# relies on it)
RESEND_MAX_MESSAGES = 2000


class ResendingPublisher:
    def __init__(self, node, msg_type, topic, profile, resend_s: float = 600.0,
                 max_messages: int = RESEND_MAX_MESSAGES):
        self.node = node
        self.incarnation = incarnation()
        self.sequence = 0
        self.resend_s = float(resend_s)
        self.ring: deque = deque(maxlen=int(max_messages))
        self.resent = 0
        self.pub = node.create_publisher(msg_type, topic, profile,
                                         event_callbacks=PublisherEventCallbacks(matched=self._matched))

    def publish(self, msg) -> None:
        self.sequence += 1
        msg.header.frame_id = f"msg/{self.incarnation}/{self.sequence}"
        self.pub.publish(msg)
        if self.resend_s > 0:
            t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            self.ring.append((t, msg))
            while self.ring and self.ring[0][0] < t - self.resend_s:
                self.ring.popleft()

    def get_subscription_count(self) -> int:
        return self.pub.get_subscription_count()

    def _matched(self, info) -> None:
        if info.current_count_change <= 0 or not self.ring:
            return
        for _, msg in list(self.ring):
            self.pub.publish(msg)
        self.resent += len(self.ring)
        self.node.get_logger().info(f"a reader joined {self.pub.topic_name}: sent the last {len(self.ring)} "
                                    f"messages again ({self.resend_s:g} s of data)")


def message_id(msg) -> tuple | None:
    """(incarnation, sequence) of a message of a ResendingPublisher, else None."""
    parts = msg.header.frame_id.split("/")
    if len(parts) == 3 and parts[0] == "msg":
        try:
            return int(parts[1]), int(parts[2])
        except ValueError:
            return None
    return None


class SeenMessages:
    """Ids of the messages a reader took (``duplicate(msg)`` says whether it had it).

    Bounded: per publisher process (incarnation) only the ids above its newest sequence
    taken minus ``keep`` are held; an id at or below that floor counts as taken. A
    ResendingPublisher sends again only what its ring holds, a subset of its last
    ``max_messages`` sequence numbers, and its newest sequence is at least the newest a
    reader has taken, so with ``keep`` >= ``max_messages`` every id it can send again is
    above the floor; a live message is never below it either (a reliable writer delivers
    in order). So a reader running for days holds at most ~2 ``keep`` ids per publisher
    process, not one per message ever taken."""

    def __init__(self, keep: int = 2 * RESEND_MAX_MESSAGES):
        self.keep = int(keep)
        self.ids: dict = {}           # incarnation -> set of sequences above its floor
        self.floor: dict = {}         # incarnation -> sequences <= this count as taken
        self.newest: dict = {}        # incarnation -> newest sequence taken
        self.duplicates = 0

    def held(self) -> int:
        """Ids held (for tests of the bound)."""
        return sum(len(v) for v in self.ids.values())

    def duplicate(self, msg) -> bool:
        mid = message_id(msg)
        if mid is None:
            return False
        inc, seq = mid
        seen = self.ids.setdefault(inc, set())
        if seq <= self.floor.get(inc, -1) or seq in seen:
            self.duplicates += 1
            return True
        seen.add(seq)
        newest = max(self.newest.get(inc, seq), seq)
        self.newest[inc] = newest
        if len(seen) > 2 * self.keep:
            floor = newest - self.keep
            self.floor[inc] = max(self.floor.get(inc, -1), floor)
            self.ids[inc] = {q for q in seen if q > floor}
        return False


# -- the plot streams (/radar/<id>/plots): re-sent on a side topic
#
# The plot topics are public (docs/design.md section 4: exactly once per batch, frame_id =
# radar_id), and the corrector and any outside consumer read them: a re-send there would be
# corrected and delivered twice. The source (replay, asterix_in) therefore keeps the last
# resend_s of each plot topic's batches (serialized bytes, bounded in count) and, when a
# reader matches the internal side topic ``/radar/<id>/plots_resent`` (only the association
# reads it), publishes them there, oldest first, followed by one empty PlotBatch whose
# frame_id is RESEND_END: the joining reader knows it has the whole window. Batches are
# identified by their bytes (``batch_id``): the same batch is the same bytes on both topics.

RESEND_END = "resend/end"


class PlotResender:
    """Ring of one plot topic's recent batches (serialized PlotBatch bytes) and the writer of
    its side topic; ``keep(stamp_s, raw)`` after each live publish."""

    def __init__(self, node, topic: str, radar_id: str, resend_s: float = 600.0,
                 max_messages: int = 20000):
        from radar_bias.ros import qos
        from radar_bias_msgs.msg import PlotBatch
        self.node, self.radar_id = node, radar_id
        self.resend_s = float(resend_s)
        self.ring: deque = deque(maxlen=int(max_messages))
        self.resent = 0
        self.pending: deque = deque()   # bytes still to send to the joined reader
        self.timer = None
        self.pub = node.create_publisher(PlotBatch, qos.resent_topic(radar_id), qos.STREAM,
                                         event_callbacks=PublisherEventCallbacks(matched=self._matched))
        self.topic = topic

    def keep(self, stamp_s: float, raw: bytes) -> None:
        if self.resend_s <= 0:
            return
        ring = self.ring
        ring.append((stamp_s, raw))
        while ring and ring[0][0] < stamp_s - self.resend_s:
            ring.popleft()

    def _matched(self, info) -> None:
        if info.current_count_change <= 0:
            return
        from radar_bias.io.cdr import encode_plot_batch
        import numpy as np
        window = [raw for _, raw in self.ring]
        # the end of the window, also when it is empty (the reader stops waiting for it)
        window.append(encode_plot_batch(self.radar_id, 0, 0, RESEND_END, np.zeros((4, 0)), np.zeros((2, 0))))
        self.pending.extend(window)
        self.resent += len(window) - 1
        if len(window) > 1:
            self.node.get_logger().info(f"a reader joined {self.pub.topic_name}: sending the last "
                                        f"{len(window) - 1} batches of {self.topic} again")
        self._drain()

    def _drain(self) -> None:
        """Publish what is pending, at most ~50 ms of it per call: a reliable KEEP_ALL writer
        may refuse samples while its reader catches up; the rest goes on a short timer."""
        import time
        from rclpy._rclpy_pybind11 import RCLError
        deadline = time.monotonic() + 0.05
        while self.pending and time.monotonic() < deadline:
            try:
                self.pub.publish(self.pending[0])
            except RCLError:
                break
            self.pending.popleft()
        if self.pending and self.timer is None:
            self.timer = self.node.create_timer(0.01, self._drain)
        elif not self.pending and self.timer is not None:
            self.node.destroy_timer(self.timer)
            self.timer = None


def batch_id(raw) -> bytes:
    """Identity of a serialized plot batch: a 16-byte digest of its bytes."""
    import hashlib
    return hashlib.blake2b(raw, digest_size=16).digest()
