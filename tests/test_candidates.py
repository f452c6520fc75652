"""``visibility.candidates.LinkCandidates`` (each link's candidate occluders in one flat array) against the
list-of-arrays form it replaced, on random links: per-link runs, padding, unions (integer indices, exact)."""

from __future__ import annotations

import numpy as np

from wavjax.padding import bucket, buckets
from wavjax.visibility.candidates import LinkCandidates


def _random(rng, L=57, T=40):
    """Random candidate lists and their entries round-robin (every link's first, then every second...): links
    interleaved, each link's own order kept."""
    lists = [rng.choice(T, size=rng.integers(0, 9), replace=False) for _ in range(L)]
    lists[3] = np.zeros(0, np.int64)  # a link with no candidate
    link = np.concatenate([np.full(len(c), i) for i, c in enumerate(lists)])
    rank = np.concatenate([np.arange(len(c)) for c in lists])
    order = np.lexsort((link, rank))
    return lists, link[order], np.concatenate(lists)[order]


def test_link_candidates_equal_the_per_link_lists(rng):
    lists, link, tri = _random(rng)
    c = LinkCandidates.from_pairs(len(lists), link, tri)
    assert len(c) == len(lists)
    for li, want in enumerate(lists):
        np.testing.assert_array_equal(c[li], want)
    np.testing.assert_array_equal(c.counts, [len(x) for x in lists])

    links = np.array([5, 3, 0, 5, 12, 40])
    C = int(max(8, c.counts[links].max()))
    idx, valid = c.padded(links, C, rows=8)
    assert idx.shape == (8, C) and valid.shape == (8, C)
    for r, li in enumerate(links):
        np.testing.assert_array_equal(idx[r][valid[r]], lists[li])
        assert not valid[r, len(lists[li]) :].any()
    assert not valid[len(links) :].any() and not idx[~valid].any()
    np.testing.assert_array_equal(c.union(links), np.unique(np.concatenate([lists[li] for li in links])))
    tri_g, rows, cols = c.gather(links)
    np.testing.assert_array_equal(tri_g, np.concatenate([lists[li] for li in links]))
    np.testing.assert_array_equal(tri_g, idx[rows, cols])


def test_a_list_of_index_arrays_is_taken_as_it_was(rng):
    lists, _, _ = _random(rng)
    c = LinkCandidates.of(lists)
    assert LinkCandidates.of(c) is c
    for li, want in enumerate(lists):
        np.testing.assert_array_equal(c[li], want)


def test_buckets_equal_bucket_per_entry():
    n = np.arange(0, 5000)
    for minimum in (1, 2, 8, 16):
        np.testing.assert_array_equal(buckets(n, minimum), [bucket(int(i), minimum) for i in n])
