"""The banded normal equations (estimators.normal) against the sparse Jacobian products
they replace, on a simulated problem with primary and secondary radars, several track
segments and both spline degrees."""
from pathlib import Path

import numpy as np
import pytest

from radar_bias.estimators.base import (SiteFrames, TrackBiasProblem, TrajectoryModelConfig,
                                        centroid_frame, segment_tracks)
from radar_bias.estimators.normal import BandedCholesky, normal_equations, reduced_normal
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scenario():
    cfg = load_scenario(REPO / "config" / "scenarios" / "small.yaml")
    cfg.duration_s = 300.0
    return simulate(cfg, seed=2)


def _problem(sc, degree, n_aircraft=4):
    ids = np.unique(sc.plots.truth_id[sc.plots.truth_id >= 0])[:n_aircraft]
    keep = np.isin(sc.plots.truth_id, ids)
    plots = sc.plots.select(keep)
    geo = SiteFrames(sc.sites, centroid_frame(sc.sites))
    seg = segment_tracks(plots.truth_id, plots.time_s, 60.0)
    prob = TrackBiasProblem(geo, plots, seg, [0, 1, 2, 3], TrajectoryModelConfig(spline_degree=degree))
    x = prob.initial_state()
    x[prob.n_traj:] += 1e-3 * np.arange(prob.n_bias)      # not at zero biases: gain, time terms
    return prob, x


def _dense_lower(ab, n):
    out = np.zeros((n, n))
    for o in range(ab.shape[0]):
        i = np.arange(o, n)
        out[i, i - o] = ab[o, :n - o]
    return out


@pytest.mark.parametrize("degree", [1, 3])
def test_blocks_equal_the_sparse_products(scenario, degree):
    prob, x = _problem(scenario, degree)
    f, f_prior, jac = prob.linearise(x)
    fvec, jt, jb = prob.evaluate(x)
    assert np.allclose(fvec, np.concatenate([f.ravel(), f_prior]))
    ab, bmat, cmat, g_t, g_b = normal_equations(jac, f, f_prior)
    a = (jt.T @ jt).toarray()
    scale = np.abs(a).max()
    assert np.abs(_dense_lower(ab, prob.n_traj) - np.tril(a)).max() <= 1e-12 * scale
    assert np.allclose(bmat, (jt.T @ jb).toarray(), rtol=0, atol=1e-12 * np.abs(bmat).max())
    assert np.allclose(cmat, (jb.T @ jb).toarray(), rtol=1e-12, atol=0)
    assert np.allclose(g_t, jt.T @ fvec, rtol=0, atol=1e-12 * np.abs(g_t).max())
    assert np.allclose(g_b, jb.T @ fvec, rtol=1e-12, atol=0)
    # the Schur complement and the reduced gradient as the sparse LU path gives them
    s, g_s, chol, ainv_b, *_ = reduced_normal(jac, f, f_prior)
    s0, g0, *_ = prob.reduced_normal(x, fvec, jt, jb)
    assert np.allclose(s, s0, rtol=1e-9, atol=1e-9 * np.abs(s0).max())
    assert np.allclose(g_s, g0, rtol=1e-9, atol=1e-9 * np.abs(g0).max())
    # the factor solves A
    rhs = np.random.default_rng(0).normal(size=prob.n_traj)
    sol = chol.solve(rhs)
    assert np.allclose(a @ sol, rhs, atol=1e-8 * np.abs(rhs).max())


def test_banded_cholesky_empty_and_matrix_rhs():
    ab = np.array([[4.0, 5.0, 6.0], [1.0, 1.0, 0.0]])
    dense = _dense_lower(ab, 3)
    dense = dense + np.tril(dense, -1).T
    chol = BandedCholesky(ab, ridge=0.0)
    rhs = np.arange(6.0).reshape(3, 2)
    assert np.allclose(dense @ chol.solve(rhs), rhs)
    assert BandedCholesky(np.zeros((2, 0))).solve(np.zeros(0)).shape == (0,)
