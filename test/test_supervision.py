"""Process supervision without DDS: restart with backoff, the give-up rule, the watchdog
(silent and stalled nodes) and the supervisor loop on plain processes."""
from __future__ import annotations

import signal
import sys
import time
from collections import deque

import pytest

from radar_bias.monitoring.supervision import (NodeSpec, ProcessSupervisor, RestartPolicy, Watchdog,
                                               WatchdogConfig)


def test_backoff_doubles_and_gives_up_after_attempts_within_the_window():
    pol = RestartPolicy(attempts=3, window_s=60.0, backoff_initial_s=0.5, backoff_max_s=3.0)
    f = deque()
    delays = []
    for t in (0.0, 1.0, 2.0):
        f.append(t)
        delays.append(pol.delay(f, t))
    assert delays == [0.5, 1.0, 2.0]
    f.append(3.0)
    assert pol.delay(f, 3.0) is None                  # a 4th failure within 60 s
    # failures spread out are forgiven: only those inside the window count
    f = deque([0.0, 100.0, 200.0, 300.0])
    assert pol.delay(f, 300.0) == 0.5 and list(f) == [300.0]
    f = deque([0.0, 1.0, 2.0, 3.0, 4.0])
    assert RestartPolicy(attempts=10, backoff_max_s=3.0).delay(f, 4.0) == 3.0
    with pytest.raises(ValueError):
        RestartPolicy(attempts=-1).validate()


def test_watchdog_silent_and_stalled():
    wd = Watchdog(WatchdogConfig(silence_s=5.0, stall_s=10.0, startup_s=20.0))
    wd.started("a", 100, 0.0)
    wd.started("c", 300, 0.0)
    assert wd.check(24.0) == []                      # start-up grace: 20 + 5 s
    wd.beat("a", 100, 1, True, 1.0)
    wd.beat("a", 999, 5, True, 2.0)                  # an old process's status: ignored
    assert wd.nodes["a"].progress == 1
    for t in range(2, 30):
        wd.beat("a", 100, t, True, float(t))         # input waits, but it progresses
    assert [n for n, _ in wd.check(29.5)] == ["c"]   # c never sent a heartbeat; a progresses
    wd2 = Watchdog(WatchdogConfig(silence_s=5.0, stall_s=10.0, startup_s=20.0))
    wd2.started("b", 200, 0.0)
    wd2.beat("b", 200, 1, True, 1.0)
    for t in range(2, 12):
        wd2.beat("b", 200, 1, True, float(t))
    assert wd2.check(10.5) == []
    (name, why), = wd2.check(11.5)
    assert name == "b" and why.startswith("stalled")
    assert wd2.check(30.0) == []                     # reported once per process
    # a node waiting without input (input_waiting 0) is never stalled
    wd3 = Watchdog(WatchdogConfig(silence_s=5.0, stall_s=10.0, startup_s=20.0))
    wd3.started("a", 1, 0.0)
    for t in range(1, 40):
        wd3.beat("a", 1, 7, False, float(t))
    assert wd3.check(40.0) == []
    # ... nor the moment input comes after a long idle wait (a tracker idle for minutes
    # during the association's final map was killed as the map's end marker arrived):
    # the stall counts from the start of the wait
    wd4 = Watchdog(WatchdogConfig(silence_s=5.0, stall_s=10.0, startup_s=20.0))
    wd4.started("a", 1, 0.0)
    for t in range(1, 50):
        wd4.beat("a", 1, 7, t >= 40, float(t))
        assert wd4.check(float(t) + 0.5) == []
    (name, why), = wd4.check(50.5)
    assert name == "a" and "10.5 s" in why
    # silence: heartbeats stop
    (name, why), = wd3.check(46.0)
    assert name == "a" and why.startswith("silent")
    # never a heartbeat
    wd3.started("c", 5, 0.0)
    assert [n for n, _ in wd3.check(26.0)] == ["c"]


def _sleeper(seconds=60):
    return [sys.executable, "-c", f"import time; time.sleep({seconds})"]


