"""Flow control of the replay (monitoring/pacing.py): the replay never runs more than
``max_lead_s`` of data time ahead of the slowest stage that reports, and a stage that stops
reporting never stops it."""
from __future__ import annotations

import math

import numpy as np

import pytest

from radar_bias.monitoring.pacing import ReplayPacer


def test_the_slowest_reporting_stage_bounds_the_replay():
    p = ReplayPacer(max_lead_s=3600.0, stage_timeout_s=60.0).validate()
    assert p.limit(0.0) == math.inf                     # nobody reports: no bound
    p.report("tracker", 1000.0, 0.0)
    p.report("estimator", 400.0, 0.0)
    assert p.limit(1.0) == 4000.0 and p.slowest(1.0) == "estimator"
    assert p.may_send(4000.0, 1.0) and not p.may_send(4000.5, 1.0)
    assert not p.may_send(5000.0, 1.0) and p.held == 1        # one hold, however many ticks
    p.report("estimator", 2000.0, 2.0)                  # it caught up: the tracker bounds now
    assert p.limit(2.0) == 4600.0 and p.slowest(2.0) == "tracker"
    assert p.may_send(4500.0, 2.0)
    assert not p.may_send(4700.0, 2.0) and p.held == 2


def test_a_stage_that_falls_silent_no_longer_holds_the_replay():
    p = ReplayPacer(max_lead_s=100.0, stage_timeout_s=60.0)
    p.report("estimator", 0.0, 0.0)
    p.report("tracker", 500.0, 0.0)
    assert p.limit(30.0) == 100.0
    p.report("tracker", 600.0, 50.0)
    assert p.limit(61.0) == 700.0                       # the estimator is 61 s silent: left out
    p.report("estimator", 650.0, 62.0)                  # back: it bounds again
    assert p.limit(62.0) == 700.0 and p.slowest(62.0) == "tracker"
    assert p.limit(200.0) == math.inf                   # everyone silent


def test_no_data_time_yet_keeps_the_last_value_and_zero_turns_pacing_off():
    p = ReplayPacer(max_lead_s=100.0)
    p.report("estimator", float("nan"), 0.0)            # started, nothing processed: no bound
    assert p.limit(1.0) == math.inf
    p.report("estimator", 50.0, 1.0)
    p.report("estimator", float("nan"), 2.0)            # restarted: its last value holds, heard now
    assert p.limit(2.0) == 150.0
    assert p.limit(2.0 + 59.0) == 150.0
    off = ReplayPacer(max_lead_s=0.0)
    off.report("estimator", 0.0, 0.0)
    assert off.limit(0.0) == math.inf and off.may_send(1e12, 0.0)
    with pytest.raises(ValueError):
        ReplayPacer(max_lead_s=-1.0).validate()
    with pytest.raises(ValueError):
        ReplayPacer(stage_timeout_s=0.0).validate()


def _paced_stream(headroom, capacity=40.0, run_s=1800.0, lead_s=3600.0, end_s=40_000.0, tick=0.05):
    """A replay of one batch per data second (as fast as possible) against an estimator that
    takes everything received, up to ``run_s`` of data per run, at ``capacity`` data s per
    wall s, and reports its position after each run. Returns the wall times the batches
    were sent and the wall time the stage finished."""
    p = ReplayPacer(max_lead_s=lead_s, headroom=headroom).validate()
    sent_wall, received, processed = [], -1.0, 0.0
    busy_until, pending = 0.0, None
    t_next, now = 0.0, 0.0
    p.report("estimator", 0.0, 0.0)
    while processed < end_s - 1:
        now += tick
        if pending is not None and now >= busy_until:
            processed, pending = pending, None
            p.report("estimator", processed, now)
        if pending is None and received > processed:
            pending = min(received, processed + run_s)
            busy_until = now + (pending - processed) / capacity
        while t_next < end_s and p.may_send(t_next, now):
            sent_wall.append(now)
            received, t_next = t_next, t_next + 1.0
        if int(now / tick) % 20 == 0:
            p.report("estimator", processed, now)    # the status, every second
    return np.asarray(sent_wall), now


def test_the_release_follows_the_slowest_stage_rate_instead_of_bursts():
    """With the hold alone, each estimation's step releases ~1800 s of data in one tick;
    with the release rate the stream goes at headroom x the stage's pace, and the stage
    finishes no later (it never waits for input)."""
    capacity, headroom = 40.0, 2.0
    bursts = {}
    for name, h in (("hold", 0.0), ("rate", headroom)):
        sent, finished = _paced_stream(h, capacity=capacity)
        per_second = np.bincount(sent.astype(int))
        steady = per_second[int(0.25 * per_second.size):]     # past the first window
        bursts[name] = (int(steady.max()), finished)
    hold_burst, hold_end = bursts["hold"]
    rate_burst, rate_end = bursts["rate"]
    assert hold_burst > 10 * headroom * capacity, bursts          # the fault: a step at once
    # a second holds at most headroom x rate x (1 s + burst_s, the credit saved while held)
    assert rate_burst <= 1.1 * headroom * capacity * 2.0, bursts
    assert rate_end <= 1.05 * hold_end, bursts                    # and no slower


def test_a_stage_that_stops_rising_leaves_only_the_hold():
    """A stage that caught up (its position no longer moves) gives no rate after one
    window: the replay is not slowed down by a rate that has gone stale."""
    p = ReplayPacer(max_lead_s=3600.0, headroom=2.0, rate_window_s=120.0).validate()
    p.report("estimator", 0.0, 0.0)
    p.report("estimator", 100.0, 10.0)
    assert p.rate(10.0) == pytest.approx(10.0)
    assert p.may_send(100.0, 10.0)
    assert p.may_send(115.0, 11.0) and not p.may_send(125.0, 11.0)   # 2 x 10 data s per s
    p.report("estimator", 100.0, 200.0)
    assert p.rate(200.0) is None
    assert p.may_send(3700.0, 200.0) and not p.may_send(3701.0, 200.0)   # the hold alone
    with pytest.raises(ValueError):
        ReplayPacer(headroom=0.5).validate()


def test_the_positions_kept_for_the_rate_stay_bounded_when_the_rate_is_not_asked_for():
    """With pacing off the replay still hears every status: the positions list is trimmed
    to the rate window on each report, not only when the rate is computed."""
    p = ReplayPacer(max_lead_s=0.0, rate_window_s=120.0)
    for k in range(2000):
        p.report("estimator", 10.0 * k, float(k))
    assert len(p._positions) <= 122
