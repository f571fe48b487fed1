"""Contract messages cross a process boundary over DDS unchanged."""
import numpy as np

from ros_helpers import node_cmd, processes, require_ros


def test_plot_batch_of_500_crosses_processes(tmp_path):
    require_ros()
    from radar_bias.nodes.demo_talker import demo_plots

    dump = tmp_path / "received.npz"
    listener = node_cmd("demo_listener", "count:=2", f"dump:={dump}")
    talker = node_cmd("demo_talker", "n_plots:=500", "n_batches:=2", "period_s:=0.2", "seed:=5")
    with processes(listener, talker) as (lis, tal):
        out, _ = lis.communicate(timeout=60)
        assert lis.returncode == 0, out
    got = np.load(dump)
    want = [demo_plots(500, 5, b) for b in range(2)]
    for name in want[0]:
        expected = np.concatenate([w[name] for w in want])
        assert got[name].dtype == expected.dtype
        # bit-for-bit, NaN altitudes included
        assert np.array_equal(got[name], expected, equal_nan=True), name
    assert np.isnan(got["altitude_m"]).sum() == 2 * len(range(0, 500, 7))
    assert int(got["n_sites"]) == 1
    assert "site demo" in out


def test_fastdds_profile_is_used_and_parses(tmp_path):
    """config/fastdds.xml (50 ms reliable-writer heartbeats) is what `radar-bias pipeline`
    gives its nodes, and Fast DDS reads it without an XML error; a broken profile does show
    one (so the check can fail)."""
    require_ros()
    import os
    import subprocess
    import sys

    from radar_bias.commands.pipeline import package_config, pipeline_env

    profile = package_config("fastdds.xml")
    assert profile and pipeline_env({})["FASTRTPS_DEFAULT_PROFILES_FILE"] == profile
    assert pipeline_env({"FASTRTPS_DEFAULT_PROFILES_FILE": "/mine.xml"})["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/mine.xml"
    code = ("import rclpy; rclpy.init(); n = rclpy.create_node('profile_check'); "
            "from std_msgs.msg import String; n.create_publisher(String, '/profile_check', 10); print('up')")
    bad = tmp_path / "bad.xml"
    bad.write_text(open(profile).read().replace("<sec>0</sec>", "<sec>zero</sec>"))
    for path, broken in ((profile, False), (str(bad), True)):
        env = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=path)
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
        out = p.stdout + p.stderr            # Fast DDS logs to stdout
        assert p.returncode == 0 and "up" in out, out
        assert ("XMLPARSER" in out) == broken, out
