"""Self-checks of every estimator, per radar, and the verdict they give.

Every estimator fills one ``RadarCheck`` per radar and hands them to ``apply_checks``, which
makes a radar that fails any check ``valid: false`` (zeros, zero covariance, never NaN) and
records why. The result goes to ``EstimateResult.info["checks"]`` as a plain dict

    {radar_id: {"valid", "reason", "iterations", "step_sigma", "gradient_norm",
                "converged", "chi2", "dof", "chi2_dof", "condition_number",
                "covariance_scale", "rejected_plots", "rejected_aircraft"}}

(``reason`` is "" for a valid radar; the JSON of ``radar-bias estimate`` carries it, and
the estimator node puts it on /diagnostics). The checks, in the order they are applied:

1. *determined*: the information matrix determines every parameter of the radar with a
   sigma within ``max_sigma_*`` (``biases_from_information``);
2. *converged*: the last step of the solver moved none of the radar's parameters by more
   than ``max_step_sigma`` of its sigma (``step_sigma``), and the solver did not stop on a
   failed line search; ``gradient_norm`` is the Newton decrement sqrt(g^T P g) of the
   radar's block at the final estimate (g the gradient of the cost, P the covariance):
   how many sigmas one more Newton step would move it;
3. *residuals*: chi^2 per degree of freedom of the radar's residuals against its nominal
   noise (``chi2_dof``) at most ``max_chi2_dof``. Between 1 and that limit the model is
   imperfect but usable, and the covariance is inflated (below);
4. *conditioning*: the condition number of the radar's correlation matrix (its covariance
   block scaled to unit diagonal: near-collinear parameters such as range offset and gain
   over a narrow span of ranges) at most ``max_condition_number``;
5. *plausible*: every estimated parameter within ``max_abs_*`` (a solver that ran away
   ends far outside any physical bias; these limits are far wider than the safety gate of
   the estimator node and corrector, which is a separate, operational test).

Honest covariance (``score_inflation``): the estimators' information matrices assume the
noise model and independent plots. Where aircraft contribute more scatter than that (model
error, correlated residuals, manoeuvres), the cluster-robust ("sandwich") covariance over
aircraft, P M P with M = C/(C-1) sum_a s_a s_a^T (s_a the score, i.e. the gradient of the
cost, of aircraft a at the estimate; C aircraft), is larger than P. Where it is larger by
more than its own sampling scatter (twice sqrt(2 / C_j) relative, C_j the aircraft that
inform parameter j), the parameter's sigma is scaled up to the sandwich's, never down;
``covariance_scale`` reports the largest factor of the radar.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from radar_bias.model.types import BIAS_PARAMETERS, RadarBias


@dataclass
class RadarCheck:
    """The self-check figures of one radar (module docstring)."""

    iterations: int = 0
    step_sigma: float = 0.0
    gradient_norm: float = 0.0
    converged: bool = True
    chi2: float = 0.0
    dof: float = 0.0
    condition_number: float = 1.0
    covariance_scale: float = 1.0
    rejected_plots: int = 0
    rejected_aircraft: int = 0
    valid: bool = True
    reason: str = ""

    @property
    def chi2_dof(self) -> float:
        return float(self.chi2 / self.dof) if self.dof > 0 else 0.0

    def fail(self, reason: str) -> None:
        if self.valid:
            self.valid = False
            self.reason = reason

    def to_dict(self) -> dict:
        out = {k: (float(v) if isinstance(v, (float, np.floating)) else v)
               for k, v in asdict(self).items()}
        out["chi2_dof"] = self.chi2_dof
        for k in ("iterations", "rejected_plots", "rejected_aircraft"):
            out[k] = int(out[k])
        for k, v in out.items():          # JSON has no inf/NaN
            if isinstance(v, float) and not np.isfinite(v):
                out[k] = 1e300 if v > 0 else 0.0
        return out


def correlation_condition(cov4: np.ndarray, estimated: list[int]) -> float:
    """Condition number of the correlation matrix of the estimated parameters (1 for
    uncorrelated parameters; large when two are nearly collinear)."""
    c = np.asarray(cov4, float)[np.ix_(estimated, estimated)]
    d = np.sqrt(np.maximum(np.diag(c), 0.0))
    if not np.all(d > 0):
        return float("inf")
    ev = np.linalg.eigvalsh(c / np.outer(d, d))
    return float(ev.max() / ev.min()) if ev.min() > 0 else float("inf")


def step_in_sigmas(step: np.ndarray, cov: np.ndarray, radar_slots, n_est: int) -> np.ndarray:
    """Per radar slot: max over its parameters of |step_j| / sigma_j (0 where sigma is 0)."""
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    z = np.where(sig > 0, np.abs(step) / np.where(sig > 0, sig, 1.0), 0.0)
    return z[:len(radar_slots) * n_est].reshape(len(radar_slots), n_est).max(axis=1)


def newton_decrement(gradient: np.ndarray, cov: np.ndarray, n_radars: int, n_est: int) -> np.ndarray:
    """Per radar: sqrt(g_i^T P_ii g_i) of the radar's block (P the covariance)."""
    out = np.zeros(n_radars)
    for k in range(n_radars):
        sl = slice(k * n_est, (k + 1) * n_est)
        g = gradient[sl]
        out[k] = float(np.sqrt(max(g @ cov[sl, sl] @ g, 0.0)))
    return out


