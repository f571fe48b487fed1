"""Helpers for tests that need ROS 2: skip cleanly without the built workspace, and run
node processes that are always cleaned up."""
from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def require_ros():
    """Skip unless rclpy and radar_bias_msgs import (i.e. run through scripts/run), except
    in CI where a missing ROS environment is an error, not a skip."""
    ok = all(importlib.util.find_spec(m) is not None for m in ("rclpy", "radar_bias_msgs"))
    if not ok:
        if os.environ.get("CI"):
            pytest.fail("rclpy/radar_bias_msgs not importable: run the tests through scripts/test")
        pytest.skip("ROS 2 environment not set up (run through scripts/run)")


def node_cmd(executable: str, *params: str) -> list[str]:
    """Command line running a radar_bias node from the install space with --ros-args -p."""
    exe = os.path.join(ROOT, "install", "radar_bias", "lib", "radar_bias", executable)
    args = [sys.executable, exe, "--ros-args"]
    for p in params:
        args += ["-p", p]
    return args


@contextmanager
def processes(*cmds, env=None):
    """Start each command in its own process group; kill every one on exit."""
    procs = []
    try:
        for cmd in cmds:
            procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          text=True, env=env or os.environ.copy(),
                                          start_new_session=True))
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            p.wait(timeout=10)


def stop_session(proc, grace_s: float = 15.0) -> None:
    """Stop a command started with start_new_session=True, if it still runs: SIGINT to
    its process group (``radar-bias pipeline`` then stops its nodes), SIGKILL after
    ``grace_s``."""
    if proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def wait_for(predicate, timeout_s: float, interval_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()
