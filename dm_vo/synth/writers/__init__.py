"""Writers for synthetic (or any) ``Frame`` sequences, one module per format; see ``docs/formats.md``.

``write_sequence(frames, out, fmt)`` writes atomically: a directory (or an ``.mcap`` file) appears complete or
not at all.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Iterable

from dm_vo.atomic import atomic_dir, atomic_path
from dm_vo.errors import DmVoError
from dm_vo.synth.writers.base import SequenceWriter
from dm_vo.synth.writers.folder import FolderWriter
from dm_vo.synth.writers.mcap_foxglove import FoxgloveMcapWriter
from dm_vo.synth.writers.mcap_ros2 import Ros2McapWriter
from dm_vo.synth.writers.scannet import ScanNetWriter
from dm_vo.synth.writers.tum import TumWriter
from dm_vo.types import Frame

WRITERS: dict[str, type[SequenceWriter]] = {
    "scannet": ScanNetWriter,
    "folder": FolderWriter,
    "tum": TumWriter,
    "mcap-foxglove": FoxgloveMcapWriter,
    "mcap-ros2": Ros2McapWriter,
}
FORMATS = tuple(WRITERS)


def write_sequence(frames: Iterable[Frame], out: str | os.PathLike, fmt: str, *, depth: bool = True,
                   jpeg_quality: int = 90, overwrite: bool = False,
                   on_frame: Callable[[Frame], None] | None = None, command: str = "synth") -> Path:
    """Write ``frames`` to ``out`` in format ``fmt``; returns the path written. ``on_frame`` sees each frame
    after it is written (progress bars); ``command`` is the dm-vo command the result is marked as written by."""
    if fmt not in WRITERS:
        raise DmVoError(f"{fmt!r}: unknown format; choose one of {', '.join(FORMATS)}")
    if not 1 <= int(jpeg_quality) <= 100:
        raise DmVoError(f"--jpeg-quality {jpeg_quality}: must be between 1 and 100")
    out = Path(out)
    cls = WRITERS[fmt]
    if out.exists() and not overwrite:
        raise DmVoError(f"{out}: already exists; choose another output or pass --force to replace it")
    if cls.single_file and out.is_dir():
        raise DmVoError(f"{out}: is a directory; {fmt} writes one .mcap file, give a file name")
    ctx = atomic_path(out) if cls.single_file else atomic_dir(out, overwrite=True, command=command)
    with ctx as tmp:
        w = cls(Path(tmp), depth=depth, jpeg_quality=int(jpeg_quality))
        try:
            n = 0
            for f in frames:
                w.write(f)
                n += 1
                if on_frame is not None:
                    on_frame(f)
            if n == 0:
                raise DmVoError(f"{out}: no frames to write")
        finally:
            w.close()
        _public_permissions(Path(tmp))
    return out


def _public_permissions(path: Path) -> None:
    """Temporary files and directories are private (0600 / 0700); give the result the usual umask permissions."""
    umask = os.umask(0)
    os.umask(umask)
    if path.is_file():
        path.chmod(0o666 & ~umask)
        return
    path.chmod(0o777 & ~umask)
    for p in path.rglob("*"):
        p.chmod((0o777 if p.is_dir() else 0o666) & ~umask)


__all__ = ["FORMATS", "WRITERS", "SequenceWriter", "write_sequence"]
