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


@pytest.fixture(autouse=True)
def _auto_matcher_stays_sift(monkeypatch):
    """``matcher: auto`` (VO's default) resolves to SIFT in every test, whatever the CPU: tests that ran SIFT must not
    start running DeepMatcher at 640 px once its weights are validated for VO. tests/test_matchers_auto.py checks
    the real choice with the hardware detection monkeypatched."""
    import dm_vo.matchers.auto as auto

    monkeypatch.setattr(auto, "VO_VALIDATED_WEIGHTS", frozenset())
