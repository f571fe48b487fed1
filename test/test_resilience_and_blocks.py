"""Without DDS: the estimator's block windows (estimators/live/blocks.py), the chaos run's
judgement (evaluation/resilience.py), the simulator's bias steps and the tracker's handling
of a restarted association's plots (tracking/dedup.py)."""
from __future__ import annotations

import copy
import math

import numpy as np

from radar_bias.evaluation import resilience as rs


def test_output_gaps_are_judged_against_the_input():
    # input every 0.1 s, with its own 3 s pause (input stopped) at t = 5
    t_in = np.r_[np.arange(0, 5, 0.1), np.arange(8, 12, 0.1)]
    # output follows, but the corrector is down from 10 to 11.5 while input waits
    t_out = [t + 0.01 for t in t_in if not (10.05 <= t < 11.55)]
    streams = {"in": [(t, "A", (int(round(t * 10)), 0), 5) for t in t_in],
               "out": [(t, "A", (int(round((t - 0.01) * 10)), 0), 5) for t in t_out]}
    g = rs.output_gaps(streams)
    assert abs(g["longest_gap_s"] - 3.1) < 1e-6                 # the input's own pause
    assert abs(g["longest_gap_with_input_waiting_s"] - 1.5) < 0.11
    faults = [{"time_s": 10.02, "node": "corrector", "signal": "SIGKILL"}]
    r, = rs.corrector_restarts(faults, t_out)
    assert abs(r["restart_s"] - 1.59) < 0.02
    down = int(np.sum((t_in >= 10.05) & (t_in < 11.55)))
    c = rs.completeness(streams, faults)
    assert c["missing_batches"] == down and c["missing_while_corrector_down"] == down
    assert c["missing_while_corrector_live"] == 0
    c = rs.completeness(streams, [])                           # no fault explains them
    assert c["missing_while_corrector_live"] == down


def test_a_killed_correctors_last_message_is_not_its_restart():
    # the killed process's last batch (input of t = 10.0) is recorded 0.5 ms after the kill
    # (the CI failure: a "restart" of 1e-4 s against a 1.9 s pause); the new process is seen
    # at 10.9 s and corrects again from the input of 11.6 s on
    t_in = np.arange(0, 12, 0.1)
    pairs = [(t + (0.0205 if abs(t - 10.0) < 1e-9 else 0.01), t) for t in t_in if not (10.05 <= t < 11.55)]
    streams = {"in": [(t, "A", (int(round(t * 10)), 0), 5) for t in t_in],
               "out": [(to, "A", (int(round(ti * 10)), 0), 5) for to, ti in pairs]}
    t_out = [to for to, _ in pairs]
    fault = {"time_s": 10.02, "node": "corrector", "signal": "SIGTERM", "pid": 7}
    down = int(np.sum((t_in >= 10.05) & (t_in < 11.55)))
    r, = rs.corrector_restarts([fault], t_out)
    assert r["restart_s"] < 0.001                               # the old judgement
    assert rs.completeness(streams, [fault])["missing_while_corrector_live"] == down
    respawned = dict(fault, respawn_s=10.9)
    r, = rs.corrector_restarts([respawned], t_out)
    assert abs(r["restart_s"] - 1.59) < 0.02 and r["respawn_s"] == 10.9
    c = rs.completeness(streams, [respawned])
    assert c["missing_while_corrector_down"] == down and c["missing_while_corrector_live"] == 0


def test_estimate_differences_in_reference_sigmas():
    from radar_bias.model.types import RadarBias
    a = RadarBias("A", 10.0, 1e-4, 0.001, 0.1, covariance=np.diag([4.0, 1e-12, 1e-8, 1e-4]))
    b = RadarBias("A", 11.0, 1e-4, 0.001, 0.1, covariance=np.diag([4.0, 1e-12, 1e-8, 1e-4]))
    d = rs.estimate_differences([a], [b])
    assert d["sigmas"]["A"]["range_offset_m"] == 0.5 and d["largest_abs_sigma"] == 0.5


