"""The real ``dm-vo`` CLI against generated bad inputs (issue #16): every one gets the documented exit code and a
one-line error on stderr, never a traceback, and no file that existed before is changed or lost.

Inputs are tiny and made once per module: a 6-frame synthetic ScanNet export (96x72, procedural textures), a
previous ``dm-vo run`` result, trajectories, images, configs and a malicious checkpoint. Most cases run
``apps.cli.main`` in-process (the real entry point); a few run ``python -m apps.cli`` in a subprocess to prove the
process exit code and the absence of a traceback, and one sends SIGTERM mid-run.

A read-only output folder is simulated with paths under ``/proc`` (no file can be created there, even by root;
tests run as root, which ignores chmod) and with an output path below an existing file.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from apps.cli import main
from dm_vo.output_guard import MARKER

REPO = Path(__file__).resolve().parents[1]
SENTINEL = "PWNED"  # the malicious checkpoint creates this file if it is ever executed


class _Evil:
    def __reduce__(self):
        return (os.system, (f"touch {SENTINEL}",))


def _tum(path: Path, poses: list[tuple[float, float, float]], nan_rows=(), all_nan=False) -> None:
    lines = []
    for i, (x, y, z) in enumerate(poses):
        vals = [x, y, z] if not (all_nan or i in nan_rows) else [float("nan"), y, z]
        lines.append(f"{i * 0.1:.3f} " + " ".join(f"{v:.5f}" for v in vals) + " 0 0 0 1")
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    w = tmp_path_factory.mktemp("robust")
    assert main(["synth", str(w / "seq"), "--frames", "6", "--size", "96x72", "--textures", "procedural",
                 "--quiet", "--seed", "1"]) == 0
    assert main(["run", str(w / "seq"), "--out", str(w / "prev_run"), "--max-frames", "3", "--no-progress",
                 "--matcher", "sift"]) == 0
    (w / "mine").mkdir()
    (w / "mine" / "notes.txt").write_text("the user's own notes")
    (w / "file.txt").write_text("the user's own file")
    img = cv2.imread(str(next((w / "seq" / "color").iterdir())))
    cv2.imwrite(str(w / "img.png"), img)
    cv2.imwrite(str(w / "user.png"), img)  # a PNG we did not write
    (w / "empty.png").write_bytes(b"")
    (w / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(200)))
    path = [(np.cos(0.3 * i), np.sin(0.3 * i), 0.1 * i) for i in range(12)]
    _tum(w / "gt.txt", path)
    _tum(w / "est_nan.txt", path, nan_rows=(4,))
    _tum(w / "est_allnan.txt", path, all_nan=True)
    (w / "train_run").mkdir()
    with open(w / "train_run" / "last.pt", "wb") as f:
        pickle.dump(_Evil(), f, protocol=4)
    cfgs = {
        "neg_lost.yaml": "frontend:\n  max_lost_frames: -5\n",
        "zero_recent.yaml": "frontend:\n  recent_keyframes: 0\n",
        "neg_thresh.yaml": "two_view:\n  threshold_px: -1\n",
        "matcher_opt.yaml": "matcher: sift\nmatcher_options:\n  n_feature: 500\n",
        "unknown_key.yaml": "fronted:\n  max_lost_frames: 3\n",
        "nan.yaml": "frontend:\n  depth_max: .nan\n",
        "float_int.yaml": "frontend:\n  recent_keyframes: 2.5\n",
        "method.yaml": "two_view:\n  method: lmeds\n",
        "depth_order.yaml": "frontend:\n  depth_min: 80.0\n",
        "broken.yaml": "frontend: [unclosed\n",
        "reloc_bad.yaml": "top_k: -1\n",
        "confidence.yaml": "pnp:\n  confidence: 2\n",
    }
    for name, text in cfgs.items():
        (w / name).write_text(text)
    return w


def _tree(root: Path) -> dict[str, str]:
    """Every file and folder below ``root`` (hidden ones too) with a content hash."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root) + "/"] = "dir"
        for f in filenames:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = hashlib.sha256(Path(p).read_bytes()).hexdigest()
    return out


