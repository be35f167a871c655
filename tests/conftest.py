"""Shared test fixtures. Tests run on the CPU with one thread so the suite is fast and repeatable."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path | None:
    """``$DMVO_DATA`` or ``../shared/data`` beside the checkout, if present (real data for opt-in tests)."""
    env = os.environ.get("DMVO_DATA")
    cand = Path(env) if env else REPO.parent / "shared" / "data"
    return cand if cand.is_dir() else None


@pytest.fixture
def shared_data() -> Path:
    d = shared_data_dir()
    if d is None:
        pytest.skip("real data not present (set DMVO_DATA or place ../shared/data)")
    return d
