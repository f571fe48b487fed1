"""The monitoring core without DDS: the safety gate (bounds, jumps, confirmed changes), the
EUROCONTROL limits, the block-CUSUM change detector (detects a step within two blocks, no
false alarm over thousands of blocks of Gaussian noise) and the per-radar status levels."""
from __future__ import annotations

import math

import numpy as np
import pytest

from radar_bias.model.types import RadarBias
from radar_bias.monitoring.change import ChangeConfig, ChangeDetector
from radar_bias.monitoring.gate import EstimateGuard, GateConfig, SafetyGate
from radar_bias.monitoring.limits import LimitsConfig, exceeded
from radar_bias.monitoring.monitor import NetworkMonitor
from radar_bias.monitoring.status import ERROR, OK, WARN, radar_status

SIGMA = np.array([1.0, 2e-6, math.radians(0.002), 0.002])      # a well-determined radar


def bias(values=(50.0, 1e-4, math.radians(0.05), 0.1), sigma=SIGMA, rid="A", valid=True):
    b = RadarBias(rid, *map(float, values), valid=valid, covariance=np.diag(np.asarray(sigma) ** 2))
    return b


def test_gate_bounds_and_invalid():
    gate = SafetyGate(GateConfig())
    assert gate.check(bias()).accepted
    for k, v in ((0, 1500.0), (1, -0.02), (2, math.radians(1.5)), (3, 6.0)):
        vals = list(bias().vector())
        vals[k] = v
        d = gate.check(bias(vals))
        assert not d.accepted and d.test == "bounds" and d.rejected, d
    d = gate.check(bias(valid=False))
    assert not d.accepted and d.test == "invalid" and not d.rejected
    nan = bias()
    nan.covariance = nan.covariance.copy()
    nan.covariance[0, 0] = np.nan
    assert gate.check(nan).test == "nonfinite"
    neg = bias()
    neg.covariance = -neg.covariance
    assert gate.check(neg).test == "nonfinite"
    with pytest.raises(ValueError):
        GateConfig(max_jump_sigma=0.0).validate()


def test_gate_jump_needs_a_confirmed_change():
    gate = SafetyGate(GateConfig(max_jump_sigma=10.0))
    last = bias()
    # 5 combined sigmas (sqrt(2) * 1 m each): accepted
    near = bias((50.0 + 5 * math.sqrt(2), 1e-4, math.radians(0.05), 0.1))
    assert gate.check(near, last).accepted
    far = bias((50.0 + 20.0, 1e-4, math.radians(0.05), 0.1))
    d = gate.check(far, last)
    assert not d.accepted and d.test == "jump" and d.jump_sigma == pytest.approx(20 / math.sqrt(2))
    assert "range_offset_m" in d.reason
    assert gate.check(far, last, change_confirmed=True).accepted
    # an uncertain last estimate allows a large move (the data justify it)
    vague = bias(sigma=SIGMA * 30)
    assert gate.check(far, vague).accepted


def test_guard_keeps_the_last_valid_estimate_and_uses_epochs():
    guard = EstimateGuard()
    assert [b.radar_id for b in guard.review([bias()])] == ["A"]
    wrong = bias((300.0, 1e-4, math.radians(0.05), 0.1))
    assert guard.review([wrong]) == []
    st = guard.state["A"]
    assert st.error and st.last_valid.range_offset_m == 50.0 and st.rejected == {"jump": 1}
    # an invalid run does not clear the standing rejection
    guard.review([bias(valid=False)])
    assert st.error
    # a confirmed change (epoch above the applied one) lets it through, once
    assert guard.review([wrong], epochs={"A": 2400.0}) == [wrong]
    assert not st.error and st.epoch == 2400.0
    back = bias()
    assert guard.review([back], epochs={"A": 2400.0}) == []      # same epoch: jump test again


def test_a_confirmed_change_is_not_used_up_by_the_held_estimate_published_again():
    # after a change is confirmed the estimator publishes the radar's held (pre-change)
    # estimate again with every other radar's update before its estimate of the new bias:
    # that repetition must not consume the change, or the new bias is rejected as a jump
    # (a CI run's corrector: "moved 17.0 sigma ... without a confirmed change")
    guard = EstimateGuard()
    held = bias()
    assert guard.review([held]) == [held]
    assert guard.review([held], epochs={"A": 2400.0}) == [held]
    assert guard.state["A"].epoch == 0.0
    new = bias((50.0, 1e-4, math.radians(0.13), 0.1))          # +0.08 deg: ~28 sigma
    assert guard.review([new], epochs={"A": 2400.0}) == [new]
    st = guard.state["A"]
    assert not st.error and st.epoch == 2400.0
    # used up by the new estimate: a further jump needs a further change
    assert guard.review([held], epochs={"A": 2400.0}) == [] and st.error


