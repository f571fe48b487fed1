"""Clock jumps of a radar (tracking/clock.py) through the plot intake: no false alarm on the
simulated radars, a jump of seconds rejected while it is confirmed, then resynced (the
later times corrected back onto the radar's old time base), forward and back."""
from __future__ import annotations

import numpy as np

from _tracking_fixture import small_sim
from radar_bias.tracking.intake import PlotIntake

JUMP_S = 2.7


def _batches(sim, radar):
    rows = np.flatnonzero(sim.plots.radar == radar)
    for a, b in sim.sector_slices(radar):
        yield sim.plots.select(np.arange(a, b))


def _cols(p, shift=0.0):
    return {"time_s": p.time_s + shift, "range_m": p.range_m, "azimuth_rad": p.azimuth_rad,
            "altitude_m": p.altitude_m, "target_address": p.target_address, "track_number": p.track_number}


def _feed(sim, jumps=()):
    """Every radar's sector batches in time order through one intake; ``jumps``:
    [(radar, t_from, t_to, shift)] added to the reported times of that radar."""
    intake = PlotIntake(sim.sites)
    items = []
    for r in range(len(sim.sites)):
        for p in _batches(sim, r):
            if len(p):
                items.append((float(p.time_s[0]), r, p))
    items.sort(key=lambda x: x[0])
    out = {r: [] for r in range(len(sim.sites))}
    for t0, r, p in items:
        shift = sum(s for rr, a, b, s in jumps if rr == r and a <= t0 < b)
        got = intake.accept(sim.sites[r].radar_id, _cols(p, shift))
        out[r].append((p, got))
    return intake, out


def test_no_clock_jump_on_honest_radars():
    sim = small_sim(1)
    intake, out = _feed(sim)
    assert intake.counts["clock_jump"] == 0
    assert all(intake.clock.radars[r].phase is not None for r in range(len(sim.sites)))
    assert intake.clock.events == []


def test_jump_rejected_then_resynced_forward_and_back():
    sim = small_sim(1)
    t0 = float(sim.plots.time_s.min())
    a, b = t0 + 300.0, t0 + 500.0
    intake, out = _feed(sim, jumps=[(0, a, b, JUMP_S)])
    ev = intake.clock.events
    assert [e[0] for e in ev] == [0, 0], ev
    # the jump is read from the plots' phases: azimuth noise 0.06 deg is 0.67 ms of a 4 s
    # scan per plot, averaged over the three confirming batches: well within 1 ms
    assert abs(ev[0][1] - JUMP_S) < 1e-3 and abs(ev[1][1] + JUMP_S) < 1e-3, ev
    assert abs(intake.clock.correction_s(0)) < 1e-3            # back on the radar's own time
    rejected = [p for p, got in out[0] if got is None]
    # two batches at each jump wait for the confirmation (confirm_batches = 3)
    assert len(rejected) == 4 and intake.counts["clock_jump"] == sum(len(p) for p in rejected)
    # every batch that went through carries the radar's true time base
    for p, got in out[0]:
        if got is not None and len(got["time_s"]):
            np.testing.assert_allclose(got["time_s"], p.time_s, atol=1e-3)
    for r in (1, 2):
        assert all(got is not None for _, got in out[r])


def test_jump_of_whole_scans_is_unwrapped_by_the_network_time():
    """A jump of 2 scans + 1.3 s (9.3 s on a 4 s radar): the phase gives 1.3 s, the other
    radars' time the 2 scans."""
    sim = small_sim(1)
    t0 = float(sim.plots.time_s.min())
    shift = 2 * sim.sites[0].scan_period_s + 1.3
    intake, out = _feed(sim, jumps=[(0, t0 + 300.0, np.inf, shift)])
    (r, jump, _), = intake.clock.events
    assert r == 0 and abs(jump - shift) < 1e-3
