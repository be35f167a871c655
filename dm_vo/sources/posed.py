"""Sequences with known poses, for building relocalization maps (``dm-vo map``): a 7-Scenes scene folder with some
or all of its sequences (``open_source`` reads one sequence at a time), or anything ``open_source`` reads."""

from __future__ import annotations

import os
from pathlib import Path

from dm_vo.errors import DmVoError
from dm_vo.sources.base import FrameSource


def open_posed_source(path: str | os.PathLike, sequences: list[int] | None = None,
                      intrinsics: str | None = None) -> FrameSource:
    """A frame source for ``path``: a 7-Scenes sequence or scene folder (``sequences``: which of its sequences),
    else ``dm_vo.sources.open_source`` (``intrinsics`` overriding the source's calibration)."""
    from dm_vo.sources import open_source
    from dm_vo.sources.config import SourceConfig
    from dm_vo.sources.sevenscenes import SevenScenesSource, is_sevenscenes

    if not Path(path).exists():
        raise DmVoError(f"{path}: no such file or folder; check the path")
    if is_sevenscenes(path):
        return SevenScenesSource(path, sequences, SourceConfig(intrinsics=intrinsics))
    return open_source(path, intrinsics=intrinsics) if intrinsics else open_source(path)
