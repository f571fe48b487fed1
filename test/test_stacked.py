"""Per-aircraft problems stacked (estimators.stacked) against each problem alone and
against a straightforward dense Gauss-Newton step, on per-aircraft problems of a simulated
scenario with primary and secondary radars (with and without the altitude nuisance, of
different sizes in one stack)."""
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from radar_bias.estimators.base import (SiteFrames, TrackBiasProblem, TrajectoryModelConfig,
                                        centroid_frame, overlap_mask, segment_tracks)
from radar_bias.estimators.normal import prior_band
from radar_bias.estimators.stacked import StackedProblems, block_diagonal, solve_stacked
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate

REPO = Path(__file__).resolve().parents[1]
EST = [0, 1, 2, 3]


@pytest.fixture(scope="module")
def scenario():
    cfg = load_scenario(REPO / "config" / "scenarios" / "small.yaml")
    cfg.duration_s = 900.0
    return simulate(cfg, seed=3)


def _problems(sc, n_aircraft=5):
    """Per-aircraft problems as the parametric method builds them (plots in overlap, radars
    with >= 10 plots); the second without the altitude nuisance, the third cut to half its
    span; prior centred at the start, nuisance held."""
    geo = SiteFrames(sc.sites, centroid_frame(sc.sites))
    aid = sc.plots.truth_id
    segment = segment_tracks(aid, sc.plots.time_s, 60.0)
    keep = overlap_mask(sc.plots, aid, 30.0)
    probs = []
    for a in np.unique(aid[keep]):
        rows = np.flatnonzero(keep & (aid == a))
        counts = np.bincount(sc.plots.radar[rows], minlength=len(sc.sites))
        if (counts >= 10).sum() < 2:
            continue
        rows = rows[(counts >= 10)[sc.plots.radar[rows]]]
        k = len(probs)
        if k == 2:
            t = sc.plots.time_s[rows]
            rows = rows[t <= t.min() + 0.5 * np.ptp(t)]
        prob = TrackBiasProblem(geo, sc.plots.select(rows), segment[rows], EST, TrajectoryModelConfig(),
                                n_alt=0 if k == 1 else 2)
        probs.append(prob)
        if len(probs) == n_aircraft:
            break
    starts = []
    for k, prob in enumerate(probs):
        x0 = prob.initial_state()
        # a start off zero biases (gain and time terms then matter)
        pattern = (k + np.arange(prob.n_radar_bias)) % 3 - 1.0
        x0[prob.n_traj:prob.n_traj + prob.n_radar_bias] += \
            np.tile([5.0, 2e-5, 1e-4, 0.02], prob.radar_slots.size) * pattern
        prob.prior_centre = x0[prob.n_traj:].copy()
        prob.hold_nuisance = True
        starts.append(x0)
    assert len({p.n_bias for p in probs}) > 1 and {p.n_alt for p in probs} == {0, 2}
    return probs, starts


def test_stacked_solve_equals_each_problem_alone(scenario):
    probs, starts = _problems(scenario)
    together = solve_stacked(probs, starts, max_iterations=15)
    for prob, x0, (x, res) in zip(probs, starts, together):
        x1, res1 = solve_stacked([prob], [x0], max_iterations=15)[0]
        assert res["iterations"] == res1["iterations"] and res["converged"] == res1["converged"]
        scale = np.abs(x1).max()
        assert np.abs(x - x1).max() <= 1e-9 * scale
        np.testing.assert_allclose(res["information"], res1["information"], rtol=1e-8,
                                   atol=1e-10 * np.abs(res1["information"]).max())
        np.testing.assert_allclose(res["eta"], res1["eta"], rtol=1e-7, atol=1e-9 * np.abs(res1["eta"]).max())
        np.testing.assert_allclose(res["plot_residuals"], prob.plot_residuals(x), rtol=1e-9, atol=1e-12)
        # TrackBiasProblem.solve is the stack of one
        x2, res2 = prob.solve(x0)
        np.testing.assert_array_equal(x2, x1)


def test_initial_states_equal_each_problem_alone(scenario):
    probs, _ = _problems(scenario)
    biases = np.zeros((len(scenario.sites), 4))
    biases[:, 0] = [30.0, -20.0, 10.0][:len(scenario.sites)]
    stacked = StackedProblems(probs).initial_states(biases, np.array([15.0, 2.0]))
    for prob, x in zip(probs, stacked):
        alone = prob.initial_state(biases, np.array([15.0, 2.0]))
        np.testing.assert_allclose(x, alone, rtol=1e-12, atol=1e-9)


def test_stacked_jacobian_matches_finite_differences(scenario):
    probs, starts = _problems(scenario, n_aircraft=3)
    stack = StackedProblems(probs)
    ctrl, xb = stack.pack(starts)
    f, f_prior, jac = stack.linearise(ctrl, xb)
    jt, _ = jac.to_sparse()
    rng = np.random.default_rng(1)
    # steps of ~1 m, 1e-7, 1e-7 rad, 0.05 s (a time step well above the rounding of the
    # epoch times, ~4e-7 s)
    unit = np.tile(np.array([1.0, 1e-7, 1e-7, 0.05]), stack.width)[:stack.width]
    dc = rng.normal(size=ctrl.size)
    db = rng.normal(size=xb.shape) * unit
    db[np.arange(stack.width)[None, :] >= stack.n_radar_bias[:, None]] = 0.0   # held nuisance
    fp, fpp, _ = stack.residuals(ctrl + dc, xb + db)
    fm, fmm, _ = stack.residuals(ctrl - dc, xb - db)
    numeric = np.concatenate([(fp - fm).ravel(), fpp - fmm]) / 2.0
    # problem p's bias j moves its own plots through column j of J_b (local columns)
    bias_part = np.einsum("nml,nl->nm", jac.g, db[stack.owner[:, None], jac.col]).ravel()
    analytic = jt @ dc + np.concatenate([bias_part, np.zeros(f_prior.size)])
    assert np.abs(numeric - analytic).max() <= 1e-4 * np.abs(analytic).max()


