"""How the estimators read the reported altitude (``PlotBatch.altitude_m``).

In real data the altitude of an SSR plot is the transponder's pressure altitude (Mode C/S,
ISA at 1013.25 hPa), not the height above the ellipsoid the geometry needs; a scenario bag
may hold either, and nothing says which (docs/design.md section 3). Both are members of
one family with two parameters shared by every radar (all radars read the same
transponders on the same day):

    h = z + a + dT * F(z)

z the reported altitude, h the height above the ellipsoid, F(z) = int_0^z dH / T_isa(H)
(``model.atmosphere.height_per_isa_kelvin_m``: metres of true altitude per kelvin of ISA
deviation, ~35 m/K at FL330). Exact heights are a = dT = 0. A pressure altitude on a day
(QNH, ISA deviation dT, geoid undulation N) is h = z(H) + N with H = (z - H_p0) +
dT (F(z) - F(H_p0)) (the hypsometric relation, ``model.atmosphere``): offset
a = N - H_p0 - dT F(H_p0) and the same dT, to within the geopotential-to-geometric term
z^2 / r0 (16 m at 10 km, of which a and dT absorb all but ~1 m over the levels
aircraft fly).

The noise is on the reported value z, so a residual of the trajectory methods is taken in
that domain: (h(x) - z - a - dT F(z)) / (sigma_h (1 + dT / T_isa(z))), the height residual
divided by the relation's slope dh/dz (without it, a large negative dT would shrink the
altitude noise and the fit would chase that: on exact heights it found dT = -25 K).

``altitude_model`` (a field of every estimator's config):

* ``geometric``: a = dT = 0, the reported altitude is the height;
* ``pressure``: a and dT are estimated with the biases, as nuisance parameters (the
  trajectory methods and the CRLB add them to the unknowns; the pairwise methods to their
  linear model, through the height at which each plot is placed);
* ``auto`` (default): ``pressure`` wherever the nuisance is determined by the data (the
  precision it costs on exact heights is what docs/design.md section 3 reports), else
  ``geometric``.

The estimate of (a, dT) and its covariance is reported in ``info["altitude_model"]``.
"""
from __future__ import annotations

import numpy as np

from radar_bias.model.atmosphere import height_per_isa_kelvin_m

ALTITUDE_MODELS = ("auto", "pressure", "geometric")
ALTITUDE_NUISANCE = ("altitude_offset_m", "isa_deviation_k")
# weak priors of the nuisance while iterating (removed from the reported information):
# far wider than any day's offset (QNH 950-1050 hPa: -300..+530 m) and deviation (+-30 K)
NUISANCE_PRIOR_SIGMA = np.array([1000.0, 50.0])


def nuisance_count(model: str, any_altitude: bool) -> int:
    """Number of altitude nuisance parameters (0 or 2) for a model and data."""
    if model not in ALTITUDE_MODELS:
        raise ValueError(f"altitude_model must be one of {ALTITUDE_MODELS}, not {model!r}")
    return 2 if (model != "geometric" and any_altitude) else 0


def altitude_design(z) -> np.ndarray:
    """d h / d (a, dT) at reported altitudes z (n,) -> (n, 2): (1, F(z)); zero rows where z
    is NaN."""
    z = np.asarray(z, dtype=float)
    fin = np.isfinite(z)
    out = np.zeros((z.size, 2))
    out[fin, 0] = 1.0
    out[fin, 1] = height_per_isa_kelvin_m(z[fin])
    return out


def height_slope_per_kelvin(z) -> np.ndarray:
    """dF/dz = 1 / T_isa(z) (1/K) at reported altitudes z (zero where NaN): with it the
    slope of the relation, dh/dz = 1 + dT / T_isa(z)."""
    from radar_bias.model.atmosphere import isa_temperature_k
    z = np.asarray(z, dtype=float)
    out = np.zeros(z.shape)
    fin = np.isfinite(z)
    out[fin] = 1.0 / isa_temperature_k(z[fin])
    return out


