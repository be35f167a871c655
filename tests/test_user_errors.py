"""The shared one-line error contract of the entry points (apps/user_errors.py)."""

from __future__ import annotations

import pytest

from apps.user_errors import report_user_errors
from dm_vo.errors import DmVoError, NotLocalizedError
from matcher.errors import MatcherError


def _raise(exc: BaseException):
    def run():
        raise exc
    return run


@pytest.mark.parametrize("exc, code", [
    (DmVoError("in.mcap: no image topic; pass --topic"), 1),
    (NotLocalizedError("query.jpg: not localized; add keyframes near it"), 2),
    (MatcherError("x.pt: not a DeepMatcher checkpoint; pass a .pt from dm-vo train"), 1),
    (KeyboardInterrupt(), 130),
])
def test_user_errors_become_one_line_and_their_exit_code(capsys, exc, code):
    assert report_user_errors("dm-vo run", _raise(exc)) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dm-vo run: ")
    assert "Traceback" not in err


def test_return_value_passes_through_and_none_is_success():
    assert report_user_errors("p", lambda: 3) == 3
    assert report_user_errors("p", lambda: None) == 0


def test_programming_errors_are_not_swallowed():
    with pytest.raises(ZeroDivisionError):
        report_user_errors("p", lambda: 1 / 0)
