"""Scenario bags: layout, round trip through rosbags (sqlite3 and mcap), rclpy decoding."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from radar_bias.io import bag as bagio
from radar_bias.model.geodesy import TWO_PI
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate
from radar_bias.sim.scenario_bag import read_scenario_bag

REPO = Path(__file__).resolve().parents[1]
COLUMNS = ("radar", "time_s", "range_m", "azimuth_rad", "altitude_m", "target_address",
           "track_number", "truth_id")


@pytest.fixture(scope="module")
def scenario():
    cfg = load_scenario(REPO / "config" / "scenarios" / "small.yaml")
    cfg.duration_s = 300.0
    return simulate(cfg, seed=3)


@pytest.fixture(scope="module", params=["sqlite3", "mcap"])
def bag(request, scenario, tmp_path_factory):
    path = tmp_path_factory.mktemp(request.param) / "bag"
    counts = bagio.write_scenario_bag(path, scenario, storage=request.param, seed=3)
    return path, counts


def test_round_trip_arrays(bag, scenario):
    path, _ = bag
    got = read_scenario_bag(path)
    assert [s.radar_id for s in got.sites] == [s.radar_id for s in scenario.sites]
    assert got.sites == scenario.sites
    for c in COLUMNS:
        assert np.array_equal(getattr(got.plots, c), getattr(scenario.plots, c), equal_nan=True), c
    for a, b in zip(got.truth_biases, scenario.true_biases):
        assert np.allclose(a.vector(), b.vector(), rtol=0, atol=0) and a.radar_id == b.radar_id
    tgt = scenario.plots.truth_id >= 0
    assert np.array_equal(got.truth.time_s, scenario.true_time_s, equal_nan=True)
    # true ECEF rebuilt from (range, azimuth, height): the geodesy solve is exact to < 1 mm
    assert np.nanmax(np.abs(got.truth.ecef[tgt] - scenario.true_ecef[tgt])) < 1e-3
    assert np.all(np.isnan(got.truth.ecef[~tgt]))
    assert np.array_equal(got.truth.address[tgt], scenario.aircraft_address[scenario.plots.truth_id[tgt]])
    assert got.config is not None and got.config.name == scenario.config.name
    assert float(got.custom["radar_bias/start_time_s"]) == scenario.start_time_s


def test_read_without_truth(bag, scenario):
    path, _ = bag
    lean = bagio.read_bag(path, truth=False)
    assert lean.truth is None and np.all(lean.plots.truth_id == -1) and lean.truth_biases
    for c in COLUMNS[:-1]:
        assert np.array_equal(getattr(lean.plots, c), getattr(scenario.plots, c), equal_nan=True), c


def test_layout_and_time_order(bag, scenario):
    path, counts = bag
    store = bagio.typestore()
    msgs = list(bagio.iter_raw(path))
    stamps = [m[2] for m in msgs]
    assert stamps == sorted(stamps)
    assert msgs[0][0] in (bagio.SITES_TOPIC, bagio.TRUTH_BIAS_TOPIC)
    assert {m[0] for m in msgs[:2]} == {bagio.SITES_TOPIC, bagio.TRUTH_BIAS_TOPIC}
    last_time = {}
    plots_by_stamp = {}
    for topic, msgtype, ts, raw in msgs:
        if msgtype != bagio.PLOT_BATCH:
            continue
        msg = store.deserialize_cdr(raw, msgtype)
        a = bagio.msg_to_arrays(msg)
        assert msg.header.frame_id == msg.radar_id
        assert topic.endswith(f"/{msg.radar_id}/plots")
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert stamp_ns == ts
        if topic.startswith("/radar/"):
            assert len(a["time_s"]) > 0
            assert abs(a["stamp_s"] - a["time_s"].max()) < 1e-6
            assert np.all(np.diff(a["time_s"]) >= 0)
            assert a["time_s"][0] >= last_time.get(topic, -np.inf)
            last_time[topic] = a["time_s"][-1]
            plots_by_stamp[(msg.radar_id, ts)] = len(a["time_s"])
        else:  # truth topic: one message parallel to each plot message
            assert plots_by_stamp[(msg.radar_id, ts)] == len(a["time_s"])
    for site in scenario.sites:
        assert counts[bagio.plots_topic(site.radar_id)] == counts[bagio.truth_plots_topic(site.radar_id)]


def test_one_antenna_sector_per_message(bag, scenario):
    """All plots of one PlotBatch were seen while the beam swept one sector."""
    path, _ = bag
    got = bagio.read_bag(path)
    for i, site in enumerate(got.sites):
        radar = scenario.config.radars[i]
        sizes = np.array(got.batch_sizes[site.radar_id])
        bounds = np.r_[0, np.cumsum(sizes)]
        t_true = got.truth.time_s[got.plots.radar == i]
        clutter = np.isnan(t_true)
        # beam angle at the true time (clutter: reported time minus the time offset)
        t = np.where(clutter, got.plots.time_s[got.plots.radar == i] - radar.bias.time_offset_s, t_true)
        turns = radar.start_azimuth_rad / TWO_PI + (t - scenario.start_time_s) / radar.scan_period_s
        span = np.maximum.reduceat(turns, bounds[:-1]) - np.minimum.reduceat(turns, bounds[:-1])
        assert np.all(span < 1.0 / scenario.sectors_per_scan + 1e-9)


def test_message_helpers_round_trip(scenario):
    store = bagio.typestore()
    part = scenario.plots.for_radar(0).select(slice(0, 17))
    raw = bagio.serialize(bagio.plots_to_msg(part, scenario.sites[0]), bagio.PLOT_BATCH)
    back = bagio.msg_to_plots(bagio.deserialize(raw, bagio.PLOT_BATCH), 0)
    for c in COLUMNS[:-1]:
        assert np.array_equal(getattr(back, c), getattr(part, c), equal_nan=True)
    raw = bagio.serialize(bagio.biases_to_msg(scenario.true_biases, "truth", 5.0, store), bagio.BIAS_ARRAY)
    msg = bagio.deserialize(raw, bagio.BIAS_ARRAY)
    assert msg.method == "truth"
    assert [b.radar_id for b in bagio.msg_to_biases(msg)] == [s.radar_id for s in scenario.sites]


def test_read_without_truth_and_bad_batches_skipped(tmp_path, scenario):
    """truth=False reads the same plots without the truth topics; a PlotBatch with arrays
    of unequal length or truncated bytes is skipped and counted, the rest is read."""
    from rosbags.rosbag2 import Writer
    store = bagio.typestore()
    path = tmp_path / "bad"
    sites_raw = bagio.serialize(bagio.sites_to_msg(scenario.sites, 0.0, store), bagio.SITE_ARRAY, store)
    good = scenario.plots.for_radar(0).select(slice(0, 12))
    good_raw = bagio.serialize(bagio.plots_to_msg(good, scenario.sites[0], None, store), bagio.PLOT_BATCH, store)
    uneven = bagio.plot_batch_msg(scenario.sites[0].radar_id, good.time_s[:5], good.range_m[:4],
                                  good.azimuth_rad[:5], good.altitude_m[:5], good.target_address[:5],
                                  good.track_number[:5], store=store)
    uneven_raw = bagio.serialize(uneven, bagio.PLOT_BATCH, store)
    writer = Writer(path, version=9)
    writer.open()
    c_sites = writer.add_connection(bagio.SITES_TOPIC, bagio.SITE_ARRAY, typestore=store)
    c_plots = writer.add_connection(bagio.plots_topic(scenario.sites[0].radar_id), bagio.PLOT_BATCH,
                                    typestore=store)
    writer.write(c_sites, 1, sites_raw)
    for k, raw in enumerate((good_raw, uneven_raw, good_raw[:40], good_raw)):
        writer.write(c_plots, 10 + k, raw)
    writer.close()
    got = bagio.read_bag(path)
    assert got.bad_batches == 2 and len(got.plots) == 24 and got.truth is None
    assert np.array_equal(got.plots.range_m[:12], good.range_m)


def test_typestore_from_env_dir(tmp_path, monkeypatch):
    for f in (REPO / "msg_defs" / "msg").glob("*.msg"):
        shutil.copy(f, tmp_path / f.name)
    monkeypatch.setenv("RADAR_BIAS_MSG_DIR", str(tmp_path))
    assert bagio.msg_dir() == tmp_path
    assert bagio.PLOT_BATCH in bagio.typestore().types


def test_simulate_command(tmp_path):
    from radar_bias.cli import main
    out = tmp_path / "bag"
    scenario = str(REPO / "config" / "scenarios" / "small.yaml")
    assert main(["simulate", scenario, "--out", str(out), "--seed", "4", "--storage", "mcap"]) == 0
    assert (out / "metadata.yaml").is_file()
    assert main(["simulate", scenario, "--out", str(out)]) == 1          # refuses to overwrite
    assert main(["simulate", scenario, "--out", str(out), "--force"]) == 0
    assert len(bagio.read_bag(out).plots) > 0


RCLPY_CHECK = r"""
import json, sys
from rclpy.serialization import deserialize_message
from radar_bias_msgs.msg import PlotBatch, RadarSiteArray, BiasEstimateArray
from radar_bias.io.bag import iter_raw
types = {"radar_bias_msgs/msg/PlotBatch": PlotBatch,
         "radar_bias_msgs/msg/RadarSiteArray": RadarSiteArray,
         "radar_bias_msgs/msg/BiasEstimateArray": BiasEstimateArray}
