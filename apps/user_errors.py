"""The one-line error contract shared by every entry point (``dm-vo`` and the ``python -m apps.*`` scripts).

User errors (``DmVoError``, ``MatcherError``) print ``<prog>: error: <message>`` to stderr and return their exit
code; OS errors that reach the entry point (permission denied, read-only file system, disk full) are reported the
same way with the path and the system's reason; Ctrl-C returns 130, SIGTERM 143 (both unwind so temporaries are
removed), a closed stdout pipe 0; command-line mistakes print one line and return 2. Never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
import threading
from typing import Callable, Iterator, NoReturn


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so ``with`` blocks unwind (temporaries removed) like on Ctrl-C."""


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line (``<prog>: error: <what>; see <prog> --help``), exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}; see '{self.prog} --help'\n")


def os_error_line(e: OSError) -> str:
    """``<path>: <system reason> (errno N); <what to do>`` for an OS error."""
    where = e.filename if e.filename is not None else "file system"
    if e.filename2 is not None:
        where = f"{where} -> {e.filename2}"
    reason = e.strerror or str(e) or type(e).__name__
    code = f" ({errno.errorcode.get(e.errno, e.errno)})" if e.errno else ""
    return f"{where}: {reason}{code}; check the path, its permissions and the free disk space"


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into ``Terminated`` for the duration (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    owner = os.getpid()

    def handler(signum, frame):
        if os.getpid() != owner:  # a forked worker inherited the handler: die as SIGTERM intends
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise Terminated()

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def report_user_errors(prog: str, run: Callable[[], int | None]) -> int:
    """``run()``'s exit code, or the exit code of the user error it raised, reported on one line."""
    from dm_vo.errors import DmVoError
    from matcher.errors import MatcherError

    try:
        with sigterm_as_interrupt():
            return int(run() or 0)
    except (DmVoError, MatcherError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return int(getattr(e, "exit_code", 1))
    except Terminated:
        print(f"{prog}: terminated (SIGTERM); no partial output was kept", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as e:  # last resort: commands check their outputs up front, but a disk can fill mid-run
        print(f"{prog}: error: {os_error_line(e)}", file=sys.stderr)
        return 1
