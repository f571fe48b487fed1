"""Issue 12, estimator side: primary radars through the tracking chain, mis-associated
aircraft, runaway estimates, pressure altitude, and the self-checks every estimator reports.

Fixed seeds; tolerances in CRLB sigmas (or the estimators' own sigmas)."""
import copy

import numpy as np
import pytest

from _estimator_checks import swap_targets, truth_matrix
from radar_bias.estimators import METHODS, EstimatorInput, make_estimator
from radar_bias.estimators.base import centroid_frame
from radar_bias.estimators.checks import RadarCheck, apply_checks
from radar_bias.evaluation.bound import crlb
from radar_bias.model.atmosphere import Atmosphere, height_per_isa_kelvin_m
from radar_bias.model.types import RadarBias
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate
from radar_bias.tracking.chain import track_plots

CHECK_KEYS = {"valid", "reason", "iterations", "step_sigma", "gradient_norm", "converged", "chi2",
              "dof", "chi2_dof", "condition_number", "covariance_scale", "rejected_plots",
              "rejected_aircraft"}


def _errors(result, truth, bound, est):
    """(error / CRLB sigma, error / own sigma) of every valid radar's estimated parameters."""
    z_crlb, z_own = [], []
    for i, b in enumerate(result.biases):
        if not b.valid:
            continue
        e = b.vector()[est] - truth[i, est]
        z_crlb.append(e / bound.sigma[i, est])
        z_own.append(e / np.sqrt(np.diag(b.covariance)[est]))
    return np.array(z_crlb), np.array(z_own)


@pytest.fixture(scope="module")
def small():
    return simulate(load_scenario("config/scenarios/small.yaml"), seed=11)


def test_default_with_south_primary_through_the_chain():
    """The issue's reproduction: default.yaml with SOUTH made primary, seed 1, plots through
    the tracking chain. Before the fixes SOUTH's range offset came out 923 m off with a
    sigma of 2 m; now every radar is valid, within 4 CRLB sigmas and 4 of its own sigmas."""
    cfg = load_scenario("config/scenarios/default.yaml")
    cfg = copy.deepcopy(cfg)
    next(r for r in cfg.radars if r.radar_id == "SOUTH").reports_altitude = False
    sc = simulate(cfg, seed=1)
    frame = centroid_frame(sc.sites)
    tracked = track_plots(sc.sites, sc.plots, frame=frame)
    order = np.lexsort((sc.plots.time_s, sc.plots.radar))      # the chain's row order
    est = make_estimator("parametric", {})
    res = est.estimate(EstimatorInput(sc.sites, tracked.plots, tracked.aircraft_id, frame=frame))
    bound = crlb(sc.sites, tracked.plots, tracked.plots.truth_id, frame=frame,
                 positions=frame.ecef_to_enu(sc.true_ecef[order]), biases=sc.true_biases)
    assert all(b.valid for b in res.biases), res.info["checks"]
    z_crlb, z_own = _errors(res, truth_matrix(sc.true_biases, True), bound, [0, 1, 2, 3])
    assert np.all(np.abs(z_crlb) < 4.0), z_crlb
    assert np.all(np.abs(z_own) < 4.0), z_own
    assert np.sqrt(np.mean(z_own ** 2)) < 1.6, z_own


