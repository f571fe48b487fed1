"""Whole-stream estimation: the parametric method's normal equations summed over a stream.

The parametric method (estimators/parametric.py) is a sum over aircraft: aircraft a, its
trajectory eliminated, contributes the bias information S_a and vector eta_a, and

    b = (sum_a S_a)^+ sum_a eta_a,        cov(b) = (sum_a S_a)^+

(time offsets under the sum-zero constraint). A sliding window refits the last hour every
period and forgets the rest; ``StreamAccumulator`` keeps the whole stream instead, at a
cost per period that does not grow with it:

* rows come in as the tracker publishes them (``add``) and are held per aircraft while the
  aircraft is *open*;
* an aircraft is *closed* once the stream is complete ``close_after_s`` (data time) past
  its own newest row (the tracker has then published all its rows). The stream is
  complete up to

      t_complete = min over radars r of t_r,   t_r = the newest row of radar r,

  over the radars that have sent rows, leaving out those more than ``radar_silent_s``
  behind the newest row of all (a radar out of service must not hold every aircraft
  open): the tracker publishes each track's rows as its own plots come, and the
  association takes the radars at different paces when it is behind (a replay as fast as
  possible: on the 3-h paris-three-primary bag one radar's rows ran 707 s ahead of all the
  others'), so the newest row of all is not the clock of every aircraft. With the newest
  row of all as the clock, 10 of 254 aircraft there closed before their other radars'
  rows came and were closed again with those (short parts fitted alone; a step per
  1800 s of data). Its contribution is
  computed once (or is its last open refit, if that holds the same rows and was
  linearised within ``relinearise_sigma``) -- each per-aircraft problem starting from the
  current estimate, the linearisation point -- put through the method's own per-aircraft outlier test
  (``ParametricEstimator.contribution_outliers``, so that what the offline method
  rejects is rejected here), added to the running sums, and its rows are dropped;
* each ``step`` solves the closed sums plus the contributions of the open aircraft; an
  open aircraft's contribution is recomputed only when its rows have grown by
  ``refresh_fraction`` or the estimate has moved by more than ``relinearise_sigma`` of its
  own sigma since that contribution was linearised (cached otherwise);
* a step may be told not to refresh (``step(refresh_open=False)``): the open aircraft then
  enter with their cached contributions only (the rows they had, the linearisation point
  they had), and an open aircraft without one is left out of that step. The node does this
  when it is behind the stream (estimators/live/__init__.py, ``open_refresh_due``): an open
  aircraft's rows grow by ``refresh_fraction`` many times over its life, so its refits
  cost several times its one fit at closing, and a node that cannot keep up would hold a
  growing backlog of rows for them. The estimate of such a step uses fewer rows (a
  subset: still unbiased, its covariance says so); the closed sums and ``finish`` are
  unchanged;
* optional exponential forgetting (``forget_s`` > 0, data time): the closed sums are
  weighted by exp(-age / forget_s), so that the estimate follows drifting biases with an
  effective memory of ``forget_s``.

``finish`` closes every aircraft: over a whole bag the result is the parametric method's
over that bag (to the per-aircraft linearisation points, and to the labels the live
association had when each aircraft closed). Pure numpy; no rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_bias.estimators.base import EstimateResult, SiteFrames
from radar_bias.estimators.parametric import ParametricEstimator
from radar_bias.estimators.live.window import EstimateWindow
from radar_bias.model.types import BIAS_PARAMETERS


@dataclass
class AccumulatorConfig:
    close_after_s: float = 600.0      # an aircraft without a row this long before the newest is closed [s, data]
    refresh_fraction: float = 0.25    # an open aircraft is refitted when its rows grew by this fraction
    relinearise_sigma: float = 0.5    # ... or the estimate moved by this many of its sigmas
    forget_s: float = 0.0             # exponential forgetting of closed aircraft [s, data]; 0 = off
    start_from_estimate: bool = True  # per-aircraft problems start at the current estimate (else at zero, as offline)
    radar_silent_s: float = 1800.0    # a radar this far behind the newest row no longer holds closes back [s, data]

    def validate(self):
        if not (self.close_after_s > 0 and self.refresh_fraction >= 0 and self.relinearise_sigma > 0):
            raise ValueError("close_after_s and relinearise_sigma must be > 0, refresh_fraction >= 0")
        if not self.radar_silent_s > 0:
            raise ValueError("radar_silent_s must be > 0")
        if not (self.forget_s >= 0 and np.isfinite(self.forget_s)):
            raise ValueError("forget_s must be finite and >= 0 (0 = no forgetting)")
        return self


def open_refresh_due(waited_s: float, period_s: float) -> bool:
    """Whether a step refreshes its open aircraft: only while the node keeps up, i.e. the
    oldest row the step takes came at most two periods ago (one period between steps, one
    for the step and the monitoring jobs before it). A node further behind does the work
    it cannot skip first: closing aircraft, whose rows it would otherwise hold."""
    return waited_s <= 2.0 * period_s


class StreamAccumulator:
    """Running sums of closed aircraft plus the open ones (module docstring)."""

    def __init__(self, sites, frame, estimator: ParametricEstimator,
                 config: AccumulatorConfig | None = None):
        self.sites, self.frame = list(sites), frame
        self.estimator = estimator
        self.config = (config or AccumulatorConfig()).validate()
        if frame is None:
            from radar_bias.estimators.base import centroid_frame
            frame = self.frame = centroid_frame(self.sites)
        self.window = EstimateWindow(self.sites, frame, window_s=np.inf)
        self.geometry = SiteFrames(self.sites, frame)
        est = estimator.config.estimated_parameters
        self.n_e, m = len(est), len(self.sites)
        # the radars' parameters and, unless altitudes are exact heights, the shared altitude
        # nuisance (estimators/altitude.py)
        n_glob = estimator.global_size(m)
        self.s_sum = np.zeros((n_glob, n_glob))
        self.eta_sum = np.zeros(n_glob)
        self.used = np.zeros(m, np.int64)
        self.sums_time = -np.inf          # data time the forgetting weight of the sums refers to
        self.closed = 0
        self.rejected = 0
        self.closed_labels = set()        # labels closed so far (one int per aircraft of the stream)
        self.reclosed = 0                 # closes of a label closed before: an aircraft split in two
        self.open_cache = {}              # label -> ((rows, time sum) when computed, estimate then, contribution)
        self.current = None               # (n_sites, 4) biases of the last step (linearisation point)
        self.current_sigma = None         # (n_sites, 4) their sigmas (inf where unknown)
        self.last_result = None
        self.fits = 0                     # per-aircraft problems solved (cost counter)
        self.reused = 0                   # closes that summed the open contribution (no fit)

    # -- input
    def add(self, radar_ids, radar_index, columns) -> int:
        return self.window.add(radar_ids, radar_index, columns)

    @property
    def aircraft(self):
        return self.window.aircraft

    def held_rows(self) -> int:
        return len(self.window)

    def complete_until(self) -> float:
        """t_complete (module docstring): the newest row of the slowest radar that has sent
        rows and is within ``radar_silent_s`` of the newest row of all."""
        newest = self.window.newest
        t_r = self.window.radar_newest
        pacing = np.isfinite(t_r) & (t_r >= newest - self.config.radar_silent_s)
        return float(t_r[pacing].min()) if pacing.any() else newest

    # -- contributions
    def _contributions(self, select, labels):
        """Contributions of the aircraft of the rows where ``select``, keyed by label."""
        if not np.any(select):
            return {}
        data = self.window.estimator_input(select)
        uniq = np.unique(labels[select & (labels >= 0)])
        start = self.current if self.config.start_from_estimate else None
        # the current altitude nuisance too (zero: exact heights, until the sums say otherwise)
        full = getattr(self.estimator, "last_full_estimate", None)
        m_e = len(self.sites) * self.n_e
        nu = full[m_e:] if (start is not None and full is not None and len(full) > m_e) else None
        out = self.estimator.aircraft_contributions(data, initial_biases=start, geometry=self.geometry,
                                                    initial_nuisance=nu)
        self.fits += len(out)
        return {int(uniq[c.aircraft_id]): c for c in out}

    def _weight(self, t: float) -> float:
        """exp(-(t - sums_time) / forget_s): decay of the closed sums from sums_time to t."""
        f = self.config.forget_s
        if f <= 0 or not np.isfinite(self.sums_time):
            return 1.0
        return float(np.exp(-max(t - self.sums_time, 0.0) / f))

    def _row_digest(self, labels, select):
        """label -> (rows, sum of their times) of the rows where ``select``: an aircraft
        whose digest is unchanged holds the same rows."""
        lab = labels[select]
        if lab.size == 0:
            return {}
        uniq, inv, counts = np.unique(lab, return_inverse=True, return_counts=True)
        tsum = np.bincount(inv.ravel(), weights=self.window.rows["time_s"][select], minlength=uniq.size)
        return {int(u): (int(n), float(t)) for u, n, t in zip(uniq, counts, tsum)}

    def _close(self, labels, closing):
        """Close the aircraft of the labels in ``closing``: test, sum, drop their rows.
        An aircraft whose cached open contribution holds the same rows, linearised within
        ``relinearise_sigma`` of the current estimate, is summed with it (no second fit:
        at real time most aircraft end long before they close)."""
        select = np.isin(labels, closing)
        digest = self._row_digest(labels, select)
        contrib = {}
        for lab in closing:
            cached = self.open_cache.get(int(lab))
            if cached is not None and cached[2] is not None \
                    and cached[0] == digest.get(int(lab)) and not self._moved(cached[1]):
                contrib[int(lab)] = cached[2]
        self.reused += len(contrib)
        fit = select & ~np.isin(labels, list(contrib)) if contrib else select
        contrib.update(self._contributions(fit, labels))
        cs = list(contrib.values())
        if cs:
            ref = self._reference()
            rejected = self.estimator.contribution_outliers(self.sites, cs, reference=ref,
                                                            reference_covariance=self._covariance(ref))
            newest = self.window.newest
            w = self._weight(newest)
            self.s_sum *= w
            self.eta_sum *= w
            self.sums_time = newest
            for c, r in zip(cs, rejected):
                if r:
                    self.rejected += 1
                    continue
                c.add_to(self.s_sum, self.eta_sum, self.used, self.n_e)
                self.closed += 1
        for lab in closing:
            self.open_cache.pop(int(lab), None)
        closed_now = {int(x) for x in closing}
        self.reclosed += len(closed_now & self.closed_labels)
        self.closed_labels |= closed_now
        self.window.drop(select)

    def _reference(self):
        """The estimate the aircraft are tested against: the current one only once every
        radar has a valid estimate. The test holds the reference exact (P_-a = 0), and a
        radar without one sits at zero there, so every aircraft it sees would fail against
        its true bias: one early valid radar locked all the others' aircraft out (a demo
        run: 0 aircraft accumulated, B and C_PSR never valid). Until then, None: the
        leave-one-out test among the aircraft themselves."""
        if self.current is None or self.current_sigma is None:
            return None
        est = self.estimator.config.estimated_parameters
        return self.current if np.all(np.isfinite(self.current_sigma[:, est])) else None

    def _covariance(self, reference):
        """The covariance of the reference estimate (the last solve's), or None: the test
        then holds the reference exact."""
        if reference is None:
            return None
        return getattr(self.estimator, "last_bias_covariance", None)

    def _moved(self, then) -> bool:
        if then is None or self.current is None:
            return self.current is not None
        sig = self.current_sigma
        d = np.abs(self.current - then) / np.where(np.isfinite(sig) & (sig > 0), sig, np.inf)
        return bool(np.nanmax(d) > self.config.relinearise_sigma)

    # -- a period
    def step(self, final: bool = False, refresh_open: bool = True) -> EstimateResult:
        """Close what is due (everything if ``final``), refresh the open aircraft that
        need it (only if ``refresh_open``; else their cached contributions), solve.
        Returns the parametric method's EstimateResult."""
        labels = self.window.labels()
        if len(labels):
            t = self.window.rows["time_s"]
            ok = labels >= 0
            uniq, inv = np.unique(labels[ok], return_inverse=True)
            newest = np.full(uniq.size, -np.inf)
            np.maximum.at(newest, inv, t[ok])
            complete = self.complete_until()
            due = uniq if final else uniq[newest < complete - self.config.close_after_s]
            if due.size:
                self._close(labels, due)
            # rows of no aircraft (unconfirmed, unlabelled) are never used: drop the old ones
            stale = (labels < 0) & (t < complete - self.config.close_after_s)
            if final:
                stale = labels < 0
            self.window.drop(stale)
            labels = self.window.labels()
        open_contribs = []
        skipped = 0
        if len(labels):
            ok = labels >= 0
            uniq, counts = np.unique(labels[ok], return_counts=True)
            refresh = []
            for lab, n in zip(uniq.tolist(), counts.tolist()):
                cached = self.open_cache.get(lab)
                due = cached is None or n > cached[0][0] * (1.0 + self.config.refresh_fraction) \
                    or self._moved(cached[1])
                if due and refresh_open:
                    refresh.append(lab)
                    continue
                skipped += int(due)
                if cached is not None and cached[2] is not None:
                    open_contribs.append(cached[2])
            if refresh:
                sel = np.isin(labels, refresh)
                fresh = self._contributions(sel, labels)
                digest = self._row_digest(labels, sel)
                now = None if self.current is None else self.current.copy()
                for lab in refresh:
                    c = fresh.get(lab)
                    self.open_cache[lab] = (digest[lab], now, c)
                    if c is not None:
                        open_contribs.append(c)
            # open aircraft that no longer hold rows (relabelled) leave the cache
            for lab in set(self.open_cache) - set(uniq.tolist()):
                self.open_cache.pop(lab)
        if open_contribs:
            ref = self._reference()
            rejected = self.estimator.contribution_outliers(self.sites, open_contribs, reference=ref,
                                                            reference_covariance=self._covariance(ref))
            open_contribs = [c for c, r in zip(open_contribs, rejected) if not r]
        w = self._weight(self.window.newest)
        biases, cinfo = self.estimator.combine(self.sites, open_contribs,
                                               extra=(self.s_sum * w, self.eta_sum * w, self.used))
        est = self.estimator.config.estimated_parameters
        vec = np.zeros((len(self.sites), 4))
        sig = np.full((len(self.sites), 4), np.inf)
        for i, b in enumerate(biases):
            vec[i] = b.vector()
            cov = np.asarray(b.covariance, float).reshape(4, 4)
            d = np.sqrt(np.maximum(np.diag(cov), 0.0))
            if b.valid:
                sig[i, est] = d[est]
        if any(b.valid for b in biases):
            self.current, self.current_sigma = vec, sig
        info = dict(cinfo, accumulated_aircraft=self.closed, rejected_aircraft=self.rejected,
                    reclosed_aircraft=self.reclosed, reused_contributions=self.reused,
                    open_aircraft=len(open_contribs), open_refits_skipped=skipped,
                    held_rows=self.held_rows(),
                    estimated_parameters=[BIAS_PARAMETERS[i] for i in est])
        self.last_result = EstimateResult(self.estimator.name, biases, info, 0.0)
        return self.last_result

    def finish(self) -> EstimateResult:
        """Close every aircraft and solve: the whole stream's estimate."""
        return self.step(final=True)
