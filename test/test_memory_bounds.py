"""Memory of the live pipeline's node-side stores over long streams (issue 14): what a node
holds is bounded by its window or its resilience contract, not by how long it has run, and
the bounds change no output. Counts of held rows and ids, no timing."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from radar_bias.ros.resend import RESEND_MAX_MESSAGES, SeenMessages
from radar_bias.tracking import smoothing
from radar_bias.tracking.chain import TrackingConfig, track_plots
from radar_bias.tracking.stream import StreamingChain, aircraft_labels
from radar_bias.tracking.window import SmoothingWindow

from _tracking_fixture import small_sim


# the published columns that are the plots' own (no arithmetic): equal to the bit
PLOT_COLUMNS = ("radar", "time_s", "range_m", "azimuth_rad", "altitude_m", "target_address",
                "track_number", "track_id", "aircraft_id")


def _msg(incarnation, sequence):
    return SimpleNamespace(header=SimpleNamespace(frame_id=f"msg/{incarnation}/{sequence}"))


def test_seen_messages_stay_bounded_and_still_drop_every_resent_message():
    """A reader over 100,000 messages of one publisher, which re-sends its ring (the last
    RESEND_MAX_MESSAGES) every 10,000 messages, then a restarted publisher: every live
    message is taken, every re-sent one dropped, and the ids held stay ~2 x keep."""
    seen = SeenMessages()
    held = []
    for seq in range(1, 100_001):
        assert not seen.duplicate(_msg(0, seq))
        if seq % 10_000 == 0:
            for old in range(seq - RESEND_MAX_MESSAGES + 1, seq + 1):   # a reader joined
                assert seen.duplicate(_msg(0, old))
        held.append(seen.held())
    assert seen.duplicates == 10 * RESEND_MAX_MESSAGES
    assert max(held) <= 2 * seen.keep + 1
    assert max(held[50_000:]) <= max(held[:20_000])       # does not grow with run time
    # a restarted publisher (incarnation 1) starts its sequence again: not duplicates
    assert not seen.duplicate(_msg(1, 1)) and seen.duplicate(_msg(1, 1))
    assert not seen.duplicate(SimpleNamespace(header=SimpleNamespace(frame_id="NORTH")))


@pytest.fixture(scope="module")
def tracked():
    sim = small_sim(3)
    plots = sim.plots.select(np.argsort(sim.plots.time_s, kind="stable"))
    cfg = TrackingConfig()
    ref = track_plots(sim.sites, plots, cfg)
    return sim, cfg, ref


def _window_rows(sim, cfg, ref, max_smooth_rows, step_s):
    """Every step's output of a SmoothingWindow fed ``step_s`` of data at a time."""
    conf = ref.track_id >= 0
    tracks, labels = aircraft_labels(ref.track_id[conf], ref.aircraft_id[conf])
    win = SmoothingWindow(sim.sites, ref.frame, cfg, window_s=180.0, lag_s=30.0, end_s=60.0,
                          segment_s=60.0, max_smooth_rows=max_smooth_rows)
    win.set_aircraft(tracks, labels)
    order = np.argsort(ref.plots.time_s, kind="stable")
    t = ref.plots.time_s[order]
    edges = np.searchsorted(t, t[0] + step_s * np.arange(1, int(np.ptp(t) / step_s) + 2))
    out, a = [], 0
    for b in np.unique(np.r_[edges, len(order)]):
        rows = order[a:b]
        win.add(ref.plots.select(rows), np.where(conf[rows], ref.track_id[rows], 10**9))
        out.append(win.step())
        a = b
    out.append(win.step(final=True))
    return out, win


