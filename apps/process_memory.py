"""Process-level memory setting for long VO runs: fewer glibc malloc arenas.

glibc gives each thread that meets a locked arena a new one (up to 8 x cores), and memory freed into an arena
is rarely returned; OpenCV's and torch's worker threads allocate per frame, so RSS crept up by 1-2 MB per 1000
frames on the VO benchmark with the default, and stayed flat with one arena (``apps/bench_vo.py``, measured in
docs/vo.md). ``MALLOC_ARENA_MAX`` in the environment wins: set it to override this.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

_M_ARENA_MAX = -8  # from glibc's malloc.h


def limit_malloc_arenas(n: int = 2) -> bool:
    """Cap glibc's malloc arenas at ``n`` (call early, before worker threads start). False where not glibc."""
    if "MALLOC_ARENA_MAX" in os.environ:
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(_M_ARENA_MAX, int(n)))
    except (OSError, AttributeError):
        return False
