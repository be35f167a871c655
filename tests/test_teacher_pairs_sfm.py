"""dm_vo.teacher_pairs.sfm: tracks of a known synthetic reconstruction → teacher pairs (stored-pixel convention,
relative pose, baselines, the reprojection filter dropping an injected bad observation, the shared-track
threshold), camera models, set discovery, what ``TeacherPairs`` reads back; COLMAP itself only in the data test."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.teacher_pairs.sfm import (
    SOURCE_SFM, SfmCamera, SfmConfig, SfmImage, SfmModel, _pycolmap, exif_orientation, pair_records,
    rotation_deg, sfm_sets, stored_scale, upright, write_pairs,
)
from matcher.train.realmv_data import TeacherPairs, read_teacher_index, resolve_photos_root

W, H = 1280, 960  # full resolution; stored at 640 x 480 (scale 0.5)


def _rot(axis: str, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return {"y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]), "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _scene(bad: tuple[int, int] | None = (1, 7), n: int = 900, seed: int = 0):
    """Three cameras round a textured slab of points: 0 and 1 overlap widely (25° apart, 10° roll), 2 sees only a corner
    shared with 0. ``bad`` = (image, point index) gets a 6-px (stored) error in its observation."""
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-1.6, 1.6, n), rng.uniform(-1.2, 1.2, n), rng.uniform(4.8, 5.2, n)]
    cam = SfmCamera("SIMPLE_RADIAL", W, H, np.array([1100.0, 640.0, 480.0, -0.04]))
    poses = []
    for R, c in ((np.eye(3), np.zeros(3)), (_rot("y", 25.0) @ _rot("z", 10.0), np.array([2.2, 0.1, 0.3])),
                 (_rot("y", -10.0), np.array([-2.0, -1.5, 0.0]))):
        poses.append((R, -R @ c))  # cam_from_world: x_c = R (X - c)
    images = []
    for k, (R, t) in enumerate(poses):
        uv, front = cam.project(X @ R.T + t)
        seen = front & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        if k == 2:
            seen &= (X[:, 0] < -1.3) & (X[:, 1] < -0.9)  # a small corner only: fewer than min_shared with view 0
        uv = uv + rng.normal(0, 0.05, uv.shape)
        if bad is not None and bad[0] == k:
            uv[bad[1]] += [12.0, 0.0]  # full-resolution pixels: 6 stored pixels
            assert seen[bad[1]]
        ids = np.arange(n)[seen]
        # keypoints without a 3-D point are part of every image too
        xy = np.r_[uv[seen], rng.uniform(0, W, (30, 2))]
        images.append(SfmImage(f"mv_synth/img{k}.png", 1, R, t, xy, np.r_[ids + 100, np.full(30, -1)]))
    model = SfmModel("mv_synth", {1: cam}, images, np.arange(n) + 100, X, images_total=3)
    return model, X, cam, poses


def test_pairs_are_the_tracks_in_stored_pixels_with_the_bad_observation_dropped() -> None:
    model, X, cam, poses = _scene(bad=(1, 7))
    cfg = SfmConfig(min_shared=50, max_reproj_px=1.5)
    recs = pair_records(model, cfg)
    assert [(r["image0"], r["image1"]) for r in recs] == [("mv_synth/img0.png", "mv_synth/img1.png")]
    r = recs[0]
    assert r["size0"] == [640, 480] and r["size1"] == [640, 480]
    assert 7 + 100 not in set(r["point_ids"].tolist())  # the injected bad observation is filtered
    seen01 = set(model.images[0].point_ids.tolist()) & set(model.images[1].point_ids.tolist()) - {-1}
    assert set(r["point_ids"].tolist()) == seen01 - {107}  # every other shared track is kept
    assert r["inliers"] == len(r["points0"]) == len(r["points1"]) > 300
    # stored pixels: COLMAP's (0.5, 0.5) top-left pixel centre, scaled, then shifted to integer centres
    k = np.searchsorted(model.point_ids, r["point_ids"])
    R0, t0 = poses[0]
    uv0, _ = cam.project(X[k] @ R0.T + t0)
    np.testing.assert_allclose(r["points0"], uv0 * 0.5 - 0.5, atol=0.1)
    assert float(np.max(r["reproj0"])) <= 1.5 and float(np.max(r["reproj1"])) <= 1.5
    # relative pose and baselines
    R1, t1 = poses[1]
    np.testing.assert_allclose(r["R"], R1 @ R0.T, atol=1e-9)
    assert r["rotation_deg"] == pytest.approx(rotation_deg(R1), abs=1e-6)
    assert 24.0 < r["view_angle_deg"] < 26.0 < r["rotation_deg"]  # the 10° roll is a rotation, not a view change
    assert r["baseline_ratio"] == pytest.approx(np.linalg.norm(r["t"]) / 5.0, rel=0.1)
    assert 20.0 < r["tri_angle_deg"] < 30.0
    # the geometric check: Sampson error under the SfM pose, undistorted, at the 0.05 px noise level
    assert r["sampson_median_px"] < 0.1
    np.testing.assert_allclose(r["K0"], [[550, 0, 319.5], [0, 550, 239.5], [0, 0, 1]])


def test_a_wrong_pose_shows_in_the_sampson_check_and_min_shared_and_model_size_gate_pairs() -> None:
    model, *_ = _scene(bad=None)
    model.images[1].R = _rot("y", 3.0) @ model.images[1].R  # pose off by 3°: observations no longer reproject
    assert pair_records(model, SfmConfig(max_reproj_px=1.5)) == []
    r = pair_records(model, SfmConfig(max_reproj_px=1e6))[0]
    assert r["sampson_median_px"] > 2.0
    model, *_ = _scene(bad=None)
    n02 = len(set(model.images[0].point_ids.tolist()) & set(model.images[2].point_ids.tolist()) - {-1})
    assert 3 <= n02 < 50
    two = SfmModel(model.set, model.cameras, model.images[:2], model.point_ids, model.xyz)
    assert pair_records(two, SfmConfig()) == [] and len(pair_records(two, SfmConfig(min_model_images=2))) == 1
    pairs = {(r["image0"][-8:], r["image1"][-8:]) for r in pair_records(model, SfmConfig(min_shared=n02))}
    assert ("img0.png", "img2.png") in pairs
    assert ("img0.png", "img2.png") not in {(r["image0"][-8:], r["image1"][-8:])
                                            for r in pair_records(model, SfmConfig(min_shared=n02 + 1))}


@pytest.mark.parametrize("model,params", [
    ("SIMPLE_PINHOLE", [500, 320, 240]), ("PINHOLE", [500, 520, 320, 240]),
    ("SIMPLE_RADIAL", [500, 320, 240, -0.08]), ("RADIAL", [500, 320, 240, -0.08, 0.01]),
    ("OPENCV", [500, 510, 320, 240, -0.08, 0.01, 0.001, -0.002]),
])
def test_camera_models_project_and_undistort_inversely(model: str, params: list[float]) -> None:
    cam = SfmCamera(model, 640, 480, np.array(params, float))
    rng = np.random.default_rng(1)
    Xc = np.c_[rng.uniform(-0.5, 0.5, (200, 2)), np.ones(200)]
    uv, front = cam.project(Xc * 3.0)
    assert front.all()
    np.testing.assert_allclose(cam.normalized(uv), Xc[:, :2], atol=1e-7)
    if model == "SIMPLE_RADIAL":  # u = f x (1 + k r²) + c
        r2 = (Xc[:, :2] ** 2).sum(1)
        np.testing.assert_allclose(uv[:, 0], 500 * Xc[:, 0] * (1 - 0.08 * r2) + 320)


def test_implausible_cameras_are_flagged_and_folding_distortion_is_not_inverted() -> None:
    assert not SfmCamera("SIMPLE_RADIAL", 640, 480, np.array([500.0, 320, 240, -0.2])).bogus()
    nle = SfmCamera("SIMPLE_RADIAL", 1000, 1334, np.array([149.2, 500, 667, 55.7]))  # what COLMAP gave one image
    assert nle.bogus() and SfmCamera("PINHOLE", 640, 480, np.array([50.0, 50, 320, 240])).bogus()
    strong = SfmCamera("SIMPLE_RADIAL", 640, 480, np.array([300.0, 320, 240, -0.3]))
    x = strong.normalized(np.array([[330.0, 250.0], [0.0, 0.0]]))  # corner radius 1.33 > 0.70, the most r(1 + k r²) reaches
    assert np.isfinite(x[0]).all() and np.isnan(x[1]).all()


def test_camera_refuses_unsupported_models() -> None:
    with pytest.raises(DmVoError, match="not supported"):
        SfmCamera("OPENCV_FISHEYE", 640, 480, np.zeros(8))
    with pytest.raises(DmVoError, match="parameters"):
        SfmCamera("PINHOLE", 640, 480, np.zeros(3))


def test_stored_scale_matches_the_teacher_resize() -> None:
    assert stored_scale(2832, 2128, 640) == ((640, 481), pytest.approx(np.array([640 / 2832, 481 / 2128])))
    size, s = stored_scale(640, 480, 640)
    assert size == (640, 480) and (s == 1).all()
    assert stored_scale(300, 200, 640)[0] == (300, 200)  # never upscaled


def _texture(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    small = rng.integers(0, 255, (h // 16, w // 16), dtype=np.uint8)
    return cv2.GaussianBlur(cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC), (0, 0), 2)


def test_written_pairs_load_in_teacher_pairs(tmp_path: Path) -> None:
    model, *_ = _scene(bad=(1, 7))
    photos = tmp_path / "photos"
    (photos / "mv_synth").mkdir(parents=True)
    rng = np.random.default_rng(3)
    for im in model.images:
        cv2.imwrite(str(photos / im.name), _texture(rng, W, H))
    idx = write_pairs(tmp_path / "sfm", photos, {"mv_synth": [model]}, SfmConfig(), log=lambda s: None)
    assert idx["sets"]["mv_synth"]["pairs"] == 1 and idx["sets"]["mv_synth"]["registered"] == 3
    assert sum(idx["sets"]["mv_synth"]["rotation_buckets"].values()) == 1
    recs, raw = read_teacher_index(tmp_path / "sfm")
    assert len(recs) == 1 and recs[0].size0 == (640, 480) and recs[0].inliers > 300
    rec = raw["pairs"][0]
    assert {"rotation_deg", "view_angle_deg", "baseline_ratio", "tri_angle_deg", "sampson_median_px"} <= set(rec)
    with np.load(recs[0].file) as z:
        assert (z["source"] == SOURCE_SFM).all() and z["points0"].shape == (rec["inliers"], 2)
        assert z["R"].shape == (3, 3) and z["K1"].shape == (3, 3) and str(z["camera_model0"]) == "SIMPLE_RADIAL"
    src = TeacherPairs(recs, resolve_photos_root(raw, recs, [str(photos)]), (240, 320), seed=0, augment=False)
    s = src.sample(0)
    assert s["image0"].shape[-2:] == (240, 320)
    assert float(s["valid01"].float().mean()) > 0.05  # the tracks are dense enough for a pseudo warp
    assert json.loads((tmp_path / "sfm" / ".dm-vo-result.json").read_text())["command"] == "build_teacher_pairs --sfm"


def test_sfm_sets_follow_the_teacher_set_names_and_refuse_evaluation_sets(tmp_path: Path) -> None:
    photos = tmp_path / "photos"
    img = np.zeros((8, 8), np.uint8)
    for rel in ("mv_a/images/1.png", "mv_a/images/2.png", "mv_b/x/1.png", "mv_b/x/2.png", "mv_b/y/1.png",
                "mv_b/y/2.png", "mv_demo_pairs/p_1.png", "mv_demo_pairs/p_2.png", "tum_x/1.png", "tum_x/2.png",
                "mv_single/1.png"):
        (photos / rel).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(photos / rel), img)
    names = [s[0] for s in sfm_sets(photos, None)]
    assert names == ["mv_a", "mv_b/x", "mv_b/y"]  # no demo pairs, no one-image set, no evaluation set
    assert [s[0] for s in sfm_sets(photos, ["mv_b"])] == ["mv_b/x", "mv_b/y"]
    assert sfm_sets(photos, [str(photos / "mv_a" / "images")])[0][2] == ["1.png", "2.png"]
    with pytest.raises(DmVoError, match="evaluation set"):
        sfm_sets(photos, ["tum_x"])
    with pytest.raises(DmVoError, match="not inside the photos root"):
        sfm_sets(photos, [str(tmp_path)])
    with pytest.raises(DmVoError, match="not a folder"):
        sfm_sets(photos, ["mv_nothing"])


@pytest.mark.parametrize("orient", [1, 3, 6, 8])
def test_exif_rotations_are_turned_upright_as_opencv_decodes_them(tmp_path: Path, orient: int) -> None:
    from PIL import Image

    raw = np.zeros((120, 160), np.uint8)  # COLMAP's view: stored pixels, tag ignored
    u, v = 40.0, 30.0  # marker centre, COLMAP continuous pixels (pixel (39, 29) spans [39, 40) x [29, 30))
    raw[28:32, 38:42] = 255  # 4 x 4 block centred on (u, v) - 0.5 in pixel-centre convention
    exif = Image.Exif()
    exif[0x0112] = orient
    Image.fromarray(raw).save(tmp_path / "im.png", exif=exif)
    assert exif_orientation(tmp_path / "im.png", 160, 120) == orient
    assert exif_orientation(tmp_path / "im.png", 120, 160) is None
    cam = SfmCamera("SIMPLE_RADIAL", 160, 120, np.array([150.0, 82.0, 58.0, -0.05]))
    ucam, Rz, M = upright(cam, orient)
    shown = cv2.imread(str(tmp_path / "im.png"), cv2.IMREAD_GRAYSCALE)
    assert shown.shape == (ucam.height, ucam.width)
    ys, xs = np.nonzero(shown > 127)
    m = M @ [u, v, 1.0]
    np.testing.assert_allclose([xs.mean(), ys.mean()], m[:2] - 0.5, atol=1e-6)
    # the upright camera sees the rotated frame exactly where the pixel map puts COLMAP's projection
    Xc = np.c_[np.random.default_rng(0).uniform(-0.3, 0.3, (40, 2)), np.ones(40)]
    uv, _ = cam.project(Xc)
    np.testing.assert_allclose(ucam.project(Xc @ Rz.T)[0], uv @ M[:2, :2].T + M[:2, 2], atol=1e-9)
    assert upright(SfmCamera("OPENCV", 160, 120, np.zeros(8)), 6) is None  # tangential terms: left out
    assert upright(cam, 2) is None  # mirrored: left out


def test_missing_pycolmap_is_one_line_with_the_extra(monkeypatch, tmp_path: Path, capsys) -> None:
    from apps.build_teacher_pairs import main

    monkeypatch.setitem(sys.modules, "pycolmap", None)
    with pytest.raises(DmVoError, match=r"pip install 'dm-vo\[sfm\]'"):
        _pycolmap()
    photos = tmp_path / "photos"
    for k in (1, 2):
        (photos / "mv_a").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(photos / "mv_a" / f"{k}.png"), np.zeros((8, 8), np.uint8))
    rc = main(["--photos", str(photos), "--sfm", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "dm-vo[sfm]" in err[0]
    assert not (tmp_path / "out").exists()


def test_sfm_output_never_replaces_an_xfeat_teacher_build(tmp_path: Path, capsys) -> None:
    from apps.build_teacher_pairs import main
    from dm_vo.output_guard import write_marker

    out = tmp_path / "teacher"
    out.mkdir()
    (out / "index.json").write_text("{}")
    write_marker(out, "build_teacher_pairs")
    rc = main(["--photos", str(tmp_path), "--sfm", "--out", str(out)])
    assert rc != 0 and "--overwrite" in capsys.readouterr().err
    assert (out / "index.json").read_text() == "{}"


@pytest.mark.data
def test_colmap_on_a_real_set(shared_data: Path, tmp_path: Path) -> None:
    pytest.importorskip("pycolmap")
    from dm_vo.teacher_pairs.sfm import build_sfm, read_models

    photos = shared_data / "photos"
    out = tmp_path / "sfm"
    idx = build_sfm(photos, out, SfmConfig(), ["mv_bundler_et_kermit/kermit"], log=lambda s: None)
    st = idx["sets"]["mv_bundler_et_kermit/kermit"]
    assert st["images"] == 11 and st["registered"] >= 9 and st["pairs"] >= 20
    assert st["median_sampson_px"] < 0.5 and st["median_correspondences"] >= 100
    assert sum(st["rotation_buckets"].values()) == st["pairs"]
    # our camera projection is COLMAP's
    rec = read_models(out / "colmap" / "mv_bundler_et_kermit__kermit" / "models")[0]
    c = next(iter(rec.cameras.values()))
    cam = SfmCamera(c.model_name, c.width, c.height, np.array(c.params))
    Xc = np.c_[np.random.default_rng(0).uniform(-0.4, 0.4, (50, 2)), np.ones(50)]
    np.testing.assert_allclose(cam.project(Xc)[0], np.array(c.img_from_cam(Xc)), atol=1e-6)
    # reusing the saved models gives the same pairs without running COLMAP again
    idx2 = build_sfm(photos, out, SfmConfig(), ["mv_bundler_et_kermit/kermit"], reuse=out, log=lambda s: None)
    assert idx2["kept"] == idx["kept"] and idx2["sets"]["mv_bundler_et_kermit/kermit"].get("reused")
    recs, raw = read_teacher_index(out)
    s = TeacherPairs(recs, resolve_photos_root(raw, recs, [str(photos)]), (240, 320), augment=False).sample(0)
    assert float(s["valid01"].float().mean()) > 0.0
