"""Report figures and the misalignment measure (small.yaml, fixed seed)."""
import json

import numpy as np
import pytest

from radar_bias.evaluation import evaluation as ev
from radar_bias.evaluation import report
from radar_bias.io.bag import write_scenario_bag
from radar_bias.sim.scenario_bag import read_scenario_bag as read_bag
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate

from _fake_record import write_fake_record


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    cfg = load_scenario("config/scenarios/small.yaml")
    path = tmp_path_factory.mktemp("small") / "bag"
    write_scenario_bag(path, simulate(cfg, seed=7), seed=7)
    bag = read_bag(path)
    return path, bag, ev.run_tracking(bag.sites, bag.plots)


def test_systematic_misalignment_of_a_known_offset():
    # two radars on one straight track; the slow one displaced by a constant vector
    rng = np.random.default_rng(3)
    offset = np.array([300.0, -200.0])
    sigma = 50.0
    t_fast = np.arange(0.0, 1200.0, 4.0)
    t_slow = np.arange(1.0, 1200.0, 8.0)
    vel = np.array([200.0, 120.0])
    fast = t_fast[:, None] * vel + rng.normal(0, sigma, (len(t_fast), 2))
    slow = t_slow[:, None] * vel + offset + rng.normal(0, sigma, (len(t_slow), 2))

    class Site:
        def __init__(self, scan):
            self.scan_period_s = scan
    t = np.r_[t_fast, t_slow]
    enu = np.c_[np.r_[fast[:, 0], slow[:, 0]], np.r_[fast[:, 1], slow[:, 1]], np.zeros(len(t))]
    radar = np.r_[np.zeros(len(t_fast), int), np.ones(len(t_slow), int)]
    d, tk, ak, pk, pairs = ev.pair_differences([Site(4.0), Site(8.0)], t, enu, radar,
                                               np.zeros(len(t), int))
    assert pairs == [(0, 1)]
    assert len(d) >= len(t_slow) - 2
    chunk = np.floor(tk / 120.0).astype(int)
    value, n_chunks = ev.systematic_rms(d, chunk)
    # noise of d: slow plot sigma^2 + interpolated fast plot ((1-w)^2 + w^2) sigma^2 <= 2 sigma^2
    # per axis; the mean over N samples is off by sqrt(2 * 2 sigma^2 / N) at most (1 sigma)
    tol = 4 * np.sqrt(4 * sigma ** 2 / len(d))
    assert abs(value - np.hypot(*offset)) < tol
    rms = np.sqrt(np.mean(np.sum(d ** 2, axis=1)))
    assert rms > np.hypot(*offset)      # noise included


def test_misalignment_raw_vs_corrected(small):
    path, bag, tr = small
    raw = ev.misalignment(bag.sites, tr.plots, tr.aircraft_id, tr.frame)
    fixed = ev.misalignment(bag.sites, tr.plots, tr.aircraft_id, tr.frame, bag.truth_biases)
    # small.yaml: A +0.10 deg, B -0.12 deg, C +0.18 deg; pairs differ by >= 0.08 deg, i.e.
    # >= 140 m at 100 km, plus range offsets of 60..220 m apart: a raw misalignment well above
    # 100 m; the plot noise (40..60 m, 0.05..0.075 deg) is removed by the systematic measure
    assert raw.systematic_rms_m > 100.0
    assert fixed.systematic_rms_m < 0.1 * raw.systematic_rms_m
    # after the true correction only noise remains: per sample sigma_d^2 ~ sum of the two
    # plots' position variances; at <= 200 km each is <= (60 m)^2 + (200 km * 0.075 deg)^2
    worst = np.sqrt(2 * (60.0 ** 2 + (200e3 * np.radians(0.075)) ** 2))
    assert fixed.rms_m < worst
    assert raw.rms_m > fixed.rms_m
    assert set(raw.per_pair) == {"A/B", "A/C_PSR", "B/C_PSR"}


def test_correction_error_zero_for_truth(small):
    _, bag, tr = small
    ce = ev.correction_error(bag.sites, tr.plots, tr.aircraft_id, tr.frame, bag.truth_biases,
                             bag.truth_biases)
    assert ce["rms_m"] < 1e-6 and ce["plots"] > 0.9 * len(tr.plots) * 0.9
    zero = [ev.RadarBias(b.radar_id) for b in bag.truth_biases]
    ce0 = ev.correction_error(bag.sites, tr.plots, tr.aircraft_id, tr.frame, zero, bag.truth_biases)
    # uncorrected: at least the smallest range offset (60 m) everywhere
    assert ce0["median_m"] > 60.0


