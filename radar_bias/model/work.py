"""Work done by this process's long computations, for the watchdog.

A node's heartbeat ``progress`` counts the messages it has handled. One computation that
runs for minutes moves no message counter: a cross-radar map over an ARTAS-size window
(48 radars, 3.4 M plots in 15 min: minutes in ``_candidate_pairs`` at load 10), or a
tracker's smoothing step over such a window. The watchdog's stall rule (input waiting,
progress not moving) then restarted a node that was working, which cost it its state
and then the same computation again (README, "Supervision").

So the long loops of the tracking code call ``tick()`` and the nodes add ``done()`` to
their progress. One integer per process: the liveness thread reads it without a lock
(it only has to move; an increment lost to a thread switch does not matter).
"""
from __future__ import annotations

_done = 0


def tick(n: int = 1) -> None:
    """Count ``n`` steps of work (a chunk, a block of pairs, a smoother step)."""
    global _done
    _done += n


def done() -> int:
    """Steps of work counted in this process so far."""
    return _done
