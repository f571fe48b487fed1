"""Monitoring in the live pipeline (issue 14): a radar whose azimuth offset steps by
+0.08 deg after 21 minutes of small.yaml run for 30 minutes (the detector is armed after
2 + 4 blocks of 3 minutes) is caught by the estimator's change detector (block
estimates, monitoring/change.py), confirmed, announced on /bias/changes, and from then on
its estimate comes from the data since the change: the final estimate is the new bias and
the corrector applies it (its gate lets the jump through because the change is confirmed);
the other radars raise nothing; the per-radar statuses on /diagnostics say so. The same
scenario without the step raises no change at all (the no-false-alarm case over 20 seeds
of the hour-long scenario is bench/bench_monitoring.py)."""
from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ros_helpers import ROOT, require_ros, stop_session

require_ros()

from radar_bias.io.bag import iter_raw, read_bag, typestore  # noqa: E402

STEP_AT_S, STEP_DEG, DURATION_S = 1260.0, 0.08, 1800


def _bag(d, step):
    cfg = yaml.safe_load(Path(ROOT, "config/scenarios/small.yaml").read_text())
    cfg["duration_s"] = DURATION_S
    if step:
        cfg["radars"][0]["bias"]["steps"] = [{"at_s": STEP_AT_S, "azimuth_offset_deg": STEP_DEG}]
    (d / "scenario.yaml").write_text(yaml.safe_dump(cfg))
    subprocess.run([sys.executable, "-m", "radar_bias.cli", "simulate", str(d / "scenario.yaml"), "--out",
                    str(d / "bag")], cwd=ROOT, check=True, capture_output=True)
    return d / "bag"


@pytest.fixture(scope="module")
def step_bag(tmp_path_factory):
    return _bag(tmp_path_factory.mktemp("step"), True)


@pytest.fixture(scope="module")
def no_step_bag(tmp_path_factory):
    return _bag(tmp_path_factory.mktemp("no_step"), False)


def run(bag, out):
    proc = subprocess.Popen([sys.executable, "-m", "radar_bias.cli", "pipeline", "--replay", str(bag),
                             "--record", str(out), "--rate", "0"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        text, _ = proc.communicate(timeout=180)
    finally:
        stop_session(proc)
    assert proc.returncode == 0, text[-3000:]
    return (Path(str(out) + ".logs") / "estimator.log").read_text()


def statuses(bag):
    from radar_bias.nodes.record import record_typestore
    store = record_typestore()
    last = {}
    for _, mt, _, raw in iter_raw(bag, ["/diagnostics"]):
        for st in store.deserialize_cdr(raw, mt).status:
            last[st.name] = (int(st.level), st.message, {kv.key: kv.value for kv in st.values})
    return last


def test_a_bias_step_is_detected_followed_and_applied(step_bag, tmp_path):
    out = tmp_path / "rec"
    log = run(step_bag, out)
    conf = re.findall(r"\]: (\w+): bias change confirmed in (\w+) \(step ([-+0-9.e]+) deg\) at data time "
                      r"([0-9.]+), detected at ([0-9.]+)", log)
    assert [c[:2] for c in conf] == [("A", "azimuth_offset_rad")], log[-3000:]
    _, _, step, t_change, t_found = conf[0]
    # within 6 block sigmas of the step (block sigma of A's azimuth in 3 min < 0.005 deg)
    assert abs(float(step) - STEP_DEG) < 0.03
    # the change time is within one block (180 s) of the true step; found within 2 blocks
    cfg_start = 1715673600.0                            # small.yaml start_time_utc 2024-05-14T08:00:00Z
    assert abs(float(t_change) - (cfg_start + STEP_AT_S)) < 180.0
    assert float(t_found) - (cfg_start + STEP_AT_S) <= 2 * 180.0 + 1e-6
    assert "bias change" not in "\n".join(l for l in log.splitlines() if "]: B:" in l or "]: C_PSR:" in l)
    # final estimate: the new bias, within 5 of its own sigmas
    store = typestore()
    final = {}
    for _, mt, _, raw in iter_raw(out, ["/bias/estimates"]):
        final = {e.radar_id: e for e in store.deserialize_cdr(raw, mt).estimates}
    truth = {b.radar_id: b for b in read_bag(step_bag).truth_biases}
    a = final["A"]
    sd = math.sqrt(np.asarray(a.covariance).reshape(4, 4)[2, 2])
    assert abs(a.azimuth_offset_rad - (truth["A"].azimuth_offset_rad + math.radians(STEP_DEG))) < 5 * sd
    # the corrector applies it (at this replay rate the plots have all passed before the end,
    # so its applied estimate says it): its gate let the jump through, the change being confirmed
    st = statuses(out)
    lvl, msg, vals = st["radar_bias/estimator/A"]
    assert lvl == 1 and "change confirmed in azimuth_offset_rad" in msg, (lvl, msg)
    assert float(vals["change_epoch"]) == float(t_found)
    lvl, msg, vals = st["radar_bias/corrector/A"]
    assert lvl == 0 and "safety gate" not in msg, (lvl, msg)
    assert float(vals["azimuth_offset_deg"]) == pytest.approx(math.degrees(a.azimuth_offset_rad), abs=2e-5)
    for r in ("B", "C_PSR"):
        assert st[f"radar_bias/estimator/{r}"][2]["change_state"] == "none"


def test_no_change_without_a_step(no_step_bag, tmp_path):
    log = run(no_step_bag, tmp_path / "rec")
    assert "bias change" not in log
    assert re.search(r"\[estimator\]", log)
    st = statuses(tmp_path / "rec")
    blocks = int(st["radar_bias/estimator"][2]["block_runs"])
    assert blocks >= 9                              # 30 minutes: 10 blocks of 180 s
    # the altitude model of the last run, for the report's CRLB (small.yaml: exact heights)
    from radar_bias.estimators.altitude import report_of_status_values
    assert report_of_status_values(st["radar_bias/estimator"][2]) == {"model": "geometric"}
    for r in ("A", "B", "C_PSR"):
        assert st[f"radar_bias/estimator/{r}"][2]["change_state"] == "none"
