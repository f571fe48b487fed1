"""Nonparametric estimator and the bias-field file format (fixed seeds).

Field accuracy is measured as in bench/bench_geometric_nonparam.py: RMS over the nodes a
radar supports of (estimated - true total bias), divided by the RMS of (true - its mean)
over the same nodes, pooled over radars. The physics-derived reference for that ratio is
the estimator's own bound: the same ratio for the standard deviations of its information
matrix (Cramer-Rao bound within its function space, from the radars' sigmas, scan periods
and the traffic seen; each smoothed row counts for the raw plots it stands for). The
pooled squared error is bound^2 * chi2_k / k with k the number of directions that carry
it; the weak common-displacement directions (shift, rotation, scale) dominate, so k = 3
is the conservative count, and the tolerance is the 99.9% point of sqrt(chi2_3 / 3)."""
import copy

import numpy as np
import pytest
from scipy.stats import chi2

from radar_bias.model.bias_field import BiasField, load_field, save_field
from radar_bias.model.geodesy import LocalFrame
from radar_bias.sim.scenario import BiasFieldConfig, load_scenario
from radar_bias.sim.simulation import simulate
from radar_bias.estimators import ESTIMATORS, EstimatorInput, make_estimator

from test_least_squares import SCENARIOS

import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from bench_geometric_nonparam import true_field_at_nodes  # noqa: E402

MIN_SUPPORT = 20.0
BOUND_FACTOR = float(np.sqrt(chi2.ppf(0.999, 3) / 3))   # module docstring
# small.yaml is 15 min of 40 aircraft: the function space its fields need (first harmonic,
# linear range term, no drift); the default space (3 harmonics, quadratic range, drift)
# has a bound of ~0.5 there, too loose for a test
SMALL_SPACE = {"azimuth_harmonics": 1, "range_degree": 1, "drift_degree": 0}


@pytest.fixture(scope="module")
def field_scenario():
    """small.yaml with smooth first-order Fourier fields on radars A and B."""
    cfg = copy.deepcopy(load_scenario(SCENARIOS / "small.yaml"))
    cfg.radars[0].bias.field = BiasFieldConfig(range_fourier_m=[[30.0, -20.0]],
                                               azimuth_fourier_rad=[[np.radians(0.03), 0.0]])
    cfg.radars[1].bias.field = BiasFieldConfig(range_fourier_m=[[-20.0, 25.0]],
                                               azimuth_fourier_rad=[[0.0, np.radians(-0.03)]])
    return simulate(cfg, seed=1)


def field_ratios(scn, result):
    """(error ratios, bound ratios), each (range, azimuth), pooled over radars."""
    field, sig = result.info["field"], result.info["field_sigma"]
    tr, ta = true_field_at_nodes(scn, field)
    err2, var2, bound2 = np.zeros(2), np.zeros(2), np.zeros(2)
    for i in range(len(field.radar_ids)):
        sup = field.support[i] >= MIN_SUPPORT
        for k, (est, true, s) in enumerate(((field.range_offset_m[i], tr[i], sig["range_offset_m"][i]),
                                            (field.azimuth_offset_rad[i], ta[i], sig["azimuth_offset_rad"][i]))):
            err2[k] += np.sum((est[sup] - true[sup]) ** 2)
            var2[k] += np.sum((true[sup] - true[sup].mean()) ** 2)
            bound2[k] += np.sum(s[sup] ** 2)
    return np.sqrt(err2 / var2), np.sqrt(bound2 / var2)


def test_registered():
    assert "nonparametric" in ESTIMATORS


@pytest.fixture(scope="module")
def field_result(field_scenario):
    scn = field_scenario
    data = EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame)
    return make_estimator("nonparametric", SMALL_SPACE).estimate(data)


