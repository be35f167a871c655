"""Segments: the pieces of a run separated by tracking losses, and which of them real (non-weak) factors have
joined since (union-find over segment ids)."""

from __future__ import annotations


class Segments:
    """``current``: the segment new keyframes go to; ``start_new()`` after a tracking loss; ``union`` when a
    verified factor joins two segments."""

    def __init__(self) -> None:
        self.current = 0
        self._next = 1
        self._parent: dict[int, int] = {}

    def start_new(self) -> int:
        self.current = self._next
        self._next += 1
        return self.current

    def find(self, seg: int) -> int:
        """The root of ``seg``'s component (registering ``seg`` the first time)."""
        parent = self._parent
        root = parent.setdefault(seg, seg)
        while parent[root] != root:
            root = parent[root]
        while parent[seg] != root:
            parent[seg], seg = root, parent[seg]
        return root

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self._parent[max(ra, rb)] = min(ra, rb)

    def connected(self, a: int, b: int) -> bool:
        """Whether real (non-weak) factors join segments ``a`` and ``b``."""
        return self.find(a) == self.find(b)

    def all_joined(self, seg: int) -> bool:
        """Whether every registered segment is joined to ``seg``."""
        root = self.find(seg)
        return all(self.find(s) == root for s in list(self._parent))
