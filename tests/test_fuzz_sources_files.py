"""Property-based fuzzing of the list files of the file-based sources (dm_vo/sources/tum.py ``rgb.txt`` /
``depth.txt`` / ``groundtruth.txt``, dm_vo/sources/folder.py ``timestamps.txt``, and the image checks of
dm_vo/sources/files.py), marked slow. A small TUM directory and an image folder get fuzzed list files (odd
timestamps, missing / odd / escaping names, junk columns, random bytes) and damaged image / depth files. The
property: every frame read is well formed with finite, strictly increasing timestamps, or a one-line DmVoError.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
pytest.importorskip("hypothesis")  # the test extra; without it the default suite still collects
from hypothesis import given, strategies as st  # noqa: E402

from dm_vo.sources import open_source
from tests.fuzz_support import fuzz_settings, outcome, quiet_sources  # noqa: F401 (quiet_sources: autouse fixture)

pytestmark = pytest.mark.slow
W, H = 32, 24
N = 4

stamp = st.one_of(
    st.floats(0, 2e9, allow_nan=False).map(lambda t: f"{t:.6f}"),
    st.integers(0, 5).map(lambda i: f"{1000 + 0.1 * i:.6f}"),
    st.sampled_from(["nan", "inf", "-inf", "-1", "1e309", "0", "1,5", "x", "", "1000.0"]),
)


def names(kind: str):
    return st.one_of(st.integers(0, N - 1).map(lambda i: f"{kind}/{i}.png"), st.sampled_from(
        [f"{kind}/missing.png", "", ".", "..", f"{kind}", f"{kind}/", "/dev/null", "/proc/self/status",
         f"../{kind}/0.png", f"{kind}/0.png\0", "bad.png", "empty.png", "text.png", "rgb.txt"]),
        st.text(max_size=8))


def list_file(kind: str):
    line = st.one_of(
        st.tuples(stamp, names(kind)).map(" ".join),
        st.tuples(stamp, names(kind), st.text(max_size=4)).map(" ".join),
        st.sampled_from(["# comment", "", "   ", "1000.0", "\t"]),
        st.text(max_size=12),
    )
    return st.one_of(st.lists(line, max_size=7).map("\n".join), st.binary(max_size=60))



def make_tree(root) -> None:
    """rgb/ and depth/ with N images each, plus a 0-byte, a text and a corrupt-body PNG for lists to point at."""
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(N):
        cv2.imwrite(str(root / "rgb" / f"{i}.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        cv2.imwrite(str(root / "depth" / f"{i}.png"), np.full((H, W), 5000 + i, np.uint16))
    (root / "empty.png").write_bytes(b"")
    (root / "text.png").write_text("not an image")
    png = cv2.imencode(".png", rng.integers(0, 256, (H, W), dtype=np.uint8))[1].tobytes()
    (root / "bad.png").write_bytes(png[:40] + b"\0" * 20 + png[60:])


def write(path, content) -> None:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)


def read_all(path, **options):
    src = open_source(path, **options)
    return src, list(src)


def check_frames(frames) -> None:
    last = -math.inf
    for f in frames:
        assert math.isfinite(f.timestamp) and f.timestamp > last
        last = f.timestamp
        assert f.image.dtype == np.uint8 and f.image.shape[:2] == (H, W)
        if f.depth is not None:
            assert f.depth.dtype == np.float32 and f.depth.shape == (H, W) and np.all(np.isfinite(f.depth))
        if f.gt_pose is not None:
            assert f.gt_pose.shape == (4, 4) and np.all(np.isfinite(f.gt_pose))


@fuzz_settings(400)
@given(rgb=list_file("rgb"), depth=st.none() | list_file("depth"),
       gt=st.none() | st.lists(st.tuples(stamp, st.lists(st.sampled_from(["0", "1", "0.5", "nan", "x"]), min_size=7,
                                                             max_size=7).map(" ".join)).map(" ".join),
                               max_size=4).map("\n".join),
       policy=st.sampled_from(["error", "skip"]))
def test_tum_lists(tmp_path, rgb, depth, gt, policy):
    root = tmp_path / "tum_fr1_fuzz"
    make_tree(root)
    write(root / "rgb.txt", rgb)
    for name, content in (("depth.txt", depth), ("groundtruth.txt", gt)):
        if content is None:
            (root / name).unlink(missing_ok=True)
        else:
            write(root / name, content)
    got, _ = outcome(read_all, root, intrinsics="30,30,15.5,11.5", on_bad_frame=policy, on_nonmonotonic=policy)
    if got is not None:
        check_frames(got[1])


@fuzz_settings(400)
@given(ts=st.one_of(st.lists(stamp, max_size=6).map("\n".join),
                    st.lists(st.tuples(stamp, names("images").map(lambda n: n.split("/")[-1])).map(" ".join),
                             max_size=6).map("\n".join),
                    st.binary(max_size=60)),
       policy=st.sampled_from(["error", "skip"]))
def test_folder_timestamps(tmp_path, ts, policy):
    root = tmp_path / "folder"
    (root / "images").mkdir(parents=True, exist_ok=True)
    for i in range(N):
        cv2.imwrite(str(root / "images" / f"{i}.png"), np.full((H, W), 40 * i, np.uint8))
    write(root / "timestamps.txt", ts)
    (root / "intrinsics.txt").write_text("30 30 15.5 11.5\n")
    got, _ = outcome(read_all, root, on_bad_frame=policy, on_nonmonotonic=policy)
    if got is not None:
        check_frames(got[1])


@fuzz_settings(300)
@given(which=st.integers(0, N - 1), raw=st.binary(max_size=200), keep=st.integers(0, 120),
       target=st.sampled_from(["rgb", "depth"]), policy=st.sampled_from(["error", "skip"]))
def test_damaged_image_files(tmp_path, which, raw, keep, target, policy):
    """An image or depth file replaced by random bytes or a cut / patched copy of a real PNG."""
    root = tmp_path / "tum_fr2_img"
    make_tree(root)
    f = root / target / f"{which}.png"
    good = f.read_bytes()
    f.write_bytes(good[:keep] + raw if raw else good[:keep])
    (root / "rgb.txt").write_text("\n".join(f"{1000 + 0.1 * i:.6f} rgb/{i}.png" for i in range(N)))
    (root / "depth.txt").write_text("\n".join(f"{1000 + 0.1 * i:.6f} depth/{i}.png" for i in range(N)))
    got, _ = outcome(read_all, root, intrinsics="30,30,15.5,11.5", on_bad_frame=policy)
    if got is not None:
        check_frames(got[1])
