"""Array-native refinement bookkeeping: regular splits of many nodes and the links to their children.

Both solver modes refuse links in padded batches; the refused links are replaced by links to the
non-empty children of their receiver (or emitter). Here that is done on whole arrays: nodes whose
support is their whole parallelogram and masked supports (shapely on arrays) are split together
(``Hierarchy.split_regular_many``); the children of every split
link come from the hierarchy's children table (first child, child count, empty mask) with np.repeat.
"""

from __future__ import annotations

import numpy as np

__all__ = ["split_full", "split_nodes", "expand", "child_links", "has_support", "leaves_under"]


def has_support(h, idx: np.ndarray) -> np.ndarray:
    """Whether each node's real support is a polygon (not its whole parallelogram): b[len(idx)].

    The flags are cached on the hierarchy and extended to the nodes added since the last call, so each
    node's support is looked at once."""
    flags = getattr(h, "_has_support", None)
    n = len(h.support)
    if flags is None or len(flags) != n:
        old = 0 if flags is None else len(flags)
        new = np.fromiter((s is not None for s in h.support[old:]), bool, n - old)
        flags = new if flags is None else np.concatenate([flags, new])
        h._has_support = flags
    return flags[np.asarray(idx, np.int64)]


def split_full(h, nodes: np.ndarray) -> None:
    """``Hierarchy.split_regular`` of many unsplit nodes whose support is their whole parallelogram, as
    array operations: children of nodes[i] at first + 4 i + c (c in CHILD_OFFSETS order, the numbering of
    splitting them one after the other), B and U pushed down, known sides inherited."""
    h.split_regular_many(np.asarray(nodes, np.int64))


def split_nodes(h, nodes: np.ndarray) -> None:
    """Regular 2x2 split of every node in ``nodes`` that has no children yet, in order of first occurrence
    (the numbering of splitting them one by one), all at once (``Hierarchy.split_regular_many``)."""
    nodes = np.asarray(nodes, np.int64)
    if len(nodes) == 0:
        return
    _, first = np.unique(nodes, return_index=True)
    todo = nodes[np.sort(first)]
    todo = todo[h.n_children[todo] == 0]
    if len(todo) == 0:
        return
    h.split_regular_many(todo)


def expand(h, parents: np.ndarray, others: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Links (parent, other) -> (child, other) for every non-empty child of each (split) parent, in order:
    the children of parents[0] first, each parent's in child order."""
    parents = np.asarray(parents, np.int64)
    nc = h.n_children[parents]
    rep = np.repeat(np.arange(len(parents)), nc)
    kid = h.first_child[parents][rep] + (np.arange(len(rep)) - np.repeat(np.cumsum(nc) - nc, nc))
    keep = ~h.empty[kid]
    return kid[keep], np.asarray(others)[rep][keep]


def child_links(h, e_b, r_b, split_e, split_r, disc_kids: dict) -> tuple[np.ndarray, np.ndarray]:
    """The links that replace the refused ones of a batch: (emitter, receiver) node arrays.

    Receiver splits first, in link order, then emitter splits; a receiver split along a discontinuity
    takes its pieces from ``disc_kids`` ({link: non-empty pieces}), every other refused link's node is
    split regularly (if it is not split yet) and linked to its non-empty children."""
    lr = np.nonzero(split_r)[0]
    le = np.nonzero(split_e)[0]
    if disc_kids:
        in_disc = np.isin(lr, np.fromiter(disc_kids.keys(), np.int64, len(disc_kids)))
    else:
        in_disc = np.zeros(len(lr), bool)
    reg = lr[~in_disc]
    split_nodes(h, np.concatenate([r_b[reg], e_b[le]]))
    kr, link = expand(h, r_b[reg], reg)
    if disc_kids:  # merged back in link order (a stable sort on the link index)
        dl = lr[in_disc]
        dk = [np.asarray(disc_kids[int(li)], np.int64) for li in dl]
        kr = np.concatenate([kr] + dk)
        link = np.concatenate([link, np.repeat(dl, [len(k) for k in dk])])
        o = np.argsort(link, kind="stable")
        kr, link = kr[o], link[o]
    ke, other = expand(h, e_b[le], r_b[le])
    return np.concatenate([e_b[link], ke]), np.concatenate([kr, other])


def child_links_per_link(h, e_b, r_b, split_e, split_r, disc_kids: dict) -> tuple[np.ndarray, np.ndarray]:
    """``child_links`` one refused link at a time (``Hierarchy.split_regular`` per link): the reference that
    tests/test_refine.py and benchmarks/bench_refine.py hold the array version to."""
    new_e, new_r = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for li in np.nonzero(split_r)[0]:
        kids = disc_kids.get(int(li))
        if kids is None:
            kids = h.split_regular(int(r_b[li]))
            kids = kids[~h.empty[kids]]
        new_r.append(kids)
        new_e.append(np.full(len(kids), e_b[li]))
    for li in np.nonzero(split_e)[0]:
        kids = h.split_regular(int(e_b[li]))
        kids = kids[~h.empty[kids]]
        new_e.append(kids)
        new_r.append(np.full(len(kids), r_b[li]))
    return np.concatenate(new_e).astype(np.int64), np.concatenate(new_r).astype(np.int64)


def leaves_under(h, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The non-empty leaves under each of ``nodes`` (repeats allowed; a leaf node: itself unless empty), every
    tree walked level by level at once: (count i[N], leaves i[count.sum()]), node after node, each node's
    leaves in ``Hierarchy.descendants_by_level`` order (level by level, children in order)."""
    nodes = np.asarray(nodes, np.int64)
    uniq, inv = np.unique(nodes, return_inverse=True)
    cur, lab = uniq, np.arange(len(uniq))
    found, owner = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    while len(cur):
        leaf = h.n_children[cur] == 0
        keep = leaf & ~h.empty[cur]
        found.append(cur[keep])
        owner.append(lab[keep])
        cur, lab = cur[~leaf], lab[~leaf]
        nc = h.n_children[cur]  # children of every inner node of the level at once, in node then child order
        cur = np.repeat(h.first_child[cur] - np.cumsum(nc) + nc, nc) + np.arange(int(nc.sum()))
        lab = np.repeat(lab, nc)
    found, owner = np.concatenate(found), np.concatenate(owner)
    by_node = found[np.argsort(owner, kind="stable")]  # per node, its levels in depth order as they were found
    n_u = np.bincount(owner, minlength=len(uniq))
    count = n_u[inv]
    start = (np.cumsum(n_u) - n_u)[inv]  # each requested node's run in by_node
    return count, by_node[np.repeat(start - np.cumsum(count) + count, count) + np.arange(int(count.sum()))]
