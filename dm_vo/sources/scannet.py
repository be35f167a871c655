"""A ScanNet export (the SensReader layout) as a frame sequence.

``color/<i>.jpg``, ``depth/<i>.png`` (uint16 mm), ``pose/<i>.txt`` (4x4 camera-to-world; -inf / nan rows mark
an invalid pose -> ``gt_pose`` None), ``intrinsic/intrinsic_color.txt`` and ``intrinsic_depth.txt`` (4x4).
Depth keeps its own resolution (640x480 beside 1296x968 colour): ``Frame.meta["depth_intrinsics"]`` holds the
depth camera (from ``intrinsic_depth.txt``, else the colour intrinsics scaled to the depth size). Frame times
are the ScanNet frame number / fps. ``start``, ``step`` and ``max_frames`` pick the frames.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.sources.config import SourceConfig
from dm_vo.sources.files import FileEntry, FileFrameSource, check_image_files, image_header_size, select_entries
from dm_vo.sources.intrinsics import load_intrinsics_file, resolve_intrinsics_arg

log = logging.getLogger("dm_vo.sources")
COLOR_EXT = (".jpg", ".jpeg", ".png")


def is_scannet_dir(path: Path) -> bool:
    return (path / "color").is_dir() and ((path / "pose").is_dir() or (path / "intrinsic").is_dir())


def _numbered(folder: Path, exts: tuple[str, ...]) -> dict[int, Path]:
    out: dict[int, Path] = {}
    if folder.is_dir():
        for p in folder.iterdir():
            if p.suffix.lower() in exts and p.stem.isdigit():
                out[int(p.stem)] = p
    return out


def read_scannet_pose(path: Path) -> np.ndarray | None:
    """4x4 camera-to-world from a ScanNet pose file; None for ScanNet's invalid (-inf / nan) poses."""
    try:
        vals = np.array(path.read_text().split(), dtype=float)
    except (ValueError, OSError):
        raise DmVoError(f"{path}: not a 4x4 pose matrix (16 numbers); fix or delete the file") from None
    if vals.size != 16:
        raise DmVoError(f"{path}: expected a 4x4 pose matrix (16 numbers), got {vals.size}; fix or delete the file")
    T = vals.reshape(4, 4)
    if not np.all(np.isfinite(T)):
        return None
    return T


def ScanNetSource(root: str | Path, cfg: SourceConfig | None = None) -> FileFrameSource:
    """Frames from a ScanNet export directory (see the module docstring)."""
    cfg = cfg or SourceConfig()
    root = Path(root)
    colors = _numbered(root / "color", COLOR_EXT)
    if not colors:
        raise DmVoError(f"{root}: no colour images color/<i>.jpg; is this a ScanNet export?")
    idx = sorted(colors)
    use_depth = cfg.use_depth and (root / "depth").is_dir()
    depths = _numbered(root / "depth", (".png",)) if use_depth else {}
    if use_depth:
        missing = [i for i in idx if i not in depths]
        if missing:
            raise DmVoError(
                f"{root}: depth/colour count mismatch: color/ has {len(idx)} images, depth/ has {len(depths)} "
                f"(no depth/{missing[0]}.png); re-export the sequence or set use_depth=false to run without depth"
            )
    entries = []
    for i in idx:
        pose_file = root / "pose" / f"{i}.txt"
        gt = read_scannet_pose(pose_file) if pose_file.is_file() else None
        entries.append(FileEntry(colors[i], i / float(cfg.fps), i, depths.get(i), gt))
    entries = select_entries(entries, cfg)
    keep, _ = check_image_files([e.image for e in entries], cfg.on_bad_frame, str(root / "color"))
    entries = [entries[k] for k in keep]
    if not entries:
        raise DmVoError(f"{root}: none of the selected colour images is readable; check the files")
    camera = resolve_intrinsics_arg(cfg.intrinsics)
    if camera is None:
        f = root / "intrinsic" / "intrinsic_color.txt"
        if not f.is_file():
            raise DmVoError(f"{root}: missing intrinsic/intrinsic_color.txt; pass --intrinsics fx,fy,cx,cy")
        camera = load_intrinsics_file(f)
    depth_camera = None
    if use_depth and (root / "intrinsic" / "intrinsic_depth.txt").is_file():
        depth_camera = load_intrinsics_file(root / "intrinsic" / "intrinsic_depth.txt")
        size = image_header_size(entries[0].depth)
        if size is not None:
            depth_camera.for_image(*size, what=str(root / "intrinsic" / "intrinsic_depth.txt"))  # fail early
    n_gt = sum(e.gt_pose is not None for e in entries)
    if 0 < n_gt < len(entries):
        log.info("%s: %d of %d frames have no valid pose (ScanNet -inf / missing)", root, len(entries) - n_gt, len(entries))
    return FileFrameSource(root, entries, camera, cfg, depth_camera=depth_camera, has_depth=use_depth, has_gt=n_gt > 0)
