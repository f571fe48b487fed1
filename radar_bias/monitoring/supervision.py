"""Process supervision of the live pipeline: restart with backoff, a give-up rule, and the
heartbeat watchdog. No DDS here: the ``radar-bias pipeline`` command feeds the watchdog
with the nodes' /diagnostics heartbeats and runs the loop (tests drive it with plain
processes and a fake clock).

Restart policy (``RestartPolicy``). A supervised node that exits, for any reason and with
any code, is started again after a delay that doubles with each failure inside the last
``window_s`` seconds (``backoff_initial_s``, ``backoff_initial_s * factor``, ... at most
``backoff_max_s``); a node that fails more than ``attempts`` times within ``window_s`` keeps
failing, and the supervisor gives up on it (the pipeline then stops, naming the node and
its log). Each start gets ``RADAR_BIAS_INCARNATION`` = how many times it was restarted
(0 the first time), which the node puts in its heartbeat and end-of-stream marker.

Watchdog (``Watchdog``). Every node's /diagnostics status is its heartbeat: ``pid``,
``incarnation``, ``progress`` (a count that grows while it works) and ``input_waiting``.
A watched node is *silent* if no heartbeat of its current process came for ``silence_s``
(from its start, once ``startup_s`` has passed), and *stalled* if it says input waits and
its progress has not changed for ``stall_s`` since the later of its last change and the
start of the wait (a node idle without input is not stalled when input comes). Either is
reported (ERROR) and the node is killed (SIGTERM, SIGKILL after ``kill_grace_s``), after
which the restart policy applies.

``ProcessSupervisor`` runs the nodes: each in its own process group (and with the parent's
death signal, so that none outlives the supervisor), output appended to
``<log_dir>/<name>.log`` with a line per start, and ``poll(now)`` returning what happened
(``SupervisorEvent``: exited, restarted, gave_up, killed).
"""
from __future__ import annotations

import os
import signal
import subprocess
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class RestartPolicy:
    attempts: int = 5                 # failures tolerated within window_s
    window_s: float = 120.0
    backoff_initial_s: float = 0.2
    backoff_max_s: float = 10.0
    backoff_factor: float = 2.0

    def validate(self) -> "RestartPolicy":
        if not (isinstance(self.attempts, int) and self.attempts >= 0):
            raise ValueError("restart attempts must be an integer >= 0")
        for k in ("window_s", "backoff_initial_s", "backoff_max_s"):
            if not getattr(self, k) >= 0:
                raise ValueError(f"restart {k} must be >= 0")
        if not self.backoff_factor >= 1.0:
            raise ValueError("restart backoff_factor must be >= 1")
        return self

    def delay(self, failures: deque, now: float) -> float | None:
        """Seconds to wait before the next start, or None to give up. ``failures``: exit
        times (monotonic), the newest included; older than ``window_s`` are dropped."""
        while failures and now - failures[0] > self.window_s:
            failures.popleft()
        n = len(failures)
        if n > self.attempts:
            return None
        return min(self.backoff_initial_s * self.backoff_factor ** max(n - 1, 0), self.backoff_max_s)


@dataclass
class WatchdogConfig:
    silence_s: float = 60.0
    stall_s: float = 120.0
    startup_s: float = 20.0           # a new process's first heartbeat may take this long
    kill_grace_s: float = 2.0

    def validate(self) -> "WatchdogConfig":
        for k in ("silence_s", "stall_s", "startup_s", "kill_grace_s"):
            if not getattr(self, k) > 0:
                raise ValueError(f"watchdog {k} must be > 0")
        return self


@dataclass
class _Beat:
    started: float                 # monotonic time the current process started
    pid: int
    last: float | None = None      # last heartbeat of this pid
    progress: int | None = None
    progress_at: float | None = None
    waiting: bool = False
    waiting_since: float | None = None   # when input began to wait (the stall counts from here or progress)
    tripped: bool = False          # reported for this process already


