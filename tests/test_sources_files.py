"""Image folder, ScanNet and TUM RGB-D sources on small sequences written here, with their bad-input cases:
empty folder, unreadable images, mixed sizes, non-monotonic timestamps, missing calibration, depth/colour
count mismatch; and auto-detection in ``open_source``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.geometry.transforms import make_pose
from dm_vo.sources import detect_format, open_source
from dm_vo.trajectory_io import Trajectory, write_tum

W, H = 64, 48


def img(i: int, w: int = W, h: int = H) -> np.ndarray:
    return np.random.default_rng(i).integers(0, 256, (h, w, 3), dtype=np.uint8)


def pose(i: int) -> np.ndarray:
    return make_pose(cv2.Rodrigues(np.array([0.0, 0.03 * i, 0.0]))[0], [0.05 * i, 0.0, 0.01 * i])


def one_line(e) -> str:
    assert "\n" not in str(e.value)
    return str(e.value)


def make_folder(d, n=12, ext=".png", names=None):
    d.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(d / (names[i] if names else f"frame{i}{ext}")), img(i))
    return d


# ---------------------------------------------------------------- image folder
def test_folder_natural_order_fps_and_intrinsics_file(tmp_path):
    d = make_folder(tmp_path / "seq", n=12)
    (d / "intrinsics.txt").write_text("# fx fy cx cy\n50 51 31.5 23.5\n")
    (d / "notes.md").write_text("ignored")
    assert detect_format(d) == "folder"
    src = open_source(d)
    assert src.length_hint() == 12 and not src.has_depth and not src.has_ground_truth
    frames = list(src)
    assert [f.name for f in frames][:3] == ["frame0.png", "frame1.png", "frame2.png"]  # frame10 after frame9
    assert frames[10].name == "frame10.png"
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(f.image, img(i))
        assert f.timestamp == pytest.approx(i / 30.0)
    assert (frames[0].intrinsics.fx, frames[0].intrinsics.fy, frames[0].intrinsics.width) == (50.0, 51.0, W)
    frames = list(open_source(d, fps=10, start=2, step=5))
    assert [f.name for f in frames] == ["frame2.png", "frame7.png"] and frames[1].timestamp == pytest.approx(0.7)


def test_folder_timestamps_file_and_numeric_names_and_gt(tmp_path):
    d = make_folder(tmp_path / "a", n=4)
    (d / "timestamps.txt").write_text("\n".join(str(5.0 + 0.2 * i) for i in range(4)) + "\n")
    frames = list(open_source(d, intrinsics="50,50,31.5,23.5"))
    assert [f.timestamp for f in frames] == pytest.approx([5.0, 5.2, 5.4, 5.6])
    names = [f"{1341847980.5 + i:.6f}.png" for i in range(3)]
    d2 = make_folder(tmp_path / "b", n=3, names=names)
    write_tum(d2 / "groundtruth.tum", Trajectory(np.array([1341847980.5, 1341847982.505]), np.stack([pose(0), pose(2)])))
    src = open_source(d2, intrinsics="50,50,31.5,23.5")
    frames = list(src)
    assert frames[1].timestamp == pytest.approx(1341847981.5) and src.has_ground_truth
    np.testing.assert_allclose(frames[0].gt_pose, pose(0), atol=1e-6)
    assert frames[1].gt_pose is None  # no ground truth within 0.02 s
    np.testing.assert_allclose(frames[2].gt_pose, pose(2), atol=1e-6)  # 5 ms away


def test_folder_bad_timestamps_file(tmp_path):
    d = make_folder(tmp_path / "c", n=3)
    (d / "timestamps.txt").write_text("1\n2\n")
    with pytest.raises(DmVoError) as e:
        open_source(d, intrinsics="50,50,31.5,23.5")
    assert "2 timestamps for 3 images" in one_line(e)


def test_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("x")
    with pytest.raises(DmVoError) as e:
        open_source(tmp_path / "empty", intrinsics="1,1,0,0")
    assert "no images" in one_line(e)


def test_missing_path(tmp_path):
    with pytest.raises(DmVoError) as e:
        open_source(tmp_path / "nope")
    assert "no such file or directory" in one_line(e)


def test_folder_missing_intrinsics(tmp_path):
    d = make_folder(tmp_path / "k", n=2)
    with pytest.raises(DmVoError) as e:
        open_source(d)
    assert "--intrinsics" in one_line(e) and "intrinsics.txt" in str(e.value)


def test_unreadable_images(tmp_path):
    d = make_folder(tmp_path / "u", n=4)
    (d / "frame2.png").write_bytes(b"this is not a png")
    (d / "frame3.png").write_bytes(b"")
    with pytest.raises(DmVoError) as e:
        open_source(d, intrinsics="50,50,31.5,23.5")
    assert "frame2.png" in one_line(e)
    frames = list(open_source(d, intrinsics="50,50,31.5,23.5", on_bad_frame="skip"))
    assert [f.name for f in frames] == ["frame0.png", "frame1.png"]


def test_image_with_valid_header_but_corrupt_body(tmp_path):
    d = make_folder(tmp_path / "v", n=3, ext=".png")
    data = (d / "frame1.png").read_bytes()
    (d / "frame1.png").write_bytes(data[:40])  # header intact, pixel data gone
    src = open_source(d, intrinsics="50,50,31.5,23.5")
    with pytest.raises(DmVoError) as e:
        list(src)
    assert "frame1.png" in one_line(e)
    src = open_source(d, intrinsics="50,50,31.5,23.5", on_bad_frame="skip")
    assert len(list(src)) == 2 and src.stats["skipped_bad"] == 1


def test_mixed_image_sizes(tmp_path):
    d = make_folder(tmp_path / "m", n=3, ext=".jpg")
    cv2.imwrite(str(d / "frame1.jpg"), img(1, 32, 24))
    with pytest.raises(DmVoError) as e:
        open_source(d, intrinsics="50,50,31.5,23.5")
    assert "mixed image sizes" in one_line(e) and "32x24" in str(e.value)


def test_nonmonotonic_folder_timestamps(tmp_path):
    d = make_folder(tmp_path / "n", n=4)
    (d / "timestamps.txt").write_text("1.0\n2.0\n1.5\n3.0\n")
    with pytest.raises(DmVoError) as e:
        open_source(d, intrinsics="50,50,31.5,23.5")
    assert "non-monotonic" in one_line(e)
    frames = list(open_source(d, intrinsics="50,50,31.5,23.5", on_nonmonotonic="skip"))
    assert [f.timestamp for f in frames] == [1.0, 2.0, 3.0]


def test_intrinsics_for_other_resolution_rejected(tmp_path):
    d = make_folder(tmp_path / "r", n=2)
    with pytest.raises(DmVoError) as e:
        open_source(d, intrinsics="525,525,319.5,239.5").__iter__().__next__()
    assert "outside" in one_line(e)


# ---------------------------------------------------------------- ScanNet
def make_scannet(root, n=5, depth_n=None, bad_pose=(), color_size=(W, H), depth_size=(32, 24)):
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(root / "color" / f"{i}.jpg"), img(i, *color_size), [cv2.IMWRITE_JPEG_QUALITY, 100])
        if depth_n is None or i < depth_n:
            d = (500 + 100 * i + np.zeros(depth_size[::-1])).astype(np.uint16)
            cv2.imwrite(str(root / "depth" / f"{i}.png"), d)
        T = np.full((4, 4), -np.inf) if i in bad_pose else pose(i)
        np.savetxt(root / "pose" / f"{i}.txt", T)
    Kc = np.array([[50, 0, 31.5, 0], [0, 50, 23.5, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    Kd = np.array([[25, 0, 15.5, 0], [0, 25, 11.5, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", Kc)
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", Kd)
    return root


def test_scannet(tmp_path):
    root = make_scannet(tmp_path / "scene0000_00", n=12, bad_pose={3})
    assert detect_format(root) == "scannet"
    src = open_source(root, step=3)
    assert src.has_depth and src.has_ground_truth and src.length_hint() == 4
    frames = list(src)
    assert [f.meta["source_index"] for f in frames] == [0, 3, 6, 9]
    assert frames[1].gt_pose is None  # ScanNet -inf pose
    np.testing.assert_allclose(frames[2].gt_pose, pose(6))
    f = frames[2]
    assert f.timestamp == pytest.approx(6 / 30.0) and f.image.shape == (H, W, 3)
    assert f.depth.shape == (24, 32) and f.depth.dtype == np.float32
    np.testing.assert_allclose(f.depth, 1.1)  # 1100 mm
    assert f.meta["depth_intrinsics"].fx == 25 and f.meta["depth_intrinsics"].width == 32
    assert f.intrinsics.fx == 50 and f.intrinsics.width == W


def test_scannet_depth_count_mismatch(tmp_path):
    root = make_scannet(tmp_path / "s", n=4, depth_n=3)
    with pytest.raises(DmVoError) as e:
        open_source(root)
    assert "count mismatch" in one_line(e) and "depth/3.png" in str(e.value)
    frames = list(open_source(root, use_depth=False))
    assert len(frames) == 4 and all(f.depth is None for f in frames)


def test_scannet_missing_intrinsics(tmp_path):
    root = make_scannet(tmp_path / "s", n=2)
    (root / "intrinsic" / "intrinsic_color.txt").unlink()
    with pytest.raises(DmVoError) as e:
        open_source(root)
    assert "intrinsic_color.txt" in one_line(e)


# ---------------------------------------------------------------- TUM RGB-D
def make_tum(root, n=6, depth_times=None, gt=True):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    t_rgb = [1311868169.0 + 0.1 * i for i in range(n)]
    lines = ["# timestamp filename"]
    for i, t in enumerate(t_rgb):
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), img(i, 640, 480))
        lines.append(f"{t:.6f} rgb/{t:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    dl = ["# depth"]
    for j, t in enumerate(depth_times if depth_times is not None else [t + 0.01 for t in t_rgb]):
        cv2.imwrite(str(root / "depth" / f"{t:.6f}.png"), np.full((480, 640), 5000 * (1 + j), np.uint16))
        dl.append(f"{t:.6f} depth/{t:.6f}.png")
    (root / "depth.txt").write_text("\n".join(dl) + "\n")
    if gt:
        tg = np.arange(t_rgb[0] - 0.05, t_rgb[-1] + 0.05, 0.01)
        write_tum(root / "groundtruth.txt", Trajectory(tg, np.stack([pose(int(round((t - t_rgb[0]) * 100))) for t in tg])))
    return root, t_rgb


def test_tum_known_camera_depth_and_gt(tmp_path):
    root, t_rgb = make_tum(tmp_path / "rgbd_dataset_freiburg2_desk")
    assert detect_format(root) == "tum"
    src = open_source(root)
    frames = list(src)
    assert len(frames) == 6 and src.has_depth and src.has_ground_truth
    f = frames[2]
    assert f.intrinsics.fx == 520.9 and f.intrinsics.dist == (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)
    assert f.timestamp == pytest.approx(t_rgb[2])
    np.testing.assert_allclose(f.depth, 3.0)  # 15000 / 5000
    np.testing.assert_allclose(f.gt_pose, pose(20), atol=1e-6)  # gt index = 10 ms steps
    assert open_source(root, intrinsics="500,500,320,240").__iter__().__next__().intrinsics.fx == 500


def test_the_image_folder_of_a_sequence_points_at_the_sequence(tmp_path):
    root, _ = make_tum(tmp_path / "rgbd_dataset_freiburg2_desk")
    with pytest.raises(DmVoError) as e:
        open_source(root / "rgb")
    assert f"give {root} itself" in one_line(e) and "TUM RGB-D sequence" in str(e.value)


def test_tum_depth_count_mismatch_is_graceful(tmp_path):
    # fewer depth images than colour, one of them too far (30 ms) from its colour frame
    root, t = make_tum(tmp_path / "fr3_y", n=5, depth_times=[1311868169.0 + 0.005, 1311868169.1 + 0.03,
                                                              1311868169.4], gt=False)
    src = open_source(root)
    frames = list(src)
    assert len(frames) == 5 and not src.has_ground_truth
    assert [f.depth is not None for f in frames] == [True, False, False, False, True]
    assert frames[0].intrinsics.fx == 535.4 and frames[0].intrinsics.dist is None


def test_tum_unknown_camera_and_missing_file(tmp_path):
    root, _ = make_tum(tmp_path / "mysequence", n=2, gt=False)
    with pytest.raises(DmVoError) as e:
        open_source(root)
    assert "--intrinsics" in one_line(e)
    (root / "rgb.txt").write_text((root / "rgb.txt").read_text() + "1311868170.0 rgb/missing.png\n")
    with pytest.raises(DmVoError) as e:
        open_source(root, intrinsics="500,500,320,240")
    assert "missing.png" in one_line(e)


def test_tum_camera_named_by_the_rgb_list_header(tmp_path):
    root, _ = make_tum(tmp_path / "mysequence", n=2, gt=False)
    text = (root / "rgb.txt").read_text()
    (root / "rgb.txt").write_text("# color images\n# file: 'rgbd_dataset_freiburg1_rpy.bag'\n" + text)
    f = next(iter(open_source(root)))
    assert f.intrinsics.fx == 517.3 and f.intrinsics.dist[0] == 0.2624


def test_tum_ground_truth_nearest_or_interpolated(tmp_path):
    root, t_rgb = make_tum(tmp_path / "fr2_gt", n=4, gt=False)
    tg = np.arange(t_rgb[0] - 0.05, t_rgb[-1] + 0.05, 0.01) + 0.004  # mocap samples 4 ms off the frame times
    true = lambda t: pose((t - t_rgb[0]) * 100)  # noqa: E731  (the motion is linear in time: pose(i) at 10 ms steps)
    write_tum(root / "groundtruth.txt", Trajectory(tg, np.stack([true(t) for t in tg])))
    nearest, linear = (list(open_source(root, gt_interpolation=m)) for m in ("nearest", "linear"))
    for a, b, t in zip(nearest, linear, t_rgb):
        np.testing.assert_allclose(b.gt_pose, true(t), atol=2e-5)  # the file holds 6 decimals
        assert np.abs(a.gt_pose[:3, 3] - true(t)[:3, 3]).max() > 1e-4  # the nearest sample, 4 ms away
    gap = tg[(tg < t_rgb[1] - 0.03) | (tg > t_rgb[1] + 0.005)]  # frame 1's samples: 36 ms before, 14 ms after
    write_tum(root / "groundtruth.txt", Trajectory(gap, np.stack([true(t) for t in gap])))
    f = list(open_source(root, gt_interpolation="linear"))[1]
    assert f.gt_pose is not None and not np.allclose(f.gt_pose, true(t_rgb[1]), atol=1e-4)  # nearest in the gap
    with pytest.raises(DmVoError) as e:
        open_source(root, gt_interpolation="cubic")
    assert "nearest or linear" in one_line(e)


def test_tum_nonmonotonic(tmp_path):
    root, t = make_tum(tmp_path / "fr2_z", n=3, gt=False)
    lines = (root / "rgb.txt").read_text().splitlines()
    (root / "rgb.txt").write_text("\n".join([lines[0], lines[2], lines[1], lines[3]]) + "\n")
    with pytest.raises(DmVoError) as e:
        open_source(root)
    assert "non-monotonic" in one_line(e)


@pytest.mark.data
def test_real_tum_sets(shared_data):
    src = open_source(shared_data / "tum_fr2_desk")
    frames = list(src)
    assert len(frames) == 20 and all(f.gt_pose is not None for f in frames)
    assert frames[0].intrinsics.dist is not None and frames[0].intrinsics.fx == 520.9
    frames = list(open_source(shared_data / "tum_fr3_office", intrinsics="535.4,539.2,320.1,247.6"))
    assert len(frames) == 17 and frames[0].timestamp == pytest.approx(1341847980.722988)
    assert all(b.timestamp > a.timestamp for a, b in zip(frames, frames[1:]))


def test_folder_with_images_subdir_depth_and_side_files(tmp_path):
    """The synthetic writer's folder layout (docs/formats.md): OUT/images, OUT/depth, side files in OUT."""
    out = tmp_path / "out"
    make_folder(out / "images", n=3, names=[f"{i:06d}.png" for i in range(3)])
    (out / "depth").mkdir()
    for i in range(3):
        cv2.imwrite(str(out / "depth" / f"{i:06d}.png"), np.full((H, W), 1000 + i, np.uint16))
    (out / "intrinsics.txt").write_text("50 51 31.5 23.5\n")
    (out / "timestamps.txt").write_text("0.5\n0.6\n0.7\n")
    write_tum(out / "groundtruth.tum", Trajectory(np.array([0.5, 0.6, 0.7]), np.stack([pose(i) for i in range(3)])))
    for path in (out, out / "images"):
        src = open_source(path)
        frames = list(src)
        assert src.has_depth and src.has_ground_truth and len(frames) == 3
        assert frames[2].timestamp == pytest.approx(0.7) and frames[0].intrinsics.fy == 51
        np.testing.assert_allclose(frames[2].depth, 1.002)
        np.testing.assert_allclose(frames[1].gt_pose, pose(1), atol=1e-6)
        np.testing.assert_array_equal(frames[1].image, img(1))
    (out / "depth" / "000001.png").unlink()
    with pytest.raises(DmVoError) as e:
        open_source(out)
    assert "count mismatch" in one_line(e) and "000001.png" in str(e.value)
    assert all(f.depth is None for f in open_source(out, use_depth=False))


