"""Keyframe retrieval, the first half of every retrieve-and-verify loop (VO relocalization and segment
reconnection, loop closure, ``dm-vo relocalize``): one descriptor per keyframe (``dm_vo.reloc.descriptor``) in a
``KeyframeIndex``, keyframes ranked by cosine similarity (descriptors are L2-normalised), then verified in rank
order by the caller's geometric test (``verify_in_order``; 2D-3D callers use ``dm_vo.reloc.verify.pnp_gate``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable, TypeVar

import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.reloc.descriptor import DESCRIPTOR_DIM, DESCRIPTOR_KIND, global_descriptor


T = TypeVar("T")


@dataclass(frozen=True)
class Candidate:
    keyframe_id: int
    score: float  # cosine similarity in [-1, 1]


class KeyframeIndex:
    """An in-memory index of keyframe descriptors; grows with ``add`` (loop closure) or is loaded from a map."""

    def __init__(self, kind: str = DESCRIPTOR_KIND):
        self.kind = kind
        self._ids: list[int] = []
        self._descs: list[np.ndarray] = []
        self._matrix: np.ndarray | None = None

    @classmethod
    def from_map(cls, reader) -> "KeyframeIndex":
        """Index of a ``MapReader``'s stored descriptors. Keyframes without a descriptor (or a map of another
        descriptor kind) get one computed from their stored image, so retrieval always covers every keyframe."""
        index = cls()
        stored_kind = reader.meta.get("descriptor_kind", "")
        ids, descs = reader.descriptors()
        usable = stored_kind == DESCRIPTOR_KIND and descs is not None and descs.shape[1] == DESCRIPTOR_DIM
        have = dict(zip(ids, descs)) if usable else {}
        for kf_id in reader.keyframe_ids():
            d = have.get(kf_id)
            if d is None:
                d = global_descriptor(reader.keyframe(kf_id).image)
            index.add(kf_id, d)
        return index

    def __len__(self) -> int:
        return len(self._ids)

    @property
    def ids(self) -> list[int]:
        return list(self._ids)

    def add(self, kf_id: int, descriptor: np.ndarray) -> None:
        d = np.asarray(descriptor, np.float32).reshape(-1)
        if self._descs and d.shape != self._descs[0].shape:
            raise DmVoError(f"keyframe {kf_id}: descriptor has {d.size} values, index has {self._descs[0].size}; rebuild the map")
        self._ids.append(int(kf_id))
        self._descs.append(d)
        self._matrix = None

    def scores(self, descriptor: np.ndarray) -> np.ndarray:
        """Cosine similarity of ``descriptor`` to every indexed keyframe, in ``ids`` order."""
        if not self._ids:
            return np.zeros((0,), np.float32)
        if self._matrix is None:
            self._matrix = np.stack(self._descs)
        return self._matrix @ np.asarray(descriptor, np.float32).reshape(-1)

    def query(self, descriptor: np.ndarray, k: int, exclude: set[int] | None = None, min_score: float = -1.0,
              keep: Callable[[int], bool] | None = None) -> list[Candidate]:
        """The ``k`` most similar keyframes (best first, ties in insertion order), skipping ids in ``exclude``, ids
        ``keep`` refuses, and scores below ``min_score``."""
        s = self.scores(descriptor)
        order = np.argsort(-s, kind="stable")
        out: list[Candidate] = []
        for i in order:
            if len(out) >= k:
                break
            kf_id = self._ids[i]
            if exclude and kf_id in exclude:
                continue
            if s[i] < min_score:
                break
            if keep is not None and not keep(kf_id):
                continue
            out.append(Candidate(kf_id, float(s[i])))
        return out

    def search(self, descriptor: np.ndarray, k: int, verify: Callable[[Candidate], T],
               stop: Callable[[T], bool] | None = None, **query) -> list[tuple[Candidate, T]]:
        """Retrieve-and-verify: ``query(descriptor, k, **query)``, then ``verify_in_order``."""
        return verify_in_order(self.query(descriptor, k, **query), verify, stop)


def verify_in_order(candidates: Iterable[Candidate], verify: Callable[[Candidate], T],
                    stop: Callable[[T], bool] | None = None) -> list[tuple[Candidate, T]]:
    """``verify`` each candidate in rank order, until ``stop`` accepts a result; the (candidate, result) pairs."""
    out: list[tuple[Candidate, T]] = []
    for cand in candidates:
        out.append((cand, verify(cand)))
        if stop is not None and stop(out[-1][1]):
            break
    return out

