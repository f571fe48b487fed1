"""Message-level checks of incoming plot batches, before the per-plot checks of the chain.

A live stream can carry faults that no single plot shows: a batch whose arrays have
unequal lengths, a batch for a radar nobody announced, the same batch twice, plots older
than what the radar already sent (time going backwards), or a radar that falls silent.
``PlotIntake.accept`` turns one batch (a dict of PlotBatch columns) into a ``PlotTable`` of
the plots that may go on, and counts every rejected plot by reason, so that one bad plot
never costs the good plots of its batch:

* ``unequal_lengths``: the batch's arrays disagree in length. Which plots are whole cannot
  be known, so the whole batch is rejected (counted in plots: the longest array).
* ``unknown_radar``: the radar id is not one of the sites (the batch is rejected).
* ``duplicate_batch``: the batch is byte-for-byte one of the radar's last ``history``
  batches (time and range columns compared through a hash).
* ``time_backwards``: plots reported earlier than the newest plot already accepted from the
  same radar minus ``backwards_tolerance_s`` (the chain needs each radar in time order);
  the later plots of the batch are kept.
* ``clock_jump``: the radar's clock jumped (its plot times left the phase of its antenna
  rotation, tracking/clock.py); the batches are rejected until the new phase is confirmed,
  then the clock is resynced (the jump is subtracted from the radar's later times,
  ``clock.correction_s(i)``; ``clock.events`` lists the resyncs). Within a batch, plots are stably sorted by time
  (counted as ``unsorted_batches``, not as rejections: no plot is lost).

Per-plot checks (NaN, negative range, azimuth outside [0, 2 pi), ...) are
``model.validate_plots``, which the chain applies; this module leaves them alone.
A radar silent for more than ``silence_scans`` of its scan periods (in its own data time)
is recorded in ``gaps`` when it comes back, whatever the order in which the streams
arrive; ``silent_radars()`` lists the radars whose newest plot lags the newest plot of the
others by more than ``silence_scans`` scan periods now (for diagnostics; the chain's
``max_latency_s`` keeps the other radars going meanwhile).
"""
from __future__ import annotations

import hashlib
from collections import deque

import numpy as np

from radar_bias.model.types import PlotTable
from radar_bias.tracking.clock import ClockCheck

BATCH_COLUMNS = ("time_s", "range_m", "azimuth_rad", "altitude_m", "target_address", "track_number")
INTAKE_REASONS = ("unequal_lengths", "unknown_radar", "duplicate_batch", "time_backwards", "clock_jump")
_all, _ge = np.logical_and.reduce, np.greater_equal     # ndarray.all() adds a Python wrapper