def test_field_recovered_within_bound(field_scenario, field_result):
    """small.yaml fields: error within the estimator's own bound (x BOUND_FACTOR), and that
    bound itself well below the variation (the space is identifiable from 15 min of
    traffic; a non-identifiable space has a bound above 1)."""
    ratios, bound = field_ratios(field_scenario, field_result)
    assert np.all(bound <= 0.5), bound
    assert np.all(ratios <= BOUND_FACTOR * bound), (ratios, bound)


def test_field_target_field_yaml():
    """Issue 5 target on config/scenarios/field.yaml (default function space, seed 0):
    pooled field error <= 30% of the variation, and within the estimator's bound."""
    scn = simulate(load_scenario(SCENARIOS / "field.yaml"), seed=0)
    res = make_estimator("nonparametric").estimate(
        EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame))
    ratios, bound = field_ratios(scn, res)
    assert np.all(ratios <= 0.30), ratios
    assert np.all(ratios <= BOUND_FACTOR * bound), (ratios, bound)


def test_relative_time_offsets(field_scenario, field_result):
    """Time offsets relative to their mean (sum-zero convention) within 4 sigma."""
    truth = np.array([b.time_offset_s for b in field_scenario.true_biases])
    truth -= truth.mean()
    est = np.array([b.time_offset_s for b in field_result.biases])
    sd = np.array([np.sqrt(b.covariance[3, 3]) for b in field_result.biases])
    assert abs(est.sum()) < 1e-12
    assert np.all(np.abs(est - truth) <= 4 * sd + 1e-3), (est, truth, sd)


def test_harmonics_kept_only_where_the_data_call_for_them(field_result):
    """Radars A and B have first-harmonic fields of 20-30 m and 0.03 deg: their harmonic
    blocks pass the Wald test (15 min of traffic) and are kept; C_PSR has constant
    biases, so a block of it is kept only by a false alarm (probability 1% each)."""
    rep = field_result.info["harmonics"]
    for r in ("A", "B"):
        assert rep[r]["range"]["kept"] and rep[r]["azimuth"]["kept"], rep[r]
    assert not rep["C_PSR"]["range"]["kept"] and not rep["C_PSR"]["azimuth"]["kept"], rep["C_PSR"]


def test_constant_biases_recovered(field_result, field_scenario):
    """Radar C has no field: its mean equals dr + g * (mean range) within a few metres."""
    b = {x.radar_id: x for x in field_result.biases}
    c = b["C_PSR"]
    assert c.valid
    t = field_scenario.true_biases[2]
    mask = field_scenario.plots.radar == 2
    mean_range = np.mean(field_scenario.plots.range_m[mask])
    sd = np.sqrt(c.covariance[0, 0])
    # the mean field is a support-weighted mean over nodes, not over plots: allow the
    # gain's spread over the coverage (g * sigma of the range) besides K sigma
    spread = abs(t.range_gain) * np.std(field_scenario.plots.range_m[mask])
    assert abs(c.range_offset_m - (t.range_offset_m + t.range_gain * mean_range)) <= 4 * sd + spread + 15.0
    assert abs(c.azimuth_offset_rad - t.azimuth_offset_rad) <= np.radians(0.01)


def test_radar_without_overlap_is_invalid(field_scenario):
    scn = field_scenario
    air = scn.plots.truth_id.astype(np.int64).copy()
    c = (scn.plots.radar == 2) & (air >= 0)
    air[c] += 1_000_000
    res = make_estimator("nonparametric", SMALL_SPACE).estimate(
        EstimatorInput(scn.sites, scn.plots, air, scn.frame))
    b = {x.radar_id: x for x in res.biases}
    assert not b["C_PSR"].valid and b["C_PSR"].range_offset_m == 0.0
    assert b["A"].valid and b["B"].valid
    assert np.all(res.info["field"].support[2] == 0)
    assert np.all(res.info["field"].range_offset_m[2] == 0)