HOME = str(Path.home())

# (id, argv, exit code, text the one-line error must contain)
CASES = [
    # 1. outputs that must never be replaced
    ("run-out-is-input", ["run", "seq", "--out", "seq"], 1, "is the input"),
    ("run-out-is-input-overwrite", ["run", "seq", "--out", "seq", "--overwrite"], 1, "is the input"),
    ("run-out-ancestor", ["run", "seq/color", "--out", "seq"], 1, "holds the input"),
    ("run-out-cwd", ["run", "seq", "--out", "."], 1, "holds the input"),
    ("run-out-cwd-elsewhere", ["run", "../robust_missing_src", "--out", "."], 1, "current directory"),
    ("run-out-home", ["run", "seq", "--out", HOME, "--overwrite"], 1, "home directory"),
    ("run-out-root", ["run", "seq", "--out", "/", "--overwrite"], 1, "/: "),
    ("run-out-user-folder", ["run", "seq", "--out", "mine"], 1, "not a previous 'dm-vo run' result"),
    ("run-out-user-file", ["run", "seq", "--out", "file.txt"], 1, "is a file"),
    ("run-out-user-file-overwrite", ["run", "seq", "--out", "file.txt", "--overwrite"], 1, "is a file"),
    ("run-out-other-result", ["run", "seq", "--out", "seq_copy_of_eval"], 1, "not a previous 'dm-vo run'"),
    ("run-out-readonly", ["run", "seq", "--out", "/proc/dm-vo-robust/out"], 1, "cannot write in /proc"),
    ("run-out-below-file", ["run", "seq", "--out", "file.txt/run"], 1, "is a file, not a folder"),
    # 2. option values checked at parse time / one-line errors
    ("run-max-frames-neg", ["run", "seq", "--out", "o", "--max-frames", "-5"], 2, "--max-frames: -5 must be >= 0"),
    ("run-max-frames-text", ["run", "seq", "--out", "o", "--max-frames", "ten"], 2, "not a whole number"),
    ("run-rerun-not-url", ["run", "seq", "--out", "o", "--rerun", "not-a-url"], 2, "not a rerun URL"),
    ("run-missing-source", ["run", "no_such_seq", "--out", "o"], 1, "no_such_seq"),
    # 6. config values and keys
    ("cfg-max-lost-neg", ["run", "seq", "--out", "o", "--config", "neg_lost.yaml"], 1, "max_lost_frames: -5"),
    ("cfg-recent-zero", ["run", "seq", "--out", "o", "--config", "zero_recent.yaml"], 1, "recent_keyframes: 0"),
    ("cfg-threshold-neg", ["run", "seq", "--out", "o", "--config", "neg_thresh.yaml"], 1, "threshold_px: -1"),
    ("cfg-matcher-option", ["run", "seq", "--out", "o", "--config", "matcher_opt.yaml"], 1,
     "unknown option(s) n_feature"),
    ("cfg-unknown-key", ["run", "seq", "--out", "o", "--config", "unknown_key.yaml"], 1, "unknown key(s) fronted"),
    ("cfg-nan", ["run", "seq", "--out", "o", "--config", "nan.yaml"], 1, "not NaN"),
    ("cfg-float-for-int", ["run", "seq", "--out", "o", "--config", "float_int.yaml"], 1, "whole number"),
    ("cfg-bad-choice", ["run", "seq", "--out", "o", "--config", "method.yaml"], 1, "must be one of"),
    ("cfg-depth-order", ["run", "seq", "--out", "o", "--config", "depth_order.yaml"], 1, "must be below depth_max"),
    ("cfg-pnp-confidence", ["run", "seq", "--out", "o", "--config", "confidence.yaml"], 1, "confidence: 2"),
    ("cfg-not-yaml", ["run", "seq", "--out", "o", "--config", "broken.yaml"], 1, "invalid YAML"),
    ("cfg-missing", ["run", "seq", "--out", "o", "--config", "nope.yaml"], 1, "no such config file"),
    ("reloc-cfg-bad", ["relocalize", "img.png", "--map", "prev_run/map.db", "--config", "reloc_bad.yaml"], 1,
     "top_k: -1"),
    # map
    ("map-out-is-input", ["map", "seq", "--out", "seq"], 1, "is the input"),
    ("map-out-user-file", ["map", "seq", "--out", "file.txt"], 1, "not written by dm-vo map"),
    ("map-out-folder", ["map", "seq", "--out", "mine", "--overwrite"], 1, "is a folder"),
    ("map-out-readonly", ["map", "seq", "--out", "/proc/dm-vo-robust.db"], 1, "cannot write in /proc"),
    ("map-max-frames-neg", ["map", "seq", "--out", "m.db", "--max-frames", "-1"], 2, "--max-frames: -1"),
    ("map-every-zero", ["map", "seq", "--out", "m.db", "--every", "0"], 2, "--every: 0 must be > 0"),
    ("map-max-dt-neg", ["map", "seq", "--out", "m.db", "--max-dt", "-1"], 2, "--max-dt"),
    # match
    ("match-empty-image", ["match", "empty.png", "img.png", "--out", "m.png"], 1, "empty file (0 bytes)"),
    ("match-corrupt-image", ["match", "img.png", "corrupt.png", "--out", "m.png"], 1, "not a readable image"),
    ("match-missing-image", ["match", "img.png", "none.png", "--out", "m.png"], 1, "no such image"),
    ("match-out-is-input", ["match", "img.png", "user.png", "--out", "img.png"], 1, "is the input"),
    ("match-out-user-png", ["match", "img.png", "img.png", "--out", "user.png"], 1, "not written by dm-vo match"),
    ("match-max-draw-zero", ["match", "img.png", "img.png", "--max-draw", "0"], 2, "--max-draw"),
    # eval
    ("eval-all-nan", ["eval", "ate", "gt.txt", "est_allnan.txt"], 1, "est_allnan.txt"),
    ("eval-out-is-input", ["eval", "ate", "gt.txt", "est_nan.txt", "--out", "gt.txt"], 1, "is the input"),
    ("eval-out-user-folder", ["eval", "ate", "gt.txt", "est_nan.txt", "--out", "mine"], 1, "not a previous"),
    ("eval-out-run-result", ["eval", "ate", "gt.txt", "est_nan.txt", "--out", "prev_run"], 1, "not a previous"),
    ("eval-out-readonly", ["eval", "ate", "gt.txt", "est_nan.txt", "--out", "/proc/dm-vo-ev"], 1, "cannot write"),
    ("eval-n-align", ["eval", "ate", "gt.txt", "est_nan.txt", "--n-align", "-3"], 2, "--n-align"),
    ("eval-max-diff", ["eval", "ate", "gt.txt", "est_nan.txt", "--max-diff", "-1"], 2, "--max-diff"),
    ("eval-rpe-delta", ["eval", "rpe", "gt.txt", "est_nan.txt", "--delta", "0"], 2, "--delta"),
    ("eval-missing", ["eval", "ate", "gt.txt", "nope.txt"], 1, "nope.txt"),
    ("eval-pairs-option", ["eval", "pairs", "--pairs", "p.txt", "--images", ".", "--matcher-option", "bogus=1"],
     1, "unknown option(s) bogus"),
    ("eval-pairs-seeds", ["eval", "pairs", "--pairs", "p.txt", "--images", ".", "--ransac-seeds", "0"], 2, "seeds"),
    ("eval-scannet-step", ["eval", "scannet", "--scans", ".", "--scenes", "all", "--out", "e", "--step", "0"], 2,
     "--step"),
    # synth
    ("synth-user-folder", ["synth", "mine", "--frames", "2", "--size", "32x24", "--quiet"], 1, "already exists"),
    ("synth-user-file-force", ["synth", "file.txt", "--frames", "2", "--size", "32x24", "--force"], 1, "is a file"),
    ("synth-cwd", ["synth", ".", "--frames", "2", "--size", "32x24", "--force"], 1, "current directory"),
    ("synth-home", ["synth", HOME, "--frames", "2", "--size", "32x24", "--force"], 1, "home directory"),
    ("synth-frames-zero", ["synth", "s2", "--frames", "0"], 1, "--frames 0"),
    # train
    ("train-max-steps", ["train", "--config", "c.yaml", "--max-steps", "0"], 2, "--max-steps"),
    ("train-time-budget", ["train", "--config", "c.yaml", "--time-budget", "-1"], 2, "--time-budget"),
    ("train-out-user-folder", ["train", "--config", str(REPO / "configs" / "train_cpu.yaml"), "--out", "mine"], 1,
     "not a previous 'dm-vo train' result"),
    ("relocalize-top-k", ["relocalize", "img.png", "--map", "prev_run/map.db", "--top-k", "0"], 2, "--top-k"),
]


