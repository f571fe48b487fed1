"""The whole-stream accumulator (estimators/live/accumulate.py) without DDS: fed a stream in
pieces, its final estimate equals the parametric method over the whole stream (within
numerical noise); what it holds and fits per period does not grow with the stream; the
per-aircraft outlier test of the method applies to it; forgetting down-weights the past."""
from __future__ import annotations

import numpy as np
import pytest

from radar_bias.estimators import make_estimator
from radar_bias.estimators.live.accumulate import AccumulatorConfig, StreamAccumulator
from radar_bias.estimators.base import EstimatorInput, centroid_frame

from _estimator_checks import swap_targets
from _tracking_fixture import small_sim


def _rows(plots, sel):
    """Tracker-like rows of the plots ``sel`` (labels: the true aircraft)."""
    p = plots.select(sel)
    n = len(p)
    z = np.zeros(n)
    lab = p.truth_id.astype(np.int64)
    return {"time_s": p.time_s, "range_m": p.range_m, "azimuth_rad": p.azimuth_rad,
            "altitude_m": p.altitude_m, "target_address": p.target_address,
            "track_number": p.track_number, "track_id": lab, "aircraft_id": lab,
            "east_m": z, "north_m": z, "up_m": z, "east_mps": z, "north_mps": z, "up_mps": z,
            "position_covariance": np.zeros(6 * n), "smoothed_range_m": z,
            "smoothed_azimuth_rad": z, "smoothed_altitude_m": z}, p.radar


def _repeated(sim, copies):
    """The scenario's plots ``copies`` times one after the other (new aircraft labels)."""
    from radar_bias.model.types import PlotTable
    p = sim.plots.select(sim.plots.truth_id >= 0)
    span = float(np.ptp(p.time_s)) + 300.0
    return PlotTable.concat([p.with_columns(time_s=p.time_s + k * span,
                                            truth_id=(p.truth_id + 1000 * k).astype(p.truth_id.dtype))
                             for k in range(copies)]).sorted_by_time()


def _stream(acc, sim, piece_s=60.0, copies=1, refresh_open=True, infos=None):
    plots = _repeated(sim, copies)
    ids = [s.radar_id for s in sim.sites]
    t = plots.time_s
    held, fits = [], []
    for a in np.arange(t.min(), t.max() + piece_s, piece_s):
        sel = (t >= a) & (t < a + piece_s)
        if not sel.any():
            continue
        cols, radar = _rows(plots, sel)
        acc.add(ids, radar, cols)
        f0 = acc.fits
        closed0 = acc.closed + acc.rejected
        r = acc.step(refresh_open=refresh_open)
        if infos is not None:
            infos.append((r.info, acc.closed + acc.rejected - closed0))
        held.append(acc.held_rows())
        fits.append(acc.fits - f0)
    return plots, held, fits


@pytest.fixture(scope="module")
def sim():
    return small_sim(3)


def _offline(sim, plots):
    est = make_estimator("parametric")
    return est.estimate(EstimatorInput(sim.sites, plots, plots.truth_id.astype(np.int64)))


def _keep_all(sites, contributions, reference=None, reference_covariance=None):
    return np.zeros(len(contributions), bool)


def test_accumulated_final_estimate_equals_the_batch_fit(sim, monkeypatch):
    """The arithmetic of the sums: with the per-aircraft test switched off on both sides
    (the live test sees each aircraft once, when it closes, against the estimate then;
    the batch test sees all of them at once and gives the rejected a second fit, so their
    decisions can differ for a borderline aircraft)."""
    est = make_estimator("parametric")
    monkeypatch.setattr(est, "contribution_outliers", _keep_all)
    acc = StreamAccumulator(sim.sites, centroid_frame(sim.sites), est,
                            AccumulatorConfig(close_after_s=120.0, start_from_estimate=False))
    plots, held, _ = _stream(acc, sim)
    live = acc.finish()
    ref = est.estimate(EstimatorInput(sim.sites, plots, plots.truth_id.astype(np.int64)))
    assert acc.closed > 10 and acc.held_rows() == 0
    for a, b in zip(live.biases, ref.biases):
        assert a.valid == b.valid
        sig = np.sqrt(np.diag(np.asarray(b.covariance).reshape(4, 4)))
        d = np.abs(a.vector() - b.vector())
        assert np.all(d <= 1e-6 * np.maximum(sig, 1e-12) + 1e-12), (a.radar_id, d / sig)
        np.testing.assert_allclose(np.asarray(a.covariance), np.asarray(b.covariance), rtol=1e-6, atol=1e-18)


