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
    def timed(self, part: str, inside: str | None = None) -> Iterator[None]:
        """Add the block's wall time to ``part``; ``inside``: the part whose own timed block this one runs in, which
        gives the time up, so that no second is counted twice."""
        t = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t
            self[part] = self.get(part, 0.0) + dt
            if inside is not None:
                self[inside] = self.get(inside, 0.0) - dt