@pytest.fixture
def in_world(world, monkeypatch):
    monkeypatch.chdir(world)
    (world / "seq_copy_of_eval").mkdir(exist_ok=True)
    (world / "seq_copy_of_eval" / MARKER).write_text('{"command": "eval", "entries": ["ape.json"]}')
    (world / "seq_copy_of_eval" / "ape.json").write_text("{}")
    return world


def _assert_one_line_error(err: str, code: int, text: str) -> None:
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert ": error: " in lines[0] and text in lines[0], err
    assert code != 2 or "--help" in lines[0]


def test_at_least_40_bad_inputs():
    assert len(CASES) >= 40 and len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("argv, code, text", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_gets_one_line_error_and_changes_nothing(in_world, capsys, argv, code, text):
    before = _tree(in_world)
    rc = main(list(argv))
    err = capsys.readouterr().err
    assert rc == code, err
    _assert_one_line_error(err, code, text)
    assert _tree(in_world) == before  # nothing changed, lost or left behind


def test_malicious_checkpoint_is_refused_not_run(in_world, capsys):
    before = _tree(in_world)
    rc = main(["train", "--config", str(REPO / "configs" / "train_cpu.yaml"), "--out", "train_run", "--resume"])
    err = capsys.readouterr().err
    assert rc == 1
    _assert_one_line_error(err, 1, "they were not run")
    assert not (in_world / SENTINEL).exists() and _tree(in_world) == before


def test_nan_coordinate_in_eval_ate_is_one_line_never_an_svd_failure(in_world, capsys, tmp_path):
    """The trajectory reader may refuse the NaN line (error naming file:line) or pass it on; then the metrics
    leave the pose out with a warning (dm_vo.eval.trajectory_metrics.drop_nonfinite). Either way: one line."""
    before = _tree(in_world)
    out = tmp_path / "ev"
    rc = main(["eval", "ate", "gt.txt", "est_nan.txt", "--out", str(out)])
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1
    if rc == 0:
        assert "1 pose(s) with NaN or inf" in err and (out / "ape.json").is_file() and (out / MARKER).is_file()
    else:
        assert rc == 1 and "dm-vo eval: error: est_nan.txt:5:" in err and not out.exists()
    assert _tree(in_world) == before


def test_eval_writes_into_its_own_folder_only(in_world, capsys, tmp_path):
    out = tmp_path / "ev"
    assert main(["eval", "ate", "gt.txt", "gt.txt", "--out", str(out)]) == 0
    assert main(["eval", "rpe", "gt.txt", "gt.txt", "--out", str(out)]) == 0  # our own folder: written into
    assert {"ape.json", "rpe.json", MARKER} <= {p.name for p in out.iterdir()}
    (out / "mine.txt").write_text("user")
    assert main(["eval", "ate", "gt.txt", "gt.txt", "--out", str(out)]) == 1
    assert "did not write (mine.txt)" in capsys.readouterr().err


def test_previous_result_is_replaced_and_overwrite_is_explicit(world, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    prev = tmp_path / "res"
    args = ["run", str(world / "seq"), "--max-frames", "3", "--no-progress", "--matcher", "sift", "--out"]
    assert main([*args, str(prev)]) == 0
    first = (prev / "summary.json").read_text()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".res.{int(dead.stdout)}.k1ll3d.tmp"  # what a SIGKILLed run leaves
    stale.mkdir()
    (stale / "map.db").write_bytes(b"partial")
    assert main([*args, str(prev)]) == 0  # a previous 'dm-vo run' result: replaced without --overwrite
    err = capsys.readouterr().err
    assert "removed a temporary left by an interrupted dm-vo" in err and not stale.exists()
    assert (prev / "summary.json").read_text() != first or (prev / MARKER).is_file()
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("x")
    assert main([*args, str(user)]) == 1
    assert (user / "notes.txt").exists()
    assert main([*args, str(user), "--overwrite"]) == 0  # explicit: the folder is replaced by the result
    assert (user / "summary.json").is_file() and not (user / "notes.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine", "res"]  # no temporaries left
    seq_before = _tree(world / "seq")
    assert main(["map", str(world / "seq"), "--out", "m.db", "--max-frames", "2"]) == 0
    assert main(["map", str(world / "seq"), "--out", "m.db", "--max-frames", "3"]) == 0  # our map: replaced
    assert _tree(world / "seq") == seq_before


def _cli(*argv: str, cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "apps.cli", *argv], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_subprocess_exit_codes_and_no_traceback(in_world):
    before = _tree(in_world)
    procs = [(_cli("run", "seq", "--out", "seq", cwd=in_world), 1, "is the input"),
             (_cli("map", "seq", "--out", "m.db", "--max-frames", "-1", cwd=in_world), 2, "--max-frames"),
             (_cli("match", "empty.png", "img.png", cwd=in_world), 1, "empty file")]
    for p, code, text in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == code, err
        _assert_one_line_error(err, code, text)
    assert _tree(in_world) == before


def test_sigterm_mid_run_leaves_no_output_and_no_temporary(world, tmp_path):
    src = tmp_path / "long"
    assert main(["synth", str(src), "--frames", "150", "--size", "96x72", "--textures", "procedural", "--quiet"]) == 0
    p = _cli("run", str(src), "--out", "res", "--no-progress", "--matcher", "sift", "--config",
             str(world / "slow.yaml"), cwd=tmp_path)
    deadline = time.time() + 90
    while time.time() < deadline and not list(tmp_path.glob(".res.*.tmp")) and p.poll() is None:
        time.sleep(0.02)
    assert p.poll() is None, p.communicate()[1]  # still running, its temporary folder exists
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 143 and "Traceback" not in err and "terminated" in err.splitlines()[-1], (p.returncode, err)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["long"], err


@pytest.fixture(scope="module", autouse=True)
def _slow_config(world):
    # the SIGTERM run must still be running when the signal comes: every frame a keyframe, no early stop
    (world / "slow.yaml").write_text("frontend:\n  kf_min_inliers: 100000\n")


def test_disk_full_mid_run_is_one_line_and_leaves_nothing(world, tmp_path, monkeypatch, capsys):
    import errno

    import dm_vo.vo_runner as vo_runner

    def full(path, traj):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(vo_runner, "write_tum", full)
    monkeypatch.chdir(tmp_path)
    rc = main(["run", str(world / "seq"), "--out", "res", "--max-frames", "3", "--no-progress", "--matcher", "sift"])
    err = capsys.readouterr().err
    assert rc == 1
    _assert_one_line_error(err, 1, "No space left on device (ENOSPC)")
    assert list(tmp_path.iterdir()) == []  # no result, no temporary