n, plots, range_sum = 0, 0, 0.0
for topic, msgtype, ts, raw in iter_raw(sys.argv[1]):
    m = deserialize_message(bytes(raw), types[msgtype])
    n += 1
    if topic.startswith("/radar/") and topic.endswith("/plots"):
        plots += len(m.time_s)
        range_sum += float(sum(m.range_m))
print(json.dumps({"messages": n, "plots": plots, "range_sum": range_sum}))
"""


def test_messages_deserialise_in_rclpy(bag, scenario, tmp_path):
    setup = REPO / "install" / "setup.bash"
    if not setup.is_file():
        pytest.skip("radar_bias_msgs not built (colcon build) in install/")
    path, counts = bag
    script = tmp_path / "check.py"
    script.write_text(RCLPY_CHECK)
    venv = Path(sys.executable).parent
    cmd = f"source {venv}/activate 2>/dev/null; source {setup} && python {script} {path}"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, env=env, timeout=120)
    if proc.returncode != 0 and "No module named" in proc.stderr:
        pytest.skip(f"rclpy or radar_bias_msgs not importable: {proc.stderr.strip()[-200:]}")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["messages"] == sum(counts.values())
    assert out["plots"] == len(scenario.plots)
    assert out["range_sum"] == pytest.approx(float(scenario.plots.range_m.sum()), rel=1e-12)
