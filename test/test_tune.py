"""radar-bias tune picks the value whose effect is known, and writes a params file that
estimate --params (and the pipeline's layout) accepts."""
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from radar_bias.evaluation import evaluation as ev
from radar_bias.evaluation import sweep
from radar_bias.io.bag import read_bag

ROOT = Path(__file__).resolve().parents[1]


def test_parse_and_resolve():
    assert sweep.parse_param_spec("least_squares.estimate_gain=true,false") == \
        ("least_squares.estimate_gain", [True, False])
    assert sweep.parse_param_spec("gate_chi2=9,16.5")[1] == [9, 16.5]
    assert sweep.resolve_name("gate_chi2", "parametric").kind == "tracking"
    assert sweep.resolve_name("parametric.grid_step_s", "parametric").field == "grid_step_s"
    assert sweep.resolve_name("estimate_gain", "least-squares").kind == "estimator"
    with pytest.raises(ValueError):
        sweep.resolve_name("no_such_param", "parametric")
    with pytest.raises(ValueError):
        sweep.resolve_name("geometric.cell_size_m", "parametric")
    assert len(sweep.parameter_grid([("a", [1, 2]), ("b", [3, 4, 5])])) == 6


def test_tune_estimate_gain_with_truth(small_bag, tmp_path):
    # small.yaml has range gains of 1e-4..3e-4 (20..60 m at 200 km): not estimating them
    # leaves a correction error of that size; estimating them leaves the CRLB-level error
    best = tmp_path / "best.yaml"
    proc = subprocess.run([sys.executable, "-m", "radar_bias.cli", "tune", str(small_bag),
                           "--method", "parametric", "--param", "parametric.estimate_gain=false,true",
                           "--out", str(best)], cwd=ROOT, capture_output=True, text=True,
                          timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert "best: {'parametric.estimate_gain': True}" in proc.stdout
    doc = yaml.safe_load(best.read_text())
    est = doc["estimator"]["ros__parameters"]
    assert est["method"] == "parametric" and est["parametric"]["estimate_gain"] is True
    # the pipeline's other nodes are carried over from config/pipeline.yaml
    assert "association" in doc and "ros__parameters" in doc["association"]
    e, t = ev.load_params(best)
    assert e["parametric.estimate_gain"] is True and e["method"] == "parametric"
    out = subprocess.run([sys.executable, "-m", "radar_bias.cli", "estimate", str(small_bag),
                          "--method", "parametric", "--params", str(best)], cwd=ROOT,
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    assert "range_gain [ppm]" in out.stdout      # the gain is now estimated


def test_sweep_without_truth_uses_misalignment(small_bag):
    bag = read_bag(small_bag)
    grid = sweep.parameter_grid([("estimate_gain", [False, True])])
    res = sweep.run_sweep(bag.sites, bag.plots, "parametric", grid, truth_biases=None)
    assert res.objective == "misalignment_m"
    assert res.best().params == {"estimate_gain": True}
    no_gain, gain = (p.objective_m for p in res.points)
    assert gain < no_gain


def test_params_document_tracking_name():
    doc = sweep.params_document({"association": {"ros__parameters": {"gate_chi2": 16.0}},
                                 "tracker": {"ros__parameters": {"q_horizontal": 1.0,
                                                                 "window_s": 300.0}}},
                                "least-squares", {"q_horizontal": 2, "window_s": 7200})
    assert doc["association"]["ros__parameters"]["q_horizontal"] == 2.0
    assert isinstance(doc["association"]["ros__parameters"]["q_horizontal"], float)
    assert doc["tracker"]["ros__parameters"]["q_horizontal"] == 2.0
    assert doc["tracker"]["ros__parameters"]["window_s"] == 300.0   # smoothing window untouched
    assert doc["estimator"]["ros__parameters"]["method"] == "least-squares"
