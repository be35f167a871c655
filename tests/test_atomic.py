"""dm_vo.atomic: complete-or-nothing writes, atomic folder swaps, and cleanup of temporaries a killed run left."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dm_vo.atomic import atomic_dir, atomic_path, make_temp, remove_stale_temps, write_text_atomic
from dm_vo.output_guard import MARKER


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_temporaries_carry_our_pid(tmp_path):
    t = make_temp(tmp_path / "out.json")
    assert t.name.startswith(f".out.json.{os.getpid()}.") and t.name.endswith(".tmp")
    d = make_temp(tmp_path / "res", directory=True)
    assert d.is_dir() and d.name.startswith(f".res.{os.getpid()}.")


def test_failed_write_leaves_nothing(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_dir_swaps_and_marks(tmp_path):
    out = tmp_path / "res"
    with atomic_dir(out, command="run") as tmp:
        (tmp / "summary.json").write_text("1")
    assert json.loads((out / MARKER).read_text())["entries"] == ["summary.json"]
    with atomic_dir(out, command="run") as tmp:
        (tmp / "summary.json").write_text("2")
    assert (out / "summary.json").read_text() == "2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]  # the old result went with the swap
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(out, command="run") as tmp:
            (tmp / "summary.json").write_text("3")
            raise KeyboardInterrupt
    assert (out / "summary.json").read_text() == "2" and sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_atomic_dir_never_replaces_a_file(tmp_path):
    f = tmp_path / "res"
    f.write_text("user data")
    with pytest.raises(NotADirectoryError):
        with atomic_dir(f) as tmp:
            (tmp / "x").write_text("1")
    assert f.read_text() == "user data" and sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_stale_temporaries_of_dead_processes_are_removed_with_a_warning(tmp_path, capsys):
    dead = _dead_pid()
    stale_dir = tmp_path / f".res.{dead}.abc123.tmp"
    stale_dir.mkdir()
    (stale_dir / "map.db").write_bytes(b"partial")
    stale_file = tmp_path / f".res.{dead}.zz9.tmp"
    stale_file.write_text("x")
    live = tmp_path / f".res.{os.getppid()}.live1.tmp"  # our parent is alive and older than the file
    live.mkdir()
    other = tmp_path / f".other.{dead}.abc.tmp"  # a different output's temporary: not ours to judge here
    other.mkdir()
    user = tmp_path / ".res.backup.tmp"  # no pid in the name: not our pattern
    user.mkdir()
    removed = remove_stale_temps(tmp_path / "res")
    assert sorted(removed) == sorted([stale_dir, stale_file])
    assert live.exists() and other.exists() and user.exists()
    err = capsys.readouterr().err
    assert err.count("warning:") == 2 and f"pid {dead}" in err


def test_reused_pid_is_recognised_by_age(tmp_path):
    stale = tmp_path / f".res.{os.getppid()}.old.tmp"
    stale.mkdir()
    long_ago = time.time() - 10 * 365 * 86400  # before our parent started: its pid was reused since
    os.utime(stale, (long_ago, long_ago))
    assert remove_stale_temps(tmp_path / "res") == [stale]


def test_next_write_into_the_same_place_cleans_up(tmp_path, capsys):
    stale = tmp_path / f".out.json.{_dead_pid()}.q1w2e3.tmp"
    stale.write_text("partial")
    write_text_atomic(tmp_path / "out.json", "{}")
    assert not stale.exists() and (tmp_path / "out.json").read_text() == "{}"
    assert "removed a temporary left by an interrupted dm-vo" in capsys.readouterr().err


@pytest.fixture
def other_thread():
    """A second live thread, as torch's workers are in a real run: a process-directed signal may go to it."""
    import threading

    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    yield
    stop.set()
    t.join()


@pytest.fixture
def interrupt():
    """``interrupt()`` sends this process SIGINT and returns once the signal has been received (the C-level
    handler has written to the wakeup fd), whichever thread the kernel gave it to; Python then runs the handler
    in the main thread at its next check. Without the wait a loaded machine may deliver it only later.
    SIGINT gets Python's default handler for the test: a shell starts background jobs with SIGINT ignored, and
    then the held interrupt is rightly dropped."""
    import select
    import signal
    import socket

    r, w = socket.socketpair()
    w.setblocking(False)
    old = signal.set_wakeup_fd(w.fileno())
    old_handler = signal.signal(signal.SIGINT, signal.default_int_handler)

    def send() -> None:
        os.kill(os.getpid(), signal.SIGINT)
        assert select.select([r], [], [], 10.0)[0], "SIGINT was not received within 10 s"
        r.recv(64)

    yield send
    signal.signal(signal.SIGINT, old_handler)
    signal.set_wakeup_fd(old)
    r.close()
    w.close()


@pytest.mark.parametrize("directory", [False, True])
def test_interrupt_while_the_temporary_is_made_leaves_nothing(tmp_path, monkeypatch, directory, other_thread,
                                                               interrupt):
    import dm_vo.atomic as atomic

    real = atomic.make_temp

    def make_then_interrupted(path, directory=False):
        t = real(path, directory=directory)
        interrupt()  # lands right after creation, before the caller holds the name
        return t

    monkeypatch.setattr(atomic, "make_temp", make_then_interrupted)
    with pytest.raises(KeyboardInterrupt):
        with (atomic_dir if directory else atomic_path)(tmp_path / "res") as tmp:
            (tmp / "x").write_text("1") if directory else tmp.write_text("1")
    assert list(tmp_path.iterdir()) == []


def test_interrupt_between_the_fallback_renames_keeps_a_complete_result(tmp_path, monkeypatch, other_thread,
                                                                       interrupt):
    import dm_vo.atomic as atomic

    out = tmp_path / "res"
    with atomic_dir(out, command="run") as tmp:
        (tmp / "summary.json").write_text("old")
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)  # a file system without RENAME_EXCHANGE
    real_replace, calls = os.replace, []

    def replace_then_interrupted(a, b):
        real_replace(a, b)
        calls.append(b)
        if len(calls) == 1:  # the old result has moved aside, the new one is not in place yet
            interrupt()

    monkeypatch.setattr(os, "replace", replace_then_interrupted)
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(out, command="run") as tmp:
            (tmp / "summary.json").write_text("new")
    monkeypatch.undo()
    assert (out / "summary.json").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_failed_folder_write_is_removed_even_while_another_thread_closes_a_file_in_it(tmp_path, monkeypatch):
    import shutil

    import dm_vo.atomic as atomic

    real, calls = shutil.rmtree, []

    def racing_rmtree(path, ignore_errors=False):
        real(path, ignore_errors=ignore_errors)
        calls.append(path)
        if len(calls) == 1:  # a writer thread (the rerun recording's) flushes its file into the folder just after
            Path(path).mkdir()
            (Path(path) / "recording.rrd").write_bytes(b"late")

    monkeypatch.setattr(atomic.shutil, "rmtree", racing_rmtree)
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(tmp_path / "res", command="run") as tmp:
            (tmp / "summary.json").write_text("half")
            raise KeyboardInterrupt
    assert len(calls) == 2 and list(tmp_path.iterdir()) == []
