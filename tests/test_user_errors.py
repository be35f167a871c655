"""The shared one-line error contract of the entry points (apps/user_errors.py)."""

from __future__ import annotations

import pytest

from apps.user_errors import report_user_errors
from dm_vo.errors import DmVoError
from matcher.errors import MatcherError


class _ExitTwo(DmVoError):
    exit_code = 2


def _raise(exc: BaseException):
    def run():
        raise exc
    return run


@pytest.mark.parametrize("exc, code", [
    (DmVoError("in.mcap: no image topic; pass --topic"), 1),
    (_ExitTwo("query.jpg: not localized; add keyframes near it"), 2),  # a subclass's own exit code
    (MatcherError("x.pt: not a DeepMatcher checkpoint; pass a .pt from dm-vo train"), 1),
    (KeyboardInterrupt(), 130),
])
def test_user_errors_become_one_line_and_their_exit_code(capsys, exc, code):
    assert report_user_errors("dm-vo run", _raise(exc)) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dm-vo run: ")
    assert "Traceback" not in err


def test_return_value_passes_through_and_none_is_success():
    assert report_user_errors("p", lambda: 3) == 3
    assert report_user_errors("p", lambda: None) == 0


def test_programming_errors_are_not_swallowed():
    with pytest.raises(ZeroDivisionError):
        report_user_errors("p", lambda: 1 / 0)


@pytest.mark.parametrize("exc, words", [
    (OSError(30, "Read-only file system", "/mnt/ro/out/summary.json"), ["/mnt/ro/out/summary.json", "Read-only",
                                                                          "EROFS"]),
    (PermissionError(13, "Permission denied", "/data/x"), ["/data/x", "Permission denied", "EACCES"]),
    (OSError(28, "No space left on device", "runs/a/map.db"), ["runs/a/map.db", "No space left", "ENOSPC"]),
    (OSError("something odd"), ["file system", "something odd"]),
])
def test_os_errors_are_one_line_with_path_and_reason(capsys, exc, words):
    assert report_user_errors("dm-vo run", _raise(exc)) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dm-vo run: error: ") and "Traceback" not in err
    assert all(w in err for w in words) and "free disk space" in err


def test_sigterm_unwinds_like_ctrl_c_and_exits_143(capsys):
    import os
    import signal

    cleaned = []

    def run():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(100):  # the handler raises at the next bytecode boundary
                pass
        finally:
            cleaned.append(True)  # with-blocks (atomic_dir) unwind the same way

    before = signal.getsignal(signal.SIGTERM)
    assert report_user_errors("dm-vo run", run) == 143
    assert cleaned == [True] and signal.getsignal(signal.SIGTERM) is before
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "terminated" in err


def test_usage_errors_are_one_line_exit_2(capsys):
    from apps.cli import main

    assert main(["run"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dm-vo run: error: ") and "--help" in err
    assert main(["--version"]) == 0


def test_forked_worker_inheriting_the_handler_dies_by_sigterm_quietly():
    import os
    import signal
    import time

    def run():
        pid = os.fork()
        if pid == 0:  # a process-pool worker: pool.terminate() sends it SIGTERM
            try:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(2)
            except BaseException:
                os._exit(3)  # the handler raised in the child: it would print a traceback
            os._exit(4)
        _, status = os.waitpid(pid, 0)
        return 10 if os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM else 11

    assert report_user_errors("p", run) == 10