def geometric_height(z, nuisance=None) -> np.ndarray:
    """Height above the ellipsoid of reported altitudes z under nuisance (a, dT) (None or
    empty: z itself). NaN stays NaN."""
    z = np.asarray(z, dtype=float)
    if nuisance is None or len(nuisance) == 0:
        return z
    a, dt = float(nuisance[0]), float(nuisance[1])
    out = z.copy()
    fin = np.isfinite(z)
    out[fin] = z[fin] + a + dt * height_per_isa_kelvin_m(z[fin])
    return out


def nuisance_report(estimate, covariance, model: str) -> dict:
    """``info["altitude_model"]``: the model used and, when fitted, (a, dT) with sigmas."""
    out = {"model": model}
    if estimate is not None and len(estimate):
        sig = np.sqrt(np.maximum(np.diag(np.asarray(covariance, float)), 0.0))
        for k, name in enumerate(ALTITUDE_NUISANCE):
            out[name] = float(estimate[k])
            out["sigma_" + name] = float(sig[k])
    return out


def nuisance_status_values(report: dict | None) -> dict:
    """The estimator node's /diagnostics values of an ``info["altitude_model"]`` report:
    ``altitude_model`` (pressure | geometric) and, when fitted, (a, dT) as ``repr`` strings
    (exact round trip through ``report_of_status_values``); {} without a report."""
    if not report or "model" not in report:
        return {}
    out = {"altitude_model": str(report["model"])}
    if report["model"] == "pressure":
        out.update({name: repr(float(report[name])) for name in ALTITUDE_NUISANCE if name in report})
    return out


def report_of_status_values(values: dict) -> dict | None:
    """The altitude report ({"model": ..., a, dT}) back from the estimator node's
    /diagnostics values (``nuisance_status_values``); None when they hold none."""
    model = (values or {}).get("altitude_model")
    if model not in ALTITUDE_MODELS:
        return None
    out = {"model": model}
    out.update({name: float(values[name]) for name in ALTITUDE_NUISANCE if name in values})
    return out


def wald_statistic(nuisance, covariance) -> float:
    """nu^T C^-1 nu: how far the fitted nuisance is from exact heights (nu = 0), chi^2
    with 2 degrees of freedom when the altitudes are exact heights."""
    nu = np.asarray(nuisance, float)
    c = np.asarray(covariance, float)
    if nu.size == 0 or not np.all(np.isfinite(c)):
        return 0.0
    return float(nu @ np.linalg.pinv(c, rcond=1e-12, hermitian=True) @ nu)


# a day's nuisance lies within these (QNH 950-1050 hPa and the geoid: -400..+650 m; ISA
# deviations beyond 40 K do not occur at flight levels) ...
PLAUSIBLE_NUISANCE = np.array([1000.0, 40.0])
# ... and ``auto`` fits it only where the data determine it this well (m, K): a few
# aircraft at one or two levels leave it trading with range offsets and gains
DETERMINED_NUISANCE_SIGMA = np.array([100.0, 5.0])


def choose_altitude_model(model: str, nuisance, covariance, test_probability: float):
    """(model used, Wald statistic): ``auto`` keeps the fitted nuisance (``pressure``) when
    exact heights are rejected at ``test_probability`` (chi^2, 2 dof) and the fit is a
    plausible day determined by the data (``PLAUSIBLE_NUISANCE``,
    ``DETERMINED_NUISANCE_SIGMA``), else ``geometric``: on exact heights it then costs
    nothing in (1 - p) of the data sets, and the fitted pressure model (sigmas up to ~1.5 x
    larger on range offsets) in the others."""
    from scipy.stats import chi2
    w = wald_statistic(nuisance, covariance) if nuisance is not None else 0.0
    if model != "auto":
        return model, w
    if nuisance is None or len(nuisance) == 0:
        return "geometric", w
    nu = np.asarray(nuisance, float)
    sig = np.sqrt(np.maximum(np.diag(np.asarray(covariance, float)), 0.0))
    usable = bool(np.all(np.abs(nu) <= PLAUSIBLE_NUISANCE[:nu.size])
                  and np.all(sig <= DETERMINED_NUISANCE_SIGMA[:nu.size]))
    return ("pressure" if usable and w > chi2.isf(test_probability, nu.size) else "geometric"), w
