"""Area links that deliver the power their emitter's light carries: power links.

Hierarchical transport from an emitter node uses the node's coefficients, the average of the function on the
leaves under it. Where that function is correlated with the form factor (more unshot light near the shared
edges of a closed box, which see far receivers at grazing angles), coarse links to far receivers and fine
links to near ones do not add up to the shot's power: an M1 furnace at rho 0.9 creates 3 % of the emitted
power that way. And the kernel's q x q rule on a receiver adjacent to its emitter integrates an irradiance
with a logarithmic edge: 0.2-1 % low, booked as escaped in a closed room.

For a link that nothing occludes (every receiver quadrature node and testing point sees the whole emitter)
onto a whole receiver parallelogram, the oracle's power check computes the exact power
(``energy.area_link_power``, Lambert's formula) from the emitter itself (a leaf) or from each leaf under it
(an inner node). A source (emitter leaf or leaf under one) crossing or behind the receiver's plane takes the
polygon rule clipped to its part in front (zero when wholly behind), the same rule either way (``rule_for``),
so that a link's exactness does not depend on the order of splits; the power stays undefined (no power
check, not exact) only where the receiver is not wholly in front of the emitter's plane. Such a link's
constant coefficient is set to deliver that power; its higher coefficients (the shape of the light) keep the
kernel's values. The power is linear in the coefficients of its sources,
so each (source, receiver) pair is kept as a *power link*: a block whose only nonzero row is the constant
one, and the link's own block loses its constant row. The shooting solver records them
(``ShotLinks.exact`` and ``power_*``), the Galerkin mode stores them per pass, and ``transport`` builds their
rows with the same quadrature, so the frozen transport, its replay and the Galerkin solve deliver what the
oracle booked.

Masked supports (triangles, non-parallelogram quads, their sub-patches, discontinuity pieces), as emitter or
receiver: the power into the receiver's real support polygon from the emitter's real support
(``polygon_power``); the receiver's constant coefficient is set so that its support moments hold that power
(its higher coefficients keep the kernel's values, and the frozen link's constant row becomes
-sum_a>0 (moment_a / moment_0) K_a: ``drop_constant_rows``).

Rules (``ShotLinks.power_rule``): FINE, the fine 2x2 rule over a whole emitter leaf (the oracle's exact
power); LEAF, the same fine rule over a whole leaf under an inner emitter (the oracle's emitter check;
``leaf_square``: one rule, so a closed scene's power links from one leaf sum to its power), both onto whole
receivers; POLY, ``polygon_power`` with the source's ``node_rule`` (a masked leaf emitter, a masked leaf
under an inner emitter, or a leaf emitter onto a masked receiver or not wholly in front of the receiver's
plane); POLY_LEAF, ``polygon_power`` with a whole leaf's q x q rule (a whole leaf under an inner emitter onto a
masked receiver, or not wholly in front of the receiver's plane). Either polygon rule of a source crossing
the plane is ``polygon_power.clipped_rule``. LEVEL (the Galerkin mode, ``LEVEL_ROWS``): one power link per
exact link from an inner emitter, from the emitter itself, its row the rows of the leaves under it (by the rules
above) pushed up to its level (``level_rows``): the operator applies it to the emitter's pulled coefficients, one
row where the per-leaf links had one per leaf; it delivers the power of the emitter's function at its own level,
which the oracle's emitter check (leaves against the node) accepted within eps of the per-leaf power. A link takes
it only where that difference is within its share of LEVEL_SHARE * eps of the emitted power (``level_tol``,
``level_ok``), so all LEVEL links together move at most that much power, whatever the scene's bounces amplify;
the other links keep their per-leaf power links. The oracle books the LEVEL power for the link (``level_power``),
so the energy balance closes on the operator.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import energy, leaf_light, polygon_power, refine
from .basis import legendre_2d
from .quadrature import fine_square

__all__ = [
    "gather",
    "FINE",
    "LEAF",
    "POLY",
    "POLY_LEAF",
    "LEVEL",
    "LEVEL_ROWS",
    "LEVEL_SHARE",
    "LEVEL_SWITCH",
    "level_tol",
    "level_ok",
    "level_rows",
    "level_power",
    "made_partition",
    "LinkPower",
    "rule_for",
    "leaf_square",
    "in_front",
    "pair_power",
    "pair_rows",
    "area_rows",
    "cached_power_rows",
    "cache_hits",
    "from_oracle",
    "apply",
    "power_rows",
    "drop_constant_rows",
    "stored_rows",
    "recorded",
    "frozen",
    "current",
    "DETAIL_CHECK",
    "level_detail",
    "detail_refused",
]

FINE, LEAF, POLY, POLY_LEAF = 0, 1, 2, 3
# LEVEL: one power link per exact link from an inner emitter, its row the rows of every leaf under the emitter
# (their own rules, ``rule_for``) pushed up to the emitter's level (``level_rows``): exact for any function of
# the emitter's level, and a function of (emitter, receiver) once made, however its leaves are split later
LEVEL = 4
# the Galerkin mode's stored links carry LEVEL power links (``current(..., level=...)``) where ``level_ok`` holds
# (default); False: one power link per leaf under an inner emitter for every link.
# benchmarks/bench_cornell_rows_ab.py switches it
LEVEL_ROWS = True
# A LEVEL link delivers its emitter's function at its own level, not its leaves': the per-leaf power less the
# detail of the light below the emitter. Where that detail correlates with the receivers' form factors the
# differences add up, and a closed scene amplifies them by its bounces (1 / (1 - rho): 1000 at rho 0.999), so the
# oracle's eps per link is not conservative enough (closed furnace at rho 0.999, eps 1e-4: 2.3e-3 of the emitted
# power escaped with every inner link LEVEL). ``level_ok`` takes a LEVEL row only where its power differs from the
# per-leaf power by at most LEVEL_SHARE * eps * (the link's share of the power leaving every surface) of the
# emitted power: summed over every link, the LEVEL rows then change the delivered power by at most
# LEVEL_SHARE * eps of the emitted power, however stiff the scene (stats["galerkin"]["level_change"])
LEVEL_SHARE = 1.0
# a link takes a LEVEL row within this fraction of ``level_tol``, and keeps it within the whole tolerance
# (``level_ok``'s ``was_level``): no flip-flop between passes near the tolerance
LEVEL_SWITCH = 0.5
# The Galerkin mode's partly occluded links from inner emitters get no exact power and no leaf light (its operator is
# linear in the node's coefficients): they deliver V(x) H_node(x), the emitter's function at its own level. Where
# the light under the node has detail the node's function lacks, they deliver the wrong power, and the errors add up
# with one sign (a lit floor's dark shadows and contact edges: the Cornell MGF box's floor root sent 12 % of its
# power nowhere, 1.6 % of the emitted, eps 0.05). ``detail_refused``: such a link is refused (its emitter split)
# where the node's function misses the light of its leaves by more than ``level_tol`` (``level_detail``): the
# tolerance of a LEVEL row, whose difference from the per-leaf power is the same level mismatch. False: off
DETAIL_CHECK = True


def leaf_square(q: int) -> tuple[np.ndarray, np.ndarray]:
    """The emitter rule of the FINE and LEAF rules (whole sources): ``quadrature.fine_square(q)``, the q x q rule
    on each quarter. One rule for both, so that the power links of one source leaf (FINE from the links where it
    is the emitter, LEAF from the links of the inner emitters above it) integrate U(y) F(y -> R) at the same
    nodes y: over all the receivers of a closed scene, where sum_R F(y -> R) = 1 at every y, they then deliver
    exactly the source's power (the emitter-side integral; ``power_kernel.RECEIVER_SIDE`` links are not exact,
    they are accurate to ~1e-8 of their power). Two rules' errors on near receivers do not cancel, and a closed
    scene amplifies what is left by 1 / (1 - rho) (tests/test_galerkin.py::test_furnace_power_rows_sum_to_one)."""
    return fine_square(q)


def rule_for(h, src, rec, under_inner: bool) -> np.ndarray:
    """The rule of power links (source node src i[M], receiver rec i[M]): u8[M]; ``under_inner``: the
    sources are leaves under an inner emitter (LEAF / POLY_LEAF / POLY), else the emitters themselves
    (FINE / POLY: the rule of the oracle's power check of a link from src, leaf or inner).

    Lambert's formula on a whole parallelogram needs it wholly in front of the receiver's plane: a source
    that crosses that plane (or lies behind it) takes a polygon rule, clipped to its part in front (zero
    behind: ``_pair_rows``), whether it is an emitter or a leaf under one, so that whether a link gets its
    exact power does not depend on the order in which its emitter was split."""
    src, rec = np.asarray(src, np.int64), np.asarray(rec, np.int64)
    m_src, m_rec = refine.has_support(h, src), refine.has_support(h, rec)
    poly = m_rec | ~in_front(h, src, rec)
    if not under_inner:
        # a masked inner emitter's own power is checked on its fine masks (its leaves carry the power links)
        poly |= m_src & (h.n_children[src] == 0)
        return np.where(poly, POLY, FINE).astype(np.uint8)
    return np.where(m_src, POLY, np.where(poly, POLY_LEAF, LEAF)).astype(np.uint8)


def in_front(h, e, r, scale=None) -> np.ndarray:
    """b[M]: every corner of node e's parallelogram lies in front of (or on) node r's plane, within the
    tolerance of ``energy.area_link_power`` (1e-9 sqrt(area) of node ``scale``, default e: that link's emitter)."""
    e, r = np.asarray(e, np.int64), np.asarray(r, np.int64)
    if len(e) == 0:
        return np.zeros(0, bool)
    # corners, normals and sizes once per distinct node (a batch's pairs share few of each), then per pair
    ue, ie = np.unique(e, return_inverse=True)
    ur, ir = np.unique(r, return_inverse=True)
    eg, rg = h.geom(ue), h.geom(ur)
    corners = (eg[:, None, 0] + np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) @ eg[:, 1:])[ie.ravel()]
    rn = np.cross(rg[:, 1], rg[:, 2])
    rn = rn / np.linalg.norm(rn, axis=1)[:, None]
    ir = ir.ravel()
    d = np.einsum("lvc,lc->lv", corners - rg[ir, None, 0], rn[ir])
    if scale is None:
        size = np.sqrt(np.linalg.norm(np.cross(eg[:, 1], eg[:, 2]), axis=1))[ie.ravel(), None]
    else:
        us, js = np.unique(np.asarray(scale, np.int64), return_inverse=True)
        sg = h.geom(us)
        size = np.sqrt(np.linalg.norm(np.cross(sg[:, 1], sg[:, 2]), axis=1))[js.ravel(), None]
    return np.all(d >= -1e-9 * size, axis=1)


def _behind(h, supports, e, r) -> np.ndarray:
    """b[M]: no point of emitter node e's support lies in front of receiver node r's plane (behind it or in
    it, within ``polygon_power.crosses_plane``'s tolerance): it sends the receiver's front nothing."""
    e, r = np.asarray(e, np.int64), np.asarray(r, np.int64)
    if len(e) == 0:
        return np.zeros(0, bool)
    eg, rg = h.geom(e), h.geom(r)
    ee, eok = supports.gather(e)
    st = ee[..., :2]
    pts = eg[:, None, 0] + st[..., 0, None] * eg[:, None, 1] + st[..., 1, None] * eg[:, None, 2]
    rn = np.cross(rg[:, 1], rg[:, 2])
    rn = rn / np.linalg.norm(rn, axis=1)[:, None]
    d = np.einsum("lvc,lc->lv", pts - rg[:, None, 0], rn)
    tol = 1e-9 * np.sqrt(np.linalg.norm(np.cross(eg[:, 1], eg[:, 2]), axis=1))[:, None]
    return ~np.any((d > tol) & (eok > 0), axis=1)


def pair_power(h, supports, src, rec, U, rule, q: int) -> np.ndarray:
    """Power of sources src i[M] with coefficients U f[M, n2, 3] into receivers rec i[M] by the polygon
    rules (POLY, POLY_LEAF; ``supports``: the hierarchy's ``SupportEdges``): f[M, 3], NaN where Lambert's
    formula does not apply (or the rule is another). The power is linear in U: ``pair_rows`` . U."""
    return np.einsum("ma,mac->mc", pair_rows(h, supports, src, rec, rule, q), np.asarray(U, np.float64))


def pair_rows(h, supports, src, rec, rule, q: int) -> np.ndarray:
    """Power of each basis function of sources src i[M] (unit coefficient) into receivers rec i[M] by the
    polygon rules: f[M, n2], NaN where Lambert's formula does not apply or the rule is not a polygon rule.

    A node's geometry and support never change once made, so the rows of a (source, receiver, rule) are
    cached on the hierarchy (``PairRows``): a pair that shooting asks again, or the Galerkin mode's next pass,
    finds them made. Rounding depends on the batch a row was made in (1 ulp), so ``power_rows`` computes its
    own."""
    return _cached_rows(h, "_pair_rows", _pair_rows, supports, src, rec, rule, q)


def _cached_rows(h, attr: str, make, supports, src, rec, rule, q: int) -> np.ndarray:
    """Rows of (src, rec, rule) from the hierarchy's ``PairRows`` cache h.<attr>, the missing ones made once
    per distinct pair by make(h, supports, src, rec, rule, q) and kept."""
    src, rec = np.asarray(src, np.int64), np.asarray(rec, np.int64)
    rule = np.asarray(rule, np.uint8)
    cache = getattr(h, attr, None)
    if cache is None or cache.q != q or cache.k != h.k:
        cache = PairRows(h.k, q)
        setattr(h, attr, cache)
    keys = _pair_keys(src, rec, rule)
    out, hit = cache.get(keys)
    miss = np.nonzero(~hit)[0]
    if len(miss):
        uk, first, inv = np.unique(keys[miss], return_index=True, return_inverse=True)
        m = miss[first]  # each distinct missing pair once
        rows = make(h, supports, src[m], rec[m], rule[m], q)
        cache.put(uk, rows)
        out[miss] = rows[inv.ravel()]
    return out


def cache_hits(h) -> int:
    """Rows found made in the hierarchy's caches of ``pair_rows`` and ``area_rows`` so far."""
    return sum(getattr(getattr(h, a, None), "hits", 0) for a in ("_pair_rows", "_area_rows"))


def _pair_keys(src, rec, rule) -> np.ndarray:
    """One int64 per (source, receiver, rule): node indices below 2**30."""
    if len(src) and max(int(src.max()), int(rec.max())) >= 1 << 30:
        raise ValueError(f"pair_rows: node index {max(int(src.max()), int(rec.max()))} is 2**30 or more")
    return (src << 32) | (rec << 2) | rule.astype(np.int64)


class PairRows:
    """Rows f[n, n2] of (source, receiver, rule) keys, kept sorted for vectorised look-ups; ``hits`` and
    ``misses`` count the rows asked for (``get``) that were found or not."""

    def __init__(self, k: int, q: int):
        self.k, self.q = int(k), int(q)
        self.keys = np.zeros(0, np.int64)
        self.rows = np.zeros((0, k * k))
        self.hits = self.misses = 0

    def get(self, keys) -> tuple[np.ndarray, np.ndarray]:
        """(rows f[M, n2], NaN where missing; found b[M])."""
        out = np.full((len(keys), self.k * self.k), np.nan)
        if len(self.keys) == 0:
            self.misses += len(keys)
            return out, np.zeros(len(keys), bool)
        pos = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        hit = self.keys[pos] == keys
        out[hit] = self.rows[pos[hit]]
        n_hit = int(hit.sum())
        self.hits += n_hit
        self.misses += len(keys) - n_hit
        return out, hit

    def has(self, keys) -> np.ndarray:
        """b[M]: the keys held (not counted as hits or misses)."""
        if len(self.keys) == 0:
            return np.zeros(len(keys), bool)
        pos = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        return self.keys[pos] == keys

    def put(self, keys, rows) -> None:
        """Add rows of new keys (sorted, distinct, none already held): merged in place of a full re-sort."""
        if len(keys) == 0:
            return
        at = np.searchsorted(self.keys, keys)
        self.keys, self.rows = np.insert(self.keys, at, keys), np.insert(self.rows, at, rows, axis=0)


def area_rows(h, supports, src, rec, rule, q: int) -> np.ndarray:
    """Power of each basis function of sources src i[M] (unit coefficient) into whole receivers rec i[M] by the
    whole-parallelogram rules, unscaled (W per unit coefficient, as ``pair_rows``): FINE, the fine 2 x 2 rule
    with the source's fine masks (``SupportEdges.fine_masks``: ones for a whole node, as ``power_rows``), the
    oracle's power check of a link from src; LEAF, the same rule over a whole leaf (``leaf_square``), the
    oracle's emitter check of a leaf under an inner emitter. f[M, n2], NaN where Lambert's formula does not apply or
    the rule is a polygon one. The power of coefficients U f[M, n2, C] is rows . U.

    Cached on the hierarchy (``PairRows``, apart from ``pair_rows``' cache): the oracle's checks of the next
    Galerkin pass, which sees the same links with a new B, find them made. Rounding depends on the batch a
    row was made in (1 ulp of the power)."""
    return _cached_rows(h, "_area_rows", _area_rows, supports, src, rec, rule, q)


def _area_rows(h, supports, src, rec, rule, q: int) -> np.ndarray:
    """``area_rows`` computed: every emitter basis function as one channel of ``energy.area_link_power``."""
    n2 = h.k * h.k
    out = np.full((len(src), n2), np.nan)
    for r in (FINE, LEAF):
        sel = np.nonzero(rule == r)[0]
        if len(sel) == 0:
            continue
        e, rc = src[sel], rec[sel]
        st, w = leaf_square(q)
        masks = supports.fine_masks(e) if r == FINE else np.ones((len(sel), len(w)))
        U = np.broadcast_to(np.eye(n2), (len(sel), n2, n2))
        out[sel] = energy.area_link_power(h.geom(rc), h.geom(e), U, masks, h.k, st, w)
    return out


def cached_power_rows(h, supports, src, rec, rule, q: int) -> np.ndarray:
    """``power_rows`` through the hierarchy's caches (``area_rows``, ``pair_rows``): the rows the oracle's
    checks made are taken, the others made and kept there for its next pass. f[M, n2], scaled as
    ``power_rows``' (which computes its own: rounding differs by the batch a row was made in, 1 ulp)."""
    src, rec = np.asarray(src, np.int64), np.asarray(rec, np.int64)
    rule = np.asarray(rule, np.uint8)
    rows = np.full((len(src), h.k * h.k), np.nan)
    if len(src) == 0:
        return rows
    poly = (rule == POLY) | (rule == POLY_LEAF)
    level = rule == LEVEL
    if poly.any():
        rows[poly] = pair_rows(h, supports, src[poly], rec[poly], rule[poly], q)
    area = ~poly & ~level
    if area.any():
        rows[area] = area_rows(h, supports, src[area], rec[area], rule[area], q)
    rows = rows / _scale(h, rec)[:, None]
    if level.any():  # already scaled
        rows[level] = level_rows(h, supports, src[level], rec[level], q, cached=True)
    return rows


def level_rows(h, supports, e, r, q: int, cached: bool = False) -> np.ndarray:
    """LEVEL rows of power links from inner emitters e i[M] to receivers r i[M], scaled as ``power_rows``:
    f[M, n2], row_e = sum over the non-empty leaves l under e of Push(e -> l)^T row_l, where row_l is the
    leaf's power row by its own rule (``rule_for(..., under_inner=True)``) and Push(e -> l) the product of the
    two-scale push matrices from e down to l. So row_e . c is the power of the function c of e's level pushed to
    its leaves, as the per-leaf power links deliver it (to rounding); the operator applies it to e's pulled
    coefficients. ``cached``: the leaves' rows through the hierarchy's caches (``cached_power_rows``), else
    computed (``power_rows``). NaN where a leaf's rule is undefined."""
    e, r = np.asarray(e, np.int64), np.asarray(r, np.int64)
    n2 = h.k * h.k
    out = np.zeros((len(e), n2))
    if len(e) == 0:
        return out
    counts, under = refine.leaves_under(h, e)
    link = np.repeat(np.arange(len(e)), counts)
    if cached:  # the partition of e into the topmost nodes with rows already made (the leaves the oracle saw)
        link, under = made_partition(h, e, r, link, under, q)
    rec = r[link]
    rule = rule_for(h, under, rec, True)
    if cached:
        v = cached_power_rows(h, supports, under, rec, rule, q)
    else:
        v = power_rows(h, under, rec, rule, h.k, q, supports)
    target, node = e[link], under.copy()
    mats = np.stack(h.mats)
    idx = np.nonzero(node != target)[0]
    while len(idx):  # a loop over tree levels: each leaf's row one level up per trip
        v[idx] = np.einsum("mab,ma->mb", mats[h.push_idx[node[idx]]], v[idx])
        node[idx] = h.parent[node[idx]]
        idx = idx[node[idx] != target[idx]]
    np.add.at(out, link, v)
    return out


def _pair_rows(h, supports, src, rec, rule, q: int) -> np.ndarray:
    """``pair_rows`` computed: the emitter basis functions as channels of ``polygon_power.node_link_power``.
    A source crossing its receiver's plane takes, with either rule, the rule over its part in front
    (``polygon_power.clipped_rule``); one wholly behind it (or in it) delivers zero."""
    n2 = h.k * h.k
    out = np.full((len(src), n2), np.nan)
    eye = lambda n: np.broadcast_to(np.eye(n2), (n, n2, n2))  # noqa: E731
    poly = (rule == POLY) | (rule == POLY_LEAF)
    cut, behind = np.zeros(len(src), bool), np.zeros(len(src), bool)
    cut[poly] = polygon_power.crosses_plane(h, supports, src[poly], rec[poly])
    behind[poly] = _behind(h, supports, src[poly], rec[poly])
    out[behind] = 0.0  # a source wholly behind (or in) the receiver's plane lights none of its front
    for r, kind in ((POLY, "node"), (POLY_LEAF, "leaf")):
        sel = np.nonzero((rule == r) & ~cut & ~behind)[0]
        if len(sel):
            e_rule = polygon_power.rules(h, src[sel], kind, q)
            out[sel] = polygon_power.node_link_power(h, supports, rec[sel], src[sel], eye(len(sel)), e_rule, q)
    sel = np.nonzero(cut)[0]  # emitters crossing the receiver's plane: the part in front of it, either kind
    if len(sel):
        # distinct (source, receiver surface) pairs in order of first appearance, each with its last receiver
        # node in the batch (what a dict over the links kept), their rules made together
        key = (src[sel] << 32) | h.surface[rec[sel]].astype(np.int64)
        uk, first, inv = np.unique(key, return_index=True, return_inverse=True)
        last = len(key) - 1 - np.unique(key[::-1], return_index=True)[1]
        order = np.argsort(first, kind="stable")
        made = polygon_power.clipped_rules(h, (src[sel][first[order]], rec[sel][last[order]]), q)
        st_u, w_u = polygon_power.gather_rule(made)  # padded to the largest, as over every link
        slot = np.empty(len(uk), np.int64)
        slot[order] = np.arange(len(uk))
        e_rule = st_u[slot[inv.ravel()]], w_u[slot[inv.ravel()]]
        out[sel] = polygon_power.node_link_power(
            h, supports, rec[sel], src[sel], eye(len(sel)), e_rule, q, e_cut=np.ones(len(sel), bool)
        )
    return out


class LinkPower(NamedTuple):
    """The exact powers of one batch of L links: ``mask`` b[L] links that get them, ``P`` f[L, 3] (NaN where
    not masked), and their sources: node ``src`` i[M], link ``link`` i[M] (index in the batch), ``rule`` u8[M]."""

    mask: np.ndarray
    P: np.ndarray
    src: np.ndarray
    link: np.ndarray
    rule: np.ndarray


def none(L: int) -> LinkPower:
    z = np.zeros(0, np.int64)
    return LinkPower(np.zeros(L, bool), np.full((L, 3), np.nan), z, z, np.zeros(0, np.uint8))


def from_oracle(
    h, e_b, ok, exact, leaf_sel=None, leaf_rep=None, leaf_nodes=None, P_leaf=None, r_b=None, leaf_rule=None
) -> LinkPower:
    """The LinkPower of a batch from the oracle's power checks: ``ok`` b[L] the links checked, ``exact``
    f[ok.sum(), 3] their power from the emitter node (FINE rule, m_fine masks); ``leaf_sel`` the links whose
    inner emitter's leaves were checked, ``leaf_rep`` / ``leaf_nodes`` i[M] link and leaf of each pair and
    ``P_leaf`` f[M, 3] their powers (LEAF rule). A leaf emitter qualifies if its support is whole (its fine
    masks are ones, as ``power_rows`` assumes) or its power came from the polygon rule (``r_b`` given: POLY
    where ``rule_for`` says so), an inner one if its leaves were checked (their rules ``leaf_rule`` u8[M],
    default LEAF); every power finite."""
    L = len(e_b)
    out = none(L)
    P = out.P
    pos = np.nonzero(ok)[0]
    P[pos] = exact
    leaf = h.n_children[e_b] == 0
    if r_b is None:
        rule_l = np.full(L, FINE, np.uint8)
        whole = ~refine.has_support(h, e_b)
    else:
        rule_l = rule_for(h, e_b, r_b, False)
        whole = np.ones(L, bool)
    m_leaf = ok & leaf & whole & np.isfinite(P).all(axis=1)
    m_inner = np.zeros(L, bool)
    src, link, rule = [e_b[m_leaf]], [np.nonzero(m_leaf)[0]], [rule_l[m_leaf]]
    if leaf_sel is not None and len(leaf_sel):
        bad = np.zeros(L, np.int64)
        np.add.at(bad, leaf_rep, ~np.isfinite(P_leaf).all(axis=1))
        fine = np.zeros((L, 3))
        np.add.at(fine, leaf_rep, np.nan_to_num(P_leaf, nan=0.0))
        m_inner[leaf_sel] = bad[leaf_sel] == 0
        P[m_inner] = fine[m_inner]
        keep = m_inner[leaf_rep]
        src.append(leaf_nodes[keep])
        link.append(leaf_rep[keep])
        rule.append(np.full(int(keep.sum()), LEAF) if leaf_rule is None else leaf_rule[keep])
    mask = m_leaf | m_inner
    P[~mask] = np.nan
    cat = lambda xs, dt: np.concatenate(xs).astype(dt)  # noqa: E731
    return LinkPower(mask, P, cat(src, np.int64), cat(link, np.int64), cat(rule, np.uint8))


def _scale(h, r_idx) -> np.ndarray:
    """Power per unit constant coefficient of each receiver: sqrt(A_r) * moment_0 (its support's)."""
    return np.sqrt(h.area[r_idx]) * h.moment[r_idx, 0]


def _rest(h, r_idx) -> np.ndarray:
    """moment_a / moment_0 for a > 0 of each receiver f[L, n2 - 1] (zeros for whole ones): the power the
    higher coefficients hold per unit of the constant one's."""
    m = h.moment[r_idx]
    return np.where(m[:, :1] != 0, m[:, 1:] / np.where(m[:, :1] != 0, m[:, :1], 1.0), 0.0)


def apply(h, r_b, dH, rho_r, lp: LinkPower, accept) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
    """(dR, dH, exact b[L], power links (src, receiver, rule) of the accepted exact links) of a batch: the
    constant coefficient of the accepted exact links set to deliver their power. rho_r f[L, 3]."""
    dH = np.array(dH, np.float64)
    s = _scale(h, r_b)
    fix = lp.mask & accept & (s > 0)
    dH[fix, 0, :] = lp.P[fix] / s[fix, None]
    masked = np.nonzero(fix & refine.has_support(h, r_b))[0]  # the higher coefficients hold power too
    if len(masked):
        dH[masked, 0, :] -= np.einsum("la,lac->lc", _rest(h, r_b[masked]), dH[masked, 1:, :])
    keep = fix[lp.link]
    links = (lp.src[keep], r_b[lp.link[keep]], lp.rule[keep])
    return rho_r[:, None, :] * dH, dH, fix, links


def power_rows(h, src, rec, rule, k: int, q: int, supports=None) -> np.ndarray:
    """Constant rows of the power links (source node src i[M] to receiver rec i[M] by ``rule``): f[M, n2],
    so that row . U_src is the power the shot delivered per unit constant coefficient of the receiver
    (``supports``: the hierarchy's ``SupportEdges`` for the polygon rules; made here if None)."""
    M, n2 = len(src), k * k
    rows = np.zeros((M, n2))
    poly = np.nonzero((rule == POLY) | (rule == POLY_LEAF))[0]
    if len(poly):
        if supports is None:
            from .supports import SupportEdges

            supports = SupportEdges(h)
        # computed, not cached: the rows are then a function of these links alone, so that a saved and loaded
        # solution freezes to the same bits
        rows[poly] = _pair_rows(h, supports, src[poly], rec[poly], rule[poly], q)
    st, w = leaf_square(q)
    for r in (FINE, LEAF):
        sel = np.nonzero(rule == r)[0]
        if len(sel) == 0:
            continue
        e, rc = src[sel], rec[sel]
        masks = np.ones((len(sel), len(st)))  # LEAF sources are whole (``rule_for``), FINE ones too here
        U = np.broadcast_to(np.eye(n2), (len(sel), n2, n2))  # every emitter basis function, one per channel
        rows[sel] = energy.area_link_power(h.geom(rc), h.geom(e), U, masks, k, st, w)
    rows = rows / _scale(h, rec)[:, None]
    level = np.nonzero(rule == LEVEL)[0]
    if len(level):  # already scaled
        if supports is None:
            from .supports import SupportEdges

            supports = SupportEdges(h)
        rows[level] = level_rows(h, supports, src[level], rec[level], q)
    return rows


def drop_constant_rows(h, rec, K, exact) -> None:
    """The constant row of each exact link's block K f[L, n2, n2] (receiver rec i[L]), in place: its power
    links carry the power, so the row is what makes the receiver's support hold exactly that (0 for a
    whole receiver, -sum_a>0 (moment_a / moment_0) K_a for a masked one, as ``apply``)."""
    idx = np.nonzero(exact)[0]
    K[idx, 0, :] = 0.0
    masked = idx[refine.has_support(h, rec[idx])]
    if len(masked):
        K[masked, 0, :] = -np.einsum("la,lab->lb", _rest(h, rec[masked]), K[masked, 1:, :])


def recorded(exacts: list, powers: list) -> dict:
    """``ShotLinks`` fields of one shot from its batches' ``apply`` results (exact b[L_i], power links)."""
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
    return dict(
        exact=cat(exacts, bool),
        power_emitter=cat([p[0] for p in powers], np.int64),
        power_receiver=cat([p[1] for p in powers], np.int64),
        power_rule=cat([p[2] for p in powers], np.uint8),
    )


def gather(shots) -> tuple:
    """The recorded shots' power links, concatenated: (exact b[L] over the shots' links, source node i[M],
    receiver i[M], rule u8[M], shot i[M] (position in ``shots``))."""
    get = lambda sl, f, n, dt: np.zeros(n, dt) if getattr(sl, f, None) is None else np.asarray(getattr(sl, f), dt)  # noqa: E731
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
    exact = cat([get(sl, "exact", len(sl.receiver), bool) for sl in shots], bool)
    src = cat([get(sl, "power_emitter", 0, np.int64) for sl in shots], np.int64)
    rec = cat([get(sl, "power_receiver", 0, np.int64) for sl in shots], np.int64)
    rule = cat([get(sl, "power_rule", 0, np.uint8) for sl in shots], np.uint8)
    shot = cat([np.full(len(get(sl, "power_emitter", 0, np.int64)), j) for j, sl in enumerate(shots)], np.int64)
    return exact, src, rec, rule, shot


def frozen(h, shots, k: int, q: int, dtype) -> tuple:
    """The power links of recorded shots for the frozen transport: (exact b[L] over the shots' links, source
    node i[M], receiver i[M], shot i[M] (position in ``shots``), blocks f[M, n2, n2] nonzero in row 0 only)."""
    n2 = k * k
    exact, src, rec, rule, shot = gather(shots)
    K = np.zeros((len(src), n2, n2), dtype)
    if len(src):
        rows = stored_rows(shots, n2)
        if rows is None:
            rows = power_rows(h, src, rec, rule, k, q)
        bad = np.nonzero(~np.isfinite(rows).all(axis=1))[0]
        if len(bad):  # a power link's rule must be defined where the oracle booked it
            i = int(bad[0])
            raise FloatingPointError(
                f"exact_power.frozen: {len(bad)} of {len(src)} power links have non-finite rows, first: source node "
                f"{int(src[i])} -> receiver node {int(rec[i])}, rule {int(rule[i])}"
            )
        K[:, 0, :] = rows
    return exact, src, rec, shot, K


def level_tol(eps: float, emitted, leaving, share: float | None = None) -> np.ndarray:
    """Relative tolerance f[C] of a LEVEL link's power against its per-leaf power (``level_ok``), per channel:
    share * eps * emitted / leaving (``share`` default ``LEVEL_SHARE``), where ``emitted`` f[C] is the scene's
    emitted power and ``leaving`` f[C] the power leaving every surface and light with the current radiosity (the
    power the links deliver, one bounce: emitted / (1 - rho) in a closed furnace). A link within it changes what
    it delivers by at most its share (P_link / leaving) of share * eps * emitted, so all links together by at
    most share * eps * emitted per channel. 0 where nothing is emitted or leaves."""
    share = LEVEL_SHARE if share is None else float(share)
    if not (np.isfinite(eps) and eps > 0 and np.isfinite(share) and share >= 0):
        raise ValueError(f"exact_power.level_tol: eps {eps!r} must be > 0 and share {share!r} >= 0, both finite")
    emitted, leaving = np.asarray(emitted, np.float64), np.asarray(leaving, np.float64)
    if emitted.shape != leaving.shape or (emitted < 0).any() or (leaving < 0).any():
        raise ValueError(
            f"exact_power.level_tol: emitted {emitted.tolist()} and leaving {leaving.tolist()} must be non-negative "
            "powers of the same channels"
        )
    ok = (emitted > 0) & (leaving > 0)
    return np.where(ok, share * eps * emitted / np.where(ok, leaving, 1.0), 0.0)


def level_ok(P_leaf, P_level, tol, was_level=None) -> np.ndarray:
    """b[M]: LEVEL power f[M, C] within tol f[C] (``level_tol``) of the per-leaf power P_leaf f[M, C] (what the
    oracle's emitter check summed over the leaves), relative to P_leaf, in every channel (a channel with no
    power must get none); within ``LEVEL_SWITCH`` of tol for a link that does not have a LEVEL row yet
    (``was_level`` b[M]: the links the last linear solve had with one; None: none had), so that a link near
    tol does not flip between passes (a pass that changes a link's rows solves again)."""
    P_leaf, P_level = np.asarray(P_leaf, np.float64), np.asarray(P_level, np.float64)
    tol = np.broadcast_to(np.asarray(tol, np.float64), (len(P_leaf), P_leaf.shape[1]))
    kept = np.zeros(len(P_leaf), bool) if was_level is None else np.asarray(was_level, bool)
    tol = np.where(kept[:, None], tol, LEVEL_SWITCH * tol)
    d = np.abs(P_level - P_leaf)
    return np.all(np.isfinite(d) & (d <= tol * np.abs(P_leaf)), axis=1)


def level_power(h, supports, e, r, U, q: int, known=None) -> np.ndarray:
    """Power f[M, 3] that LEVEL power links from inner emitters e i[M] deliver into receivers r i[M] from node
    coefficients U (rows by ``level_rows(..., cached=True)``, the rows the Galerkin operator takes): what its
    oracle books for them, so that the energy balance of the solve closes on the operator's power. ``known``:
    (rows f[M, n2], found b[M]) already made by that function (``transport.BlockCache.rows_of``)."""
    e, r = np.asarray(e, np.int64), np.asarray(r, np.int64)
    if len(e) == 0:
        return np.zeros((0, 3))
    if known is None:
        rows = level_rows(h, supports, e, r, q, cached=True)
    else:
        rows, found = known
        rows = np.array(rows, np.float64)
        if (~found).any():
            rows[~found] = level_rows(h, supports, e[~found], r[~found], q, cached=True)
    return np.einsum("ma,mac->mc", rows, np.asarray(U[e], np.float64)) * _scale(h, r)[:, None]


def made_partition(h, e, r, link, under, q: int) -> tuple[np.ndarray, np.ndarray]:
    """(link i[P], node i[P]): each leaf under[i] of link link[i] (from e[link] to r[link]) replaced by its topmost
    ancestor strictly below the emitter whose row by ``rule_for(..., under_inner=True)`` is in the hierarchy's
    caches (``pair_rows``, ``area_rows``: the leaves an oracle check saw before they were split), itself if none,
    each (link, node) once: a partition of the emitter, so a LEVEL row needs no rows of leaves split since."""
    pick, cur = under.copy(), h.parent[under]
    idx = np.nonzero((under != e[link]) & (cur != e[link]))[0]
    while len(idx):  # a loop over tree levels
        c, rc = cur[idx], r[link[idx]]
        rule = rule_for(h, c, rc, True)
        keys = _pair_keys(c, rc, rule)
        made = np.zeros(len(idx), bool)
        for attr, sel in (("_pair_rows", (rule == POLY) | (rule == POLY_LEAF)), ("_area_rows", rule == LEAF)):
            cache = getattr(h, attr, None)
            if cache is not None and cache.q == q and cache.k == h.k and sel.any():
                made[sel] = cache.has(keys[sel])
        pick[idx[made]] = c[made]
        cur[idx] = h.parent[c]
        idx = idx[cur[idx] != e[link[idx]]]
    key = np.unique((link.astype(np.int64) << 32) | pick)
    return key >> 32, key & 0xFFFFFFFF


def stored_rows(shots, n2: int) -> np.ndarray | None:
    """The rows f[M, n2] of the shots' power links (``gather`` order) where every shot with power links carries
    them (``ShotLinks.power_rows``: the Galerkin mode keeps the rows its solve used), else None."""
    rows = []
    for sl in shots:
        m = 0 if getattr(sl, "power_emitter", None) is None else len(sl.power_emitter)
        if m == 0:
            continue
        got = getattr(sl, "power_rows", None)
        if got is None or np.shape(got) != (m, n2):
            return None
        rows.append(np.asarray(got, np.float64))
    return np.concatenate(rows) if rows else None


def current(h, e, r, level=False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Power links (source, receiver, rule) of exact links (e, r) i[L] on the hierarchy as it is now: a leaf
    emitter by FINE or POLY, an inner one by its present non-empty leaves (``rule_for``), as the oracle's power check
    finds them on this tree (the Galerkin mode's frozen system then delivers what its last pass booked); where
    ``level`` (bool, or b[L] per link: the Galerkin mode's ``level_ok`` choice), an inner one by one LEVEL power
    link from the emitter itself (``level_rows``)."""
    e, r = np.asarray(e, np.int64), np.asarray(r, np.int64)
    lv = np.broadcast_to(np.asarray(level, bool), e.shape)
    leaf = h.n_children[e] == 0
    src, rec, rule = [e[leaf]], [r[leaf]], [rule_for(h, e[leaf], r[leaf], False)]
    at_level = np.nonzero(~leaf & lv)[0]
    if len(at_level):
        src.append(e[at_level])
        rec.append(r[at_level])
        rule.append(np.full(len(at_level), LEVEL, np.uint8))
    inner = np.nonzero(~leaf & ~lv)[0]
    if len(inner):
        counts, under = refine.leaves_under(h, e[inner])
        src.append(under)
        rec.append(np.repeat(r[inner], counts))
        rule.append(rule_for(h, src[-1], rec[-1], True))
    return np.concatenate(src), np.concatenate(rec), np.concatenate(rule)


def level_detail(h, nodes) -> np.ndarray:
    """f[M, 3]: how far the unshot function h.U[n] of each inner node n in nodes i[M] is from the light of its leaves,
    sum_leaves int |U_leaf - U_n| / sum_leaves int |U_leaf| per channel (``leaf_light.leaf_points``' rule on the
    leaves' real supports; 0 where the leaves carry no light, and for a leaf, which is its own light). It bounds
    the relative difference between the power the node's function and its leaves' light send through any
    kernel that is constant over the node, and tracks it where the kernel varies slowly. All nodes at once."""
    nodes = np.asarray(nodes, np.int64)
    out = np.zeros((len(nodes), 3))
    inner = np.nonzero(h.n_children[nodes] > 0)[0]
    if not len(inner):
        return out
    counts, under = refine.leaves_under(h, nodes[inner])
    y, w, u_leaf, pos = leaf_light.leaves_rule(h, under)
    if len(w) == 0:
        return out
    m = np.repeat(np.arange(len(inner)), counts)[pos]  # the node (of inner) each point belongs to
    n = nodes[inner][m]
    d = y - h.origin[n]
    u, v = h.u[n], h.v[n]
    uu, uv, vv = (u * u).sum(1), (u * v).sum(1), (v * v).sum(1)
    du, dv = (d * u).sum(1), (d * v).sum(1)
    det = uu * vv - uv * uv
    s, t = (vv * du - uv * dv) / det, (uu * dv - uv * du) / det
    u_node = np.einsum("qa,qac->qc", legendre_2d(h.k, s, t), np.asarray(h.U[n], np.float64))
    u_node /= np.sqrt(h.area[n])[:, None]
    tot, diff = np.zeros((len(inner), 3)), np.zeros((len(inner), 3))
    np.add.at(tot, m, np.abs(u_leaf) * w[:, None])
    np.add.at(diff, m, np.abs(u_leaf - u_node) * w[:, None])
    out[inner] = np.where(tot > 0, diff / np.where(tot > 0, tot, 1.0), 0.0)
    return out


def detail_refused(h, e, check, tol) -> np.ndarray:
    """b[L]: links from emitters e i[L] to refuse because the emitter's function misses its leaves' light by more
    than tol f[3] (``level_tol``) in some channel (``level_detail``), among the links where check b[L] (the
    Galerkin mode's accepted links that are partly occluded, from inner emitters, without exact power)."""
    e, check = np.asarray(e, np.int64), np.asarray(check, bool)
    out = np.zeros(len(e), bool)
    idx = np.nonzero(check & (h.n_children[e] > 0))[0]
    if not len(idx):
        return out
    nodes, inv = np.unique(e[idx], return_inverse=True)
    d = level_detail(h, nodes)
    out[idx] = ~np.all(d[inv] <= np.asarray(tol, np.float64), axis=1)
    return out
