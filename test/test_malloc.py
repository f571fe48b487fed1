"""glibc malloc settings of the node processes (ros/malloc.py)."""
import pytest

from radar_bias.ros import malloc

glibc = pytest.mark.skipif(malloc._glibc() is None, reason="not glibc")


def test_limit_arenas_leaves_an_arena_cap_from_the_environment_alone():
    assert malloc.limit_arenas(2, environ={"MALLOC_ARENA_MAX": "4"}) is None


@glibc
def test_limit_arenas_sets_the_cap_without_one_in_the_environment():
    assert malloc.limit_arenas(2, environ={}) == 2


@glibc
def test_release_free_memory_returns_freed_heap_pages():
    # 64 MB in 4 kB blocks (malloc'd, below the mmap threshold: from the heap), then freed
    blocks = [bytes(4096) for _ in range(16384)]
    del blocks
    assert malloc.release_free_memory() is True
