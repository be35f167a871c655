"""apps.arg_types: numeric options are checked when parsed (one-line usage error, exit 2), for every command."""

from __future__ import annotations

import argparse

import pytest

from apps.arg_types import (finite_float, fraction, int_at_least, non_negative_float, non_negative_int,
                            positive_float, positive_int)


@pytest.mark.parametrize("fn, text, value", [
    (positive_int, "3", 3), (non_negative_int, "0", 0), (positive_float, "0.5", 0.5), (non_negative_float, "0", 0.0),
    (finite_float, "-2.5", -2.5), (fraction, "1", 1.0), (int_at_least(-1), "-1", -1),
])
def test_good_values(fn, text, value):
    assert fn(text) == value


@pytest.mark.parametrize("fn, text, msg", [
    (positive_int, "0", "must be > 0"), (positive_int, "-5", "must be > 0"), (positive_int, "2.5", "not a whole"),
    (positive_int, "abc", "not a whole"), (non_negative_int, "-1", "must be >= 0"),
    (positive_float, "0", "must be > 0"), (positive_float, "nan", "not a finite"), (positive_float, "inf", "finite"),
    (non_negative_float, "-0.1", ">= 0"), (finite_float, "nan", "finite"), (fraction, "1.5", "within 0..1"),
    (int_at_least(-1), "-3", ">= -1"),
])
def test_bad_values(fn, text, msg):
    with pytest.raises(argparse.ArgumentTypeError, match=msg):
        fn(text)


@pytest.mark.parametrize("argv", [
    ["run", "x", "--max-frames", "-5"], ["map", "x", "--out", "m.db", "--max-frames", "-1"],
    ["map", "x", "--out", "m.db", "--every", "0"], ["match", "a", "b", "--max-draw", "0"],
    ["eval", "ate", "a", "b", "--n-align", "-2"], ["eval", "rpe", "a", "b", "--delta", "0"],
    ["eval", "pairs", "--pairs", "p", "--images", "i", "--ransac-seeds", "0"],
    ["eval", "scannet", "--scans", "s", "--scenes", "all", "--out", "o", "--workers", "0"],
    ["train", "--config", "c.yaml", "--max-steps", "0"], ["relocalize", "q.png", "--map", "m.db", "--top-k", "0"],
])
def test_every_command_checks_numbers_at_parse_time(argv, capsys):
    from apps.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error: argument" in err and "Traceback" not in err
