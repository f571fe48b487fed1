"""Flow control of a replay: it does not run further ahead of the slowest stage than a bound.

Why. A replay "as fast as possible" is held back only by the readers of its own topics (the
association, through reliable KEEP_ALL). A later stage slower than the stream (the
estimator: its per-aircraft fits cost more CPU per plot than any other node) then receives
rows faster than it can take them, and holds them: on a 24-h stream its memory and its
latency grow without bound. The stages therefore say how far they have got, and the replay
waits for them.

Protocol. A stage's periodic status on /diagnostics (``radar_bias/<node>``) carries
``processed_data_time_s``: the data time (the plots' clock, Unix seconds) up to which its
input has been processed (for the estimator: the newest row taken by its last finished
estimation). ``ReplayPacer`` keeps the latest value of every stage that reports one, and

    may_send(t_msg)  <=>  t_msg <= min over live stages (processed_s) + max_lead_s

for a plot batch of data time t_msg. A stage that has not reported for ``stage_timeout_s``
(wall clock: crashed, restarting, or not part of this pipeline any more) is left out, so a
lost stage never stops the replay; one that reports no data time yet (nothing processed:
``nan``) keeps its last value (a restarted stage catches up from its journal), and before
a stage's first value only the others bound the replay. ``max_lead_s`` = 0 turns the pacing
off. The lead must exceed the stages' own lag behind their input (the tracker publishes rows
up to its ``step_data_s`` after their plots in a fast replay, the estimator's worker runs
every ``period_s``), or the replay would stop and go in steps of that lag.

Pure Python, no rclpy: the replay node (nodes/replay.py) feeds it the statuses it receives.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

PROCESSED_KEY = "processed_data_time_s"


@dataclass
class ReplayPacer:
    max_lead_s: float = 3600.0          # data time the replay may run ahead of the slowest stage [s]
    stage_timeout_s: float = 60.0       # a stage silent this long (wall clock) is left out [s]
    stages: dict = field(default_factory=dict)    # node -> (processed data time, wall time heard)
    held: int = 0                       # times the replay started holding (a counter for /diagnostics)
    holding: bool = False

    def validate(self) -> "ReplayPacer":
        if not (self.max_lead_s >= 0 and math.isfinite(self.max_lead_s)):
            raise ValueError("max_lead_s must be finite and >= 0 (0 = no pacing)")
        if not self.stage_timeout_s > 0:
            raise ValueError("stage_timeout_s must be > 0")
        return self

    def report(self, node: str, processed_s: float, now_s: float) -> None:
        """A stage's status arrived at wall time ``now_s``, saying it has processed its input
        up to data time ``processed_s`` (nan: nothing yet)."""
        last = self.stages.get(node)
        value = processed_s if math.isfinite(processed_s) else (last[0] if last else math.nan)
        self.stages[node] = (value, now_s)

    def _live(self, now_s: float) -> dict:
        """node -> processed data time of the stages heard within ``stage_timeout_s``."""
        return {n: v for n, (v, heard) in self.stages.items()
                if math.isfinite(v) and now_s - heard <= self.stage_timeout_s}

    def limit(self, now_s: float) -> float:
        """The newest data time the replay may send now (inf: no bound)."""
        live = self._live(now_s) if self.max_lead_s > 0 else {}
        return min(live.values()) + self.max_lead_s if live else math.inf

    def slowest(self, now_s: float) -> str | None:
        """The stage that bounds the replay now (for the log), or None."""
        live = self._live(now_s)
        return min(live, key=live.get) if live else None

    def may_send(self, data_time_s: float, now_s: float) -> bool:
        ok = data_time_s <= self.limit(now_s)
        self.held += int(not ok and not self.holding)
        self.holding = not ok
        return ok
