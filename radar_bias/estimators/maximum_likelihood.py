"""Maximum-likelihood reference: every radar and every aircraft in one joint problem.

Unknowns: the control points of every track segment (``TrajectorySet``: polyline or cubic
B-spline on a fixed time grid) and the bias parameters of every radar. Under Gaussian noise
the likelihood is maximal where the weighted residual sum of ``TrackBiasProblem`` is
minimal (the same residuals as the parametric method, all aircraft at once). Solved with
the package's sparse Gauss-Newton (``solver: gauss-newton``, default: the tracks eliminated
per step by a sparse LU of J_c^T J_c, a dense solve for the biases), or with
``scipy.optimize.least_squares`` (``solver: least-squares``: method 'trf', an analytic sparse
Jacobian — each plot touches degree+1 control points of its own track and its radar's
biases, the pattern ``jac_sparsity`` would describe — ``x_scale='jac'``, lsmr trust-region
steps). Both reach the same optimum; on default.yaml (86k plots, 60k unknowns) the first
takes ~8 s, the second ~400 s (lsmr converges slowly through the bias columns).

Covariance: with J = [J_c, J_b] at the solution, the bias information with the tracks as
nuisance parameters is the Schur complement

    S = J_b^T J_b - J_b^T J_c (J_c^T J_c)^-1 J_c^T J_b,      cov(b) = S^+

(with the time-offset sum-zero constraint; ``biases_from_information``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from radar_bias.model.types import BIAS_PARAMETERS
from radar_bias.estimators.base import (EstimateResult, Estimator, EstimatorConfig,
                                        EstimatorInput, SiteFrames, Timer, TrackBiasProblem,
                                        TrajectoryModelConfig, biases_from_information,
                                        overlap_mask, register_estimator, segment_tracks)

SOLVERS = ("least-squares", "gauss-newton")


@dataclass
class MaximumLikelihoodConfig(EstimatorConfig, TrajectoryModelConfig):
    solver: str = "gauss-newton"       # "least-squares": scipy trf+lsmr (exact same optimum, ~50x slower here)
    overlap_only: bool = True          # drop plots of aircraft-time seen by one radar only
    overlap_window_s: float = 30.0
    max_iterations: int = 50           # least_squares max_nfev / Gauss-Newton iterations
    ftol: float = 1e-10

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


def joint_problem(data: EstimatorInput, config, overlap_only: bool) -> TrackBiasProblem | None:
    """The problem over all associated plots (optionally only overlap plots)."""
    plots = data.plots
    segment = segment_tracks(data.aircraft_id, plots.time_s, config.max_gap_s)
    if overlap_only:
        segment = np.where(overlap_mask(plots, data.aircraft_id, config.overlap_window_s),
                           segment, -1)
    if not np.any(segment >= 0):
        return None
    geo = SiteFrames(data.sites, data.frame)
    return TrackBiasProblem(geo, plots, segment, config.estimated_parameters, config)


@register_estimator
class MaximumLikelihoodEstimator(Estimator):
    name = "maximum-likelihood"
    config_class = MaximumLikelihoodConfig

    def estimate(self, data: EstimatorInput) -> EstimateResult:
        with Timer() as timer:
            out = self._estimate(data)
        out.seconds = timer.seconds
        return out

    def _estimate(self, data):
        cfg = self.config
        est = cfg.estimated_parameters
        m = len(data.sites)
        prob = joint_problem(data, cfg, cfg.overlap_only)
        if prob is None:
            biases, cinfo = biases_from_information(data.sites, np.arange(m), est, None,
                                                    estimate=np.zeros(m * len(est)), config=cfg)
            return EstimateResult(self.name, biases, dict(cinfo, plots_used=0), 0.0)
        x0 = prob.initial_state()
        if cfg.solver == "gauss-newton":
            x, res = prob.solve(x0, max_iterations=cfg.max_iterations)
            info_solver = {"iterations": res["iterations"]}
            s = res["information"]
        else:
            x, info_solver = self._least_squares(prob, x0)
            f, jt, jb = prob.evaluate(x)
            s, *_ = prob.reduced_normal(x, f, jt, jb)
        xb = x[prob.n_traj:]
        used = np.zeros(m, dtype=np.int64)
        used[prob.radar_slots] = np.bincount(prob.slot, minlength=prob.radar_slots.size)
        estimate = np.zeros(m * len(est))
        gidx = (prob.radar_slots[:, None] * len(est) + np.arange(len(est))).ravel()
        estimate[gidx] = xb
        s_full = np.zeros((m * len(est), m * len(est)))
        s_full[np.ix_(gidx, gidx)] = s
        biases, cinfo = biases_from_information(data.sites, np.arange(m), est, s_full,
                                                estimate=estimate, config=cfg, plots_used=used)
        info = dict(cinfo, solver=cfg.solver, unknowns=int(x.size), plots=int(prob.n),
                    segments=int(prob.segment_labels.size),
                    estimated_parameters=[BIAS_PARAMETERS[i] for i in est], **info_solver)
        return EstimateResult(self.name, biases, info, 0.0)

    def _least_squares(self, prob: TrackBiasProblem, x0):
        """scipy least_squares on [f(x); L^T b] where L L^T = P0 (the weak bias prior and the
        time-offset gauge, see TrackBiasProblem.prior_precision)."""
        chol = np.linalg.cholesky(prob.prior_precision) if prob.n_bias else np.zeros((0, 0))
        nt = prob.n_traj

        def fun(x):
            return np.concatenate([prob.evaluate(x, jacobian=False), chol.T @ x[nt:]])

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
