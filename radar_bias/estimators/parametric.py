"""Parametric estimator, per trajectory (seed section 1).

Stage 1, per aircraft: take its plots over the interval where two or more radars see it
(``overlap_mask``). Unknowns: the aircraft's track (control points of a polyline or cubic
B-spline on a fixed time grid, ``TrajectorySet``) and the biases b of the radars involved.
Minimise the weighted sum of residuals (``TrackBiasProblem``): point residuals (range,
azimuth, height) for plots with altitude, arc residuals (range, azimuth; elevation free)
for plots without.

Two solvers:
* ``gauss-newton`` (default): Gauss-Newton on (track, b) with the track eliminated by a
  sparse factorisation (Schur complement), a few iterations per aircraft.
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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_bias.estimators.base import (EstimateResult, Estimator, EstimatorConfig,
                                        EstimatorInput, SiteFrames, Timer, TrackBiasProblem,
                                        TrajectoryModelConfig, biases_from_information,
                                        overlap_mask, register_estimator, segment_tracks,
                                        TIME_OFFSET)
from radar_bias.model.types import BIAS_PARAMETERS

SOLVERS = ("gauss-newton", "hooke-jeeves")


@dataclass
class ParametricConfig(EstimatorConfig, TrajectoryModelConfig):
    solver: str = "gauss-newton"
    overlap_window_s: float = 30.0        # a plot counts as overlap if another radar saw the aircraft within this
    min_plots_per_radar: int = 10         # per aircraft; fewer plots of a radar are dropped
    max_iterations: int = 15
    linear_trend: bool = False
    hooke_jeeves_max_evaluations: int = 4000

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
    estimated parameters of ``radar_slots`` (global radar indices), plus bookkeeping."""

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

    def global_index(self, n_e: int) -> np.ndarray:
        return (self.radar_slots[:, None] * n_e + np.arange(n_e)).ravel()

    def add_to(self, s_tot, eta_tot, used, n_e: int, weight: float = 1.0) -> None:
        g = self.global_index(n_e)
        s_tot[np.ix_(g, g)] += weight * self.information
        eta_tot[g] += weight * self.eta
        used[self.radar_slots] += self.plots_per_slot

    def summary(self, sites) -> dict:
        return {"aircraft_id": self.aircraft_id, "radars": [sites[i].radar_id for i in self.radar_slots],
                "estimate": self.estimate.tolist(), "plots": self.plots, "iterations": self.iterations}


