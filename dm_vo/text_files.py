"""Small user text files (list files, trajectories): read whole, with one-line errors for binary or unreadable ones."""

from __future__ import annotations

from pathlib import Path

from dm_vo.errors import DmVoError


def read_text_lines(path: Path, what: str) -> list[str]:
    """Lines of a small text file (UTF-8, an optional BOM); DmVoError for binary or unreadable files."""
    try:
        return path.read_bytes().decode("utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise DmVoError(f"{path}: not a text file (invalid UTF-8); is this a {what}?") from None
    except OSError as e:
        raise DmVoError(f"{path}: cannot read ({e.strerror or e.__class__.__name__}); check the path and permissions") from None
