"""Plot -> track association: quality on the simulator, crossing and manoeuvring
aircraft, bad input, incremental == one-shot, bounded memory."""
import numpy as np
import pytest

from _tracking_fixture import (chain_order, plots_from_paths, primary_site, small_sim, straight,
                               stripped, turning)
from radar_bias.tracking.chain import TrackingChain, TrackingConfig, score_association, track_plots
from radar_bias.model.types import PlotTable


@pytest.mark.parametrize("seed", [1, 2])
def test_purity_completeness_small_without_addresses(seed):
    sim = small_sim(seed)
    data = track_plots(sim.sites, stripped(sim.plots))
    s = score_association(data)
    # the targets
    assert s["purity"] >= 0.99, s
    assert s["completeness"] >= 0.98, s
    # clutter (random false plots of the primary radar) stays out of confirmed tracks
    assert s["clutter_in_tracks"] <= 0.02, s


def _tracks_of(data, label):
    tid = data.track_id[data.plots.truth_id == label]
    return tid


def test_crossing_aircraft_same_level_primary_radar():
    """Two aircraft crossing at 90 deg at the same height, seen by a primary radar only
    (no address, no altitude): each keeps one pure track through the crossing."""
    site = primary_site()
    rng = np.random.default_rng(11)
    # both pass the point (0, 80 km) at t = 300 s
    a = straight([-230.0 * 300, 80e3, 9000.0], [230.0, 0.0, 0.0])
    b = straight([0.0, 80e3 - 210.0 * 300, 9000.0], [0.0, 210.0, 0.0])
    plots = plots_from_paths(site, [a, b], 600.0, rng)
    data = track_plots([site], plots)
    s = score_association(data)
    # at the crossing itself both are inside each other's noise: one plot may go astray
    assert s["purity"] >= 0.99, s
    t = data.plots.time_s
    for label in (0, 1):
        own = data.plots.truth_id == label
        tid = data.track_id[own]
        main = np.bincount(tid[tid >= 0]).argmax()
        assert np.mean(tid == main) >= 0.97
        # no track swap: the same track before and after the crossing
        before = data.track_id[own & (t < 250)]
        after = data.track_id[own & (t > 350)]
        assert np.all(after == main) and np.mean(before == main) >= 0.9


def test_coasting_primary_track_does_not_carry_on_with_another_aircraft():
    """Issue 12's root cause: a primary track (no address) whose aircraft vanishes picks up,
    through the manoeuvre gate of its coast, another aircraft appearing 2 km from its
    prediction two scans later; the cross-radar association then fused both aircraft.
    The continuation gets a new track id, so no track holds both aircraft."""
    site = primary_site(scan=5.0)
    rng = np.random.default_rng(11)
    a = straight([-40e3, 60e3, 8000.0], [220.0, 0.0, 0.0])
    # B appears at t = 312 s, 2 km to the side of where A would be, flying 30 deg off
    p_b = a(np.array([312.0]))[0] + np.array([0.0, 2000.0, 0.0])
    v_b = 220.0 * np.array([np.cos(np.radians(30.0)), np.sin(np.radians(30.0)), 0.0])
    b = straight(p_b - 312.0 * v_b, v_b)
    plots = plots_from_paths(site, [a, b], 600.0, rng)
    t, label = plots.time_s, plots.truth_id
    plots = plots.select(((label == 0) & (t < 300.0)) | ((label == 1) & (t > 310.0)))

    def mixed_tracks(cfg):
        data = track_plots([site], plots, cfg)
        tid, lab = data.track_id, data.plots.truth_id
        return [k for k in np.unique(tid[tid >= 0]) if len(np.unique(lab[tid == k])) > 1], data

    mixed, data = mixed_tracks(TrackingConfig())
    assert mixed == []
    # both aircraft still tracked
    for lab in (0, 1):
        assert np.mean(data.track_id[data.plots.truth_id == lab] >= 0) >= 0.95
    # the same plots without the rule: one track carries both aircraft
    assert mixed_tracks(TrackingConfig(break_doubtful=False))[0] != []


def test_manoeuvring_aircraft_keeps_one_track():
    """A 180 deg turn at 3 deg/s (about 1.2 g at 230 m/s) without address: one track."""
    site = primary_site(scan=4.0)
    rng = np.random.default_rng(5)
    path = turning(np.array([-30e3, 60e3, 0.0]), 230.0, np.radians(90.0), np.radians(3.0), 200.0, 260.0, 8000.0)
    plots = plots_from_paths(site, [path], 500.0, rng)
    for model in ("adaptive", "cv"):
        data = track_plots([site], plots, TrackingConfig(model=model))
        tid = data.track_id
        assert np.all(tid >= 0) or np.mean(tid >= 0) >= 0.97
        assert len(np.unique(tid[tid >= 0])) == 1, model


def test_bad_plots_counted_and_skipped():
    sim = small_sim(1)
    plots = stripped(sim.plots)
    n = len(plots)
    r, az, t = plots.range_m.copy(), plots.azimuth_rad.copy(), plots.time_s.copy()
    r[10], r[20], az[30], az[40], t[50] = np.nan, -5.0, 7.0, np.nan, np.inf
    bad = plots.with_columns(range_m=r, azimuth_rad=az, time_s=t)
    data = track_plots(sim.sites, bad)
    rj = data.rejected
    assert rj["nonfinite_range"] == 1 and rj["negative_range"] == 1
    assert rj["azimuth_out_of_range"] == 1 and rj["nonfinite_azimuth"] == 1 and rj["nonfinite_time"] == 1
    assert len(data.plots) == n - 5
    assert np.all(np.isfinite(data.plots.range_m)) and np.all(data.plots.range_m >= 0)


