"""Config dataclasses merged with user mappings (YAML, command line): unknown keys, wrong types and values out of
range are one-line ``DmVoError``s.

The routine is ``matcher.config_merge`` (one for the whole project: the VO, frontend, geometry, graph and
relocalization configs here, the network and training configs in matcher/); this module binds it to ``DmVoError``.
A config dataclass declares the ranges of its fields in a class attribute ``RANGES`` (field name -> ``Range`` or
``OneOf``) and may define ``validate() -> str | None`` (the problem, if any) for checks across fields;
``merge_config`` runs both on every section it merges.
"""

from __future__ import annotations

import os
from typing import Any, TypeVar

from matcher import config_merge as _merge
from matcher.config_merge import (  # noqa: F401  (re-exported: the range vocabulary of every dm_vo config)
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    OneOf,
    Range,
    above,
    at_least,
    between,
    one_of,
    shown_key,
)

from dm_vo.errors import DmVoError

C = TypeVar("C")


def check_config(obj: Any, where: str) -> None:
    """Raise a one-line DmVoError when a field of ``obj`` is outside its declared range (``RANGES``), is NaN, or
    its cross-field ``validate()`` names a problem."""
    _merge.check_config(obj, where, DmVoError)


def merge_config(obj: C, values: dict, where: str, what: str = "key") -> C:
    """Dataclass ``obj`` updated from a (nested) mapping; unknown keys and bad values raise a one-line DmVoError."""
    return _merge.merge_config(obj, values, where, what, error=DmVoError)


def read_yaml_mapping(path: str | os.PathLike, hint: str = "check the path") -> dict:
    """The top-level mapping of a YAML config file; a missing file or bad YAML is a one-line DmVoError."""
    return _merge.read_yaml_mapping(path, hint, error=DmVoError)


def load_config_file(default: C, path: str | os.PathLike | None, section: str | None = None,
                     what: str = "key", hint: str = "check the path") -> C:
    """``default`` merged with YAML file ``path`` (None: ``default`` itself). With ``section``, a file whose top
    level holds that key as a mapping is read from there (a whole ``dm-vo`` config), else as the section itself."""
    if path is None or str(path) == "":
        return default
    data = read_yaml_mapping(path, hint)
    if section is not None and isinstance(data.get(section), dict):
        data = data[section]
    return merge_config(default, data, str(path), what)
