"""glibc malloc settings of the node processes.

Two things make a long-running numpy process hold more resident memory than it uses:

* arenas: glibc gives a thread that allocates while another holds the main arena its own
  arena (up to 8 per core); memory freed in one arena is reused only by the threads of that
  arena, so a worker thread's large temporaries (the estimator's solve, every period) and
  the main thread's (messages) each keep their own free space resident;
* the dynamic mmap threshold: a freed mmap'd block (by default >= 128 kB) raises the
  threshold to its size (up to 32 MB), after which arrays of that size come from the heap,
  and their freed space is returned to the system only when it lies at the top of the heap.

``limit_arenas`` caps the arenas (``mallopt(M_ARENA_MAX, n)``; the environment's
``MALLOC_ARENA_MAX`` wins when set) and ``release_free_memory`` hands the free pages of
every arena back (``malloc_trim(0)``, which since glibc 2.8 also releases whole free pages
inside the heap, not just its top). Neither changes any value a node computes. On a libc
without these calls (not glibc) both do nothing.
"""
from __future__ import annotations

import ctypes
import os

M_ARENA_MAX = -8            # glibc malloc.h
DEFAULT_ARENA_MAX = 2

_libc = None


def _glibc():
    global _libc
    if _libc is None:
        try:
            lib = ctypes.CDLL("libc.so.6")
            lib.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
            lib.malloc_trim.argtypes = [ctypes.c_size_t]
            _libc = lib
        except (OSError, AttributeError):
            _libc = False
    return _libc or None


def limit_arenas(n: int = DEFAULT_ARENA_MAX, environ=None) -> int | None:
    """Cap glibc's malloc arenas at ``n`` for the rest of the process (call it before
    threads start). Returns the cap set, or None when ``MALLOC_ARENA_MAX`` is already in
    the environment (glibc read it at start-up) or the libc is not glibc."""
    env = os.environ if environ is None else environ
    if env.get("MALLOC_ARENA_MAX"):
        return None
    lib = _glibc()
    if lib is None or lib.mallopt(M_ARENA_MAX, int(n)) != 1:
        return None
    return int(n)


def release_free_memory() -> bool:
    """Return the free pages of every malloc arena to the system (``malloc_trim(0)``);
    True if some memory was released. Call it after a large piece of work has freed its
    temporaries (a map, a smoothing step, an estimation period)."""
    lib = _glibc()
    return bool(lib.malloc_trim(0)) if lib is not None else False