def test_field_file_round_trip(tmp_path):
    east, north = np.array([0.0, 1e4, 2e4]), np.array([-1e4, 0.0])
    ee, nn = np.meshgrid(east, north)
    rng_field = np.stack([2.0 + 1e-3 * ee + 2e-3 * nn, -ee * 0])
    az_field = np.stack([1e-8 * ee, 1e-8 * nn])
    f = BiasField(["R1", "R2"], LocalFrame(0.8, 0.04, 0.0), east, north, rng_field, az_field,
                  np.ones((2, 2, 3)))
    # bilinear interpolation is exact for a bilinear field; outside, clamped
    r, a = f.evaluate("R1", np.array([5e3, 1.5e4, 9e4]), np.array([-5e3, -2e3, 0.0]))
    assert np.allclose(r, [2.0 + 5.0 - 10.0, 2.0 + 15.0 - 4.0, 2.0 + 20.0])
    for name in ("f.npz", "f.json"):
        g = load_field(save_field(f, tmp_path / name))
        assert g.radar_ids == f.radar_ids and g.frame == f.frame
        for k in ("east_m", "north_m", "range_offset_m", "azimuth_offset_rad", "support"):
            assert np.array_equal(getattr(g, k), getattr(f, k))
    with pytest.raises(ValueError):
        BiasField.from_dict({"format": "something else"})


# --------------------------------------------------------------------------- robustness (issue 5)

def _own_tolerance(b, floor_m, range_m):
    """Error tolerance of a published estimate: 5 of its own sigmas plus the model-error
    floor the estimator assumes for every smoothed position (position_sigma_floor_m), in
    range, and that floor seen at the radar's typical range, in azimuth."""
    sd = np.sqrt(np.maximum(np.diag(b.covariance), 0.0))
    return 5 * sd[0] + floor_m, 5 * sd[2] + floor_m / range_m


def test_paris_adsb_no_exception_and_valid():
    """Regression: on paris-adsb.yaml (real ADS-B traffic, a primary radar) every seed used
    to raise 'array must not contain infs or NaNs'. Cause: the primary radar's smoothed
    track diverges where the aircraft passes close to the radar (unknown height dominates
    the geometry) and its rows sit up to hundreds of km from its own plots; plus grid rows
    interpolated through the cone of silence, where removing a range bias leaves no
    solution. Now: every radar valid, finite, within its own bound + the model floor."""
    scn = simulate(load_scenario(SCENARIOS / "paris-adsb.yaml"), seed=0)
    est = make_estimator("nonparametric")
    res = est.estimate(EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame))
    assert "failure" not in res.info
    for i, (b, t) in enumerate(zip(res.biases, scn.true_biases)):
        assert b.valid, b.radar_id
        assert np.all(np.isfinite(b.vector())) and np.all(np.isfinite(b.covariance))
        mean_range = float(np.mean(scn.plots.range_m[scn.plots.radar == i]))
        tol_r, tol_a = _own_tolerance(b, est.config.position_sigma_floor_m, mean_range)
        # the published line dr + g r, compared at the radar's mean range
        err_r = (b.range_offset_m + b.range_gain * mean_range) - (t.range_offset_m + t.range_gain * mean_range)
        assert abs(err_r) <= tol_r, (b.radar_id, err_r, tol_r)
        assert abs(b.azimuth_offset_rad - t.azimuth_offset_rad) <= tol_a, b.radar_id


