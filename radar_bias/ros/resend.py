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


class ResendingPublisher:
    def __init__(self, node, msg_type, topic, profile, resend_s: float = 600.0, max_messages: int = 2000):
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
    """Ids of the messages a reader took (``duplicate(msg)`` says whether it had it)."""

    def __init__(self):
        self.ids: set = set()
        self.duplicates = 0

    def duplicate(self, msg) -> bool:
        mid = message_id(msg)
        if mid is None:
            return False
        if mid in self.ids:
            self.duplicates += 1
            return True
        self.ids.add(mid)
        return False
