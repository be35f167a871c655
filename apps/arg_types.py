"""argparse ``type=`` helpers shared by every command, so numeric options are checked when parsed.

A bad value is a one-line usage error naming the option (``--max-frames -1: must be >= 0``), exit code 2,
before any work starts.
"""

from __future__ import annotations

import argparse
import math
from typing import Callable


def _number(kind: type, lo: float | None, lo_open: bool, hi: float | None, what: str) -> Callable[[str], float]:
    name = {int: "a whole number", float: "a number"}[kind]

    def parse(text: str):
        try:
            v = kind(str(text).strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {name}") from None
        if kind is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise argparse.ArgumentTypeError(f"{text} must be {what}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"{text} must be {what}")
        return v

    parse.__name__ = f"{kind.__name__} {what}"  # argparse shows the name in "invalid <name> value"
    return parse


positive_int = _number(int, 0, True, None, "> 0")
non_negative_int = _number(int, 0, False, None, ">= 0")
positive_float = _number(float, 0.0, True, None, "> 0")
non_negative_float = _number(float, 0.0, False, None, ">= 0")
finite_float = _number(float, None, False, None, "finite")
fraction = _number(float, 0.0, False, 1.0, "within 0..1")


def int_at_least(lo: int) -> Callable[[str], int]:
    return _number(int, lo, False, None, f">= {lo}")
