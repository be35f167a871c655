"""Config dataclasses merged with user mappings (YAML, command line): the one merge routine of the project.

Defaults are the dataclass; ``merge_config`` returns a copy with a (nested) mapping applied, and unknown keys,
wrong types and values out of range are one-line errors. A config dataclass declares the ranges of its fields in a
class attribute ``RANGES`` (field name -> ``Range`` or ``OneOf``) and may define ``validate() -> str | None`` (the
problem, if any) for checks across fields; ``merge_config`` runs both on every section it merges.

It lives in matcher/ because both packages use it and matcher/ knows nothing of dm_vo: the training and network
configs raise ``MatcherError``, ``dm_vo.config_merge`` binds the same functions to ``DmVoError``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from matcher.errors import MatcherError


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


def check_config(obj: Any, where: str, error: type[Exception] = MatcherError) -> None:
    """Raise a one-line ``error`` when a field of ``obj`` is outside its declared range (``RANGES``), is NaN, or
    its cross-field ``validate()`` names a problem (a ``validate()`` that raises instead is left to raise)."""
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
            raise error(f"{where}.{f.name}: {v!r} {problem}; fix the config file")
    validate = getattr(obj, "validate", None)
    problem = validate() if callable(validate) else None
    if isinstance(problem, str) and problem:
        raise error(f"{where}: {problem}; fix the config file")


def _accepts_none(field: dataclasses.Field) -> bool:
    """The field is annotated optional (``X | None``, ``Optional[X]``), so a YAML ``null`` is a value for it."""
    t = field.type if isinstance(field.type, str) else repr(field.type)
    return "None" in t or "Optional" in t


def _scalar(cur: Any, v: Any, where: str, error: type[Exception], optional: bool = False) -> Any:
    """``v`` checked against the type of the current value ``cur`` (None accepted where ``optional``)."""
    if v is None and (optional or cur is None):
        return None
    if isinstance(cur, bool) and not isinstance(v, bool):
        raise error(f"{where}: expected true/false, got {v!r}; fix the config file")
    if isinstance(cur, (int, float)) and not isinstance(cur, bool):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise error(f"{where}: expected a number, got {v!r}; fix the config file")
        if isinstance(cur, int) and not float(v).is_integer():
            raise error(f"{where}: expected a whole number, got {v!r}; fix the config file")
        return float(v) if isinstance(cur, float) else int(v)
    if isinstance(cur, str) and not isinstance(v, str):
        raise error(f"{where}: expected text, got {v!r}; fix the config file")
    if isinstance(cur, (tuple, list)):
        if not isinstance(v, (tuple, list)):
            raise error(f"{where}: expected a list, got {v!r}; fix the config file")
        return tuple(v) if isinstance(cur, tuple) else list(v)
    return v


def shown_key(key: Any) -> str:
    """A key from a user's file for a one-line message: control characters (newlines, ...) escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(key))


def merge_config(obj: Any, values: dict, where: str, what: str = "key",
                 error: type[Exception] = MatcherError) -> Any:
    """A copy of dataclass ``obj`` updated from a (nested) mapping: nested dataclasses merged, dict fields replaced,
    scalars checked against the type of their default; unknown keys and bad values raise a one-line ``error``."""
    if not isinstance(values, dict):
        raise error(f"{where}: expected a mapping, got {type(values).__name__}; fix the config file")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    unknown = sorted(set(values) - set(fields), key=str)
    if unknown:
        raise error(f"{where}: unknown {what}(s) {', '.join(map(shown_key, unknown))}; valid: {', '.join(sorted(fields))}")
    updates = {}
    for k, v in values.items():
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            updates[k] = merge_config(cur, v or {}, f"{where}.{k}", what, error)
        elif isinstance(cur, dict):
            if not isinstance(v, dict):
                raise error(f"{where}.{k}: expected a mapping; fix the config file")
            updates[k] = dict(v)
        else:
            updates[k] = _scalar(cur, v, f"{where}.{k}", error, _accepts_none(fields[k]))
    merged = dataclasses.replace(obj, **updates)
    check_config(merged, where, error)
    return merged


def read_yaml_mapping(path: str | os.PathLike, hint: str = "check the path", what: str = "config",
                      error: type[Exception] = MatcherError) -> dict:
    """The top-level mapping of YAML file ``path`` (an empty file is ``{}``); a missing file (message ends with
    ``hint``), bad YAML, a binary file or another top-level type raises a one-line ``error``."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{p}: no such {what} file; {hint}")
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        raise error(f"{p}: invalid YAML{'' if line is None else f' near line {line + 1}'}; fix the syntax") from None
    except UnicodeDecodeError:
        raise error(f"{p}: not a text file (invalid UTF-8); give a YAML {what} file") from None
    except OSError as e:
        raise error(f"{p}: cannot read ({e.strerror or e.__class__.__name__}); check permissions") from None
    if not isinstance(data, dict):
        raise error(f"{p}: expected a mapping of {what} options, got {type(data).__name__}; fix the file")
    return data
