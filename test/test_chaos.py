"""The chaos test (issue 15), short: small.yaml cut to 6 minutes replayed at 10x while every
7 s of wall clock a node drawn at random (each of the four processing nodes once per round)
gets SIGKILL or SIGTERM, and the replay's input stops for 3 s and resumes
(``radar-bias chaos``; the hour-long run is bench/bench_chaos.py). Afterwards:

* every fault was followed by a restart, counted on /diagnostics by the supervisor;
* the corrected output never paused, with input waiting, for longer than the corrector's
  own restart (0.5 s of scheduling slack on a shared machine);
* every input batch that reached a live corrector is in the corrected output;
* no restart loses a smoothed row: the estimator ends with as many rows as in the run
  without faults (the estimator's journal, the tracker's and association's re-sent streams,
  and the plot sources' re-sent window for a restarted association);
* the final estimates are those of the run without faults to within one of their own
  sigmas: no fault may move an estimate by more than its uncertainty. Losing no row is not
  enough for equality: the rows must also reach the estimator under the same tracks and
  aircraft. A tracker restarted after an association restart takes back the renames its
  predecessor learnt (its renames_file, tracking.dedup.RetrackedPlots.load); before it did,
  such a restart split aircraft and moved the estimates (0 and 0.54 sigma in two runs with
  the same faults). The 0.3 sigma target of the issue is the hour-long bench's figure
  (bench/bench_chaos.py; README).
"""
from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import yaml

from ros_helpers import ROOT, require_ros

require_ros()


@pytest.fixture(scope="module")
def short_bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("chaos_bag")
    cfg = yaml.safe_load(Path(ROOT, "config/scenarios/small.yaml").read_text())
    cfg["duration_s"] = 360
    (d / "short.yaml").write_text(yaml.safe_dump(cfg))
    subprocess.run([sys.executable, "-m", "radar_bias.cli", "simulate", str(d / "short.yaml"),
                    "--out", str(d / "bag")], cwd=ROOT, check=True, capture_output=True)
    return d / "bag"


def test_chaos_short(short_bag, tmp_path):
    out = tmp_path / "chaos"
    r = subprocess.run([sys.executable, "-m", "radar_bias.cli", "chaos", "--replay", str(short_bag),
                        "--out", str(out), "--rate", "10", "--kill-every", "7", "--pause-at", "0.5",
                        "--pause-s", "3", "--seed", "1"], cwd=ROOT, capture_output=True, text=True,
                       timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads((out / "chaos.json").read_text())
    kills = [f for f in res["faults"] if f["node"] != "replay"]
    assert len(kills) >= 4 and {f["node"] for f in kills} == {"association", "tracker", "estimator", "corrector"}
    assert {f["signal"] for f in res["faults"] if f["node"] == "replay"} == {"SIGSTOP", "SIGCONT"}
    # restarts counted by the supervisor: every kill while the pipeline ran
    sup = res["supervisor"]
    per_node = Counter(f["node"] for f in kills)
    assert int(sup["restarts_total"]) >= len(kills) - 1        # the last may hit a finished run
    for node, n in per_node.items():
        assert int(sup[f"restarts_{node}"]) >= n - 1, (node, sup)
    # the corrected output: never paused longer than the corrector's own restart
    restart = res["longest_corrector_restart_s"]
    assert restart > 0
    assert res["output"]["longest_gap_with_input_waiting_s"] <= restart + 0.5, (res["output"], res["corrector_restarts"])
    # every input batch that reached a live corrector was corrected and published
    c = res["completeness"]
    assert c["missing_while_corrector_live"] == 0, c
    assert c["corrected_batches"] + c["missing_batches"] == c["input_batches"]
    # no row lost; final estimates within one sigma of the run without faults (module docstring)
    rows = res["rows"]
    assert rows["chaos"] == rows["reference"], rows
    assert res["estimates_vs_reference"]["largest_abs_sigma"] < 1.0, res["estimates_vs_reference"]
