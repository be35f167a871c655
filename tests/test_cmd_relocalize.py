"""``dm-vo relocalize``: JSON and TUM output, folders of queries, exit codes, and every kind of bad input."""

from __future__ import annotations

import functools
import hashlib
import json

import cv2
import numpy as np
import pytest

from apps.cli import main
from dm_vo.geometry.transforms import invert_pose, quat_to_rot, rotation_angle_deg
from dm_vo.mapdb import MapWriter


@functools.lru_cache(maxsize=None)
def _frames():
    from dm_vo.synth.generate import generate_sequence

    return generate_sequence(10, size=(320, 240), seed=3, textures="procedural", fps=6, clean=True)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from dm_vo.synth.writers import write_sequence

    d = tmp_path_factory.mktemp("cmd_reloc")
    src = write_sequence(_frames(), d / "seq", "scannet")
    assert main(["map", str(src), "--out", str(d / "map.db"), "--every", "2"]) == 0
    q = d / "queries"
    q.mkdir()
    for f in _frames()[1::2]:
        cv2.imwrite(str(q / f"{f.index:06d}.png"), f.image)
    return d


def _K(f):
    K = f.intrinsics
    return f"{K.fx},{K.fy},{K.cx},{K.cy}"


def _err(pose, gt):
    E = invert_pose(pose) @ gt
    return np.linalg.norm(E[:3, 3]), rotation_angle_deg(E[:3, :3])


def test_json_for_one_query(setup, capsys):
    f = _frames()[3]
    rc = main(["relocalize", "--map", str(setup / "map.db"), str(setup / "queries" / "000003.png"), "--json",
               "--intrinsics", _K(f)])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0 and len(out) == 1
    d = json.loads(out[0])
    assert d["localized"] and d["reason"] == "ok" and d["inliers"] >= 25 and 0 < d["confidence"] <= 1
    t, r = _err(np.array(d["pose"]), f.gt_pose)
    assert t < 0.05 and r < 2.0
    np.testing.assert_allclose(d["position"], np.array(d["pose"])[:3, 3])
    vals = [float(v) for v in d["tum"].split()]
    assert vals[0] == 3.0  # the file name is the timestamp
    np.testing.assert_allclose(quat_to_rot(np.array(vals[4:])), np.array(d["pose"])[:3, :3], atol=1e-6)


def test_the_matcher_choice_comes_first_on_stderr_and_in_the_json(setup, capsys):
    f = _frames()[3]
    rc = main(["relocalize", "--map", str(setup / "map.db"), str(setup / "queries" / "000003.png"), "--json",
               "--intrinsics", _K(f)])
    cap = capsys.readouterr()
    assert rc == 0 and cap.err.splitlines()[0].startswith("matcher: sift (auto: ")  # the default is auto
    assert json.loads(cap.out)["matcher"] == "sift"


def test_tum_lines_for_a_folder(setup, capsys):
    rc = main(["relocalize", "--map", str(setup / "map.db"), str(setup / "queries"), "--top-k", "3"])
    cap = capsys.readouterr()
    lines = cap.out.strip().splitlines()
    assert rc == 0 and len(lines) == 5 and cap.err.count("localized on keyframe") == 5
    for line in lines:
        v = [float(x) for x in line.split()]
        assert len(v) == 8
        gt = _frames()[int(v[0])].gt_pose
        assert np.linalg.norm(np.array(v[1:4]) - gt[:3, 3]) < 0.05


def test_not_localized_exits_2_with_reason(setup, tmp_path, capsys):
    from dm_vo.synth.generate import generate_sequence

    other = generate_sequence(1, size=(320, 240), seed=77, textures="procedural", clean=True)[0]
    cv2.imwrite(str(tmp_path / "unrelated.png"), other.image)
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((240, 320, 3), 127, np.uint8))
    for name, words in [("unrelated.png", ""), ("blank.png", "texture")]:
        rc = main(["relocalize", "--map", str(setup / "map.db"), str(tmp_path / name), "--json"])
        cap = capsys.readouterr()
        d = json.loads(cap.out)
        assert rc == 2 and d["localized"] is False and d["pose"] is None and d["tum"] is None
        assert d["reason"] and words in d["reason"] and "NOT localized" in cap.err
    # mixed batch: the good one is printed, the exit code says that one failed
    rc = main(["relocalize", "--map", str(setup / "map.db"), str(setup / "queries" / "000001.png"), str(tmp_path / "blank.png")])
    assert rc == 2 and len(capsys.readouterr().out.strip().splitlines()) == 1


def test_bad_intrinsics(setup, capsys):
    q = str(setup / "queries" / "000001.png")
    for arg, words in [("1,2,3", "expected 4 values"), ("a,b,c,d", "expected numbers"),
                       ("-288,288,160,120", "positive"), ("288,288,900,120", "outside"), ("3,3,160,120", "field of view")]:
        assert main(["relocalize", "--map", str(setup / "map.db"), q, f"--intrinsics={arg}"]) == 1
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    f = _frames()[1]
    rc = main(["relocalize", "--map", str(setup / "map.db"), q, "--json", "--intrinsics",
               f"{f.intrinsics.fx * 1.6},{f.intrinsics.fy * 1.6},{f.intrinsics.cx},{f.intrinsics.cy}"])
    d = json.loads(capsys.readouterr().out)
    assert rc in (0, 2) and d["warnings"] and "differ from the map camera" in d["warnings"][0]


