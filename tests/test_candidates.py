"""``visibility.candidates.LinkCandidates`` (each link's candidate occluders in one flat array) against the
list-of-arrays form it replaced, on random links: per-link runs, padding, unions (integer indices, exact)."""

from __future__ import annotations

import numpy as np
import pytest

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


def test_of_groups_and_select_equal_per_link_lists(rng):
    """of_groups gives each link its group's whole run; select keeps the chosen entries in each link's order."""
    groups_lists, _, _ = _random(rng, L=11)
    groups = LinkCandidates.of(groups_lists)
    group = rng.integers(0, 11, 40)
    c = LinkCandidates.of_groups(group, groups)
    for li, g in enumerate(group.tolist()):
        np.testing.assert_array_equal(c[li], groups_lists[g])
    np.testing.assert_array_equal(c.start, np.cumsum(c.counts) - c.counts)  # flat in link order
    keep = rng.random(len(c.flat)) < 0.5
    s = c.select(keep)
    for li in range(len(group)):
        run = slice(c.start[li], c.start[li] + c.counts[li])
        np.testing.assert_array_equal(s[li], c.flat[run][keep[run]])
    assert len(LinkCandidates.of_groups(np.zeros(0, np.int64), groups)) == 0


def test_row_pieces_sum_to_n_in_power_of_two_pieces():
    """row_pieces: the pieces add up to n, all but the last are powers of two, and the padded rows are at most
    (1 + waste) n or the minimum bucket (exact integers)."""
    from wavjax.padding import row_pieces

    for n in list(range(0, 70)) + [100, 600, 605, 1000, 1025, 1100, 3000, 4096, 5000]:
        p = row_pieces(n, 8)
        assert sum(p) == n and all(x > 0 for x in p)
        assert all(x & (x - 1) == 0 for x in p[:-1])
        padded = sum(bucket(x, 8) for x in p)
        assert padded <= max(8, 1.125 * n + 8), (n, p)
        assert padded <= bucket(n, 8) if n else padded == 0
    assert row_pieces(600, 8) == [512, 64, 16, 8]
    with pytest.raises(ValueError, match="n must be"):
        row_pieces(-1)
