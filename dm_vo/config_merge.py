"""Config dataclasses merged with user mappings (YAML, command line): unknown keys, wrong types and values out of
range are one-line errors.

A config dataclass declares the ranges of its fields in a class attribute ``RANGES`` (field name -> ``Range`` or
``OneOf``) and may define ``validate() -> str | None`` (the problem, if any) for checks across fields; ``merge_config`` runs both on every
section it merges, so one mechanism covers every config (VO, frontend, geometry, graph, relocalization, ...).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from dm_vo.errors import DmVoError


@dataclass(frozen=True)
class Range:
    """Numeric range; ``lo_open``: the lower bound itself is excluded."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False

    def problem(self, v: Any) -> str | None:
        if isinstance(v, float) and math.isnan(v):
            return "must be a number, not NaN"
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return f"must be {self.describe()}"
        if self.hi is not None and v > self.hi:
            return f"must be {self.describe()}"
        return None

    def describe(self) -> str:
        if self.lo is not None and self.hi is not None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g} and <= {self.hi:g}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        return f"<= {self.hi:g}"


@dataclass(frozen=True)
class OneOf:
    choices: tuple

    def problem(self, v: Any) -> str | None:
        return None if v in self.choices else f"must be one of {', '.join(map(str, self.choices))}"


def at_least(lo: float) -> Range:
    return Range(lo=lo)


def above(lo: float) -> Range:
    return Range(lo=lo, lo_open=True)


def between(lo: float, hi: float) -> Range:
    return Range(lo=lo, hi=hi)


def one_of(*choices: Any) -> OneOf:
    return OneOf(tuple(choices))


POSITIVE = above(0)
NON_NEGATIVE = at_least(0)
FRACTION = between(0, 1)


def check_config(obj: Any, where: str) -> None:
    """Raise a one-line DmVoError when a field of ``obj`` is outside its declared range (``RANGES``), is NaN, or
    its cross-field ``validate()`` names a problem."""
    ranges = getattr(type(obj), "RANGES", {}) or {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, bool) or not isinstance(v, (int, float, str)):
            continue
        rule = ranges.get(f.name)
        if rule is None:
            problem = "must be a number, not NaN" if isinstance(v, float) and math.isnan(v) else None
        elif isinstance(rule, OneOf) or not isinstance(v, str):
            problem = rule.problem(v)
        else:
            problem = None
        if problem:
            raise DmVoError(f"{where}.{f.name}: {v!r} {problem}; fix the config file")
    validate = getattr(obj, "validate", None)
    problem = validate() if callable(validate) else None
    if problem:
        raise DmVoError(f"{where}: {problem}; fix the config file")


def _scalar(cur: Any, v: Any, where: str) -> Any:
    if isinstance(cur, bool) and not isinstance(v, bool):
        raise DmVoError(f"{where}: expected true/false, got {v!r}; fix the config file")
    if isinstance(cur, (int, float)) and not isinstance(cur, bool):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise DmVoError(f"{where}: expected a number, got {v!r}; fix the config file")
        if isinstance(cur, int) and not float(v).is_integer():
            raise DmVoError(f"{where}: expected a whole number, got {v!r}; fix the config file")
        return float(v) if isinstance(cur, float) else int(v)
    if isinstance(cur, str) and not isinstance(v, str):
        raise DmVoError(f"{where}: expected text, got {v!r}; fix the config file")
    return v


def shown_key(key: Any) -> str:
    """A key from a user's file for a one-line message: control characters (newlines, ...) escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(key))


def merge_config(obj: Any, values: dict, where: str, what: str = "key") -> Any:
    """Dataclass ``obj`` updated from a (nested) mapping; unknown keys and bad values raise a one-line DmVoError."""
    if not isinstance(values, dict):
        raise DmVoError(f"{where}: expected a mapping, got {type(values).__name__}; fix the config file")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    unknown = sorted(set(values) - set(fields), key=str)
    if unknown:
        raise DmVoError(f"{where}: unknown {what}(s) {', '.join(map(shown_key, unknown))}; valid: {', '.join(sorted(fields))}")
    updates = {}
    for k, v in values.items():
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            updates[k] = merge_config(cur, v or {}, f"{where}.{k}", what)
        elif isinstance(cur, dict):
            if not isinstance(v, dict):
                raise DmVoError(f"{where}.{k}: expected a mapping; fix the config file")
            updates[k] = dict(v)
        else:
            updates[k] = _scalar(cur, v, f"{where}.{k}")
    merged = dataclasses.replace(obj, **updates)
    check_config(merged, where)
    return merged