def _dense_gauss_newton_step(prob, x):
    """The straightforward iteration: J (all unknowns, dense) from the sparse Jacobian, the
    held nuisance left out, (J^T J + P0) dx = -(J^T f + P0 (b - c)); the bias step scaled
    back into the trust region and the track step re-solved for it
    (A dc = -(g_t + B db)); the step halved until the cost does not rise."""
    f, jt, jb = prob.evaluate(x)
    j = np.hstack([jt.toarray(), jb.toarray()])
    nt = prob.n_traj
    free = np.concatenate([np.ones(nt, bool), prob.free_bias])
    p0 = np.zeros((j.shape[1], j.shape[1]))
    p0[nt:, nt:] = prob.prior_precision
    grad = j.T @ f + p0[:, nt:] @ (x[nt:] - prob.prior_centre)
    normal = j.T @ j + p0
    dx = np.zeros(x.size)
    dx[free] = np.linalg.solve(normal[np.ix_(free, free)], -grad[free])
    over = np.max(np.abs(dx[nt:]) / prob.trust_radius())
    if over > 1.0:
        dx[nt:] /= over
        dx[:nt] = np.linalg.solve(normal[:nt, :nt], -(grad[:nt] + normal[:nt, nt:] @ dx[nt:]))
    lam = 1.0
    while prob.cost(x + lam * dx) > prob.cost(x):
        lam *= 0.5
    return lam * dx


def test_one_stacked_iteration_is_the_dense_gauss_newton_step(scenario):
    probs, starts = _problems(scenario, n_aircraft=4)
    out = solve_stacked(probs, starts, max_iterations=1)
    for prob, x0, (x, res) in zip(probs, starts, out):
        dx = _dense_gauss_newton_step(prob, x0)
        step = x - x0
        nt = prob.n_traj
        for part in (slice(0, nt), slice(nt, None)):
            np.testing.assert_allclose(step[part], dx[part], rtol=0, atol=1e-6 * np.abs(dx[part]).max())
        # the reported information: the Schur complement of J^T J at x, dense
        f, jt, jb = prob.evaluate(x)
        j = np.hstack([jt.toarray(), jb.toarray()])
        normal = j.T @ j
        a, b, c = normal[:nt, :nt], normal[:nt, nt:], normal[nt:, nt:]
        s = c - b.T @ np.linalg.solve(a, b)
        np.testing.assert_allclose(res["information"], s, rtol=1e-6, atol=1e-8 * np.abs(s).max())
        g_s = jb.T @ f - b.T @ np.linalg.solve(a, jt.T @ f)
        np.testing.assert_allclose(res["gradient"], g_s, rtol=1e-6, atol=1e-8 * np.abs(g_s).max())


def test_block_diagonal_prior_band_and_second_difference(scenario):
    probs, _ = _problems(scenario, n_aircraft=3)
    mats = [p.accel_rows for p in probs]
    np.testing.assert_array_equal(block_diagonal(mats).toarray(), sp.block_diag(mats).toarray())
    for p in probs:
        d1 = p.traj.second_difference()
        np.testing.assert_array_equal(p.traj.second_difference(coordinates=3).toarray(),
                                      sp.kron(d1, sp.identity(3)).toarray())
        ab = prior_band(p.accel_rows, p.n_traj, 11)
        ptp = (p.accel_rows.T @ p.accel_rows).toarray()
        for o in range(12):
            np.testing.assert_allclose(ab[o, :p.n_traj - o], np.diag(ptp, -o), rtol=1e-12, atol=0)
    # rows of unequal length take the sparse product
    m = sp.csr_matrix(np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 3.0]]))
    np.testing.assert_allclose(prior_band(m, 3, 2), [[1.0, 4.0, 9.0], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def test_a_subset_keeps_the_width_of_the_whole_stack(scenario):
    # once the widest problems have stopped, the rest is stacked with the same columns
    probs, starts = _problems(scenario, n_aircraft=3)
    narrow = [k for k, p in enumerate(probs) if p.n_bias < max(q.n_bias for q in probs)]
    k = narrow[0]
    width = max(p.n_bias for p in probs)
    own, wide = StackedProblems([probs[k]]), StackedProblems([probs[k]], width=width)
    s0, g0, *_ = own.reduced_normal(*own.pack([starts[k]]))
    s1, g1, *_ = wide.reduced_normal(*wide.pack([starts[k]]))
    nb = probs[k].n_bias
    np.testing.assert_array_equal(s1[:, :nb, :nb], s0)
    np.testing.assert_array_equal(g1[:, :nb], g0)
    assert not s1[:, nb:].any() and not s1[:, :, nb:].any() and not g1[:, nb:].any()
    with pytest.raises(ValueError):
        StackedProblems(probs, width=nb - 1)


def test_selected_residuals_equal_the_sub_stack_evaluated(scenario):
    probs, starts = _problems(scenario, n_aircraft=4)
    stack = StackedProblems(probs)
    full = stack.residuals(*stack.pack(starts))
    keep = np.array([True, False, True, True])
    sub = StackedProblems([p for p, k in zip(probs, keep) if k], stack.width)
    direct = sub.residuals(*sub.pack([x for x, k in zip(starts, keep) if k]))
    picked = stack.select_residuals(full, keep, sub)
    np.testing.assert_array_equal(picked[0], direct[0])
    np.testing.assert_array_equal(picked[1], direct[1])
    for a, b in zip(picked[2], direct[2]):
        np.testing.assert_array_equal(a, b)