@pytest.fixture(scope="module")
def started_at_estimate(sim):
    """The default accumulator over the stream, finished: (accumulator, its result)."""
    acc = StreamAccumulator(sim.sites, centroid_frame(sim.sites), make_estimator("parametric"),
                            AccumulatorConfig(close_after_s=120.0))
    plots, _, _ = _stream(acc, sim)
    return plots, acc.finish()


def test_started_at_the_estimate_it_stays_within_a_small_fraction_of_sigma(sim, started_at_estimate):
    """Also with the closes that sum an aircraft's last open refit instead of fitting it
    again (same rows, linearised within relinearise_sigma): some do here."""
    plots, live = started_at_estimate
    assert live.info["reused_contributions"] > 0
    ref = _offline(sim, plots)
    for a, b in zip(live.biases, ref.biases):
        sig = np.sqrt(np.diag(np.asarray(b.covariance).reshape(4, 4)))
        ok = sig > 0
        assert np.all(np.abs(a.vector() - b.vector())[ok] < 0.1 * sig[ok]), a.radar_id


def test_period_cost_does_not_grow_with_the_stream(sim):
    """The same traffic three times in a row: rows held and aircraft fitted per period in
    the third copy are no more than in the first (nothing accumulates but the sums)."""
    est = make_estimator("parametric")
    acc = StreamAccumulator(sim.sites, centroid_frame(sim.sites), est, AccumulatorConfig(close_after_s=120.0))
    plots, held, fits = _stream(acc, sim, copies=3)
    k = len(held) // 3
    assert max(held[-k:]) <= 1.1 * max(held[:k])
    assert sum(fits[-k:]) <= 1.1 * sum(fits[:k]) + 2
    assert max(held) < 0.5 * len(plots)
    assert acc.closed >= 60


def test_the_methods_outlier_test_applies_live(sim, monkeypatch):
    """A contribution the method's per-aircraft test rejects is left out of the sums."""
    est = make_estimator("parametric")
    bad = {5}

    def outliers(sites, contributions, reference=None, reference_covariance=None):
        return np.array([c.aircraft_id in bad for c in contributions], bool)
    monkeypatch.setattr(est, "contribution_outliers", outliers)
    acc2 = StreamAccumulator(sim.sites, centroid_frame(sim.sites), est,
                             AccumulatorConfig(close_after_s=120.0, start_from_estimate=False))
    plots, _, _ = _stream(acc2, sim)
    live = acc2.finish()
    ref = est.estimate(EstimatorInput(sim.sites, plots, plots.truth_id.astype(np.int64)))
    assert acc2.rejected == 1 and ref.info["aircraft_rejected"] == 1
    for a, b in zip(live.biases, ref.biases):
        np.testing.assert_allclose(a.vector(), b.vector(), rtol=1e-6, atol=1e-9)


def test_forgetting_weights_the_past_down(sim, started_at_estimate):
    est = make_estimator("parametric")
    acc = StreamAccumulator(sim.sites, centroid_frame(sim.sites), est,
                            AccumulatorConfig(close_after_s=120.0, forget_s=120.0))
    _stream(acc, sim)
    a, b = acc.finish(), started_at_estimate[1]
    # less information kept: larger covariance for every valid radar
    for x, y in zip(a.biases, b.biases):
        if x.valid and y.valid:
            assert np.trace(np.asarray(x.covariance).reshape(4, 4)) > np.trace(np.asarray(y.covariance).reshape(4, 4))


def test_a_radar_without_a_valid_estimate_locks_no_aircraft_out(sim):
    """The per-aircraft test against the current estimate holds it exact; while a radar has
    no valid estimate it sits at zero there. With one radar valid and the others not (a
    demo run with an early, short run), every aircraft they see failed against their true
    biases: none accumulated, the final estimate invalid. Until every radar is valid the
    aircraft are tested among themselves instead."""
    est = make_estimator("parametric")
    acc = StreamAccumulator(sim.sites, centroid_frame(sim.sites), est, AccumulatorConfig(close_after_s=120.0))
    plots = sim.plots.select(sim.plots.truth_id >= 0)
    cols, radar = _rows(plots, np.ones(len(plots), bool))
    acc.add([s.radar_id for s in sim.sites], radar, cols)
    m = len(sim.sites)
    acc.current = np.zeros((m, 4))
    acc.current_sigma = np.full((m, 4), np.inf)
    acc.current_sigma[0] = 1.0                    # radar 0 "valid" at zero bias, the others not
    live = acc.finish()
    n_aircraft = len(np.unique(plots.truth_id))
    assert acc.closed >= 0.8 * n_aircraft, (acc.closed, acc.rejected, n_aircraft)
    ref = _offline(sim, plots)
    for a, b in zip(live.biases, ref.biases):
        assert a.valid and b.valid, a.radar_id
        sig = np.sqrt(np.diag(np.asarray(b.covariance).reshape(4, 4)))
        ok = sig > 0
        assert np.all(np.abs(a.vector() - b.vector())[ok] < 1.0 * sig[ok]), (a.radar_id, (a.vector() - b.vector()) / sig)



