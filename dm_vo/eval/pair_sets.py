"""Evaluation pair sets written as SuperGlue-style pairs files (``dm_vo.eval.pairs`` reads them).

- the TUM RGB-D consecutive-frame set: frames (i, i+g) of a TUM folder, undistorted, with ground-truth relative
  poses (``tum_pairs_file``; the published fr2 calibration by default);
- held-out synthetic RGB-D pairs in the ScanNet layout (``synth_pairs_file``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# TUM fr2 calibration (vision.in.tum.de/data/datasets/rgbd-dataset/file_formats): pinhole + OpenCV k1 k2 p1 p2 k3.
TUM_FR2_K = np.array([[520.9, 0.0, 325.1], [0.0, 521.0, 249.7], [0.0, 0.0, 1.0]])
TUM_FR2_DIST = np.array([0.2312, -0.7849, -0.0033, -0.0001, 0.9172])


def synth_pairs_file(root: Path, max_pairs: int, tmpdir: Path) -> tuple[Path, Path]:
    """Write a SuperGlue-style pairs file for held-out synthetic scenes (names relative to ``root``)."""
    from matcher.train.rgbd_data import RGBDConfig, scan_scenes

    recs = scan_scenes([root], RGBDConfig())
    rng = np.random.default_rng(0)
    idx = rng.permutation(len(recs))[:max_pairs]
    lines = []
    for k in sorted(idx):
        r = recs[k]
        vals = [0, 0, *r.K0.ravel(), *r.K1.ravel(), *r.T_0to1.ravel()]
        lines.append(f"{r.color0.relative_to(root)} {r.color1.relative_to(root)} " + " ".join(f"{v:.9g}" for v in vals))
    p = tmpdir / "synth_pairs.txt"
    p.write_text("\n".join(lines) + "\n")
    return p, root


def tum_pairs_file(root: Path, gaps: list[int], tmpdir: Path, K: np.ndarray = TUM_FR2_K,
                   dist: np.ndarray = TUM_FR2_DIST) -> tuple[Path, Path]:
    """Undistort a TUM RGB-D folder into ``tmpdir`` and write a pairs file of frames (i, i+g) with GT relative poses.

    Each frame takes the ground-truth pose nearest in time (TUM ground truth runs at 100 Hz, so within ~5 ms).
    """
    import cv2

    from dm_vo.errors import DmVoError
    from dm_vo.sources.tum import read_file_list
    from dm_vo.trajectory_io import read_tum
    from dm_vo.geometry.transforms import invert_pose

    ts, paths = read_file_list(root / "rgb.txt")
    gt = read_tum(root / "groundtruth.txt")
    images = tmpdir / "tum_images"
    images.mkdir(parents=True, exist_ok=True)
    poses = []
    for t, p in zip(ts, paths):
        k = int(np.argmin(np.abs(gt.timestamps - t)))
        if abs(gt.timestamps[k] - t) > 0.02:
            raise DmVoError(f"{root / 'groundtruth.txt'}: no ground-truth pose within 20 ms of frame {p.name}")
        poses.append(gt.poses[k])
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise DmVoError(f"{p}: unreadable image")
        cv2.imwrite(str(images / p.name), cv2.undistort(img, K, dist))
    lines = []
    for g in gaps:
        for i in range(len(paths) - g):
            T01 = invert_pose(poses[i + g]) @ poses[i]  # camera-i coordinates → camera-(i+g) coordinates
            vals = [0, 0, *K.ravel(), *K.ravel(), *T01.ravel()]
            lines.append(f"{paths[i].name} {paths[i + g].name} " + " ".join(f"{v:.9g}" for v in vals))
    pf = tmpdir / "tum_pairs.txt"
    pf.write_text("\n".join(lines) + "\n")
    return pf, images
