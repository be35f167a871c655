"""``dm-vo match`` smoke test through the real entry point, and its one-line errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from apps.cli import main
from matcher.checkpoint import save_checkpoint
from matcher.config import load_preset
from matcher.model import DeepMatcher


@pytest.fixture
def pair(tmp_path):
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8), (5, 5), 0)
    p0, p1 = tmp_path / "a.png", tmp_path / "b.jpg"
    cv2.imwrite(str(p0), img)
    cv2.imwrite(str(p1), img[10:110, 20:150])
    torch.manual_seed(0)
    net = DeepMatcher(load_preset("deepmatcher-cpu", dict(
        stem_dim=8, backbone_widths=[8, 16, 32], coarse_dim=32, fine_dim=16, num_units=1, fine_units=1,
        fine_head_dim=32, resolution=[96, 64], match_threshold=0.0, confidence_threshold=0.0)))
    ck = save_checkpoint(tmp_path / "tiny.pt", net)
    return p0, p1, ck


def test_match_draws_and_prints_summary(pair, tmp_path, capsys):
    p0, p1, ck = pair
    out = tmp_path / "out" / "m.png"
    rc = main(["match", str(p0), str(p1), "--out", str(out), "--weights", str(ck), "--precision", "fp32"])
    assert rc == 0
    line = capsys.readouterr().out.strip()
    assert len(line.splitlines()) == 1 and "matches" in line and "deepmatcher-cpu" in line
    assert "(network input 88x64 vs 80x64)" in line  # 160x120 and 130x100 fitted into the checkpoint's 96x64 box
    k = int(line.split()[0])
    assert k > 0
    drawn = cv2.imread(str(out))
    assert drawn is not None and drawn.shape == (120, 160 + 130, 3)


def test_match_with_the_photometric_refinement_says_how_many_it_moved(pair, tmp_path, capsys):
    p0, p1, ck = pair
    out = tmp_path / "m.png"
    rc = main(["match", str(p0), str(p1), "--out", str(out), "--weights", str(ck), "--precision", "fp32", "--subpixel"])
    line = capsys.readouterr().out.strip()
    assert rc == 0 and out.is_file() and "% of the matches refined photometrically" in line


def test_bad_paths_are_one_line_errors(pair, tmp_path, capsys):
    p0, _, ck = pair
    rc = main(["match", str(p0), str(tmp_path / "nope.png"), "--weights", str(ck)])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and len(err.splitlines()) == 1 and "nope.png" in err
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    rc = main(["match", str(p0), str(junk), "--weights", str(ck)])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and len(err.splitlines()) == 1 and "not a readable image" in err
    bad_ck = tmp_path / "bad.pt"
    bad_ck.write_bytes(b"zzz")
    rc = main(["match", str(p0), str(p0), "--weights", str(bad_ck), "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and len(err.splitlines()) == 1 and "checkpoint" in err
    assert not (tmp_path / "x.png").exists()


def test_drawing_is_tagged_so_the_next_run_may_replace_it_but_not_a_users_png(tmp_path, capsys):
    from apps.cmd_match import _save
    from dm_vo.output_guard import png_tag

    canvas = np.full((20, 30, 3), 128, np.uint8)
    ours = tmp_path / "matches.png"
    _save(str(ours), canvas)
    assert png_tag(ours) == "match" and cv2.imread(str(ours)).shape == (20, 30, 3)
    users = tmp_path / "users.png"
    cv2.imwrite(str(users), canvas)
    before = users.read_bytes()
    img = tmp_path / "img.png"
    cv2.imwrite(str(img), canvas)
    assert main(["match", str(img), str(img), "--out", str(users)]) == 1
    err = capsys.readouterr().err
    assert "not written by dm-vo match; pass --overwrite" in err and err.count("\n") == 1
    assert users.read_bytes() == before
    for bad, words in [(b"", "empty file (0 bytes)"), (b"\x89PNG\r\n\x1a\n" + bytes(64), "not a readable image")]:
        (tmp_path / "bad.png").write_bytes(bad)
        assert main(["match", str(tmp_path / "bad.png"), str(img), "--out", str(ours)]) == 1
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1 and "Traceback" not in err


def test_match_with_the_covisible_rematch_finds_more_on_a_zoomed_pair(tmp_path, capsys):
    """Shipped weights; image 1 is image 0's centre zoomed 1.5x (tests/test_covisible.py has the accuracy)."""
    from tests.test_covisible import zoomed_pair

    img0, img1, _ = zoomed_pair(1.5)
    p0, p1 = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(p0), img0)
    cv2.imwrite(str(p1), img1)
    counts = {}
    for extra in ([], ["--covisible"]):
        rc = main(["match", str(p0), str(p1), "--out", str(tmp_path / f"m{len(extra)}.png"), "--precision", "fp32",
                   *extra])
        assert rc == 0
        counts[bool(extra)] = int(capsys.readouterr().out.split()[0])
    assert counts[True] > 1.3 * counts[False]