class Watchdog:
    """Heartbeat bookkeeping of the watched nodes (module docstring)."""

    def __init__(self, config: WatchdogConfig | None = None):
        self.config = (config or WatchdogConfig()).validate()
        self.nodes: dict[str, _Beat] = {}

    def started(self, name: str, pid: int, now: float) -> None:
        self.nodes[name] = _Beat(started=now, pid=pid)

    def forget(self, name: str) -> None:
        self.nodes.pop(name, None)

    def beat(self, name: str, pid: int, progress: int, waiting: bool, now: float) -> None:
        b = self.nodes.get(name)
        if b is None or b.pid != pid:      # a status of an earlier process, or unwatched
            return
        b.last = now
        if b.progress != progress:
            b.progress, b.progress_at = progress, now
        elif b.progress_at is None:
            b.progress_at = now
        if waiting and not b.waiting:
            b.waiting_since = now
        b.waiting = bool(waiting)

    def check(self, now: float) -> list[tuple[str, str]]:
        """[(name, reason)] of the nodes that just became silent or stalled."""
        cfg = self.config
        out = []
        for name, b in self.nodes.items():
            if b.tripped:
                continue
            reason = None
            if b.last is None:
                if now - b.started > cfg.startup_s + cfg.silence_s:
                    reason = f"no heartbeat within {cfg.startup_s + cfg.silence_s:g} s of its start"
            elif now - b.last > cfg.silence_s:
                reason = f"silent: no heartbeat for {now - b.last:.1f} s (limit {cfg.silence_s:g} s)"
            elif b.waiting and b.progress_at is not None and \
                    (idle := now - max(b.progress_at, b.waiting_since or b.progress_at)) > cfg.stall_s:
                # idle without input is not a stall: a tracker that waited minutes for the
                # association's final map was killed the moment the map's end marker came
                reason = (f"stalled: input waits and no progress for {idle:.1f} s "
                          f"(limit {cfg.stall_s:g} s)")
            if reason:
                b.tripped = True
                out.append((name, reason))
        return out


@dataclass
class NodeSpec:
    name: str
    cmd: list
    restart: bool = True           # restart on exit (else its exit ends the pipeline)
    watch: bool = True             # heartbeat watchdog


@dataclass
class SupervisorEvent:
    kind: str                      # exited | restarted | gave_up | killed
    node: str
    code: int | None = None
    incarnation: int = 0
    detail: str = ""
    time: float = field(default_factory=time.time)   # wall clock


