"""Normal equations of the track-bias problem from per-plot Jacobian blocks, with the track
block kept banded.

In ``TrackBiasProblem`` every plot i touches K = degree + 1 consecutive control points of
its own track segment (``TrajectorySet.basis``: indices base_i .. base_i + K - 1, weights
w_ik) and a few bias columns (its radar's estimated parameters and the shared altitude
nuisance). Its three whitened residual rows (range, azimuth, height) have the Jacobian

    d f_i / d c_(base_i + k)  = w_ik H_i          (H_i: 3 x 3, the whitened position Jacobian)
    d f_i / d b_(col_ie)      = G_i[:, e]         (G_i: 3 x L, the whitened bias Jacobian)

and the trajectory prior adds rows D c / sigma_a (second differences, within segments).
With the unknowns of the track block ordered u = 3 (control index) + coordinate, the
normal-equation blocks are sums of small per-plot products:

    A   = J_t^T J_t = sum_i (w_i w_i^T) (x) (H_i^T H_i)  +  D^T D / sigma_a^2 (x) I_3
    B   = J_t^T J_b:   B[3 (base_i + k) + c, col_ie] += w_ik (H_i^T G_i)[c, e]
    C   = J_b^T J_b:   C[col_ie, col_if]             += (G_i^T G_i)[e, f]
    g_t = J_t^T f:     g_t[3 (base_i + k) + c]        += w_ik (H_i^T f_i)[c]   (+ prior part)
    g_b = J_b^T f:     g_b[col_ie]                    += (G_i^T f_i)[e]

A is symmetric positive definite and banded: its bandwidth is 3 K - 1 (plots; 11 for the
cubic B-spline) or 6 (the second-difference prior), whichever is larger, and segments do not
couple. It is accumulated directly in LAPACK's lower band storage (``np.bincount``) and
factored by a banded Cholesky (``scipy.linalg.cholesky_banded``: O(n bw^2)), instead of
forming J_t as a sparse matrix, multiplying it by its transpose and running a general
sparse LU. The results are the same numbers up to rounding.

``PlotJacobian`` holds the blocks; ``normal_equations`` returns (A in band storage, B, C,
g_t, g_b); ``BandedCholesky`` solves with A; ``reduced_normal`` eliminates the track block
(Schur complement onto the biases), as ``TrackBiasProblem.reduced_normal`` documents.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_solve_banded, cholesky_banded


@dataclass
class PlotJacobian:
    """Per-plot Jacobian blocks of one linearisation (module docstring).

    base: (n,) first control index of each plot; w: (n, K) basis weights; h: (n, 3, 3)
    whitened position Jacobian (rows range, azimuth, height; columns e, n, u); g: (n, 3, L)
    whitened bias Jacobian values at columns ``col`` (n, L) of the bias vector (a value of 0
    where a plot has no such column); n_traj, n_bias: sizes of the two blocks of unknowns;
    prior: the trajectory-prior rows (sparse, r x n_traj), already divided by sigma_a;
    prior_band: D^T D (x) I_3 in lower band storage (bandwidth ``bandwidth``), cached per
    problem since it depends on the segments only. Several independent problems stacked
    (``estimators.stacked``): ``owner`` (n,) the problem of each plot, ``col`` local to its
    problem (n_bias is then the common width L of their bias vectors) and C, g_b
    accumulated per problem; None: one problem.
    """

    base: np.ndarray
    w: np.ndarray
    h: np.ndarray
    g: np.ndarray
    col: np.ndarray
    n_traj: int
    n_bias: int
    prior: sp.csr_matrix
    prior_band: np.ndarray
    bandwidth: int
    owner: np.ndarray | None = None
    n_problems: int = 1

    @property
    def n(self) -> int:
        return int(self.base.shape[0])

    def rows(self) -> np.ndarray:
        """(n, K, 3) track-block unknown index of every (plot, basis function, coordinate)."""
        k = self.w.shape[1]
        return 3 * (self.base[:, None, None] + np.arange(k)[None, :, None]) + np.arange(3)

    def traj_times(self, v) -> np.ndarray:
        """J_t v for a track-block vector v: (3 n + prior rows,)."""
        ctrl = np.asarray(v, float).reshape(-1, 3)
        k = self.w.shape[1]
        c = ctrl[self.base[:, None] + np.arange(k)]                 # (n, K, 3)
        disp = np.einsum("nk,nkc->nc", self.w, c)
        return np.concatenate([np.einsum("nmc,nc->nm", self.h, disp).ravel(), self.prior @ v])

    def bias_times(self, db) -> np.ndarray:
        """J_b db (3 n + prior rows,)."""
        vals = np.einsum("nml,nl->nm", self.g, np.asarray(db, float)[self.col])
        return np.concatenate([vals.ravel(), np.zeros(self.prior.shape[0])])

    def to_sparse(self):
        """(J_t, J_b) as CSR matrices over the 3 n plot rows + the prior rows."""
        n, k = self.w.shape
        vals = np.einsum("nmc,nk->nmkc", self.h, self.w)
        cols = np.broadcast_to((3 * (self.base[:, None] + np.arange(k)))[:, None, :, None]
                               + np.arange(3)[None, None, None, :], vals.shape)
        rows = np.broadcast_to((3 * np.arange(n))[:, None, None, None]
                               + np.arange(3)[None, :, None, None], vals.shape)
        jt = sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * n, self.n_traj))
        jt = sp.vstack([jt, self.prior], format="csr")
        brow = np.broadcast_to((3 * np.arange(n))[:, None, None] + np.arange(3)[None, :, None], self.g.shape)
        bcol = np.broadcast_to(self.col[:, None, :], self.g.shape)
        jb = sp.csr_matrix((self.g.ravel(), (brow.ravel(), bcol.ravel())),
                           shape=(3 * n + self.prior.shape[0], self.n_bias))
        return jt, jb


def prior_band(prior: sp.csr_matrix, n_traj: int, bandwidth: int) -> np.ndarray:
    """P^T P of the prior rows in lower band storage: ab[i - j, j] = (P^T P)[i, j], i >= j.
    Every row r adds p_ri p_rj at (i, j) for each pair of its entries; rows with the same
    number of entries (the second differences: three) are summed in one ``np.bincount``,
    others through the sparse product."""
    ab = np.zeros((bandwidth + 1, n_traj))
    if not prior.shape[0]:
        return ab
    prior = sp.csr_matrix(prior)
    per_row = np.diff(prior.indptr)
    if per_row.size and np.all(per_row == per_row[0]) and per_row[0] and prior.has_sorted_indices:
        cols = prior.indices.reshape(-1, per_row[0])
        vals = prior.data.reshape(-1, per_row[0])
        hi, lo = np.tril_indices(per_row[0])          # entry pairs, column hi >= column lo
        off, col = cols[:, hi] - cols[:, lo], cols[:, lo]
        prod = vals[:, hi] * vals[:, lo]
    else:
        ptp = (prior.T @ prior).tocoo()
        low = ptp.row >= ptp.col
        off, col, prod = ptp.row[low] - ptp.col[low], ptp.col[low], ptp.data[low]
    if off.size and off.max() > bandwidth:
        raise ValueError("prior wider than the band")
    ab += np.bincount((off * n_traj + col).ravel(), prod.ravel(),
                      minlength=(bandwidth + 1) * n_traj).reshape(bandwidth + 1, n_traj)
    return ab


def band_width(degree: int) -> int:
    """Lower bandwidth of A: 3 (degree + 1) - 1 from the plots, 6 from the prior."""
    return max(3 * (int(degree) + 1) - 1, 6)


_ENTRIES = {}


def _band_entries(k: int):
    """The lower triangle (r >= s) of a plot's 3K x 3K block (w w^T) (x) (H^T H), entry
    (r = 3 k' + c, s = 3 l + d), in two groups: basis pairs k' > l (all nine (c, d)) and
    k' = l (the six c >= d). Returns (k', l of the pairs; per pair and (c, d): r - s and s;
    the flattened (c, d) index of c >= d; per k' and those (c, d): r - s and s)."""
    if k not in _ENTRIES:
        kk, ll = np.tril_indices(k, -1)
        c, d = np.divmod(np.arange(9), 3)
        r_pair, s_pair = 3 * kk[:, None] + c, 3 * ll[:, None] + d
        cl, dl = np.tril_indices(3)
        r_same, s_same = 3 * np.arange(k)[:, None] + cl, 3 * np.arange(k)[:, None] + dl
        _ENTRIES[k] = (kk, ll, r_pair - s_pair, s_pair, 3 * cl + dl, r_same - s_same, s_same)
    return _ENTRIES[k]


def _scatter_keys(jac: PlotJacobian) -> dict:
    """The flattened destination of every per-plot product of ``normal_equations`` (band
    entries of A, track rows of g_t and B, entries of B, C and g_b), from the plots' first
    control indices ``base``, bias columns and problems."""
    n, k = jac.w.shape
    nt, nb = jac.n_traj, jac.n_bias
    kk, ll, off_pair, col_pair, lower, off_same, col_same = _band_entries(k)
    base3 = 3 * jac.base
    rows = 3 * (jac.base[None, None, :] + np.arange(k)[:, None, None]) + np.arange(3)[None, :, None]
    col_t = np.ascontiguousarray(jac.col.T)                           # (L, n)
    owner = np.zeros(n, np.int64) if jac.owner is None else jac.owner
    keys = {"pair": ((off_pair * nt + col_pair)[:, :, None] + base3).ravel(),
            "same": ((off_same * nt + col_same)[:, :, None] + base3).ravel(),
            "rows": rows.ravel(),
            "b": (rows[:, :, None, :] * nb + col_t[None, None, :, :]).ravel(),
            "c": (owner[None, None, :] * (nb * nb) + col_t[:, None, :] * nb + col_t[None, :, :]).ravel(),
            "gb": (owner[None, :] * nb + col_t).ravel()}
    return keys


def track_normal_equations(jac: PlotJacobian, f_plots: np.ndarray, f_prior: np.ndarray):
    """(A in lower band storage, g_t): the track block alone (biases held fixed)."""
    return normal_equations(jac, f_plots, f_prior, biases=False)


def normal_equations(jac: PlotJacobian, f_plots: np.ndarray, f_prior: np.ndarray,
                     biases: bool = True):
    """(A in lower band storage (bw + 1, n_traj), B (n_traj, n_bias), C, g_t, g_b) for the
    whitened residuals f (plots (n, 3) and prior rows); see the module docstring. With
    ``jac.owner`` (stacked problems) C is (P, L, L) and g_b (P, L), one per problem, and B
    has each problem's rows in its own local columns.

    A: the lower triangle of each plot's 3K x 3K block (w w^T) (x) (H^T H), entry
    (r = 3k + c, s = 3l + d), r >= s, is the product of (w w^T)[k, l] and (H^T H)[c, d]
    and lands in band row r - s at column 3 base + s: ``np.bincount`` with a fixed offset
    per entry (``_band_entries``: the pairs k > l with all (c, d), then k = l with c >= d).

    The per-plot products are formed with the plot index last (arrays (..., n)): every
    operation is then an elementwise one over contiguous rows of n values (small-matrix
    products over a leading plot axis and gathers along the second axis cost several
    times more per plot).
    """
    n, k = jac.w.shape
    nt, nb, bw = jac.n_traj, jac.n_bias, jac.bandwidth
    h_t = np.ascontiguousarray(np.moveaxis(jac.h, 0, -1))             # (3 rows, 3, n)
    w_t = np.ascontiguousarray(jac.w.T)                               # (K, n)
    f_t = np.ascontiguousarray(np.asarray(f_plots, float).reshape(n, 3).T)   # (3 rows, n)
    kk, ll, _, _, lower, _, _ = _band_entries(k)
    keys = _scatter_keys(jac)
    hth = np.einsum("jcn,jdn->cdn", h_t, h_t).reshape(9, n)             # H^T H
    band = (bw + 1) * nt
    # pairs k' > l: w_k' w_l (H^T H)[c, d] at band row r - s, column 3 base + s
    vals = (w_t[kk] * w_t[ll])[:, None, :] * hth[None, :, :]
    ab = np.bincount(keys["pair"], vals.ravel(), minlength=band)
    # k' = l: w_k^2 (H^T H)[c, d], c >= d
    vals = (w_t * w_t)[:, None, :] * hth[lower][None, :, :]
    ab += np.bincount(keys["same"], vals.ravel(), minlength=band)
    ab = ab.reshape(bw + 1, nt)
    ab += jac.prior_band
    # g_t: w_k (H^T f)[c] at track unknown 3 (base + k) + c
    hf = np.einsum("jcn,jn->cn", h_t, f_t)                             # H^T f (3, n)
    g_t = np.bincount(keys["rows"], (w_t[:, None, :] * hf[None, :, :]).ravel(), minlength=nt)
    if jac.prior.shape[0]:
        g_t += jac.prior.T @ f_prior
    if not biases:
        return ab, g_t
    g_t3 = np.ascontiguousarray(np.moveaxis(jac.g, 0, -1))            # (3 rows, L, n)
    # B: w_k (H^T G)[c, e] at (3 (base + k) + c, col_e)
    q = np.einsum("jcn,jen->cen", h_t, g_t3)                           # H^T G (3, L, n)
    b_vals = w_t[:, None, None, :] * q[None, :, :, :]                  # (K, 3, L, n)
    bmat = np.bincount(keys["b"], b_vals.ravel(), minlength=nt * nb).reshape(nt, nb)
    # C: G^T G at (col_e, col_f) of the plot's problem; g_b: G^T f at col_e
    n_p = 1 if jac.owner is None else jac.n_problems
    gg = np.einsum("jen,jfn->efn", g_t3, g_t3)                         # (L, L, n)
    cmat = np.bincount(keys["c"], gg.ravel(), minlength=n_p * nb * nb).reshape(n_p, nb, nb)
    gf = np.einsum("jen,jn->en", g_t3, f_t)                            # G^T f (L, n)
    g_b = np.bincount(keys["gb"], gf.ravel(), minlength=n_p * nb).reshape(n_p, nb)
    if jac.owner is None:
        cmat, g_b = cmat[0], g_b[0]
    return ab, bmat, cmat, g_t, g_b


class BandedCholesky:
    """Cholesky factor of a symmetric positive definite banded matrix given in lower band
    storage (with a relative ``ridge`` added to the diagonal, as the sparse LU it replaces
    had); ``solve(rhs)`` for a vector or the columns of a matrix. ``blocks``: first column
    of each of independent diagonal blocks (stacked problems), each with the ridge relative
    to its own largest diagonal entry."""

    def __init__(self, ab: np.ndarray, ridge: float = 1e-12, blocks=None):
        ab = np.array(ab, dtype=float)
        if blocks is not None and len(blocks) > 1 and ab.size:
            blocks = np.asarray(blocks, np.int64)
            sizes = np.diff(np.append(blocks, ab.shape[1]))
            ab[0] += ridge * np.repeat(np.maximum.reduceat(ab[0], blocks), sizes)
        else:
            top = float(ab[0].max()) if ab.size else 0.0
            ab[0] += ridge * top
        self.shape = (ab.shape[1], ab.shape[1])
        self.factor = cholesky_banded(ab, lower=True, check_finite=False) if ab.shape[1] else ab

    def solve(self, rhs):
        rhs = np.asarray(rhs, float)
        if rhs.size == 0 or self.shape[0] == 0:
            return np.zeros_like(rhs)
        return cho_solve_banded((self.factor, True), rhs, check_finite=False)


def reduced_normal(jac: PlotJacobian, f_plots, f_prior):
    """Schur complement onto the biases (``TrackBiasProblem.reduced_normal``):
    returns (S, g_S, factor of A, A^-1 B, g_t, B)."""
    ab, bmat, cmat, g_t, g_b = normal_equations(jac, f_plots, f_prior)
    chol = BandedCholesky(ab)
    ainv_b = chol.solve(bmat) if bmat.size else bmat
    s = cmat - bmat.T @ ainv_b
    s = 0.5 * (s + s.T)
    g_s = g_b - ainv_b.T @ g_t
    return s, g_s, chol, ainv_b, g_t, bmat