@register_estimator
class ParametricEstimator(Estimator):
    name = "parametric"
    config_class = ParametricConfig

    def estimate(self, data: EstimatorInput) -> EstimateResult:
        cfg = self.config
        with Timer() as timer:
            out = self._estimate(data)
        out.seconds = timer.seconds
        return out

    def _estimate(self, data):
        cfg = self.config
        est = cfg.estimated_parameters
        contributions = self.aircraft_contributions(data)
        rejected = self.contribution_outliers(data.sites, contributions)
        kept = [c for c, r in zip(contributions, rejected) if not r]
        biases, cinfo = self.combine(data.sites, kept)
        info = dict(cinfo, solver=cfg.solver, aircraft_used=len(kept),
                    aircraft_rejected=int(np.sum(rejected)),
                    gauss_newton_iterations=int(sum(c.iterations for c in contributions)),
                    per_aircraft=[c.summary(data.sites) for c in kept],
                    estimated_parameters=[BIAS_PARAMETERS[i] for i in est])
        if cfg.solver == "hooke-jeeves":
            info["hooke_jeeves_evaluations"] = int(sum(c.evaluations for c in contributions))
        if cfg.linear_trend and kept:
            info["linear_trend"] = self._fit_trend(data.sites, est, [c.trend for c in kept], biases)
        return EstimateResult(self.name, biases, info, 0.0)

    # --- the per-aircraft contributions and their combination (also used by
    # estimators.accumulate, which sums them over a whole stream)
    def aircraft_contributions(self, data: EstimatorInput, initial_biases=None,
                               geometry: SiteFrames | None = None) -> list["AircraftContribution"]:
        """Stage 1: one ``AircraftContribution`` (S_a, eta_a; trajectory eliminated) per
        aircraft with plots of two or more radars in overlap. ``initial_biases`` (n_sites,
        4): where the per-aircraft problems start (default zero biases)."""
        cfg = self.config
        sites, plots = data.sites, data.plots
        est = cfg.estimated_parameters
        m = len(sites)
        geo = SiteFrames(sites, data.frame) if geometry is None else geometry
        segment = segment_tracks(data.aircraft_id, plots.time_s, cfg.max_gap_s)
        keep = overlap_mask(plots, data.aircraft_id, cfg.overlap_window_s)
        rows_all = np.flatnonzero(keep)
        aircraft = data.aircraft_id[rows_all]
        order = rows_all[np.argsort(aircraft, kind="stable")]
        bounds = np.flatnonzero(np.diff(data.aircraft_id[order])) + 1
        out = []
        for rows in np.split(order, bounds):
            if rows.size == 0:
                continue
            counts = np.bincount(plots.radar[rows], minlength=m)
            ok_radar = counts >= cfg.min_plots_per_radar
            if ok_radar.sum() < 2:
                continue
            rows = rows[ok_radar[plots.radar[rows]]]
            sub = plots.select(rows)
            prob = TrackBiasProblem(geo, sub, segment[rows], est, cfg)
            x0 = prob.initial_state(initial_biases)
            evaluations = 0
            if cfg.solver == "hooke-jeeves":
                x, res = self._solve_hooke_jeeves(prob, x0)
                evaluations = res["evaluations"]
            else:
                x, res = prob.solve(x0, max_iterations=cfg.max_iterations)
            out.append(AircraftContribution(
                aircraft_id=int(data.aircraft_id[rows[0]]), radar_slots=prob.radar_slots.copy(),
                information=res["information"], eta=res["eta"],
                plots_per_slot=np.bincount(prob.slot, minlength=prob.radar_slots.size),
                estimate=x[prob.n_traj:].copy(), iterations=int(res["iterations"]),
                evaluations=int(evaluations), plots=int(rows.size),
                t_min=float(np.min(sub.time_s)), t_max=float(np.max(sub.time_s)),
                trend=self._trend_term(prob, geo, res, x) if cfg.linear_trend else None))
        return out

    def contribution_outliers(self, sites, contributions, reference=None) -> np.ndarray:
        """Per-aircraft outlier test: True where a contribution is to be left out of the
        combination. ``reference``: the combined estimate to test against, if the caller
        has one (the live accumulator tests each aircraft once, when it closes, against
        the estimate then). Leaves every contribution in (no test configured)."""
        return np.zeros(len(contributions), bool)

    def combine(self, sites, contributions, extra=None):
        """Stage 2: b = (sum_a S_a)^+ sum_a eta_a under the sum-zero constraint.
        ``extra``: an already summed (S, eta, plots per radar) to add (the accumulator's)."""
        est = self.config.estimated_parameters
        n_e, m = len(est), len(sites)
        s_tot, eta_tot, used = (np.zeros((m * n_e, m * n_e)), np.zeros(m * n_e),
                                np.zeros(m, dtype=np.int64)) if extra is None else \
            (extra[0].copy(), extra[1].copy(), extra[2].copy())
        for c in contributions:
            c.add_to(s_tot, eta_tot, used, n_e)
        return biases_from_information(sites, np.arange(m), est, s_tot, eta=eta_tot,
                                       config=self.config, plots_used=used)

    # --- Hooke-Jeeves over the biases, the track minimised out per trial
    def _solve_hooke_jeeves(self, prob: TrackBiasProblem, x0):
        cfg = self.config
        est = prob.estimated
        nb = prob.n_bias
        # search in the subspace where the time offsets sum to zero (the common offset
        # is unobservable; searching along it would only wander)
        basis = np.eye(nb)
        if TIME_OFFSET in est:
            u = np.zeros(nb)
            u[est.index(TIME_OFFSET)::prob.n_est] = 1.0
            q, _ = np.linalg.qr(np.column_stack([u, np.eye(nb)]))
            basis = q[:, 1:nb]
        # coordinates scaled so that unit steps are comparable (about a metre at 100 km)
        unit = np.tile(np.array([1.0, 1e-5, 1e-5, 5e-3])[est], prob.radar_slots.size)
        basis = basis * unit[:, None]
        state = {"traj": x0[:prob.n_traj].copy()}

        def profile(y):
            xb = basis @ y
            xt = prob.solve_trajectory(np.concatenate([state["traj"], xb]))
            state["traj"] = xt[:prob.n_traj]
            return prob.cost(xt)

        y0 = np.linalg.lstsq(basis, x0[prob.n_traj:], rcond=None)[0]
        y, _, evals = hooke_jeeves(profile, y0, step=np.full(y0.size, 64.0),
                                   min_step=0.01, max_evaluations=cfg.hooke_jeeves_max_evaluations)
        xb = basis @ y
        x = prob.solve_trajectory(np.concatenate([state["traj"], xb]))
        f, jt, jb = prob.evaluate(x)
        s, *_ = prob.reduced_normal(x, f, jt, jb)
        p0 = prob.prior_precision
        return x, {"information": s, "eta": s @ xb + p0 @ xb, "iterations": 0,
                   "evaluations": evals}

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
        return prob.radar_slots, mean, res["information"], res["eta"]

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
