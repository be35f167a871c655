"""Per-frame trajectory records kept by the frontend: a chunked numpy structured buffer.

Every tracked frame's pose is stored relative to its keyframe (``T_kc``) so the final optimisation can move it
with the keyframe. A Python tuple holding two 4x4 arrays took ~650 bytes a frame; one row here takes 217 (the
last row of a rigid transform is implicit), and rows live in fixed-size chunks, so growth needs no copy.
"""

from __future__ import annotations

import numpy as np

RECORD_DTYPE = np.dtype([
    ("index", np.int64), ("timestamp", np.float64), ("kf_id", np.int64),
    ("T_kc", np.float64, (3, 4)), ("gt", np.float64, (3, 4)), ("has_gt", np.bool_),
])


class FrameRecords:
    """Append-only (frame index, timestamp, keyframe id, T_kc, optional ground-truth pose) rows."""

    def __init__(self, chunk_rows: int = 4096) -> None:
        self._chunk_rows = int(chunk_rows)
        self._chunks: list[np.ndarray] = []
        self._n_last = 0  # rows used in the last chunk

    def __len__(self) -> int:
        return 0 if not self._chunks else (len(self._chunks) - 1) * self._chunk_rows + self._n_last

    @property
    def nbytes(self) -> int:
        """Bytes the buffer holds (allocated chunks, used or not)."""
        return sum(c.nbytes for c in self._chunks)

    def append(self, index: int, timestamp: float, kf_id: int, T_kc: np.ndarray, gt: np.ndarray | None) -> None:
        if not self._chunks or self._n_last == self._chunk_rows:
            self._chunks.append(np.zeros(self._chunk_rows, RECORD_DTYPE))
            self._n_last = 0
        row = self._chunks[-1][self._n_last]
        row["index"], row["timestamp"], row["kf_id"] = index, timestamp, kf_id
        row["T_kc"] = np.asarray(T_kc, np.float64)[:3]
        if gt is not None:
            row["gt"] = np.asarray(gt, np.float64)[:3]
            row["has_gt"] = True
        self._n_last += 1

    def last_index(self) -> int | None:
        """The frame index of the newest row (None: no rows)."""
        return int(self._chunks[-1][self._n_last - 1]["index"]) if self._chunks and self._n_last else None

    def drop_last(self) -> None:
        """Remove the newest row (a tracked frame that is being made a keyframe gets a keyframe row instead)."""
        if not self._chunks or not self._n_last:
            raise IndexError("no rows to drop")
        self._chunks[-1][self._n_last - 1] = np.zeros((), RECORD_DTYPE)
        self._n_last -= 1
        if self._n_last == 0 and len(self._chunks) > 1:
            self._chunks.pop()
            self._n_last = self._chunk_rows

    def scale_translations(self, kf_id: int, factor: float) -> int:
        """Multiply the translation of every frame stored against keyframe ``kf_id`` by ``factor`` (its structure
        was rescaled: a monocular frame's translation is in units of its keyframe's points). Rows changed."""
        n = 0
        for k, chunk in enumerate(self._chunks):
            used = chunk[: self._n_last] if k == len(self._chunks) - 1 else chunk
            sel = used["kf_id"] == kf_id
            used["T_kc"][sel, :, 3] *= factor
            n += int(sel.sum())
        return n

    def rows(self) -> np.ndarray:
        """All rows in insertion order, as one structured array (a copy)."""
        if not self._chunks:
            return np.zeros(0, RECORD_DTYPE)
        return np.concatenate([*self._chunks[:-1], self._chunks[-1][: self._n_last]])


def to_pose(rows_3x4: np.ndarray) -> np.ndarray:
    """[..., 3, 4] rigid transforms -> [..., 4, 4]."""
    out = np.zeros((*rows_3x4.shape[:-2], 4, 4))
    out[..., :3, :] = rows_3x4
    out[..., 3, 3] = 1.0
    return out
