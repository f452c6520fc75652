"""Ray-cast visibility in JAX: any-hit segment tests against triangles.

Written per component (x, y, z arrays) and chunked with ``lax.map``: the same
test written with cross/einsum on (R, T, 3) arrays was 45x slower here
(DESIGN.md section 6). Triangles are opaque from both sides.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .. import sharding
from ..padding import bucket, buckets

__all__ = [
    "area_fraction",
    "point_fraction",
    "segments_blocked",
    "link_fractions",
    "link_hits",
    "link_tiled",
    "emitter_samples",
]

# Segment parameter margins, relative to the segment's length (coordinates are taken relative to each link,
# so float32 rounding is ~1e-7 of it): an occluder touching the receiver point (the underside of a plate lying on
# the floor, gap 0) blocks, down to t = -T_NEAR; hits within T_FAR of the emitter end are the emitter's own plane.
# Which triangles in the receiver's plane count as such contact occluders is culling.shaft_candidates' choice:
# only those facing the receiver (a coincident surface facing its way is not one). With receiver normals, the
# link kernels also drop, for each segment to a sample in front of the receiver's plane, the candidates wholly on
# or behind that plane other than such contact occluders (``_behind_receiver``): a face's coplanar sibling
# triangle touched its diagonal's rays at t = 0 within T_NEAR and B_EPS.
T_NEAR = 1e-6
T_FAR = 1e-6
T_EPS = T_FAR  # kept for callers that read it
# Barycentric margin, relative to each triangle: a ray through the edge two occluder triangles share must hit one
# of them whatever float32 rounds (without it a ray down a square occluder's diagonal fell through at some scales).
# A few float32 ulps of the O(1) coordinates: 1e-5 already grew occluders enough to shade the testing points that
# discontinuity meshing puts on the exact shadow boundary (Figure 2(a), M2 + DM: 5.7 % error against 1.5 %).
B_EPS = 1e-6
# The kernels see coordinates divided by a power of two near the link's (or segment set's) length, so every
# threshold in _hits, including the determinant's, is relative to it and the division itself is exact.


def _tri_components(tris):
    """tris f[..., 9] (v0, v1, v2 flattened) -> v0, e1, e2 as tuples of component arrays."""
    v0 = (tris[..., 0], tris[..., 1], tris[..., 2])
    e1 = (tris[..., 3] - tris[..., 0], tris[..., 4] - tris[..., 1], tris[..., 5] - tris[..., 2])
    e2 = (tris[..., 6] - tris[..., 0], tris[..., 7] - tris[..., 1], tris[..., 8] - tris[..., 2])
    return v0, e1, e2


def _hits(o, d, v0, e1, e2, valid):
    """Moller-Trumbore on broadcastable component tuples; segment o + t d, t in (-T_NEAR, 1 - T_FAR)."""
    ox, oy, oz = o
    dx, dy, dz = d
    px = dy * e2[2] - dz * e2[1]
    py = dz * e2[0] - dx * e2[2]
    pz = dx * e2[1] - dy * e2[0]
    det = e1[0] * px + e1[1] * py + e1[2] * pz
    ok = jnp.abs(det) > 1e-20  # coordinates are O(1) here (see _unit): relative to the length scale cubed
    inv = jnp.where(ok, 1.0 / jnp.where(ok, det, 1.0), 0.0)
    tx, ty, tz = ox - v0[0], oy - v0[1], oz - v0[2]
    u = (tx * px + ty * py + tz * pz) * inv
    qx = ty * e1[2] - tz * e1[1]
    qy = tz * e1[0] - tx * e1[2]
    qz = tx * e1[1] - ty * e1[0]
    v = (dx * qx + dy * qy + dz * qz) * inv
    t = (e2[0] * qx + e2[1] * qy + e2[2] * qz) * inv
    inside = (u >= -B_EPS) & (v >= -B_EPS) & (u + v <= 1 + B_EPS)
    return ok & valid & inside & (t > -T_NEAR) & (t < 1 - T_FAR)


@partial(jax.jit, static_argnames=("chunk",))
def _segments_blocked(p0, p1, tris, tri_valid, chunk: int = 256):
    """p0, p1 f[R,3] (R a multiple of chunk), tris f[T,9] -> b[R]."""
    v0, e1, e2 = _tri_components(tris[None, :, :])
    tv = tri_valid[None, :]

    def one(args):
        a, b = args
        o = tuple(a[:, i : i + 1] for i in range(3))
        d = tuple(b[:, i : i + 1] - a[:, i : i + 1] for i in range(3))
        return jnp.any(_hits(o, d, v0, e1, e2, tv), axis=1)

    r = p0.shape[0]
    out = jax.lax.map(one, (p0.reshape(r // chunk, chunk, 3), p1.reshape(r // chunk, chunk, 3)))
    return out.reshape(r)


def _unit(extent: np.ndarray) -> np.ndarray:
    """The power of two nearest above each positive extent (1 where it is 0): an exact divisor."""
    e = np.asarray(extent, np.float64)
    return np.where(e > 0, np.exp2(np.ceil(np.log2(np.where(e > 0, e, 1.0)))), 1.0)


def segments_blocked(p0: np.ndarray, p1: np.ndarray, occluders: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Whether each segment p0[i] -> p1[i] hits an occluder triangle: b[R]. occluders f[T,3,3]."""
    r = len(p0)
    if r == 0 or len(occluders) == 0:
        return np.zeros(r, bool)
    p0 = np.asarray(p0, np.float64)
    p1 = np.asarray(p1, np.float64)
    shift = p0.mean(axis=0)  # float32 rounding relative to the segments, not the origin
    size = _unit(np.max(np.abs(np.concatenate([p0, p1]) - shift)))
    p0 = np.asarray((p0 - shift) / size, np.float32)
    p1 = np.asarray((p1 - shift) / size, np.float32)
    occluders = (np.asarray(occluders, np.float64) - shift) / size
    rp = max(chunk, -(-r // chunk) * chunk)
    tp = bucket(len(occluders))
    a = np.zeros((rp, 3), np.float32)
    b = np.zeros((rp, 3), np.float32)
    a[:r], b[:r] = p0, p1
    tris = np.zeros((tp, 9), np.float32)
    tris[: len(occluders)] = np.asarray(occluders, np.float32).reshape(-1, 9)
    valid = np.arange(tp) < len(occluders)
    return np.asarray(_segments_blocked(a, b, tris, valid, chunk=chunk))[:r]


def emitter_samples(samples: int) -> np.ndarray:
    """Stratified (cell-centre) samples on the unit square: f[n*n, 2] with n*n >= samples."""
    n = max(1, int(np.ceil(np.sqrt(samples))))
    x = (np.arange(n) + 0.5) / n
    s, t = np.meshgrid(x, x, indexing="ij")
    return np.stack([s.ravel(), t.ravel()], axis=1)


def area_fraction(points, emitters, occluders, *, samples: int = 16) -> np.ndarray:
    """Fraction of each emitter parallelogram visible from points[i]: f[N].

    points f[N,3]; emitters f[N,3,3] rows (origin, u, v); occluders f[T,3,3].
    The fraction is over stratified samples of the emitter's area.
    """
    points = np.asarray(points, np.float64)
    emitters = np.asarray(emitters, np.float64)
    st = emitter_samples(samples)
    y = emitters[:, None, 0] + st[None, :, 0, None] * emitters[:, None, 1] + st[None, :, 1, None] * emitters[:, None, 2]
    x = np.broadcast_to(points[:, None, :], y.shape)
    blocked = segments_blocked(x.reshape(-1, 3), y.reshape(-1, 3), occluders).reshape(len(points), len(st))
    return 1.0 - blocked.mean(axis=1)


def point_fraction(points, light, occluders) -> np.ndarray:
    """1 where the segment points[i] -> light is unoccluded, else 0: f[N]."""
    points = np.asarray(points, np.float64)
    light = np.broadcast_to(np.asarray(light, np.float64), points.shape)
    return 1.0 - segments_blocked(points, light, occluders).astype(np.float64)


def _segment_valid(vc, cc, fc):
    """b[c,1,S,C]: candidate C may block the segments to sample S of each link of a chunk: valid (vc b[c,C]),
    and not (behind the receiver's plane, cc b[c,C], while the sample lies in front of it, fc b[c,S])."""
    return vc[:, None, None, :] & ~(cc[:, None, None, :] & fc[:, None, :, None])


@partial(jax.jit, static_argnames=("chunk",))
def _link_fractions(x, y, w_y, nx, ny, tris, tri_valid, behind_r, front_y, chunk: int):
    """x f[L,P,3] receiver points, y f[L,S,3] emitter samples (weights w_y f[L,S]),
    nx, ny f[L,3] receiver / emitter normals (zero: unweighted), tris f[L,C,9] per-link
    candidate occluders (valid b[L,C]; behind_r b[L,C] and front_y b[L,S]: ``_behind_receiver``)
    -> visible fraction f[L,P].

    Each sample is weighted by the point-to-point kernel cos_x cos_y / r^2, so the
    fraction is that of the light as the receiver point sees it (G-weighted), which is
    what multiplies the unoccluded transfer [HA04 3.1]."""

    def one(args):
        xc, yc, wc, nxc, nyc, tc, vc, cc, fc = args  # one chunk of links
        o = tuple(xc[:, :, None, None, i] for i in range(3))  # [c,P,1,1]
        d = tuple(yc[:, None, :, None, i] - xc[:, :, None, None, i] for i in range(3))  # [c,P,S,1]
        v0, e1, e2 = _tri_components(tc[:, None, None, :, :])  # [c,1,1,C]
        hit = jnp.any(_hits(o, d, v0, e1, e2, _segment_valid(vc, cc, fc)), axis=-1)  # [c,P,S]
        dd = tuple(a[..., 0] for a in d)  # [c,P,S]
        r2 = dd[0] ** 2 + dd[1] ** 2 + dd[2] ** 2
        cx = sum(dd[i] * nxc[:, None, None, i] for i in range(3))
        cy = -sum(dd[i] * nyc[:, None, None, i] for i in range(3))
        unweighted = (jnp.sum(nxc * nxc, axis=-1) == 0)[:, None, None]
        g = jnp.where(r2 > 0, jnp.maximum(cx, 0.0) * jnp.maximum(cy, 0.0) / jnp.where(r2 > 0, r2 * r2, 1.0), 0.0)
        wgt = wc[:, None, :] * jnp.where(unweighted, 1.0, g)
        # where the kernel vanishes over the whole emitter the weighting says nothing: plain fraction
        flat = jnp.sum(wgt, axis=-1, keepdims=True) <= 0
        wgt = jnp.where(flat, wc[:, None, :], wgt)
        # seen / (seen + blocked), not seen / sum(wgt): two float32 sums of the same weights round apart by
        # the batch's reduction order, and a point that no sample's ray hits must see exactly 1 (the oracle's
        # unoccluded test, V >= 1), one that every ray hits exactly 0
        seen = jnp.sum(jnp.where(hit, 0.0, wgt), axis=-1)
        blocked = jnp.sum(jnp.where(hit, wgt, 0.0), axis=-1)
        tot = seen + blocked
        frac = seen / jnp.where(tot > 0, tot, 1.0)
        return jnp.where(blocked > 0, jnp.where(seen > 0, frac, 0.0), 1.0)

    L = x.shape[0]
    split = lambda a: a.reshape((L // chunk, chunk) + a.shape[1:])  # noqa: E731
    out = jax.lax.map(one, tuple(split(a) for a in (x, y, w_y, nx, ny, tris, tri_valid, behind_r, front_y)))
    return out.reshape(L, x.shape[1])


def _behind_emitter(x, y, tris, ny) -> np.ndarray:
    """b[L, C]: candidate triangles wholly on or behind the emitter's plane (normal ny, through the samples y)
    of links whose receiver points x all lie in front of it, in link_fractions' float64 coordinates (O(1)).

    Such a triangle meets a segment from the emitter to x only at its emitter end, which T_FAR leaves out; but
    B_EPS grows it past that plane, so a neighbouring face sharing the emitter's edge (a cube's side beside
    the lit face) shaded grazing rays to points just in front of the emitter's plane. The tolerance is far
    below what the float32 kernel resolves."""
    tol = 1e-9
    lit = np.sum(ny * ny, axis=-1) > 0
    if not lit.any():
        return np.zeros(tris.shape[:2], bool)
    p = y[:, :1, :]  # every emitter sample lies in the emitter's plane
    dx = np.einsum("lpc,lc->lp", x - p, ny)
    dt = np.einsum("ltkc,lc->ltk", tris.reshape(tris.shape[:2] + (3, 3)) - p[:, :, None, :], ny)
    front = lit & np.all(dx > tol, axis=1)
    return front[:, None] & np.all(dt <= tol, axis=-1)


def _behind_receiver(x, y, tris, nx) -> tuple[np.ndarray, np.ndarray]:
    """(behind b[L, C], front b[L, S]) in link_fractions' float64 coordinates (O(1)), for links with a receiver
    normal nx f[L,3] (zero: none, nothing marked) whose receiver points x all lie in one plane: the candidate
    triangles wholly on or behind the receiver's plane, less the contact occluders (lying in the plane and
    facing the receiver, ``culling.shaft_candidates``' rule), and the emitter samples strictly in front of it.

    A segment from a point of the receiver's plane to a sample in front of it meets that plane (and all behind
    it) only at its receiver end: such a triangle cannot block it, but T_NEAR and B_EPS let it, and float32
    rounding decides. Measured on the triangle Cornell box: a block face is two coplanar triangles, and rays
    from the floor to receiver points on their shared diagonal hit the other triangle at t = 0 (floor_a's shot:
    1,075 of 16,356 leaf rays from 41 links onto tall_4_b blocked that a float64 segment test sees; -1 % of
    the shot). Segments to samples on or behind the plane keep every candidate (their kernel weight is zero,
    but the unweighted fraction of a point that sees no light, and ``link_hits``, still count them)."""
    tol = 1e-9
    L, C = tris.shape[:2]
    nn = np.sqrt(np.sum(nx * nx, axis=-1))
    has = nn > 0
    if not has.any():
        return np.zeros((L, C), bool), np.zeros(y.shape[:2], bool)
    n = nx / np.where(has, nn, 1.0)[:, None]
    p = x[:, :1, :]
    planar = has & np.all(np.abs(np.einsum("lpc,lc->lp", x - p, n)) <= tol, axis=1)
    t3 = tris.reshape(L, C, 3, 3)
    dt = np.einsum("ltkc,lc->ltk", t3 - p[:, :, None, :], n)
    tn = np.cross(t3[:, :, 1] - t3[:, :, 0], t3[:, :, 2] - t3[:, :, 0])
    contact = np.all(np.abs(dt) <= tol, axis=-1) & (np.einsum("ltc,lc->lt", tn, n) < 0)
    behind = planar[:, None] & np.all(dt <= tol, axis=-1) & ~contact
    front = planar[:, None] & (np.einsum("lsc,lc->ls", y - p, n) > tol)
    return behind, front


def link_fractions(x, y, w_y, tris, tri_valid, nx=None, ny=None) -> np.ndarray:
    """Per-link visible fractions with per-link candidate occluders (padded arrays, see _link_fractions).

    With receiver and emitter normals (nx, ny f[L,3]) the samples are kernel-weighted, and candidates behind
    the receiver's plane do not block segments to samples in front of it (``_behind_receiver``)."""
    L = x.shape[0]
    chunk = _chunk(x, y, tris)
    nx = np.zeros((L, 3)) if nx is None else np.asarray(nx, np.float64)
    ny = np.zeros((L, 3)) if ny is None else ny
    x, y, tris, tri_valid, behind, front = _link_frame(x, y, tris, tri_valid, ny, nx)
    args = (_f32(x), _f32(y), _f32(w_y), _f32(nx), _f32(ny), _f32(tris), tri_valid, behind, front)
    return np.asarray(sharding.call(_link_fractions, *args, chunk=chunk))


def _f32(a):
    return np.asarray(a, np.float32)


def _chunk(x, y, tris) -> int:
    """Links per ``lax.map`` step: a chunk's working set around a few MB, dividing the sharding block."""
    L, P = x.shape[:2]
    S, C = y.shape[1], tris.shape[1]
    chunk = int(max(1, min(64, 2 ** int(np.log2(max(1, 400_000 // max(1, P * S * C)))))))
    B = sharding.block_rows(L)  # rows of one block (whatever the device count): the chunk must divide it
    chunk = min(chunk, B)
    while B % chunk:
        chunk //= 2
    return chunk


def _link_frame(x, y, tris, tri_valid, ny, nx=None):
    """Receiver points, emitter samples and candidates of each link in its own O(1) float64 frame, the
    candidates that can block (``_behind_emitter`` left out), and ``_behind_receiver``'s masks (receiver
    normals nx f[L,3], None: none): (x, y, tris, tri_valid, behind b[L,C], front b[L,S])."""
    L = x.shape[0]
    # coordinates relative to each link's first receiver point: float32 rounding scales with the link, so a
    # contact gap of 1e-6 of a 4 m scene is still resolved
    o = np.asarray(x, np.float64)[:, :1, :]
    x = np.asarray(x, np.float64) - o
    y = np.asarray(y, np.float64) - o
    # and divided by the link's length scale (the farthest receiver point or emitter sample from o)
    size = _unit(np.maximum(np.abs(x).max(axis=(1, 2)), np.abs(y).max(axis=(1, 2))))[:, None, None]
    x, y = x / size, y / size
    tris = np.where(
        np.asarray(tri_valid)[..., None], (np.asarray(tris, np.float64) - np.tile(o, (1, 1, 3))) / size, 0.0
    )
    ny = np.zeros((L, 3)) if ny is None else ny
    behind, front = _behind_receiver(x, y, tris, np.zeros((L, 3)) if nx is None else np.asarray(nx, np.float64))
    return x, y, tris, np.asarray(tri_valid) & ~_behind_emitter(x, y, tris, ny), behind, front


@partial(jax.jit, static_argnames=("chunk",))
def _link_hits(x, y, tris, tri_valid, behind_r, front_y, chunk: int):
    """x f[L,P,3], y f[L,S,3], tris f[L,C,9] per-link candidates (valid b[L,C]; behind_r b[L,C], front_y b[L,S]:
    ``_behind_receiver``) -> b[L,P,S]: segment x_p -> y_s blocked."""

    def one(args):
        xc, yc, tc, vc, cc, fc = args
        o = tuple(xc[:, :, None, None, i] for i in range(3))
        d = tuple(yc[:, None, :, None, i] - xc[:, :, None, None, i] for i in range(3))
        v0, e1, e2 = _tri_components(tc[:, None, None, :, :])
        return jnp.any(_hits(o, d, v0, e1, e2, _segment_valid(vc, cc, fc)), axis=-1)

    L = x.shape[0]
    split = lambda a: a.reshape((L // chunk, chunk) + a.shape[1:])  # noqa: E731
    out = jax.lax.map(one, tuple(split(a) for a in (x, y, tris, tri_valid, behind_r, front_y)))
    return out.reshape((L,) + out.shape[2:])


@partial(jax.jit, static_argnames=("chunk", "block"))
def _link_hits_early(x, y, tris, tri_valid, behind_r, front_y, n_valid, chunk: int, block: int):
    """``_link_hits`` with each link's candidates in blocks of ``block`` (C a multiple of it), its valid ones
    first (n_valid i[L] of them): a chunk of links stops at its first block past every link's valid
    candidates, or once every one of its segments is blocked. The same any-hit answers, in fewer tests."""

    def one(args):
        xc, yc, tc, vc, cc, fc, nc = args
        o = tuple(xc[:, :, None, None, i] for i in range(3))
        d = tuple(yc[:, None, :, None, i] - xc[:, :, None, None, i] for i in range(3))
        last = jnp.max(nc)

        def more(state):
            i, hit = state
            return (i * block < last) & ~jnp.all(hit)

        def step(state):
            i, hit = state
            part = lambda a: jax.lax.dynamic_slice_in_dim(a, i * block, block, axis=1)  # noqa: E731
            v0, e1, e2 = _tri_components(part(tc)[:, None, None, :, :])
            h = jnp.any(_hits(o, d, v0, e1, e2, _segment_valid(part(vc), part(cc), fc)), axis=-1)
            return i + 1, hit | h

        hit0 = jnp.zeros((xc.shape[0], xc.shape[1], yc.shape[1]), bool)
        return jax.lax.while_loop(more, step, (jnp.int32(0), hit0))[1]

    L = x.shape[0]
    split = lambda a: a.reshape((L // chunk, chunk) + a.shape[1:])  # noqa: E731
    out = jax.lax.map(one, tuple(split(a) for a in (x, y, tris, tri_valid, behind_r, front_y, n_valid)))
    return out.reshape((L,) + out.shape[2:])


def link_hits(
    x, y, tris, tri_valid, ny=None, nx=None, tile: int | None = None, planes: bool | None = None
) -> np.ndarray:
    """Whether each segment from a receiver point to an emitter sample is blocked, per link: b[L, P, S].

    x f[L,P,3], y f[L,S,3], tris f[L,C,9] and tri_valid b[L,C] as in ``link_fractions`` (the same per-link
    frames and margins, so a sample's answer is the one ``link_fractions`` weighs); ny f[L,3] the emitter
    normals (None: no candidate is dropped as lying behind the emitter), nx f[L,3] the receiver normals (None:
    none dropped as lying behind the receiver, ``_behind_receiver``).

    With ``tile`` (default ``TILE_SAMPLES``; 0: off) samples, each link's samples are cut into tiles of that
    many, neighbours along a Morton curve, and each tile's segments are tested against only the link's
    candidates whose boxes meet the tile's box (``_tile_hits``) and, with ``planes`` (default ``TILE_PLANES``),
    that no side plane of the tile's shaft separates from its segments (``_tile_planes``): the same answers,
    fewer tests."""
    tile = TILE_SAMPLES if tile is None else int(tile)
    planes = TILE_PLANES if planes is None else bool(planes)
    if tile < 0:
        raise ValueError(f"link_hits: tile must be >= 0, got {tile}")
    chunk = _chunk(x, y, tris)
    x, y, tris, tri_valid, behind, front = _link_frame(x, y, tris, tri_valid, ny, nx)
    if link_tiled(y.shape[1], tris.shape[1], tile):
        return _tile_hits(x, y, tris, tri_valid, behind, front, tile, planes)
    args = (_f32(x), _f32(y), _f32(tris), tri_valid, behind, front)
    return np.asarray(sharding.call(_link_hits, *args, chunk=chunk))


TILE_SAMPLES = 16  # link_hits' tiles of emitter samples, each culled against its own box (0: whole links)
TILE_PLANES = True  # and against the four side planes of each tile's shaft (False: boxes only)
TILE_MIN_CANDIDATES = 8  # links with at most this many candidate slots are tested whole
TILE_BOX_PAD = 1e-4  # tile and triangle boxes grown by this (in the links' O(1) frames, and relative to the
# triangle's extent): far beyond T_NEAR, B_EPS and float32 rounding, so no candidate that can hit is culled
TILE_BLOCK = 32  # candidates per step of the tiled kernel's early-out loop
TILE_CHUNK = 4  # (link, tile) rows per step of its lax.map: the loop stops when all of a chunk's segments are blocked
_TILE_ENTRIES = 4_000_000  # (link, tile, candidate) box tests per numpy pass


def link_tiled(S: int, C: int, tile: int | None = None) -> bool:
    """Whether ``link_hits`` tests links of S samples and C candidate slots in tiles (``tile``, default
    ``TILE_SAMPLES``): its kernel shapes then do not depend on S, so callers need not pad S."""
    tile = TILE_SAMPLES if tile is None else int(tile)
    return bool(tile) and S > tile and C > TILE_MIN_CANDIDATES


def _morton(p: np.ndarray) -> np.ndarray:
    """Morton (Z-order) keys u64[..., N] of the points p f[..., N, 3], 16 bits per axis of each set's box."""
    lo, hi = p.min(axis=-2, keepdims=True), p.max(axis=-2, keepdims=True)
    q = ((p - lo) / np.where(hi > lo, hi - lo, 1.0) * 65535.0).astype(np.uint64)

    def spread(v):  # the 16 bits of v to every third bit
        v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
        v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
        v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
        v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
        return (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)

    return spread(q[..., 0]) | (spread(q[..., 1]) << np.uint64(1)) | (spread(q[..., 2]) << np.uint64(2))


def _tile_planes(x: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Four side planes of each tile's shaft, in each link's own frame: (axes f[L, 3, 3], slopes f[L, T, 4],
    offsets f[L, T, 4]). Axes a (from the receiver points' centroid to the samples'), b, c orthonormal; plane
    (k, sgn) of tile t is sgn u_k - slope s <= offset, u_k the coordinate along b (k 0) or c (k 1), s along a,
    with sgn +1, -1 in that order: planes 0..3 are +b, -b, +c, -c. Each offset is the largest value of the
    plane's left side over every receiver point x f[L, P, 3] and every sample of the tile ys f[L, T, tile, 3],
    so the half-space holds their convex hull, hence every segment of the tile, whatever the slope; the slope,
    from the receiver points' extreme to the tile's over their centroids' distance along a, makes the planes a
    pyramid from a small receiver to a tile of a large emitter (where the tile's axis-aligned box keeps most of
    the room)."""
    a = ys.mean(axis=(1, 2)) - x.mean(axis=1)  # f[L, 3]
    na = np.sqrt(np.sum(a * a, axis=-1, keepdims=True))
    a = np.where(na > 1e-9, a / np.where(na > 1e-9, na, 1.0), np.array([0.0, 0.0, 1.0]))
    h = np.where(np.abs(a[:, :1]) < 0.6, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    b = np.cross(a, h)
    b /= np.sqrt(np.sum(b * b, axis=-1, keepdims=True))
    axes = np.stack([a, b, np.cross(a, b)], axis=1)  # f[L, 3, 3]: rows a, b, c
    px = np.einsum("lpd,lkd->lpk", x, axes)  # f[L, P, 3]
    py = np.einsum("ltjd,lkd->ltjk", ys, axes)  # f[L, T, tile, 3]
    ds = py[..., 0].mean(axis=2) - px[:, None, :, 0].mean(axis=2)  # f[L, T]
    slopes, offsets = [], []
    for k in (1, 2):
        for sgn in (1.0, -1.0):
            ux, uy = sgn * px[..., k], sgn * py[..., k]
            beta = np.where(ds > 1e-9, (uy.max(axis=2) - ux.max(axis=1)[:, None]) / np.where(ds > 1e-9, ds, 1.0), 0.0)
            off = np.maximum(
                (ux[:, None, :] - beta[..., None] * px[:, None, :, 0]).max(axis=2),
                (uy - beta[..., None] * py[..., 0]).max(axis=2),
            )
            slopes.append(beta)
            offsets.append(off)
    return axes, np.stack(slopes, axis=-1), np.stack(offsets, axis=-1)


def _tile_keep(x, ys, t3, valid, ext, planes: bool = True) -> np.ndarray:
    """b[L, T, C]: the candidates t3 f[L, C, 3, 3] (valid b[L, C], extents ext f[L, C]) that may hit a segment of
    tile t: their boxes, grown by ``TILE_BOX_PAD`` (1 + ext), meet the tile's box (all receiver points x f[L, P, 3]
    and its samples ys f[L, T, tile, 3]) grown by ``TILE_BOX_PAD``, and, with ``planes``, no side plane of
    the tile's shaft (``_tile_planes``) has the candidate's box in the link's (a, b, c) frame farther than the
    same pads beyond it. Either way a culled triangle is farther from every segment of the tile than any hit the
    kernel's margins (T_NEAR, B_EPS, float32 rounding: ~1e-6 of these O(1) frames) allow."""
    L, T, C = ys.shape[0], ys.shape[1], t3.shape[1]
    lo = np.minimum(x.min(axis=1)[:, None], ys.min(axis=2)) - TILE_BOX_PAD  # f[L, T, 3]
    hi = np.maximum(x.max(axis=1)[:, None], ys.max(axis=2)) + TILE_BOX_PAD
    pad = TILE_BOX_PAD * (1.0 + ext)
    tlo, thi = t3.min(axis=2) - pad[..., None], t3.max(axis=2) + pad[..., None]
    if planes:
        axes, beta, off = _tile_planes(x, ys)
        q = np.einsum("lcvd,lkd->lcvk", t3, axes)  # f[L, C, 3, 3]: vertices in the (a, b, c) frame
        qlo, qhi = q.min(axis=2), q.max(axis=2)  # f[L, C, 3]
        # a plane's unit normal is (sgn e_k - slope a) / sqrt(1 + slope^2): the pads in the plane's units
        grow = np.sqrt(1.0 + beta * beta)  # f[L, T, 4]
        off = off + TILE_BOX_PAD * grow  # the tile's pad
    keep = np.zeros((L, T, C), bool)
    step = max(1, _TILE_ENTRIES // max(1, T * C))
    for a in range(0, L, step):  # bounded temporaries: chunks of links, one test at a time
        s = slice(a, a + step)
        m = np.repeat(valid[s, None, :], T, axis=1)
        for k in range(3):
            m &= (thi[s, None, :, k] >= lo[s, :, None, k]) & (tlo[s, None, :, k] <= hi[s, :, None, k])
        if planes:  # the least of sgn u - slope s over the candidate's box, past the offset: culled
            for n, (k, sgn) in enumerate(((1, 1.0), (1, -1.0), (2, 1.0), (2, -1.0))):
                u = qlo[s, None, :, k] if sgn > 0 else -qhi[s, None, :, k]  # f[l, 1, C]
                bt = beta[s, :, n, None]  # f[l, T, 1]
                least = u - np.maximum(bt * qlo[s, None, :, 0], bt * qhi[s, None, :, 0])
                m &= least - pad[s, None, :] * grow[s, :, n, None] <= off[s, :, n, None]
        keep[s] = m
    return keep


def _tile_hits(x, y, tris, tri_valid, behind, front, tile: int, planes: bool = True) -> np.ndarray:
    """``link_hits`` on frames already made (``_link_frame``'s outputs, float64), tile by tile: each link's
    samples in Morton order cut into tiles of ``tile`` (the last one filled with copies of its first sample),
    each tile's segments (all P receiver points to its samples) against the link's valid candidates whose boxes,
    grown by ``TILE_BOX_PAD``, meet the box of those segments grown the same. A segment lies inside its tile's
    box, so a culled triangle is farther from it than any hit the kernel's margins allow: the same answers as
    the whole link's test. With ``planes`` the kept candidates are those that no side plane of the tile's shaft
    (``_tile_planes``) separates from its segments by more than the same pad: the same argument, the same
    answers, fewer tests. (link, tile) rows grouped by their candidate count's bucket, one kernel call each;
    each row's candidates largest first (the likeliest to block all its segments, ``_link_hits_early``)."""
    L, P, S, C = x.shape[0], x.shape[1], y.shape[1], tris.shape[1]
    T = -(-S // tile)
    order = np.argsort(_morton(y), axis=1, kind="stable")
    order = np.concatenate([order, np.repeat(order[:, :1], T * tile - S, axis=1)], axis=1)  # i[L, T*tile]
    ys = np.take_along_axis(y, order[..., None], axis=1).reshape(L, T, tile, 3)
    fs = np.take_along_axis(front, order, axis=1).reshape(L, T, tile)
    t3 = tris.reshape(L, C, 3, 3)
    ext = (t3.max(axis=2) - t3.min(axis=2)).max(axis=-1)  # f[L, C]
    big = np.argsort(np.where(tri_valid, -ext, np.inf), axis=1, kind="stable")  # each link's candidates, largest first
    t32 = _f32(np.take_along_axis(tris, big[..., None], axis=1))
    valid, behind = np.take_along_axis(tri_valid, big, axis=1), np.take_along_axis(behind, big, axis=1)
    t3, ext = np.take_along_axis(t3, big[..., None, None], axis=1), np.take_along_axis(ext, big, axis=1)
    keep = _tile_keep(x, ys, t3, valid, ext, planes)
    n = keep.sum(axis=-1)  # i[L, T]
    hits = np.zeros((L, T, P, tile), bool)
    li, ti = np.nonzero(n > 0)  # tiles with no candidate left: nothing blocks their segments
    width = buckets(n[li, ti], 8)
    for W in np.unique(width).tolist():
        g = np.nonzero(width == W)[0]
        gl, gt = li[g], ti[g]
        R = bucket(len(g), 8)
        r, c = np.nonzero(keep[gl, gt])  # each row's kept candidates, in the link's largest-first order
        pos = np.cumsum(keep[gl, gt], axis=1)[r, c] - 1
        idx = np.zeros((len(g), W), np.int64)  # slots past a row's count: masked by tv
        idx[r, pos] = c
        tv = np.zeros((R, W), bool)
        tv[: len(g)] = np.arange(W)[None, :] < n[gl, gt][:, None]
        xx = np.zeros((R, P, 3), np.float32)
        xx[: len(g)] = x[gl]
        yy = np.zeros((R, tile, 3), np.float32)
        yy[: len(g)] = ys[gl, gt]
        tt = np.zeros((R, W, 9), np.float32)
        tt[: len(g)] = t32[gl[:, None], idx]
        bb = np.zeros((R, W), bool)
        bb[: len(g)] = behind[gl[:, None], idx]
        ff = np.zeros((R, tile), bool)
        ff[: len(g)] = fs[gl, gt]
        nv = np.zeros(R, np.int32)
        nv[: len(g)] = n[gl, gt]
        chunk = min(_chunk(xx, yy, tt), TILE_CHUNK)
        args = (xx, yy, tt, tv, bb, ff, nv)
        got = sharding.call(_link_hits_early, *args, chunk=chunk, block=min(W, TILE_BLOCK))
        hits[gl, gt] = np.asarray(got)[: len(g)]
    inv = np.empty((L, S), np.int64)  # each sample's place in the Morton order
    np.put_along_axis(inv, order[:, :S], np.broadcast_to(np.arange(S), (L, S)), axis=1)
    flat = hits.transpose(0, 2, 1, 3).reshape(L, P, T * tile)
    return np.take_along_axis(flat, inv[:, None, :], axis=2)
