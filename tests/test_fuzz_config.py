"""Property-based fuzzing of the config readers, marked slow: the VO config YAML (dm_vo/vo_runner.py
``load_vo_config`` over dm_vo/config_merge.py), the ``sources:`` options (``SourceConfig.merged``) and matcher
preset YAML (matcher/config.py ``load_preset``). Documents are built from the real key tree (so nesting goes deep)
with values of every YAML type, plus raw text and bytes. The property: a config object or a one-line
DmVoError / MatcherError, never another exception.
"""

from __future__ import annotations

import dataclasses

import pytest
import yaml
pytest.importorskip("hypothesis")  # the test extra; without it the default suite still collects
from hypothesis import given, strategies as st  # noqa: E402

from dm_vo.sources.config import SourceConfig
from dm_vo.vo_runner import VOConfig, load_vo_config
from matcher.config import MatcherConfig, load_preset
from tests.fuzz_support import fuzz_settings, outcome

pytestmark = pytest.mark.slow

scalar = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.integers(-2**70, 2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.sampled_from([0, -1, 1, 0.5, -0.5, 1e9, "1", "auto", "none", "", "sift", "deepmatcher", "error", "skip"]),
)
any_value = st.recursive(scalar, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                         st.dictionaries(st.text(max_size=6) | st.integers(), inner,
                                                                         max_size=3)), max_leaves=12)


def doc_for(cls, depth: int = 0):
    """A mapping over ``cls``'s field names (nested dataclass fields recurse), each value good-typed or not."""
    fields = dataclasses.fields(cls)
    keyed = {}
    for f in fields:
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        if dataclasses.is_dataclass(default) and depth < 3:
            keyed[f.name] = st.one_of(doc_for(type(default), depth + 1), any_value)
        elif isinstance(default, bool):
            keyed[f.name] = st.one_of(st.booleans(), any_value)
        elif isinstance(default, (int, float)):
            keyed[f.name] = st.one_of(st.integers(-3, 50), st.floats(-10, 1000), any_value)
        else:
            keyed[f.name] = any_value
    extra = st.dictionaries(st.sampled_from(["unknown_key", "Matcher", ""]) | st.integers(), any_value, max_size=1)
    return st.tuples(st.fixed_dictionaries({}, optional=keyed), extra).map(lambda de: {**de[0], **de[1]})


def dump(doc) -> str:
    try:
        return yaml.safe_dump(doc, allow_unicode=True)
    except yaml.YAMLError:
        return "{}"


yaml_text = st.one_of(
    st.text(max_size=80),
    st.sampled_from(["{", "[1, 2", "a: b: c", "!!python/object:os.system ls", "&a [*a]", "x: &a 1\ny: *a",
                     "frontend: !!binary aGVsbG8=", "---\n---\n", "\t- x", "matcher: [sift", "? complex\n: key"]),
)


@fuzz_settings(600)
@given(doc=st.one_of(doc_for(VOConfig), any_value))
def test_vo_config_documents(tmp_path, doc):
    p = tmp_path / "vo.yaml"
    p.write_text(dump(doc))
    cfg, _ = outcome(load_vo_config, p)
    assert cfg is None or isinstance(cfg, VOConfig)
    if isinstance(doc, dict):
        cfg, _ = outcome(load_vo_config, None, doc, "--set")
        assert cfg is None or isinstance(cfg, VOConfig)


@fuzz_settings(300)
@given(text=yaml_text, raw=st.binary(max_size=80), as_bytes=st.booleans())
def test_vo_config_raw_text(tmp_path, text, raw, as_bytes):
    p = tmp_path / "vo.yaml"
    if as_bytes:
        p.write_bytes(raw)
    else:
        p.write_text(text)
    cfg, _ = outcome(load_vo_config, p)
    assert cfg is None or isinstance(cfg, VOConfig)


@fuzz_settings(400)
@given(doc=st.one_of(doc_for(SourceConfig), any_value))
def test_source_options(doc):
    cfg, _ = outcome(SourceConfig().merged, doc)
    assert cfg is None or isinstance(cfg, SourceConfig)


@fuzz_settings(400)
@given(doc=st.one_of(doc_for(MatcherConfig), any_value), text=yaml_text, raw=st.binary(max_size=60),
       form=st.sampled_from(["doc", "text", "bytes"]))
def test_matcher_presets(tmp_path, doc, text, raw, form):
    p = tmp_path / "preset.yaml"
    if form == "doc":
        p.write_text(dump(doc))
    elif form == "text":
        p.write_text(text)
    else:
        p.write_bytes(raw)
    cfg, _ = outcome(load_preset, p)
    assert cfg is None or isinstance(cfg, MatcherConfig)