def test_limits():
    lim = LimitsConfig()
    assert lim.range_gain == pytest.approx(1 / 1852)
    b = bias((120.0, 1e-4, math.radians(0.12), 0.05))
    assert exceeded(b, lim) == ["range_offset_m", "azimuth_offset_rad"]
    assert exceeded(bias((10.0, 1e-4, math.radians(0.05), -0.02)), lim) == []


def _blocks(rng, n, truth, sigma, step_at=None, step=None):
    out = []
    for k in range(n):
        v = np.array(truth, float) + rng.normal(0, sigma)
        if step_at is not None and k >= step_at:
            v = v + step
        out.append(bias(v, sigma))
    return out


def test_change_detector_finds_a_step_within_two_blocks():
    rng = np.random.default_rng(3)
    block_sigma = SIGMA * 5
    step = np.array([0.0, 0.0, math.radians(0.08), 0.0])       # ~16 block sigmas
    cfg = ChangeConfig(block_s=180.0)
    det = ChangeDetector("A", cfg)
    events = []
    for k, b in enumerate(_blocks(rng, 30, bias().vector(), block_sigma, step_at=13, step=step)):
        # blocks 0, 1: reference; 2-5: arming (scale of z); tested from block 6 on
        e = det.add(b, 180.0 * k, 180.0 * (k + 1))
        if e:
            events.append((k, e))
    kinds = [(k, e.kind, e.parameter) for k, e in events]
    assert kinds[0] == (13, "suspected", "azimuth_offset_rad"), kinds
    assert (14, "confirmed", "azimuth_offset_rad") in kinds, kinds
    conf = [e for _, e in events if e.kind == "confirmed"][0]
    # the share of the step in the first block is a ratio of two noisy differences:
    # 3 sigma of it is 3 sqrt(2) sigma_block / step of a block
    tol = 3 * math.sqrt(2) * block_sigma[2] / step[2] * 180.0
    assert conf.change_time_s == pytest.approx(13 * 180.0, abs=tol)
    assert math.degrees(conf.step) == pytest.approx(0.08, abs=5 * math.degrees(block_sigma[2]))
    # the confirmed change is shown for changed_hold_s of data time (1800 s), then not
    assert det.epoch == 1 and det.last_change is conf and det.state == "none"
    # afterwards the reference is the new bias: no further event
    assert len([e for _, e in events if e.kind == "confirmed"]) == 1


def test_change_time_within_the_first_block():
    """A step two thirds into a block: the change time is estimated inside it."""
    block_sigma = SIGMA * 0.01
    det = ChangeDetector("A", ChangeConfig())
    base = bias().vector()
    step = np.array([0.0, 0.0, math.radians(0.08), 0.0])
    for k in range(10):
        det.add(bias(base, block_sigma), 180.0 * k, 180.0 * (k + 1))
    det.add(bias(base + step / 3, block_sigma), 1800.0, 1980.0)      # step at 1920 s
    det.add(bias(base + step, block_sigma), 1980.0, 2160.0)
    assert det.last_change is not None
    assert det.last_change.change_time_s == pytest.approx(1920.0, abs=1.0)


def test_change_detector_no_false_alarm_in_noise():
    """4 parameters x 2,000 blocks of N(0, sigma) with honest sigmas: no event (each block's
    tail probability of a suspicion is below 1e-7 by the module's arithmetic)."""
    rng = np.random.default_rng(11)
    det = ChangeDetector("A", ChangeConfig())
    for k, b in enumerate(_blocks(rng, 2000, bias().vector(), SIGMA * 5)):
        assert det.add(b, 180.0 * k, 180.0 * (k + 1)) is None, (k, det.s_pos, det.s_neg)
    z = det.last_z
    assert np.all(np.isfinite(z))


def test_one_outlying_block_is_suspected_not_confirmed():
    rng = np.random.default_rng(5)
    det = ChangeDetector("A", ChangeConfig())
    blocks = _blocks(rng, 20, bias().vector(), SIGMA * 5)
    blocks[10] = bias(blocks[10].vector() + np.array([100.0, 0, 0, 0]), SIGMA * 5)   # 20 sigma once
    kinds = [e.kind for k, b in enumerate(blocks) if (e := det.add(b, 180.0 * k, 180.0 * (k + 1)))]
    assert kinds == ["suspected"], kinds
    assert det.epoch == 0 and det.state == "none"


