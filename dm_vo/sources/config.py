"""Options shared by every frame source, and the frame-selection rule (start / step / max frames).

The defaults are the dataclass; a ``sources:`` mapping from a YAML config (or keyword arguments to
``open_source``) overrides them through ``SourceConfig.merged``.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any, Mapping

from dm_vo.config_merge import shown_key
from dm_vo.errors import DmVoError
from dm_vo.types import Intrinsics

BAD_FRAME_POLICIES = ("error", "skip")
TRUNCATED_POLICIES = ("warn", "error")
NONMONOTONIC_POLICIES = ("error", "skip")
GT_INTERPOLATIONS = ("nearest", "linear")


@dataclass
class SourceConfig:
    """What to read from a source and how to treat bad input.

    topic / depth_topic / calib_topic / gt_topic: log topics (None = auto-detect; depth_topic "" or "none" = no depth).
    intrinsics: "fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]", a path to an intrinsics file, or an ``Intrinsics``; it overrides
    any calibration found in the source.
    on_bad_frame: "error" raises on an undecodable image; "skip" drops it with a warning.
    on_truncated: "warn" yields every readable frame of a truncated log then stops with a warning; "error" raises
    after the readable frames.
    on_nonmonotonic: "error" raises when a frame's timestamp is not after the previous one; "skip" drops the frame.
    gt_interpolation (TUM and image folders with a ground-truth file): "nearest" takes the ground-truth pose nearest
    in time (as the TUM benchmark's tools associate, so ATE numbers compare); "linear" interpolates between the two
    poses around the frame's time when both lie within gt_tolerance_s (slerp; exact poses for training labels),
    else takes the nearest.
    """

    topic: str | None = None
    depth_topic: str | None = None
    calib_topic: str | None = None
    gt_topic: str | None = None
    intrinsics: str | Intrinsics | None = None
    use_depth: bool = True
    depth_tolerance_s: float = 0.02
    gt_tolerance_s: float = 0.02
    gt_interpolation: str = "nearest"
    fps: float = 30.0
    start: int = 0
    step: int = 1
    max_frames: int | None = None
    on_bad_frame: str = "error"
    on_truncated: str = "warn"
    on_nonmonotonic: str = "error"
    max_lookahead_s: float = 1.0  # logs: how long a colour frame waits for a later depth / ground-truth message

    def merged(self, overrides: Mapping[str, Any] | None) -> "SourceConfig":
        """A copy with ``overrides`` applied (None values keep the default); unknown keys are an error."""
        if not overrides:
            out = dataclasses.replace(self)
        else:
            if not isinstance(overrides, Mapping):
                raise DmVoError(f"source options: expected a mapping of options, got {type(overrides).__name__}; "
                                "fix the sources: section")
            names = {f.name for f in dataclasses.fields(self)}
            unknown = sorted(set(overrides) - names, key=str)
            if unknown:
                raise DmVoError(f"source options: unknown option(s) {', '.join(map(shown_key, unknown))}; "
                                f"known: {', '.join(sorted(names))}")
            out = dataclasses.replace(self, **{k: v for k, v in overrides.items() if v is not None})
        out.validate()
        return out

    def validate(self) -> None:
        def bad(name: str, value: Any, allowed: str) -> DmVoError:
            return DmVoError(f"source options: {name}={value!r} is invalid; use {allowed}")

        self._check_types(bad)
        if self.on_bad_frame not in BAD_FRAME_POLICIES:
            raise bad("on_bad_frame", self.on_bad_frame, " or ".join(BAD_FRAME_POLICIES))
        if self.on_truncated not in TRUNCATED_POLICIES:
            raise bad("on_truncated", self.on_truncated, " or ".join(TRUNCATED_POLICIES))
        if self.on_nonmonotonic not in NONMONOTONIC_POLICIES:
            raise bad("on_nonmonotonic", self.on_nonmonotonic, " or ".join(NONMONOTONIC_POLICIES))
        if self.gt_interpolation not in GT_INTERPOLATIONS:
            raise bad("gt_interpolation", self.gt_interpolation, " or ".join(GT_INTERPOLATIONS))
        if int(self.step) < 1:
            raise bad("step", self.step, "an integer >= 1")
        if int(self.start) < 0:
            raise bad("start", self.start, "an integer >= 0")
        if self.max_frames is not None and int(self.max_frames) < 1:
            raise bad("max_frames", self.max_frames, "an integer >= 1 or nothing")
        if not self.fps > 0:
            raise bad("fps", self.fps, "a positive number")
        if self.depth_tolerance_s < 0 or self.gt_tolerance_s < 0:
            raise DmVoError("source options: association tolerances must be >= 0 seconds")

    def _check_types(self, bad) -> None:
        """Option values of the wrong type (from YAML: lists, mappings, text for numbers) as one-line errors."""
        for name in ("start", "step"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise bad(name, v, "an integer")
        if self.max_frames is not None and (isinstance(self.max_frames, bool) or not isinstance(self.max_frames, int)):
            raise bad("max_frames", self.max_frames, "an integer >= 1 or nothing")
        for name in ("depth_tolerance_s", "gt_tolerance_s", "fps", "max_lookahead_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v or v in (float("inf"), float("-inf")):
                raise bad(name, v, "a finite number")
        for name in ("topic", "depth_topic", "calib_topic", "gt_topic"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), str):
                raise bad(name, getattr(self, name), "a topic name")
        if not isinstance(self.use_depth, bool):
            raise bad("use_depth", self.use_depth, "true or false")
        from dm_vo.sources.intrinsics import CameraSpec  # intrinsics.py does not import this module

        if self.intrinsics is not None and not isinstance(self.intrinsics, (str, Intrinsics, CameraSpec)):
            raise bad("intrinsics", self.intrinsics, "'fx,fy,cx,cy[,k1,..]' or a file path")
        for name, allowed in (("on_bad_frame", BAD_FRAME_POLICIES), ("on_truncated", TRUNCATED_POLICIES),
                              ("on_nonmonotonic", NONMONOTONIC_POLICIES), ("gt_interpolation", GT_INTERPOLATIONS)):
            if not isinstance(getattr(self, name), str):
                raise bad(name, getattr(self, name), " or ".join(allowed))

    @property
    def depth_disabled(self) -> bool:
        return (not self.use_depth) or (self.depth_topic is not None and self.depth_topic.strip().lower() in ("", "none"))


class FrameSelector:
    """Decides which raw frames (0, 1, 2, ... in stream order) are kept: from ``start``, every ``step``-th, at most
    ``max_frames``."""

    def __init__(self, cfg: SourceConfig):
        self.start, self.step, self.max_frames = int(cfg.start), int(cfg.step), cfg.max_frames
        self.kept = 0

    def keep(self, raw_index: int) -> bool:
        if raw_index < self.start or (raw_index - self.start) % self.step:
            return False
        return self.max_frames is None or self.kept < self.max_frames

    def accept(self) -> None:
        self.kept += 1

    @property
    def done(self) -> bool:
        return self.max_frames is not None and self.kept >= self.max_frames

    def count(self, n_raw: int) -> int:
        """How many of ``n_raw`` frames would be kept (for ``length_hint``)."""
        n = max(0, (n_raw - self.start + self.step - 1) // self.step) if n_raw > self.start else 0
        return n if self.max_frames is None else min(n, int(self.max_frames))


def natural_key(name: str) -> list:
    """Sort key that orders "frame2" before "frame10"."""
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", name)]