def test_injected_mis_associated_aircraft_is_rejected(small):
    """Half of radar C_PSR's plots of one aircraft replaced by those of a neighbour 2.5 km
    further out and 0.6 deg to the side (a primary track that swapped targets, kept under
    the first aircraft's label): the defended fit rejects them (the plots or the aircraft)
    and stays within 4 CRLB sigmas, within one sigma of the estimate without the swap."""
    p = small.plots
    bad, into, swapped = swap_targets(p, radar=2)     # C_PSR
    data = EstimatorInput(small.sites, bad, p.truth_id)
    frame = data.frame
    bound = crlb(small.sites, p, p.truth_id, frame=frame,
                 positions=frame.ecef_to_enu(small.true_ecef), biases=small.true_biases)
    truth = truth_matrix(small.true_biases, True)
    res = make_estimator("parametric", {}).estimate(data)
    fused = next(a for a in res.info["per_aircraft"] if a["aircraft_id"] == into)
    assert fused["status"] != "used" or fused["rejected_plots"] >= 0.8 * swapped.size, fused
    z, _ = _errors(res, truth, bound, [0, 1, 2, 3])
    assert all(b.valid for b in res.biases)
    assert np.all(np.abs(z) < 4.0), z
    # as if the swap had not happened, to well within the noise
    clean = make_estimator("parametric", {}).estimate(EstimatorInput(small.sites, p, p.truth_id))
    for a, b in zip(res.biases, clean.biases):
        sig = np.sqrt(np.diag(b.covariance))
        assert np.all(np.abs(a.vector() - b.vector()) < sig), (a, b)
    # maximum likelihood starts from the defended parametric fit and keeps its rejections
    ml = make_estimator("maximum-likelihood", {}).estimate(data)
    z_ml, _ = _errors(ml, truth, bound, [0, 1, 2, 3])
    assert np.all(np.abs(z_ml) < 4.0), z_ml


def test_runaway_estimate_is_never_valid():
    """A solver that ran away (the issue's 12-radar network: range offsets to 54 km with
    sigmas below a metre) or did not converge is published invalid, with the reason."""
    class Cfg:
        max_abs_range_offset_m, max_abs_range_gain = 5000.0, 0.05
        max_abs_azimuth_offset_rad, max_abs_time_offset_s = np.radians(5.0), 30.0
        max_step_sigma, max_chi2_dof, max_condition_number = 0.2, 9.0, 1e8
    cov = np.diag([0.5 ** 2, 1e-12, 1e-10, 1e-6])
    biases = [RadarBias("FAR", 54000.0, -0.34, 0.0, 3.5, True, cov.copy()),
              RadarBias("STEP", 10.0, 0.0, 0.0, 0.0, True, cov.copy()),
              RadarBias("NOISY", 10.0, 0.0, 0.0, 0.0, True, cov.copy()),
              RadarBias("GOOD", 10.0, 1e-4, 1e-4, 0.01, True, cov.copy())]
    checks = [RadarCheck(), RadarCheck(step_sigma=3.0), RadarCheck(chi2=5000.0, dof=100.0),
              RadarCheck(chi2=100.0, dof=100.0)]
    out = apply_checks(biases, checks, Cfg, [0, 1, 2, 3])["checks"]
    assert not biases[0].valid and "implausible" in out["FAR"]["reason"]
    assert not biases[1].valid and "not converged" in out["STEP"]["reason"]
    assert not biases[2].valid and "chi2/dof" in out["NOISY"]["reason"]
    assert biases[3].valid and out["GOOD"]["reason"] == ""
    for b in biases[:3]:
        assert np.all(b.vector() == 0) and np.all(b.covariance == 0)


@pytest.mark.parametrize("method", ["parametric", "maximum-likelihood", "least-squares"])
def test_scrambled_association_is_not_confidently_wrong(small, method):
    """Aircraft labels shuffled between the radars (every association wrong): whatever
    comes out valid is within 5 of its own sigmas of the truth (here: nothing)."""
    p = small.plots
    rng = np.random.default_rng(3)
    label = p.truth_id.astype(np.int64).copy()
    for r in range(len(small.sites)):
        sel = (p.radar == r) & (label >= 0)
        ids = np.unique(label[sel])
        label[sel] = rng.permutation(ids)[np.searchsorted(ids, label[sel])]
    res = make_estimator(method, {}).estimate(EstimatorInput(small.sites, p, label))
    truth = truth_matrix(small.true_biases, True)
    for i, b in enumerate(res.biases):
        assert np.all(np.isfinite(b.vector()))
        if b.valid:
            sig = np.sqrt(np.diag(b.covariance))[[0, 1, 2, 3]]
            assert np.all(np.abs(b.vector() - truth[i]) < 5 * sig), (b, res.info["checks"][b.radar_id])


