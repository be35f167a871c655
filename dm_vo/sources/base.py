"""The frame-source interface: every input format streams ``Frame`` objects one at a time."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Iterator

from dm_vo.types import Frame


class FrameSource(ABC):
    """A stream of frames. Implementations never load a whole log into memory.

    ``__iter__`` may be called more than once (each call restarts the stream). ``__len__`` gives the
    number of frames when known cheaply (used for progress bars), else ``None`` via ``length_hint``.
    Problems with the input raise ``dm_vo.errors.DmVoError`` with a one-line message.
    """

    path: str = ""

    @abstractmethod
    def __iter__(self) -> Iterator[Frame]: ...

    def length_hint(self) -> int | None:
        return None

    @property
    def has_depth(self) -> bool:
        return False

    @property
    def has_ground_truth(self) -> bool:
        return False
