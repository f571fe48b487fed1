"""Per-radar status of the estimates, as /diagnostics and the report show it.

Levels (those of diagnostic_msgs/DiagnosticStatus):

* ERROR: the newest estimate of the radar was rejected by the safety gate (the last valid
  one stays applied); the message is the gate's reason;
* WARN: a bias change is suspected (not yet applied) or was confirmed within the hold
  time, a bias exceeds its EUROCONTROL limit, the estimator's self-check failed, or there
  is no valid estimate yet;
* OK otherwise.

The values (strings, as diagnostic KeyValues carry them) are the applied estimate and its
standard deviations (azimuth in degrees, gain in ppm for reading), the margin of each
parameter against its limit, the change detector's state and statistic, the gate's last
decision and the estimator's self-checks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from radar_bias.model.types import BIAS_PARAMETERS, RadarBias
from radar_bias.monitoring.limits import LimitsConfig, margins

OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}


@dataclass
class RadarStatus:
    radar_id: str
    level: int
    message: str
    values: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"radar_id": self.radar_id, "level": LEVEL_NAMES[self.level], "message": self.message,
                "values": dict(self.values)}


def estimate_values(b: RadarBias) -> dict:
    """The estimate and its sigmas in reading units (strings)."""
    sd = np.sqrt(np.clip(np.diag(np.asarray(b.covariance, float).reshape(4, 4)), 0.0, None))
    return {"range_offset_m": f"{b.range_offset_m:.2f}", "sigma_range_offset_m": f"{sd[0]:.3f}",
            "range_gain_ppm": f"{1e6 * b.range_gain:.2f}", "sigma_range_gain_ppm": f"{1e6 * sd[1]:.3f}",
            "azimuth_offset_deg": f"{math.degrees(b.azimuth_offset_rad):.5f}",
            "sigma_azimuth_offset_deg": f"{math.degrees(sd[2]):.6f}",
            "time_offset_s": f"{b.time_offset_s:.4f}", "sigma_time_offset_s": f"{sd[3]:.5f}",
            "plots_used": str(int(b.plots_used))}


def radar_status(radar_id: str, applied: RadarBias | None, limits: LimitsConfig,
                 gate_state=None, detector=None, checks: dict | None = None) -> RadarStatus:
    """Combine what is known of one radar into its status (module docstring).

    ``gate_state``: ``gate.RadarGateState``; ``detector``: ``change.ChangeDetector``;
    ``checks``: the estimator's self-check of the radar (``{"valid": bool, "reason": str,
    ...}``, every item shown)."""
    values: dict = {}
    warn, error = [], None
    if applied is not None:
        values.update(estimate_values(applied))
        m = margins(applied, limits)
        for p in BIAS_PARAMETERS:
            values[f"limit_margin_{p}"] = f"{m[p]:.2f}"
        over = [p for p in BIAS_PARAMETERS if m[p] > 1.0]
        values["limits_exceeded"] = ",".join(over)
        if over:
            warn.append("limit exceeded: " + ", ".join(f"{p} {m[p]:.2f}x" for p in over))
    else:
        warn.append("no valid estimate")
    if gate_state is not None:
        d = gate_state.last_decision
        values["gate"] = "accepted" if d is None or d.accepted else f"rejected ({d.test})"
        if d is not None and d.reason:
            values["gate_reason"] = d.reason
        values["gate_rejections"] = str(sum(gate_state.rejected.values()))
        values["change_epoch"] = str(gate_state.epoch)
        if gate_state.error:
            error = f"estimate rejected by the safety gate: {d.reason}"
    if detector is not None:
        values["change_state"] = detector.state
        values["change_statistic"] = f"{detector.statistic():.2f}"
        z = detector.last_z
        for p, zp in zip(BIAS_PARAMETERS, z):
            if np.isfinite(zp):
                values[f"block_z_{p}"] = f"{zp:.2f}"
        values["blocks"] = str(detector.blocks_seen)
        if detector.state == "suspected" and detector.last_suspected is not None:
            e = detector.last_suspected
            warn.append(f"change suspected in {e.parameter} (step {_fmt(e.parameter, e.step)}, "
                        f"statistic {e.statistic:.1f})")
        elif detector.state == "confirmed" and detector.last_change is not None:
            e = detector.last_change
            warn.append(f"change confirmed in {e.parameter} (step {_fmt(e.parameter, e.step)})")
        if detector.last_change is not None:
            values["last_change"] = (f"{detector.last_change.parameter} step "
                                     f"{_fmt(detector.last_change.parameter, detector.last_change.step)} "
                                     f"at data time {detector.last_change.change_time_s:.0f}")
    if checks:
        for k, v in checks.items():
            values[f"check_{k}"] = str(v)
        if checks.get("valid") is False:
            warn.append(f"self-check failed: {checks.get('reason', '')}")
    if error:
        return RadarStatus(radar_id, ERROR, error, values)
    if warn:
        return RadarStatus(radar_id, WARN, "; ".join(warn), values)
    return RadarStatus(radar_id, OK, "within limits", values)


def _fmt(p: str, v: float) -> str:
    if p == "azimuth_offset_rad":
        return f"{math.degrees(v):+.4f} deg"
    if p == "range_gain":
        return f"{1e6 * v:+.1f} ppm"
    if p == "time_offset_s":
        return f"{1e3 * v:+.1f} ms"
    return f"{v:+.1f} m"