def test_smoothing_in_groups_of_aircraft_gives_the_output_of_one_call(tracked, monkeypatch):
    """A step over 300 s of data smoothed in groups of at most 400 rows (whole aircraft
    each) publishes exactly the rows and order of the one-call step, with its smoothed
    values to the last bits (numpy's vectorised arithmetic rounds by array shape: the
    smoother's own batches of tracks differ in the last bit likewise)."""
    sim, cfg, ref = tracked
    one, _ = _window_rows(sim, cfg, ref, 10**9, 300.0)
    calls = []
    real = smoothing.smooth_tracks
    monkeypatch.setattr(smoothing, "smooth_tracks", lambda data, c: calls.append(len(data)) or real(data, c))
    grouped, win = _window_rows(sim, cfg, ref, 400, 300.0)
    assert len(calls) > 2 * sum(len(o["time_s"]) > 0 for o in one)     # several groups a step
    assert sum(len(o["time_s"]) for o in one) == int((ref.track_id >= 0).sum())
    for a, b in zip(one, grouped):
        assert a.keys() == b.keys()
        for k in a:
            if k in PLOT_COLUMNS:
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)
            else:
                np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-9, err_msg=k)
    assert win.held_rows() == 0


def _long_stream(sim, ref, copies):
    """The tracked scenario played ``copies`` times one after the other (times shifted by its
    span, track ids by a multiple of 10**6 per copy): a long stream at constant density."""
    span = float(np.ptp(sim.plots.time_s)) + 60.0
    for k in range(copies):
        yield k * span, ref.track_id + np.where(ref.track_id >= 0, k * 10**6, 0)


def test_smoothing_window_rows_stay_bounded_over_a_long_stream(tracked):
    """Five copies of the scenario through one SmoothingWindow, 60 s of data per step: the
    rows it holds after each step do not grow with the stream (window + lag + end_s of
    data, whatever has been published before)."""
    sim, cfg, ref = tracked
    win = SmoothingWindow(sim.sites, ref.frame, cfg, window_s=180.0, lag_s=30.0, end_s=60.0)
    order = np.argsort(ref.plots.time_s, kind="stable")
    held, published = [], 0
    rate = len(ref.plots) / np.ptp(ref.plots.time_s)
    previous = np.zeros(0, np.int64)
    for shift, tid in _long_stream(sim, ref, 5):
        plots = ref.plots.with_columns(time_s=ref.plots.time_s + shift)
        conf = tid >= 0
        # the association's map: the tracks of its window (this copy and the one before)
        tracks = np.union1d(previous, tid[conf])
        previous = np.unique(tid[conf])
        for rows in np.array_split(order, int(np.ptp(ref.plots.time_s) / 60.0)):
            win.add(plots.select(rows), np.where(conf[rows], tid[rows], 10**9))
            win.set_aircraft(tracks, tracks, map_time_s=float(plots.time_s[rows].max()))
            published += len(win.step()["time_s"])
            held.append(win.held_rows())
    published += len(win.step(final=True)["time_s"])
    assert published == 5 * int((ref.track_id >= 0).sum())      # every confirmed row once
    per_copy = len(held) // 5
    assert max(held[3 * per_copy:]) <= max(held[:2 * per_copy]) + 0.05 * rate * 60.0
    assert max(held) <= rate * (180.0 + 30.0 + 60.0 + 2 * 60.0) * 1.5


def test_streaming_chain_labels_and_window_stay_bounded_over_a_long_stream(tracked):
    """The association's chain over four copies of the scenario with 120 s windows: plots
    held, sticky labels and retired ids do not grow with the stream."""
    sim, cfg, ref = tracked
    chain = StreamingChain(sim.sites, TrackingConfig(window_s=120.0, max_latency_s=10.0))
    order = np.argsort(sim.plots.time_s, kind="stable")
    span = float(np.ptp(sim.plots.time_s)) + 60.0
    held, labels, retired = [], [], []
    for k in range(4):
        plots = sim.plots.with_columns(time_s=sim.plots.time_s + k * span)
        for idx in np.array_split(order, 10):
            chain.add(plots.select(idx))
            chain.take_new()
            chain.aircraft_map(600.0)
            held.append(chain.memory_plots())
            labels.append(len(chain.labels))
            retired.append(len(chain.tracker.confirmed_ids()))
    for series in (held, labels, retired):
        assert max(series[20:]) <= 1.3 * max(series[:20]) + 20, series
