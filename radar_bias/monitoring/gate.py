"""The safety gate between an estimator and anything that applies its estimates.

A bias estimate is applied (published by the estimator node, used by the corrector) only if

1. it is ``valid`` and finite, with a covariance whose diagonal is finite and >= 0;
2. every parameter lies within plausible bounds (``GateConfig``; the defaults are far
   beyond any serviceable radar: |range offset| <= 1,000 m, |range gain| <= 0.01,
   |azimuth offset| <= 1 deg, |time offset| <= 5 s);
3. it does not move from the last valid estimate b0 by more than ``max_jump_sigma``
   standard deviations of the difference,

       z_p = |b_p - b0_p| / sqrt(C_pp + C0_pp)       for each estimated parameter p,

   unless the data justify the move: a confirmed change of that radar's bias (the change
   detector, ``change.py``) since b0 was accepted. The denominator is that of two
   independent estimates; successive estimates share most of their data, so the actual
   spread of the difference is smaller and the test errs towards accepting. A first
   estimate (no b0) is tested against 1 and 2 only.

``SafetyGate.check`` decides one estimate; ``EstimateGuard`` keeps the last valid estimate of
every radar and the last decision (for /diagnostics, at ERROR level while the newest
candidate stands rejected).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from radar_bias.model.types import BIAS_PARAMETERS, RadarBias

UNITS = {"range_offset_m": "m", "range_gain": "", "azimuth_offset_rad": "rad", "time_offset_s": "s"}


@dataclass
class GateConfig:
    """Plausible bounds and the jump test (ROS parameters ``gate.<field>``)."""

    max_range_offset_m: float = 1000.0
    max_range_gain: float = 0.01
    max_azimuth_offset_rad: float = math.radians(1.0)
    max_time_offset_s: float = 5.0
    max_jump_sigma: float = 10.0

    def bounds(self) -> np.ndarray:
        return np.array([self.max_range_offset_m, self.max_range_gain, self.max_azimuth_offset_rad,
                         self.max_time_offset_s])

    def validate(self) -> "GateConfig":
        for name in ("max_range_offset_m", "max_range_gain", "max_azimuth_offset_rad",
                     "max_time_offset_s", "max_jump_sigma"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"gate.{name} must be finite and > 0 (got {v!r})")
        return self


@dataclass
class GateDecision:
    """Outcome for one estimate: ``accepted``; else ``test`` (which check failed: invalid,
    nonfinite, bounds, jump) and ``reason`` (one line, with the values)."""

    radar_id: str
    accepted: bool
    test: str = ""
    reason: str = ""
    jump_sigma: float = 0.0          # largest z_p of the jump test (0 without b0)

    @property
    def rejected(self) -> bool:
        """Rejected by a safety check (an invalid estimate is not a gate rejection)."""
        return not self.accepted and self.test != "invalid"


def _fmt(p: str, v: float) -> str:
    if p == "azimuth_offset_rad":
        return f"{math.degrees(v):.4f} deg"
    if p == "range_gain":
        return f"{v:.3e}"
    return f"{v:.4g} {UNITS[p]}"


class SafetyGate:
    def __init__(self, config: GateConfig | None = None):
        self.config = (config or GateConfig()).validate()

    def check(self, new: RadarBias, last: RadarBias | None = None,
              change_confirmed: bool = False) -> GateDecision:
        rid = new.radar_id
        if not new.valid:
            return GateDecision(rid, False, "invalid", "estimate not valid")
        v = new.vector()
        cov = np.asarray(new.covariance, dtype=float).reshape(4, 4)
        var = np.diag(cov)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(cov))):
            return GateDecision(rid, False, "nonfinite", "estimate or covariance not finite")
        if np.any(var < 0):
            p = BIAS_PARAMETERS[int(np.argmin(var))]
            return GateDecision(rid, False, "nonfinite", f"negative variance of {p}")
        bounds = self.config.bounds()
        out = np.abs(v) > bounds
        if out.any():
            k = int(np.flatnonzero(out)[0])
            p = BIAS_PARAMETERS[k]
            return GateDecision(rid, False, "bounds",
                                f"{p} = {_fmt(p, v[k])} outside the plausible bound "
                                f"+/-{_fmt(p, bounds[k])}")
        if last is None:
            return GateDecision(rid, True)
        v0 = last.vector()
        var0 = np.diag(np.asarray(last.covariance, dtype=float).reshape(4, 4))
        s2 = var + var0
        d = np.abs(v - v0)
        # parameters not estimated (zero variance both times) must not move at all
        z = np.where(s2 > 0, d / np.sqrt(np.where(s2 > 0, s2, 1.0)), np.where(d > 0, np.inf, 0.0))
        k = int(np.argmax(z))
        zmax = float(z[k])
        if zmax > self.config.max_jump_sigma and not change_confirmed:
            p = BIAS_PARAMETERS[k]
            return GateDecision(rid, False, "jump",
                                f"{p} moved {zmax:.1f} sigma ({_fmt(p, v0[k])} -> {_fmt(p, v[k])}) "
                                f"without a confirmed change (limit {self.config.max_jump_sigma:g} sigma)",
                                jump_sigma=zmax)
        return GateDecision(rid, True, jump_sigma=zmax)


@dataclass
class RadarGateState:
    """What the guard knows about one radar (for diagnostics)."""

    last_valid: RadarBias | None = None
    last_decision: GateDecision | None = None
    rejected: dict = field(default_factory=dict)     # test -> count
    accepted: int = 0
    epoch: float = 0.0                               # epoch (monitor.py) of the last valid estimate
    logged: str | None = None                        # the rejection the owner last logged

    @property
    def error(self) -> bool:
        """The newest candidate was rejected by a safety check (not merely invalid)."""
        return self.last_decision is not None and self.last_decision.rejected


class EstimateGuard:
    """Last valid estimate per radar behind a ``SafetyGate``.

    ``review(biases, epochs)`` checks each candidate against the radar's last valid estimate;
    ``epochs`` maps a radar to the number of bias changes confirmed for it so far (the
    change detector's count, or what the estimator announces): a candidate of a radar whose
    epoch is above the one of its last valid estimate may jump. The epoch passes to the
    last valid estimate with the first accepted candidate that differs from it (the held
    estimate repeated unchanged leaves the change open for the new one). Returns the accepted
    estimates; ``state[radar]`` holds the last valid estimate and decision.
    """

    def __init__(self, gate: SafetyGate | None = None):
        self.gate = gate or SafetyGate()
        self.state: dict[str, RadarGateState] = {}

    def radar(self, radar_id: str) -> RadarGateState:
        st = self.state.get(radar_id)
        if st is None:
            st = self.state[radar_id] = RadarGateState()
        return st

    def seed(self, biases, epochs=None) -> list[RadarBias]:
        """Start from estimates of a trusted source (the state file): bounds and validity are
        checked, the jump test is not (there is nothing to jump from)."""
        out = []
        for b in biases:
            st = self.radar(b.radar_id)
            d = self.gate.check(b, None)
            if d.accepted:
                st.last_valid, st.epoch = b, float((epochs or {}).get(b.radar_id, st.epoch))
                out.append(b)
            else:
                st.last_decision = d
                st.rejected[d.test] = st.rejected.get(d.test, 0) + 1
        return out

    def review(self, biases, epochs=None) -> list[RadarBias]:
        epochs = epochs or {}
        out = []
        for b in biases:
            st = self.radar(b.radar_id)
            epoch = float(epochs.get(b.radar_id, st.epoch))
            d = self.gate.check(b, st.last_valid, change_confirmed=epoch > st.epoch)
            if d.test == "invalid" and st.last_decision is not None and st.last_decision.rejected:
                pass        # an invalid run does not clear a standing rejection
            else:
                st.last_decision = d
            if d.accepted:
                # the estimate held before the change, published again unchanged (it comes
                # with every other radar's update), does not use up the confirmed change:
                # the estimate of the new bias that follows must still be let through
                repeated = st.last_valid is not None and np.array_equal(st.last_valid.vector(), b.vector())
                if not repeated:
                    st.epoch = max(st.epoch, epoch)
                st.last_valid = b
                st.accepted += 1
                out.append(b)
            elif d.test != "invalid":
                st.rejected[d.test] = st.rejected.get(d.test, 0) + 1
        return out

    def rejected_total(self) -> int:
        return sum(sum(st.rejected.values()) for st in self.state.values())