class PlotIntake:
    """Per-radar state of the message-level checks (module docstring)."""

    def __init__(self, sites, history: int = 16, backwards_tolerance_s: float = 0.0,
                 silence_scans: float = 3.0):
        self.sites = list(sites)
        self.index = {s.radar_id: i for i, s in enumerate(self.sites)}
        self.history = [deque(maxlen=history) for _ in self.sites]
        self.newest = np.full(len(self.sites), -np.inf)
        self.last_heard = np.full(len(self.sites), np.nan)   # caller's clock (e.g. wall time)
        self.backwards_tolerance_s = float(backwards_tolerance_s)
        self.silence_scans = float(silence_scans)
        self.counts = dict.fromkeys(INTAKE_REASONS, 0)
        self.last_rejected = {}
        self.last_top = -np.inf
        self.gaps = []           # (radar_id, last time before, first time after) of each silence
        self.unsorted_batches = 0
        self.batches = np.zeros(len(self.sites), np.int64)
        self.plots = np.zeros(len(self.sites), np.int64)
        self.clock = ClockCheck([s.scan_period_s for s in self.sites])

    def _reject(self, reason, n):
        self.counts[reason] += int(n)
        self.last_rejected = {reason: int(n)}
        return None

    def accept(self, radar_id: str, columns: dict, now: float | None = None, n: int | None = None):
        """Check one batch. Returns the good plots as a dict of BATCH_COLUMNS arrays (possibly
        empty), or None if the whole batch is rejected; ``last_rejected`` holds this
        batch's rejections by reason and ``last_top`` the newest finite time of the good
        plots (-inf if none). ``n``: the common length of the columns when the caller has
        already checked that they agree (io.cdr ``PlotBatchView.n``), which skips that
        check. A few scalar numpy calls per batch, nothing per plot."""
        self.last_rejected = {}
        self.last_top = -np.inf
        if n is None:
            lengths = {len(columns[c]) for c in BATCH_COLUMNS}
            if len(lengths) != 1:
                return self._reject("unequal_lengths", max(lengths))
            n = lengths.pop()
        i = self.index.get(radar_id)
        if i is None:
            return self._reject("unknown_radar", n)
        if now is not None:
            self.last_heard[i] = now
        self.batches[i] += 1
        cols = columns
        if n == 0:
            return cols
        t = cols["time_s"]
        r = cols["range_m"]
        # blake2b(time bytes + range bytes), fed from the arrays' buffers (no copies)
        h = hashlib.blake2b(t if t.flags.c_contiguous else t.tobytes(), digest_size=16)
        h.update(r if r.flags.c_contiguous else r.tobytes())
        digest = h.digest()
        history = self.history[i]
        if digest in history:
            return self._reject("duplicate_batch", n)
        history.append(digest)
        t, jump = self.clock.check(i, t, cols["azimuth_rad"], lambda: self._network_newest(i))
        if t is None:
            return self._reject("clock_jump", n)
        if t is not cols["time_s"]:
            cols = dict(cols, time_s=t)
        if n > 1:
            in_order = _all(_ge(t[1:], t[:-1]))        # False if any NaN
        else:
            in_order = t[0] == t[0]
        if in_order:
            return self._accept_in_order(i, radar_id, cols, t)
        if n > 1:
            finite = np.isfinite(t)
            if np.any(np.diff(t[finite]) < 0):
                # NaN times sort last; the chain rejects them per plot
                order = np.argsort(np.where(finite, t, np.inf), kind="stable")
                cols = {c: v[order] for c, v in cols.items()}
                t = cols["time_s"]
                self.unsorted_batches += 1
        if t.min() < self.newest[i] - self.backwards_tolerance_s or np.isnan(t[0]):
            back = t < self.newest[i] - self.backwards_tolerance_s     # NaN: not backwards
            if back.any():
                nb = int(back.sum())
                self.counts["time_backwards"] += nb
                self.last_rejected = {"time_backwards": nb}
                cols = {c: v[~back] for c, v in cols.items()}
                t = cols["time_s"]
        self.last_top = -np.inf
        if len(t):
            first = t[0] if t[0] == t[0] else np.nanmin(t) if np.isfinite(t).any() else np.nan
            self._note_gap(i, radar_id, first)
            top = t.max()
            if top != top:                       # NaN present
                fin = t[np.isfinite(t)]
                top = fin.max() if len(fin) else -np.inf
            self.last_top = top
            if top > self.newest[i]:
                self.newest[i] = top
        self.plots[i] += len(t)
        return cols

    def _network_newest(self, i: int) -> float:
        others = np.delete(self.newest, i)
        return float(others.max()) if len(others) and np.isfinite(others).any() else -np.inf

    def _accept_in_order(self, i, radar_id, cols, t):
        """The common case of ``accept``: times sorted, none NaN, so the first and last plots
        are the oldest and newest and the backwards plots (if any) are a prefix."""
        newest = self.newest[i]
        first = t[0]
        limit = newest - self.backwards_tolerance_s
        if first < limit:
            nb = int(np.searchsorted(t, limit, side="left"))      # plots with t < limit
            self.counts["time_backwards"] += nb
            self.last_rejected = {"time_backwards": nb}
            cols = {c: v[nb:] for c, v in cols.items()}
            t = cols["time_s"]
            if not len(t):
                return cols
            first = t[0]
        # _note_gap inlined (this path runs for nearly every batch); -inf < x < inf: isfinite
        if -np.inf < newest < np.inf and first - newest > self.silence_scans * self.sites[i].scan_period_s:
            self.gaps.append((radar_id, float(newest), float(first)))
        top = t[-1]
        self.last_top = top
        if top > newest:
            self.newest[i] = top
        self.plots[i] += len(t)
        return cols

    def _note_gap(self, i, radar_id, first):
        newest = self.newest[i]
        # -inf < newest < inf: np.isfinite without a ufunc call on a scalar
        if -np.inf < newest < np.inf and first - newest > self.silence_scans * self.sites[i].scan_period_s:
            # the radar was silent (in its own data time) and is back
            self.gaps.append((radar_id, float(self.newest[i]), float(first)))

    def table(self, radar_id: str, cols) -> PlotTable:
        """PlotTable of an accepted batch (for callers that want one per batch)."""
        if cols is None:
            return PlotTable.empty()
        return PlotTable.from_arrays(radar=self.index[radar_id], **{c: cols[c] for c in BATCH_COLUMNS})

    def silent_radars(self, delayed=None) -> list[str]:
        """Radars heard before whose newest plot is more than ``silence_scans`` of their scan
        periods older than the newest plot of any radar (data time, so the test works at
        any replay rate)."""
        period = np.array([s.scan_period_s for s in self.sites])
        heard = np.isfinite(self.newest)
        if not heard.any():
            return []
        lag = np.max(self.newest[heard]) - self.newest
        silent = heard & (lag > self.silence_scans * period)
        if delayed is not None:
            silent &= ~np.asarray(delayed, bool)     # late in delivery is not silent
        return [self.sites[i].radar_id for i in np.flatnonzero(silent)]

    def never_heard(self) -> list[str]:
        return [self.sites[i].radar_id for i in np.flatnonzero(~np.isfinite(self.last_heard))]


