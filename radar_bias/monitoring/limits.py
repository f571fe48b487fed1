"""A radar's current bias against the EUROCONTROL limits (what a radar engineer checks).

The limits of the surveillance standard (docs/design.md section 1) on the systematic
errors: range bias 100 m, azimuth bias 0.1 deg, range gain 1 m per NM (1/1852), time-stamp
bias 100 ms; all four are parameters (``limits.<field>``). A radar whose estimated bias
exceeds a limit is out of tolerance: its corrected plots are still right (the corrector
removes the bias), but the radar needs attention. ``exceeded`` names the parameters over
their limit; the margin |b| / limit of each is given for the status.

Time offsets are relative (they sum to zero over the radars estimated together), so the
time limit applies to the offset under that convention.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from radar_bias.model.types import BIAS_PARAMETERS, RadarBias

NAUTICAL_MILE_M = 1852.0


@dataclass
class LimitsConfig:
    range_offset_m: float = 100.0
    range_gain: float = 1.0 / NAUTICAL_MILE_M
    azimuth_offset_rad: float = math.radians(0.1)
    time_offset_s: float = 0.1

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, p) for p in BIAS_PARAMETERS])

    def validate(self) -> "LimitsConfig":
        for p in BIAS_PARAMETERS:
            v = getattr(self, p)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"limits.{p} must be finite and > 0 (got {v!r})")
        return self


def margins(bias: RadarBias, limits: LimitsConfig) -> dict:
    """{parameter: |b| / limit} (1.0 = at the limit)."""
    return {p: float(abs(v) / lim) for p, v, lim in zip(BIAS_PARAMETERS, bias.vector(), limits.vector())}


def exceeded(bias: RadarBias, limits: LimitsConfig) -> list[str]:
    """Parameters whose |estimate| is above the limit."""
    return [p for p, m in margins(bias, limits).items() if m > 1.0]