def _rows(t, radar=0, track=1):
    n = len(t)
    cols = {c: np.zeros(n) for c in ("range_m", "azimuth_rad", "altitude_m", "east_m", "north_m", "up_m",
                                     "east_mps", "north_mps", "up_mps", "smoothed_range_m",
                                     "smoothed_azimuth_rad", "smoothed_altitude_m")}
    cols.update(time_s=np.asarray(t, float), target_address=np.zeros(n, np.uint32),
                track_number=np.zeros(n, np.uint32), track_id=np.full(n, track, np.int64),
                aircraft_id=np.full(n, track, np.int64), position_covariance=np.ones(6 * n))
    return ["A", "B"], np.full(n, radar), cols


def test_block_windows_grid_and_change():
    from radar_bias.estimators.live.blocks import BlockWindows
    from radar_bias.model.geodesy import LocalFrame
    from radar_bias.model.types import RadarSite
    sites = [RadarSite("A", 47.0, 2.0, 0.0, 50.0, 1e-3, 4.0), RadarSite("B", 47.5, 2.5, 0.0, 50.0, 1e-3, 4.0)]
    frame = LocalFrame(math.radians(47.2), math.radians(2.2), 0.0)
    bw = BlockWindows(sites, frame, block_s=100.0, settle_s=20.0, post_window_s=1000.0)
    bw.add(*_rows(np.arange(1050.0, 1200.0, 1.0)))
    # grid from floor(1050 / 100) * 100 = 1000: [1000, 1100) is due once data reach 1120
    assert bw.due() == [(1000.0, 1100.0)] and bw.due() == []
    bw.add(*_rows(np.arange(1200.0, 1215.0, 1.0)))
    assert bw.due() == [] and bw.due(final=True) == [(1100.0, 1200.0), (1200.0, 1300.0)]
    sel = bw.block_input(1100.0, 1200.0)
    assert len(sel.plots) == 100 and sel.plots.time_s.min() >= 1100.0
    n = bw.start_after_change("A", 1150.0)
    assert n == 65 and len(bw.after["A"][1]) == 65
    bw.add(*_rows(np.arange(1215.0, 1230.0, 1.0), radar=1, track=2))
    assert len(bw.after_change_input("A").plots) == 80


def test_simulated_bias_step():
    from radar_bias.sim.scenario import load_scenario
    from radar_bias.sim.simulation import simulate
    cfg = load_scenario("config/scenarios/small.yaml")
    cfg.duration_s = 300.0
    stepped = copy.deepcopy(cfg)
    from radar_bias.sim.scenario import BiasStepConfig
    stepped.radars[0].bias.steps = [BiasStepConfig(at_s=150.0, azimuth_offset_rad=math.radians(0.08),
                                                   range_offset_m=5.0)]
    a, b = simulate(cfg, seed=3), simulate(stepped, seed=3)
    assert len(a.plots) == len(b.plots)
    m = a.plots.radar == 0
    t = a.true_time_s[m] - a.start_time_s if hasattr(a, "true_time_s") else a.plots.time_s[m] - a.start_time_s
    d_az = np.angle(np.exp(1j * (b.plots.azimuth_rad[m] - a.plots.azimuth_rad[m])))
    d_r = b.plots.range_m[m] - a.plots.range_m[m]
    late, early = t > 151.0, t < 149.0
    assert np.allclose(np.degrees(d_az[late]), 0.08, atol=1e-9) and np.allclose(d_r[late], 5.0, atol=1e-6)
    assert np.allclose(d_az[early], 0.0) and np.allclose(d_r[early], 0.0)
    assert np.array_equal(a.plots.azimuth_rad[~m], b.plots.azimuth_rad[~m])