def test_unknown_radar_index_rejected():
    sim = small_sim(1)
    p = stripped(sim.plots).select(np.arange(200))
    p = p.with_columns(radar=np.where(np.arange(200) < 3, 9, p.radar).astype(np.int16))
    data = track_plots(sim.sites, p)
    assert data.rejected["unknown_radar"] == 3 and len(data.plots) == 197


def test_incremental_batches_equal_one_shot():
    sim = small_sim(2)
    plots = stripped(sim.plots)
    one = track_plots(sim.sites, plots)
    chain = TrackingChain(sim.sites, TrackingConfig(window_s=1e5))
    # feed sector batches in the order they would arrive (by their last plot's time)
    slices = [s for i in range(len(sim.sites)) for s in sim.sector_slices(i)]
    slices.sort(key=lambda ab: plots.time_s[ab[1] - 1])
    for a, b in slices:
        chain.add(plots.select(np.arange(a, b)))
    inc = chain.result()
    assert len(inc.plots) == len(one.plots)
    np.testing.assert_array_equal(inc.plots.time_s, one.plots.time_s)
    np.testing.assert_array_equal(inc.track_id, one.track_id)
    np.testing.assert_array_equal(inc.aircraft_id, one.aircraft_id)


def _feed(sites, plots, sizes):
    """The plots (time order) through a fresh chain in consecutive slices of ``sizes``
    (cycled); returns the result and the chain's duplicate-address count."""
    chain = TrackingChain(sites, TrackingConfig(window_s=1e5))
    a, k = 0, 0
    while a < len(plots):
        b = a + int(sizes[k % len(sizes)])
        chain.add(plots.select(np.arange(a, min(b, len(plots)))))
        a, k = b, k + 1
    return chain.result(), chain.rejected.get("duplicate_address", 0)


def test_chunks_taken_one_by_one_or_many_at_once_give_the_same_tracks():
    """A chain that is behind takes every complete chunk pending in one call (the node's
    large batches), one that keeps up a chunk or less per call; the plots alone decide the
    chunks, so both give the same tracks and aircraft. The per-plot work that does not
    depend on the tracks (one-point initiation, gate radius term, repeated addresses
    within a chunk) is computed once per call for all its chunks: the test holds it to the
    per-chunk answer. Filtered positions agree to rounding (1e-6 m: numpy's single-element
    loops round a last bit differently from its vector loops)."""
    sim = small_sim(1)
    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    # repeated addresses: a plot's copy 0.1 s later (the same chunk, mostly) and its
    # address on a plot a chunk later (not a repeat there)
    rng = np.random.default_rng(3)
    has = np.flatnonzero(plots.target_address != 0)
    copies = rng.choice(has, 40, replace=False)
    extra = plots.select(copies)
    extra = extra.with_columns(time_s=extra.time_s + 0.1, range_m=extra.range_m + 500.0)
    plots = PlotTable.concat([plots, extra])
    plots = plots.select(np.argsort(plots.time_s, kind="stable"))
    chunk_s = min(s.scan_period_s for s in sim.sites) / TrackingConfig().chunks_per_scan
    chunk = np.floor(plots.time_s / chunk_s)
    # the rule, per chunk: a plot whose address an earlier plot of its chunk has
    expect_dup = 0
    for c in np.unique(chunk):
        a = plots.target_address[chunk == c]
        a = a[a != 0].astype(np.int64) + (plots.radar[chunk == c][a != 0].astype(np.int64) << 32)
        expect_dup += len(a) - len(np.unique(a))
    assert expect_dup > 0
    runs = {"one call": [len(plots)], "small": [3, 7, 1, 12], "random": rng.integers(1, 900, 50)}
    got = {k: _feed(sim.sites, plots, v) for k, v in runs.items()}
    ref, ref_dup = got.pop("one call")
    assert ref_dup == expect_dup
    for name, (data, dup) in got.items():
        assert dup == ref_dup, name
        np.testing.assert_array_equal(data.plots.time_s, ref.plots.time_s, err_msg=name)
        np.testing.assert_array_equal(data.track_id, ref.track_id, err_msg=name)
        np.testing.assert_array_equal(data.aircraft_id, ref.aircraft_id, err_msg=name)
        np.testing.assert_allclose(data.filtered_enu, ref.filtered_enu, rtol=0, atol=1e-6, err_msg=name)


def test_memory_bounded_by_window():
    sim = small_sim(1)
    plots = stripped(sim.plots)
    window = 120.0
    chain = TrackingChain(sim.sites, TrackingConfig(window_s=window, max_latency_s=10.0))
    order = np.argsort(plots.time_s, kind="stable")
    held = []
    for idx in np.array_split(order, 60):
        chain.add(plots.select(idx))
        held.append(chain.memory_plots())
    # plots per second of the whole scenario, times (window + latency + one chunk) with margin
    rate = len(plots) / (plots.time_s.max() - plots.time_s.min())
    batch_s = (plots.time_s.max() - plots.time_s.min()) / 60
    bound = 1.5 * rate * (window + 10.0 + batch_s + 4.0)
    assert max(held) <= bound, (max(held), bound)
    assert max(held[30:]) <= 1.2 * max(held[10:30]) + 50   # does not grow with run time
    res = chain.result()
    assert res.plots.time_s.min() >= res.plots.time_s.max() - window - 1e-9


def test_config_validate_rejects_with_reason():
    with pytest.raises(ValueError, match="model"):
        TrackingConfig(model="kalman").validate()
    with pytest.raises(ValueError, match="confirm_m"):
        TrackingConfig(confirm_m=5, confirm_n=4).validate()
    with pytest.raises(ValueError, match="window_s"):
        TrackingConfig(window_s=-1).validate()
    TrackingConfig().validate()
