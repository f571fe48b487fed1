"""Parametric estimator, per trajectory (seed section 1).

Stage 1, per aircraft: take its plots over the interval where two or more radars see it
(``overlap_mask``). Unknowns: the aircraft's track (control points of a polyline or cubic
B-spline on a fixed time grid, ``TrajectorySet``) and the biases b of the radars involved.
Minimise the weighted sum of residuals (``TrackBiasProblem``): point residuals (range,
azimuth, height) for plots with altitude, arc residuals (range, azimuth; elevation free)
for plots without.

Two solvers:
* ``gauss-newton`` (default): Gauss-Newton on (track, b) with the track eliminated by a
  sparse factorisation (Schur complement), a few iterations per aircraft; the aircraft of
  one call are solved together, each with its own iterates (``estimators.stacked``: each
  array operation then covers the plots of many aircraft).
* ``hooke-jeeves``: the seed's direct search (Hooke and Jeeves 1961: exploratory moves
  along each axis, pattern moves, step halving) over b, the track being minimised out for
  each trial b (the profile of the same objective: the same minimiser as the search over all
  variables, with the track vertices solved rather than searched). Slow, as expected.

Stage 2, over aircraft: aircraft a yields the bias information S_a (trajectory
eliminated) and information vector eta_a (S_a b_a = eta_a for the data-alone estimate).
Their combination is the information-weighted mean

    b = (sum_a S_a)^+ sum_a eta_a,     cov(b) = (sum_a S_a)^+

(with the time-offset sum-zero constraint, ``biases_from_information``); this is correct
even where one aircraft alone leaves a direction undetermined (e.g. range gain against
range offset over a short span of ranges). Optionally a linear trend of each bias over
position is fitted the same way and reported in ``info["linear_trend"]``.

Defences (issue 12, docs/design.md section 6.6): each aircraft's fit rejects outlier plots;
``contribution_outliers`` tests every aircraft against the combination of the others and
leaves out the inconsistent ones (and those whose fit did not converge); those get a
second fit at the combined estimate, which first refits the track robustly at those biases
and rejects the plots that do not fit it. The altitude nuisance (``estimators.altitude``)
is held by each aircraft's fit and combined like the biases; with pressure altitudes the
aircraft are fitted again at the combined estimate until it stops moving. The covariance
is raised to the sandwich over aircraft where they scatter more than it says; per-radar
self-checks in ``info["checks"]``.

The contribution API (``aircraft_contributions``, ``contribution_outliers``, ``combine``)
is also what ``estimators.live.accumulate`` sums over a live stream.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2 as chi2_distribution

from radar_bias.estimators.altitude import choose_altitude_model, nuisance_count
from radar_bias.estimators.base import (EstimateResult, Estimator, EstimatorConfig,
                                        EstimatorInput, SiteFrames, Timer, TrackBiasProblem,
                                        TrajectoryModelConfig, biases_from_information,
                                        marginalise_nuisance, overlap_mask, register_estimator,
                                        resolve_biases, segment_tracks, summary, TIME_OFFSET)
from radar_bias.estimators.checks import RadarCheck, apply_checks, step_in_sigmas
from radar_bias.estimators.parallel import map_tasks
from radar_bias.estimators.stacked import StackedProblems, solve_stacked
from radar_bias.model.types import BIAS_PARAMETERS

SOLVERS = ("gauss-newton", "hooke-jeeves")
# the altitude nuisance is global: one aircraft's fit holds it at the current global value
# and only reports its information about it
# a global nuisance that moved more than this from the value the aircraft were fitted at
# (m, K) has them fitted again there
NUISANCE_REFIT = np.array([20.0, 1.0])
# aircraft fitted together (``estimators.stacked``): up to about this many plots per stack
# (each numpy operation then covers thousands of plots; a chunk is also the unit of work of
# a worker process)
STACK_PLOTS = 10000


@dataclass
class ParametricConfig(EstimatorConfig, TrajectoryModelConfig):
    solver: str = "gauss-newton"
    overlap_window_s: float = 30.0        # a plot counts as overlap if another radar saw the aircraft within this
    min_plots_per_radar: int = 10         # per aircraft; fewer plots of a radar are dropped
    max_iterations: int = 15
    linear_trend: bool = False
    hooke_jeeves_max_evaluations: int = 4000
    # defences against mis-associated plots and aircraft (docstring, stage 1 and 2)
    outlier_probability: float = 1e-6     # a plot whose residual chi^2 is rarer is rejected
    outlier_rounds: int = 4
    aircraft_probability: float = 1e-4    # consistency test of each aircraft against the rest
    refine_passes: int = 1                # rejected aircraft re-solved at the combined estimate
    # processes fitting aircraft in parallel (estimators.parallel; 0 = one per available
    # CPU). The estimator node keeps 1 (a forked child of a threaded process can deadlock)
    workers: int = 1

    def validate(self):
        super().validate()
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}")
        if self.spline_degree not in (1, 3):
            raise ValueError("spline_degree must be 1 (polyline) or 3 (cubic B-spline)")
        if not (self.grid_step_s > 0 and self.overlap_window_s > 0 and self.max_gap_s > 0):
            raise ValueError("grid_step_s, overlap_window_s and max_gap_s must be > 0")
        if self.min_plots_per_radar < 1 or self.max_iterations < 1:
            raise ValueError("min_plots_per_radar and max_iterations must be >= 1")
        if not (0 < self.outlier_probability < 1 and 0 < self.aircraft_probability < 1):
            raise ValueError("outlier_probability and aircraft_probability must be in (0, 1)")
        if self.outlier_rounds < 0 or self.refine_passes < 0:
            raise ValueError("outlier_rounds and refine_passes must be >= 0")
        if self.workers < 0:
            raise ValueError("workers must be >= 0 (0 = one per available CPU)")


def hooke_jeeves(fun, x0, step, min_step, max_evaluations=4000, shrink=0.5):
    """Hooke-Jeeves pattern search: minimise fun from x0 with per-coordinate initial steps
    ``step``; stops when every step is below ``min_step`` or after ``max_evaluations``.
    Returns (x, f(x), evaluations)."""
    x = np.array(x0, dtype=float)
    step = np.array(step, dtype=float)
    fx = fun(x)
    evals = 1

    def explore(base, fbase):
        nonlocal evals
        y, fy = base.copy(), fbase
        for i in range(y.size):
            for sgn in (1.0, -1.0):
                trial = y.copy()
                trial[i] += sgn * step[i]
                ft = fun(trial)
                evals += 1
                if ft < fy:
                    y, fy = trial, ft
                    break
        return y, fy

    while evals < max_evaluations and np.any(step > min_step):
        y, fy = explore(x, fx)
        if fy < fx:
            # pattern moves while they keep improving
            while evals < max_evaluations:
                pattern = y + (y - x)
                x, fx = y, fy
                z, fz = explore(pattern, fun(pattern))
                evals += 1
                if fz < fx:
                    y, fy = z, fz
                else:
                    break
        else:
            step = np.where(step > min_step, step * shrink, step)
    return x, fx, evals


@dataclass
class AircraftContribution:
    """What one aircraft tells about the biases of the radars that saw it, its trajectory
    eliminated: information S_a and vector eta_a (S_a b = eta_a for its data alone) over the
    estimated parameters of ``radar_slots`` (global radar indices) followed by ``n_alt``
    altitude nuisance parameters, plus what the self-checks need."""

    aircraft_id: int
    radar_slots: np.ndarray
    information: np.ndarray
    eta: np.ndarray
    plots_per_slot: np.ndarray
    estimate: np.ndarray
    iterations: int = 0
    evaluations: int = 0
    plots: int = 0
    t_min: float = 0.0
    t_max: float = 0.0
    trend: tuple | None = None
    n_alt: int = 0
    converged: bool = True
    gradient_norm: float = 0.0
    chi2: np.ndarray | None = None      # per radar slot: range/azimuth chi^2 and its dof
    dof: np.ndarray | None = None
    rejected_plots: np.ndarray | None = None   # per radar slot: plots rejected as outliers
    rows: np.ndarray | None = None      # plot indices (of the estimator input) of its problem
    active: np.ndarray | None = None    # per row: not rejected as an outlier
    status: str = "used"                # "used" | "inconsistent" | "not converged"

    def global_index(self, n_e: int, n_sites: int | None = None, with_nuisance: bool = True) -> np.ndarray:
        """Indices of this contribution's parameters in a vector over all sites
        (radar-major, ``n_e`` each) followed by the nuisance (needs ``n_sites``)."""
        rb = (self.radar_slots[:, None] * n_e + np.arange(n_e)).ravel()
        if not (with_nuisance and self.n_alt and n_sites is not None):
            return rb
        return np.concatenate([rb, n_sites * n_e + np.arange(self.n_alt)])

    def add_to(self, s_tot, eta_tot, used, n_e: int, weight: float = 1.0) -> None:
        """Add S_a, eta_a to sums over all sites; the nuisance goes after the radars'
        parameters when the sums have room for it (else it stays at exact heights)."""
        n_sites = len(used)
        room = s_tot.shape[0] > n_sites * n_e
        g = self.global_index(n_e, n_sites, with_nuisance=room)
        k = g.size
        s_tot[np.ix_(g, g)] += weight * self.information[:k, :k]
        eta_tot[g] += weight * self.eta[:k]
        used[self.radar_slots] += self.plots_per_slot

    def summary(self, sites) -> dict:
        return {"aircraft_id": self.aircraft_id, "radars": [sites[i].radar_id for i in self.radar_slots],
                "estimate": self.estimate.tolist(), "plots": self.plots, "iterations": self.iterations,
                "rejected_plots": int(0 if self.rejected_plots is None else self.rejected_plots.sum()),
                "status": self.status}


@register_estimator
class ParametricEstimator(Estimator):
    name = "parametric"
    config_class = ParametricConfig

    def estimate(self, data: EstimatorInput) -> EstimateResult:
        with Timer() as timer:
            out = self._estimate(data)
        out.seconds = timer.seconds
        return out

    # --- the whole method
    def _estimate(self, data):
        cfg = self.config
        sites = data.sites
        est = cfg.estimated_parameters
        n_e, m = len(est), len(sites)
        geo = SiteFrames(sites, data.frame)
        n_alt = self.nuisance_size(data)
        contributions = self.aircraft_contributions(data, geometry=geo, n_alt=n_alt)
        self._test(sites, contributions)
        combined, decided = self._combined(sites, contributions, n_alt, decide=True)
        step = np.zeros(m * n_e + n_alt)
        if cfg.solver != "hooke-jeeves" and combined is not None:
            # every aircraft was fitted with the nuisance held at exact heights: where the
            # day's altitudes are far from that, fit them again at the combined estimate
            # until it no longer moves (0.1 sigma)
            refit = decided == "pressure" and np.any(np.abs(combined[m * n_e:]) > NUISANCE_REFIT)
            for _ in range(3 if refit else 0):
                b0, nu0 = self._start_from(combined, m, n_e, est, n_alt)
                contributions = self.aircraft_contributions(data, initial_biases=b0, geometry=geo,
                                                            n_alt=n_alt, initial_nuisance=nu0)
                self._test(sites, contributions)
                new, _ = self._combined(sites, contributions, n_alt, decided=decided)
                if new is None:
                    break
                step, combined, sig = new - combined, new, self._sigma
                if np.all(step_in_sigmas(step[:m * n_e], sig, np.arange(m), n_e) <= 0.1):
                    break
            # a second chance at the combined estimate for the aircraft left out (their own
            # fit started far away, or bent to plots of another aircraft that the fit at the
            # right biases rejects)
            for _ in range(cfg.refine_passes):
                retry = [c for c in contributions if c.status != "used"]
                if not retry:
                    break
                b0, nu0 = self._start_from(combined, m, n_e, est, n_alt)
                again = self.aircraft_contributions(data, initial_biases=b0, geometry=geo, n_alt=n_alt,
                                                    initial_nuisance=nu0, only=retry, robust_start=True)
                by_id = {c.aircraft_id: c for c in again}
                contributions = [by_id.get(c.aircraft_id, c) if c.status != "used" else c
                                 for c in contributions]
                self._test(sites, contributions)
                new, _ = self._combined(sites, contributions, n_alt, decided=decided)
                if new is None:
                    break
                # (not a convergence step: the data changed)
                combined = new
        kept = [c for c in contributions if c.status == "used"]
        biases, cinfo = self.combine(sites, kept, n_alt=n_alt, decided=decided,
                                     all_contributions=contributions, step=step)
        info = dict(cinfo, solver=cfg.solver, aircraft_used=len(kept),
                    aircraft_rejected=int(sum(c.status != "used" for c in contributions)),
                    gauss_newton_iterations=int(sum(c.iterations for c in contributions)),
                    per_aircraft=[c.summary(sites) for c in contributions],
                    estimated_parameters=[BIAS_PARAMETERS[i] for i in est])
        if cfg.solver == "hooke-jeeves":
            info["hooke_jeeves_evaluations"] = int(sum(c.evaluations for c in contributions))
        if cfg.linear_trend and kept:
            info["linear_trend"] = self._fit_trend(sites, est, [c.trend for c in kept], biases)
        # for a joint fit started here (maximum likelihood): the estimate, the accepted plots
        # and the aircraft left out (not JSON: kept on the estimator, not in info)
        self.start = {"estimate": self.last_full_estimate, "n_alt": n_alt,
                      "rows": [c.rows[c.active] for c in kept],
                      "rejected_aircraft": [c.aircraft_id for c in contributions if c.status != "used"],
                      "altitude_model": cinfo.get("altitude_model", {}).get("model", "geometric")}
        return EstimateResult(self.name, biases, info, 0.0)

    def _test(self, sites, contributions):
        """Set each contribution's status from ``contribution_outliers``."""
        rejected = self.contribution_outliers(sites, contributions)
        for c, r in zip(contributions, rejected):
            c.status = ("not converged" if not c.converged else "inconsistent") if r else "used"

    def nuisance_size(self, data: EstimatorInput) -> int:
        """Altitude nuisance parameters of this data (0 or 2, ``estimators.altitude``)."""
        reports = np.array([s.reports_altitude for s in data.sites], bool)
        p = data.plots
        return nuisance_count(self.config.altitude_model,
                              bool(np.any(np.isfinite(p.altitude_m) & reports[p.radar] & (data.aircraft_id >= 0))))

    def global_size(self, n_sites: int) -> int:
        """Length of the combined vector (radar-major biases, then the nuisance) that sums
        over a stream need (``estimators.live.accumulate``)."""
        n_alt = 0 if self.config.altitude_model == "geometric" else 2
        return n_sites * len(self.config.estimated_parameters) + n_alt

    # --- the per-aircraft contributions and their combination (also used by
    # estimators.live.accumulate, which sums them over a whole stream)
    def aircraft_contributions(self, data: EstimatorInput, initial_biases=None,
                               geometry: SiteFrames | None = None, n_alt: int | None = None,
                               initial_nuisance=None, only=None,
                               robust_start: bool = False) -> list["AircraftContribution"]:
        """Stage 1: one ``AircraftContribution`` (S_a, eta_a; trajectory eliminated) per
        aircraft with plots of two or more radars in overlap. ``initial_biases`` (n_sites,
        4) and ``initial_nuisance``: where the per-aircraft problems start (default zero
        biases, exact heights); with ``robust_start`` (the second chance), the track is
        first refitted robustly there and the plots that do not fit it are rejected.
        ``only``: the aircraft (contributions) to fit, by their ids."""
        cfg = self.config
        sites, plots = data.sites, data.plots
        est = cfg.estimated_parameters
        m = len(sites)
        geo = SiteFrames(sites, data.frame) if geometry is None else geometry
        n_alt = self.nuisance_size(data) if n_alt is None else n_alt
        segment = segment_tracks(data.aircraft_id, plots.time_s, cfg.max_gap_s)
        keep = overlap_mask(plots, data.aircraft_id, cfg.overlap_window_s)
        if only is not None:
            keep &= np.isin(data.aircraft_id, [c.aircraft_id for c in only])
        rows_all = np.flatnonzero(keep)
        aircraft = data.aircraft_id[rows_all]
        order = rows_all[np.argsort(aircraft, kind="stable")]
        bounds = np.flatnonzero(np.diff(data.aircraft_id[order])) + 1
        tasks = []
        for rows in np.split(order, bounds):
            if rows.size == 0:
                continue
            counts = np.bincount(plots.radar[rows], minlength=m)
            ok_radar = counts >= cfg.min_plots_per_radar
            if ok_radar.sum() < 2:
                continue
            tasks.append(rows[ok_radar[plots.radar[rows]]])

        # aircraft are independent given the start: fitted together in chunks of about
        # STACK_PLOTS plots (``_fit_stacked``), the same chunks on every core count
        chunks, size = [[]], 0
        for rows in tasks:
            if size + rows.size > STACK_PLOTS and chunks[-1]:
                chunks.append([])
                size = 0
            chunks[-1].append(rows)
            size += rows.size

        def fit(chunk):
            probs = [TrackBiasProblem(geo, plots.select(rows), segment[rows], est, cfg, n_alt=n_alt)
                     for rows in chunk]
            return self._fit_stacked(probs, [int(data.aircraft_id[rows[0]]) for rows in chunk], chunk,
                                     geo, initial_biases, initial_nuisance, robust_start)
        parts = map_tasks(fit, chunks if tasks else [], workers=cfg.workers, min_tasks_per_worker=1)
        return [c for part in parts for c in part]

    def _fit_stacked(self, probs: list[TrackBiasProblem], aids, rows, geo, b0=None, nu0=None,
                     robust_start=False) -> list[AircraftContribution]:
        """Solve each aircraft's problem (the prior centred at the start, the nuisance held
        there), reject outlier plots and re-solve (``outlier_rounds``); the Gauss-Newton
        solves of all of them stacked (``estimators.stacked.solve_stacked``: each problem
        has its own iterates, as solved alone)."""
        cfg = self.config
        xs = []
        for prob, x0 in zip(probs, StackedProblems(probs).initial_states(b0, nu0)):
            prob.prior_centre = x0[prob.n_traj:].copy()
            prob.hold_nuisance = True
            if robust_start and b0 is not None and cfg.solver != "hooke-jeeves":
                # at a combined estimate, plots of another aircraft stand out before this
                # aircraft's own biases can bend to them: reject them first
                xt = prob.solve_trajectory(x0, iterations=6, robust=True)
                for _ in range(cfg.outlier_rounds):
                    if not prob.reject_outliers(xt, cfg.outlier_probability):
                        break
                    xt = prob.solve_trajectory(xt, iterations=2)
                x0 = xt
            xs.append(x0)
        evaluations = np.zeros(len(probs), np.int64)
        if cfg.solver == "hooke-jeeves":
            results = [self._solve_hooke_jeeves(prob, x0) for prob, x0 in zip(probs, xs)]
            evaluations = np.array([res["evaluations"] for _, res in results], np.int64)
        else:
            results = solve_stacked(probs, xs, max_iterations=cfg.max_iterations)
            iterations = np.array([res["iterations"] for _, res in results], np.int64)
            going = list(range(len(probs)))
            for _ in range(cfg.outlier_rounds):
                going = [k for k in going
                         if probs[k].reject_outliers(results[k][0], cfg.outlier_probability,
                                                     plot_residuals=results[k][1]["plot_residuals"])
                         and probs[k].active.sum() >= 2 * cfg.min_plots_per_radar]
                if not going:
                    break
                again = solve_stacked([probs[k] for k in going], [results[k][0] for k in going],
                                      max_iterations=cfg.max_iterations)
                for k, r in zip(going, again):
                    results[k] = r
                    iterations[k] += r[1]["iterations"]
            for k, (_, res) in enumerate(results):
                res["iterations"] = int(iterations[k])
        return [self._contribution(prob, aid, r, geo, x, res, int(ev))
                for prob, aid, r, (x, res), ev in zip(probs, aids, rows, results, evaluations)]

    def _contribution(self, prob, aid, rows, geo, x, res, evaluations) -> AircraftContribution:
        """The ``AircraftContribution`` of one aircraft's solved problem."""
        cfg = self.config
        chi2, dof = prob.radar_chi2(x, res.get("plot_residuals"))
        ns = prob.radar_slots.size
        sub = prob.plots
        return AircraftContribution(
            aircraft_id=aid, radar_slots=prob.radar_slots.copy(),
            information=res["information"], eta=res["eta"],
            plots_per_slot=np.bincount(prob.slot, prob.active, minlength=ns).astype(np.int64),
            estimate=x[prob.n_traj:].copy(), iterations=int(res["iterations"]),
            evaluations=int(evaluations), plots=int(prob.active.sum()),
            t_min=float(np.min(sub.time_s)), t_max=float(np.max(sub.time_s)),
            trend=self._trend_term(prob, geo, res, x) if cfg.linear_trend else None,
            n_alt=prob.n_alt, converged=bool(res.get("converged", True)),
            gradient_norm=float(res.get("gradient_norm", 0.0)), chi2=chi2, dof=dof,
            rejected_plots=np.bincount(prob.slot, ~prob.active, minlength=ns).astype(np.int64),
            rows=np.asarray(rows), active=prob.active.copy())

    def _stack(self, contributions, n_glob, m, n_e):
        c = len(contributions)
        s_a = np.zeros((c, n_glob, n_glob))
        e_a = np.zeros((c, n_glob))
        room = n_glob > m * n_e
        for j, con in enumerate(contributions):
            g = con.global_index(n_e, m, with_nuisance=room)
            k = g.size
            s_a[j][np.ix_(g, g)] = con.information[:k, :k]
            e_a[j, g] = con.eta[:k]
        return s_a, e_a

    def contribution_outliers(self, sites, contributions, reference=None,
                              reference_covariance=None) -> np.ndarray:
        """Per-aircraft test: True where a contribution is to be left out of the
        combination: its fit did not converge, or it disagrees with the combination of the
        others. Aircraft a's cost increase at the leave-one-out estimate b_-a,

            q_a = b_-a^T S_a b_-a - 2 b_-a^T eta_a + eta_a^T S_a^+ eta_a,

        is a weighted sum of chi^2_1 (weights 1 + eig(S_a P_-a), P_-a the covariance of the
        others' estimate) when the aircraft agrees with the rest; the worst aircraft beyond
        the ``aircraft_probability`` quantile of that sum (Satterthwaite's scaled chi^2,
        times the robust scale, the median q over its mean, at least 1) is left out and the
        test repeated (several at once when far beyond). With fewer than 5 aircraft nothing
        is tested. ``reference`` ((n_sites, 4) biases; the live accumulator tests each
        aircraft once, when it closes, against the estimate then) replaces b_-a, with P_-a
        = 0, or with ``reference_covariance`` (that estimate's covariance of the estimated
        parameters, radar-major; it holds the aircraft itself, so the test stays a little
        strict) as P_-a, and the altitude nuisance, if any, profiled out per aircraft."""
        cfg = self.config
        out = np.array([not c.converged for c in contributions], bool)
        est = cfg.estimated_parameters
        m, n_e = len(sites), len(est)
        n_alt = max([c.n_alt for c in contributions] + [0])
        n_glob = m * n_e + n_alt
        cand = np.flatnonzero(~out)
        if cand.size == 0 or (reference is None and cand.size < 5):
            return out
        s_a, e_a = self._stack([contributions[k] for k in cand], n_glob, m, n_e)
        quad, rank = np.zeros(cand.size), np.zeros(cand.size)
        for j, k in enumerate(cand):
            info = contributions[k].information
            d = np.sqrt(np.maximum(np.diag(info), 1e-300))
            w, v = np.linalg.eigh(info / np.outer(d, d))
            good = w > 1e-9 * max(w.max(), 1e-300)
            rank[j] = good.sum()
            y = (v[:, good].T @ (contributions[k].eta / d)) / w[good]
            quad[j] = float(np.sum(w[good] * y ** 2))        # eta^T S^+ eta

        def statistic(b, p_other, rank=rank):
            q = (np.einsum("ci,cij,cj->c", b, s_a, b) - 2 * np.einsum("ci,ci->c", b, e_a) + quad)
            # q = sum_i lambda_i chi^2_1, lambda = 1 + eig(S_a P_-a) on S_a's range: a
            # scaled chi^2 of matched mean and variance (Satterthwaite) gives its tail
            sp_ = np.einsum("cij,cjk->cik", s_a, p_other) if p_other is not None else np.zeros_like(s_a)
            tr1 = np.einsum("cii->c", sp_)
            tr2 = np.einsum("cij,cji->c", sp_, sp_)
            mean, var = rank + tr1, rank + 2.0 * tr1 + tr2
            dof_eff = np.maximum(mean ** 2 / np.maximum(var, 1e-12), 1e-3)
            limit = chi2_distribution.isf(cfg.aircraft_probability, dof_eff) * var / np.maximum(mean, 1e-12)
            return q, mean, limit

        if reference is not None:
            nb = m * n_e
            x = np.zeros((cand.size, n_glob))
            x[:, :nb] = np.asarray(reference, float)[:, est].ravel()
            r = rank
            if n_glob > nb:
                # the shared altitude nuisance is free for each aircraft (profiled out:
                # nu_a = S_nn^+ (eta_n - S_nb b_ref)), so that only its disagreement with the
                # reference biases counts. Held at the current estimate's value, a nuisance
                # still decided zero early in a stream of pressure altitudes failed most
                # aircraft (3-h bag, three primary radars of five: 192 of 239 rejected, the
                # final estimate 6.1 sigma from the batch fit); one rank per nuisance
                # direction the aircraft informs goes with it.
                s_nn, s_nb = s_a[:, nb:, nb:], s_a[:, nb:, :nb]
                rhs = e_a[:, nb:] - np.einsum("cij,cj->ci", s_nb, x[:, :nb])
                w, v = np.linalg.eigh(s_nn)
                keep = w > 1e-9 * np.maximum(w.max(axis=1, keepdims=True), 1e-300)
                inv_w = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
                x[:, nb:] = np.einsum("cij,cj,ckj,ck->ci", v, inv_w, v, rhs)
                r = np.maximum(rank - keep.sum(axis=1), 1)
            p_ref = None
            if reference_covariance is not None and np.shape(reference_covariance) == (nb, nb):
                p_ref = np.zeros((n_glob, n_glob))
                p_ref[:nb, :nb] = reference_covariance
                p_ref = np.broadcast_to(p_ref, (cand.size, n_glob, n_glob))
            q, mean, limit = statistic(x, p_ref, rank=r)
            out[cand] = q > limit
            return out
        reg = self._gauge(n_glob, m, n_e)
        # only the parameters some aircraft informs: a radar no candidate sees (a short
        # block of the change detector) has exactly zero rows, which no relative ridge can
        # fix (the parameters' units differ by 1e10, so no relative threshold either)
        diag = np.diag(s_a.sum(axis=0))
        informed = np.flatnonzero(diag > 0.0)
        if informed.size < n_glob:
            s_a, e_a = s_a[:, informed][:, :, informed], e_a[:, informed]
            reg, diag = reg[np.ix_(informed, informed)], diag[informed]
        ridge = np.diag(1e-9 * diag)
        alive = np.ones(cand.size, dtype=bool)
        while alive.sum() >= 5:
            s_tot, e_tot = s_a[alive].sum(axis=0), e_a[alive].sum(axis=0)
            loo_s = s_tot[None] - s_a + reg + ridge
            b_loo = np.linalg.solve(loo_s, (e_tot[None] - e_a)[..., None])[..., 0]
            q, mean, limit = statistic(b_loo, np.linalg.inv(loo_s))
            scale = max(1.0, float(np.median(np.where(rank > 0, q / np.maximum(mean, 1e-9), 0.0)[alive])))
            excess = np.where(alive, q / (limit * scale), 0.0)
            worst = int(np.argmax(excess))
            if excess[worst] <= 1.0:
                break
            # far beyond (mis-associated aircraft) all at once, else the worst only
            gone = alive & (excess > 4.0)
            gone[worst] = True
            alive &= ~gone
        out[cand[~alive]] = True
        return out

    def _gauge(self, n_glob, m, n_e):
        """A strong prior on the sum of the time offsets (the unobservable common one)."""
        reg = np.zeros((n_glob, n_glob))
        est = self.config.estimated_parameters
        if TIME_OFFSET in est:
            u = np.zeros(n_glob)
            u[est.index(TIME_OFFSET):m * n_e:n_e] = 1.0
            reg += np.outer(u, u) * 1e6
        return reg

    def _combined(self, sites, contributions, n_alt, decide=False, decided=None):
        """(the full combined vector of the contributions in use, the altitude model):
        the estimate under the sum-zero constraint, the nuisance at 0 unless ``pressure``
        is decided (or, with ``decide``, chosen by the test now). Also keeps its covariance
        in ``self._sigma``."""
        cfg = self.config
        est = cfg.estimated_parameters
        m, n_e = len(sites), len(est)
        kept = [c for c in contributions if c.status == "used"]
        if not kept:
            return None, decided
        n_glob = m * n_e + n_alt
        s_tot, eta_tot = np.zeros((n_glob, n_glob)), np.zeros(n_glob)
        used = np.zeros(m, np.int64)
        for c in kept:
            c.add_to(s_tot, eta_tot, used, n_e)
        if n_alt:
            _, ci = biases_from_information(sites, np.arange(m), est, s_tot, eta=eta_tot, config=cfg,
                                            n_nuisance=n_alt)
            if decide:
                decided = choose_altitude_model(cfg.altitude_model, ci["nuisance"], ci["nuisance_covariance"],
                                                cfg.altitude_test_probability)[0]
            if decided == "pressure":
                self._sigma = ci["covariance"]
                return np.concatenate([ci["estimate"], ci["nuisance"]]), decided
        _, ci = biases_from_information(sites, np.arange(m), est, s_tot[:m * n_e, :m * n_e],
                                        eta=eta_tot[:m * n_e], config=cfg)
        self._sigma = ci["covariance"]
        return np.concatenate([ci["estimate"], np.zeros(n_alt)]), decided or "geometric"

    def combine(self, sites, contributions, extra=None, n_alt: int | None = None, decided=None,
                all_contributions=None, step=None):
        """Stage 2: b = (sum_a S_a)^+ sum_a eta_a under the sum-zero constraint, the altitude
        model chosen (``resolve_biases``) unless ``decided``, the covariance raised to the
        sandwich over the contributions where they scatter more, and the self-checks.
        ``extra``: an already summed (S, eta, plots per radar) to add (the accumulator's;
        its size says whether it holds the nuisance). Returns (biases, info)."""
        cfg = self.config
        est = cfg.estimated_parameters
        n_e, m = len(est), len(sites)
        if n_alt is None:
            n_alt = (extra[0].shape[0] - m * n_e) if extra is not None else \
                max([c.n_alt for c in contributions] + [0])
        n_glob = m * n_e + n_alt
        if extra is None:
            s_tot, eta_tot, used = np.zeros((n_glob, n_glob)), np.zeros(n_glob), np.zeros(m, np.int64)
        else:
            s_tot, eta_tot, used = extra[0].copy(), extra[1].copy(), extra[2].copy()
        for c in contributions:
            c.add_to(s_tot, eta_tot, used, n_e)
        s_a, e_a = self._stack(contributions, n_glob, m, n_e)

        def scores(x):
            return np.einsum("cij,j->ci", s_a, x) - e_a

        biases, cinfo, alt_report = resolve_biases(sites, est, s_tot, eta_tot, cfg, n_alt,
                                                   plots_used=used,
                                                   score_fn=scores if len(contributions) >= 3 else None,
                                                   decided=decided)
        checks = self._checks(all_contributions if all_contributions is not None else contributions,
                              cinfo, np.zeros(n_glob) if step is None else step, m, n_e)
        verdict = apply_checks(biases, checks, cfg, est)
        info = dict(summary(cinfo), altitude_model=alt_report, **verdict)
        self.last_full_estimate = cinfo["full_estimate"]     # radar-major, then the nuisance
        self.last_bias_covariance = cinfo["covariance"]       # of its radar-major part
        return biases, info

    @staticmethod
    def _start_from(x, m, n_e, est, n_alt):
        b = np.zeros((m, 4))
        b[:, est] = x[:m * n_e].reshape(m, n_e)
        return b, (x[m * n_e:] if n_alt else None)

    def _checks(self, contributions, cinfo, step, m, n_e):
        """Per radar RadarCheck from the aircraft contributions (checks.py)."""
        cov = cinfo["covariance"]
        checks = [RadarCheck() for _ in range(m)]
        n_fail = np.zeros(m)
        n_all = np.zeros(m)
        for c in contributions:
            for j, r in enumerate(c.radar_slots):
                ck = checks[r]
                ck.rejected_plots += int(0 if c.rejected_plots is None else c.rejected_plots[j])
                n_all[r] += 1
                if c.status != "used":
                    ck.rejected_aircraft += 1
                    n_fail[r] += c.status == "not converged"
                    continue
                ck.iterations = max(ck.iterations, c.iterations)
                ck.gradient_norm = max(ck.gradient_norm, c.gradient_norm)
                if c.chi2 is not None:
                    ck.chi2 += float(c.chi2[j])
                    ck.dof += float(c.dof[j])
        steps = step_in_sigmas(step[:m * n_e], cov, np.arange(m), n_e)
        for r, ck in enumerate(checks):
            ck.step_sigma = float(steps[r])
            # a radar most of whose aircraft did not converge is not trusted
            ck.converged = not (n_all[r] and n_fail[r] > 0.5 * n_all[r])
            ck.covariance_scale = float(np.max(cinfo["inflation"][r * n_e:(r + 1) * n_e])) \
                if len(cinfo["inflation"]) else 1.0
        return checks

    # --- Hooke-Jeeves over the biases, the track minimised out per trial
    def _solve_hooke_jeeves(self, prob: TrackBiasProblem, x0):
        cfg = self.config
        est = prob.estimated
        nb = prob.n_bias
        # search in the subspace where the time offsets sum to zero (the common offset
        # is unobservable; searching along it would only wander)
        # only the radars' biases are searched: the altitude nuisance stays at its start
        # (held, as in the Gauss-Newton fit of one aircraft)
        nr = prob.n_radar_bias
        basis = np.eye(nr)
        if TIME_OFFSET in est:
            u = np.zeros(nr)
            u[est.index(TIME_OFFSET)::prob.n_est] = 1.0
            q, _ = np.linalg.qr(np.column_stack([u, np.eye(nr)]))
            basis = q[:, 1:nr]
        # coordinates scaled so that unit steps are comparable (about a metre at 100 km)
        unit = np.tile(np.array([1.0, 1e-5, 1e-5, 5e-3])[est], prob.radar_slots.size)
        basis = np.vstack([basis * unit[:, None], np.zeros((prob.n_alt, basis.shape[1]))])
        nu0 = x0[prob.n_traj + nr:]
        state = {"traj": x0[:prob.n_traj].copy()}

        def profile(y):
            xb = basis @ y
            xb[nr:] = nu0
            xt = prob.solve_trajectory(np.concatenate([state["traj"], xb]))
            state["traj"] = xt[:prob.n_traj]
            return prob.cost(xt)

        y0 = np.linalg.lstsq(basis[:nr], x0[prob.n_traj:prob.n_traj + nr], rcond=None)[0]
        y, _, evals = hooke_jeeves(profile, y0, step=np.full(y0.size, 64.0),
                                   min_step=0.01, max_evaluations=cfg.hooke_jeeves_max_evaluations)
        xb = basis @ y
        xb[nr:] = nu0
        x = prob.solve_trajectory(np.concatenate([state["traj"], xb]))
        s, g_s, *_ = prob.reduced_normal(x)
        return x, {"information": s, "eta": s @ xb - g_s, "iterations": 0, "evaluations": evals}

    # --- linear trend of the biases over position
    @staticmethod
    def _trend_term(prob, geo, res, x):
        """Per aircraft: mean position (east, north, relative to each radar, in 100 km) of
        the plots of each radar, with the aircraft's S and eta."""
        pos = prob.traj.evaluate(x[:prob.n_traj].reshape(-1, 3), prob.segment,
                                 prob.plots.time_s)[0]
        rel = (pos[:, :2] - geo.site_enu[prob.plots.radar, :2]) / 1e5
        mean = np.zeros((prob.radar_slots.size, 2))
        for c in range(2):
            mean[:, c] = np.bincount(prob.slot, rel[:, c], minlength=prob.radar_slots.size) \
                / np.bincount(prob.slot, minlength=prob.radar_slots.size)
        s, eta = res["information"], res["eta"]
        if prob.n_alt:      # the trend is of the biases: the altitude nuisance eliminated
            s, eta, _, _ = marginalise_nuisance(s, eta, prob.n_alt)
        return prob.radar_slots, mean, s, eta

    def _fit_trend(self, sites, est, terms, biases):
        """Weighted LS fit of b_i(p) = b_i + G_i (p - site_i) over the per-aircraft
        estimates, in information form: sum M^T S M theta = sum M^T eta."""
        n_e, m = len(est), len(sites)
        k = 3 * n_e                      # (value, d/d east, d/d north) per parameter
        normal = np.zeros((m * k, m * k))
        rhs = np.zeros(m * k)
        for slots, mean, s, eta in terms:
            mm = np.zeros((slots.size * n_e, m * k))
            for j, g in enumerate(slots):
                for p in range(n_e):
                    r = j * n_e + p
                    mm[r, g * k + p] = 1.0
                    mm[r, g * k + n_e + p] = mean[j, 0]
                    mm[r, g * k + 2 * n_e + p] = mean[j, 1]
            normal += mm.T @ s @ mm
            rhs += mm.T @ eta
        cov = np.linalg.pinv(normal, rcond=1e-12, hermitian=True)
        theta = cov @ rhs
        sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
        out = {}
        for i, site in enumerate(sites):
            if not biases[i].valid:
                continue
            t, sg = theta[i * k:(i + 1) * k], sig[i * k:(i + 1) * k]
            out[site.radar_id] = {BIAS_PARAMETERS[p]: {
                "at_site": float(t[j]), "per_100km_east": float(t[n_e + j]),
                "per_100km_north": float(t[2 * n_e + j]), "sigma_at_site": float(sg[j]),
                "sigma_per_100km_east": float(sg[n_e + j]),
                "sigma_per_100km_north": float(sg[2 * n_e + j])} for j, p in enumerate(est)}
        return out