def test_report_figures_from_a_recording(small, tmp_path):
    path, bag, _ = small
    rec_path = tmp_path / "record"
    write_fake_record(path, rec_path, method="least-squares", updates=3)
    rec = ev.read_record(rec_path, bag.sites)
    assert len(rec.estimates) == 3 and len(rec.corrected) == len(bag.plots)
    out = tmp_path / "report"
    s = report.build_report(out, bag, rec.estimates.final(), "least-squares", rec.estimates,
                            rec.corrected, crlb_points=2, log=lambda _: None)
    for name in ("tracks", "convergence", "misalignment"):
        f = out / s["figures"][name]
        assert f.stat().st_size > 10_000
    md = (out / "report.md").read_text()
    assert "tracks.png" in md and "convergence.png" in md and "Misalignment" in md
    assert json.loads((out / "report.json").read_text())["estimate_messages"] == 3
    m = s["misalignment"]
    assert m["corrected_final"]["systematic_rms_m"] < 0.2 * m["raw"]["systematic_rms_m"]
    # the pipeline output is corrected from the first estimate on (after a third of the data)
    assert m["pipeline_output"]["systematic_rms_m"] < m["raw"]["systematic_rms_m"]
    assert s["matched_corrected_plots"] > 0.99
    # the zoomed aircraft is seen by at least two radars
    assert len(s["track_window"]["radars"]) >= 2
    # estimates within 5 CRLB sigma (least squares is near the bound on this traffic)
    ratios = [r["ratio"] for r in s["rows"] if np.isfinite(r["ratio"])]
    assert len(ratios) == 12 and max(abs(x) for x in ratios) < 5.0
    # monitoring: without /diagnostics in the recording, the status from the final estimate
    # against the EUROCONTROL limits (B: range offset -120 m over 100 m; C_PSR: 0.18 deg over 0.1)
    mon = {r["radar_id"]: r for r in s["monitoring"]}
    assert mon["B"]["level"] == "WARN" and "range_offset_m" in mon["B"]["message"]
    assert mon["C_PSR"]["level"] == "WARN" and "azimuth_offset_rad" in mon["C_PSR"]["message"]
    assert "## Monitoring" in md and "|bias| / limit" in md


def test_report_bound_has_the_altitude_nuisance_of_the_estimator(tmp_path):
    """Pressure altitudes of a warm high-pressure day (QNH 1030 hPa, ISA + 12 K): the
    estimator fits the day's (a, dT) and its node puts them on /diagnostics; the report's
    CRLB from that status is the one ``radar-bias evaluate`` computes (``nuisance_of``), not
    the exact-height bound."""
    import copy
    from radar_bias.estimators.altitude import nuisance_status_values
    cfg = copy.deepcopy(load_scenario("config/scenarios/small.yaml"))
    cfg.altitude.reported = "pressure"
    cfg.altitude.qnh_hpa, cfg.altitude.isa_deviation_k, cfg.altitude.geoid_undulation_m = 1030.0, 12.0, 45.0
    path = tmp_path / "bag"
    write_scenario_bag(path, simulate(cfg, seed=11), seed=11)
    bag = read_bag(path)
    tracked = ev.run_tracking(bag.sites, bag.plots)
    result, bound, config = ev.estimate_on_tracked(bag.sites, tracked, "least-squares")
    alt = result.info["altitude_model"]
    assert alt["model"] == "pressure", alt
    statuses = {report.ESTIMATOR_STATUS: (0, "3 radars estimated", nuisance_status_values(alt))}
    s = report.build_report(tmp_path / "report", bag, result.biases, "least-squares",
                            statuses=statuses, log=lambda _: None)
    got = np.array([r["crlb"] for r in s["rows"]])
    want = np.array([bound.sigma_of(r["radar_id"])[r["parameter"]] for r in s["rows"]])
    assert np.all(want > 0)
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # what the report gave before: the bound with the altitudes taken as exact heights
    exact = ev.bound_for(bag.sites, tracked, config, result.biases)
    plain = np.array([exact.sigma_of(r["radar_id"])[r["parameter"]] for r in s["rows"]])
    assert np.max(np.abs(plain / want - 1.0)) > 0.05, plain / want


def test_report_monitoring_shows_the_recorded_statuses(small):
    path, bag, _ = small
    statuses = {"radar_bias/estimator/A": (2, "estimate rejected by the safety gate: range_offset_m = 5000 m "
                                               "outside the plausible bound", {"gate": "rejected (bounds)",
                                                                                "change_state": "none"}),
                "radar_bias/corrector/A": (0, "correcting", {"estimate_age_s": "12.5"})}
    rows = {r["radar_id"]: r for r in report.monitoring_rows(["A", "B"], bag.truth_biases, statuses)}
    assert rows["A"]["level"] == "ERROR" and "safety gate" in rows["A"]["message"]
    assert rows["A"]["source"] == "/diagnostics" and rows["A"]["corrector_estimate_age_s"] == "12.5"
    assert rows["B"]["source"] == "final estimate"


def test_field_figure(tmp_path):
    east = np.linspace(-1e5, 1e5, 9)
    north = np.linspace(-5e4, 5e4, 5)
    e, n = np.meshgrid(east, north)
    tr = np.stack([50 + 1e-4 * e, -20 + 2e-4 * n])
    ta = np.radians(0.1) + 0 * tr
    p = report.field_figure(tmp_path / "f.png", ["A", "B"], east, north, tr + 3, tr, ta, ta,
                            np.ones_like(tr))
    assert p.stat().st_size > 10_000