def _die_with_parent():
    """In the child: SIGTERM when the supervisor dies, even by SIGKILL (Linux)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class _Node:
    def __init__(self, spec: NodeSpec):
        self.spec = spec
        self.proc: subprocess.Popen | None = None
        self.incarnation = -1
        self.failures: deque = deque()
        self.restart_at: float | None = None
        self.kill_at: float | None = None        # SIGKILL deadline after a watchdog SIGTERM
        self.given_up = False
        self.done = False                        # exited as intended (``finish``)
        self.restarts = 0
        self.exits: list = []                    # exit codes


class ProcessSupervisor:
    """Starts, watches, restarts and stops node processes (module docstring)."""

    def __init__(self, specs, env: dict, log_dir: Path, policy: RestartPolicy | None = None,
                 watchdog: Watchdog | None = None, clock=time.monotonic):
        self.env, self.log_dir = dict(env), Path(log_dir)
        self.policy = (policy or RestartPolicy()).validate()
        self.watchdog = watchdog
        self.clock = clock
        self.nodes = {s.name: _Node(s) for s in specs}
        self.events: list[SupervisorEvent] = []
        self.finished: set[str] = set()          # exited as intended: not restarted
        self.stopping = False

    # -- processes
    def _spawn(self, n: _Node) -> None:
        n.incarnation += 1
        env = dict(self.env, RADAR_BIAS_INCARNATION=str(n.incarnation))
        log = open(self.log_dir / f"{n.spec.name}.log", "a")
        log.write(f"==== start {n.incarnation} of {n.spec.name} at {time.strftime('%H:%M:%S')}\n")
        log.flush()
        try:
            n.proc = subprocess.Popen(n.spec.cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                      start_new_session=True, preexec_fn=_die_with_parent)
        finally:
            log.close()          # the child has its own descriptor
        n.restart_at = n.kill_at = None
        if self.watchdog is not None and n.spec.watch:
            self.watchdog.started(n.spec.name, n.proc.pid, self.clock())

    def start_all(self, order=None) -> None:
        for name in (order or list(self.nodes)):
            self._spawn(self.nodes[name])

    def pid(self, name: str) -> int | None:
        p = self.nodes[name].proc
        return None if p is None else p.pid

    def alive(self, name: str) -> bool:
        p = self.nodes[name].proc
        return p is not None and p.poll() is None

    def signal(self, name: str, sig: int) -> bool:
        """Send ``sig`` to the node's process group; False if it is not running."""
        n = self.nodes[name]
        if n.proc is None or n.proc.poll() is not None:
            return False
        try:
            os.killpg(n.proc.pid, sig)
        except ProcessLookupError:
            return False
        return True

    def finish(self, name: str) -> None:
        """The node is expected to exit now (e.g. the recorder is done): no restart."""
        self.finished.add(name)

    def kill(self, name: str, reason: str) -> None:
        """Watchdog: SIGTERM now, SIGKILL after the grace time (``poll``)."""
        n = self.nodes[name]
        if self.signal(name, signal.SIGTERM):
            grace = self.watchdog.config.kill_grace_s if self.watchdog else 2.0
            n.kill_at = self.clock() + grace
            self.events.append(SupervisorEvent("killed", name, incarnation=n.incarnation, detail=reason))

    # -- the loop
    def poll(self) -> list[SupervisorEvent]:
        """Reap exits, schedule and perform restarts, enforce kill deadlines; returns the
        new events."""
        now = self.clock()
        start = len(self.events)
        if self.stopping:
            return []
        for name, n in self.nodes.items():
            if n.proc is None or n.given_up or n.done:
                continue
            code = n.proc.poll()
            if code is None:
                if n.kill_at is not None and now >= n.kill_at:
                    self.signal(name, signal.SIGKILL)
                    n.kill_at = None
                continue
            if n.restart_at is None:           # a new exit
                n.exits.append(code)
                try:                           # children of the node (none expected) go with it
                    os.killpg(n.proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
                if self.watchdog is not None:
                    self.watchdog.forget(name)
                if name in self.finished:
                    n.done = True
                    continue
                self.events.append(SupervisorEvent("exited", name, code, n.incarnation))
                if not n.spec.restart:
                    n.given_up = True
                    self.events.append(SupervisorEvent("gave_up", name, code, n.incarnation,
                                                       "not restartable"))
                    continue
                n.failures.append(now)
                delay = self.policy.delay(n.failures, now)
                if delay is None:
                    n.given_up = True
                    self.events.append(SupervisorEvent(
                        "gave_up", name, code, n.incarnation,
                        f"failed {len(n.failures)} times within {self.policy.window_s:g} s"))
                    continue
                n.restart_at = now + delay
            if n.restart_at is not None and now >= n.restart_at:
                self._spawn(n)
                n.restarts += 1
                self.events.append(SupervisorEvent("restarted", name, None, n.incarnation,
                                                   f"after exit code {n.exits[-1]}"))
        return self.events[start:]

    def restarts(self) -> dict:
        return {name: n.restarts for name, n in self.nodes.items()}

    def given_up(self) -> list[str]:
        return [name for name, n in self.nodes.items() if n.given_up]

    def exited(self, name: str) -> int | None:
        """Exit code of the node's current process, None while it runs (or never started)."""
        p = self.nodes[name].proc
        return None if p is None else p.poll()

    def stop(self, grace_s: float = 5.0, order=None) -> None:
        """SIGINT, then SIGTERM, then SIGKILL to every node still running (no restarts)."""
        self.stopping = True
        procs = [self.nodes[name].proc for name in (order or list(self.nodes))]
        stop_process_groups([p for p in procs if p is not None], grace_s)


def stop_process_groups(procs, grace_s: float = 5.0) -> None:
    """Stop processes that each lead their own process group (``start_new_session``):
    SIGINT to the groups still running, then SIGTERM, then SIGKILL, each after up to
    ``grace_s`` for them to exit; then wait for every one and SIGKILL what is left of its
    group (a node's children, none expected)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            break
        for p in alive:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            time.sleep(0.05)
    for p in procs:
        if p.poll() is None:
            p.wait()
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
