"""Config dataclasses merged with user mappings (YAML, command line): unknown keys and wrong types are one-line errors."""

from __future__ import annotations

import dataclasses
from typing import Any

from dm_vo.errors import DmVoError


def merge_config(obj: Any, values: dict, where: str, what: str = "key") -> Any:
    """Dataclass ``obj`` updated from a (nested) mapping; unknown keys raise a one-line DmVoError."""
    if not isinstance(values, dict):
        raise DmVoError(f"{where}: expected a mapping, got {type(values).__name__}; fix the config file")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise DmVoError(f"{where}: unknown {what}(s) {', '.join(unknown)}; valid: {', '.join(sorted(fields))}")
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
            if isinstance(cur, bool) and not isinstance(v, bool):
                raise DmVoError(f"{where}.{k}: expected true/false, got {v!r}; fix the config file")
            if isinstance(cur, (int, float)) and not isinstance(cur, bool) and not isinstance(v, (int, float)):
                raise DmVoError(f"{where}.{k}: expected a number, got {v!r}; fix the config file")
            updates[k] = float(v) if isinstance(cur, float) else v
    return dataclasses.replace(obj, **updates)
