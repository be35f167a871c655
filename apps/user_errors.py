"""The one-line error contract shared by every entry point (``dm-vo`` and the ``python -m apps.*`` scripts).

User errors (``DmVoError``, ``MatcherError``) print ``<prog>: error: <message>`` to stderr and return their exit
code, Ctrl-C returns 130 and a closed stdout pipe 0; never a traceback.
"""

from __future__ import annotations

import sys
from typing import Callable


def report_user_errors(prog: str, run: Callable[[], int | None]) -> int:
    """``run()``'s exit code, or the exit code of the user error it raised, reported on one line."""
    from dm_vo.errors import DmVoError
    from matcher.errors import MatcherError

    try:
        return int(run() or 0)
    except (DmVoError, MatcherError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return int(getattr(e, "exit_code", 1))
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
