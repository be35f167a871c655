"""matcher.config_merge: the one merge routine; here what the training and network configs need of it (optional
fields, lists and tuples, nested sections, the error class of the caller)."""

from __future__ import annotations

from dataclasses import dataclass, field
import pytest

from matcher.config_merge import merge_config, read_yaml_mapping
from matcher.errors import MatcherError


@dataclass
class _Inner:
    steps: int = 3


@dataclass
class _Cfg:
    root: str | None = "data"
    init: str | None = None
    size: tuple[int, int] = (320, 240)
    roots: list = field(default_factory=list)
    inner: _Inner = field(default_factory=_Inner)


def test_optional_lists_tuples_and_sections() -> None:
    base = _Cfg()
    cfg = merge_config(base, {"root": None, "init": "a.pt", "size": [64, 48], "roots": ("x",), "inner": {"steps": 5}},
                       "cfg")
    assert cfg.root is None and cfg.init == "a.pt" and cfg.size == (64, 48) and cfg.roots == ["x"]
    assert cfg.inner.steps == 5 and base == _Cfg()  # a copy: the defaults are untouched
    assert merge_config(base, {"inner": None}, "cfg").inner == _Inner()


class _OwnError(Exception):
    pass


def test_errors_are_the_callers_class_and_one_line() -> None:
    with pytest.raises(MatcherError, match=r"cfg.inner: unknown key\(s\) step; valid: steps"):
        merge_config(_Cfg(), {"inner": {"step": 1}}, "cfg")
    with pytest.raises(_OwnError, match="cfg.size: expected a list"):
        merge_config(_Cfg(), {"size": 64}, "cfg", error=_OwnError)
    with pytest.raises(MatcherError, match="cfg.inner.steps: expected a number"):
        merge_config(_Cfg(), {"inner": {"steps": None}}, "cfg")  # not optional: null is refused


def test_read_yaml_mapping(tmp_path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("")
    assert read_yaml_mapping(p) == {}
    p.write_text("a: 1\n")
    assert read_yaml_mapping(p) == {"a": 1}
    p.write_text("a: [1,\n")
    with pytest.raises(MatcherError, match="invalid YAML near line"):
        read_yaml_mapping(p)
    with pytest.raises(MatcherError, match="no such preset file; look elsewhere"):
        read_yaml_mapping(tmp_path / "x.yaml", hint="look elsewhere", what="preset")
