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

Release at the stage's rate. The estimator's processed time moves in steps (one per
estimation, ~1800 s of data at ``--rate 0``), so a hold alone releases each step's worth of
plots at once, as fast as the transport goes: the association then queues them and every
later stage's latency is seconds (measured over 24 h: the corrector's median 1.2-5.3 s,
against 21-39 ms unpaced). So past the hold there is a release rate as well:

    r = (v(now) - v(w0)) / (now - w0)      v = min over live stages (processed_s),

the slowest position's rate over the last ``rate_window_s`` of wall clock (w0: the last
change at or before the window's start), and the replay may send up to

    budget(now) = min(budget(then) + headroom * r * (now - then),  t_sent + headroom * r * burst_s)

(t_sent: the newest data time sent; at most ``burst_s`` of release is saved up while the
hold or the transport stops it). ``headroom`` > 1 lets the stream run ahead of the stage up
to the hold, so the stage never waits for input and the throughput is the hold's alone;
the stream reaches the association at ``headroom`` times the slowest stage's pace instead
of in bursts. Without a rate (fewer than two values in the window, or none rising: the
stage caught up and waits for input, or was restarted) only the hold applies, so a stalled
rate never stops the replay. ``headroom`` = 0: the hold alone.

Pure Python, no rclpy: the replay node (nodes/replay.py) feeds it the statuses it receives.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

PROCESSED_KEY = "processed_data_time_s"


@dataclass
class ReplayPacer:
    max_lead_s: float = 3600.0          # data time the replay may run ahead of the slowest stage [s]
    stage_timeout_s: float = 60.0       # a stage silent this long (wall clock) is left out [s]
    headroom: float = 2.0               # release at this multiple of the slowest stage's rate (0 = hold only)
    rate_window_s: float = 120.0        # wall clock the rate is measured over [s]
    burst_s: float = 1.0                # release saved up while held, in wall seconds at that rate [s]
    stages: dict = field(default_factory=dict)    # node -> (processed data time, wall time heard)
    held: int = 0                       # times the replay started holding (a counter for /diagnostics)
    holding: bool = False
    _positions: deque = field(default_factory=deque)   # (wall, slowest position) at each change
    _sent_s: float = -math.inf          # newest data time sent, and when
    _sent_wall: float = math.nan
    _budget_s: float = math.nan         # release budget [data time] and the wall time it refers to
    _budget_wall: float = math.nan

    def validate(self) -> "ReplayPacer":
        if not (self.max_lead_s >= 0 and math.isfinite(self.max_lead_s)):
            raise ValueError("max_lead_s must be finite and >= 0 (0 = no pacing)")
        if not self.stage_timeout_s > 0:
            raise ValueError("stage_timeout_s must be > 0")
        if not (self.headroom == 0 or 1 < self.headroom < math.inf):
            raise ValueError("headroom must be > 1 (0 = the hold alone)")
        if not (self.rate_window_s > 0 and self.burst_s > 0):
            raise ValueError("rate_window_s and burst_s must be > 0")
        return self

    def report(self, node: str, processed_s: float, now_s: float) -> None:
        """A stage's status arrived at wall time ``now_s``, saying it has processed its input
        up to data time ``processed_s`` (nan: nothing yet)."""
        last = self.stages.get(node)
        value = processed_s if math.isfinite(processed_s) else (last[0] if last else math.nan)
        self.stages[node] = (value, now_s)
        live = self._live(now_s)
        if live:
            slowest = min(live.values())
            if not self._positions or self._positions[-1][1] != slowest:
                self._positions.append((now_s, slowest))
        self._trim(now_s)

    def _trim(self, now_s: float) -> None:
        """Keep the positions from the last change at or before the rate window's start
        (w0) on: a bounded list, whether or not the rate is asked for."""
        pos = self._positions
        while len(pos) >= 2 and pos[1][0] <= now_s - self.rate_window_s:
            pos.popleft()

    def rate(self, now_s: float) -> float | None:
        """r (module docstring): data seconds per wall second of the slowest position over
        the last ``rate_window_s``; None without two values in it or if it did not rise."""
        self._trim(now_s)
        pos = self._positions
        if len(pos) < 2 or now_s - pos[0][0] > 2 * self.rate_window_s:
            return None            # (the window holds one change, or only old ones)
        (w0, v0), (_, v1) = pos[0], pos[-1]
        r = (v1 - v0) / max(now_s - w0, 1e-9)
        return r if r > 0 else None

    def release_limit(self, now_s: float) -> float:
        """budget(now) (module docstring): the newest data time the release rate allows."""
        r = self.rate(now_s) if self.headroom > 0 else None
        if r is None or not math.isfinite(self._sent_s):
            self._budget_s = math.nan
            return math.inf
        step = self.headroom * r
        if not math.isfinite(self._budget_s):
            self._budget_s, self._budget_wall = self._sent_s, self._sent_wall
        self._budget_s = min(self._budget_s + step * max(now_s - self._budget_wall, 0.0),
                             self._sent_s + step * self.burst_s)
        self._budget_wall = now_s
        return self._budget_s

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
        if ok and self.max_lead_s > 0:
            ok = data_time_s <= self.release_limit(now_s)
        self.held += int(not ok and not self.holding)
        self.holding = not ok
        if ok and data_time_s > self._sent_s:
            self._sent_s, self._sent_wall = data_time_s, now_s
        return ok
