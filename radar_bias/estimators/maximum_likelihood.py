"""Maximum-likelihood reference: every radar and every aircraft in one joint problem.

Unknowns: the control points of every track segment (``TrajectorySet``: polyline or cubic
B-spline on a fixed time grid), the bias parameters of every radar and, unless the
altitudes are taken as exact heights, the altitude nuisance (a, dT) shared by all radars
(``estimators.altitude``). Under Gaussian noise the likelihood is maximal where the
weighted residual sum of ``TrackBiasProblem`` is minimal (the same residuals as the
parametric method, all aircraft at once). Solved with the package's sparse Gauss-Newton
(``solver: gauss-newton``, default: the tracks eliminated per step by a sparse LU of
J_c^T J_c, a dense solve for the biases, a trust region on the bias step and a
backtracking line search), or with ``scipy.optimize.least_squares`` (``solver:
least-squares``: method 'trf', an analytic sparse Jacobian, ``x_scale='jac'``, lsmr
trust-region steps; the same optimum, ~50x slower).

Defences (issue 12): the joint fit starts from the parametric estimate, which cannot run
away (per-aircraft fits combined with a consistency test of every aircraft against the
others, ``parametric``); it takes the plots and aircraft that estimate accepted (rejected
plots and inconsistent aircraft stay out), rejects plots whose residual is an outlier at
the joint solution (``outlier_probability``) and solves again. Every radar's self-checks
(``checks``): the last Gauss-Newton step and the Newton decrement of its parameters, the
iterations, the residual chi^2/dof, the conditioning.

Covariance: with J = [J_c, J_b] at the solution, the bias information with the tracks as
nuisance parameters is the Schur complement

    S = J_b^T J_b - J_b^T J_c (J_c^T J_c)^-1 J_c^T J_b,      cov(b) = S^+

(with the time-offset sum-zero constraint and the altitude nuisance eliminated,
``biases_from_information``), raised where the per-aircraft scores scatter more than S
says (``checks.score_inflation``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from radar_bias.model.types import BIAS_PARAMETERS
from radar_bias.estimators.altitude import choose_altitude_model, nuisance_count
from radar_bias.estimators.base import (EstimateResult, Estimator, EstimatorConfig,
                                        EstimatorInput, SiteFrames, Timer, TrackBiasProblem,
                                        TrajectoryModelConfig, biases_from_information,
                                        overlap_mask, register_estimator, resolve_biases,
                                        segment_tracks, summary)
from radar_bias.estimators.checks import RadarCheck, apply_checks, newton_decrement, step_in_sigmas

SOLVERS = ("least-squares", "gauss-newton")


@dataclass
class MaximumLikelihoodConfig(EstimatorConfig, TrajectoryModelConfig):
    solver: str = "gauss-newton"       # "least-squares": scipy trf+lsmr (exact same optimum, ~50x slower here)
    overlap_only: bool = True          # drop plots of aircraft-time seen by one radar only
    overlap_window_s: float = 30.0
    max_iterations: int = 50           # least_squares max_nfev / Gauss-Newton iterations
    ftol: float = 1e-10
    start: str = "parametric"          # "parametric" (robust start, its plots and aircraft) | "zero"
    outlier_probability: float = 1e-6  # a plot whose residual chi^2 is rarer is rejected
    outlier_rounds: int = 3

    def validate(self):
        super().validate()
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}")
        if self.spline_degree not in (1, 3):
            raise ValueError("spline_degree must be 1 (polyline) or 3 (cubic B-spline)")
        if not (self.grid_step_s > 0 and self.max_gap_s > 0 and self.overlap_window_s > 0):
            raise ValueError("grid_step_s, max_gap_s and overlap_window_s must be > 0")
        if self.max_iterations < 1:
            raise ValueError("max_iterations must be >= 1")
        if self.start not in ("parametric", "zero"):
            raise ValueError("start must be 'parametric' or 'zero'")
        if not 0 < self.outlier_probability < 1 or self.outlier_rounds < 0:
            raise ValueError("outlier_probability in (0, 1), outlier_rounds >= 0")


def joint_problem(data: EstimatorInput, config, overlap_only: bool, n_alt: int = 0,
                  rows=None) -> TrackBiasProblem | None:
    """The problem over all associated plots (optionally only overlap plots, or only
    ``rows``)."""
    plots = data.plots
    segment = segment_tracks(data.aircraft_id, plots.time_s, config.max_gap_s)
    if rows is not None:
        keep = np.zeros(len(plots), bool)
        keep[rows] = True
        segment = np.where(keep, segment, -1)
    elif overlap_only:
        segment = np.where(overlap_mask(plots, data.aircraft_id, config.overlap_window_s),
                           segment, -1)
    if not np.any(segment >= 0):
        return None
    geo = SiteFrames(data.sites, data.frame)
    return TrackBiasProblem(geo, plots, segment, config.estimated_parameters, config, n_alt=n_alt)


@register_estimator
class MaximumLikelihoodEstimator(Estimator):
    name = "maximum-likelihood"
    config_class = MaximumLikelihoodConfig

    def estimate(self, data: EstimatorInput) -> EstimateResult:
        with Timer() as timer:
            out = self._estimate(data)
        out.seconds = timer.seconds
        return out

    def _start(self, data, n_alt):
        """(start vector over the global parameters or None, rows, aircraft left out)."""
        cfg = self.config
        if cfg.start != "parametric":
            return None, None, [], None
        from radar_bias.estimators.parametric import ParametricConfig, ParametricEstimator
        names = {f for f in ParametricConfig.__dataclass_fields__}
        # the trajectory model, altitude model and checks are shared; the solver settings are
        # the parametric method's own
        own = {"solver", "max_iterations", "outlier_probability", "outlier_rounds"}
        pcfg = ParametricConfig(**{k: v for k, v in vars(cfg).items() if k in names and k not in own})
        par = ParametricEstimator(pcfg)
        par.estimate(data)
        st = par.start
        if not st["rows"]:
            return None, None, st["rejected_aircraft"], None
        x = st["estimate"] if st["n_alt"] == n_alt else None
        return x, np.concatenate(st["rows"]), st["rejected_aircraft"], st["altitude_model"]

    def _estimate(self, data):
        cfg = self.config
        est = cfg.estimated_parameters
        m, n_e = len(data.sites), len(est)
        geo_alt = np.array([s.reports_altitude for s in data.sites], bool)
        any_alt = bool(np.any(np.isfinite(data.plots.altitude_m) & geo_alt[data.plots.radar]))
        n_alt = nuisance_count(cfg.altitude_model, any_alt)
        x_start, rows, left_out, decided = self._start(data, n_alt)
        if decided is not None and cfg.altitude_model == "auto":
            # the start's choice of altitude model (made with the nuisance held per aircraft,
            # where a joint fit could wander along it when few aircraft determine it)
            if decided == "geometric" and x_start is not None:
                x_start = x_start[:m * n_e]
            n_alt = n_alt if decided == "pressure" else 0
        else:
            decided = None
        prob = joint_problem(data, cfg, cfg.overlap_only, n_alt, rows=rows)
        if prob is None:
            biases, cinfo = biases_from_information(data.sites, np.arange(m), est, None,
                                                    estimate=np.zeros(m * n_e), config=cfg)
            checks = [RadarCheck() for _ in data.sites]
            return EstimateResult(self.name, biases, dict(summary(cinfo), plots_used=0,
                                                          **apply_checks(biases, checks, cfg, est)), 0.0)
        gidx = prob.global_index(m)
        if x_start is not None:
            b0 = np.zeros((m, 4))
            b0[:, est] = x_start[:m * n_e].reshape(m, n_e)
            x0 = prob.initial_state(b0, x_start[m * n_e:] if n_alt else None)
        else:
            x0 = prob.initial_state()
        prob.prior_centre = x0[prob.n_traj:].copy()
        hold = prob.n_alt and decided is None and cfg.altitude_model == "auto"
        if hold:
            # no start's choice: solve with the nuisance held at 0 (its information still
            # computed) and test exact heights on that information first
            prob.hold_nuisance = True
        if cfg.solver == "gauss-newton":
            x, res = prob.solve(x0, max_iterations=cfg.max_iterations)
            iterations = res["iterations"]
            if hold:
                eta0 = res["eta"]
                _, ci0 = biases_from_information(data.sites, prob.radar_slots, est, res["information"],
                                                 eta=eta0, config=cfg, n_nuisance=prob.n_alt)
                decided = choose_altitude_model("auto", ci0["nuisance"], ci0["nuisance_covariance"],
                                                cfg.altitude_test_probability)[0]
                if decided == "pressure":
                    prob.hold_nuisance = False
                    x, res = prob.solve(x, max_iterations=cfg.max_iterations)
                    iterations += res["iterations"]
            for _ in range(cfg.outlier_rounds):
                if not prob.reject_outliers(x, cfg.outlier_probability):
                    break
                x, res = prob.solve(x, max_iterations=cfg.max_iterations)
                iterations += res["iterations"]
            info_solver = {"iterations": int(iterations)}
            s, step, converged = res["information"], res["step"], res["converged"]
        else:
            x, info_solver = self._least_squares(prob, x0)
            s, *_ = prob.reduced_normal(x)
            step, converged = np.zeros(prob.n_bias), info_solver["status"] > 0
        xb = x[prob.n_traj:]
        s_red, g_s, *_ = prob.reduced_normal(x)
        used = np.zeros(m, dtype=np.int64)
        used[prob.radar_slots] = np.bincount(prob.slot, prob.active, minlength=prob.radar_slots.size)
        n_glob = m * n_e + prob.n_alt
        s_full = np.zeros((n_glob, n_glob))
        s_full[np.ix_(gidx, gidx)] = s
        x_full = np.zeros(n_glob)
        x_full[gidx] = xb
        eta = np.zeros(n_glob)
        eta[gidx] = res["eta"] if cfg.solver == "gauss-newton" else s @ xb - g_s
        _, cluster = np.unique(data.aircraft_id[prob_rows(prob, data)], return_inverse=True)
        base_scores = prob.cluster_scores(x, cluster)

        def scores(x_glob):
            # scores at the estimate, moved linearly to x_glob (the nuisance at 0 when exact
            # heights are chosen): s_a(x') = s_a(x) + S_a (x' - x) ~ s_a(x) for small moves
            out = np.zeros((base_scores.shape[0], n_glob))
            out[:, gidx] = base_scores
            return out

        biases, cinfo, alt_report = resolve_biases(data.sites, est, s_full, eta, cfg, prob.n_alt,
                                                   plots_used=used, score_fn=scores,
                                                   decided=decided)
        cov = cinfo["covariance"]
        step_full = np.zeros(n_glob)
        step_full[gidx] = step
        g_full = np.zeros(n_glob)
        g_full[gidx] = g_s
        steps = step_in_sigmas(step_full[:m * n_e], cov, np.arange(m), n_e)
        decrement = newton_decrement(g_full[:m * n_e], cov, m, n_e)
        chi2, dof = prob.radar_chi2(x)
        rejected = np.bincount(prob.slot, ~prob.active, minlength=prob.radar_slots.size)
        out_of = {int(a) for a in left_out}
        radars_of_left_out = np.zeros(m, np.int64)
        if out_of:
            sel = np.isin(data.aircraft_id, list(out_of))
            for r in np.unique(data.plots.radar[sel]):
                radars_of_left_out[r] = len(np.unique(data.aircraft_id[sel & (data.plots.radar == r)]))
        checks = []
        for i in range(m):
            ck = RadarCheck(iterations=int(info_solver["iterations"]), step_sigma=float(steps[i]),
                            gradient_norm=float(decrement[i]), converged=bool(converged),
                            rejected_aircraft=int(radars_of_left_out[i]),
                            covariance_scale=float(np.max(cinfo["inflation"][i * n_e:(i + 1) * n_e])))
            k = np.flatnonzero(prob.radar_slots == i)
            if k.size:
                ck.chi2, ck.dof, ck.rejected_plots = float(chi2[k[0]]), float(dof[k[0]]), int(rejected[k[0]])
            checks.append(ck)
        verdict = apply_checks(biases, checks, cfg, est)
        info = dict(summary(cinfo), solver=cfg.solver, unknowns=int(x.size), plots=int(prob.active.sum()),
                    segments=int(prob.segment_labels.size), start=cfg.start,
                    estimated_parameters=[BIAS_PARAMETERS[i] for i in est],
                    altitude_model=alt_report, **info_solver, **verdict)
        return EstimateResult(self.name, biases, info, 0.0)

    def _least_squares(self, prob: TrackBiasProblem, x0):
        """scipy least_squares on [f(x); L^T (b - c)] where L L^T = P0 (the weak bias prior
        and the time-offset gauge, see TrackBiasProblem.prior_precision)."""
        chol = np.linalg.cholesky(prob.prior_precision) if prob.n_bias else np.zeros((0, 0))
        nt = prob.n_traj

        def fun(x):
            return np.concatenate([prob.evaluate(x, jacobian=False), chol.T @ (x[nt:] - prob.prior_centre)])

        def jac(x):
            _, jt, jb = prob.evaluate(x)
            top = sp.hstack([jt, jb], format="csr")
            bottom = sp.hstack([sp.csr_matrix((chol.shape[0], nt)), sp.csr_matrix(chol.T)])
            return sp.vstack([top, bottom], format="csr")

        res = least_squares(fun, x0, jac=jac, method="trf", x_scale="jac", tr_solver="lsmr",
                            max_nfev=self.config.max_iterations, ftol=self.config.ftol,
                            xtol=1e-12, gtol=1e-12)
        return res.x, {"iterations": int(res.nfev), "status": int(res.status),
                       "cost": float(res.cost)}


def prob_rows(prob: TrackBiasProblem, data: EstimatorInput) -> np.ndarray:
    """Indices into ``data.plots`` of the problem's plots (its ``plots`` are the rows of
    ``data.plots`` with a segment, in order)."""
    return prob.source_rows
