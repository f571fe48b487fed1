"""Core of the live pipeline without DDS: message-level intake checks, the streaming chain,
windowed smoothing, the estimator window and the stable estimate state (tracking/intake.py,
tracking/stream.py, tracking/window.py, estimators/live/window.py, io/estimate_state.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from radar_bias.tracking.chain import TrackingConfig, track_plots
from radar_bias.tracking.intake import PlotIntake
from radar_bias.model.types import PlotTable, RadarBias
from radar_bias.tracking.smoothing import smooth_tracks
from radar_bias.io.estimate_state import EstimateState, describe_change
from radar_bias.tracking.stream import StickyLabels, StreamingChain, aircraft_labels
from radar_bias.estimators.live.window import EstimateWindow
from radar_bias.tracking.window import SmoothingWindow, cov_to_upper, upper_to_cov

from _tracking_fixture import small_sim


def _columns(n, t0=1000.0, seed=0):
    rng = np.random.default_rng(seed)
    return {"time_s": t0 + np.sort(rng.uniform(0, 1, n)), "range_m": rng.uniform(1e3, 2e5, n),
            "azimuth_rad": rng.uniform(0, 2 * np.pi, n), "altitude_m": np.full(n, 5000.0),
            "target_address": np.zeros(n, np.uint32), "track_number": np.zeros(n, np.uint32)}


@pytest.fixture(scope="module")
def sim():
    return small_sim(3)


def test_intake_rejects_by_reason_and_keeps_good_plots(sim):
    intake = PlotIntake(sim.sites)
    a = sim.sites[0].radar_id
    good = intake.table(a, intake.accept(a, _columns(10)))
    assert len(good) == 10 and np.all(good.radar == 0)
    # the same batch again: duplicate, nothing kept
    assert intake.accept(a, _columns(10)) is None
    assert intake.counts["duplicate_batch"] == 10 and intake.last_rejected == {"duplicate_batch": 10}
    # unequal lengths: whole batch, counted by the longest array
    bad = _columns(7, t0=1002.0, seed=1)
    bad["range_m"] = bad["range_m"][:5]
    assert intake.accept(a, bad) is None and intake.counts["unequal_lengths"] == 7
    # unknown radar
    assert intake.accept("NOPE", _columns(4, t0=1003.0, seed=2)) is None
    assert intake.counts["unknown_radar"] == 4
    # a batch straddling the newest accepted time: only its older plots go
    mixed = _columns(6, t0=1000.5, seed=3)      # times in [1000.5, 1001.5), newest so far < 1001
    newest = intake.newest[0]
    n_old = int(np.sum(mixed["time_s"] < newest))
    kept = intake.table(a, intake.accept(a, mixed))
    assert n_old > 0 and len(kept) == 6 - n_old
    assert intake.counts["time_backwards"] == n_old
    assert np.all(kept.time_s >= newest)
    # an unsorted batch is sorted, not rejected
    cols = _columns(5, t0=1010.0, seed=4)
    cols = {k: v[::-1].copy() for k, v in cols.items()}
    kept = intake.table(a, intake.accept(a, cols))
    assert len(kept) == 5 and np.all(np.diff(kept.time_s) >= 0) and intake.unsorted_batches == 1


def test_reorder_buffer_releases_up_to_the_slowest_live_radar():
    from radar_bias.tracking.intake import ReorderBuffer
    buf = ReorderBuffer(2, hold_s=5.0)
    buf.push(0, _columns(4, t0=100.0, seed=0), now=0.0)
    buf.push(0, _columns(4, t0=110.0, seed=1), now=0.0)
    buf.push(1, _columns(4, t0=101.0, seed=2), now=0.0)
    out = buf.pop(now=1.0)
    w = buf.newest[1]                       # radar 1 is the slowest
    assert np.all(out.time_s <= w) and len(out) + buf.pending == 12 and buf.pending > 0
    # radar 1 announced as late in delivery: everything waits, whatever the clock says
    assert len(buf.pop(now=100.0, delayed=[False, True])) == 0
    # radar 1 quiet for longer than hold_s and not late: radar 0 goes on
    rest = buf.pop(now=100.0)
    assert len(rest) == 4 and buf.pending == 0 and np.all(rest.radar == 0)


def _sector_batches(plots, n_radars):
    """(newest time, radar, columns) of 1-s sector batches per radar, in time order."""
    key = np.floor(plots.time_s - plots.time_s[0]).astype(np.int64) * n_radars + plots.radar
    out = []
    for k in np.unique(key):
        p = plots.select(np.flatnonzero(key == k))
        out.append((float(p.time_s[-1]), int(p.radar[0]),
                    {c: getattr(p, c) for c in ("time_s", "range_m", "azimuth_rad", "altitude_m",
                                                "target_address", "track_number")}))
    return out


def test_reorder_buffer_looks_for_waiting_batches_before_calling_a_radar_silent(sim):
    """The node's path (intake -> ReorderBuffer -> StreamingChain) with the wall clock
    injected: radar 0's backlog is taken in one long callback (50 ms of chain work a
    batch) while the other radars' batches wait unread in their readers. After
    ``hold_s`` of that the clock alone calls them silent and the chain passes them (their
    batches then come out_of_order); ``look`` (the node takes the reader by hand) finds
    them waiting: no plot lost, the offline tracks."""
    from radar_bias.tracking.intake import ReorderBuffer

    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    batches = [b for b in _sector_batches(plots, len(sim.sites)) if b[0] <= plots.time_s[0] + 600.0]
    t0 = plots.time_s[0]
    ids = [s.radar_id for s in sim.sites]

    def run(with_look):
        chain = StreamingChain(sim.sites, TrackingConfig())
        intake = PlotIntake(sim.sites)
        buf = ReorderBuffer(len(ids), hold_s=5.0)
        readers = {i: [] for i in range(len(ids))}     # batches waiting, per radar
        clock = [0.0]

        def take(i, cols):
            cols = intake.accept(ids[i], cols, now=clock[0])
            buf.push(i, cols, clock[0], top=intake.last_top)

        def look(i):
            while readers[i]:
                take(i, readers[i].pop(0))

        def step():
            chain.add(buf.pop(clock[0], look=look if with_look else None))

        backlog = []
        for t, i, cols in batches:
            if i == 0 and t > t0 + 200.0:
                backlog.append(cols)          # radar 0: in its reader, no event
            elif t > t0 + 300.0:
                readers[i].append(cols)       # the others: waiting while the backlog is taken
            else:
                clock[0] += 0.001
                take(i, cols)
                step()
        for cols in backlog:                  # one long callback
            clock[0] += 0.05
            take(0, cols)
            step()
        for i in readers:                     # the executor takes the rest
            look(i)
        chain.add(buf.pop(clock[0], flush=True))
        chain.flush()
        return chain

    old = run(with_look=False)
    assert old.rejected.get("out_of_order", 0) > 0        # the mechanism of the loss
    chain = run(with_look=True)
    assert chain.rejected.get("out_of_order", 0) == 0, chain.rejected
    sent = PlotTable.concat([PlotTable.from_arrays(radar=i, **cols) for _, i, cols in batches])
    ref = track_plots(sim.sites, sent.select(np.argsort(sent.time_s, kind="stable")))
    got = chain.result()
    np.testing.assert_array_equal(got.plots.time_s, ref.plots.time_s)
    np.testing.assert_array_equal(got.track_id, ref.track_id)
    np.testing.assert_array_equal(got.aircraft_id, ref.aircraft_id)


def test_reorder_buffer_late_radar_holds_within_late_hold_s():
    """A radar late in delivery (``delayed``) holds the others whatever ``hold_s`` says, but
    at most ``late_hold_s`` without a batch; ``late_expired`` names it once, when the limit
    is hit; a batch from it starts the limit again."""
    from radar_bias.tracking.intake import ReorderBuffer
    buf = ReorderBuffer(2, hold_s=5.0, late_hold_s=60.0)
    buf.push(0, _columns(4, t0=100.0, seed=0), now=0.0)
    buf.push(1, _columns(4, t0=90.0, seed=1), now=0.0)
    buf.push(0, _columns(4, t0=200.0, seed=2), now=1.0)
    late = [False, True]
    first = buf.pop(now=10.0, delayed=late)
    assert len(first) == 4 and np.all(first.radar == 1) and buf.late_expired == []
    assert len(buf.pop(now=50.0, delayed=late)) == 0 and buf.late_expired == []
    rest = buf.pop(now=70.1, delayed=late)         # 60 s after it was first seen late
    assert len(rest) == 8 and buf.late_expired == [1]
    buf.push(0, _columns(4, t0=300.0, seed=3), now=71.0)
    assert len(buf.pop(now=72.0, delayed=late)) == 4 and buf.late_expired == []     # said once
    # radar 1 sends again: it holds again, and a new wait is timed from its batch
    buf.push(1, _columns(4, t0=250.0, seed=4), now=80.0)
    buf.push(0, _columns(4, t0=400.0, seed=5), now=80.0)
    assert np.all(buf.pop(now=100.0, delayed=late).time_s <= buf.newest[1])
    assert buf.pending == 4 and len(buf.pop(now=139.0, delayed=late)) == 0
    assert len(buf.pop(now=140.1, delayed=late)) == 4 and buf.late_expired == [1]


def test_intake_silent_radar_by_data_time(sim):
    intake = PlotIntake(sim.sites, silence_scans=3.0)
    ids = [s.radar_id for s in sim.sites]
    scan0 = sim.sites[0].scan_period_s
    for k, rid in enumerate(ids):
        intake.accept(rid, _columns(3, t0=1000.0, seed=k))
    assert intake.silent_radars() == []
    # everyone but radar 0 moves on by more than 3 of radar 0's scans
    for k, rid in enumerate(ids[1:]):
        intake.accept(rid, _columns(3, t0=1000.0 + 3.5 * scan0, seed=10 + k))
    assert intake.silent_radars() == [ids[0]]
    intake.accept(ids[0], _columns(3, t0=1000.0 + 3.6 * scan0, seed=20))
    assert intake.silent_radars() == []
    # the gap is recorded on return, in the radar's own data time
    assert len(intake.gaps) == 1 and intake.gaps[0][0] == ids[0]
    assert 3.0 * scan0 < intake.gaps[0][2] - intake.gaps[0][1] < 3.6 * scan0


def test_streaming_chain_in_sector_batches_equals_one_shot(sim):
    """Batches of any size through the node's chain give the offline chain's tracks and
    aircraft (the live estimate then equals ``radar-bias estimate``)."""
    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    cfg = TrackingConfig()
    ref = track_plots(sim.sites, plots, cfg)
    chain = StreamingChain(sim.sites, cfg)
    rng = np.random.default_rng(0)
    taken = []
    a = 0
    while a < len(plots):
        b = a + int(rng.integers(1, 400))
        chain.add(plots.select(slice(a, b)))
        taken.append(chain.take_new())
        a = b
    chain.flush()
    taken.append(chain.take_new())
    got_plots = PlotTable.concat([t[0] for t in taken])
    got_tid = np.concatenate([t[1] for t in taken])
    # every plot comes out exactly once
    assert len(got_plots) == len(plots)
    tracks, labels = chain.aircraft_map()
    conf = ref.track_id >= 0
    # same confirmed tracks, same partition into aircraft
    assert set(tracks) == set(np.unique(ref.track_id[conf]))
    ref_tracks, ref_labels = aircraft_labels(ref.track_id[conf], ref.aircraft_id[conf])
    np.testing.assert_array_equal(tracks, ref_tracks)
    np.testing.assert_array_equal(labels, ref_labels)
    order = np.lexsort((got_plots.time_s, got_plots.radar))
    np.testing.assert_array_equal(got_plots.time_s[order], ref.plots.time_s)
    np.testing.assert_array_equal(np.where(np.isin(got_tid[order], tracks), got_tid[order], -1),
                                  ref.track_id)


def _partition(tracks, labels):
    return {frozenset(tracks[labels == lab].tolist()) for lab in np.unique(labels)}


def test_windowed_maps_while_streaming_give_the_offline_grouping(sim):
    """Maps re-associating only recent tracks (the live node's cross_radar_window_s), taken
    every 60 s of data, end in the same aircraft grouping as the whole-data association,
    and a track's label never changes while it stays with the same aircraft."""
    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    cfg = TrackingConfig()
    ref = track_plots(sim.sites, plots, cfg)
    conf = ref.track_id >= 0
    ref_tracks, ref_labels = aircraft_labels(ref.track_id[conf], ref.aircraft_id[conf])
    chain = StreamingChain(sim.sites, cfg)
    t = plots.time_s
    history = []
    for a in np.arange(t[0], t[-1] + 60.0, 60.0):
        chain.add(plots.select((t >= a) & (t < a + 60.0)))
        history.append(dict(zip(*map(np.ndarray.tolist, chain.aircraft_map(window_s=120.0)))))
    chain.flush()
    tracks, labels = chain.aircraft_map(window_s=120.0)
    assert len(history) > 10
    np.testing.assert_array_equal(tracks, ref_tracks)
    assert _partition(tracks, labels) == _partition(ref_tracks, ref_labels)
    final = dict(zip(tracks.tolist(), labels.tolist()))
    ref_group = dict(zip(ref_tracks.tolist(), ref_labels.tolist()))
    for m in history:        # a label, once given, only changes by a merge of true partners
        for tr, lab in m.items():
            members = [k for k, v in m.items() if v == lab]
            assert all(ref_group[k] == ref_group[tr] for k in members) or final[tr] != lab


def test_sticky_labels_merge_split_and_keep():
    lab = StickyLabels()
    fresh = iter(range(1000, 2000)).__next__
    lab.regroup([1, 2, 3], [0, 0, 1], fresh)            # {1, 2} {3}
    np.testing.assert_array_equal(lab.labels, [1, 1, 3])
    lab.regroup([2, 3, 4], [5, 5, 6], fresh)            # 1 left the window; 2 and 3 meet
    np.testing.assert_array_equal(lab.tracks, [1, 2, 3, 4])
    np.testing.assert_array_equal(lab.labels, [1, 1, 1, 4])   # merged under the older label, 1 too
    lab.regroup([2, 3], [0, 1], fresh)                  # 3 splits off: 2 (the smaller) keeps 1
    np.testing.assert_array_equal(lab.labels, [1, 1, 3, 4])     # 3 starts anew under its own id
    lab.forget([2, 3])
    np.testing.assert_array_equal(lab.tracks, [2, 3])
    # a split-off group whose smallest id is still a label elsewhere gets a fresh one
    lab = StickyLabels()
    lab.regroup([7, 8], [0, 0], fresh)
    lab.regroup([7, 9, 10], [0, 0, 0], fresh)           # 8 out of the window, still with 7
    lab.regroup([7, 9, 10], [0, 1, 1], fresh)           # {9, 10} holds most of label 7: keeps it
    np.testing.assert_array_equal(lab.tracks, [7, 8, 9, 10])
    np.testing.assert_array_equal(lab.labels, [1000, 7, 7, 7])


def test_aircraft_labels_are_min_track_id():
    tracks, labels = aircraft_labels([5, 5, 9, 2, 9, 7], [1, 1, 0, 1, 0, 3])
    np.testing.assert_array_equal(tracks, [2, 5, 7, 9])
    np.testing.assert_array_equal(labels, [2, 2, 7, 9])


def test_smoothing_window_publishes_every_row_once_and_matches_full_smoother(sim):
    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    cfg = TrackingConfig()
    ref = track_plots(sim.sites, plots, cfg)
    full = smooth_tracks(ref, cfg)
    tracks, labels = aircraft_labels(ref.track_id[ref.track_id >= 0], ref.aircraft_id[ref.track_id >= 0])
    window_s, lag_s = 180.0, 30.0          # the tracker node's defaults
    win = SmoothingWindow(sim.sites, ref.frame, cfg, window_s=window_s, lag_s=lag_s, end_s=60.0)
    win.set_aircraft(tracks, labels)
    order = np.argsort(ref.plots.time_s, kind="stable")
    out = []
    step = 20.0
    t0 = ref.plots.time_s[order[0]]
    edges = np.searchsorted(ref.plots.time_s[order], t0 + step * np.arange(1, 1000))
    a = 0
    for b in np.unique(np.r_[edges, len(order)]):
        rows = order[a:b]
        win.add(ref.plots.select(rows), np.where(ref.track_id[rows] >= 0, ref.track_id[rows], 10**9))
        out.append(win.step())
        a = b
    out.append(win.step(final=True))
    got_t = np.concatenate([o["time_s"] for o in out])
    got_tid = np.concatenate([o["track_id"] for o in out])
    got_enu = np.column_stack([np.concatenate([o[k] for o in out]) for k in ("east_m", "north_m", "up_m")])
    # exactly the confirmed rows, each once
    assert len(got_t) == len(full)
    key_got = np.lexsort((got_t, got_tid))
    key_ref = np.lexsort((full.time_s, full.track_id))
    np.testing.assert_array_equal(got_tid[key_got], full.track_id[key_ref])
    np.testing.assert_array_equal(got_t[key_got], full.time_s[key_ref])
    # windowed (lagged) smoothing vs the full fixed-interval smoother: the difference must be
    # small against the smoother's own position sigma (rows far from the ends of their window)
    diff = np.linalg.norm(got_enu[key_got] - full.enu[key_ref], axis=1)
    sigma = np.sqrt(np.trace(full.cov[key_ref], axis1=1, axis2=2))
    print("lagged vs full smoother, diff/sigma median, p95:", np.median(diff / sigma), np.quantile(diff / sigma, 0.95))
    assert np.median(diff / sigma) < 0.2
    assert np.quantile(diff / sigma, 0.95) < 0.6
    assert win.held_rows() == 0


def test_smoothing_window_segments_a_long_step(sim):
    """A step over much more than segment_s of data (a fast replay) smooths each track in
    segments, all in one batch: every confirmed row still comes out exactly once, and as
    close to the full fixed-interval smoother as steps of segment_s would be."""
    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    cfg = TrackingConfig()
    ref = track_plots(sim.sites, plots, cfg)
    full = smooth_tracks(ref, cfg)
    conf = ref.track_id >= 0
    tracks, labels = aircraft_labels(ref.track_id[conf], ref.aircraft_id[conf])
    order = np.argsort(ref.plots.time_s, kind="stable")
    assert np.ptp(ref.plots.time_s) > 10 * 60.0            # several segments per long track
    win = SmoothingWindow(sim.sites, ref.frame, cfg, window_s=180.0, lag_s=30.0, end_s=60.0,
                          segment_s=60.0)
    win.set_aircraft(tracks, labels)
    half = order[: len(order) // 2]
    win.add(ref.plots.select(half), np.where(conf[half], ref.track_id[half], 10**9))
    out = [win.step()]
    rest = order[len(order) // 2:]
    win.add(ref.plots.select(rest), np.where(conf[rest], ref.track_id[rest], 10**9))
    out += [win.step(), win.step(final=True)]
    got_t = np.concatenate([o["time_s"] for o in out])
    got_tid = np.concatenate([o["track_id"] for o in out])
    got_enu = np.column_stack([np.concatenate([o[k] for o in out]) for k in ("east_m", "north_m", "up_m")])
    assert len(got_t) == len(full) and win.held_rows() == 0
    key_got = np.lexsort((got_t, got_tid))
    key_ref = np.lexsort((full.time_s, full.track_id))
    np.testing.assert_array_equal(got_tid[key_got], full.track_id[key_ref])
    np.testing.assert_array_equal(got_t[key_got], full.time_s[key_ref])
    diff = np.linalg.norm(got_enu[key_got] - full.enu[key_ref], axis=1)
    sigma = np.sqrt(np.trace(full.cov[key_ref], axis1=1, axis2=2))
    assert np.median(diff / sigma) < 0.2
    assert np.quantile(diff / sigma, 0.95) < 0.6


def test_covariance_packing_round_trip():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(5, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2)
    np.testing.assert_array_equal(upper_to_cov(cov_to_upper(cov)), cov)


def test_estimate_window_relabels_and_slides(sim):
    win = EstimateWindow(sim.sites, None, window_s=100.0)
    ids = [s.radar_id for s in sim.sites]
    n = 6
    cols = {c: np.zeros(n) for c in ("range_m", "azimuth_rad", "altitude_m", "east_m", "north_m", "up_m",
                                     "east_mps", "north_mps", "up_mps", "smoothed_range_m",
                                     "smoothed_azimuth_rad", "smoothed_altitude_m")}
    cols.update(time_s=np.array([0.0, 1, 2, 150, 151, 152]), track_id=np.array([1, 1, 2, 3, 3, 4]),
                aircraft_id=np.array([-1, -1, 2, 3, 3, 4]), target_address=np.zeros(n, np.uint32),
                track_number=np.zeros(n, np.uint32), position_covariance=np.zeros(6 * n))
    # radar index 5 is out of the message's list: counted, not kept
    assert win.add(ids, np.array([0, 1, 5, 0, 1, 2]), cols) == 5
    assert win.unknown_radar_rows == 1
    win.aircraft.update([3, 4], [3, 3])   # tracks 3 and 4: one aircraft
    inp = win.estimator_input()
    assert len(inp.plots) == 3            # rows older than newest - 100 s left
    assert len(np.unique(inp.aircraft_id)) == 1 and inp.aircraft_id[0] >= 0


def test_estimate_state_keeps_last_valid_and_round_trips(tmp_path):
    st = EstimateState(["A", "B"])
    good_a = RadarBias("A", range_offset_m=10.0, valid=True)
    assert [c[0] for c in st.merge("least-squares", [good_a, RadarBias("B", valid=False)])] == ["A"]
    # an invalid new estimate of A does not replace the valid one
    st.merge("geometric", [RadarBias("A", range_offset_m=99.0, valid=False)])
    pub = {b.radar_id: b for b in st.published()}
    assert pub["A"].valid and pub["A"].range_offset_m == 10.0 and not pub["B"].valid
    changes = st.merge("geometric", [RadarBias("A", range_offset_m=12.0, valid=True)])
    assert "10 -> 12" in describe_change(*changes[0])
    path = tmp_path / "state.json"
    st.save(str(path))
    restored = EstimateState(["A", "B"])
    assert restored.load(str(path)) is None
    assert restored.current["A"].range_offset_m == 12.0 and restored.method == "geometric"
    assert "B" not in restored.current
    # a damaged file is reported, not raised, and restores nothing
    path.write_text("{not json")
    again = EstimateState()
    assert "unreadable" in again.load(str(path)) and again.current == {}
    assert "no state file" in again.load(str(tmp_path / "missing.json"))
    json.dumps(restored.published()[0].to_dict())


@pytest.mark.parametrize("n", [0, 1, 5])
@pytest.mark.parametrize("radar_id", ["A", "AB", "ABC", "ABCDE"])
def test_cdr_view_reads_and_rewrites_plot_batches(n, radar_id):
    """Views into serialized PlotBatch bytes equal the fields (odd string lengths and empty
    arrays exercise the CDR alignment); a rewritten column deserializes as written."""
    from radar_bias.io.bag import PLOT_BATCH, deserialize, plot_batch_msg, serialize
    from radar_bias.io.cdr import PlotBatchView
    cols = _columns(n, seed=n)
    cols["track_number"] = np.arange(n, dtype=np.uint32)
    raw = serialize(plot_batch_msg(radar_id, **cols), PLOT_BATCH)
    view = PlotBatchView(raw)
    assert view.radar_id == radar_id and view.frame_id == radar_id and view.equal_lengths()
    for k, v in view.columns().items():
        np.testing.assert_array_equal(v, cols[k])
    new_range = cols["range_m"] * 0.5 - 3.0
    back = deserialize(view.with_columns(range_m=new_range), PLOT_BATCH)
    np.testing.assert_array_equal(back.range_m, new_range)
    np.testing.assert_array_equal(back.azimuth_rad, cols["azimuth_rad"])
    assert back.radar_id == radar_id
    with pytest.raises(ValueError):
        PlotBatchView(raw[: len(raw) // 2 + 2]) if n else PlotBatchView(raw[:10])


def test_smoothing_window_keeps_rows_until_a_late_map(sim):
    """A fast replay can deliver far more than a window of plots before the first
    cross-radar map: nothing may be dropped while it waits."""
    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    cfg = TrackingConfig()
    ref = track_plots(sim.sites, plots, cfg)
    conf = ref.track_id >= 0
    win = SmoothingWindow(sim.sites, ref.frame, cfg, window_s=60.0, lag_s=30.0, end_s=60.0)
    order = np.argsort(ref.plots.time_s, kind="stable")
    for rows in np.array_split(order, 30):           # 30 s of data per step, no map yet
        win.add(ref.plots.select(rows), np.where(conf[rows], ref.track_id[rows], 10**9))
        assert len(win.step()["time_s"]) == 0
    assert win.held_rows() == len(order)
    tracks, labels = aircraft_labels(ref.track_id[conf], ref.aircraft_id[conf])
    win.set_aircraft(tracks, labels, map_time_s=float(ref.plots.time_s.max()))
    got = len(win.step()["time_s"]) + len(win.step(final=True)["time_s"])
    assert got == int(conf.sum()) and win.held_rows() == 0


def test_window_data_with_the_cross_radar_columns_only_gives_the_same_aircraft(sim):
    """``window_data(columns=CROSS_RADAR_COLUMNS)`` (what ``aircraft_map`` passes: the other
    plot columns are zero placeholders taking no memory) copies those columns, the track
    ids and filtered positions exactly as the full copy does, and the association gives the
    same aircraft: it reads no other column."""
    from radar_bias.tracking.stream import CROSS_RADAR_COLUMNS
    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    chain = StreamingChain(sim.sites, TrackingConfig())
    t = plots.time_s
    for a in np.arange(t[0], t[-1] + 30.0, 30.0):          # many pieces, as live
        chain.add(plots.select((t >= a) & (t < a + 30.0)))
    chain.flush()
    since = chain._newest - 900.0
    for s in (-np.inf, since):
        full = chain.window_data(s)
        lean = chain.window_data(s, columns=CROSS_RADAR_COLUMNS)
        assert len(full) > 1000
        for c in CROSS_RADAR_COLUMNS:
            np.testing.assert_array_equal(getattr(lean.plots, c), getattr(full.plots, c))
        assert not lean.plots.range_m.any() and lean.plots.range_m.strides == (0,)
        np.testing.assert_array_equal(lean.track_id, full.track_id)
        np.testing.assert_array_equal(lean.filtered_enu, full.filtered_enu)
        np.testing.assert_array_equal(lean.aircraft_id, full.aircraft_id)
