"""``Timings``: seconds spent per part of the VO loop, accumulated by ``with timings.timed("geometry"):``."""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Iterable, Iterator


class Timings(dict):
    """A ``{part: seconds}`` dict (``matcher``, ``geometry``, ``graph``...) whose ``timed(part)`` context adds
    the wall time of its block to ``part``; shared by the tracking modules so one dict holds the whole loop."""

    def __init__(self, parts: Iterable[str] = ()):
        super().__init__({p: 0.0 for p in parts})

    @contextmanager
    def timed(self, part: str) -> Iterator[None]:
        t = time.perf_counter()
        try:
            yield
        finally:
            self[part] = self.get(part, 0.0) + time.perf_counter() - t
