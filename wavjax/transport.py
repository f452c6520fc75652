"""Frozen transport: the solved hierarchy and its links as a differentiable linear system.

With the hierarchy and the link set fixed, radiosity is linear in the emission
E and the point-light intensities I (gather form, on the leaves' coefficients):

    B = E + rho T B + rho S I

T pulls the emitters' coefficients up from the leaves, carries them through
the link blocks K to the receiver nodes and pushes them down to the leaves
[CAH00]; S does the same for the point lights. ``freeze`` builds (T, S) once
from a solve run with ``SolverConfig(record_links=True)``; ``FrozenTransport``
solves the system for any (E, I, rho) as a pure JAX function (jit, grad, jvp,
vmap work), with the derivative through ``jax.lax.custom_linear_solve``: a
tangent or adjoint is one more fixed-point solve (the adjoint with the
transposed operator), never a trip back through the iterations, so gradient
memory does not grow with the iteration count.

Which links: every shot's, each on its share of the emitter. A shooting solve
lets a surface shoot several times, each shot with its own refinement of the
links (the oracle follows the function being shot: links from a dark region
are coarse). Its result is ``B = E + sum_k rho T^(k) U^(k)`` over the shots k,
with U^(k) the unshot function shot at shot k. Keeping one shot's links per
emitter carries the later, differently shaped light (light the cube reflects
back onto the floor near its base) through links refined for the first one, a
first-order error; so does any weighting that ignores the shape. Measured on
``cube_rgb`` (point lights, M3, eps 1e-2, float64), largest leaf-coefficient
error of a cube face relative to its largest: one scalar power weight per
shot 0.6 %, a power weight per leaf and channel 1 %, per coefficient
|U_k| / sum |U| 0.16 %, the split below 1e-7. The emitter's function is split
among its shots, per leaf and channel, by matrices that sum to the identity:

    T B = sum_k T^(k) pull(W_k B),   W_k = wbar_k I + (U_k - wbar_k B_s) B_s^T / |B_s|^2

with U_k the coefficients of the leaf in shot k (replayed from the recorded
links: ``replay``), B_s = sum_k U_k what the leaf shot in all, and wbar_k =
max(U_k[0], 0) / sum_j max(U_j[0], 0) its share of the mean. Then sum_k W_k = I
(nothing is counted twice), W_k B_s = U_k (at the scene's own values the gather
system's fixed point is the shooting result, up to the energy left unshot),
and |W_k| stays bounded because the means of received light do not cancel.
For other (E, I, rho) each term is a complete link set of the pair, so the
operator is as accurate as the solve's links. Each shot pulls its own copy of
the emitter's tree: a matvec costs O(links + sum over shots of the shooter's
tree size). Energy still unshot when the solve stopped (``shoot_tol``) is
carried by the frozen solve; solve with a small ``shoot_tol`` to compare.

The blocks are recomputed once, with ``kernels.transport_blocks`` (area links)
and ``point_vectors`` (point lights), from the visible fractions V_q that the
solve recorded at each receiver's quadrature nodes: freezing makes no
visibility query. Links that delivered their exact power (``exact_power``) lose
their constant row, which their recorded power links (one per source leaf,
constant row only) carry instead, as the solve delivered it. Link arrays are padded to bucket sizes; padded lanes carry
zero blocks, index 0 and ``valid = False`` and contribute exactly zero, also
to gradients.

Memory (``FrozenTransport.nbytes``, itemised by ``memory()``): the blocks
(La * n2^2 floats for area links, Lp * n2 for point links), two int32 per link,
the copies of the emitter trees (2 int32 per node; per leaf 3 int32 and
3 (1 + n2) floats of W_k), the tree (5 int32 per node), per-leaf B_s / |B_s|^2
and power weights, and the table of two-scale matrices.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import exact_power, sharding
from .basis import legendre_2d
from .checks import reject_tracer
from .kernels import bucket, point_constant, transport_blocks
from .padding import fine_bucket
from .quadrature import gauss_square
from .supports import SupportEdges

__all__ = ["freeze", "FrozenTransport", "BlockCache", "Probe", "point_vectors", "restarted_gmres", "GMRES_STOPS",
           "MIN_GAIN", "GAIN_BAND", "INNER_TOL", "link_bucket", "LINK_STEPS", "LINK_QUANTUM"]  # fmt: skip

_CHUNK = 4096  # links per block computation (bounds the kernel's temporaries)
# Area-link rows (K, rec, emi) are padded to ``padding.fine_bucket``: LINK_STEPS shapes per octave, each a multiple
# of the matvec's link block on every device. The matvec's cost follows the padded rows; with powers of two
# (LINK_STEPS = 0) an office pass of 350,526 rows paid for 524,288 (quarter steps: 393,216; benchmarks/README.md).
LINK_STEPS = 4
LINK_QUANTUM = sharding.MATVEC_BLOCK  # smallest step, per device (so ``sharding.per_link`` needs no padding)


def link_bucket(n: int) -> int:
    """Padded rows of a frozen operator of n area links (block links and power rows, each padded apart)."""
    return fine_bucket(n, LINK_STEPS, LINK_QUANTUM * sharding.local_devices())


class Probe(NamedTuple):
    """Points located on the host: ``leaf`` i[P] (position in ``FrozenTransport.leaves``) and
    ``basis`` f[P, n2] = L_a(s, t) / sqrt(A_leaf), so that B(x_p) = sum_a basis[p, a] X[leaf[p], a]."""

    leaf: jax.Array
    basis: jax.Array


@partial(jax.jit, static_argnames=("k", "q"))
def point_vectors(rec, light, V_q, valid, *, k: int, q: int):
    """Rho-free point-light vectors: v[l, a] = int_r phi_a(x) V(x) cos(theta_x) / |x - p|^2 dx: f[L, n2].

    rec: f[L, 3, 3] receiver patches (origin, u, v); light: f[L, 3] positions; V_q: f[L, Q]
    visibility at the receiver's quadrature nodes; valid: b[L]. Same quadrature and guards as
    ``kernels.point_link_kernel``, so that ``rho * v * I`` is its delivered ``dR``.
    """
    st_q, w_q = gauss_square(q)
    L_q = jnp.asarray(legendre_2d(k, st_q[:, 0], st_q[:, 1]), rec.dtype)
    w_q = jnp.asarray(w_q, rec.dtype)
    st = jnp.asarray(st_q, rec.dtype)
    o, u, v = rec[:, 0], rec[:, 1], rec[:, 2]
    n = jnp.cross(u, v)
    A = jnp.linalg.norm(n, axis=-1)
    A_safe = jnp.where(A > 0, A, 1.0)
    nrm = n / A_safe[:, None]
    x = o[:, None, :] + st[None, :, 0, None] * u[:, None, :] + st[None, :, 1, None] * v[:, None, :]
    d = light[:, None, :] - x
    r2 = jnp.sum(d * d, axis=-1)
    floor2 = 1e-12 * jnp.maximum(A, 1e-30)
    ok = r2 > floor2[:, None]
    r2s = jnp.where(ok, r2, 1.0)  # double where: no inf/NaN (nor NaN gradient) at a contact point
    cos = jnp.maximum(jnp.einsum("lpc,lc->lp", d, nrm), 0.0)
    g = jnp.where(ok, cos / (r2s * jnp.sqrt(r2s)), 0.0)
    wr = w_q[None] * jnp.sqrt(A)[:, None] * V_q * valid.astype(rec.dtype)[:, None]  # w_i A_r / sqrt(A_r) V_i
    vec = jnp.einsum("ia,li,li->la", L_q, wr, g)
    # the constant term exactly, as the shooting kernel delivers it (kernels.point_constant)
    one = jnp.ones((rec.shape[0], 1), rec.dtype)
    c0 = point_constant(o, u, v, nrm, A, light, one, one, g[..., None], V_q, valid.astype(rec.dtype), w_q)
    return vec.at[:, 0].set(c0[:, 0])


def _richardson(matvec, b, tol: float, max_iter: int, x0=None):
    """Solve M x = b by x <- x + (b - M x), for M = I - A with A's spectral radius below one (rho < 1).

    Stops when the update is below tol times the largest transported part |x - b| (not |x|: bright
    emitters would end the solve before their reflected light converged), plus a rounding floor of
    8 ulp of each |x_i| so that float32 cannot stall; or after max_iter steps (never raises in jit).
    """
    tol = jnp.asarray(tol, b.dtype)
    ulp8 = jnp.asarray(8 * jnp.finfo(b.dtype).eps, b.dtype)

    def cond(c):
        x, r, it = c
        bound = tol * jnp.max(jnp.abs(x - b)) + ulp8 * jnp.abs(x)  # rounding floor per coefficient
        return jnp.any(jnp.abs(r) > bound) & (it < max_iter)

    def body(c):
        x, r, it = c
        x = x + r
        return x, b - matvec(x), it + 1

    x0 = b if x0 is None else x0
    x, _, _ = jax.lax.while_loop(cond, body, (x0, b - matvec(x0), 0))
    return x


# Krylov solvers of the frozen system (stored-link Galerkin solves, stiff scenes: rho near 1), by name
_KRYLOV = {"gmres": jax.scipy.sparse.linalg.gmres, "bicgstab": jax.scipy.sparse.linalg.bicgstab}
LINEAR_SOLVERS = ("jacobi", "gmres", "bicgstab")
_RESTART = 30  # GMRES restart length


# Why a restarted GMRES stopped (``restarted_gmres``' third result; galerkin's stats name them)
GMRES_STOPS = ("tolerance", "max_restarts", "no_gain", "slow_gain")
MIN_GAIN = 0.1  # a restart near the tolerance that lowers the true residual by less than this fraction ends the solve
GAIN_BAND = 10.0  # ... where its residual is within this factor of the tolerance
# a restart's Arnoldi loop runs until its own estimate of the residual is this fraction of the tolerance (or for
# ``restart`` steps); 1: at the tolerance, as jax's gmres (a tighter target changed nothing on a slow office pass:
# its cycles never reach the tolerance, benchmarks/README.md)
INNER_TOL = 1.0


def _arnoldi_cycle(matvec, r, beta, target, m: int):
    """One GMRES(m) cycle from the residual r (|r| = beta) of the current iterate: Arnoldi with classical
    Gram-Schmidt twice (CGS2) and Givens rotations, until the cycle's residual estimate |g_{k+1}| is at most
    ``target`` or after m steps. Returns (the correction dx, the Arnoldi steps k: matvecs)."""
    dt = r.dtype
    V = jnp.zeros((m + 1, r.size), dt).at[0].set(r / jnp.where(beta > 0, beta, 1))
    R = jnp.zeros((m + 1, m), dt)
    cs, sn = jnp.zeros(m, dt), jnp.zeros(m, dt)
    g = jnp.zeros(m + 1, dt).at[0].set(beta)
    rows = jnp.arange(m + 1)

    def cond(c):
        k, err = c[0], c[1]
        return (k < m) & (err > target)

    def body(c):
        k, _, V, R, g, cs, sn = c
        w = matvec(V[k])
        known = (rows <= k).astype(dt)  # the basis so far (the rows above k are still zero)
        h = (V @ w) * known
        w = w - h @ V
        h2 = (V @ w) * known  # the second pass restores orthogonality that float32 loses in the first
        w = w - h2 @ V
        hn = jnp.linalg.norm(w)
        V = V.at[k + 1].set(w / jnp.where(hn > 0, hn, 1))
        col = (h + h2).at[k + 1].set(hn)

        def rotate(i, col):  # the earlier rotations on the new column
            a, b = col[i], col[i + 1]
            return col.at[i].set(cs[i] * a + sn[i] * b).at[i + 1].set(cs[i] * b - sn[i] * a)

        col = jax.lax.fori_loop(0, k, rotate, col)
        a, b = col[k], col[k + 1]
        d = jnp.hypot(a, b)
        c_, s_ = jnp.where(d > 0, a / jnp.where(d > 0, d, 1), 1), jnp.where(d > 0, b / jnp.where(d > 0, d, 1), 0)
        col = col.at[k].set(d).at[k + 1].set(0)
        g = g.at[k + 1].set(-s_ * g[k]).at[k].set(c_ * g[k])
        return k + 1, jnp.abs(g[k + 1]), V, R.at[:, k].set(col), g, cs.at[k].set(c_), sn.at[k].set(s_)

    k, _, V, R, g, _, _ = jax.lax.while_loop(cond, body, (jnp.asarray(0), beta, V, R, g, cs, sn))
    used = jnp.arange(m) < k
    Rk = jnp.where(used[:, None] & used[None, :], R[:m], 0) + jnp.diag(jnp.where(used, 0, 1).astype(dt))
    y = jax.scipy.linalg.solve_triangular(Rk, jnp.where(used, g[:m], 0), lower=False)
    return y @ V[:m], k


def restarted_gmres(
    matvec, b, x0, tol: float, max_restarts: int, restart: int = _RESTART, min_gain: float = MIN_GAIN,
    band: float = GAIN_BAND, inner: float = INNER_TOL,
):  # fmt: skip
    """M x = b by GMRES(restart) from x0: stops when the true residual r = |b - M x|_2 <= tol |b|_2
    ("tolerance"), after ``max_restarts``, when a restart does not lower r below the best one so far
    ("no_gain"), or when a restart ends within ``band`` x the tolerance having lowered r by less than the
    fraction ``min_gain`` ("slow_gain"); returns (the best iterate, restarts run, index of the reason in
    ``GMRES_STOPS``, Arnoldi steps run in all: each one matvec, plus one a restart for its true residual).

    Each restart's Arnoldi loop runs until its own residual estimate is ``inner`` x the tolerance (or for
    ``restart`` steps); the true residual, recomputed once per restart, decides, and its vector is the next
    restart's start: a restart costs its Arnoldi steps plus one matvec (jax's gmres called one restart at a
    time cost two more: its own start residual and end residual, then ours). Every restart lowers the
    residual in exact arithmetic, so one that does not is rounding ("no_gain"); far above the tolerance (r >
    band x tol) a slow restart is not taken as the floor and the solve goes on (stiff systems, rho near 1).
    """
    if not (0.0 <= min_gain < 1.0):
        raise ValueError(f"restarted_gmres: min_gain must be in [0, 1), got {min_gain}")
    if not band >= 1.0:
        raise ValueError(f"restarted_gmres: band must be >= 1, got {band}")
    if not (0.0 < inner <= 1.0):
        raise ValueError(f"restarted_gmres: inner must be in (0, 1], got {inner}")
    shape = b.shape
    flat = lambda v: matvec(v.reshape(shape)).reshape(-1)  # noqa: E731
    bf = b.reshape(-1)
    atol = tol * jnp.linalg.norm(bf)

    def cond(c):
        _, _, r, it, stop, _ = c
        return (r > atol) & (it < max_restarts) & (stop == 0)

    def body(c):
        x, res, r, it, _, steps = c
        dx, k = _arnoldi_cycle(flat, res, r, inner * atol, restart)
        x1 = x + dx
        res1 = bf - flat(x1)
        r1 = jnp.linalg.norm(res1)
        better = r1 < r  # NaN: not better, the loop stops and the caller sees the NaN residual
        slow = better & (r1 > (1.0 - min_gain) * r) & (r1 > atol) & (r1 <= band * atol)
        stop = jnp.where(better, jnp.where(slow, 3, 0), 2)
        keep = lambda new, old: jnp.where(better, new, old)  # noqa: E731
        return keep(x1, x), keep(res1, res), keep(r1, r), it + 1, stop, steps + k

    x0f = x0.reshape(-1)
    res0 = bf - flat(x0f)
    init = (x0f, res0, jnp.linalg.norm(res0), jnp.asarray(0), jnp.asarray(0), jnp.asarray(0))
    x, _, r, it, stop, steps = jax.lax.while_loop(cond, body, init)
    stop = jnp.where(stop != 0, stop, jnp.where(r <= atol, 0, 1))
    return x.reshape(shape), it, stop, steps


def _linear_solve(matvec, b, linear: str, tol: float, max_iter: int, x0=None):
    """M x = b by Jacobi (Richardson) sweeps or a Krylov method (tol: relative residual for Krylov), from
    x0 (default b): (x, restarts of GMRES / 0, GMRES's stop: index in ``GMRES_STOPS`` / -1, GMRES's Arnoldi
    steps / 0)."""
    x0 = b if x0 is None else x0
    none = jnp.asarray(0), jnp.asarray(-1), jnp.asarray(0)
    if linear == "jacobi":
        return _richardson(matvec, b, tol, max_iter, x0), *none
    if linear == "gmres":
        return restarted_gmres(matvec, b, x0, tol, max(1, max_iter // _RESTART))
    return _KRYLOV[linear](matvec, b, x0=x0, tol=tol, atol=0.0, maxiter=max_iter)[0], *none


def _bfs_order(h) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Node ids in breadth-first order (all trees, level by level), their levels, each level's [start, end)."""
    levels = h.descendants_by_level(h.roots)
    order = np.concatenate(levels)
    depth = np.concatenate([np.full(len(lv), d) for d, lv in enumerate(levels)])
    bounds, start = [], 0
    for lv in levels:
        bounds.append((start, start + len(lv)))
        start += len(lv)
    return order, depth, bounds