def test_a_restarted_associations_repeated_plots_are_dropped_and_its_tracks_continue_old_ones():
    from radar_bias.tracking.dedup import RetrackedPlots, plot_ids
    rng = np.random.default_rng(3)
    # process 0: radar 0 tracks 5 and 6, radar 1 track 7, plots up to t = 50 (held)
    radar = np.r_[np.zeros(40, int), np.ones(20, int)]
    t = np.r_[np.sort(rng.uniform(0, 50, 40)), np.sort(rng.uniform(0, 50, 20))]
    rng_m = rng.uniform(1e4, 2e5, 60)
    tid = np.r_[np.where(np.arange(40) % 2, 5, 6), np.full(20, 7)]
    held = (radar, t, rng_m, tid)
    r = RetrackedPlots(2)
    keep, out, grew = r.take(0, radar, t, rng_m, tid)
    assert keep.all() and np.array_equal(out, tid) and not grew
    # process 1 labels again the plots after t = 20 (new ids 1 << 40 ...), then new plots
    base = 1 << 40
    again = t > 20
    new_tid = np.where(tid == 5, base + 9, np.where(tid == 6, base + 2, base + 4))
    t_new = np.r_[60.0, 61.0, 62.0]
    radar2 = np.r_[radar[again], 0, 0, 1]
    t2 = np.r_[t[again], t_new]
    rng2 = np.r_[rng_m[again], 1.0, 2.0, 3.0]
    tid2 = np.r_[new_tid[again], base + 9, base + 2, base + 4]
    keep, out, grew = r.take(1, radar2, t2, rng2, tid2, held=lambda: held)
    assert grew and keep.sum() == 3 and not keep[:again.sum()].any()
    assert r.dropped == again.sum()
    np.testing.assert_array_equal(out[keep], [5, 6, 7])          # the old tracks go on
    # a later message of process 1: renamed without asking for the held plots
    keep, out, _ = r.take(1, np.r_[1], np.r_[70.0], np.r_[4.0], np.r_[base + 4])
    assert keep.all() and out[0] == 7
    # its map: tracks renamed; its label (one of its ids) takes the label the old tracks had
    tracks, labels = r.rename_map(np.r_[base + 2, base + 4, base + 9], np.r_[base + 2, base + 2, base + 2],
                                  lambda x: np.where(np.isin(x, [5, 6, 7]), 5, -1))
    np.testing.assert_array_equal(tracks, [6, 7, 5])
    np.testing.assert_array_equal(labels, [5, 5, 5])
    # rows are known by plot, whatever the track: plot_ids ignore the track id
    assert plot_ids(np.r_[0, 1], np.r_[5.0, 5.0])[0] != plot_ids(np.r_[0, 1], np.r_[5.0, 5.0])[1]


