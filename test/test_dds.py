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