def _wait(sup, pred, timeout=10.0):
    deadline = time.monotonic() + timeout
    events = []
    while time.monotonic() < deadline:
        events += sup.poll()
        if pred(events):
            return events
        time.sleep(0.02)
    return events


def test_supervisor_restarts_a_killed_node_and_counts_it(tmp_path):
    specs = [NodeSpec("worker", _sleeper()), NodeSpec("other", _sleeper())]
    sup = ProcessSupervisor(specs, {}, tmp_path, RestartPolicy(attempts=3, window_s=60.0,
                                                                 backoff_initial_s=0.1))
    try:
        sup.start_all()
        pid0 = sup.pid("worker")
        assert sup.signal("worker", signal.SIGKILL)
        ev = _wait(sup, lambda e: any(x.kind == "restarted" for x in e))
        kinds = [(e.kind, e.node, e.code) for e in ev]
        assert ("exited", "worker", -signal.SIGKILL) in kinds and ("restarted", "worker", None) in kinds
        assert sup.pid("worker") != pid0 and sup.alive("worker") and sup.alive("other")
        assert sup.restarts() == {"worker": 1, "other": 0}
        log = (tmp_path / "worker.log").read_text()
        assert "start 0 of worker" in log and "start 1 of worker" in log
    finally:
        sup.stop(grace_s=1.0)
    assert not sup.alive("worker") and not sup.alive("other")


def test_supervisor_gives_up_on_a_node_that_keeps_failing(tmp_path):
    crash = [sys.executable, "-c", "import os, sys; print('boom', os.environ['RADAR_BIAS_INCARNATION']); sys.exit(3)"]
    sup = ProcessSupervisor([NodeSpec("bad", crash), NodeSpec("ok", _sleeper())], {}, tmp_path,
                            RestartPolicy(attempts=2, window_s=60.0, backoff_initial_s=0.05))
    try:
        sup.start_all()
        ev = _wait(sup, lambda e: any(x.kind == "gave_up" for x in e), timeout=20.0)
        gave = [e for e in ev if e.kind == "gave_up"]
        assert gave and gave[0].node == "bad" and gave[0].code == 3 and "3 times" in gave[0].detail
        assert sup.given_up() == ["bad"] and sup.restarts()["bad"] == 2
        assert "boom 2" in (tmp_path / "bad.log").read_text()     # three starts: 0, 1, 2
        assert sup.alive("ok")
    finally:
        sup.stop(grace_s=1.0)


def test_supervisor_does_not_restart_a_finished_or_unrestartable_node(tmp_path):
    done = [sys.executable, "-c", "pass"]
    sup = ProcessSupervisor([NodeSpec("rec", done, restart=False), NodeSpec("fin", done)], {}, tmp_path)
    try:
        sup.finish("fin")
        sup.start_all()
        ev = _wait(sup, lambda e: any(x.kind == "gave_up" for x in e))
        assert [(e.kind, e.node) for e in ev] == [("exited", "rec"), ("gave_up", "rec")]
        time.sleep(0.2)
        assert sup.poll() == [] and sup.restarts() == {"rec": 0, "fin": 0}
    finally:
        sup.stop(grace_s=1.0)


