"""Independent track-bias problems evaluated and solved together (``StackedProblems``,
``solve_stacked``).

The parametric method fits every aircraft on its own (``TrackBiasProblem``: its track and
the biases of the radars that saw it). One aircraft of a 180-s block has ~80 plots, so each
of the ~50 numpy operations of a Gauss-Newton iteration costs its call overhead, not its
arithmetic (measured: 8.5 us per plot per ``normal_equations`` call at 80 plots). Here the
problems of one call are stacked: their per-plot arrays are concatenated, their control
points laid end to end and their bias vectors padded to a common width L,

    x_p = [c_p ; b_p]   ->   ctrl = [c_1 ; c_2 ; ...],   xb = [[b_1, 0...], [b_2, 0...], ...]  (P, L)

so that each operation covers the plots of every problem. Nothing couples the problems:

* residuals and Jacobian blocks are per plot (a plot reads its own problem's control points
  and bias row);
* the track block A = blockdiag(A_1, A_2, ...) is banded (segments never couple), factored
  once by one banded Cholesky, whose factor is blockdiag(chol A_p): the block of problem p
  only ever meets the zero couplings of the others (its ridge relative to its own
  diagonal, as alone);
* B_p = J_t,p^T J_b,p is stored compressed, rows of all problems, columns local to their
  problem (width L), so that A^-1 [B_1 ; B_2 ; ...] = [A_1^-1 B_1 ; A_2^-1 B_2 ; ...] is one
  banded solve; C_p, g_b,p are accumulated per problem (``estimators.normal``, ``owner``);
* the Schur complement per problem, S_p = C_p - B_p^T A_p^-1 B_p and
  g_S,p = g_b,p - (A_p^-1 B_p)^T g_t,p, is a batched matrix product over the rows of each
  problem padded to the longest;
* the bias step solves (S_p + P0_p) db_p = -(g_S,p + P0_p (b_p - c_p)) for every problem at
  once, entries a problem lacks (padding, a held nuisance) replaced by identity rows.

``solve_stacked`` runs ``TrackBiasProblem``'s Gauss-Newton (trust region, backtracking line
search, stopping rule) for every problem with that problem's own state: a problem stops
when its own rule says so and later iterations carry on with the rest, stacked anew (the
residuals of the last line search carried over, ``select_residuals``). The iterates of each
problem are the ones it would have alone, up to rounding (the sums are the same terms,
accumulated in the same order per problem). ``TrackBiasProblem.solve`` is the stack of one.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from radar_bias.model.geodesy import polar_jacobian, wrap_angle


def _segment_starts(sizes) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def block_diagonal(mats) -> sp.csr_matrix:
    """blockdiag(M_1, M_2, ...) of CSR matrices, by concatenating their CSR arrays (each
    block's column indices shifted past the previous blocks' columns)."""
    if len(mats) == 1:
        return mats[0]
    col_start = _segment_starts([m.shape[1] for m in mats])
    nnz_start = _segment_starts([m.nnz for m in mats])
    data = np.concatenate([m.data for m in mats])
    indices = np.concatenate([m.indices + c for m, c in zip(mats, col_start)])
    indptr = np.concatenate([m.indptr[:-1] + z for m, z in zip(mats, nnz_start)] + [nnz_start[-1:]])
    return sp.csr_matrix((data, indices, indptr),
                         shape=(sum(m.shape[0] for m in mats), int(col_start[-1])))


class StackedProblems:
    """The residuals, Jacobian blocks and reduced normal equations of the problems
    ``problems`` (``TrackBiasProblem`` sharing one geometry and estimated parameters) as
    one set of array operations (module docstring).

    State: ``ctrl`` (sum of the problems' n_traj,), their track unknowns end to end, and
    ``xb`` (P, L), row p the bias vector of problem p (radar biases, then the nuisance)
    padded with zeros to L = the largest n_bias (or ``width``, when given: a subset of
    problems keeping the columns of the whole set)."""

    def __init__(self, problems, width: int | None = None):
        from radar_bias.estimators.base import TrajectorySet
        from radar_bias.estimators.normal import band_width, prior_band
        self.problems = list(problems)
        first = self.problems[0]
        self.geometry, self.frame = first.geometry, first.frame
        self.estimated, self.n_est = first.estimated, first.n_est
        if any(p.geometry is not self.geometry or p.estimated != self.estimated for p in self.problems):
            raise ValueError("stacked problems must share their geometry and estimated parameters")
        n_problems = self.n_problems = len(self.problems)
        self.n_plots = np.array([p.n for p in self.problems], np.int64)
        self.plot_start = _segment_starts(self.n_plots)
        self.owner = np.repeat(np.arange(n_problems), self.n_plots)        # problem of each plot
        self.n_traj = np.array([p.n_traj for p in self.problems], np.int64)
        self.traj_start = _segment_starts(self.n_traj)
        self.n_bias = np.array([p.n_bias for p in self.problems], np.int64)
        self.n_radar_bias = np.array([p.n_radar_bias for p in self.problems], np.int64)
        self.n_alt = np.array([p.n_alt for p in self.problems], np.int64)
        self.width = int(self.n_bias.max()) if width is None else int(width)
        if self.n_bias.max() > self.width:
            raise ValueError("width below a problem's number of bias parameters")
        self.n_alt_max = int(self.n_alt.max()) if n_problems else 0

        def cat(get):
            return np.concatenate([get(p) for p in self.problems])

        self.time_s = cat(lambda p: p.plots.time_s)
        self.radar = cat(lambda p: p.plots.radar.astype(np.int64))
        self.range_m = cat(lambda p: p.plots.range_m)
        self.azimuth_rad = cat(lambda p: p.plots.azimuth_rad)
        self.sigma = cat(lambda p: p.sigma)
        self.has_alt = cat(lambda p: p.has_alt)
        self.z_alt = cat(lambda p: p.z_alt)
        self.alt_design = cat(lambda p: p.alt_design)
        self.alt_slope = cat(lambda p: p.alt_slope)
        self.fixed_rows = cat(lambda p: p.fixed[p.plots.radar])           # (n, 4)
        # each problem's segments after the previous problems' ones; control points likewise
        n_seg = np.array([p.segment_labels.size for p in self.problems], np.int64)
        seg_start = _segment_starts(n_seg)
        self.segment = cat(lambda p: p.segment) + np.repeat(seg_start[:-1], self.n_plots)
        self.traj = TrajectorySet.stacked([p.traj for p in self.problems])
        # bias columns of each plot, local to its problem: its radar's estimated parameters,
        # then the nuisance (in a problem without it, n_alt = 0: no altitudes or exact
        # heights, the nuisance columns point at column 0 with zero values and the nuisance
        # reads as zero)
        slot = cat(lambda p: p.slot)
        self.bias_col = (slot * self.n_est)[:, None] + np.arange(self.n_est)
        has_nu = (self.n_alt[self.owner][:, None] > np.arange(self.n_alt_max))
        self.nu_col = np.where(has_nu, self.n_radar_bias[self.owner][:, None] + np.arange(self.n_alt_max), 0)
        self.nu_present = has_nu.astype(float)
        # trajectory prior rows: block diagonal, its D^T D band per problem side by side
        self.accel_rows = block_diagonal([p.accel_rows for p in self.problems])
        self.prior_owner = np.repeat(np.arange(n_problems), [p.accel_rows.shape[0] for p in self.problems])
        self.bandwidth = band_width(first.traj.degree)
        for p in self.problems:
            if getattr(p, "_prior_band", None) is None:        # depends on the segments only
                p._prior_band = (self.bandwidth, prior_band(p.accel_rows, p.n_traj, self.bandwidth))
        self.prior_band = np.concatenate([p._prior_band[1] for p in self.problems], axis=1)
        # the track rows of problem p padded to the longest, for the per-problem Schur products
        self.traj_owner = np.repeat(np.arange(n_problems), self.n_traj)
        self.max_traj = int(self.n_traj.max()) if n_problems else 0
        self.pad_rows = self.traj_owner * self.max_traj + (np.arange(self.traj_start[-1]) -
                                                           self.traj_start[self.traj_owner])

    # --- start
    def initial_states(self, biases=None, nuisance=None):
        """``TrackBiasProblem.initial_state(biases, nuisance)`` of every problem: the
        control points fitted to the plots converted with the biases (n_sites, 4) and the
        nuisance, plots without altitude at their segment's mean height. The conversion
        (one ``SiteSet`` solve where each problem alone would have used one) and the fit
        (banded; segments do not couple) are one call each; a problem whose own plots would
        be converted per radar (thousands of plots) is started on its own."""
        from radar_bias.estimators.altitude import geometric_height
        from radar_bias.estimators.base import one_site_set_solve, plots_to_enu
        from radar_bias.model.types import PlotTable
        probs = self.problems
        fixed = probs[0].fixed
        alone = [not one_site_set_solve(p.n, np.unique(p.plots.radar).size) for p in probs]
        if any(alone) or (biases is None and any(not np.array_equal(p.fixed, fixed) for p in probs)):
            return [p.initial_state(biases, nuisance) for p in probs]
        b = fixed if biases is None else np.asarray(biases, float)
        nu = None if nuisance is None or not self.n_alt_max else np.asarray(nuisance, float)
        plots = PlotTable.concat([p.plots for p in probs])
        # the nuisance moves the altitudes of the problems that have it (n_alt > 0)
        with_nu = self.n_alt[self.owner] > 0
        alt = np.where(self.has_alt, np.where(with_nu, geometric_height(plots.altitude_m, nu),
                                              plots.altitude_m), np.nan)
        # plots without altitude: their segment's mean altitude, else the default height
        active = np.concatenate([p.active for p in probs])
        has = np.isfinite(alt) & active
        n_seg = self.traj.n_int.size
        total = np.bincount(self.segment, np.where(has, alt, 0.0), minlength=n_seg)
        count = np.bincount(self.segment, has.astype(float), minlength=n_seg)
        mean = np.where(count > 0, total / np.maximum(count, 1), probs[0].model.default_height_m)
        pos, t_true = plots_to_enu(self.geometry.sites, plots.with_columns(altitude_m=alt), self.frame,
                                   b, mean[self.segment], one_solve=True)
        pos[~active] = np.nan
        ctrl = self.traj.fit(self.segment, t_true, pos, accel_sigma=probs[0].model.accel_sigma_mps2).ravel()
        return [np.concatenate([ctrl[self.traj_start[k]:self.traj_start[k + 1]], p.bias_vector(b, nu)])
                for k, p in enumerate(probs)]

    # --- state packing
    def pack(self, xs):
        """Per-problem full vectors x_p -> (ctrl, xb (P, L))."""
        ctrl = np.concatenate([np.asarray(x, float)[:p.n_traj] for x, p in zip(xs, self.problems)])
        xb = np.zeros((self.n_problems, self.width))
        for k, (x, p) in enumerate(zip(xs, self.problems)):
            xb[k, :p.n_bias] = x[p.n_traj:]
        return ctrl, xb

    def unpack(self, ctrl, xb, k):
        """Problem k's full vector [c_k ; b_k] from the stacked state."""
        return np.concatenate([ctrl[self.traj_start[k]:self.traj_start[k + 1]], xb[k, :self.n_bias[k]]])

    def weights(self):
        """Per plot: active (not rejected) times the sqrt robust weight (read from the
        problems now: outlier rejection changes them between solves)."""
        return np.concatenate([p.active * p.row_scale for p in self.problems])

    # --- residuals and Jacobian (TrackBiasProblem's, per plot)
    def residuals(self, ctrl, xb, act=None):
        """Whitened plot residuals f (n, 3) (``TrackBiasProblem`` docstring), prior rows
        D c / sigma_a, and what the Jacobian needs."""
        act = self.weights() if act is None else act
        bp = self.fixed_rows.copy()
        bp[:, self.estimated] = xb[self.owner[:, None], self.bias_col]
        if self.n_alt_max:
            nu = xb[self.owner[:, None], self.nu_col] * self.nu_present      # (n, n_alt)
        tau = self.time_s - bp[:, 3]
        idx, w, dw = self.traj.basis(self.segment, tau)
        c = ctrl.reshape(-1, 3)[idx]
        pos = np.einsum("nk,nkc->nc", w, c)
        vel = np.einsum("nk,nkc->nc", dw, c)
        rng, az, q = self.geometry.polar(self.radar, pos)
        from radar_bias.estimators.base import height_and_up
        h, up = height_and_up(self.frame, pos)
        # the height residual: reported altitude through the nuisance (a, dT), the noise on
        # the reported value (the residual over dh/dz = 1 + dT F'(z))
        z_h = self.z_alt + np.einsum("nk,nk->n", self.alt_design[:, :self.n_alt_max], nu) \
            if self.n_alt_max else self.z_alt
        inv_slope = 1.0 / (1.0 + nu[:, 1] * self.alt_slope) if self.n_alt_max > 1 else np.ones(len(tau))
        f = np.empty((len(tau), 3))
        f[:, 0] = (1.0 + bp[:, 1]) * rng + bp[:, 0] - self.range_m
        f[:, 1] = wrap_angle(az + bp[:, 2] - self.azimuth_rad)
        f_h = np.where(self.has_alt, h - z_h, 0.0)
        f[:, 2] = f_h * inv_slope
        f *= act[:, None] / self.sigma
        f_prior = self.accel_rows @ ctrl
        return f, f_prior, (idx, w, vel, rng, q, up, bp, act, inv_slope, f_h)

    def linearise(self, ctrl, xb, residuals=None):
        """(f, f_prior, PlotJacobian with ``owner``): ``TrackBiasProblem.linearise`` for
        every problem, bias columns local to each problem (``estimators.normal``)."""
        from radar_bias.estimators.normal import PlotJacobian
        f, f_prior, (idx, w, vel, rng, q, up, bp, act, inv_slope, f_h) = \
            self.residuals(ctrl, xb) if residuals is None else residuals
        n = len(rng)
        hp = np.matmul(polar_jacobian(q), self.geometry.rotation[self.radar])
        h_pos = np.empty((n, 3, 3))
        h_pos[:, 0] = (1.0 + bp[:, 1])[:, None] * hp[:, 0]
        h_pos[:, 1] = hp[:, 1]
        h_pos[:, 2] = up * (self.has_alt * inv_slope)[:, None]
        h_b = np.zeros((n, 3, 4))
        h_b[:, 0, 0] = 1.0
        h_b[:, 0, 1] = rng
        h_b[:, 1, 2] = 1.0
        h_b[:, :, 3] = -np.einsum("nmi,ni->nm", h_pos, vel)
        scale = act[:, None] / self.sigma           # whitening, 0 for a rejected plot
        h_pos *= scale[:, :, None]
        h_b = h_b[:, :, self.estimated] * scale[:, :, None]
        col = self.bias_col
        if self.n_alt_max:
            # the nuisance columns: only the altitude rows (of plots with altitude) have them
            g_nu = np.zeros((n, 3, self.n_alt_max))
            nv = -self.alt_design[:, :self.n_alt_max] * inv_slope[:, None]
            if self.n_alt_max > 1:     # d/d dT of the slope's inverse
                nv[:, 1] -= f_h * self.alt_slope * inv_slope ** 2
            # (zero in a problem without the nuisance, whose altitudes are exact heights)
            g_nu[:, 2, :] = nv * (self.has_alt * scale[:, 2])[:, None] * self.nu_present
            h_b = np.concatenate([h_b, g_nu], axis=2)
            col = np.concatenate([col, self.nu_col], axis=1)
        jac = PlotJacobian(idx[:, 0], w, h_pos, h_b, col, int(self.traj_start[-1]), self.width,
                           self.accel_rows, self.prior_band, self.bandwidth,
                           owner=self.owner if self.n_problems > 1 else None, n_problems=self.n_problems)
        return f, f_prior, jac

    def select_residuals(self, residuals, keep, sub: "StackedProblems"):
        """``residuals`` (this stack's, at some state) restricted to the problems ``keep``
        (mask over this stack's problems) that make up the stack ``sub``, in order: every
        per-plot piece and prior row of theirs, the control-point indices moved to their
        places in ``sub``."""
        f, f_prior, pieces = residuals
        plots = keep[self.owner]
        idx, *rest = [a[plots] for a in pieces]
        # control point c of problem k: at traj_start[k] / 3 + local index in either stack
        shift = (sub.traj_start[:-1][sub.owner] - self.traj_start[:-1][self.owner[plots]]) // 3
        return f[plots], f_prior[keep[self.prior_owner]], (idx + shift[:, None], *rest)

    # --- costs and reduced normal equations, per problem
    def data_costs(self, f, f_prior):
        """0.5 |f_p|^2 per problem (plot rows and prior rows)."""
        plot_sq = np.einsum("ni,ni->n", f, f)
        return 0.5 * (np.bincount(self.owner, plot_sq, minlength=self.n_problems)
                      + np.bincount(self.prior_owner, f_prior * f_prior, minlength=self.n_problems))

    def reduced_normal(self, ctrl, xb, residuals=None):
        """Per problem the Schur complement onto its biases (``TrackBiasProblem.
        reduced_normal``): (S (P, L, L), g_S (P, L), factor of A, A^-1 B (rows of all
        problems, local columns), g_t, B)."""
        from radar_bias.estimators.normal import BandedCholesky, normal_equations
        f, f_prior, jac = self.linearise(ctrl, xb, residuals)
        ab, bmat, cmat, g_t, g_b = normal_equations(jac, f, f_prior)
        if jac.owner is None:
            cmat, g_b = cmat[None], g_b[None]
        chol = BandedCholesky(ab, blocks=self.traj_start[:-1])
        ainv_b = chol.solve(bmat) if bmat.size else bmat
        p, r, w = self.n_problems, self.max_traj, self.width
        b_pad, ainv_pad, gt_pad = np.zeros((p * r, w)), np.zeros((p * r, w)), np.zeros(p * r)
        b_pad[self.pad_rows], ainv_pad[self.pad_rows], gt_pad[self.pad_rows] = bmat, ainv_b, g_t
        b_pad, ainv_pad, gt_pad = b_pad.reshape(p, r, w), ainv_pad.reshape(p, r, w), gt_pad.reshape(p, r)
        ainv_t = np.swapaxes(ainv_pad, 1, 2)
        s = cmat - np.matmul(np.swapaxes(b_pad, 1, 2), ainv_pad)
        s = 0.5 * (s + np.swapaxes(s, 1, 2))
        g_s = g_b - np.matmul(ainv_t, gt_pad[:, :, None])[:, :, 0]
        return s, g_s, chol, ainv_b, g_t, bmat

    def track_step(self, chol, g_t, bmat, db):
        """The track part of the Schur step, dc = -A^-1 (g_t + B db), every problem with its
        own db (rows of B times the bias step of their problem)."""
        b_db = np.einsum("rl,rl->r", bmat, db[self.traj_owner]) if bmat.size else 0.0
        return -chol.solve(g_t + b_db)


def _padded_solve(mat, rhs, free):
    """Per problem solve mat[free, free] y = rhs[free] (y = 0 elsewhere), as one batched
    solve of mat with the rows and columns outside ``free`` replaced by identity rows."""
    keep = free[:, :, None] & free[:, None, :]
    eye = np.broadcast_to(np.eye(mat.shape[1], dtype=bool), mat.shape)
    m = np.where(keep, mat, np.where(eye, 1.0, 0.0))
    return np.linalg.solve(m, np.where(free, rhs, 0.0)[:, :, None])[:, :, 0] * free


def solve_stacked(problems, x0s, max_iterations=15, tolerance=1e-2):
    """``TrackBiasProblem.solve`` for every problem of ``problems`` from ``x0s``, stacked
    (``StackedProblems``): each problem follows its own Gauss-Newton iterates and stopping
    rule (see ``TrackBiasProblem.solve``). Returns [(x_p, info_p)], info as ``solve``'s
    plus ``plot_residuals``, the whitened plot residuals f (n_p, 3) at x_p."""
    problems = list(problems)
    n_problems = len(problems)
    if n_problems == 0:
        return []
    full = StackedProblems(problems)
    width = full.width
    xs = [np.array(x, dtype=float) for x in x0s]
    p0 = np.zeros((n_problems, width, width))
    trust = np.full((n_problems, width), np.inf)
    free = np.zeros((n_problems, width), bool)
    centre = np.zeros((n_problems, width))
    for k, p in enumerate(problems):
        nb = p.n_bias
        p0[k, :nb, :nb] = p.prior_precision
        trust[k, :nb] = p.trust_radius()
        free[k, :nb] = p.free_bias
        centre[k, :nb] = p.prior_centre

    def total_costs(stack, rows, ctrl, xb, residuals=None):
        res = stack.residuals(ctrl, xb) if residuals is None else residuals
        d = xb - centre[rows]
        return stack.data_costs(res[0], res[1]) + 0.5 * np.einsum("pi,pij,pj->p", d, p0[rows], d), res

    ctrl, xb = full.pack(xs)
    cost, _ = total_costs(full, np.arange(n_problems), ctrl, xb)
    iterations = np.zeros(n_problems, np.int64)
    converged = np.zeros(n_problems, bool)
    running = np.ones(n_problems, bool)
    last_step = np.zeros((n_problems, width))
    stack, rows, residuals = full, np.arange(n_problems), None
    for it in range(1, max_iterations + 1):
        alive = np.flatnonzero(running)
        if alive.size == 0:
            break
        if alive.size != rows.size:            # some stopped: the rest, stacked anew
            sub = StackedProblems([problems[k] for k in alive], width)
            if residuals is not None:
                residuals = stack.select_residuals(residuals, np.isin(rows, alive), sub)
            stack, rows = sub, alive
            ctrl, xb = stack.pack([xs[k] for k in alive])
        iterations[rows] = it
        s, g_s, chol, ainv_b, g_t, bmat = stack.reduced_normal(ctrl, xb, residuals)
        s_p0 = s + p0[rows]
        rhs = -(g_s + np.einsum("pij,pj->pi", p0[rows], xb - centre[rows]))
        db = _padded_solve(s_p0, rhs, free[rows]) if width else np.zeros((rows.size, 0))
        over = np.max(np.abs(db) / trust[rows], axis=1, initial=0.0)
        db = np.where((over > 1.0)[:, None], db / np.maximum(over, 1.0)[:, None], db)
        dc = stack.track_step(chol, g_t, bmat, db)
        # backtracking line search per problem: halve its step until its cost does not rise
        lam = np.ones(rows.size)
        pending = np.ones(rows.size, bool)
        new_ctrl, new_xb, new_cost = ctrl.copy(), xb.copy(), cost[rows].copy()
        for _ in range(8):
            trial_ctrl = np.where(pending[stack.traj_owner], ctrl + lam[stack.traj_owner] * dc, new_ctrl)
            trial_xb = np.where(pending[:, None], xb + lam[:, None] * db, new_xb)
            c, res = total_costs(stack, rows, trial_ctrl, trial_xb)
            ok = pending & (c <= cost[rows])
            new_ctrl, new_xb = trial_ctrl, trial_xb
            new_cost = np.where(ok, c, new_cost)
            pending &= ~ok
            lam = np.where(pending, 0.5 * lam, lam)
            if not pending.any():
                break
        # a problem whose line search found no lower cost stops where it was
        failed = pending
        new_ctrl = np.where(failed[stack.traj_owner], ctrl, new_ctrl)
        new_xb = np.where(failed[:, None], xb, new_xb)
        accepted = ~failed
        step_b = lam[:, None] * db
        old = cost[rows]
        step_norm = np.sqrt(np.maximum(np.einsum("pi,pij,pj->p", step_b, s_p0, step_b), 0.0)) \
            if width else np.zeros(rows.size)
        done = accepted & (old - new_cost <= tolerance) & (step_norm <= 0.05)
        last_step[rows] = np.where(accepted[:, None], step_b, last_step[rows])
        cost[rows] = np.where(accepted, new_cost, old)
        converged[rows] |= done
        running[rows] = ~(done | failed)
        ctrl, xb = new_ctrl, new_xb
        for j, k in enumerate(rows):
            xs[k] = stack.unpack(ctrl, xb, j)
        # the last line-search pass evaluated every accepted problem at its new point
        residuals = None if failed.any() else res
    # at the end: the information and the Newton decrement of every problem
    ctrl, xb = full.pack(xs)
    res = full.residuals(ctrl, xb)
    s, g_s, *_ = full.reduced_normal(ctrl, xb, res)
    g_full = g_s + np.einsum("pij,pj->pi", p0, xb - centre)
    s_p0 = s + p0
    newton = _padded_solve(s_p0, g_full, free) if width else np.zeros((n_problems, 0))
    decrement = np.sqrt(np.maximum(np.einsum("pi,pi->p", g_full * free, newton), 0.0))
    f = res[0]
    rows_used = np.stack([np.ones(len(f), bool), np.ones(len(f), bool), full.has_alt], axis=1) \
        & np.concatenate([p.active for p in problems])[:, None]
    sq = np.bincount(full.owner, np.einsum("ni,ni->n", f * rows_used, f), minlength=n_problems)
    count = np.bincount(full.owner, rows_used.sum(axis=1), minlength=n_problems)
    out = []
    for k, p in enumerate(problems):
        nb = p.n_bias
        s_k, g_k, b_k = s[k, :nb, :nb], g_s[k, :nb], xb[k, :nb]
        # converged also when one more Newton step would move it by under half its own sigma
        # (a nearly singular problem, one aircraft of a primary radar, crawls along its valley)
        ok = bool(converged[k] or decrement[k] < 0.5)
        # the data-alone information vector: the linearised data cost 0.5 (b - b_d)^T S
        # (b - b_d) has gradient g_S = S (b - b_d), so S b_d = S b - g_S
        out.append((xs[k], {"information": s_k, "eta": s_k @ b_k - g_k, "gradient": g_k,
                            "iterations": int(iterations[k]), "cost": float(cost[k]),
                            "converged": ok, "step": last_step[k, :nb].copy(),
                            "gradient_norm": float(decrement[k]),
                            "plot_residuals": f[full.plot_start[k]:full.plot_start[k + 1]],
                            "residual_rms": float(np.sqrt(sq[k] / count[k])) if count[k] else 0.0}))
    return out