def test_diverged_smoothed_rows_are_rejected(field_scenario):
    """Rows of a smoothed track moved 30 km away from their plots (a diverged smoother)
    are found exactly by consistent_smoothed_rows, and the estimate with them equals the
    clean one within its own sigma."""
    from radar_bias.estimators.nonparametric import consistent_smoothed_rows, smooth_by_aircraft
    scn = field_scenario
    data = EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame)
    clean = smooth_by_aircraft(data, 60.0)
    ok = consistent_smoothed_rows(clean, scn.plots, scn.sites, 6.0)
    # smoothing residuals are below the plot noise: the 6-sigma gate keeps ~all rows
    assert ok.mean() > 0.999
    bad = copy.deepcopy(clean)
    rows = np.flatnonzero(bad.radar == 2)[:200]          # part of the primary's tracks
    bad.enu[rows, 0] += 30e3
    bad.range_m[rows] += 30e3 * np.sin(bad.azimuth_rad[rows])
    bad.azimuth_rad[rows] = np.mod(bad.azimuth_rad[rows] + 0.2, 2 * np.pi)
    flagged = ~consistent_smoothed_rows(bad, scn.plots, scn.sites, 6.0)
    assert np.array_equal(np.flatnonzero(flagged & ok), rows)
    est = make_estimator("nonparametric", SMALL_SPACE)
    ref = est.estimate(EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame, smoothed=clean))
    got = est.estimate(EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame, smoothed=bad))
    for a, b in zip(ref.biases, got.biases):
        assert a.valid and b.valid
        sd = np.sqrt(np.diag(a.covariance))
        assert np.all(np.abs(a.vector() - b.vector()) <= sd), (a.radar_id, a.vector() - b.vector(), sd)


def test_gap_rows_are_not_measurements():
    """A grid row is kept only within max gap of a smoothed plot of its own track."""
    from types import SimpleNamespace
    from radar_bias.estimators.nonparametric import supported_grid_rows
    smoothed = SimpleNamespace(track_id=np.array([0, 0, 0, 1, 1]),
                               time_s=np.array([0.0, 4.0, 60.0, 0.0, 4.0]))
    grid = SimpleNamespace(track_id=np.array([0, 0, 0, 0, 1, 1]),
                           time_s=np.array([0.0, 5.0, 30.0, 57.0, 5.0, 30.0]),
                           radar=np.array([0, 0, 0, 0, 1, 1]))
    keep = supported_grid_rows(smoothed, grid, np.array([4.0, 4.0]))
    assert keep.tolist() == [True, True, False, True, True, False]


def test_numerical_failure_marks_radars_invalid(field_scenario, monkeypatch, caplog):
    """Guard at the entry: a non-finite system inside leaves every radar invalid with the
    reason logged and in info['failure'], never an exception or a NaN."""
    from radar_bias.estimators import nonparametric as npm
    scn = field_scenario
    monkeypatch.setattr(npm.NonparametricEstimator, "_lipschitz",
                        lambda self, layout, *a: np.full((layout.n, layout.n), np.nan))
    res = make_estimator("nonparametric", SMALL_SPACE).estimate(
        EstimatorInput(scn.sites, scn.plots, scn.plots.truth_id, scn.frame))
    assert "non-finite" in res.info["failure"]
    assert "numerical failure" in caplog.text
    for b in res.biases:
        assert not b.valid and np.all(b.vector() == 0) and np.all(np.isfinite(b.covariance))


def test_group_without_live_rows_is_finite():
    """A group whose rows all dropped out of a pass (zero weight) adds nothing."""
    from radar_bias.estimators.nonparametric import FieldLayout, NonparametricEstimator, PolarBasis
    layout = FieldLayout([PolarBasis(1, 1, 1e5), PolarBasis(1, 1, 1e5)])
    rng = np.random.default_rng(0)
    n = 6
    radar = np.array([0, 1, 0, 1, 0, 1])
    group = np.array([0, 0, 1, 1, 2, 2])
    sens = rng.normal(size=(n, 2, 3))
    y = rng.normal(size=(n, 2))
    weight = np.tile(np.eye(2), (n, 1, 1))
    weight[4:] = 0.0                                     # group 2 dead
    est = NonparametricEstimator()
    az = rng.uniform(0, 6, n)
    info, rhs = est._data_normal(layout, radar, np.full(n, 5e4), az, np.zeros(n), sens, y,
                                 weight, group, 3)
    info2, rhs2 = est._data_normal(layout, radar[:4], np.full(4, 5e4), az[:4], np.zeros(4),
                                   sens[:4], y[:4], weight[:4], group[:4], 2)
    assert np.all(np.isfinite(info)) and np.all(np.isfinite(rhs))
    assert np.allclose(info, info2) and np.allclose(rhs, rhs2)
