"""Flow control of the replay (monitoring/pacing.py): the replay never runs more than
``max_lead_s`` of data time ahead of the slowest stage that reports, and a stage that stops
reporting never stops it."""
from __future__ import annotations

import math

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
