"""``dm-vo synth`` through the real entry point: outputs, determinism, one-line errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from apps.cli import main
from dm_vo.output_guard import MARKER


def _digest(root: Path) -> str:
    """Hash of a file, or of a directory's relative names and contents.

    The result marker is left out: it records when the result was written, so two runs a second apart differ.
    """
    h = hashlib.sha256()
    if root.is_file():
        h.update(root.read_bytes())
        return h.hexdigest()
    for p in sorted(p for p in root.rglob("*") if p.is_file() and p.name != MARKER):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def test_scannet_command(tmp_path):
    out = tmp_path / "scene"
    rc = main(["synth", str(out), "--format", "scannet", "--frames", "5", "--size", "64x48", "--seed", "3",
               "--textures", "procedural", "--quiet"])
    assert rc == 0
    assert len(list((out / "color").glob("*.jpg"))) == 5
    assert len(list((out / "depth").glob("*.png"))) == 5
    assert len(list((out / "pose").glob("*.txt"))) == 5
    assert (out / "intrinsic" / "intrinsic_color.txt").is_file()


@pytest.mark.parametrize("fmt", ["scannet", "folder", "tum", "mcap-foxglove", "mcap-ros2"])
def test_same_seed_identical_bytes(tmp_path, fmt):
    suffix = ".mcap" if fmt.startswith("mcap") else ""
    args = ["--format", fmt, "--frames", "3", "--size", "48x32", "--seed", "11", "--textures", "procedural", "--quiet"]
    a, b, c = (tmp_path / f"{n}{suffix}" for n in "abc")
    assert main(["synth", str(a), *args]) == 0
    assert main(["synth", str(b), *args]) == 0
    assert main(["synth", str(c), *args[:-4], "12", *args[-3:]]) == 0
    assert _digest(a) == _digest(b)
    assert _digest(a) != _digest(c)


def test_mcap_default_format_and_no_depth(tmp_path):
    out = tmp_path / "s.mcap"
    assert main(["synth", str(out), "--frames", "2", "--size", "32x24", "--no-depth", "--quiet",
                 "--textures", "procedural"]) == 0
    from mcap.reader import make_reader

    with open(out, "rb") as fh:
        topics = {c.topic for c in make_reader(fh).get_summary().channels.values()}
    assert topics == {"/camera/image/compressed", "/camera/calibration", "/camera/pose_gt"}


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["--frames", "0"], "--frames 0: out of range"),
        (["--frames", "ten"], "--frames 'ten': not an integer"),
        (["--size", "640"], "--size '640': expected WxH"),
        (["--size", "8x8"], "must be within 16..4096"),
        (["--format", "kitti"], "--format 'kitti': unknown format"),
        (["--seed", "-1"], "--seed -1: out of range"),
        (["--jpeg-quality", "0"], "--jpeg-quality 0: out of range"),
        (["--fps", "abc"], "--fps 'abc': not a number"),
    ],
)
def test_bad_arguments_give_one_line_errors(tmp_path, capsys, argv, msg):
    out = tmp_path / "x"
    rc = main(["synth", str(out), "--quiet", *argv])
    err = capsys.readouterr().err
    assert rc != 0
    assert msg in err
    assert err.count("\n") == 1 and err.startswith("dm-vo synth: error:")
    assert not out.exists()


def test_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "x"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc = main(["synth", str(out), "--frames", "2", "--size", "32x24", "--quiet", "--textures", "procedural"])
    err = capsys.readouterr().err
    assert rc == 1 and "already exists" in err and err.count("\n") == 1
    assert (out / "keep.txt").read_text() == "mine"
    assert main(["synth", str(out), "--frames", "2", "--size", "32x24", "--quiet", "--force",
                 "--textures", "procedural"]) == 0
    assert not (out / "keep.txt").exists() and (out / "pose" / "1.txt").is_file()
    np.loadtxt(out / "pose" / "1.txt")