# ---------------------------------------------------------------- found by fuzzing (tests/test_fuzz_sources_files.py)
def test_tum_binary_or_nonfinite_lists(tmp_path):
    root, _ = make_tum(tmp_path / "fr1_bin", n=3)
    good = (root / "rgb.txt").read_text()
    (root / "rgb.txt").write_bytes(b"\x80\x81 not text")  # before: UnicodeDecodeError
    with pytest.raises(DmVoError) as e:
        open_source(root)
    assert "not a text file" in one_line(e)
    (root / "rgb.txt").write_text(good.replace("1311868169.100000 rgb", "nan rgb"))  # before: NaN time accepted
    with pytest.raises(DmVoError) as e:
        open_source(root)
    assert "rgb.txt:3: timestamp 'nan' is not finite" in one_line(e)


def test_folder_binary_or_nonfinite_timestamps(tmp_path):
    d = make_folder(tmp_path / "f", n=3)
    (d / "intrinsics.txt").write_text("50 50 31.5 23.5\n")
    (d / "timestamps.txt").write_bytes(b"\xff\xfe0\x001\x00")  # UTF-16: before, UnicodeDecodeError
    with pytest.raises(DmVoError) as e:
        open_source(d)
    assert "not a text file" in one_line(e)
    (d / "timestamps.txt").write_text("0.0\ninf\n0.2\n")
    with pytest.raises(DmVoError) as e:
        open_source(d)
    assert "timestamps.txt:2: timestamp 'inf' is not finite" in one_line(e)
    (d / "timestamps.txt").write_text("0.0\n,\n0.1\n0.2\n")  # a line of separators only: before, IndexError
    assert [f.timestamp for f in open_source(d)] == [0.0, 0.1, 0.2]
