"""The live pipeline at run time (separate processes): switching the estimator's method
while a replay runs, a bad parameter rejected with its reason (old value kept), and a
restarted estimator restoring its last valid estimates from the state file; without
supervision (--no-supervision) a node crash, and Ctrl-C always, stop every node (no
orphans) and the crash is reported with the node's name (supervised restarts:
test_supervised_pipeline.py, test_chaos.py)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ros_helpers import ROOT, processes, require_ros, stop_session, wait_for

require_ros()

from radar_bias.io.bag import iter_raw, typestore  # noqa: E402

RATE = 15.0          # 360 s of traffic in ~24 s: time for the parameter calls while it plays


@pytest.fixture(scope="module")
def short_bag(tmp_path_factory):
    """small.yaml cut to 6 minutes."""
    d = tmp_path_factory.mktemp("short")
    cfg = yaml.safe_load(Path(ROOT, "config/scenarios/small.yaml").read_text())
    cfg["duration_s"] = 360
    (d / "short.yaml").write_text(yaml.safe_dump(cfg))
    subprocess.run([sys.executable, "-m", "radar_bias.cli", "simulate", str(d / "short.yaml"),
                    "--out", str(d / "bag")], cwd=ROOT, check=True, capture_output=True)
    return d / "bag"


def _params_file(tmp_path):
    doc = yaml.safe_load(Path(ROOT, "config/pipeline.yaml").read_text())
    est = doc["estimator"]["ros__parameters"]
    est.update(period_s=1.0, min_rows=200)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _param(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "radar_bias.cli", "param", *args, "--timeout", "20"],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _estimates(bag):
    store = typestore()
    return [store.deserialize_cdr(raw, mt) for _, mt, _, raw in iter_raw(bag, ["/bias/estimates"])]


def test_switch_method_at_run_time_and_restore_state_on_restart(short_bag, tmp_path):
    out = tmp_path / "rec"
    state = tmp_path / "state.json"
    cmd = [sys.executable, "-m", "radar_bias.cli", "pipeline", "--replay", str(short_bag),
           "--record", str(out), "--rate", str(RATE), "--params", str(_params_file(tmp_path)),
           "--state-file", str(state), "--timeout", "150"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        # the estimator answers and has published a parametric estimate
        assert wait_for(lambda: _param("get", "estimator", "method").stdout.strip() == "parametric", 60)
        assert wait_for(lambda: state.exists(), 60), "no estimate saved while replaying"
        # switch first, while most of the bag is still to come (each call is a process)
        ok = _param("set", "estimator", "method", "maximum-likelihood")
        assert ok.returncode == 0, ok.stderr
        # a bad value is rejected with the reason; the old one stays
        bad = _param("set", "estimator", "method", "kalman-magic")
        assert bad.returncode == 1 and "unknown method" in bad.stderr
        assert _param("get", "estimator", "method").stdout.strip() == "maximum-likelihood"
        bad = _param("set", "estimator", "period_s", "-2")
        assert bad.returncode == 1 and "period_s" in bad.stderr
        assert _param("get", "estimator", "period_s").stdout.strip() == "1.0"
        text, _ = proc.communicate(timeout=150)
        assert proc.returncode == 0, text
    finally:
        stop_session(proc)
    msgs = _estimates(out)
    methods = [m.method for m in msgs]
    assert "parametric" in methods and methods[-1] == "maximum-likelihood", methods
    final = {e.radar_id: e for e in msgs[-1].estimates}
    assert all(e.valid for e in final.values())
    log = (Path(str(out) + ".logs") / "estimator.log").read_text()
    assert "method parametric -> maximum-likelihood" in log and "estimate changed" in log

    # restart: a fresh estimator with the same state file publishes the saved estimates
    # at once, before any data
    exe = [sys.executable, "-m", "radar_bias.nodes.estimator", "--ros-args", "-p",
           f"state_file:={state}"]
    import rclpy
    from radar_bias.ros import qos
    from radar_bias_msgs.msg import BiasEstimateArray
    got = []
    rclpy.init()
    node = rclpy.create_node("restart_listener")
    try:
        node.create_subscription(BiasEstimateArray, qos.ESTIMATES_TOPIC, got.append, qos.LATCHED)
        with processes(exe) as (est,):
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not got:
                rclpy.spin_once(node, timeout_sec=0.1)
                assert est.poll() is None, est.stdout.read()
            assert got, "restarted estimator published nothing"
            os.killpg(est.pid, signal.SIGINT)
            est.wait(timeout=20)
            assert est.returncode == 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    restored = {e.radar_id: e for e in got[0].estimates}
    assert got[0].method == "maximum-likelihood"
    for rid, e in final.items():
        r = restored[rid]
        assert r.valid
        for p in ("range_offset_m", "range_gain", "azimuth_offset_rad", "time_offset_s"):
            assert getattr(r, p) == getattr(e, p)
        np.testing.assert_array_equal(np.asarray(r.covariance), np.asarray(e.covariance))


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purpose
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("how", ["crash", "ctrl-c"])
def test_node_crash_and_ctrl_c_leave_no_orphans(short_bag, tmp_path, how):
    out = tmp_path / "rec"
    cmd = [sys.executable, "-m", "radar_bias.cli", "pipeline", "--replay", str(short_bag),
           "--record", str(out), "--rate", "1", "--timeout", "120"] + (["--no-supervision"] if how == "crash" else [])
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    pids_file = Path(str(out) + ".logs") / "pids.json"
    pids = {}
    try:
        assert wait_for(pids_file.exists, 60)
        import json
        pids = json.loads(pids_file.read_text())
        # the replay only plays once every node is up and subscribed
        assert wait_for(lambda: "playing" in (Path(str(out) + ".logs") / "replay.log").read_text(), 60)
        if how == "crash":
            os.kill(pids["tracker"], signal.SIGKILL)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        text, _ = proc.communicate(timeout=60)
        # checked before any clean-up of ours: the pipeline itself must have stopped them
        gone = wait_for(lambda: not any(_alive(p) for p in pids.values()), 10)
        leftover = {n: p for n, p in pids.items() if _alive(p)}
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for pid in pids.values():
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    assert gone, leftover
    if how == "crash":
        assert proc.returncode == 1
        assert "node tracker exited with code -9" in text
    else:
        assert proc.returncode == 130, text