def test_pressure_altitudes_lock_no_aircraft_out():
    """With pressure altitudes the estimate carries the altitude nuisance (hundreds of metres
    between reported and true height); each closing aircraft is tested against the current
    estimate, and that test held the nuisance at the estimate's, zero while the altitude
    model is still decided exact: on a 3-h bag of five radars (three primary) 192 of 239
    aircraft were rejected and the final estimate was 6.1 sigma from the batch fit. The
    nuisance is profiled out per aircraft: few rejected, the batch fit's estimate within 0.3
    of its sigma."""
    import copy
    from radar_bias.sim.scenario import AltitudeConfig, load_scenario
    from radar_bias.sim.simulation import simulate
    from _tracking_fixture import SMALL
    cfg = copy.deepcopy(load_scenario(SMALL))
    cfg.altitude = AltitudeConfig(reported="pressure", qnh_hpa=1028.0, isa_deviation_k=12.0,
                                  geoid_undulation_m=45.0)
    psim = simulate(cfg, seed=3)
    est = make_estimator("parametric")
    acc = StreamAccumulator(psim.sites, centroid_frame(psim.sites), est, AccumulatorConfig(close_after_s=120.0))
    plots, _, _ = _stream(acc, psim)
    live = acc.finish()
    ref = _offline(psim, plots)
    assert ref.info["altitude_model"]["model"] != "exact", ref.info["altitude_model"]
    n_aircraft = len(np.unique(plots.truth_id))
    assert acc.rejected <= 0.1 * n_aircraft, (acc.closed, acc.rejected, n_aircraft)
    for a, b in zip(live.biases, ref.biases):
        assert a.valid and b.valid, a.radar_id
        sig = np.sqrt(np.diag(np.asarray(b.covariance).reshape(4, 4)))
        ok = sig > 0
        assert np.all(np.abs(a.vector() - b.vector())[ok] < 0.3 * sig[ok]), (a.radar_id, a.vector(), b.vector())


def test_a_mis_associated_aircraft_does_not_move_the_live_estimate(sim):
    """The live aircraft test holds the reference with its covariance (not exact): it must
    still keep a target swap out. Half of C_PSR's plots of one aircraft replaced by a
    neighbour's 2.5 km further out and 0.6 deg to the side (as the offline defence test):
    the live final estimate stays within one sigma of the clean stream's batch fit."""
    from types import SimpleNamespace
    p = sim.plots.select(sim.plots.truth_id >= 0)
    bad, _, _ = swap_targets(p, radar=2)          # C_PSR
    est = make_estimator("parametric")
    acc = StreamAccumulator(sim.sites, centroid_frame(sim.sites), est, AccumulatorConfig(close_after_s=120.0))
    _stream(acc, SimpleNamespace(sites=sim.sites, plots=bad))
    live = acc.finish()
    clean = _offline(sim, p)
    for a, b in zip(live.biases, clean.biases):
        assert a.valid, a.radar_id
        sig = np.sqrt(np.diag(np.asarray(b.covariance).reshape(4, 4)))
        ok = sig > 0
        assert np.all(np.abs(a.vector() - b.vector())[ok] < sig[ok]), (a.radar_id, a.vector(), b.vector())


def test_a_step_behind_the_stream_fits_only_the_closing_aircraft(sim, started_at_estimate):
    """The node behind the stream (``open_refresh_due`` false) steps without refitting open
    aircraft: each step then fits exactly the aircraft it closes, open ones enter with the
    contributions they had (none here: they were never refreshed), and the final estimate,
    made of the closes alone, is the default one's to a small fraction of sigma."""
    from radar_bias.estimators.live.accumulate import open_refresh_due
    assert open_refresh_due(50.0, 30.0) and not open_refresh_due(61.0, 30.0)
    acc = StreamAccumulator(sim.sites, centroid_frame(sim.sites), make_estimator("parametric"),
                            AccumulatorConfig(close_after_s=120.0))
    infos = []
    _, _, fits = _stream(acc, sim, refresh_open=False, infos=infos)
    assert all(f == n for f, (_, n) in zip(fits, infos)), list(zip(fits, [n for _, n in infos]))
    assert sum(i["open_refits_skipped"] for i, _ in infos) > 0
    assert all(i["open_aircraft"] == 0 for i, _ in infos)
    live = acc.finish()
    _, ref = started_at_estimate
    assert acc.closed > 10
    for a, b in zip(live.biases, ref.biases):
        assert a.valid == b.valid
        sig = np.sqrt(np.diag(np.asarray(b.covariance).reshape(4, 4)))
        ok = sig > 0
        assert np.all(np.abs(a.vector() - b.vector())[ok] < 0.1 * sig[ok]), a.radar_id


