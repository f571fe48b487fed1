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