def test_monitor_holds_a_suspected_radar_and_follows_a_confirmed_change():
    mon = NetworkMonitor()
    rng = np.random.default_rng(8)
    base = bias().vector()
    assert len(mon.review([bias(base)])) == 1
    step = np.array([0.0, 0.0, math.radians(0.08), 0.0])
    blocks = _blocks(rng, 14, base, SIGMA * 5, step_at=10, step=step)
    for k, b in enumerate(blocks[:11]):
        mon.add_block([b], 180.0 * k, 180.0 * (k + 1))
    assert mon.detectors["A"].state == "suspected"
    moved = bias(base + step)
    assert mon.review([moved]) == [] and mon.held["A"] == 1        # held: not applied
    s = mon.statuses(["A"])[0]
    assert s.level == WARN and "suspected" in s.message
    mon.add_block([blocks[11]], 1980.0, 2160.0)
    assert mon.detectors["A"].state == "confirmed"
    assert mon.review([moved]) == [moved]                          # the jump is justified now
    assert mon.applied("A") is moved


def test_status_levels():
    lim = LimitsConfig()
    guard = EstimateGuard()
    guard.review([bias((20.0, 1e-5, math.radians(0.01), 0.01))])
    st = radar_status("A", guard.state["A"].last_valid, lim, guard.state["A"])
    assert st.level == OK and st.values["limits_exceeded"] == ""
    guard.review([bias((900.0, 1e-5, math.radians(0.01), 0.01))])
    st = radar_status("A", guard.state["A"].last_valid, lim, guard.state["A"])
    assert st.level == ERROR and "safety gate" in st.message and st.values["range_offset_m"] == "20.00"
    st = radar_status("B", bias((150.0, 1e-5, 0.0, 0.0), rid="B"), lim)
    assert st.level == WARN and "range_offset_m" in st.message
    st = radar_status("C", None, lim)
    assert st.level == WARN and "no valid estimate" in st.message
    st = radar_status("D", bias(rid="D"), lim, checks={"valid": False, "reason": "chi2/dof 4.2"})
    assert st.level == WARN and "chi2/dof" in st.message


def test_overconfident_block_covariances_are_rescaled():
    """Block estimates 2.5 times noisier than their covariance says: the learnt scale keeps
    the detector quiet over 2,000 blocks, and a step is still found within two blocks."""
    rng = np.random.default_rng(21)
    det = ChangeDetector("A", ChangeConfig())
    said = SIGMA * 5
    for k in range(2000):
        b = bias(bias().vector() + rng.normal(0, 2.5 * said), said)
        assert det.add(b, 180.0 * k, 180.0 * (k + 1)) is None, (k, det.scale)
    assert np.all(np.abs(det.scale - 2.5) < 0.3), det.scale
    step = np.array([0.0, 0.0, 16 * 2.5 * said[2], 0.0])
    kinds = [e.kind for k in range(2000, 2003)
             if (e := det.add(bias(bias().vector() + step + rng.normal(0, 2.5 * said), said),
                              180.0 * k, 180.0 * (k + 1)))]
    assert kinds[:2] == ["suspected", "confirmed"], kinds


def test_a_block_where_several_radars_deviate_is_left_out():
    mon = NetworkMonitor()
    rng = np.random.default_rng(4)
    ids = ("A", "B", "C")
    base = bias().vector()
    for k in range(8):
        mon.add_block([bias(base + rng.normal(0, SIGMA * 5), SIGMA * 5, rid=r) for r in ids], 180.0 * k, 180.0 * (k + 1))
    far = np.array([200.0, 0, 0, 0])                       # 40 block sigmas
    bad = [bias(base + far, SIGMA * 5, rid="A"), bias(base - far, SIGMA * 5, rid="B"),
           bias(base, SIGMA * 5, rid="C")]
    assert mon.add_block(bad, 1440.0, 1620.0) == []
    assert mon.anomalous_blocks == [(1440.0, 1620.0, ["A", "B"])]
    assert all(d.state == "none" and d.blocks_seen == 8 for d in mon.detectors.values())
    # one radar alone deviating is a change of that radar, not an anomaly
    ev = mon.add_block([bias(base + far, SIGMA * 5, rid="A"), bias(base, SIGMA * 5, rid="B"),
                        bias(base, SIGMA * 5, rid="C")], 1620.0, 1800.0)
    assert [(e.radar_id, e.kind) for e in ev] == [("A", "suspected")]
