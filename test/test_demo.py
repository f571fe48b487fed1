"""The demo end to end on small.yaml: simulate, live pipeline, report (< 90 s)."""
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("radar_bias.commands.pipeline") is None
    or importlib.util.find_spec("rclpy") is None,
    reason="the live pipeline (radar-bias pipeline, rclpy) is not available")


def test_demo_small(tmp_path):
    out = tmp_path / "report"
    # the run's own domain (conftest: RADAR_BIAS_TEST_DOMAIN), not one derived from the pid:
    # that could be another session's, whose plots and estimates this demo then heard
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ["ROS_DOMAIN_ID"],
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([sys.executable, "-m", "radar_bias.cli", "demo", "--scenario",
                           "config/scenarios/small.yaml", "--out", str(out),
                           "--replay-seconds", "20", "--period", "3"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=170)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "err/crlb" in proc.stdout and "misalignment between radars" in proc.stdout
    s = json.loads((out / "report.json").read_text())
    for name in ("tracks", "convergence", "misalignment"):
        assert (out / s["figures"][name]).stat().st_size > 10_000
    assert s["estimate_messages"] >= 2
    m = s["misalignment"]
    assert m["corrected_final"]["systematic_rms_m"] < 0.2 * m["raw"]["systematic_rms_m"]
    assert m["pipeline_output"]["systematic_rms_m"] < m["raw"]["systematic_rms_m"]
    # every radar valid, final errors within 5 CRLB sigma
    assert all(r["valid"] for r in s["rows"])
    assert max(abs(r["ratio"]) for r in s["rows"]) < 5.0
    assert "report.md" in proc.stdout and (out / "report.md").exists()