def _pressure_small(seed=11):
    cfg = copy.deepcopy(load_scenario("config/scenarios/small.yaml"))
    cfg.altitude.reported = "pressure"
    cfg.altitude.qnh_hpa, cfg.altitude.isa_deviation_k, cfg.altitude.geoid_undulation_m = 1030.0, 12.0, 45.0
    return simulate(cfg, seed=seed), cfg.altitude


@pytest.mark.parametrize("method", ["parametric", "least-squares"])
def test_pressure_altitude_and_exact_heights_both_right(small, method):
    """Pressure altitudes of a warm high-pressure day (QNH 1030 hPa, ISA + 12 K, geoid
    45 m: the heights ~+600 m off at cruise): the default fits the day and is within 4
    CRLB sigmas (the bound with the same nuisance); the day comes out within 4 of its
    sigmas. On exact heights the default takes them as they are. Taking the pressure
    altitudes as heights puts estimates beyond 4 sigmas."""
    sc, day = _pressure_small()
    frame = centroid_frame(sc.sites)
    data = EstimatorInput(sc.sites, sc.plots, sc.plots.truth_id, frame=frame)
    truth = truth_matrix(sc.true_biases, True)
    bound = crlb(sc.sites, sc.plots, sc.plots.truth_id, frame=frame,
                 positions=frame.ecef_to_enu(sc.true_ecef), biases=sc.true_biases,
                 altitude_nuisance=True)
    res = make_estimator(method, {}).estimate(data)
    alt = res.info["altitude_model"]
    assert alt["model"] == "pressure", alt
    atm = Atmosphere(day.qnh_hpa, day.isa_deviation_k, day.geoid_undulation_m)
    hp0 = atm.msl_pressure_altitude_m
    a_true = day.geoid_undulation_m - hp0 - day.isa_deviation_k * float(height_per_isa_kelvin_m(hp0))
    # the relation's geopotential-to-geometric part (z^2 / r0) is absorbed to ~1-3 m
    assert abs(alt["isa_deviation_k"] - day.isa_deviation_k) < 4 * alt["sigma_isa_deviation_k"] + 0.3, alt
    assert abs(alt["altitude_offset_m"] - a_true) < 4 * alt["sigma_altitude_offset_m"] + 10.0, (alt, a_true)
    z, _ = _errors(res, truth, bound, [0, 1, 2, 3])
    assert all(b.valid for b in res.biases)
    assert np.all(np.abs(z) < 4.0), z
    wrong = make_estimator(method, {"altitude_model": "geometric"}).estimate(data)
    z_wrong, _ = _errors(wrong, truth, bound, [0, 1, 2, 3])
    assert z_wrong.size == 0 or np.max(np.abs(z_wrong)) > 4.0, z_wrong
    # exact heights: taken as they are
    exact = make_estimator(method, {}).estimate(
        EstimatorInput(small.sites, small.plots, small.plots.truth_id))
    assert exact.info["altitude_model"]["model"] == "geometric", exact.info["altitude_model"]


@pytest.mark.parametrize("method", METHODS)
def test_every_estimator_reports_its_checks(small, method):
    res = make_estimator(method, {}).estimate(
        EstimatorInput(small.sites, small.plots, small.plots.truth_id))
    checks = res.info["checks"]
    assert set(checks) == {s.radar_id for s in small.sites}
    for b in res.biases:
        ck = checks[b.radar_id]
        assert CHECK_KEYS <= set(ck), set(ck) ^ CHECK_KEYS
        assert ck["valid"] == b.valid
        assert (ck["reason"] == "") == b.valid
        assert all(np.isfinite(v) for v in ck.values() if isinstance(v, float))
        if b.valid:
            assert ck["step_sigma"] <= 0.2 and ck["chi2_dof"] <= 9.0
    assert "altitude_model" in res.info
