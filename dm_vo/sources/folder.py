"""An image folder as a frame sequence.

Images: *.png / *.jpg / *.jpeg / *.bmp / *.tif(f) directly in the folder, in natural name order.
Intrinsics: ``--intrinsics`` (numbers or a file), else ``intrinsics.txt`` in the folder (see ``intrinsics.py``).
Timestamps, first that applies: ``timestamps.txt`` (one time per image in name order, or "time name" lines),
file names that are numbers (TUM style ``1341847980.722988.png``), else index / fps (30 by default).
Ground truth: ``groundtruth.tum`` (TUM trajectory) read at each frame time within ``gt_tolerance_s``
(``gt_interpolation``: nearest, or interpolated).
Depth: ``depth/<same stem>.png`` (uint16 mm) when present, paired by name.

The synthetic writer's layout (docs/formats.md) also works: ``OUT/images/*`` with ``OUT/depth/``,
``OUT/intrinsics.txt``, ``OUT/timestamps.txt`` and ``OUT/groundtruth.tum``; open either ``OUT`` or
``OUT/images`` (side files are then looked up beside the images first, then one level up).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.sources.config import SourceConfig
from dm_vo.sources.files import (
    FileEntry,
    FileFrameSource,
    check_image_files,
    list_images,
    monotonic_keep,
    parse_time,
    poses_at,
    select_entries,
)
from dm_vo.sources.intrinsics import INTRINSICS_FILE_NAMES, CameraSpec, load_intrinsics_file, resolve_intrinsics_arg
from dm_vo.text_files import read_text_lines

_NUMBER = re.compile(r"[0-9]+(\.[0-9]+)?")


IMAGE_DIR_NAMES = ("images", "image", "rgb", "color", "colour")


def find_intrinsics(folder: Path, cfg: SourceConfig, what: str, side_dirs: list[Path] | None = None) -> CameraSpec:
    """``--intrinsics`` if given, else an intrinsics file in ``folder`` (or ``side_dirs``); DmVoError if neither."""
    spec = resolve_intrinsics_arg(cfg.intrinsics)
    if spec is not None:
        return spec
    for d in side_dirs or [folder]:
        for name in INTRINSICS_FILE_NAMES:
            if (d / name).is_file():
                return load_intrinsics_file(d / name)
    from dm_vo.sources.scannet import is_scannet_dir
    from dm_vo.sources.tum import is_tum_dir

    parent = folder.parent
    for layout, test in (("TUM RGB-D sequence", is_tum_dir), ("ScanNet export", is_scannet_dir)):
        if test(parent):  # the images of a sequence whose folder has the camera (and depth, ground truth)
            raise DmVoError(f"{folder}: the images of the {layout} {parent}; give {parent} itself (it has the "
                            "camera, depth and ground truth)")
    raise DmVoError(
        f"{folder}: no camera intrinsics for this {what}; pass --intrinsics fx,fy,cx,cy[,k1,k2,p1,p2,k3] "
        "or write 'fx fy cx cy' into intrinsics.txt beside the images"
    )


def _read_timestamps(path: Path, images: list[Path]) -> np.ndarray:
    by_name: dict[str, float] = {}
    plain: list[float] = []
    for lineno, line in enumerate(read_text_lines(path, "timestamps.txt (one time per image)"), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if not parts:  # only separators
            continue
        t = parse_time(parts[0], f"{path}:{lineno}")
        if len(parts) >= 2:
            by_name[Path(parts[1]).name] = t
        else:
            plain.append(t)
    if by_name:
        missing = [p.name for p in images if p.name not in by_name]
        if missing:
            raise DmVoError(f"{path}: no timestamp for {missing[0]} ({len(missing)} image(s) missing); list every image")
        return np.array([by_name[p.name] for p in images])
    if len(plain) != len(images):
        raise DmVoError(f"{path}: {len(plain)} timestamps for {len(images)} images; write one timestamp per image")
    return np.array(plain)


def _side_file(dirs: list[Path], name: str) -> Path | None:
    return next((d / name for d in dirs if (d / name).is_file()), None)


def folder_timestamps(side_dirs: list[Path], images: list[Path], fps: float) -> tuple[np.ndarray, str]:
    """Timestamps for the (sorted) images and where they came from."""
    ts_file = _side_file(side_dirs, "timestamps.txt")
    if ts_file is not None:
        return _read_timestamps(ts_file, images), "timestamps.txt"
    stems = [p.name[: -len(p.suffix)] for p in images]
    if stems and all(_NUMBER.fullmatch(s) and "." in s for s in stems):
        return np.array([float(s) for s in stems]), "file names"
    return np.arange(len(images), dtype=float) / float(fps), f"index / {fps:g} fps"


def ImageFolderSource(folder: str | Path, cfg: SourceConfig | None = None) -> FileFrameSource:
    """Frames from the images in ``folder`` (see the module docstring)."""
    cfg = cfg or SourceConfig()
    folder = Path(folder)
    if not folder.is_dir():
        raise DmVoError(f"{folder}: no such folder; check the path")
    img_dir, side_dirs = folder, [folder]
    images = list_images(folder)
    if not images and (folder / "images").is_dir():
        img_dir = folder / "images"
        images = list_images(img_dir)
    elif folder.name.lower() in IMAGE_DIR_NAMES:
        side_dirs = [folder, folder.parent]
    if not images:
        raise DmVoError(f"{folder}: no images (png, jpg, jpeg, bmp, tif) in the folder; point at the folder with the images")
    ts, _ = folder_timestamps(side_dirs, images, cfg.fps)
    entries = [FileEntry(p, float(t), i) for i, (p, t) in enumerate(zip(images, ts))]
    entries = select_entries(entries, cfg)
    keep, _ = check_image_files([e.image for e in entries], cfg.on_bad_frame, str(folder))
    entries = [entries[i] for i in keep]
    if not entries:
        raise DmVoError(f"{folder}: none of the images is readable; check the files")
    mask = monotonic_keep(np.array([e.timestamp for e in entries]), [e.image.name for e in entries],
                          cfg.on_nonmonotonic, str(folder))
    entries = [e for e, k in zip(entries, mask) if k]
    camera = find_intrinsics(folder, cfg, "image folder", side_dirs)
    has_depth = False
    depth_dir = next((d / "depth" for d in side_dirs if (d / "depth").is_dir() and d / "depth" != img_dir), None)
    if cfg.use_depth and depth_dir is not None:
        for e in entries:
            e.depth = depth_dir / (e.image.stem + ".png")
            if not e.depth.is_file():
                raise DmVoError(
                    f"{folder}: depth/colour count mismatch: no {depth_dir.name}/{e.depth.name} for {e.image.name}; "
                    "add the missing depth images or set use_depth=false to run without depth"
                )
        has_depth = True
    has_gt = False
    gt_file = _side_file(side_dirs, "groundtruth.tum")
    if gt_file is not None:
        from dm_vo.trajectory_io import read_tum

        gt = read_tum(gt_file)
        times = np.array([e.timestamp for e in entries])
        for e, pose in zip(entries, poses_at(times, gt.timestamps, gt.poses, cfg.gt_tolerance_s, cfg.gt_interpolation)):
            e.gt_pose = pose
        has_gt = any(e.gt_pose is not None for e in entries)
    return FileFrameSource(folder, entries, camera, cfg, has_depth=has_depth, has_gt=has_gt)