def significant_inflation(variance: np.ndarray, sandwich_variance: np.ndarray,
                          clusters: np.ndarray) -> np.ndarray:
    """sqrt(sandwich / model variance) per parameter where the excess is beyond the
    sandwich's own sampling scatter (2 sqrt(2 / C_j), C_j the clusters informing j), else 1."""
    p = np.asarray(variance, float)
    ratio = np.where(p > 0, np.asarray(sandwich_variance, float) / np.where(p > 0, p, 1.0), 1.0)
    significant = ratio > 1.0 + 2.0 * np.sqrt(2.0 / np.maximum(clusters, 1))
    return np.sqrt(np.where(significant, ratio, 1.0))


def score_inflation(cov: np.ndarray, scores: np.ndarray | None) -> np.ndarray:
    """Per-parameter sigma factors >= 1 from the cluster sandwich (module docstring).

    ``cov`` (nb, nb) the covariance P of the estimate (zeros for dropped parameters),
    ``scores`` (C, nb) one score vector per cluster (aircraft) at the estimate."""
    nb = cov.shape[0]
    if scores is None or len(scores) < 3:
        return np.ones(nb)
    s = np.asarray(scores, float)
    c = s.shape[0]
    meat = (s.T @ s) * (c / (c - 1.0))
    sand = cov @ meat @ cov
    p = np.diag(cov)
    # the sandwich is an estimate from C_j aircraft (those informing parameter j), of
    # relative standard deviation ~ sqrt(2 / C_j): only an excess beyond twice that is
    # evidence of scatter the model does not explain
    contrib = np.abs(s @ cov) > 1e-12 * np.sqrt(np.maximum(p, 1e-300))[None, :]
    return significant_inflation(p, np.diag(sand), contrib.sum(axis=0))


def apply_checks(biases: list[RadarBias], checks: list[RadarCheck], config,
                 estimated: list[int]) -> dict:
    """Judge every radar (module docstring); invalidates failing radars in place and
    returns ``{"checks": {radar_id: dict}}``. ``checks`` is parallel to ``biases``; a
    radar already invalid (undetermined) keeps its own reason if it has one."""
    out = {}
    limits = np.array([config.max_abs_range_offset_m, config.max_abs_range_gain,
                       config.max_abs_azimuth_offset_rad, config.max_abs_time_offset_s])
    for b, ck in zip(biases, checks):
        if not b.valid:
            ck.fail("undetermined: no overlap with another radar, or a sigma beyond its "
                    "max_sigma_* bound")
        if ck.valid and b.valid:
            ck.condition_number = correlation_condition(b.covariance, estimated)
            vec = b.vector()
            if not np.all(np.isfinite(vec)) or not np.all(np.isfinite(b.covariance)):
                ck.fail("non-finite estimate or covariance")
            elif not ck.converged or ck.step_sigma > config.max_step_sigma:
                ck.fail(f"not converged: last step {ck.step_sigma:.3g} sigma "
                        f"(limit {config.max_step_sigma:g}), {ck.iterations} iterations")
            elif ck.chi2_dof > config.max_chi2_dof:
                ck.fail(f"residual chi2/dof {ck.chi2_dof:.3g} exceeds {config.max_chi2_dof:g}: "
                        "noise model or association wrong")
            elif not ck.condition_number <= config.max_condition_number:
                ck.fail(f"ill-conditioned: correlation condition number {ck.condition_number:.3g} "
                        f"exceeds {config.max_condition_number:g}")
            else:
                far = [BIAS_PARAMETERS[j] for j in estimated if abs(vec[j]) > limits[j]]
                if far:
                    ck.fail("implausible (diverged): " + ", ".join(
                        f"|{p}| = {abs(getattr(b, p)):.3g} > {limits[BIAS_PARAMETERS.index(p)]:.3g}"
                        for p in far))
        if not ck.valid and b.valid:
            b.valid = False
            for p in BIAS_PARAMETERS:
                setattr(b, p, 0.0)
            b.covariance = np.zeros((4, 4))
        out[b.radar_id] = ck.to_dict()
    return {"checks": out}
