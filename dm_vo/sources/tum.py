"""A TUM RGB-D sequence directory as a frame sequence.

``rgb.txt`` / ``depth.txt`` ("time path" lines), ``groundtruth.txt`` (TUM trajectory). Depth (PNG, raw / 5000 =
metres) and ground truth are associated with each colour frame by nearest timestamp within 0.02 s
(``depth_tolerance_s`` / ``gt_tolerance_s``; ``gt_interpolation: linear`` slerps the ground truth to the frame
time instead); colour frames without a partner get ``None``, so differing
rgb / depth counts are normal here. Intrinsics: ``--intrinsics``, else ``intrinsics.txt`` in the directory,
else the published fr1 / fr2 / fr3 calibration when the path names the camera (``freiburg2``, ``fr2``, ...) or
the official ``rgb.txt`` header does (``# file: 'rgbd_dataset_freiburg1_rpy.bag'``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.sources.config import SourceConfig
from dm_vo.sources.files import (
    FileEntry,
    FileFrameSource,
    associate,
    check_image_files,
    monotonic_keep,
    parse_time,
    poses_at,
    select_entries,
)
from dm_vo.sources.intrinsics import (
    INTRINSICS_FILE_NAMES,
    load_intrinsics_file,
    resolve_intrinsics_arg,
    tum_camera_for_path,
    tum_camera_named_in,
)
from dm_vo.text_files import read_text_lines
from dm_vo.trajectory_io import read_tum

log = logging.getLogger("dm_vo.sources")
TUM_DEPTH_FACTOR = 5000.0


def is_tum_dir(path: Path) -> bool:
    return (path / "rgb.txt").is_file()


def _recorded_bag_name(rgb_txt: Path) -> str:
    """The bag named by the ``# file: '...'`` line of an official TUM list header ("" if none)."""
    for line in read_text_lines(rgb_txt, "TUM rgb.txt")[:5]:
        if line.startswith("#") and "file:" in line:
            return line.split("file:", 1)[1]
    return ""


def read_file_list(path: Path) -> tuple[np.ndarray, list[Path]]:
    """A TUM "time path" list -> (times, absolute paths) in file order; every listed file must exist."""
    ts, files = [], []
    for lineno, line in enumerate(read_text_lines(path, "TUM rgb.txt / depth.txt"), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 2:
            raise DmVoError(f"{path}:{lineno}: expected 'timestamp filename'; is this a TUM rgb.txt / depth.txt?")
        ts.append(parse_time(parts[0], f"{path}:{lineno}"))
        f = path.parent / parts[1]
        if not f.is_file():
            raise DmVoError(f"{path}:{lineno}: listed file {parts[1]!r} does not exist; fix the list or restore the file")
        files.append(f)
    return np.array(ts, dtype=float), files


def TumRgbdSource(root: str | Path, cfg: SourceConfig | None = None) -> FileFrameSource:
    """Frames from a TUM RGB-D directory (see the module docstring)."""
    cfg = cfg or SourceConfig()
    root = Path(root)
    t_rgb, rgb = read_file_list(root / "rgb.txt")
    if not rgb:
        raise DmVoError(f"{root / 'rgb.txt'}: lists no images; is the sequence complete?")
    names = [p.name for p in rgb]
    keep = monotonic_keep(t_rgb, names, cfg.on_nonmonotonic, str(root / "rgb.txt"))
    entries = [FileEntry(p, float(t), i) for i, (p, t, k) in enumerate(zip(rgb, t_rgb, keep)) if k]
    entries = select_entries(entries, cfg)
    ok, _ = check_image_files([e.image for e in entries], cfg.on_bad_frame, str(root))
    entries = [entries[i] for i in ok]
    if not entries:
        raise DmVoError(f"{root}: none of the selected images is readable; check the files")
    times = np.array([e.timestamp for e in entries])
    has_depth = False
    if cfg.use_depth and (root / "depth.txt").is_file():
        t_d, dfiles = read_file_list(root / "depth.txt")
        idx = associate(times, t_d, cfg.depth_tolerance_s)
        for e, j in zip(entries, idx):
            e.depth = dfiles[j] if j >= 0 else None
        has_depth = bool(np.any(idx >= 0))
        n_missing = int(np.sum(idx < 0))
        if n_missing:
            log.warning("%s: %d of %d colour frames have no depth within %.3f s (rgb.txt lists %d, depth.txt %d); "
                        "they get no depth", root, n_missing, len(entries), cfg.depth_tolerance_s, len(rgb), len(dfiles))
    has_gt = False
    if (root / "groundtruth.txt").is_file():
        gt = read_tum(root / "groundtruth.txt")
        for e, pose in zip(entries, poses_at(times, gt.timestamps, gt.poses, cfg.gt_tolerance_s, cfg.gt_interpolation)):
            e.gt_pose = pose
        has_gt = any(e.gt_pose is not None for e in entries)
    camera = resolve_intrinsics_arg(cfg.intrinsics)
    if camera is None:
        for name in INTRINSICS_FILE_NAMES:
            if (root / name).is_file():
                camera = load_intrinsics_file(root / name)
                break
    if camera is None:
        camera = tum_camera_for_path(root) or tum_camera_named_in(_recorded_bag_name(root / "rgb.txt"))
        if camera is None:
            raise DmVoError(
                f"{root}: no intrinsics, and neither the path nor rgb.txt's header names a TUM camera (freiburg1/2/3, "
                "fr1/2/3); pass --intrinsics fx,fy,cx,cy[,k1,k2,p1,p2,k3]"
            )
        log.info("%s: using the %s", root, camera.origin)
    src = FileFrameSource(root, entries, camera, cfg, has_depth=has_depth, has_gt=has_gt)
    src.depth_scale = 1.0 / TUM_DEPTH_FACTOR
    return src
