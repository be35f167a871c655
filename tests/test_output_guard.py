"""dm_vo.output_guard: which output paths a command may write or replace (never an input, ., ~, / or a user's file)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.output_guard import (MARKER, check_output, foreign_entries, json_with_keys, png_tag, tag_png,
                                update_marker, write_marker)


@pytest.fixture
def place(tmp_path, monkeypatch):
    """A working directory with an input folder, a user's folder and a user's file."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "src" / "color").mkdir(parents=True)
    (tmp_path / "src" / "color" / "0.jpg").write_bytes(b"jpeg")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    (tmp_path / "file.txt").write_text("keep")
    return tmp_path


@pytest.mark.parametrize("out, overwrite, msg", [
    ("src", False, "is the input"),
    ("src", True, "is the input"),
    (".", True, "holds the input"),
    ("src/..", False, "holds the input"),
    ("mine", False, "already exists and is not a previous 'dm-vo run' result (it holds notes.txt)"),
    ("file.txt", False, "is a file"),
    ("file.txt", True, "is a file"),  # a folder never replaces a user's file, even with --overwrite
    ("file.txt/sub", True, "is a file, not a folder"),
    ("", False, "empty path"),
])
def test_refused_outputs(place, out, overwrite, msg):
    with pytest.raises(DmVoError, match=msg.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        check_output(out, "run", inputs=["src"], overwrite=overwrite)


def test_cwd_home_and_root_are_refused_even_without_inputs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "home" / "work").mkdir(parents=True)
    for out, what in [(".", "current directory"), ("/", "root directory"), (str(tmp_path / "home"), "home"),
                      (str(tmp_path), "current directory"), ("..", "current directory")]:
        with pytest.raises(DmVoError, match=what):
            check_output(out, "run", overwrite=True)
    check_output(tmp_path / "home" / "results", "run")  # a new folder under home is fine


def test_symlink_to_the_input_is_the_input(place):
    os.symlink(place / "src", place / "link")
    with pytest.raises(DmVoError, match="is the input"):
        check_output("link", "run", inputs=["src"], overwrite=True)
    os.symlink(place / "mine", place / "link2")
    with pytest.raises(DmVoError, match="symbolic link"):
        check_output("link2", "run", overwrite=True)


def test_allowed_outputs(place):
    assert check_output("new/deeper", "run", inputs=["src"]) == Path("new/deeper")
    assert check_output("src/results", "run", inputs=["src"])  # inside an input: nothing of it is replaced
    (place / "empty").mkdir()
    check_output("empty", "run")  # an empty folder has nothing to lose
    check_output("mine", "run", overwrite=True)  # explicit --overwrite


def test_previous_result_of_the_same_command_only(place):
    res = place / "res"
    res.mkdir()
    (res / "summary.json").write_text("{}")
    write_marker(res, "run")
    check_output(res, "run")
    with pytest.raises(DmVoError, match="not a previous 'dm-vo synth' result"):
        check_output(res, "synth")
    (res / "my_notes.txt").write_text("added by the user")
    with pytest.raises(DmVoError, match="holds files dm-vo run did not write \\(my_notes.txt\\)"):
        check_output(res, "run")
    check_output(res, "run", overwrite=True)


def test_legacy_results_without_marker(place):
    old = place / "old_run"
    old.mkdir()
    for n in ("summary.json", "trajectory.tum", "map.db"):
        (old / n).write_text("x")
    assert foreign_entries(old, "run") == (True, [])
    check_output(old, "run")
    (old / "photo.jpg").write_text("x")
    assert foreign_entries(old, "run") == (True, ["photo.jpg"])
    with pytest.raises(DmVoError):
        check_output(old, "run")


def test_update_marker_accumulates_entries(tmp_path):
    d = tmp_path / "ev"
    d.mkdir()
    update_marker(d, "eval", ["ape.json"])
    update_marker(d, "eval", ["rpe.json"])
    data = json.loads((d / MARKER).read_text())
    assert data["command"] == "eval" and data["entries"] == ["ape.json", "rpe.json"]
    assert not [p for p in d.iterdir() if p.name.endswith(".tmp")]


def test_single_file_outputs(place):
    check_output("out.db", "map", single_file=True)
    with pytest.raises(DmVoError, match="not written by dm-vo map; pass --overwrite"):
        check_output("file.txt", "map", single_file=True, is_ours=lambda p: False)
    check_output("file.txt", "map", single_file=True, is_ours=lambda p: True)
    check_output("file.txt", "map", single_file=True, overwrite=True)
    with pytest.raises(DmVoError, match="is a folder"):
        check_output("mine", "map", single_file=True, overwrite=True)
    with pytest.raises(DmVoError, match="is the input"):
        check_output("file.txt", "map", single_file=True, inputs=["file.txt"], overwrite=True)


def test_unwritable_place_is_found_before_the_work():
    if not os.path.isdir("/proc/self"):
        pytest.skip("needs /proc")
    # /proc refuses new files even for root (chmod would not: tests run as root)
    with pytest.raises(DmVoError, match="cannot write in /proc"):
        check_output("/proc/dm-vo-test-out", "run")


def test_png_tag_round_trip(tmp_path):
    ok, buf = cv2.imencode(".png", np.full((8, 9, 3), 77, np.uint8))
    data = tag_png(buf.tobytes(), "match")
    p = tmp_path / "m.png"
    p.write_bytes(data)
    assert png_tag(p) == "match"
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert back.shape == (8, 9, 3) and int(back[0, 0, 0]) == 77  # still a valid PNG
    plain = tmp_path / "plain.png"
    plain.write_bytes(buf.tobytes())
    assert png_tag(plain) is None and png_tag(tmp_path / "missing.png") is None
    with pytest.raises(ValueError):
        tag_png(b"not a png", "match")


def test_json_with_keys(tmp_path):
    p = tmp_path / "r.json"
    p.write_text(json.dumps({"checkpoint": "a", "rows": []}))
    assert json_with_keys("checkpoint", "rows")(p)
    assert not json_with_keys("checkpoint", "results")(p)
    p.write_text("not json")
    assert not json_with_keys("checkpoint")(p)


def test_top_level_folders_and_mount_points_are_never_replaced(monkeypatch):
    monkeypatch.chdir("/")  # from a checkout under /tmp the cwd rule would answer first
    for d in ("/tmp", "/proc"):
        if os.path.isdir(d):
            with pytest.raises(DmVoError, match="top-level or mount-point|cannot write"):
                check_output(d, "run", overwrite=True)