def test_watchdog_kill_term_then_kill(tmp_path):
    """A node that ignores SIGTERM is SIGKILLed after the grace time, then restarted."""
    stubborn = [sys.executable, "-c", "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                "print('up', flush=True); time.sleep(60)"]
    wd = Watchdog(WatchdogConfig(kill_grace_s=0.3))
    sup = ProcessSupervisor([NodeSpec("n", stubborn)], {}, tmp_path, RestartPolicy(backoff_initial_s=0.05),
                            watchdog=wd)
    try:
        sup.start_all()
        time.sleep(0.5)
        sup.kill("n", "silent: test")
        ev = _wait(sup, lambda e: any(x.kind == "restarted" for x in e), timeout=10.0)
        assert ("exited", -signal.SIGKILL) in [(e.kind, e.code) for e in ev]
        assert sup.events[0].kind == "killed" and "silent" in sup.events[0].detail
        assert wd.nodes["n"].pid == sup.pid("n")      # watched again as the new process
    finally:
        sup.stop(grace_s=0.5)


def test_watchdog_node_terminates_a_silent_process(ros):
    """nodes/watchdog.py (the launch file's watchdog): heartbeats of a process on
    /diagnostics, then none: the process is sent SIGTERM."""
    import subprocess
    from ros_helpers import require_ros
    require_ros()
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.parameter import Parameter
    from test_nodes_inprocess import Harness
    from radar_bias.nodes.watchdog import Watchdog as WatchdogNode
    from radar_bias.ros import qos

    proc = subprocess.Popen(_sleeper())
    wd = WatchdogNode(parameter_overrides=[Parameter("nodes", value=["dummy"]),
                                           Parameter("silence_s", value=1.0)])
    h = Harness(wd)
    try:
        pub = h.node.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        beat = DiagnosticArray(status=[DiagnosticStatus(name="radar_bias/dummy", values=[
            KeyValue(key="pid", value=str(proc.pid)), KeyValue(key="progress", value="1"),
            KeyValue(key="input_waiting", value="0")])])
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:          # alive: heartbeats
            pub.publish(beat)
            h.spin_until(lambda: False, 0.2)
        assert proc.poll() is None and "dummy" in wd.core.nodes
        assert h.spin_until(lambda: proc.poll() is not None, 10.0)     # silent: terminated
        assert proc.returncode == -signal.SIGTERM
        assert wd.findings and wd.findings[0][1] == "dummy" and "silent" in wd.findings[0][2]
    finally:
        h.close()
        if proc.poll() is None:
            proc.kill()


def test_a_node_busy_in_its_executor_keeps_beating_and_a_stuck_one_stalls(ros):
    """ros.diagnostics liveness: a node whose executor does not reach its status timer (a
    long backlog of callbacks) still sends its heartbeat from the liveness thread, which
    the watchdog reads (heartbeat_of) like the full status: not silent while its progress
    moves, stalled once it does not; the full status takes over again when the executor
    runs."""
    from ros_helpers import require_ros
    require_ros()
    import os
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from test_nodes_inprocess import Harness
    from radar_bias.ros import qos
    from radar_bias.ros.diagnostics import Diagnostics, heartbeat_of

    busy = rclpy.create_node("busy_node")
    diag = Diagnostics(busy, 0.2, rate_keys=("work",))
    h = Harness()                                   # spins the listener only, never busy_node
    statuses = []
    h.node.create_subscription(DiagnosticArray, "/diagnostics",
                               lambda m: statuses.extend(m.status), qos.DIAGNOSTICS)
    dog = Watchdog(WatchdogConfig(silence_s=1.0, stall_s=1.5, startup_s=1.0))
    try:
        dog.started("busy_node", os.getpid(), time.monotonic())
        t0, found = time.monotonic(), []

        def feed():
            while statuses:
                beat = heartbeat_of(statuses.pop(0))
                if beat is not None and beat[0] == "busy_node":
                    dog.beat(*beat, time.monotonic())
            found.extend(dog.check(time.monotonic()))

        while time.monotonic() - t0 < 3.0:          # busy: work counted, timer never run
            diag.count("work")
            h.spin_until(lambda: False, 0.1)
            feed()
        assert diag.liveness_beats >= 5
        assert found == [], found                   # not silent: the liveness thread beats
        b = dog.nodes["busy_node"]
        assert b.waiting and b.progress > 0
        t1 = time.monotonic()
        while time.monotonic() - t1 < 3.0 and not found:   # stuck: no progress, input waits
            h.spin_until(lambda: False, 0.1)
            feed()
        assert len(found) == 1 and "stalled" in found[0][1], found
        # the executor runs again: full statuses, the liveness thread quiet
        beats = diag.liveness_beats
        ex = rclpy.executors.SingleThreadedExecutor()
        ex.add_node(busy)
        t2 = time.monotonic()
        while time.monotonic() - t2 < 1.5:
            ex.spin_once(timeout_sec=0.05)
        assert diag.liveness_beats - beats <= 1
        ex.remove_node(busy)
    finally:
        diag.stop()
        h.close()
        busy.destroy_node()
