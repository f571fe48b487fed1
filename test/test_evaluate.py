"""radar-bias evaluate on small.yaml: two methods, one process each, a table."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def test_evaluate_two_methods(small_bag, tmp_path):
    js = tmp_path / "ev.json"
    proc = subprocess.run([sys.executable, "-m", "radar_bias.cli", "evaluate", str(small_bag),
                           "--methods", "least-squares", "maximum-likelihood", "--json", str(js)],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("method") and "RSS MB" in lines[0]
    assert any(l.startswith("least-squares") for l in lines)
    assert any(l.startswith("maximum-likelihood") for l in lines)
    assert "raw misalignment" in lines[-1]
    doc = json.loads(js.read_text())
    assert [r["method"] for r in doc["results"]] == ["least-squares", "maximum-likelihood"]
    for r in doc["results"]:
        assert r["valid_radars"] == 3
        assert r["estimator_peak_traced_mb"] > 0 and r["peak_rss_mb"] > 0
        # both are efficient estimators on this traffic: errors within a few CRLB sigma
        assert r["accuracy"]["rms_ratio"] < 4.0
        # correction removes most of the raw misalignment (hundreds of metres)
        assert (r["misalignment_corrected"]["systematic_rms_m"]
                < 0.2 * r["misalignment_raw"]["systematic_rms_m"])
        ratios = [row["ratio"] for row in r["rows"]]
        assert all(np.isfinite(ratios))