def test_a_restarted_tracker_takes_back_the_renames_and_publishes_the_old_ids(tmp_path):
    """tracking.dedup.RetrackedPlots.state / load: the tracker restarted after an association
    restart renames the new association's re-sent stream as its predecessor did."""
    from radar_bias.io.atomic import write_json
    from radar_bias.tracking.dedup import RetrackedPlots
    rng = np.random.default_rng(5)
    # association process 0: tracks 5 (aircraft 5) and 7 (aircraft 7), plots up to t = 50
    radar = np.r_[np.zeros(30, int), np.ones(30, int)]
    t = np.r_[np.sort(rng.uniform(0, 50, 30)), np.sort(rng.uniform(0, 50, 30))]
    rng_m = rng.uniform(1e4, 2e5, 60)
    tid = np.r_[np.full(30, 5), np.full(30, 7)]
    first = RetrackedPlots(2)
    first.take(0, radar, t, rng_m, tid)
    known = {5: 5, 7: 7}
    label_of = lambda ids: np.array([known.get(int(i), -1) for i in ids], np.int64)   # noqa: E731
    # process 1 labels again the plots after t = 10 (new ids), then new plots
    base = 1 << 40
    again = t > 10
    new_of = {5: base + 3, 7: base + 8}
    re_tid = np.array([new_of[int(i)] for i in tid[again]])
    stream1 = (np.r_[radar[again], 0, 1], np.r_[t[again], 60.0, 61.0], np.r_[rng_m[again], 1.0, 2.0],
               np.r_[re_tid, base + 3, base + 8])
    keep, out, grew = first.take(1, *stream1, held=lambda: (radar, t, rng_m, tid))
    assert grew and keep.sum() == 2
    np.testing.assert_array_equal(out[keep], [5, 7])
    path = tmp_path / "renames.json"
    write_json(str(path), first.state(label_of))

    # the tracker restarts; process 1 sends it its whole stream again: nothing is held, so
    # nothing is dropped, and every plot comes out under the old ids
    restored, (seed_ids, seed_labels) = RetrackedPlots.load(str(path), 2)
    np.testing.assert_array_equal(seed_ids, [5, 7])
    np.testing.assert_array_equal(seed_labels, [5, 7])
    keep, out, grew = restored.take(1, *stream1, held=lambda: (radar[:0], t[:0], rng_m[:0], tid[:0]))
    assert keep.all() and not grew and restored.dropped == 0
    np.testing.assert_array_equal(out, np.r_[tid[again], 5, 7])
    # process 1's map (its own ids and labels) in the old ids and labels, from the seed alone
    seeded = dict(zip(seed_ids.tolist(), seed_labels.tolist()))
    tracks, labels = restored.rename_map(np.r_[base + 3, base + 8], np.r_[base + 3, base + 8],
                                         lambda ids: np.array([seeded.get(int(i), -1) for i in ids]))
    np.testing.assert_array_equal(tracks, [5, 7])
    np.testing.assert_array_equal(labels, [5, 7])
    # a tracker that starts afresh instead (the failure this file is for): the new ids
    fresh = RetrackedPlots(2)
    _, out_fresh, _ = fresh.take(1, *stream1)
    np.testing.assert_array_equal(out_fresh[-2:], [base + 3, base + 8])
    assert np.array_equal(fresh.rename_map(np.r_[base + 3], np.r_[base + 3], label_of)[0], [base + 3])

    # the association restarts again (process 2): the restored tracker covers what it took
    # and learns process 2's renames to the ids it holds (the old ones)
    held = (stream1[0], stream1[1], stream1[2], out)
    keep, out2, grew = restored.take(2, stream1[0][-2:], stream1[1][-2:], stream1[2][-2:],
                                     np.r_[(2 << 40) + 1, (2 << 40) + 4], held=lambda: held)
    assert grew and not keep.any()
    np.testing.assert_array_equal(restored.rename(np.r_[(2 << 40) + 1, (2 << 40) + 4]), [5, 7])


def test_a_renames_file_that_does_not_add_up_is_refused(tmp_path):
    import json
    import pytest
    from radar_bias.tracking.dedup import RetrackedPlots
    path = tmp_path / "renames.json"
    path.write_text(json.dumps({"association_incarnation": 1, "continues": True, "new_ids": [3, 2],
                                "old_ids": [5, 7], "old_labels": [5, 7]}))
    with pytest.raises(ValueError):
        RetrackedPlots.load(str(path), 2)
    path.write_text("{")
    with pytest.raises(ValueError):
        RetrackedPlots.load(str(path), 2)


def test_a_restarted_associations_new_tracks_do_not_outvote_the_old_label_of_their_aircraft():
    """rename_aircraft_map: the consumer knows the process's own label for its new tracks
    (from its earlier maps); those are no votes, so the aircraft keeps its old label."""
    from radar_bias.tracking.dedup import rename_aircraft_map
    base = 1 << 40
    # process 1: aircraft base+50 = old track 232 (was base+3, renamed) + three new tracks
    tracks = np.r_[base + 3, base + 60, base + 61, base + 62]
    labels = np.full(4, base + 50)
    known = {232: 30, base + 60: base + 50, base + 61: base + 50, base + 62: base + 50}
    lookup = lambda ids: np.array([known.get(int(i), -1) for i in ids], np.int64)   # noqa: E731
    t, lab = rename_aircraft_map(tracks, labels, np.r_[base + 3], np.r_[232], 1, lookup)
    np.testing.assert_array_equal(t, [232, base + 60, base + 61, base + 62])
    np.testing.assert_array_equal(lab, [30, 30, 30, 30])
    # with no old label among its tracks, the process's label stays
    t, lab = rename_aircraft_map(tracks[1:], labels[1:], np.r_[base + 3], np.r_[232], 1, lookup)
    np.testing.assert_array_equal(lab, [base + 50] * 3)
