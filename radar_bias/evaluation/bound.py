"""Cramér–Rao lower bound of the radar bias parameters for the traffic actually seen.

Model (the one the parametric and maximum-likelihood estimators use,
``radar_bias.estimators.base.TrackBiasProblem``):

* each aircraft's track, split at gaps longer than ``max_gap_s``, is a 3-D curve
  x(t) = sum_k B_k(t) c_k on a fixed time grid of step ``grid_step_s`` (B-spline of degree
  ``spline_degree``: 1 = polyline with vertices c_k, 3 = cubic B-spline), with a weak
  Gaussian prior on the node accelerations (sigma ``accel_sigma_mps2``) — the trajectories
  are the nuisance parameters;
* plot of radar i at reported time tau: z_r = (1 + g_i) r_i(x(tau - dt_i)) + dr_i + w_r,
  z_az = az_i(x(tau - dt_i)) + da_i + w_az, and, when reported, z_h = h(x) + w_h, with
  independent Gaussian w of the sites' sigmas (``altitude_sigma_m`` for the height).

The Fisher information of all parameters is J^T J (J: Jacobian of the whitened
residuals, evaluated at the true positions when given, else at the tracks fitted to the
plots with the given biases and altitude nuisance, the plots that do not fit their track
left out as the estimators leave them out: another aircraft's, put on this one by the
association). The bias block with the tracks eliminated is the Schur
complement S = J_b^T J_b - J_b^T J_c (J_c^T J_c)^-1 J_c^T J_b, and the bound is its
inverse, under the constraint that the time offsets of radars linked by common aircraft sum
to zero (a common time offset is unobservable). Radars with no information (no overlap with
another radar) or in an exactly unobservable direction get sigma 0; ``observable`` is the
estimators' criterion (``EstimatorConfig.max_sigma_*``: every sigma within the EUROCONTROL
bound of its bias), so a radar that sees aircraft alone (information from track curvature
only, sigma of kilometres) is unobservable but keeps its finite sigma.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_bias.model.geodesy import LocalFrame
from radar_bias.model.types import BIAS_PARAMETERS, PlotTable, RadarBias, RadarSite


@dataclass
class BoundResult:
    radar_ids: list
    estimated_parameters: list      # names, subset of BIAS_PARAMETERS
    covariance: np.ndarray          # (n_radars, 4, 4), zeros where not estimated/observable
    sigma: np.ndarray               # (n_radars, 4) sqrt of the diagonal
    observable: np.ndarray          # (n_radars,) bool
    condition_number: float         # of the (diagonally scaled, constrained) information
    information: np.ndarray         # S over (radar, estimated parameter), radar-major
    plots_used: np.ndarray          # (n_radars,)
    nuisance_sigma: np.ndarray | None = None   # altitude nuisance (a, dT) sigmas, when fitted

    def sigma_of(self, radar_id: str) -> dict:
        i = self.radar_ids.index(radar_id)
        return {p: float(self.sigma[i, BIAS_PARAMETERS.index(p)]) for p in self.estimated_parameters}

    def to_dict(self) -> dict:
        return {"estimated_parameters": list(self.estimated_parameters),
                "condition_number": float(self.condition_number) if np.isfinite(self.condition_number) else None,
                "radars": [{"radar_id": rid, "observable": bool(self.observable[i]),
                            "plots_used": int(self.plots_used[i]),
                            "sigma": {p: float(self.sigma[i, BIAS_PARAMETERS.index(p)])
                                      for p in self.estimated_parameters},
                            "covariance": [float(c) for c in self.covariance[i].ravel()]}
                           for i, rid in enumerate(self.radar_ids)]}


def segment_groups(segment, max_plots: int):
    """Row indices of the plots of consecutive groups of whole segments (labels >= 0), each
    group about ``max_plots`` plots (a longer segment is a group of its own)."""
    rows = np.flatnonzero(segment >= 0)
    if rows.size == 0:
        return []
    order = rows[np.argsort(segment[rows], kind="stable")]
    counts = np.bincount(segment[order])
    counts = counts[counts > 0]
    ends = np.cumsum(counts)
    groups, start, last_end = [], 0, 0
    while last_end < order.size:
        # the last segment end within max_plots of the group start (at least one segment)
        k = int(np.searchsorted(ends, last_end + max_plots, side="right")) - 1
        k = max(k, int(np.searchsorted(ends, last_end, side="right")))
        stop = int(ends[k])
        groups.append(order[last_end:stop])
        last_end = stop
    return groups


def crlb(sites: list[RadarSite], plots: PlotTable, aircraft_id, grid_step_s: float = 10.0,
         spline_degree: int = 3, estimate_gain: bool = True, estimate_time: bool = True,
         altitude_sigma_m: float = 8.0, max_gap_s: float = 60.0, accel_sigma_mps2: float = 50.0,
         frame: LocalFrame | None = None, positions: np.ndarray | None = None,
         biases: list[RadarBias] | None = None, chunk_plots: int = 20_000,
         altitude_nuisance: bool = False, nuisance=None, workers: int = 1,
         outlier_probability: float | None = 1e-6, outlier_rounds: int = 10) -> BoundResult:
    """CRLB of the bias parameters (see the module docstring for the model).

    ``positions`` (n, 3): true positions of the plots in ``frame`` (ENU), e.g. from the
    simulator; NaN rows are ignored. Without them the tracks are fitted to the plots after
    removing ``biases`` (true or estimated; zeros when None). ``biases`` also sets the point
    at which gain and time-offset derivatives are evaluated. ``chunk_plots``: the problem
    is built and reduced over groups of whole track segments of about this many plots.

    ``altitude_nuisance``: True for reported altitudes that are pressure altitudes, whose
    relation to the height, h = z + a + dT F(z) (``estimators.altitude``), has its two
    parameters as nuisance, as the estimators fit them (``nuisance`` their value, default
    0); False (default) for altitudes that are the heights themselves. ``workers``: processes
    reducing the groups (``estimators.parallel``; 0 = one per available CPU).

    ``outlier_probability`` (fitted tracks only; None = off): a plot whose residual chi^2 at
    the fitted track has a smaller tail probability is left out and the tracks refitted,
    up to ``outlier_rounds`` times (``TrackBiasProblem.reject_outliers`` per segment, the
    parametric estimator's rule and default). Such a plot is another aircraft's (a
    primary radar's plot on the wrong track): kept, it bends the fitted track, whose
    spurious velocities give time-offset information no estimator has (the four-primary
    network12 layout: N_C 0.27 ms, S_E 0.27 ms, against 1.32 and 1.89 without those 0.36 %
    of the plots; the estimators reject them and their sigmas were 5.0 and 7.0 bounds).
    """
    from radar_bias.estimators.parallel import map_tasks
    from radar_bias.estimators.base import (EstimatorConfig, SiteFrames, TrackBiasProblem,
                                            TrajectoryModelConfig, bias_matrix,
                                            biases_from_information, centroid_frame,
                                            segment_tracks)
    frame = frame or centroid_frame(sites)
    model = TrajectoryModelConfig(grid_step_s=grid_step_s, spline_degree=spline_degree,
                                  max_gap_s=max_gap_s, accel_sigma_mps2=accel_sigma_mps2,
                                  altitude_sigma_m=altitude_sigma_m)
    cfg = EstimatorConfig(estimate_gain=estimate_gain, estimate_time=estimate_time,
                          max_sigma_range_offset_m=1e300, max_sigma_range_gain=1e300,
                          max_sigma_azimuth_offset_rad=1e300, max_sigma_time_offset_s=1e300)
    est = cfg.estimated_parameters
    m, n_e = len(sites), len(est)
    aircraft_id = np.asarray(aircraft_id, dtype=np.int64)
    if positions is not None:
        aircraft_id = np.where(np.all(np.isfinite(positions), axis=1), aircraft_id, -1)
    segment = segment_tracks(aircraft_id, plots.time_s, max_gap_s)
    b_all = bias_matrix(sites, biases)
    s_full = np.zeros((m * n_e, m * n_e))
    used = np.zeros(m, dtype=np.int64)
    if np.any(segment >= 0):
        geo = SiteFrames(sites, frame)
        # Track segments are independent given the biases (the track block of the normal
        # equations is block diagonal), so S is the sum of S over groups of whole segments:
        # computed group by group, memory is bounded by the group, not by the bag.
        any_alt = np.any(np.isfinite(plots.altitude_m[segment >= 0])
                         & geo.reports_altitude[plots.radar[segment >= 0]])
        n_alt = 2 if (altitude_nuisance and any_alt) else 0
        s_full = np.zeros((m * n_e + n_alt, m * n_e + n_alt))

        def reduce_group(rows):
            rows = np.sort(rows)
            prob = TrackBiasProblem(geo, plots.select(rows), segment[rows], est, model, fixed_biases=b_all,
                                    n_alt=n_alt)
            if positions is not None:
                pos = np.asarray(positions, float)[rows]
                t_true = prob.plots.time_s - b_all[prob.plots.radar, 3]
                ctrl = prob.traj.fit(prob.segment, t_true, pos, accel_sigma=accel_sigma_mps2)
                x = np.concatenate([ctrl.ravel(), prob.bias_vector(b_all, nuisance)])
            else:
                # one Gauss-Newton step from the linear fit of the converted plots: the
                # bound moves by < 2e-5 relative with more (default.yaml: 1.7e-5 after 1
                # step against 3, 9e-2 with none) once that fit is close: plots without
                # altitude converted at the heights of their segment interpolated in time
                # (at its mean height, an aircraft over CDG_PSR on paris-three-primary.yaml
                # had its track run thousands of km off, and the spurious velocities made
                # that radar's time-offset bound 0.49 ms, against 1.18 at the true positions)
                x = prob.solve_trajectory(prob.initial_state(b_all, nuisance, heights_in_time=True),
                                          iterations=1)
                for _ in range(outlier_rounds if outlier_probability else 0):
                    if not prob.reject_outliers(x, outlier_probability, per_segment=True):
                        break
                    x = prob.solve_trajectory(x, iterations=2)
            s, *_ = prob.reduced_normal(x)       # banded track block (estimators.normal)
            return (prob.global_index(m), s, prob.radar_slots.copy(),
                    np.bincount(prob.slot, prob.active, minlength=prob.radar_slots.size).astype(np.int64))
        # groups summed in order: the same sum whatever the number of workers
        for gidx, s, slots, counts in map_tasks(reduce_group, list(segment_groups(segment, max_plots=chunk_plots)),
                                                workers=workers, min_tasks_per_worker=2):
            s_full[np.ix_(gidx, gidx)] += s
            used[slots] += counts
    else:
        n_alt = 0
    out, cinfo = biases_from_information(sites, np.arange(m), est, s_full,
                                         estimate=np.zeros(m * n_e + n_alt), config=cfg,
                                         plots_used=used, n_nuisance=n_alt)
    # observable = determined by the estimators' criterion (sigma within the EUROCONTROL
    # bounds, EstimatorConfig); the sigmas themselves are reported regardless
    determined, _ = biases_from_information(
        sites, np.arange(m), est, s_full, estimate=np.zeros(m * n_e + n_alt),
        config=EstimatorConfig(estimate_gain=estimate_gain, estimate_time=estimate_time),
        n_nuisance=n_alt)
    cov = np.array([b.covariance for b in out])
    sigma = np.sqrt(np.maximum(np.einsum("mii->mi", cov), 0.0))
    return BoundResult(radar_ids=[s.radar_id for s in sites],
                       estimated_parameters=[BIAS_PARAMETERS[i] for i in est],
                       covariance=cov, sigma=sigma, observable=np.array([b.valid for b in determined]),
                       condition_number=cinfo["condition_number"], information=s_full,
                       plots_used=used, nuisance_sigma=np.sqrt(np.maximum(np.diag(
                           cinfo.get("nuisance_covariance", np.zeros((0, 0)))), 0.0)))