# A tree pass runs as a loop over fixed-size chunks of nodes (no level is a static shape): the tree's shape is
# data, so trees of the same padded size (galerkin passes, later solves) share one compiled operator.
_TREE_CHUNKS = 64  # about this many chunks per padded tree: the loop's trip count stays bounded
_MIN_CHUNK = 16


def _chunk_rows(n: int) -> int:
    """Nodes per chunk of a padded tree of n rows (a power of two that divides n)."""
    return max(_MIN_CHUNK, n // _TREE_CHUNKS)


def _padded_slots(levels, n_rows: int):
    """Level slots padded to whole chunks in a tree of a bucket size with at least bucket(n_rows) - n_rows
    dummy nodes (one per padded leaf row): (slot sizes, slot starts, padded position of each breadth-first
    node, padded size, chunk size). A chunk never holds two levels, so a chunk's parents are all done."""
    counts = np.array([e - s for s, e in levels], np.int64)
    spare = bucket(n_rows) - n_rows
    n = bucket(max(1, int(counts.sum()) + spare), _MIN_CHUNK)
    while True:
        C = _chunk_rows(n)
        slots = -(-counts // C) * C
        if int(slots.sum()) + spare <= n:
            break
        n *= 2
    slots = [int(x) for x in slots]
    if int(sum(slots)) < n:
        slots.append(n - int(sum(slots)))  # dummy nodes only
    starts = np.concatenate([[0], np.cumsum(slots)]).astype(np.int64)
    lvl = np.repeat(np.arange(len(counts)), counts)
    first = np.array([s for s, _ in levels], np.int64)
    pos = starts[lvl] + np.arange(int(counts.sum())) - (first[lvl] if len(first) else 0)
    return slots, starts, pos, n, C


def _dummy_parents(parent: np.ndarray, real: np.ndarray) -> np.ndarray:
    """Parents with each dummy node's set to the last real one before it: scatters over a chunk stay sorted."""
    is_real = np.zeros(len(parent), bool)
    is_real[real] = True
    return np.where(is_real, parent, np.maximum.accumulate(np.where(is_real, parent, 0)))


def _up_order(starts, C: int) -> np.ndarray:
    """First node of each chunk in pull-up order: deepest level first, a level's chunks in ascending order
    (each parent then sums its children in the order one scatter over the level would)."""
    out = [np.arange(a, b, C) for a, b in zip(starts[:-1], starts[1:], strict=True)]
    return np.concatenate(out[::-1]).astype(np.int32)


def _align_shots(solution) -> list[tuple[tuple[str, int], int | None]]:
    """Every shot of the solve as ((shooter kind, shooter index), index into solution.links or None if it
    kept no link).

    ``history`` lists every shot, ``links`` only those that accepted links: match them in order.
    """
    scene = solution.scene
    who = {s.name: ("surface", i) for i, s in enumerate(scene.surfaces)}
    who.update({p.name: ("light", j) for j, p in enumerate(scene.point_lights)})
    links = solution.links
    if getattr(solution.config, "method", "shooting") == "galerkin":  # one stored link set per emitter
        return [((sl.shooter_kind, sl.shooter), i) for i, sl in enumerate(links)]
    out, li = [], 0
    for h in solution.history:
        s = who[h["shooter"]]
        if li < len(links) and (links[li].shooter_kind, links[li].shooter) == s:
            out.append((s, li))
            li += 1
        else:
            out.append((s, None))
    if li != len(links):  # no history (e.g. a hand-made Solution): take the recorded shots alone
        out = [((sl.shooter_kind, sl.shooter), i) for i, sl in enumerate(links)]
    return out


def _pad_rows(a: np.ndarray, n: int, dtype=None) -> np.ndarray:
    out = np.zeros((n,) + a.shape[1:], dtype or a.dtype)
    out[: len(a)] = a
    return out


class Operator:
    """The frozen operator on arrays: traced inside jit (arrays passed as arguments, not baked in as
    constants, so compilation is fast and the persistent cache hits), concrete on the host.

    A x = push(rho * sum_k T^(k) pull_k(W_k x)) and its transpose are written out so that every
    scatter-add runs over sorted indices (XLA's CPU scatter is several times slower unsorted).
    """

    def __init__(self, static: tuple, arrays: dict):
        self.chunk, self.xchunk, self.N, self.NX, self.NL, self.n2, self.has_area, self.has_point = static[:8]
        self.devices = static[8] if len(static) > 8 else 1  # the link products split over this many devices
        for name, a in arrays.items():
            setattr(self, name, a)

    @staticmethod
    def _mm(M, x, transpose=False):
        return jnp.matmul(jnp.swapaxes(M, 1, 2) if transpose else M, x)

    def _up(self, Bn, C, order, parent, idx, transpose=False):
        """Pull up chunk by chunk (deepest level first, ``order``): Bn[parent] += M[idx] Bn, the adjoint of
        ``_down``. Roots and dummy nodes carry the zero matrix."""

        def chunk(i, Bn):
            s = order[i]
            x = jax.lax.dynamic_slice_in_dim(Bn, s, C)
            m = self.mats[jax.lax.dynamic_slice_in_dim(idx, s, C)]
            p = jax.lax.dynamic_slice_in_dim(parent, s, C)
            return Bn.at[p].add(self._mm(m, x, transpose), indices_are_sorted=True)

        return jax.lax.fori_loop(0, Bn.shape[0] // C, chunk, Bn)  # static trip count: a scan (reverse-mode ok)

    def _down(self, R, C, parent, idx, transpose=False):
        """Push down chunk by chunk (roots first): R += M[idx] R[parent]."""

        def chunk(i, R):
            s = i * C
            m = self.mats[jax.lax.dynamic_slice_in_dim(idx, s, C)]
            p = jax.lax.dynamic_slice_in_dim(parent, s, C)
            y = jax.lax.dynamic_slice_in_dim(R, s, C) + self._mm(m, R[p], transpose)
            return jax.lax.dynamic_update_slice_in_dim(R, y, s, 0)

        return jax.lax.fori_loop(0, R.shape[0] // C, chunk, R)

    def _leaves_to_nodes(self, X):
        """f[NL,n2,3] -> f[N,n2,3], zero at inner nodes."""
        Z = jnp.zeros((self.N, self.n2, 3), X.dtype)
        return Z.at[self.leaf_pos].add(X, indices_are_sorted=True, unique_indices=True)

    def _pull(self, X):
        """Leaf coefficients f[NL,n2,3] -> every node's projection f[N,n2,3]."""
        return self._up(self._leaves_to_nodes(X), self.chunk, self.up_order, self.parent, self.pull_idx)

    def _push(self, R):
        """Received coefficients at any node f[N,n2,3] -> the leaves' sum over their ancestors f[NL,n2,3]."""
        return self._down(R, self.chunk, self.parent, self.push_idx)[self.leaf_pos]

    def _pull_shots(self, X):
        """Each area shot's share W_k x of its emitter, pulled up its copy of the tree: f[NX,n2,3]."""
        Xs = X[self.xleaf_src]
        proj = jnp.einsum("lac,lac->lc", self.leaf_bhat[self.xleaf_src], Xs)
        share = self.xleaf_wbar[:, None, :] * Xs + self.xleaf_d * proj[:, None, :]  # W_k x, per leaf and channel
        Bx = jnp.zeros((self.NX, self.n2, 3), X.dtype)
        Bx = Bx.at[self.xleaf_pos].add(share, indices_are_sorted=True, unique_indices=True)
        return self._up(Bx, self.xchunk, self.xup_order, self.xparent, self.xpull_idx)

    def _link_products(self, K, idx, X, transpose=False):
        """K[l] X[idx[l]] (or K[l]^T X[idx[l]]) per link f[L,n2,3], in link blocks over the devices (sharding)."""
        mm = (lambda K, i, X: jnp.matmul(jnp.swapaxes(K, 1, 2), X[i])) if transpose else (lambda K, i, X: K @ X[i])
        return sharding.per_link(mm, (K, idx), (X,), n=self.devices, block=sharding.MATVEC_BLOCK)

    def _transport(self, X, rho):
        """A X: leaves to leaves f[NL,n2,3], linear in X."""
        if not self.has_area:  # direct light only (e.g. one plane under a point light)
            return jnp.zeros_like(X)
        Xs = self._pull_shots(X)
        Y = self._link_products(self.K, self.emi, Xs)
        R = jnp.zeros((self.N, self.n2, 3), X.dtype).at[self.rec].add(Y, indices_are_sorted=True)
        R = R.at[self.rec_p, 0].add(self._power_products(Xs), indices_are_sorted=True)
        return self._push(R * rho[self.node_surface][:, None, :])

    def _power_products(self, Xs):
        """Power links' rows: Kp[l] . Xs[emi_p[l]] per link and channel f[Lp, 3] (coefficient 0 of the receiver)."""
        return sharding.per_link(
            lambda Kp, i, X: jnp.einsum("la,lac->lc", Kp, X[i]),
            (self.Kp, self.emi_p),
            (Xs,),
            n=self.devices,
            block=sharding.MATVEC_BLOCK,
        )

    def _transport_T(self, Y, rho):
        """A^T Y: the exact transpose of ``_transport`` (adjoint solves), f[NL,n2,3]."""
        if not self.has_area:
            return jnp.zeros_like(Y)
        G = (
            self._up(self._leaves_to_nodes(Y), self.chunk, self.up_order, self.parent, self.push_idx, transpose=True)
            * rho[self.node_surface][:, None, :]
        )
        Z = self._link_products(self.K, self.rec, G, transpose=True)  # K^T (matmul: 3x faster than einsum)
        o = self.emi_sort
        Hx = jnp.zeros((self.NX, self.n2, 3), Y.dtype).at[self.emi[o]].add(Z[o], indices_are_sorted=True)
        Zp = self.Kp[:, :, None] * G[self.rec_p, 0][:, None, :]  # the power rows' transpose: Kp[l]^T g_0
        o = self.emi_p_sort
        Hx = Hx.at[self.emi_p[o]].add(Zp[o], indices_are_sorted=True)
        Hx = self._down(Hx, self.xchunk, self.xparent, self.xpull_idx, transpose=True)[self.xleaf_pos]
        # W_k^T h = wbar h + bhat (d . h)
        dh = jnp.einsum("lac,lac->lc", self.xleaf_d, Hx)
        share = self.xleaf_wbar[:, None, :] * Hx + self.leaf_bhat[self.xleaf_src] * dh[:, None, :]
        o = self.xsrc_sort
        return jnp.zeros((self.NL, self.n2, 3), Y.dtype).at[self.xleaf_src[o]].add(share[o], indices_are_sorted=True)

    def _root_emission(self, E):
        """Constant emission E at the roots: coefficient 0 = E sqrt(A_root) (hierarchy's convention): f[N,n2,3]."""
        return jnp.zeros((self.N, self.n2, 3), E.dtype).at[self.root_pos, 0].add(E * self.root_sqrt_area[:, None])

    def _source(self, E, I, rho):
        """b = push(E at the roots + rho * S I): f[NL,n2,3]."""
        R = self._root_emission(E)
        if self.has_point:
            Ip = I[self.plight] * self.valid_point[:, None].astype(I.dtype)
            S = jnp.zeros((self.N, self.n2, 3), E.dtype).at[self.prec].add(self.v[:, :, None] * Ip[:, None, :])
            R = R + S * rho[self.node_surface][:, None, :]
        return self._push(R)


@partial(jax.jit, static_argnums=(0, 5, 6, 7))
def _solve(static, arrays, E, I, rho, tol, max_iter, linear="jacobi"):
    """Leaf coefficients of B = E + rho T B + rho S I (see ``FrozenTransport.coefficients``)."""
    op = Operator(static, arrays)
    b = op._source(E, I, rho)
    matvec = lambda x: x - op._transport(x, rho)  # noqa: E731
    vecmat = lambda y: y - op._transport_T(y, rho)  # noqa: E731
    solve = lambda mv, g: _linear_solve(mv, g, linear, tol, max_iter)[0]  # noqa: E731
    # the adjoint solve uses the hand-written transpose, not the one JAX derives (4x slower: unsorted scatters)
    transpose_solve = lambda _, g: _linear_solve(vecmat, g, linear, tol, max_iter)[0]  # noqa: E731
    return jax.lax.custom_linear_solve(matvec, b, solve, transpose_solve)


@partial(jax.jit, static_argnums=0)
def _residual(static, arrays, X, E, I, rho):
    """Relative residual |b - (X - rho T X)| / |b| (max norms) of leaf coefficients X, and X pulled up to
    every node f[N, n2, 3] (breadth-first order), in one compiled call."""
    op = Operator(static, arrays)
    b = op._source(E, I, rho)
    r = b - (X - op._transport(X, rho))
    return jnp.max(jnp.abs(r)) / jnp.maximum(jnp.max(jnp.abs(b)), jnp.finfo(X.dtype).tiny), op._pull(X)


@partial(jax.jit, static_argnums=(0, 5, 6, 7))
def _solve_residual(static, arrays, E, I, rho, tol, max_iter, linear, x0):
    """The solve from x0 (not differentiable: no ``custom_linear_solve``) and ``_residual`` of its
    solution in one compiled program (a galerkin pass compiles one): (X, residual, X at every node,
    GMRES restarts, GMRES's stop, GMRES's Arnoldi steps)."""
    op = Operator(static, arrays)
    b = op._source(E, I, rho)
    X, restarts, stop, steps = _linear_solve(lambda x: x - op._transport(x, rho), b, linear, tol, max_iter, x0)
    res, Bn = _residual(static, arrays, X, E, I, rho)
    return X, res, Bn, restarts, stop, steps


@partial(jax.jit, static_argnums=0)
def _replay_area(static, arrays, U, B, K, emi, rec, keep, rho_node):
    """One area shot of the replay: U, B f[NL,n2,3] -> (U with the shooter's leaves zeroed, B) + delivered."""
    op = Operator(static, arrays)
    Y = op._link_products(K, emi, op._pull(U))
    dB = op._push(jnp.zeros((op.N, op.n2, 3), U.dtype).at[rec].add(Y) * rho_node)
    return (U + dB) * keep[:, None, None], B + dB


@partial(jax.jit, static_argnums=0)
def _replay_point(static, arrays, U, B, v, rec, Ij, rho_node):
    """One point-light shot of the replay."""
    op = Operator(static, arrays)
    dB = op._push(jnp.zeros((op.N, op.n2, 3), U.dtype).at[rec].add(v[:, :, None] * Ij[None, None, :]) * rho_node)
    return U + dB, B + dB


def freeze(solution) -> FrozenTransport:
    """The solution's hierarchy and links as a ``FrozenTransport`` (see the module docstring).

    The solve must have run with ``SolverConfig(record_links=True)``. Blocks are computed once
    from the recorded visibility (no visibility query), one kernel call per 4096 links.
    """
    from .solution import Solution

    if not isinstance(solution, Solution):
        raise ValueError(f"freeze: solution must be a wavjax.Solution, got {type(solution).__name__}")
    galerkin = getattr(solution.config, "method", "shooting") == "galerkin"  # a galerkin solve stores its links
    if not solution.links or not (galerkin or solution.config.record_links):
        from .solution import MissingLinksError

        if galerkin:  # a loaded copy has lost them
            raise MissingLinksError("freeze: galerkin solution has no stored links (solve it again, not a loaded copy)")
        raise MissingLinksError("freeze: solution has no recorded links; solve with SolverConfig(record_links=True)")
    return FrozenTransport(solution)


def _power_keys(src, rec, rule) -> np.ndarray | None:
    """One int64 key per power link (source, receiver, rule), or None where sources / receivers past 2^28 or rules
    past 15 would make keys collide."""
    src, rec, rule = (np.asarray(a, np.int64) for a in (src, rec, rule))
    if len(src) and (max(int(src.max()), int(rec.max())) >= 1 << 28 or int(rule.max()) >= 16):
        return None
    return (src << 32) | (rec << 4) | rule


class BlockCache:
    """Area-link blocks K and power-link rows of earlier builds, for the next one. A block depends on its
    (emitter, receiver) nodes' geometry and supports and on V_q only, a power row on (source, receiver,
    rule) only, so a rebuild on a grown hierarchy (the next pass of a galerkin solve) computes the new
    links' alone. Node ids must stay valid between builds."""

    def __init__(self):
        self.keys = np.zeros(0, np.int64)
        self.V_q = self.K = None
        self.hits = self.misses = 0
        self.p_keys, self.p_rows = np.zeros(0, np.int64), None  # power links' constant rows
        self.power_hits = self.power_misses = 0
        # new power rows through the hierarchy's caches of the oracle's checks (``exact_power.cached_power_rows``:
        # those it made are taken, the others kept for its next pass); False: all computed by ``power_rows``
        # (benchmarks/bench_power_cache_ab.py switches it)
        self.reuse_oracle = True
        self.oracle_rows = 0  # distinct new power rows found made there

    @staticmethod
    def _keys(emi, rec) -> np.ndarray:
        return (emi.astype(np.int64) << 32) | rec.astype(np.int64)

    def fill(self, emi, rec, V_q, K) -> np.ndarray:
        """Copy the known blocks into K (rows of the links); returns the rows still to compute."""
        L = len(rec)
        if self.K is None or not len(self.keys) or self.K.dtype != K.dtype or self.K.shape[1:] != K.shape[1:]:
            self.misses += L
            return np.arange(L)
        keys = self._keys(emi, rec)
        at = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        # the same pair with other visible fractions (NaN never equal) is another block
        hit = (self.keys[at] == keys) & np.all(self.V_q[at] == V_q, axis=1)
        K[:L][hit] = self.K[at[hit]]
        self.hits += int(hit.sum())
        self.misses += int(L - hit.sum())
        return np.nonzero(~hit)[0]

    def store(self, emi, rec, V_q, K) -> None:
        """Keep the blocks of this build (and only these: links refined away drop out)."""
        keys, first = np.unique(self._keys(emi, rec), return_index=True)
        self.keys, self.V_q, self.K = keys, np.asarray(V_q)[first].copy(), K[first].copy()

    def rows_of(self, src, rec, rule, n2: int) -> tuple[np.ndarray, np.ndarray]:
        """The power rows of (source, receiver, rule) links the last build made or ``put_rows`` added: (rows
        f[M, n2], NaN where not found; found b[M])."""
        keys = _power_keys(src, rec, rule)
        if keys is None:
            return np.full((len(src), n2), np.nan), np.zeros(len(src), bool)
        return self._held_rows(keys, n2)

    def _held_rows(self, keys, n2: int) -> tuple[np.ndarray, np.ndarray]:
        """(rows f[M, n2], NaN where not held; held b[M]) of power-row keys (``_power_keys``)."""
        rows = np.full((len(keys), n2), np.nan)
        held = np.zeros(len(keys), bool)
        if self.p_rows is not None and len(self.p_keys) and len(keys) and self.p_rows.shape[1] == n2:
            at = np.minimum(np.searchsorted(self.p_keys, keys), len(self.p_keys) - 1)
            held = self.p_keys[at] == keys
            rows[held] = self.p_rows[at[held]]
        return rows, held

    def put_rows(self, src, rec, rule, rows) -> None:
        """Add power rows f[M, n2] of (source, receiver, rule) links not held yet, for the next build to find
        (rows that the same function makes there: the Galerkin oracle's LEVEL rows)."""
        keys = _power_keys(src, rec, rule)
        if keys is None or not len(keys):
            return
        keys, first = np.unique(keys, return_index=True)
        rows = np.asarray(rows, np.float64)[first]
        if self.p_rows is None or self.p_rows.shape[1] != rows.shape[1]:
            self.p_keys, self.p_rows = keys, rows
            return
        new = ~np.isin(keys, self.p_keys)
        at = np.searchsorted(self.p_keys, keys[new])
        self.p_keys = np.insert(self.p_keys, at, keys[new])
        self.p_rows = np.insert(self.p_rows, at, rows[new], axis=0)

    def _supports_of(self, h):
        """The ``SupportEdges`` of hierarchy h, made once (they grow with it)."""
        from .supports import SupportEdges

        if getattr(self, "_supports", None) is None or self._supports.h is not h:
            self._supports = SupportEdges(h)
        return self._supports

    def frozen_power(self, h, shots, k: int, q: int, dtype) -> tuple:
        """``exact_power.frozen``, with the rows of power links an earlier build made taken from here (a row
        depends on its source, receiver and rule only; rows made in another batch may differ by 1 ulp, so a
        fresh ``freeze`` of the solution does not use this)."""
        n2 = k * k
        exact, src, rec, rule, shot = exact_power.gather(shots)
        K = np.zeros((len(src), n2, n2), dtype)
        if not len(src):
            return exact, src, rec, shot, K
        keys = _power_keys(src, rec, rule)
        if keys is None:
            return exact_power.frozen(h, shots, k, q, dtype)  # keys would collide: no caching
        rows, hit = self._held_rows(keys, n2)
        miss = np.nonzero(~hit)[0]
        self.power_hits += int(hit.sum())
        self.power_misses += len(miss)
        if len(miss):
            uk, first, inv = np.unique(keys[miss], return_index=True, return_inverse=True)
            m = miss[first]  # each distinct new power link once
            if self.reuse_oracle:  # the oracle's checks made many (``exact_power.cached_power_rows``)
                before = exact_power.cache_hits(h)
                new = exact_power.cached_power_rows(h, self._supports_of(h), src[m], rec[m], rule[m], q)
                self.oracle_rows += exact_power.cache_hits(h) - before
            else:
                new = exact_power.power_rows(h, src[m], rec[m], rule[m], k, q)
            rows[miss] = new[inv.ravel()]
        bad = np.nonzero(~np.isfinite(rows).all(axis=1))[0]
        if len(bad):  # a power link's rule must be defined where the oracle booked it
            i = int(bad[0])
            raise FloatingPointError(
                f"exact_power.frozen: {len(bad)} of {len(src)} power links have non-finite rows, first: source node "
                f"{int(src[i])} -> receiver node {int(rec[i])}, rule {int(rule[i])}"
            )
        self.p_keys, first = np.unique(keys, return_index=True)
        self.p_rows = rows[first]
        K[:, 0, :] = rows
        # the solution keeps the rows this system used: a fresh ``freeze`` of it builds the same operator (a LEVEL
        # row, made once per link, depends on the leaves its emitter had then)
        for j, sl in enumerate(shots):
            if sl.power_emitter is not None and len(sl.power_emitter):
                sl.power_rows = rows[shot == j]
        return exact, src, rec, shot, K


BOUND_SLACK = 1e-6  # relative slack of ``over_bound`` (quadrature of a smooth kernel stays far below the bound)


def block_bound(h, emi, rec) -> np.ndarray:
    """Physical bound on every entry of an area link's rho-free block: f[L, n2, n2].

    With the orthonormal bases phi_a = L_i(s) L_j(t) / sqrt(A) (``basis``; |L_n| <= sqrt(2n + 1) on [0, 1]),
    K_ab = int_r int_e phi_a phi_b G V and int_r int_e G V <= A_e F(e->r) = A_r F(r->e) <= min(A_e, A_r), so
    |K_ab| <= s_a s_b min(A_e, A_r) / sqrt(A_e A_r) = s_a s_b sqrt(min / max), s_a = sqrt((2i + 1)(2j + 1)).
    For a = b = 0: K_00 = sqrt(A_e / A_r) F(e->r) <= sqrt(min(A_e, A_r) / max(A_e, A_r)). Node areas (a masked
    node's real support is inside its square, so the bound holds there too)."""
    k = h.k
    n = np.sqrt(2.0 * np.arange(k) + 1.0)
    s = np.outer(n, n).reshape(-1)  # index a = i * k + j
    A_e, A_r = h.area[emi], h.area[rec]
    ratio = np.sqrt(np.minimum(A_e, A_r) / np.maximum(A_e, A_r))
    return ratio[:, None, None] * np.outer(s, s)[None]


def over_bound(h, emi, rec, K) -> dict:
    """Area links whose quadrature block breaks ``block_bound`` (contact links at min_area got blocks
    ~1e4 x the median, a mode of rho T with |lambda| > 1): counts, the links (emitter, receiver nodes) and the
    largest ratio |K| / bound. Only counted: galerkin's stats report them; the blocks are not changed."""
    L = len(emi)
    if L == 0:
        return dict(n=0, n_00=0, max_ratio=0.0, emitter=np.zeros(0, np.int64), receiver=np.zeros(0, np.int64))
    worst, r00 = np.zeros(L), np.zeros(L)
    for s in range(0, L, _CHUNK):  # chunks: an office pass has 5e5 links of 81 entries
        sl = slice(s, min(s + _CHUNK, L))
        ratio = np.abs(np.asarray(K[sl], np.float64)) / block_bound(h, emi[sl], rec[sl])
        worst[sl], r00[sl] = ratio.max(axis=(1, 2)), ratio[:, 0, 0]
    bad = worst > 1.0 + BOUND_SLACK
    return dict(
        n=int(bad.sum()),
        n_00=int((r00 > 1.0 + BOUND_SLACK).sum()),
        max_ratio=float(worst.max()),
        emitter=emi[bad],
        receiver=rec[bad],
    )


class FrozenTransport:
    """Frozen gather-form system of a solution; its methods on arrays are pure JAX functions.

    Shapes: N nodes (breadth-first order), NL leaves (order ``leaves``: solution node ids),
    NX nodes of the per-shot weighted emitter trees, n2 = k*k coefficients, 3 channels,
    La / Lp area / point-light links (padded to bucket sizes); area links are block links K f[La, n2, n2] and
    power links, one row each (only their receiver's constant coefficient): Kp f[Lpw, n2] (as a 9 x 9 block
    it would hold one nonzero row).
    """

    def __init__(self, solution, block_cache: BlockCache | None = None):
        self._block_cache = block_cache
        h = solution.hierarchy
        scene = solution.scene
        cfg = solution.config
        self.solution, self.scene = solution, scene
        self.k, self.q, self.n2 = h.k, h.q, h.n2
        x64 = cfg.dtype == "float64" and jax.config.jax_enable_x64
        self.dtype = jnp.float64 if x64 else jnp.float32
        self._np_dtype = np.float64 if x64 else np.float32
        galerkin = getattr(cfg, "method", "shooting") == "galerkin"
        self.linear = "gmres" if galerkin else "jacobi"  # see ``LINEAR_SOLVERS``; settable before solving
        self.tol = 1e-13 if x64 else 1e-6  # relative update (max norm) at which the fixed-point solve stops
        self.krylov_tol = 1e-11 if x64 else 1e-5  # relative residual (2-norm) at which a Krylov solve stops
        self.max_iter = 10_000
        self.x0 = None  # start of ``solve_residual`` (None: b); galerkin sets the previous pass's solution
        self.restarts = 0  # GMRES restarts of the last ``solve_residual``
        self.gmres_stop = None  # why it stopped (a name in ``GMRES_STOPS``; None for the other solvers)
        self.gmres_steps = 0  # its Arnoldi steps in all (one matvec each; each restart adds one for its residual)
        self.n_surfaces, self.n_lights = len(scene.surfaces), len(scene.point_lights)
        f = lambda a: jnp.asarray(a, self.dtype)  # noqa: E731
        i32 = lambda a: jnp.asarray(a, jnp.int32)  # noqa: E731

        # the tree, breadth-first, each level a contiguous slot of whole chunks padded with dummy nodes (zero
        # two-scale matrix, never a link's end, never read), in a tree of a bucket size: the level structure
        # is data, so trees of similar size share one compiled operator (the passes of a galerkin solve too)
        order, depth, bfs_levels = _bfs_order(h)
        n_leaves = int(np.sum(h.n_children[order] == 0))
        self._zero_mat = len(h.mats)
        slots, starts, pos, Np, self.chunk = _padded_slots(bfs_levels, n_leaves)
        self.up_order = i32(_up_order(starts, self.chunk))
        new = np.full(h.size, -1, np.int64)
        new[order] = pos
        self.N = Np
        self._new = new
        self._depth = np.repeat(np.arange(len(slots)), slots)
        self._parent_np = np.zeros(Np, np.int64)
        self._parent_np[pos] = np.where(h.parent[order] >= 0, new[np.maximum(h.parent[order], 0)], 0)
        self.parent = i32(_dummy_parents(self._parent_np, pos))
        root = h.parent[order] < 0  # roots too get the zero matrix: every chunk runs the same code
        push = np.full(Np, self._zero_mat, np.int64)
        push[pos] = np.where(root, self._zero_mat, np.maximum(h.push_idx[order], 0))
        self.push_idx = i32(push)
        self._pull_np = np.full(Np, self._zero_mat, np.int64)
        self._pull_np[pos] = np.where(root, self._zero_mat, np.maximum(h.pull_idx[order], 0))
        self.pull_idx = i32(self._pull_np)
        n_mats = bucket(len(h.mats) + 1)  # zero matrices from ``_zero_mat`` on: new split matrices, same shape
        self.mats = f(np.concatenate([np.stack(h.mats), np.zeros((n_mats - len(h.mats), self.n2, self.n2))]))
        self._surf_np = np.full(Np, -1, np.int64)  # -1: a dummy node
        self._surf_np[pos] = h.surface[order]
        self.node_surface = i32(np.maximum(self._surf_np, 0))
        leaf_mask = h.n_children[order] == 0
        self.leaves = order[leaf_mask]  # solution node id of each leaf (host)
        self.NL = bucket(n_leaves)  # leaf rows of the operator: the leaves, then zero rows at dummy nodes
        dummies = np.nonzero(self._surf_np < 0)[0][: self.NL - n_leaves]
        self._leaf_pos_np = np.concatenate([pos[leaf_mask], dummies])
        self.leaf_pos = i32(self._leaf_pos_np)
        self._leaf_of_node = np.full(h.size, -1, np.int64)
        self._leaf_of_node[self.leaves] = np.arange(n_leaves)
        pad = lambda a, fill=0: np.concatenate([a, np.full((self.NL - n_leaves,) + a.shape[1:], fill, a.dtype)])  # noqa: E731
        self.leaf_surface = i32(pad(h.surface[self.leaves], -1))
        self.root_pos = i32(new[h.roots])
        self.root_sqrt_area = f(np.sqrt(h.area[h.roots]))
        # power of each leaf's function over its real support: P = sum_a leaf_power[l, a] X[l, a]
        pw = np.einsum("j,lj,ja->la", h.w_q, h.m_q[self.leaves], h.L_q) * np.sqrt(h.area[self.leaves])[:, None]
        self.leaf_power = f(pad(pw))
        self.leaf_real_area = f(pad(np.einsum("j,lj->l", h.w_q, h.m_q[self.leaves]) * h.area[self.leaves]))

        self.shots = _align_shots(solution)
        area = [i for (kind, _), i in self.shots if kind == "surface" and i is not None]
        point = [i for (kind, _), i in self.shots if kind == "light" and i is not None]
        self._build_area(h, [solution.links[i] for i in area], area)
        self._build_point(h, scene, [solution.links[i] for i in point])
        # each emitter shot once (every galerkin solve): its weight is the identity, no replay needed
        unique = len(set(self._area_shooter)) == len(self._area_shooter)
        self._build_weights(None if unique else self.replay()[0])
        self._block_cache = None  # the caller keeps it; a frozen solution does not

    # -- construction ----------------------------------------------------------------------------------------
    def _build_area(self, h, shots, ids):
        """Blocks K of every area link (kernels.transport_blocks on the recorded V_q)."""
        Q = self.q * self.q
        cat = lambda xs, shape, dt=np.int64: np.concatenate(xs) if xs else np.zeros(shape, dt)  # noqa: E731
        emi = cat([sl.emitter for sl in shots], (0,))
        rec = cat([sl.receiver for sl in shots], (0,))
        V_q = cat([sl.V_q for sl in shots], (0, Q), np.float64)
        shot = cat([np.full(len(sl.receiver), j) for j, sl in enumerate(shots)], (0,))
        L = len(rec)
        n = link_bucket(L)
        K = np.zeros((n, self.n2, self.n2), self._np_dtype)
        dt = self._np_dtype
        supports = SupportEdges(h)
        cache = self._block_cache
        todo = np.arange(L) if cache is None else cache.fill(emi, rec, V_q, K)
        for s in range(0, len(todo), _CHUNK):
            rows = todo[s : s + _CHUNK]
            e_c, r_c = emi[rows], rec[rows]
            full_c = supports.is_full(e_c)
            # as the solver: the exact term over the real support of masked emitters, grouped by edge count
            group = np.where(full_c, 0, supports.bucket_of(e_c))
            for eb in np.unique(group):
                sel = np.nonzero(group == eb)[0]
                e_b, r_b = e_c[sel], r_c[sel]
                m = len(r_b)
                nb = bucket(m)
                edges = edge_ok = proj = None
                if eb:
                    edges, edge_ok = (_pad_rows(x, nb, dt) for x in supports.gather(e_b, int(eb)))
                if supports.fitted(r_b).any():  # masked receivers: projection over the support, as the solver
                    proj = _pad_rows(supports.receive_rule(r_b), nb, dt)
                Kb = sharding.call(
                    transport_blocks,
                    _pad_rows(h.geom(r_b), nb, dt),
                    _pad_rows(h.geom(e_b), nb, dt),
                    _pad_rows(supports.weights(e_b), nb, dt),
                    _pad_rows(full_c[sel].astype(float), nb, dt),
                    _pad_rows(V_q[rows[sel]], nb, dt),
                    np.arange(nb) < m,
                    edges,
                    edge_ok,
                    proj,
                    k=self.k,
                    q=self.q,
                )
                K[rows[sel]] = np.asarray(Kb)[:m]
        if cache is not None:
            cache.store(emi, rec, V_q, K[:L])
        self.over_bound = over_bound(h, emi, rec, K[:L])  # counted, not corrected (see ``over_bound``)
        # as the solver: links with exact power get their constant row from their power links
        if cache is None:
            exact, p_emi, p_rec, p_shot, K_p = exact_power.frozen(h, shots, self.k, self.q, self._np_dtype)
        else:
            exact, p_emi, p_rec, p_shot, K_p = cache.frozen_power(h, shots, self.k, self.q, self._np_dtype)
        if len(p_emi) or exact.any():
            exact_power.drop_constant_rows(h, rec, K, exact)
        # links whose block is zero (no visible part, or an exact link's power all in its power links) deliver
        # nothing: not stored (a third of an office pass's block links; the matvec only adds exact zeros less);
        # ``n_zero_links`` counts them, power links included
        live = np.nonzero(np.any(K[:L] != 0, axis=(1, 2)))[0]
        self.n_zero_links = L - len(live)
        if len(live) < L:
            emi, rec, shot, L = emi[live], rec[live], shot[live], len(live)
            n = link_bucket(L)
            K = _pad_rows(K[live], n)
        # power links are one row each (their blocks are zero but for the constant row): f[Lp, n2], after the
        # block links in ``_link_shot`` / ``_emi_node`` order
        rows = K_p[:, 0, :]
        live = np.nonzero(np.any(rows != 0, axis=1))[0]  # a zero row (nothing visible) delivers nothing either
        self.n_zero_links += len(rows) - len(live)
        p_emi, p_rec, p_shot, rows = p_emi[live], p_rec[live], p_shot[live], rows[live]
        Lp = len(p_emi)
        self.n_power_links = Lp
        self._p_rec = self._new[p_rec]
        self.Kp = _pad_rows(np.asarray(rows, self._np_dtype), link_bucket(Lp))
        emi, shot = np.concatenate([emi, p_emi]), np.concatenate([shot, p_shot])
        self.n_area_links = L
        self._area_shot_ids = ids  # index into solution.links of each area shot
        self._area_shooter = [sl.shooter for sl in shots]
        self._emi_node = self._new[emi]  # global (breadth-first) node of each link's emitter (block, then power links)
        self._link_shot = shot
        # host arrays until ``_store_links`` sorts them by receiver: one transfer each, no eager gathers on the device
        self.valid_area = jnp.asarray(np.arange(n) < L)
        self.rec = _pad_rows(self._new[rec], n).astype(np.int32)
        self.K = np.asarray(K, self._np_dtype)

    def _build_point(self, h, scene, shots):
        """Rho-free vectors of every point-light link (``point_vectors`` on the recorded V_q)."""
        Q = self.q * self.q
        rec = np.concatenate([sl.receiver for sl in shots]) if shots else np.zeros(0, np.int64)
        light = np.concatenate([np.full(len(sl.receiver), sl.shooter) for sl in shots]) if shots else rec
        V_q = np.concatenate([sl.V_q for sl in shots]) if shots else np.zeros((0, Q))
        L = len(rec)
        n = bucket(L)
        dt = self._np_dtype
        pos = np.stack([p.position for p in scene.point_lights]) if scene.point_lights else np.zeros((1, 3))
        valid = np.arange(n) < L
        v = sharding.call(
            point_vectors,
            _pad_rows(h.geom(rec), n, dt), pos[_pad_rows(light, n)].astype(dt), _pad_rows(V_q, n, dt), valid,
            k=self.k, q=self.q,
        )  # fmt: skip
        self.n_point_links = L
        self.valid_point = jnp.asarray(valid)
        self.prec = jnp.asarray(_pad_rows(self._new[rec], n), jnp.int32)
        self.plight = jnp.asarray(_pad_rows(light, n), jnp.int32)
        self.v = jnp.asarray(v, self.dtype)

    def replay(self, emission=None, intensity=None, reflectance=None):
        """Replay the solve's shots in order with the frozen blocks (shooting, not gather).

        Returns (U_shot, B): U_shot[j] f[NL_s, n2, 3] is the unshot function that area shot j shot,
        on its shooter's leaves (leaf positions ``leaf_surface == shooter``); B f[NL, n2, 3] the
        shooting result, which at the scene's values equals the solution's leaf coefficients (a
        check of the recomputed blocks and of the recorded visibility).
        """
        E, I, rho = self._args(emission, intensity, reflectance)
        rho_node = rho[self.node_surface][:, None, :]
        leaf_surf = np.asarray(self.leaf_surface)
        st, arrs, op = self._static, self._arrays(), self.op
        U = op._push(op._root_emission(E))
        B = U
        L, Lp = self.n_area_links, self.n_power_links
        K = np.zeros((L + Lp, self.n2, self.n2), self._np_dtype)  # the power rows as blocks (row 0): one shot at a time
        K[:L], K[L:, 0] = np.asarray(self.K)[:L], np.asarray(self.Kp)[:Lp]
        rec = np.concatenate([np.asarray(self.rec)[:L], self._p_rec])
        emi, link_shot = self._emi_node, self._link_shot
        v, prec, plight = np.asarray(self.v), np.asarray(self.prec), np.asarray(self.plight)
        U_shot = []
        a = 0
        for (kind, s), li in self.shots:
            if kind == "surface":
                mine = leaf_surf == s
                keep = jnp.asarray(~mine, U.dtype)
                if li is None:
                    U = U * keep[:, None, None]
                    continue
                U_shot.append(np.asarray(U)[mine])
                sel = np.nonzero(link_shot == a)[0]
                n = bucket(len(sel))  # padded (zero blocks): a few compilations per freeze, not one per shot
                Ks, es, rs = _pad_rows(K[sel], n), _pad_rows(emi[sel], n), _pad_rows(rec[sel], n)
                U, B = _replay_area(st, arrs, U, B, Ks, es, rs, keep, rho_node)
                a += 1
            elif li is not None:
                sel = np.nonzero(plight[: self.n_point_links] == s)[0]
                n = bucket(len(sel))
                vs, rs = _pad_rows(v[sel], n), _pad_rows(prec[sel], n)
                U, B = _replay_point(st, arrs, U, B, vs, rs, I[s], rho_node)
        return U_shot, B[: len(self.leaves)]

    def _build_weights(self, U_shot):
        """Per-shot weighted copies of the emitter trees (the partition of unity of the docstring);
        U_shot None: every emitter shot once, each W_k is the identity (built without a loop over shots)."""
        if U_shot is None:
            return self._build_identity_weights()
        leaf_surf = np.asarray(self.leaf_surface)
        S = len(self._area_shooter)
        wbar = [None] * S  # f[NL_s, 3] share of the mean
        corr = [None] * S  # f[NL_s, n2, 3] rank-one correction
        bhat = np.zeros((self.NL, self.n2, 3))  # B_s / |B_s|^2 per leaf and channel
        for s in set(self._area_shooter):
            ks = [j for j in range(S) if self._area_shooter[j] == s]
            Us = np.stack([U_shot[j] for j in ks])  # [shots, NL_s, n2, 3]
            Bs = Us.sum(axis=0)  # what the surface shot in all: W_k Bs = U_k and sum_k W_k = I exactly
            m0 = np.maximum(Us[:, :, 0], 0.0)  # a negative mean is no light shot
            tot = m0.sum(axis=0)
            wb = np.where(tot > 0, m0 / np.where(tot > 0, tot, 1.0), 1.0 / len(ks))
            n2 = np.sum(Bs * Bs, axis=1)  # [NL_s, 3]
            bh = np.where(n2[:, None] > 0, Bs / np.where(n2 > 0, n2, 1.0)[:, None], 0.0)
            bhat[leaf_surf == s] = bh
            for j, i in enumerate(ks):
                wbar[i] = wb[j]
                corr[i] = np.where(n2[:, None] > 0, Us[j] - wb[j][:, None] * Bs, 0.0)
        # expanded nodes: (shot j, node g) for every node g of shot j's shooter tree, sorted by (level, shot)
        shot_ids, gnodes = [], []
        for j, s in enumerate(self._area_shooter):
            g = np.nonzero(self._surf_np == s)[0]
            shot_ids.append(np.full(len(g), j))
            gnodes.append(g)
        shot_x = np.concatenate(shot_ids) if shot_ids else np.zeros(0, np.int64)
        g_x = np.concatenate(gnodes) if gnodes else np.zeros(0, np.int64)
        perm = np.lexsort((g_x, shot_x, self._depth[g_x]))
        shot_x, g_x = shot_x[perm], g_x[perm]
        NX = len(g_x)
        key = shot_x * self.N + g_x
        ks = np.argsort(key)
        find = lambda j, g: ks[np.searchsorted(key[ks], j * self.N + g)]  # noqa: E731
        xparent = np.where(self._depth[g_x] == 0, 0, find(shot_x, self._parent_np[g_x]))
        bounds, d = [], self._depth[g_x]
        for lv in range(int(d.max()) + 1 if NX else 0):
            idx = np.nonzero(d == lv)[0]
            bounds.append((int(idx[0]), int(idx[-1]) + 1))
        leaf_of_g = np.full(self.N, -1, np.int64)
        leaf_of_g[self._leaf_pos_np] = np.arange(self.NL)
        xl = np.nonzero(leaf_of_g[g_x] >= 0)[0]
        src = leaf_of_g[g_x[xl]]
        # position of each leaf among its surface's leaves (the rows of U_shot)
        rank = np.zeros(self.NL, np.int64)
        for s in np.unique(leaf_surf):
            m = leaf_surf == s
            rank[m] = np.arange(m.sum())
        pick = lambda arrs, shape: (  # noqa: E731
            np.stack([arrs[j][r] for j, r in zip(shot_x[xl], rank[src], strict=True)]) if len(xl) else np.zeros(shape)
        )
        self._store_expanded(shot_x, g_x, xparent, bounds, xl, src, pick(wbar, (0, 3)), pick(corr, (0, self.n2, 3)))
        self._store_links(find(self._link_shot, self._emi_node) if len(self._emi_node) else np.zeros(0, np.int64))
        self.leaf_bhat = jnp.asarray(bhat, self.dtype)

    def _build_identity_weights(self):
        """The expanded trees when every area shooter shot once: its own tree, W_k = I (wbar 1, no correction)."""
        S = len(self._area_shooter)
        shot_of = np.full(self.n_surfaces, -1, np.int64)
        shot_of[np.asarray(self._area_shooter, np.int64)] = np.arange(S)
        real = self._surf_np >= 0
        g_x = np.nonzero(real & (shot_of[np.maximum(self._surf_np, 0)] >= 0))[0]  # sorted by level, then node
        shot_x = shot_of[self._surf_np[g_x]]
        perm = np.lexsort((g_x, shot_x, self._depth[g_x]))
        shot_x, g_x = shot_x[perm], g_x[perm]
        NX = len(g_x)
        pos = np.full(self.N, -1, np.int64)  # a node belongs to one shot's tree at most: direct lookup
        pos[g_x] = np.arange(NX)
        xparent = np.where(self._depth[g_x] == 0, 0, pos[self._parent_np[g_x]])
        d = self._depth[g_x]
        bounds = []
        if NX:
            lv_start = np.searchsorted(d, np.arange(int(d.max()) + 2))
            bounds = [(int(a), int(b)) for a, b in zip(lv_start[:-1], lv_start[1:], strict=True)]
        leaf_of_g = np.full(self.N, -1, np.int64)
        leaf_of_g[self._leaf_pos_np] = np.arange(self.NL)
        xl = np.nonzero(leaf_of_g[g_x] >= 0)[0]
        src = leaf_of_g[g_x[xl]]
        ones, zeros = np.ones((len(xl), 3)), np.zeros((len(xl), self.n2, 3))
        self._store_expanded(shot_x, g_x, xparent, bounds, xl, src, ones, zeros)
        self._store_links(pos[self._emi_node] if len(self._emi_node) else np.zeros(0, np.int64))
        self.leaf_bhat = jnp.zeros((self.NL, self.n2, 3), self.dtype)  # multiplies a zero correction

    def _store_expanded(self, shot_x, g_x, xparent, bounds, xl, src, wbar, corr):
        """The expanded trees in level slots padded like the tree's (dummies: zero matrix, zero weight)."""
        nxl = len(xl)
        slots, starts, xnew, NXp, self.xchunk = _padded_slots(bounds, nxl)
        self.xup_order = jnp.asarray(_up_order(starts, self.xchunk), jnp.int32)
        dummies = np.setdiff1d(np.arange(NXp), xnew)[: bucket(nxl) - nxl]
        pad = lambda a: np.concatenate([a, np.zeros((len(dummies),) + a.shape[1:], a.dtype)])  # noqa: E731
        xparent_p = np.zeros(NXp, np.int64)
        xparent_p[xnew] = xnew[xparent] if len(xnew) else xparent
        xparent_p = _dummy_parents(xparent_p, xnew)
        xpull = np.full(NXp, self._zero_mat, np.int64)
        xpull[xnew] = self._pull_np[g_x]
        self._xnew = xnew
        self.NX = NXp
        self.xparent = jnp.asarray(xparent_p, jnp.int32)
        self.xpull_idx = jnp.asarray(xpull, jnp.int32)
        self.xleaf_pos = jnp.asarray(np.concatenate([xnew[xl], dummies]), jnp.int32)
        src = pad(np.asarray(src, np.int64))
        self.xleaf_src = jnp.asarray(src, jnp.int32)
        self.xleaf_wbar = jnp.asarray(pad(np.asarray(wbar, float)), self.dtype)
        self.xleaf_d = jnp.asarray(pad(np.asarray(corr, float)), self.dtype)
        self.xsrc_sort = jnp.asarray(np.argsort(src, kind="stable"), jnp.int32)

    def _store_links(self, emi_x):
        """Block links and power rows, each sorted by receiver, with each link's emitter as a node of the
        expanded trees (emi_x: block links, then power links)."""
        n, n_p = len(self.K), len(self.Kp)
        # links sorted by receiver (sorted scatter in A), and the permutation that sorts them by emitter (in A^T)
        L, Lp = self.n_area_links, self.n_power_links
        by_rec = np.argsort(np.asarray(self.rec)[:L], kind="stable")
        by_rec_p = np.argsort(self._p_rec, kind="stable")
        order = np.concatenate([by_rec, L + by_rec_p])
        self._emi_node, self._link_shot = self._emi_node[order], self._link_shot[order]
        emi_x = self._xnew[emi_x[order]] if L + Lp else emi_x
        perm = np.concatenate([by_rec, np.arange(L, n)])
        self.K = jnp.asarray(np.asarray(self.K)[perm], self.dtype)
        self.rec = jnp.asarray(np.asarray(self.rec)[perm], jnp.int32)
        self.emi = jnp.asarray(_pad_rows(emi_x[:L], n), jnp.int32)
        self.emi_sort = jnp.asarray(np.argsort(np.asarray(self.emi), kind="stable"), jnp.int32)
        perm_p = np.concatenate([by_rec_p, np.arange(Lp, n_p)])
        self.Kp = jnp.asarray(np.asarray(self.Kp)[perm_p], self.dtype)
        # padded rows: zero rows into the last receiver (sorted scatter), from expanded node 0
        self._p_rec = self._p_rec[by_rec_p]  # host, in the order of Kp (``replay`` reads it)
        last = int(self._p_rec[-1]) if Lp else 0
        self.rec_p = jnp.asarray(np.concatenate([self._p_rec, np.full(n_p - Lp, last)]), jnp.int32)
        self.emi_p = jnp.asarray(_pad_rows(emi_x[L:], n_p), jnp.int32)
        self.emi_p_sort = jnp.asarray(np.argsort(np.asarray(self.emi_p), kind="stable"), jnp.int32)

    # -- memory --------------------------------------------------------------------------------------------
    _STORED = ("K", "rec", "emi", "emi_sort", "valid_area", "Kp", "rec_p", "emi_p", "emi_p_sort", "v", "prec", "plight",
               "valid_point", "xparent",
               "xup_order", "xpull_idx", "xleaf_pos", "xleaf_src", "xsrc_sort", "xleaf_wbar", "xleaf_d", "leaf_bhat",
               "parent", "up_order",
               "push_idx", "pull_idx", "node_surface", "leaf_pos", "leaf_surface", "root_pos", "root_sqrt_area",
               "leaf_power", "leaf_real_area", "mats")  # fmt: skip

    def memory(self) -> dict:
        """Bytes of each stored array."""
        return {n: int(getattr(self, n).nbytes) for n in self._STORED}

    @property
    def _static(self) -> tuple:
        has_area = self.n_area_links + getattr(self, "n_power_links", 0) > 0
        has_point = getattr(self, "n_point_links", 0) > 0
        return (self.chunk, getattr(self, "xchunk", 1), self.N, getattr(self, "NX", 0), self.NL, self.n2,
                has_area, has_point, sharding.local_devices())  # fmt: skip

    def _arrays(self) -> dict:
        """The stored arrays by name (those built so far, during construction)."""
        return {n: getattr(self, n) for n in self._STORED if hasattr(self, n)}

    @property
    def op(self) -> Operator:
        """The operator on the stored arrays (host evaluation, tests)."""
        return Operator(self._static, self._arrays())

    @property
    def nbytes(self) -> int:
        """Bytes of the frozen system as stored (sum of ``memory()``)."""
        return sum(self.memory().values())

    # -- arguments -----------------------------------------------------------------------------------------------
    def _arg(self, value, name: str, rows: int, default: np.ndarray, upper: float | None):
        if value is None:
            return jnp.asarray(default, self.dtype)
        shape = tuple(np.shape(value))
        if shape != (rows, 3):
            raise ValueError(f"{name}: must have shape ({rows}, 3), got {shape}")
        if not isinstance(value, jax.core.Tracer):  # values can only be checked before tracing
            a = np.asarray(value, np.float64)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: contains NaN or inf")
            if np.any(a < 0):
                raise ValueError(f"{name}: must be >= 0, got min {a.min()}")
            if upper is not None and np.any(a >= upper):
                raise ValueError(f"{name}: must be < {upper}, got max {a.max()}")
        return jnp.asarray(value, self.dtype)

    def _args(self, emission, intensity, reflectance):
        sc = self.scene
        E0 = np.stack([s.emission for s in sc.surfaces])
        I0 = np.stack([p.intensity for p in sc.point_lights]) if sc.point_lights else np.zeros((0, 3))
        rho0 = np.stack([s.reflectance for s in sc.surfaces])
        E = self._arg(emission, "emission", self.n_surfaces, E0, None)
        I = self._arg(intensity, "intensity", self.n_lights, I0, None)
        rho = self._arg(reflectance, "reflectance", self.n_surfaces, rho0, 1.0)
        return E, I, rho

    # -- public -----------------------------------------------------------------------------------------------------
    def coefficients(self, emission=None, intensity=None, reflectance=None):
        """Leaf coefficients X f[NL, n2, 3] of B = E + rho T B + rho S I (leaf order: ``self.leaves``).

        emission f[n_surfaces, 3], intensity f[n_point_lights, 3], reflectance f[n_surfaces, 3], each
        defaulting to the scene's values. Solved by fixed-point (Jacobi / Richardson) iteration in gather
        form to ``tol`` (1e-13 in float64, 1e-6 in float32). Differentiable in all three (jit, grad, jvp,
        vmap); a derivative is one more solve of the same system (tangent) or of its transpose (adjoint).
        Shapes are always checked; values (finite, E and I >= 0, 0 <= rho < 1) when they are concrete
        arrays, i.e. outside a trace: ValueError naming the argument.
        """
        E, I, rho = self._args(emission, intensity, reflectance)
        if self.linear not in LINEAR_SOLVERS:
            raise ValueError(f"linear: must be one of {LINEAR_SOLVERS}, got {self.linear!r}")
        tol = self.tol if self.linear == "jacobi" else self.krylov_tol
        return _solve(self._static, self._arrays(), E, I, rho, float(tol), int(self.max_iter), self.linear)

    def solve_residual(self) -> tuple[jax.Array, float, np.ndarray]:
        """``coefficients()`` and ``residual`` of them, at the scene's values, in one compiled call. Starts
        from ``self.x0`` (leaf coefficients f[NL, n2, 3], e.g. the previous galerkin pass's solution on
        these leaves) when set, else from b; sets ``self.restarts`` (GMRES restarts run; 0 otherwise),
        ``self.gmres_stop`` (why GMRES stopped, a name in ``GMRES_STOPS``; None otherwise) and
        ``self.gmres_steps`` (GMRES's Arnoldi steps, one matvec each; 0 otherwise)."""
        E, I, rho = self._args(None, None, None)
        if self.linear not in LINEAR_SOLVERS:
            raise ValueError(f"linear: must be one of {LINEAR_SOLVERS}, got {self.linear!r}")
        tol = self.tol if self.linear == "jacobi" else self.krylov_tol
        st, arrs = self._static, self._arrays()
        x0 = None if self.x0 is None else jnp.asarray(self.x0, self.dtype)
        if x0 is not None and x0.shape != (self.NL, self.n2, 3):
            raise ValueError(f"x0: must have shape {(self.NL, self.n2, 3)}, got {x0.shape}")
        X, res, Bn, restarts, stop, steps = _solve_residual(
            st, arrs, E, I, rho, float(tol), int(self.max_iter), self.linear, x0
        )
        self.restarts = int(restarts)
        self.gmres_steps = int(steps)
        self.gmres_stop = GMRES_STOPS[int(stop)] if int(stop) >= 0 else None
        return X, float(res), np.asarray(Bn, np.float64)

    def residual(self, X, emission=None, intensity=None, reflectance=None) -> tuple[float, np.ndarray]:
        """Relative residual max|b - (X - rho T X)| / max|b| of leaf coefficients X (host float), and X
        pulled up to every node f[N, n2, 3] (breadth-first order: node i at ``_new[i]``)."""
        E, I, rho = self._args(emission, intensity, reflectance)
        res, Bn = _residual(self._static, self._arrays(), jnp.asarray(X, self.dtype), E, I, rho)
        return float(res), np.asarray(Bn, np.float64)

    def locate(self, points, surface) -> Probe:
        """Locate points f[P, 3] (concrete, on the host) on a surface: a ``Probe`` for ``evaluate``."""
        reject_tracer(points, "points")  # point location runs on the host: build a Probe outside jit
        node, st = self.solution.locate(np.asarray(points), surface)
        basis = legendre_2d(self.k, st[:, 0], st[:, 1]) / np.sqrt(self.solution.hierarchy.area[node])[:, None]
        return Probe(jnp.asarray(self._leaf_of_node[node], jnp.int32), jnp.asarray(basis, self.dtype))

    @staticmethod
    def evaluate(X, probe: Probe):
        """B at located points: X f[NL, n2, 3] -> f[P, 3]."""
        return jnp.einsum("pa,pac->pc", probe.basis, X[probe.leaf])

    def radiosity(self, points, surface=None, *, emission=None, intensity=None, reflectance=None):
        """Radiosity f[P, 3] at points (f[P, 3] on ``surface``, or a ``Probe``) for the given E, I, rho."""
        probe = points if isinstance(points, Probe) else self.locate(points, surface)
        return self.evaluate(self.coefficients(emission, intensity, reflectance), probe)

    def power(self, X):
        """Power of B over each leaf's real support (W per channel): f[NL, 3]."""
        return jnp.einsum("la,lac->lc", self.leaf_power, X)

    def mean_radiosity(self, X, surface):
        """Mean radiosity over a surface's real support (W/m^2 per channel): f[3]."""
        si = self.scene.surface_index(surface)
        m = (self.leaf_surface == si).astype(X.dtype)
        return jnp.einsum("l,lc->c", m, self.power(X)) / jnp.sum(m * self.leaf_real_area)

    def surface_grid(self, surface, n: int = 64):
        """Cell centres of an n x n grid over a surface's parallelogram that lie in its real support:
        points f[M, 3] and their flat indices i[M] into an (n, n) image (row = t, column = s)."""
        import shapely

        h = self.solution.hierarchy
        root = int(h.roots[self.scene.surface_index(surface)])
        x = (np.arange(n) + 0.5) / n
        t, s = np.meshgrid(x, x, indexing="ij")
        st = np.stack([s.ravel(), t.ravel()], axis=1)
        keep = np.arange(n * n)
        sup = h.support[root]
        if sup is not None:
            keep = keep[shapely.contains_xy(sup, st[:, 0], st[:, 1])]
        return h.par(root).point(st[keep, 0], st[keep, 1]), keep
