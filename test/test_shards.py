"""Association shards by region (tracking.shards): each plot owned once, ids unique across
shards, and two shards group plots into tracks and aircraft as one chain does, up to the
borders."""
from __future__ import annotations

import numpy as np
import pytest

from _tracking_fixture import small_sim
from radar_bias.tracking.association import TrackIdSource
from radar_bias.tracking.chain import TrackingConfig, _majority, default_frame, track_plots
from radar_bias.tracking.shards import (ShardMerge, ShardRegion, plot_east, plot_keys, sharded_track_plots,
                                        strip_edges, union_labels)


@pytest.fixture(scope="module")
def sim():
    return small_sim(3)


def test_strips_partition_the_plane_and_ids_are_unique(sim):
    frame = default_frame(sim.sites)
    east = np.linspace(-4e5, 4e5, 2001)
    regions = [ShardRegion(frame, sim.sites, 3, k, 20000.0) for k in range(3)]
    owners = np.sum([r.owns(east) for r in regions], axis=0)
    assert np.all(owners == 1)                       # every position owned exactly once
    assert all(r.processes(east)[r.owns(east)].all() for r in regions)
    assert np.sum([r.processes(east) for r in regions], axis=0).max() >= 2   # overlap bands
    assert len(strip_edges(frame, sim.sites, 3)) == 2
    ids = [TrackIdSource(start=k, step=3).take(5) for k in range(3)]
    assert len(np.unique(np.concatenate(ids))) == 15


def test_union_labels_and_merge_of_border_copies():
    np.testing.assert_array_equal(union_labels([1, 2, 3, 4, 5], [1, 4, 3], [2, 5, 5]), [1, 1, 3, 3, 3])
    merge = ShardMerge(2, min_shared=2)
    keys = plot_keys([0, 0, 0], [1.0, 2.0, 3.0], [10.0, 20.0, 30.0])
    merge.add_border(keys[:2], [11, 11])            # shard 1's track 11 holds plots 0, 1 ...
    assert merge.canonical([11]).tolist() == [11]
    merge.add_owned(keys, [4, 4, 4])                # ... which shard 0's track 4 owns
    assert merge.canonical([11, 4, 7]).tolist() == [4, 4, 7]
    merge.add_border(plot_keys([0], [9.0], [1.0]), [13])      # one shared plot is not enough
    merge.add_owned(plot_keys([0], [9.0], [1.0]), [6])
    assert merge.canonical([13]).tolist() == [13]
    merge.set_map(0, [4, 6], [4, 4])
    merge.set_map(1, [11, 13], [11, 11])           # 13 owns no plot: its grouping is not used
    tracks, labels = merge.aircraft_map()
    assert tracks.tolist() == [4, 6] and labels.tolist() == [4, 4]


def test_two_shards_group_like_one_chain(sim):
    """Same plots, each once; aircraft grouping of the plots as one chain's except near the
    borders (small.yaml: none differs); tracks across the border are one track."""
    cfg = TrackingConfig()
    ref = track_plots(sim.sites, sim.plots, cfg)
    out, tid, label = sharded_track_plots(sim.sites, sim.plots, cfg, 2, overlap_m=30000.0)
    kr = plot_keys(ref.plots.radar, ref.plots.time_s, ref.plots.range_m)
    ks = plot_keys(out.radar, out.time_s, out.range_m)
    o_r, o_s = np.argsort(kr, order=("r", "t", "m")), np.argsort(ks, order=("r", "t", "m"))
    np.testing.assert_array_equal(kr[o_r], ks[o_s])            # every plot once
    east = plot_east(sim.sites, default_frame(sim.sites), cfg, out)
    assert (east < strip_edges(default_frame(sim.sites), sim.sites, 2)[0]).any() and \
        (east >= strip_edges(default_frame(sim.sites), sim.sites, 2)[0]).any()   # both shards own plots
    a, b = ref.aircraft_id[o_r], label[o_s]
    ta, tb = ref.track_id[o_r], tid[o_s]
    assert np.array_equal(a >= 0, b >= 0) or np.count_nonzero((a >= 0) != (b >= 0)) <= 5
    m = (a >= 0) & (b >= 0)
    # plots whose shard aircraft holds another reference aircraft's plots, and conversely
    merged = np.count_nonzero(_majority(b[m], a[m]) != a[m])
    split = np.count_nonzero(_majority(a[m], b[m]) != b[m])
    print("aircraft: merged", merged, "split", split, "of", m.sum())
    assert merged + split <= 0.01 * m.sum()
    merged_t = np.count_nonzero(_majority(tb[m], ta[m]) != ta[m])
    split_t = np.count_nonzero(_majority(ta[m], tb[m]) != tb[m])
    print("tracks: merged", merged_t, "split", split_t)
    assert merged_t + split_t <= 0.01 * m.sum()
    assert len(np.unique(tid[tid >= 0] % 2)) == 2              # tracks of both shards
