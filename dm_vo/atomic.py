"""Atomic writes: results appear complete or not at all, never half-written.

Temporaries live beside the output as ``.<name>.<pid>.<random>.tmp`` so that one left behind by a killed process
(SIGKILL, OOM) is recognised as ours and removed, with a warning, by the next write into the same place.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Iterator

_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[A-Za-z0-9_]+\.tmp$")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temp_prefix(path: Path) -> str:
    return f".{path.name}.{os.getpid()}."


def _pid_alive_since(pid: int) -> float | None:
    """Start time (epoch seconds, approximate) of live process ``pid``, 0.0 if unknown, None if it is not running."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass  # alive, another user's
    except OverflowError:
        return None
    return _process_start_time(pid)


def _process_start_time(pid: int) -> float:
    """Start of process ``pid`` in epoch seconds from /proc (0.0 where unknown; /proc/<pid>'s own inode times
    are not the start time, they are set when the entry is first looked at)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        ticks = int(stat[stat.rindex(")") + 2:].split()[19])  # field 22, after the parenthesised command name
        with open("/proc/stat") as f:
            btime = next(int(line.split()[1]) for line in f if line.startswith("btime "))
        return btime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return 0.0


def remove_stale_temps(path: str | os.PathLike) -> list[Path]:
    """Remove our temporaries for ``path`` left by processes that no longer run; returns what was removed.

    Only names of our own pattern for this very output are touched, and only when their pid is not running (or
    was started after the temporary was last written, i.e. the pid was reused). Each removal prints a warning.
    """
    path = Path(path)
    removed: list[Path] = []
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return removed
    for e in entries:
        m = _TEMP_RE.match(e.name)
        if not m or m.group("name") != path.name or int(m.group("pid")) == os.getpid():
            continue
        try:
            mtime = e.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        since = _pid_alive_since(int(m.group("pid")))
        if since is not None and (since == 0.0 or since <= mtime + 2.0):  # btime has 1 s steps
            continue  # a live process may still be writing it
        target = Path(e.path)
        try:
            if e.is_dir(follow_symlinks=False):
                shutil.rmtree(target)
            else:
                target.unlink()
        except OSError:
            continue
        age = time.time() - mtime
        print(f"warning: {target}: removed a temporary left by an interrupted dm-vo (pid {m.group('pid')}, "
              f"{age / 60:.0f} min old)", file=sys.stderr)
        removed.append(target)
    return removed


def make_temp(path: str | os.PathLike, directory: bool = False) -> Path:
    """A new private temporary file (or folder) beside ``path``, named so it is recognisable as ours; stale ones
    of earlier killed runs are removed first."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(path)
    if directory:
        return Path(tempfile.mkdtemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent))
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent)
    os.close(fd)
    return Path(tmp)


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM back for a few operations that must not be cut in half, so an interrupt can land neither
    between a temporary's creation and the ``try`` that removes it nor between two renames (nor inside a
    constructor whose half-built object would fail in its finaliser); it is acted on when the block ends.

    Python runs signal handlers in the main thread only, so a block elsewhere cannot be interrupted anyway. The
    handlers are swapped rather than the signals masked: a process-directed signal goes to any thread that does
    not mask it (torch's workers), and Python would still run its handler in the main thread at once.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    wanted = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda signum, frame: held.append(signum)) for s in wanted}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        if held:
            handler = previous[held[0]]
            if callable(handler):
                handler(held[0], None)
            elif handler in (None, signal.SIG_DFL):
                signal.raise_signal(held[0])


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary file path beside ``path``; on success it is renamed onto ``path``.

    The temporary file lives in the same directory so ``os.replace`` is atomic. On error it is removed.
    """
    path = Path(path)
    tmp_path: Path | None = None
    try:
        with interrupts_deferred():
            tmp_path = make_temp(path)
            os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; results should get normal permissions
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        if tmp_path is not None:
            tmp_path.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 RENAME_EXCHANGE); False where the system cannot."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _remove_tree(path: Path, attempts: int = 5) -> None:
    """Remove a temporary folder, trying again briefly while it is not empty: a library thread (the rerun
    recording's writer) may still be closing a file in it when the main thread unwinds."""
    for k in range(attempts):
        shutil.rmtree(path, ignore_errors=True)
        if not os.path.lexists(path):
            return
        time.sleep(0.05 * (k + 1))


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, overwrite: bool = True, command: str | None = None) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; on success it replaces ``path`` as a whole.

    A failed run leaves ``path`` exactly as it was (absent, or the previous complete result). ``command``: mark
    the result as written by ``dm-vo command`` (``dm_vo.output_guard``), so a later run may replace it. Which
    existing ``path`` may be replaced is decided before the work by ``dm_vo.output_guard.check_output``; here an
    existing file or link is never replaced by the folder.
    """
    path = Path(path)
    tmp: Path | None = None
    try:
        with interrupts_deferred():
            tmp = make_temp(path, directory=True)
            os.chmod(tmp, 0o777 & ~_umask())
        yield tmp
        with interrupts_deferred():  # an interrupt between the two renames below would lose both results
            if command is not None:
                from dm_vo.output_guard import write_marker

                write_marker(tmp, command)
            if os.path.lexists(path):
                if not overwrite:
                    raise FileExistsError(errno.EEXIST, "already exists", str(path))
                if os.path.islink(path) or not path.is_dir():
                    raise NotADirectoryError(errno.ENOTDIR, "exists and is not a folder; not replaced", str(path))
                if not _exchange(tmp, path):  # the old result moves into tmp, removed below
                    old = path.with_name(f"{_temp_prefix(path)}old.tmp")
                    os.replace(path, old)
                    os.replace(tmp, path)
                    tmp = old
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                os.replace(tmp, path)
    except BaseException:
        if tmp is not None:
            _remove_tree(tmp)
        raise
