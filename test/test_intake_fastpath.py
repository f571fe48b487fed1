"""The association's per-batch fast paths give what the general paths give: the in-order
branch of ``PlotIntake.accept`` (vs the same batches reversed, which take the sorting
branch) and ``association.batch_columns`` (two strided CDR views vs six ``frombuffer``)."""
from __future__ import annotations

import numpy as np
import pytest

from radar_bias.tracking.intake import BATCH_COLUMNS, PlotIntake, ReorderBuffer
from radar_bias.model.types import RadarSite

SITES = [RadarSite("A", 47.0, 2.0, 100.0, 40.0, 1e-3, 4.0, True),
         RadarSite("B", 47.5, 2.5, 100.0, 40.0, 1e-3, 5.0, True)]


def _batches(seed):
    """Per radar, batches of 0..8 plots in time order, some starting before the radar's
    newest time (backwards prefix), some after a silence of many scans."""
    rng = np.random.default_rng(seed)
    out, clock = [], {"A": 0.0, "B": 0.0}
    for k in range(300):
        rid = "AB"[rng.integers(2)]
        n = int(rng.integers(0, 9))
        start = clock[rid] + rng.choice([-2.0, 0.1, 30.0], p=[0.2, 0.75, 0.05])
        t = start + np.sort(rng.uniform(0.0, 2.0, n))
        clock[rid] = max(clock[rid], float(t.max()) if n else clock[rid])
        cols = {"time_s": t, "range_m": rng.uniform(1e3, 2e5, n), "azimuth_rad": rng.uniform(0, 6.28, n),
                "altitude_m": np.where(rng.uniform(size=n) < 0.3, np.nan, 5000.0),
                "target_address": rng.integers(0, 2**24, n).astype(np.uint32),
                "track_number": rng.integers(0, 9, n).astype(np.uint32)}
        out.append((rid, cols))
        if rng.uniform() < 0.05:                   # an exact duplicate now and then
            out.append((rid, {c: v.copy() for c, v in cols.items()}))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_in_order_fast_path_matches_the_sorting_path(seed):
    fast, slow = PlotIntake(SITES, silence_scans=3.0), PlotIntake(SITES, silence_scans=3.0)
    fast_buf, slow_buf = ReorderBuffer(2), ReorderBuffer(2)
    n_backwards_batches = 0
    for rid, cols in _batches(seed):
        a = fast.accept(rid, cols, now=0.0)
        b = slow.accept(rid, {c: v[::-1].copy() for c, v in cols.items()}, now=0.0)
        assert (a is None) == (b is None)
        assert fast.last_rejected == slow.last_rejected
        n_backwards_batches += "time_backwards" in fast.last_rejected
        if a is None:
            continue
        for c in BATCH_COLUMNS:
            np.testing.assert_array_equal(a[c], b[c])
        assert fast.last_top == slow.last_top
        fast_buf.push(fast.index[rid], a, 0.0, top=fast.last_top)
        slow_buf.push(slow.index[rid], b, 0.0)       # push computes the newest time itself
    assert n_backwards_batches > 0 and fast.gaps and fast.counts["duplicate_batch"] > 0
    assert fast.counts == slow.counts and fast.gaps == slow.gaps
    np.testing.assert_array_equal(fast.newest, slow.newest)
    np.testing.assert_array_equal(fast.plots, slow.plots)
    np.testing.assert_array_equal(fast_buf.newest, slow_buf.newest)
    assert fast.unsorted_batches == 0 and slow.unsorted_batches > 0


def test_batch_columns_equal_the_view_columns():
    from ros_helpers import require_ros
    require_ros()
    from rclpy.serialization import serialize_message

    from radar_bias.io.cdr import PlotBatchView
    from radar_bias.ros import convert
    from radar_bias.nodes.association import batch_columns
    from radar_bias_msgs.msg import PlotBatch

    rng = np.random.default_rng(5)
    for n in (0, 1, 2, 7, 1000):
        cols = {"time_s": np.sort(rng.uniform(0, 10, n)), "range_m": rng.uniform(1e3, 2e5, n),
                "azimuth_rad": rng.uniform(0, 6.28, n), "altitude_m": np.full(n, np.nan),
                "target_address": rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32),
                "track_number": rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)}
        for radar_id in ("N", "NORTH_LONG_NAME"):             # string lengths move the alignment
            view = PlotBatchView(serialize_message(convert.fill_plot_batch(PlotBatch(), radar_id, cols)))
            got, want = batch_columns(view), view.columns()
            for c in BATCH_COLUMNS:
                assert got[c].dtype == want[c].dtype
                np.testing.assert_array_equal(got[c], want[c])
                np.testing.assert_array_equal(got[c], cols[c])
    # unequal lengths: the general path, lengths as sent
    msg = convert.fill_plot_batch(PlotBatch(), "N", {k: v[:3] for k, v in cols.items()})
    msg.range_m = convert._to_array(np.arange(2.0), "d")
    got = batch_columns(PlotBatchView(serialize_message(msg)))
    assert len(got["time_s"]) == 3 and len(got["range_m"]) == 2