def test_bad_maps_and_queries(setup, tmp_path, capsys):
    q = str(setup / "queries" / "000001.png")
    with MapWriter(tmp_path / "empty.db"):
        pass
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not a database at all" * 50)
    digest = hashlib.sha256(junk.read_bytes()).hexdigest()
    notimg = tmp_path / "notimage.png"
    notimg.write_text("hello")
    cases = [
        (["--map", str(tmp_path / "empty.db"), q], "no keyframes"),
        (["--map", str(junk), q], "not a dm-vo map"),
        (["--map", str(tmp_path / "missing.db"), q], "no such map file"),
        (["--map", str(setup / "map.db"), str(tmp_path / "missing.png")], "no such image"),
        (["--map", str(setup / "map.db"), str(notimg)], "not a readable image"),
        (["--map", str(setup / "map.db"), str(tmp_path / "emptydir")], "no such image"),
        (["--map", str(setup / "map.db"), q, "--top-k", "0"], "top-k", 2),  # checked when parsed: usage error
        (["--map", str(setup / "map.db"), q, "--matcher", "nope"], "unknown matcher"),
    ]
    for args, words, *code in cases:
        assert main(["relocalize", *args]) == (code[0] if code else 1), args
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err, (args, err)
    assert hashlib.sha256(junk.read_bytes()).hexdigest() == digest


def test_config_file(setup, tmp_path, capsys):
    cfg = tmp_path / "reloc.yaml"
    cfg.write_text("relocalization:\n  min_inliers: 100000\n")
    q = str(setup / "queries" / "000001.png")
    assert main(["relocalize", "--map", str(setup / "map.db"), q, "--json", "--config", str(cfg)]) == 2
    assert "100000" in json.loads(capsys.readouterr().out)["reason"]
    cfg.write_text("min_inlier: 3\n")
    assert main(["relocalize", "--map", str(setup / "map.db"), q, "--config", str(cfg)]) == 1
    assert "unknown relocalization option" in capsys.readouterr().err


def test_large_query_is_downscaled_with_its_intrinsics_and_absurd_one_refused(setup, tmp_path, capsys, monkeypatch):
    import struct
    import zlib

    import dm_vo.frame_checks as frame_checks

    monkeypatch.setattr(frame_checks, "DEFAULT_MAX_IMAGE_SIDE", 320)  # the 2048 default, scaled to this map
    f = _frames()[3]
    big = tmp_path / "big.png"
    cv2.imwrite(str(big), cv2.resize(f.image, (640, 480), interpolation=cv2.INTER_LINEAR))
    K = f.intrinsics.scaled(640, 480)  # the query camera, in the query's own pixels
    rc = main(["relocalize", "--map", str(setup / "map.db"), str(big), "--json",
               "--intrinsics", f"{K.fx},{K.fy},{K.cx},{K.cy}"])
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert rc == 0 and d["localized"] and "downscaled from 640x480 to 320x240" in cap.err
    assert not d["warnings"]  # the scaled intrinsics agree with the map camera
    t, r = _err(np.array(d["pose"]), f.gt_pose)
    assert t < 0.05 and r < 2.0
    ihdr = struct.pack(">IIBBBBB", 20000, 20000, 8, 0, 0, 0, 0)
    huge = tmp_path / "huge.png"  # header only: refused before decoding
    huge.write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
                     + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))
    assert main(["relocalize", "--map", str(setup / "map.db"), str(huge)]) == 1
    err = capsys.readouterr().err
    assert "image is 20000x20000 (400 MPix), above the 100 MPix limit" in err and len(err.strip().splitlines()) == 1


def test_mirrored_keyframe_and_far_off_intrinsics_are_not_localized(setup, tmp_path, capsys):
    """Issue #16 class 3: both were answered "localized" with a confident wrong pose; now exit 2 with a reason."""
    f = _frames()[4]  # a map keyframe
    cv2.imwrite(str(tmp_path / "mirrored.png"), np.ascontiguousarray(f.image[:, ::-1]))
    rc = main(["relocalize", "--map", str(setup / "map.db"), str(tmp_path / "mirrored.png"), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 2 and d["localized"] is False and d["pose"] is None and d["tum"] is None and d["reason"] != "ok"
    assert any(not c["passed"] for c in d["checks"])
    q = str(setup / "queries" / "000005.png")
    K = _frames()[5].intrinsics
    rc = main(["relocalize", "--map", str(setup / "map.db"), q, "--json", f"--intrinsics=1000,1000,{K.cx},{K.cy}"])
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert rc == 2 and d["pose"] is None and "check --intrinsics" in d["reason"]
    assert "NOT localized" in cap.err and "warning" in cap.err
    rc = main(["relocalize", "--map", str(setup / "map.db"), q, "--json", f"--intrinsics={_K(_frames()[5])}"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["localized"] and all(c["passed"] for c in d["checks"])
