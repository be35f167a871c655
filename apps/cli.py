"""The ``dm-vo`` command: one sub-command per module ``apps/cmd_<name>.py``.

Each command module defines ``register(subparsers)`` which adds its parser and sets ``func(args) -> int``.
User errors (``DmVoError``, ``MatcherError``) print one line to stderr and exit non-zero, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = ["run", "map", "relocalize", "match", "synth", "convert", "eval", "train", "bench"]


def build_parser() -> argparse.ArgumentParser:
    from apps.user_errors import OneLineArgumentParser

    parser = OneLineArgumentParser(
        prog="dm-vo", description="Visual odometry and relocalization with the DeepMatcher matcher."
    )
    from dm_vo import __version__

    parser.add_argument("--version", action="version", version=f"dm-vo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"apps.cmd_{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from apps.user_errors import report_user_errors

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, or a one-line usage error (exit 2)
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return report_user_errors(f"dm-vo {args.command}", lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
