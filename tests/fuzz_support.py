"""Shared pieces of the property-based reader fuzz tests (``tests/test_fuzz_*.py``, marked ``slow``).

The property every reader must keep: an input either parses to something valid or raises the project's
one-line error (``DmVoError``, or ``MatcherError`` in ``matcher/``); any other exception, a multi-line message
or a read that does not finish within ``HANG_S`` seconds is a bug. ``DMVO_FUZZ_SCALE`` (default 1) multiplies
the examples each test runs, e.g. ``DMVO_FUZZ_SCALE=10`` for a long hunt.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import tempfile
from datetime import timedelta
from typing import Any, Callable, Iterator

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

from dm_vo.errors import DmVoError
from matcher.errors import MatcherError

HANG_S = 20.0  # a single read taking longer than this counts as a hang
# hypothesis' caches go to the temp dir, not into the checkout (no example database is kept at all)
set_hypothesis_home_dir(os.path.join(tempfile.gettempdir(), "dm-vo-hypothesis"))
USER_ERRORS = (DmVoError, MatcherError)


def fuzz_settings(max_examples: int) -> settings:
    """Hypothesis settings for one reader property: bounded examples and time, no example database in the repo."""
    scale = float(os.environ.get("DMVO_FUZZ_SCALE", "1") or 1)
    return settings(
        max_examples=max(1, int(max_examples * scale)),
        deadline=timedelta(seconds=HANG_S),
        database=None,
        derandomize=False,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                               HealthCheck.data_too_large, HealthCheck.large_base_example],
    )


class Hang(BaseException):
    """A reader ran past HANG_S seconds on one input (a BaseException, so a reader's ``except Exception`` cannot
    swallow it; ``outcome`` turns it into an assertion failure for hypothesis to shrink)."""


@contextlib.contextmanager
def time_limit(seconds: float = HANG_S) -> Iterator[None]:
    """Fail with ``Hang`` when the block runs longer than ``seconds`` (SIGALRM; main thread only)."""

    def on_alarm(signum, frame):  # noqa: ARG001 - signal handler signature
        raise Hang(f"reader did not finish within {seconds:g} s (hang)")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def outcome(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, str | None]:
    """``(value, None)`` when ``fn`` succeeds, ``(None, message)`` when it raises a user error with a proper
    one-line message; any other exception propagates, so hypothesis reports (and shrinks) it."""
    try:
        with time_limit():
            return fn(*args, **kwargs), None
    except USER_ERRORS as e:
        msg = str(e)
        assert msg and "\n" not in msg and "Traceback" not in msg, f"not a one-line error message: {msg!r}"
        return None, msg
    except Hang as e:
        raise AssertionError(str(e)) from None


@pytest.fixture(autouse=True, scope="module")
def quiet_sources():
    """Thousands of expected reader warnings; the sources' stats keep them for the assertions."""
    logger = logging.getLogger("dm_vo.sources")
    level = logger.level
    logger.setLevel(logging.ERROR)
    yield
    logger.setLevel(level)


def flip_bytes(data: bytes, draw: st.DataObject) -> bytes:
    """``data`` with 1-8 bytes XOR-ed by non-zero values at positions hypothesis draws."""
    buf = bytearray(data)
    flips = draw.draw(st.lists(st.tuples(st.integers(0, len(buf) - 1), st.integers(1, 255)), min_size=1, max_size=8))
    for pos, x in flips:
        buf[pos] ^= x
    return bytes(buf)


def check_log_frames(frames, shape: tuple[int, int], expected: Callable[[float], Any] | None = None) -> None:
    """Frames a log reader gave are well formed: uint8 images of ``shape`` (H, W), increasing timestamps, a
    positive focal; with ``expected`` (timestamp -> image written at it) the images equal what was written."""
    import numpy as np

    last = -np.inf
    for f in frames:
        assert f.image.dtype == np.uint8 and f.image.shape[:2] == shape
        assert f.timestamp > last and f.intrinsics.fx > 0
        last = f.timestamp
        if expected is not None:
            np.testing.assert_array_equal(f.image, expected(f.timestamp))


class IntactFiles(dict):
    """variant -> bytes of an intact file; a short repr keeps hypothesis' failure reports readable."""

    def __init__(self, kind: str, files: dict):
        super().__init__(files)
        self.kind = kind

    def __repr__(self) -> str:
        return f"<{len(self)} intact {self.kind}>"
