"""Frame sources: one interface (``FrameSource`` streaming ``Frame``) over MCAP logs, ROS 1 bags, video files,
image folders, ScanNet exports, TUM RGB-D and 7-Scenes sequences. ``open_source`` picks the format from the path.

Detection order: a file is an MCAP or a ROS 1 bag by its magic bytes (any extension), else a video by its
extension (``dm_vo.sources.video.VIDEO_EXTENSIONS``); a directory is a
rosbag2 / MCAP directory if it holds exactly one ``*.mcap``, ScanNet if it has ``color/`` beside ``pose/`` or
``intrinsic/``, TUM RGB-D if it has ``rgb.txt``, 7-Scenes if it holds ``frame-*.color.*`` files (a sequence) or
``seq-*`` folders of them (a scene: one sequence is run at a time), and otherwise an image folder.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

from dm_vo.errors import DmVoError
from dm_vo.sources.base import FrameSource
from dm_vo.sources.config import SourceConfig
from dm_vo.types import Intrinsics

__all__ = ["FrameSource", "SourceConfig", "open_source", "detect_format"]


def detect_format(path: str | Path) -> str:
    """"mcap", "bag", "video", "scannet", "tum", "7scenes" or "folder" for ``path``; DmVoError if it is none of
    them."""
    from dm_vo.sources.mcap_source import MCAP_MAGIC
    from dm_vo.sources.scannet import is_scannet_dir
    from dm_vo.sources.sevenscenes import is_sevenscenes
    from dm_vo.sources.tum import is_tum_dir

    p = Path(os.path.expanduser(path))  # Path.expanduser raises for '~nosuchuser'
    if not p.exists():
        raise DmVoError(f"{p}: no such file or directory; check the path")
    if p.is_file():
        try:
            with open(p, "rb") as f:
                head = f.read(16)
        except OSError as e:
            raise DmVoError(f"{p}: cannot read ({e.strerror}); check permissions") from None
        if head.startswith(MCAP_MAGIC):
            return "mcap"
        if head.startswith(b"#ROSBAG V"):
            return "bag"
        if p.suffix.lower() in (".mcap", ".bag"):
            raise DmVoError(f"{p}: not a valid {p.suffix[1:].upper()} file (bad magic bytes); the file is damaged or empty")
        if p.suffix.lower() == ".db3":
            raise DmVoError(f"{p}: ROS 2 SQLite bags are not supported; convert with 'ros2 bag convert' to MCAP")
        from dm_vo.sources.video import VIDEO_EXTENSIONS, is_video_file

        if is_video_file(p):
            return "video"
        raise DmVoError(f"{p}: unsupported input file; give an .mcap, a .bag, a video ({', '.join(VIDEO_EXTENSIONS)}) "
                        "or a directory of images")
    mcaps = sorted(p.glob("*.mcap"))
    if len(mcaps) == 1:
        return "mcap"
    if len(mcaps) > 1:
        raise DmVoError(f"{p}: holds {len(mcaps)} MCAP files; give one of them ({mcaps[0].name}, ...)")
    if is_scannet_dir(p):
        return "scannet"
    if is_tum_dir(p):
        return "tum"
    if is_sevenscenes(p):
        return "7scenes"
    return "folder"


def open_source(
    path: str | Path,
    *,
    topic: str | None = None,
    depth_topic: str | None = None,
    intrinsics: str | Intrinsics | None = None,
    config: SourceConfig | Mapping[str, Any] | None = None,
    **options: Any,
) -> FrameSource:
    """Open ``path`` as a frame source, auto-detecting its format.

    ``topic`` / ``depth_topic`` choose log topics, ``intrinsics`` ("fx,fy,cx,cy[,k1..]" or a file) overrides
    calibration; ``config`` (a SourceConfig or a mapping, e.g. the ``sources:`` section of a YAML config) and
    further keyword ``options`` (any SourceConfig field) set the rest. Raises DmVoError on bad input.
    """
    base = config if isinstance(config, SourceConfig) else SourceConfig().merged(config)
    cfg = base.merged({"topic": topic, "depth_topic": depth_topic, "intrinsics": intrinsics, **options})
    kind = detect_format(path)
    p = Path(os.path.expanduser(path))  # Path.expanduser raises for '~nosuchuser'
    if kind == "mcap":
        from dm_vo.sources.mcap_source import McapSource

        return McapSource(p if p.is_file() else next(p.glob("*.mcap")), cfg)
    if kind == "bag":
        from dm_vo.sources.ros1_bag import Ros1BagSource

        return Ros1BagSource(p, cfg)
    if kind == "video":
        from dm_vo.sources.video import VideoSource

        return VideoSource(p, cfg)
    if kind == "scannet":
        from dm_vo.sources.scannet import ScanNetSource

        return ScanNetSource(p, cfg)
    if kind == "tum":
        from dm_vo.sources.tum import TumRgbdSource

        return TumRgbdSource(p, cfg)
    if kind == "7scenes":
        from dm_vo.sources.sevenscenes import SevenScenesSource

        seqs = sorted(s.name for s in p.glob("seq-*") if s.is_dir())
        if len(seqs) > 1 and not any(p.glob("frame-*.color.*")):
            raise DmVoError(f"{p}: a 7-Scenes scene with {len(seqs)} sequences ({', '.join(seqs[:3])}, ...); give one "
                            f"sequence folder, e.g. {p / seqs[0]}")
        return SevenScenesSource(p, cfg=cfg)
    from dm_vo.sources.folder import ImageFolderSource

    return ImageFolderSource(p, cfg)