def _stream_with_late_radar(acc, sim, late_radar, delay_s, piece_s=60.0):
    """The stream with the rows of ``late_radar`` arriving ``delay_s`` (data time) after the
    others' of the same time (as a tracker fed by an association that took that radar
    late)."""
    plots = _repeated(sim, 1)
    ids = [s.radar_id for s in sim.sites]
    arrival = plots.time_s + np.where(plots.radar == late_radar, delay_s, 0.0)
    for a in np.arange(arrival.min(), arrival.max() + piece_s, piece_s):
        sel = (arrival >= a) & (arrival < a + piece_s)
        if sel.any():
            cols, radar = _rows(plots, sel)
            acc.add(ids, radar, cols)
            acc.step()
    return plots


def test_a_radar_late_in_the_stream_splits_no_aircraft(sim):
    """Aircraft close when the stream is complete close_after_s past their newest row: the
    newest row of the slowest radar, not of all. A radar whose rows come 300 s late, with
    close_after_s 120: with the newest row of all as the clock (here: radar_silent_s 100,
    so the late radar does not pace) aircraft close before that radar's rows come and are
    closed again with them; paced by the slowest radar none is, its plots count in the
    sums as in the stream in time order, and the final estimate is that stream's."""
    late = 2
    runs = {}
    for name, delay, silent in (("in_order", 0.0, 1800.0), ("late", 300.0, 1800.0),
                                ("late_unpaced", 300.0, 100.0)):
        acc = StreamAccumulator(sim.sites, centroid_frame(sim.sites), make_estimator("parametric"),
                                AccumulatorConfig(close_after_s=120.0, radar_silent_s=silent))
        _stream_with_late_radar(acc, sim, late, delay)
        runs[name] = (acc, acc.finish())
    (a0, r0), (a1, r1), (a2, _) = runs["in_order"], runs["late"], runs["late_unpaced"]
    assert a0.reclosed == 0 and a1.reclosed == 0, (a0.reclosed, a1.reclosed)
    # the fault the clock removes: the aircraft the late radar sees (18 of 40 here) split
    assert a2.reclosed >= 0.25 * a0.closed, (a2.reclosed, a0.closed)
    assert r1.info["reclosed_aircraft"] == 0
    assert a1.used[late] >= 0.95 * a0.used[late], (a1.used, a0.used)
    assert a1.closed >= a0.closed - 1, (a1.closed, a0.closed)
    for x, y in zip(r1.biases, r0.biases):
        assert x.valid == y.valid, x.radar_id
        sig = np.sqrt(np.diag(np.asarray(y.covariance).reshape(4, 4)))
        ok = sig > 0
        assert np.all(np.abs(x.vector() - y.vector())[ok] < 0.3 * sig[ok]), (x.radar_id, (x.vector() - y.vector()) / sig)


def test_a_radar_silent_for_radar_silent_s_holds_no_aircraft_open(sim):
    """A radar out of service no longer paces the closes once it is radar_silent_s behind
    the newest row: the other radars' aircraft close and their rows go."""
    acc = StreamAccumulator(sim.sites, centroid_frame(sim.sites), make_estimator("parametric"),
                            AccumulatorConfig(close_after_s=120.0, radar_silent_s=200.0))
    plots = _repeated(sim, 2)
    t = plots.time_s
    dead = 2
    t_dead = t.min() + 60.0
    keep = (plots.radar != dead) | (t < t_dead)
    ids = [s.radar_id for s in sim.sites]
    for a in np.arange(t.min(), t.max() + 60.0, 60.0):
        sel = keep & (t >= a) & (t < a + 60.0)
        if sel.any():
            cols, radar = _rows(plots, sel)
            acc.add(ids, radar, cols)
            acc.step()
    assert acc.complete_until() > t.max() - 60.0
    assert acc.closed > 10
    assert acc.held_rows() < 0.5 * int(keep.sum())
