"""dm_vo.eval.pair_sets: the TUM consecutive-frame pair set (undistorted images, GT relative poses)."""

from pathlib import Path

import cv2
import numpy as np

from dm_vo.eval.pair_sets import tum_pairs_file
from dm_vo.eval.pairs import read_pairs_file
from dm_vo.geometry.transforms import invert_pose, make_pose, rot_to_quat


def _write_tum(root: Path, poses: list[np.ndarray]) -> None:
    (root / "rgb").mkdir(parents=True)
    rgb, gt = ["# timestamp filename"], ["# timestamp tx ty tz qx qy qz qw"]
    for k, T in enumerate(poses):
        t = 100.0 + 0.1 * k
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), np.full((48, 64), 40 * k + 10, np.uint8))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        q = rot_to_quat(T[:3, :3])
        gt.append(f"{t + 0.003:.4f} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q)))
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")


def test_tum_pairs_have_gt_relative_poses(tmp_path: Path) -> None:
    a = np.deg2rad(10.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    poses = [make_pose(np.eye(3), np.zeros(3)), make_pose(R, np.array([0.1, 0.0, 0.0])),
             make_pose(R @ R, np.array([0.2, 0.05, 0.0]))]
    _write_tum(tmp_path / "tum", poses)
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    pf, images = tum_pairs_file(tmp_path / "tum", [1, 2], tmp_path / "out", K=K, dist=np.zeros(5))
    specs = read_pairs_file(pf)
    assert len(specs) == 3  # gaps 1 (two pairs) and 2 (one pair)
    assert all((images / s.name0).is_file() and (images / s.name1).is_file() for s in specs)
    last = specs[-1]
    assert np.allclose(last.T_0to1, invert_pose(poses[2]) @ poses[0], atol=1e-6)
    assert np.allclose(last.K0, K)
