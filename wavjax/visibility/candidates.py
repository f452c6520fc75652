"""The candidate occluders of a batch of links, as one flat array (compressed rows).

Each link of a visibility query keeps the triangles (indices into ``solver.tris``) whose boxes meet the link's
box, in the order of its shaft's candidate list. They live in one array ``flat`` with each link's run at
``start[l]:start[l] + counts[l]``: a backend gathers them for many links at once (``padded``, ``union``)
with array operations, and ``cands[l]`` still gives one link's indices (the per-link fallbacks, and backends
written against the older list-of-arrays form).
"""

from __future__ import annotations

import numpy as np

__all__ = ["LinkCandidates"]


class LinkCandidates:
    """Candidate triangles per link: ``flat`` i[N], ``start`` i[L], ``counts`` i[L]."""

    def __init__(self, flat: np.ndarray, start: np.ndarray, counts: np.ndarray):
        self.flat = np.asarray(flat, np.int64)
        self.start = np.asarray(start, np.int64)
        self.counts = np.asarray(counts, np.int64)

    @classmethod
    def from_pairs(cls, L: int, link: np.ndarray, tri: np.ndarray) -> LinkCandidates:
        """From (link, triangle) entries in any link order; each link's entries keep their given order."""
        link = np.asarray(link, np.int64)
        order = np.argsort(link, kind="stable")
        counts = np.bincount(link, minlength=L).astype(np.int64)
        return cls(np.asarray(tri, np.int64)[order], np.cumsum(counts) - counts, counts)

    @classmethod
    def of(cls, per_link) -> LinkCandidates:
        """``per_link`` itself, or a list of per-link index arrays (the older form) made into one."""
        if isinstance(per_link, cls):
            return per_link
        lists = [np.asarray(c, np.int64).ravel() for c in per_link]
        counts = np.array([len(c) for c in lists], np.int64)
        flat = np.concatenate(lists) if lists else np.zeros(0, np.int64)
        return cls(flat, np.cumsum(counts) - counts, counts)

    @classmethod
    def of_groups(cls, group: np.ndarray, groups: LinkCandidates) -> LinkCandidates:
        """Each link l gets the whole candidate run of its group ``group[l]`` (a row of ``groups``: the links
        of one surface pair share the pair's shaft candidates), in the group's order; flat in link order."""
        group = np.asarray(group, np.int64)
        tri = groups.gather(group)[0]
        counts = groups.counts[group]
        return cls(tri, np.cumsum(counts) - counts, counts)

    def select(self, keep: np.ndarray) -> LinkCandidates:
        """The entries of ``flat`` where keep b[len(flat)], each link's kept entries in their order (``flat``
        must be in link order, start = cumsum(counts) - counts, as ``of_groups`` and ``from_pairs`` make it)."""
        keep = np.asarray(keep, bool)
        rows = np.repeat(np.arange(len(self.counts)), self.counts)
        counts = np.bincount(rows[keep], minlength=len(self.counts)).astype(np.int64)
        return LinkCandidates(self.flat[keep], np.cumsum(counts) - counts, counts)

    def __len__(self) -> int:
        return len(self.counts)

    def __getitem__(self, li) -> np.ndarray:
        s = self.start[li]
        return self.flat[s : s + self.counts[li]]

    def gather(self, links: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The candidates of ``links`` one after the other: (triangle i[M], row in ``links`` i[M],
        position in its link's run i[M])."""
        links = np.asarray(links, np.int64)
        c = self.counts[links]
        rows = np.repeat(np.arange(len(links)), c)
        cols = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
        return self.flat[self.start[links][rows] + cols], rows, cols

    def padded(self, links: np.ndarray, C: int, rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Candidates of ``links`` padded to C per link: indices i[R, C] (0 where padded) and valid b[R, C];
        R = ``rows`` (>= len(links): padding links with no candidate) or len(links)."""
        links = np.asarray(links, np.int64)
        R = len(links) if rows is None else rows
        idx = np.zeros((R, C), np.int64)
        tri, r, c = self.gather(links)
        idx[r, c] = tri
        n = np.zeros(R, np.int64)
        n[: len(links)] = self.counts[links]
        return idx, np.arange(C)[None, :] < n[:, None]

    def union(self, links: np.ndarray) -> np.ndarray:
        """The distinct candidates of ``links``, sorted."""
        return np.unique(self.gather(links)[0])
