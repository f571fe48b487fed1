"""Change detection on a radar's bias: CUSUM of block estimates against the earlier blocks.

Why blocks. The live estimator's successive estimates share nearly all their data (a
sliding window, or normal equations accumulated over the whole stream), so their
differences are tiny, strongly correlated and their spread is not what their covariances
say. The detector therefore works on estimates of *disjoint* blocks of data: the estimator
node estimates every ``block_s`` of data time from that block's rows alone (``B_k`` with
covariance ``C_k``, independent of the other blocks given the true biases).

The reference for block k is the information-weighted mean of the earlier blocks since the
last confirmed change (per parameter, from the blocks' marginal variances):

    R = (sum_j w_j B_j) / (sum_j w_j),  w_j = 1 / C_j,pp,   var R = 1 / sum_j w_j

and block k's normalised difference, for each parameter p that both estimate,

    z_k,p = (B_k,p - R_p) / sqrt(C_k,pp + var R_p)        ~ N(0, 1) without a change.

Two-sided CUSUM with drift ``drift_sigma`` (kappa) on the clipped differences (one block
adds at most ``clip_sigma`` - kappa, so that one outlying block, e.g. a mis-associated
aircraft, cannot confirm a change alone):

    S+_k = max(0, S+_k-1 + min(z, c) - kappa),   S-_k = max(0, S-_k-1 - max(z, -c) - kappa)

A change is *suspected* when max(S+, S-) > ``suspect_sigma`` and *confirmed* when it exceeds
``confirm_sigma``. The change time is estimated from the block where that sum last left
zero: within that block, at the fraction of its data that the step explains (its
difference over the next block's, clipped to [0, 1]). After a confirmed change the
reference restarts from the blocks after the change time and the sums from zero.

With z ~ N(0, 1) and the defaults (kappa 1.5, c 6, suspect 4, confirm 8) a single block
needs |z| > 5.5 to raise a suspicion and two blocks need z1 + z2 > 11 to confirm one
(Gaussian tail probabilities below 1e-7 per block); a step of d sigma of a block
(d >= 6) is suspected after the first block that contains it and confirmed after the
second.

Two defences against block estimates that are not N(0, C) (a short block is a small fit:
an aircraft grouped wrongly, a primary radar's heights, can move it far more than its
covariance says; measured over 20 seeds of default.yaml, bench/bench_monitoring.py):

* the scale of z is learnt: the first ``scale_blocks`` tested blocks after the start (or a
  confirmed change) only arm the detector, and each parameter's z is divided by
  max(1, 1.4826 median |z|) of the radar's tested blocks (the median is indifferent to a
  few outliers, and a step comes after them). The detector is armed once
  ``min_reference_blocks`` + ``scale_blocks`` blocks are in (18 minutes by default);
* a block in which ``anomaly_radars`` or more radars deviate by more than ``anomaly_sigma``
  at once is an estimation failure of that block, not a step of one radar's bias (a step
  moves the other radars' block estimates only a little): ``NetworkMonitor`` leaves it out
  of every detector and counts it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from radar_bias.model.types import BIAS_PARAMETERS, RadarBias


@dataclass
class ChangeConfig:
    """ROS parameters ``change.<field>`` of the estimator node."""

    block_s: float = 180.0           # data time of one block estimate [s]
    settle_s: float = 90.0           # estimate a block once the data are this far past its end [s]
    drift_sigma: float = 1.5         # kappa
    clip_sigma: float = 6.0          # largest |z| one block adds
    suspect_sigma: float = 4.0
    confirm_sigma: float = 8.0
    min_reference_blocks: int = 2    # blocks in the reference before testing
    changed_hold_s: float = 1800.0   # a confirmed change is shown (WARN) this long [s, data time]
    post_window_s: float = 3600.0    # after a change, the radar's estimate from this much data since [s]
    enabled: bool = True             # block estimates and change detection in the estimator node
    scale_blocks: int = 4            # tested blocks that only teach the scale of z (arming)
    anomaly_sigma: float = 6.0       # a block where several radars deviate more than this ...
    anomaly_radars: int = 2          # ... (this many) is left out of every detector

    def validate(self) -> "ChangeConfig":
        for k in ("block_s", "settle_s", "drift_sigma", "clip_sigma", "suspect_sigma", "confirm_sigma",
                  "changed_hold_s", "post_window_s"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"change.{k} must be finite and >= 0 (got {v!r})")
        if not self.block_s > 0:
            raise ValueError("change.block_s must be > 0")
        if not self.clip_sigma > self.drift_sigma:
            raise ValueError("change.clip_sigma must exceed change.drift_sigma")
        if not 0 < self.suspect_sigma <= self.confirm_sigma:
            raise ValueError("need 0 < change.suspect_sigma <= change.confirm_sigma")
        if not isinstance(self.enabled, bool):
            raise ValueError("change.enabled must be true or false")
        if not (isinstance(self.scale_blocks, int) and self.scale_blocks >= 1):
            raise ValueError("change.scale_blocks must be an integer >= 1")
        if not (isinstance(self.anomaly_radars, int) and self.anomaly_radars >= 2):
            raise ValueError("change.anomaly_radars must be an integer >= 2")
        if not self.anomaly_sigma > 0:
            raise ValueError("change.anomaly_sigma must be > 0")
        if not (isinstance(self.min_reference_blocks, int) and self.min_reference_blocks >= 1):
            raise ValueError("change.min_reference_blocks must be an integer >= 1")
        return self


@dataclass
class ChangeEvent:
    """A change suspected or confirmed for one radar."""

    radar_id: str
    kind: str                 # "suspected" | "confirmed"
    parameter: str
    change_time_s: float      # estimated data time of the step
    detected_at_s: float      # data time (end of the block) at detection
    step: float               # block estimate minus reference, the step's size estimate
    statistic: float          # the CUSUM sum that crossed


@dataclass
class _Block:
    t0: float
    t1: float
    value: np.ndarray
    var: np.ndarray


@dataclass
class ChangeDetector:
    """One radar's detector (module docstring)."""

    radar_id: str
    config: ChangeConfig = field(default_factory=ChangeConfig)

    def __post_init__(self):
        self.config.validate()
        self.blocks: list[_Block] = []      # since the last confirmed change
        self.s_pos = np.zeros(4)
        self.s_neg = np.zeros(4)
        self.start_pos = np.full(4, np.nan)   # index into blocks where S+ last left zero
        self.start_neg = np.full(4, np.nan)
        self.last_z = np.full(4, np.nan)
        self.state = "none"                   # none | suspected | confirmed (for changed_hold_s)
        self.epoch = 0                        # confirmed changes so far
        self.events: list[ChangeEvent] = []
        self.last_change: ChangeEvent | None = None
        self.last_suspected: ChangeEvent | None = None
        self.newest_s = -math.inf
        self.blocks_seen = 0
        self.z_history: list = []            # raw z of the tested blocks since the last change
        self.scale = np.ones(4)

    # -- the reference
    def _reference_end(self) -> int:
        """Blocks of a CUSUM run in progress (from where a sum last left zero) are not in the
        reference: they may already hold the step."""
        starts = np.r_[self.start_pos, self.start_neg]
        starts = starts[np.isfinite(starts)]
        return int(starts.min()) if len(starts) else len(self.blocks)

    def reference(self):
        """(value, variance) per parameter of the earlier blocks' weighted mean (those before
        a CUSUM run in progress); NaN where no block estimates the parameter."""
        blocks = self.blocks[:self._reference_end()]
        if not blocks:
            return np.full(4, np.nan), np.full(4, np.nan)
        v = np.array([b.value for b in blocks])
        var = np.array([b.var for b in blocks])
        w = np.where(var > 0, 1.0 / np.where(var > 0, var, 1.0), 0.0)
        sw = w.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            ref = np.where(sw > 0, (w * v).sum(axis=0) / np.where(sw > 0, sw, 1.0), np.nan)
            ref_var = np.where(sw > 0, 1.0 / np.where(sw > 0, sw, 1.0), np.nan)
        return ref, ref_var

    def statistic(self) -> float:
        return float(max(self.s_pos.max(), self.s_neg.max()))

    def _normalised(self, block: RadarBias):
        """(value, variance, raw z, scaled z, tested mask, reference) of a block, or None if
        the block does not count (the last four None while there is no reference yet)."""
        if not block.valid:
            return None
        value = block.vector()
        var = np.diag(np.asarray(block.covariance, float).reshape(4, 4)).copy()
        if not (np.all(np.isfinite(value)) and np.all(np.isfinite(var))):
            return None
        if self._reference_end() < self.config.min_reference_blocks:
            return value, var, None, None, None, None
        ref, ref_var = self.reference()
        s2 = var + ref_var
        test = (var > 0) & np.isfinite(ref) & (s2 > 0)
        z = np.where(test, (value - np.nan_to_num(ref)) / np.sqrt(np.where(test, s2, 1.0)), 0.0)
        return value, var, z, z / self.scale, test, ref

    def _learn_scale(self):
        if len(self.z_history) >= self.config.scale_blocks:
            with np.errstate(all="ignore"):
                med = np.nanmedian(np.abs(np.array(self.z_history[-200:])), axis=0)
            self.scale = np.maximum(1.0, np.where(np.isfinite(med), 1.4826 * med, 1.0))

    @property
    def armed(self) -> bool:
        return len(self.z_history) >= self.config.scale_blocks

    def deviation(self, block: RadarBias) -> float:
        """Largest |scaled z| the block would have (0 if it would not be tested)."""
        n = self._normalised(block)
        if n is None or n[3] is None:
            return 0.0
        return float(np.max(np.abs(np.where(n[4], n[3], 0.0))))

    def add(self, block: RadarBias, t0: float, t1: float) -> ChangeEvent | None:
        """One block estimate (``valid`` ones only count). Returns a new event, if any."""
        self.newest_s = max(self.newest_s, float(t1))
        if self.state == "confirmed" and self.last_change is not None and \
                t1 - self.last_change.detected_at_s > self.config.changed_hold_s:
            self.state = "none"
        n = self._normalised(block)
        if n is None:
            return None
        value, var, z_raw, z, test, ref = n
        self.blocks_seen += 1
        cfg = self.config
        event = None
        if z is not None and len(self.z_history) < cfg.scale_blocks:
            # arming: the first tested blocks only teach the scale of z
            self.z_history.append(np.where(test, z_raw, np.nan))
            self._learn_scale()
            self.blocks.append(_Block(t0, t1, value, var))
            return None
        if z is not None:
            self.z_history.append(np.where(test, z_raw, np.nan))
            self._learn_scale()
            self.last_z = np.where(test, z, np.nan)
            zc = np.clip(z, -cfg.clip_sigma, cfg.clip_sigma)
            k = len(self.blocks)            # index this block will have
            new_pos = np.maximum(0.0, self.s_pos + zc - cfg.drift_sigma)
            new_neg = np.maximum(0.0, self.s_neg - zc - cfg.drift_sigma)
            self.start_pos = np.where((self.s_pos == 0) & (new_pos > 0), k, np.where(new_pos > 0, self.start_pos, np.nan))
            self.start_neg = np.where((self.s_neg == 0) & (new_neg > 0), k, np.where(new_neg > 0, self.start_neg, np.nan))
            self.s_pos, self.s_neg = np.where(test, new_pos, self.s_pos), np.where(test, new_neg, self.s_neg)
            self.blocks.append(_Block(t0, t1, value, var))
            stat = np.maximum(self.s_pos, self.s_neg)
            p = int(np.argmax(stat))
            if stat[p] > cfg.confirm_sigma:
                event = self._confirm(p, ref)
            elif stat[p] > cfg.suspect_sigma and self.state != "suspected":
                start = self.start_pos[p] if self.s_pos[p] >= self.s_neg[p] else self.start_neg[p]
                b0 = self.blocks[int(start)] if np.isfinite(start) else self.blocks[-1]
                event = ChangeEvent(self.radar_id, "suspected", BIAS_PARAMETERS[p], b0.t0, t1,
                                    float(value[p] - ref[p]), float(stat[p]))
                self.state = "suspected"
                self.last_suspected = event
            elif stat.max() <= cfg.suspect_sigma and self.state == "suspected":
                self.state = "none"        # the suspicion faded
        else:
            self.blocks.append(_Block(t0, t1, value, var))
        if event is not None:
            self.events.append(event)
        return event

    def _confirm(self, p: int, ref) -> ChangeEvent:
        up = self.s_pos[p] >= self.s_neg[p]
        start = self.start_pos[p] if up else self.start_neg[p]
        i0 = int(start) if np.isfinite(start) else len(self.blocks) - 1
        first = self.blocks[i0]
        # where in the first block the step happened: the share of the step it shows
        change_time = first.t0
        if i0 + 1 < len(self.blocks):
            d_first = first.value[p] - ref[p]
            d_next = np.mean([b.value[p] for b in self.blocks[i0 + 1:]]) - ref[p]
            if d_next != 0 and np.isfinite(d_first / d_next):
                frac = float(np.clip(d_first / d_next, 0.0, 1.0))
                change_time = first.t1 - frac * (first.t1 - first.t0)
        step = float(np.mean([b.value[p] for b in self.blocks[i0:]]) - ref[p])
        event = ChangeEvent(self.radar_id, "confirmed", BIAS_PARAMETERS[p], float(change_time),
                            self.blocks[-1].t1, step, float(max(self.s_pos[p], self.s_neg[p])))
        # restart: the reference is what came after the change
        after = [b for b in self.blocks[i0:] if b.t0 >= change_time - 1e-9]
        self.blocks = after
        self.s_pos[:] = 0.0
        self.s_neg[:] = 0.0
        self.start_pos[:] = np.nan
        self.start_neg[:] = np.nan
        self.z_history = []
        self.scale = np.ones(4)
        self.state = "confirmed"
        self.epoch += 1
        self.last_change = event
        return event
