"""dm_vo.teacher_pairs: candidate pairs of a photos root, F verification and densification of one pair, and a
built directory that matcher.train.realmv_data reads back (a scripted teacher stands in for XFeat/LighterGlue)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.teacher_pairs.build import build
from dm_vo.teacher_pairs.candidates import candidate_pairs, load_resized
from dm_vo.teacher_pairs.review import report
from dm_vo.teacher_pairs.teacher import (
    SOURCE_LG, SOURCE_MNN, SOURCE_SIFT, BuildConfig, _dedup, process_pair, sampson_px, verify_f,
)
from matcher.train.realmv_data import read_teacher_index

# A camera pair with a real baseline: F from K, R, t (x1^T F x0 = 0).
K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
_A = np.deg2rad(4.0)
R = np.array([[np.cos(_A), 0, np.sin(_A)], [0, 1, 0], [-np.sin(_A), 0, np.cos(_A)]])
T = np.array([0.4, 0.05, 0.02])


def _correspondences(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(3, 6, n)]
    x0 = (K @ X.T).T
    x1 = (K @ ((R @ X.T).T + T).T).T
    return x0[:, :2] / x0[:, 2:], x1[:, :2] / x1[:, 2:]


def _true_F() -> np.ndarray:
    tx = np.array([[0, -T[2], T[1]], [T[2], 0, -T[0]], [-T[1], T[0], 0]])
    Ki = np.linalg.inv(K)
    return Ki.T @ tx @ R @ Ki


class ScriptedTeacher:
    """The ``Teacher`` interface with known matches: ``mnn`` and SIFT on the true geometry, LighterGlue too, plus
    ``n_bad`` gross outliers in each."""

    def __init__(self, n_mnn: int = 300, n_lg: int = 200, n_sift: int = 150, n_bad: int = 20) -> None:
        self.n_mnn, self.n_lg, self.n_sift, self.n_bad = n_mnn, n_lg, n_sift, n_bad

    def features(self, key: str, img: np.ndarray):
        return key

    def _set(self, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        p0, p1 = _correspondences(n, seed)
        rng = np.random.default_rng(seed + 100)
        b0, b1 = rng.uniform(0, 320, (self.n_bad, 2)), rng.uniform(0, 240, (self.n_bad, 2))
        return np.r_[p0, b0], np.r_[p1, b1]

    def mnn(self, f0, f1):
        return self._set(self.n_mnn, 1)

    def lighterglue(self, f0, f1):
        return self._set(self.n_lg, 2)

    def sift_matches(self, k0, img0, k1, img1):
        return self._set(self.n_sift, 3)


def _photos(root: Path) -> Path:
    for d in ("mv_x/images", "stereo_y/image_0", "stereo_y/image_1", "tum_z", "mv_demo_pairs"):
        (root / d).mkdir(parents=True)
    img = np.random.default_rng(0).integers(0, 255, (240, 320), np.uint8)
    for rel in ("mv_x/images/a.png", "mv_x/images/b.jpg", "mv_x/images/c.png", "stereo_y/image_0/s.png",
                "stereo_y/image_1/s.png", "stereo_y/image_0/lonely.png", "tum_z/t0.png", "tum_z/t1.png",
                "mv_demo_pairs/castle_A.png", "mv_demo_pairs/castle_B.png", "mv_demo_pairs/tower1.png"):
        cv2.imwrite(str(root / rel), img)
    (root / "mv_x/images/notes.txt").write_text("not an image")
    return root


def test_candidates_pair_within_sets_and_never_read_evaluation_sets(tmp_path: Path) -> None:
    cands = candidate_pairs(_photos(tmp_path))
    assert ("mv_x", "mv_x/images/a.png", "mv_x/images/b.jpg") in cands
    assert sum(c[0] == "mv_x" for c in cands) == 3  # 3 choose 2
    assert ("stereo_y", "stereo_y/image_0/s.png", "stereo_y/image_1/s.png") in cands
    assert ("mv_demo_pairs/castle", "mv_demo_pairs/castle_A.png", "mv_demo_pairs/castle_B.png") in cands
    assert not any("tum_z" in c[1] or "lonely" in c[1] or "tower" in c[1] for c in cands)
    assert len(cands) == 5


def test_load_resized_never_upscales_and_refuses_undecodable(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "big.png"), np.zeros((480, 1280), np.uint8))
    assert load_resized(tmp_path / "big.png", 640).shape == (240, 640)
    assert load_resized(tmp_path / "big.png", 2000).shape == (480, 1280)
    (tmp_path / "bad.png").write_bytes(b"nope")
    with pytest.raises(DmVoError, match="bad.png: cannot decode"):
        load_resized(tmp_path / "bad.png", 640)


def test_verify_f_finds_the_true_geometry_and_sampson_measures_pixels() -> None:
    p0, p1 = _correspondences(200, 0)
    bad1 = p1.copy()
    bad1[:20] += 25.0
    F, inl = verify_f(p0, bad1, BuildConfig())
    assert F is not None and inl[20:].mean() > 0.97 and not inl[:20].any()
    assert np.median(sampson_px(_true_F(), p0, p1)) < 1e-6
    assert np.all(sampson_px(F, p0[20:], p1[20:])[inl[20:]] < 1.0)
    F, inl = verify_f(p0[:7], p1[:7], BuildConfig())
    assert F is None and not inl.any()


def test_dedup_drops_added_points_near_the_base_and_duplicates() -> None:
    base = np.array([[10.0, 10.0]])
    add0 = np.array([[11.0, 10.0], [50.0, 50.0], [50.2, 50.1], [90.0, 20.0]])
    add1 = add0 + 5.0
    d0, d1 = _dedup(base, add0, add1, 2.0)
    assert d0.tolist() == [[50.0, 50.0], [90.0, 20.0]] and np.allclose(d1, d0 + 5.0)


def test_process_pair_keeps_verified_teacher_and_densifying_matches(tmp_path: Path) -> None:
    root = _photos(tmp_path)
    cfg = BuildConfig(min_inliers=150)
    rec = process_pair(ScriptedTeacher(), root, "mv_x/images/a.png", "mv_x/images/b.jpg", {}, cfg)
    assert rec["kept"] and rec["stage"] == "kept"
    assert rec["n_lg"] >= 195 and rec["n_mnn"] > 250 and rec["n_sift"] > 100
    assert rec["inliers"] == len(rec["points0"]) == rec["n_lg"] + rec["n_mnn"] + rec["n_sift"]
    assert np.all(sampson_px(_true_F(), rec["points0"].astype(float), rec["points1"].astype(float)) < 1.5)
    assert set(np.unique(rec["source"])) == {SOURCE_LG, SOURCE_MNN, SOURCE_SIFT}
    weak = process_pair(ScriptedTeacher(n_mnn=10), root, "mv_x/images/a.png", "mv_x/images/b.jpg", {}, cfg)
    assert not weak["kept"] and weak["stage"] == "prefilter"
    few = process_pair(ScriptedTeacher(n_lg=40), root, "mv_x/images/a.png", "mv_x/images/b.jpg", {}, cfg)
    assert not few["kept"] and few["stage"] == "teacher"


def test_build_writes_what_realmv_data_reads(tmp_path: Path) -> None:
    photos = _photos(tmp_path / "photos")
    out = tmp_path / "teacher"
    idx = build(photos, out, BuildConfig(min_inliers=150), sets=["mv_x"], teacher=ScriptedTeacher())
    assert idx["considered"] == 3 and idx["kept"] == 3 and idx["sets"]["mv_x"]["kept"] == 3
    recs, read_idx = read_teacher_index(out)
    assert len(recs) == 3 and read_idx["kept"] == 3 and recs[0].set == "mv_x"
    with np.load(recs[0].file) as z:
        assert z["points0"].shape == z["points1"].shape and z["F"].shape == (3, 3)
    stats = report(out, photos, tmp_path / "viz", n_viz=1, n_stats=2)
    assert stats["samples"] == 2 and 0.0 < stats["valid01_mean"] <= 1.0
    assert (tmp_path / "viz" / "sample_1000.png").stat().st_size > 1000 and (tmp_path / "viz" / "stats.json").is_file()
    with pytest.raises(DmVoError, match="no candidate"):
        build(photos, tmp_path / "none", BuildConfig(), sets=["mv_missing"], teacher=ScriptedTeacher())
