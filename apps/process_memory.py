"""Process-level memory setting for long VO runs: fewer glibc malloc arenas.

glibc gives each thread that meets a locked arena a new one (up to 8 x cores), and memory freed into an arena
is rarely returned. OpenCV's and torch's worker threads allocate on every frame. On the 3000-frame VO benchmark
at 320x240 with the recording off, the current / peak RSS slope was +1.7 / +4.2 MB per 1000 frames with the
default arenas and +1.3 / +1.2 with this cap. At 160x120 it was +0.7 / +0.7 with the default and +0.1 / +0.6
with the cap (docs/vo.md, "Performance"). Set ``MALLOC_ARENA_MAX`` in the environment to override the cap.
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