class ReorderBuffer:
    """Holds accepted plots until every live radar has reported past them.

    Plot topics are separate streams, so a consumer may get radar A's plots of minute 10
    before radar B's plots of minute 9 (a bag replayed as fast as possible does that all
    the time). The tracking chain wants each chunk complete when it is processed; a radar
    that lags in *delivery* would otherwise see its plots rejected as out of order.

    Watermark W = min over live radars of their newest plot time; ``pop`` releases the plots
    with time <= W. Radar i (heard before) is live while

        now - arrival_i <= hold_s                         (it sent recently), or
        delayed_i and now - max(arrival_i, late_since_i) <= late_hold_s

    where ``delayed`` (from the caller: its source announced batches that have not arrived,
    the replay's progress markers) marks a stream late in *delivery*, ``late_since_i`` the
    first pop that saw it delayed. A radar that is really silent holds the others back for at
    most ``hold_s``, after which the chain's own ``max_latency_s`` rule takes over; one late
    in delivery holds them for at most ``late_hold_s`` (``late_expired`` lists, per pop, the
    radars that ran into that limit, for the caller's WARN and counter). A delayed radar never
    heard (newest -inf) holds everything (W = -inf) within the same limit.

    *Silent* is a statement about the radar, but the clock only says that the caller has not
    taken anything of it lately, and a caller busy in one long callback (a chain step over a
    large backlog, a take of a stranded reader) takes nothing of anyone meanwhile: after
    ``hold_s`` of that the radars whose batches wait unread in the caller's readers would
    look silent, the watermark would pass them and their batches would then arrive behind the
    processed chunks (``out_of_order``). So before leaving a radar out for silence, ``pop``
    calls ``look(i)`` (when given): the caller takes what waits for radar i and ``push``-es it
    (ros.runtime.take_stranded in the node). A radar is left out only if that found nothing.
    Non-finite times are released at once (the chain rejects them).
    """

    def __init__(self, n_radars: int, hold_s: float = 2.0, late_hold_s: float = np.inf):
        self.hold_s = float(hold_s)
        self.late_hold_s = float(late_hold_s)
        self.newest = np.full(n_radars, -np.inf)
        self.arrival = np.full(n_radars, -np.inf)
        self.late_since = np.full(n_radars, np.nan)   # first pop that saw the radar delayed
        self.expired = np.zeros(n_radars, bool)       # delayed past late_hold_s (until it sends)
        self.late_expired = []                        # radars newly past late_hold_s, last pop
        self._parts = []              # (radar index, {column: array})
        self._held = None             # PlotTable kept back by the last pop
        self.pending = 0

    def push(self, radar: int, cols: dict, now: float, top: float | None = None) -> None:
        """Queue one accepted batch of radar ``radar`` (dict of BATCH_COLUMNS arrays);
        ``top``: its newest finite time if the caller knows it (PlotIntake.last_top)."""
        t = cols["time_s"]
        if len(t) == 0:
            return
        if top is None:
            top = t.max()
            if top != top:
                fin = t[np.isfinite(t)]
                top = fin.max() if len(fin) else -np.inf
        if top > self.newest[radar]:
            self.newest[radar] = top
        self.arrival[radar] = now
        self._parts.append((radar, cols))
        self.pending += len(t)

    def live(self, now: float, delayed=None) -> np.ndarray:
        """Per radar: holds the others back now (class docstring; no ``look``)."""
        live = np.isfinite(self.newest) & (now - self.arrival <= self.hold_s)
        if delayed is None:
            self.late_since[:] = np.nan
            return live
        delayed = np.asarray(delayed, bool)
        self.late_since[~delayed] = np.nan
        self.expired &= delayed
        start = delayed & np.isnan(self.late_since)
        self.late_since[start] = now
        since = np.fmax(self.arrival, self.late_since)
        late = delayed & (now - since <= self.late_hold_s)
        self.expired &= ~late
        newly = delayed & ~late & ~self.expired & ~live
        self.expired |= newly
        self.late_expired = np.flatnonzero(newly).tolist()
        return live | late

    def watermark(self, now: float, delayed=None, look=None) -> float:
        """min newest time over live radars (class docstring; -inf if a live radar was never
        heard). ``look(i)``: called for each radar heard before that is about to be left
        out for silence; it may push the radar's waiting batches."""
        live = self.live(now, delayed)
        if look is not None:
            for i in np.flatnonzero(np.isfinite(self.newest) & ~live):
                look(int(i))
            live |= np.isfinite(self.newest) & (now - self.arrival <= self.hold_s)
            # a radar found with batches is not past late_hold_s after all
            self.late_expired = [i for i in self.late_expired if not live[i]]
            self.expired &= ~live
        return float(np.min(self.newest[live])) if live.any() else np.inf

    def pop(self, now: float, flush: bool = False, delayed=None, look=None) -> PlotTable:
        """Plots up to the watermark (every plot if ``flush``), as one PlotTable."""
        self.late_expired = []
        w = np.inf if flush else self.watermark(now, delayed, look)
        tables = [self._held] if self._held is not None else []
        if self._parts:
            lengths = np.array([len(c["time_s"]) for _, c in self._parts])
            radar = np.repeat(np.array([r for r, _ in self._parts], np.int16), lengths)
            cols = {k: np.concatenate([c[k] for _, c in self._parts]) for k in BATCH_COLUMNS}
            tables.append(PlotTable.from_arrays(radar=radar, **cols))
            self._parts = []
        if not tables:
            return PlotTable.empty()
        table = PlotTable.concat(tables) if len(tables) > 1 else tables[0]
        out = ~(table.time_s > w)           # NaN times go out too
        if out.all():
            self._held, self.pending = None, 0
            return table
        rest = table.select(~out)
        self._held, self.pending = rest, len(rest)
        return table.select(out)
