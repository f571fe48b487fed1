"""Cross-radar association: tracks of different radars -> aircraft, before biases are known."""
import numpy as np
import pytest

from _tracking_fixture import small_sim, stripped
from radar_bias.tracking.chain import score_crossradar, track_plots


@pytest.mark.parametrize("seed", [1, 2])
def test_pairing_without_addresses(seed):
    sim = small_sim(seed)
    s = score_crossradar(track_plots(sim.sites, stripped(sim.plots)))
    assert s["samples"] > 1000
    assert s["pairing_correct"] >= 0.98, s          # the target
    assert s["false_pairing"] <= 0.02, s


def test_half_degree_azimuth_offset_still_pairs():
    """Radar A with a 0.5 deg azimuth offset (5x the EUROCONTROL limit): ~1.4 km
    cross-range displacement at 160 km, larger than its noise; pairing must hold."""
    sim = small_sim(1, azimuth_offset_deg_radar0=0.5)
    s = score_crossradar(track_plots(sim.sites, stripped(sim.plots)))
    assert s["pairing_correct"] >= 0.98, s
    assert s["false_pairing"] <= 0.02, s


def test_addresses_pair_secondary_radars_exactly():
    sim = small_sim(1)
    data = track_plots(sim.sites, sim.plots)
    s = score_crossradar(data)
    assert s["pairing_correct"] >= 0.99, s
    # tracks of the two secondary radars with one address share one aircraft id
    p = data.plots
    ssr = (data.track_id >= 0) & (p.target_address != 0)
    for addr in np.unique(p.target_address[ssr])[:20]:
        ids = np.unique(data.aircraft_id[ssr & (p.target_address == addr)])
        assert len(ids) == 1


def test_merge_never_gives_an_aircraft_two_addresses():
    """A primary track (no address) matching two addressed aircraft in turn (it swapped
    targets) joins only the better match; the two aircraft stay apart (issue 12)."""
    from radar_bias.tracking.crossradar import _greedy_merge
    radar = np.array([0, 1, 2])
    t_first, t_last = np.array([0.0, 600.0, 0.0]), np.array([500.0, 1200.0, 1200.0])
    cost = {(0, 2): 0.1, (1, 2): 0.2}
    tol = np.full(3, 20.0)
    label = _greedy_merge(cost, radar, t_first, t_last, 3, tol, np.array([0xA1, 0xB2, 0]))
    assert label[0] == label[2] and label[1] != label[0]
    # without addresses the same costs chain all three together
    assert len(set(_greedy_merge(cost, radar, t_first, t_last, 3, tol).tolist())) == 1


def test_score_aircraft_counts_misgrouped_plots():
    """score_aircraft on the chain's own labels (pure on the small scenario with addresses)
    and on labels where one aircraft's plots were moved under another's label."""
    from radar_bias.tracking.chain import score_aircraft
    sim = small_sim(1)
    data = track_plots(sim.sites, sim.plots)
    s = score_aircraft(data)
    assert s["aircraft_purity"] >= 0.995 and s["labels_per_aircraft"] < 1.5, s
    truth = data.plots.truth_id
    lab = data.aircraft_id >= 0
    a, b = np.unique(truth[lab & (truth >= 0)])[:2]
    label_a = np.bincount(data.aircraft_id[lab & (truth == a)]).argmax()
    moved = lab & (truth == b)
    data.aircraft_id = np.where(moved, label_a, data.aircraft_id)
    worse = score_aircraft(data)
    n_a = int(np.sum(data.aircraft_id == label_a) - moved.sum())
    # the smaller of the two groups under the merged label is misgrouped
    assert worse["misgrouped_plots"] >= s["misgrouped_plots"] + min(int(moved.sum()), n_a) - 5


def test_candidate_pairs_are_every_close_pair_at_one_grid_time_sorted():
    """_candidate_pairs (KD-tree, chunked queries, one int64 key per pair) against all
    pairs by brute force: same grid index, within the pregate horizontally, different
    radars, not both with an address; each once as (lo < hi), sorted by lo then hi."""
    from radar_bias.tracking.crossradar import _candidate_pairs
    rng = np.random.default_rng(5)
    n_tracks, n = 40, 900
    radar = rng.integers(0, 4, n_tracks)
    address = np.where(rng.random(n_tracks) < 0.5, rng.integers(1, 1 << 24, n_tracks), 0).astype(np.uint32)
    s_track = rng.integers(0, n_tracks, n)
    s_k = rng.integers(100, 106, n).astype(np.int64)
    s_pos = np.column_stack([rng.uniform(0, 4000, n), rng.uniform(0, 4000, n), rng.uniform(0, 9000, n)])
    pregate = 600.0
    lo, hi = _candidate_pairs(s_pos, s_k, s_track, radar, address, pregate, chunk=97)
    i, j = np.triu_indices(n, 1)
    close = ((s_k[i] == s_k[j]) & (np.hypot(*(s_pos[i, :2] - s_pos[j, :2]).T) <= pregate)
             & (radar[s_track[i]] != radar[s_track[j]])
             & ((address[s_track[i]] == 0) | (address[s_track[j]] == 0)))
    assert close.sum() > 100
    np.testing.assert_array_equal(lo, i[close])
    np.testing.assert_array_equal(hi, j[close])
    assert lo.dtype == np.int64 and hi.dtype == np.int64


def test_long_computations_count_their_steps_for_the_watchdog(monkeypatch):
    """model.work: the association chain's chunks, the cross-radar map's blocks and
    merges, and the smoother's steps each tick, so that a node inside one long call (an
    ARTAS-size map ran for minutes in _candidate_pairs and the watchdog's stall rule
    restarted the working association, twice) shows progress on its heartbeat."""
    import sys
    from collections import Counter
    from radar_bias.model import work
    from radar_bias.tracking.chain import TrackingConfig
    from radar_bias.tracking.smoothing import smooth_tracks

    ticks = Counter()
    real = work.tick

    def counted(n=1):
        ticks[sys._getframe(1).f_code.co_filename.rsplit("/", 1)[-1]] += n
        real(n)

    monkeypatch.setattr(work, "tick", counted)
    sim = small_sim(1)
    before = work.done()
    data = track_plots(sim.sites, stripped(sim.plots))      # no addresses: every pair compared
    smooth_tracks(data, TrackingConfig())
    # one tick a chunk (0.8 of the shortest scan over the hour) at least
    shortest = min(s.scan_period_s for s in sim.sites)
    span = float(sim.plots.time_s.max() - sim.plots.time_s.min())
    assert ticks["association.py"] >= 0.9 * span / (0.8 * shortest), ticks
    assert ticks["crossradar.py"] >= 2 and ticks["smoothing.py"] >= 10, ticks
    assert work.done() - before == sum(ticks.values())
