"""Where a command may put its result: the one check every command runs on its output path before any work.

An existing output is replaced only when it is a previous result of the same command (a folder carrying our
marker ``.dm-vo-result.json`` and nothing we did not write, or a single file in our own format) or with
``--overwrite``. An input, a folder holding an input, the current directory, the home directory and ``/`` (or a
folder above any of them), a top-level folder (``/tmp``, ``/data``) and a mount point are refused even with
``--overwrite``; a user's file is never replaced by a folder.
The nearest existing folder of the output is probed for writability so a read-only or foreign place fails up
front, not after the work.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import tempfile
from pathlib import Path
from typing import Callable, Iterable

from dm_vo.errors import DmVoError

MARKER = ".dm-vo-result.json"

# Result folders written before the marker existed: (files one of which must be present, every file it may hold).
_LEGACY: dict[str, tuple[set[str], set[str]]] = {
    "run": ({"summary.json"}, {"summary.json", "trajectory.tum", "keyframes.tum", "map.db", "trajectory.png",
                               "recording.rrd"}),
    "train": ({"last.pt", "metrics.jsonl"}, {"last.pt", "best.pt", "metrics.jsonl", "loss.png"}),
}


def _real(p: str | os.PathLike) -> Path:
    return Path(os.path.realpath(os.fspath(p)))  # no expanduser: a literal '~' is written as './~'


def _contains(outer: Path, inner: Path) -> bool:
    """``inner`` is ``outer`` or lies below it (both resolved)."""
    return inner == outer or outer in inner.parents


def _protected() -> list[tuple[str, Path]]:
    places = [("the current directory", Path.cwd()), ("the root directory", Path("/"))]
    home = os.path.expanduser("~")
    if home and home != "~":
        places.append(("your home directory", Path(home)))
    return [(what, _real(p)) for what, p in places]


def write_marker(folder: str | os.PathLike, command: str, entries: Iterable[str] | None = None) -> None:
    """Mark ``folder`` as a result of ``dm-vo command``, listing its top-level entries (all of them by default)."""
    from dm_vo import __version__

    folder = Path(folder)
    names = sorted(set(entries) if entries is not None else {p.name for p in folder.iterdir()} - {MARKER})
    data = {"command": command, "dm_vo_version": __version__, "entries": names,
            "written": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    tmp = folder / f".{MARKER}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, folder / MARKER)


def update_marker(folder: str | os.PathLike, command: str, new_entries: Iterable[str]) -> None:
    """Add ``new_entries`` to the marker of a folder a command writes into in place (``eval``, ``train``)."""
    folder = Path(folder)
    old = _read_marker(folder)
    have = set(old.get("entries", [])) if old and old.get("command") == command else set()
    write_marker(folder, command, have | set(new_entries))


def _read_marker(folder: Path) -> dict | None:
    try:
        data = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def foreign_entries(folder: str | os.PathLike, command: str) -> tuple[bool, list[str]]:
    """(is a result of ``command``, entries of ``folder`` that ``command`` did not write)."""
    folder = Path(folder)
    names = {p.name for p in folder.iterdir()} - {MARKER}
    marker = _read_marker(folder)
    if marker is not None:
        if marker.get("command") != command:
            return False, sorted(names)
        return True, sorted(names - set(marker.get("entries") or []))
    if command in _LEGACY:
        signature, allowed = _LEGACY[command]
        if names & signature:
            return True, sorted(names - allowed)
    return False, sorted(names)


def _why_not_replaceable(path: Path, command: str) -> str | None:
    """None when the existing folder ``path`` may be replaced without --overwrite, else the reason."""
    ours, extra = foreign_entries(path, command)
    if ours and not extra:
        return None
    if not ours and not extra:
        return None  # an empty folder: nothing to lose
    shown = ", ".join(extra[:3]) + (", ..." if len(extra) > 3 else "")
    if ours:
        return f"already exists and holds files dm-vo {command} did not write ({shown})"
    return f"already exists and is not a previous 'dm-vo {command}' result (it holds {shown})"


def check_writable_place(path: str | os.PathLike, option: str = "--out") -> None:
    """The nearest existing folder above ``path`` is a writable folder (probed with a temporary file, which also
    catches read-only file systems where permission bits say nothing, e.g. for root)."""
    p = Path(os.path.abspath(os.fspath(path)))
    anc = p.parent
    while not os.path.lexists(anc) and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise DmVoError(f"{path}: {anc} is a file, not a folder; choose another {option}")
    try:
        fd, probe = tempfile.mkstemp(prefix=".dm-vo-probe.", dir=anc)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise DmVoError(f"{path}: cannot write in {anc} ({e.strerror or e}); choose a writable {option}") from None


def check_output(
    path: str | os.PathLike,
    command: str,
    *,
    inputs: Iterable[str | os.PathLike] = (),
    overwrite: bool = False,
    single_file: bool = False,
    is_ours: Callable[[Path], bool] | None = None,
    option: str = "--out",
) -> Path:
    """Validate the output path of ``dm-vo command`` before any work starts; returns it as a ``Path``.

    ``single_file``: the result is one file (map.db, a PNG, an .mcap); ``is_ours(path)`` says whether an existing
    file is one we wrote (then it is replaced without ``--overwrite``). Raises a one-line ``DmVoError``.
    """
    if not os.fspath(path).strip():
        raise DmVoError(f"{option} '': empty path; give a {'file' if single_file else 'folder'} name")
    p = Path(path)
    real = _real(p)
    for inp in inputs:
        ri = _real(inp)
        if _contains(real, ri):
            what = "is the input" if real == ri else f"holds the input {inp}"
            raise DmVoError(f"{p}: {what}; writing there would replace it, choose another {option}")
    places = _protected()
    for what, place in sorted(places, key=lambda wp: wp[1] != real):  # "is /" before "holds the current directory"
        if _contains(real, place):
            is_it = "is" if real == place else "holds"
            raise DmVoError(f"{p}: {is_it} {what}; dm-vo never replaces it, give a new folder, e.g. {option} results")
    check_writable_place(p, option)
    if os.path.islink(p):
        raise DmVoError(f"{p}: is a symbolic link; give the real path or another {option}")
    if not os.path.lexists(p):
        return p
    if single_file:
        if not p.is_file():
            raise DmVoError(f"{p}: is a folder, not a file; give a file name for {option}")
        if overwrite or (is_ours is not None and is_ours(p)):
            return p
        raise DmVoError(f"{p}: already exists and was not written by dm-vo {command}; pass --overwrite to replace it "
                        f"or choose another {option}")
    if not p.is_dir():
        raise DmVoError(f"{p}: is a file; a result folder never replaces a file, choose another {option}")
    if real.parent == Path("/") or os.path.ismount(real):
        raise DmVoError(f"{p}: is a top-level or mount-point folder; dm-vo never replaces it, give a new folder "
                        f"inside it, e.g. {option} {p}/results")
    why = _why_not_replaceable(p, command)
    if why is not None and not overwrite:
        raise DmVoError(f"{p}: {why}; pass --overwrite to replace it or choose another {option}")
    return p


_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_KEY = b"dm-vo-result"


def tag_png(data: bytes, command: str) -> bytes:
    """PNG bytes with a ``tEXt`` chunk naming the command that wrote them, right after the header chunk."""
    import struct
    import zlib

    if not data.startswith(_PNG_SIG) or len(data) < 33:
        raise ValueError("not a PNG")
    body = b"tEXt" + _PNG_KEY + b"\0" + command.encode()
    chunk = struct.pack(">I", len(body) - 4) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    ihdr_end = 8 + 8 + 13 + 4  # signature, IHDR length+type, IHDR data, CRC
    return data[:ihdr_end] + chunk + data[ihdr_end:]


def png_tag(path: str | os.PathLike) -> str | None:
    """The command named by our ``tEXt`` chunk in PNG file ``path``, or None (not a PNG, or not ours)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return None
    if not head.startswith(_PNG_SIG):
        return None
    at = head.find(b"tEXt" + _PNG_KEY + b"\0")
    if at < 0 or at > 64:
        return None
    import struct

    length = struct.unpack(">I", head[at - 4:at])[0]
    return head[at + 4 + len(_PNG_KEY) + 1:at + 4 + length].decode("utf-8", "replace")


def json_with_keys(*keys: str) -> Callable[[Path], bool]:
    """``is_ours`` for a JSON report: the file is a JSON object holding all of ``keys`` (as our writer makes it)."""

    def is_ours(path: Path) -> bool:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            return False
        return isinstance(data, dict) and all(k in data for k in keys)

    return is_ours
