"""Shared helpers of the estimator tests: truth in the published convention, z-scores."""
import numpy as np
from scipy.stats import chi2

from radar_bias.evaluation.bound import crlb


def truth_matrix(true_biases, estimate_time):
    """(m, 4) true biases with time offsets shifted to sum to zero (docs/design.md section 1)."""
    t = np.array([b.vector() for b in true_biases])
    if estimate_time:
        t[:, 3] -= t[:, 3].mean()
    return t


def z_scores(result, truth, bound):
    """(error / CRLB sigma) of every estimated parameter of every radar, radar-major."""
    from radar_bias.model.types import BIAS_PARAMETERS
    idx = [BIAS_PARAMETERS.index(p) for p in bound.estimated_parameters]
    est = np.array([b.vector() for b in result.biases])
    return ((est - truth)[:, idx] / bound.sigma[:, idx])


def rms_bound(n, p=1e-3):
    """RMS of n standard normal z-scores exceeds this with probability p."""
    return float(np.sqrt(chi2.ppf(1 - p, n) / n))


def truth_bound(scenario, estimate_gain, estimate_time, frame):
    """CRLB at the true positions, for a simulator scenario or a synthetic_traffic one."""
    if hasattr(scenario, "true_ecef"):
        pos, biases = frame.ecef_to_enu(scenario.true_ecef), scenario.true_biases
    else:
        assert scenario.frame == frame
        pos, biases = scenario.true_enu, scenario.biases
    return crlb(scenario.sites, scenario.plots, scenario.plots.truth_id, frame=frame,
                estimate_gain=estimate_gain, estimate_time=estimate_time, positions=pos,
                biases=biases)


def swap_targets(plots, radar=2, extra_range_m=2500.0, extra_azimuth_deg=0.6):
    """A primary track that swapped targets: half (the middle half in time) of ``radar``'s
    plots of its busiest aircraft seen by three radars replaced by a neighbour's
    ``extra_range_m`` further out and ``extra_azimuth_deg`` to the side, kept under the
    first aircraft's label. Returns (plots with the swap, that aircraft, swapped rows)."""
    p = plots
    ids, counts = np.unique(p.truth_id[(p.truth_id >= 0) & (p.radar == radar)], return_counts=True)
    into = next(a for a in ids[np.argsort(-counts)] if len(np.unique(p.radar[p.truth_id == a])) == 3)
    rows = np.flatnonzero((p.truth_id == into) & (p.radar == radar))
    t = p.time_s[rows]
    swapped = rows[(t > np.quantile(t, 0.25)) & (t < np.quantile(t, 0.75))]
    bad = p.with_columns(range_m=p.range_m.copy(), azimuth_rad=p.azimuth_rad.copy())
    bad.range_m[swapped] += extra_range_m
    bad.azimuth_rad[swapped] = np.mod(bad.azimuth_rad[swapped] + np.radians(extra_azimuth_deg), 2 * np.pi)
    return bad, into, swapped
