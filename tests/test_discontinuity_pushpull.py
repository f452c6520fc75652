"""Special push-pull coefficients across discontinuity splits [HA04 3.2.4], float64.

References: an independent integrator (fan triangulation from the centroid of each
convex cell and a conical Gauss product rule of a different order), polynomials of
total degree < k that the children's bases reproduce exactly, and constants.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import tol
from shapely.geometry import Polygon

from wavjax.basis import BASES
from wavjax.discontinuity.pushpull import basis_at, special_push_pull
from wavjax.discontinuity.split import extend_to_cover, flush_parallelogram, parallelogram_polygon, split_patch

ENERGY = tol("float64", "special_pp_energy")
TWO_SCALE = tol("float64", "two_scale")
QUAD = tol("float64", "quadrature")
FAN = tol("float64", "fan_integral")
FAN_ABS = tol("float64", "fan_integral_abs")
POLY = tol("float64", "polynomial_reproduction")
REGULAR = tol("float64", "regular_special_push")


def random_convex(rng, centre, radius, n):
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = radius * rng.uniform(0.6, 1.0, n)
    return shapely.convex_hull(shapely.MultiPoint(centre + np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)))


def random_parent(rng):
    """A random positively oriented parallelogram in (s, t)."""
    u = np.array([rng.uniform(0.6, 1.2), rng.uniform(-0.3, 0.3)])
    v = np.array([rng.uniform(-0.3, 0.3), rng.uniform(0.6, 1.2)])
    return rng.uniform(-0.5, 0.5, 2), u, v


def random_split(rng, parent):
    o, u, v = parent
    poly = parallelogram_polygon(parent)
    for _ in range(100):
        cut_local = random_convex(rng, rng.uniform(0.2, 0.8, 2), rng.uniform(0.3, 0.8), rng.integers(3, 7))
        cut = shapely.transform(cut_local, lambda c: o + c[:, :1] * u + c[:, 1:] * v)
        result = split_patch(poly, cut, max_vertices=12, min_area_fraction=1e-3)
        if result is not None:
            return result
    raise AssertionError("no simple random split found")


def fan_integral(poly, f, n=9):
    """int_poly f by a centroid fan (convex pieces only) and an n x n conical Gauss product rule."""
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = 0.5 * (x + 1), 0.5 * w
    c = np.asarray(poly.centroid.coords)[0]
    ring = np.asarray(poly.exterior.coords)
    total = 0.0
    for a, b in zip(ring[:-1], ring[1:], strict=True):
        jac = abs((a - c)[0] * (b - c)[1] - (a - c)[1] * (b - c)[0])
        # Point = c + r ((1 - s) (a - c) + s (b - c)), dA = r jac dr ds.
        rr, ss = np.meshgrid(x, x, indexing="ij")
        pts = c + rr.reshape(-1, 1) * ((1 - ss.reshape(-1, 1)) * (a - c) + ss.reshape(-1, 1) * (b - c))
        total = total + np.einsum("q,q...->...", np.outer(w, w).ravel() * rr.ravel() * jac, f(pts))
    return total


def area(par):
    return par[1][0] * par[2][1] - par[1][1] * par[2][0]


@pytest.mark.parametrize("k", sorted(BASES.values()))
def test_random_splits_conserve_energy(k):
    # float64, seeded random convex polygons cutting random parent parallelograms.
    rng = np.random.default_rng(10 + k)
    for _ in range(8):
        parent = random_parent(rng)
        split = random_split(rng, parent)
        pp = special_push_pull(k, parent, split.parallelograms, split.pieces)
        assert pp.error <= ENERGY
        n = len(split)
        assert pp.C.shape == pp.D.shape == (n, k * k, k * k)
        assert pp.nbytes == 2 * n * k**4 * 8
        # Pull conserves energy for any children's coefficients: int over the parent of the
        # pulled function = sum over pieces of the children's functions (independent integrator
        # on the convex pieces; non-convex pieces are checked through the total).
        b_children = rng.normal(size=(n, k * k))
        b = pp.pull(b_children)
        parent_integral = b[0] * np.sqrt(area(parent))
        piece_integrals = [
            fan_integral(piece, lambda p, par=par, bc=bc: basis_at(k, par, p) @ bc) if convex else None
            for piece, par, bc, convex in zip(split.pieces, split.parallelograms, b_children, split.convex, strict=True)
        ]
        for i, value in enumerate(piece_integrals):
            if value is not None:
                own = np.sqrt(area(parent)) * pp.D[i, 0] @ b_children[i]
                assert own == pytest.approx(value, rel=FAN, abs=FAN_ABS)
        total = np.sqrt(area(parent)) * sum(pp.D[i, 0] @ b_children[i] for i in range(n))
        assert parent_integral == pytest.approx(total, rel=TWO_SCALE, abs=TWO_SCALE)
        # Independent D entries on convex pieces.
        for i, (piece, par, convex) in enumerate(zip(split.pieces, split.parallelograms, split.convex, strict=True)):
            if convex:
                ref = fan_integral(
                    piece,
                    lambda p, par=par, parent=parent: (
                        basis_at(k, parent, p)[:, :, None] * basis_at(k, par, p)[:, None, :]
                    ),
                )
                assert np.allclose(pp.D[i], ref, rtol=0, atol=FAN)


@pytest.mark.parametrize("k", sorted(BASES.values()))
def test_constant_and_low_degree_polynomials_round_trip(k):
    # float64: a constant (and, more strongly, any polynomial of total degree < k, which every
    # child's tensor basis reproduces after the affine change of variables) is pushed exactly
    # and pulled back unchanged, because the cells tile the parent.
    rng = np.random.default_rng(20 + k)
    parent = random_parent(rng)
    split = random_split(rng, parent)
    pp = special_push_pull(k, parent, split.parallelograms, split.pieces)
    e0 = np.zeros(k * k)
    e0[0] = np.sqrt(area(parent))  # the constant 1
    pushed = pp.push(e0)
    for i, par in enumerate(split.parallelograms):
        assert pushed[i, 0] == pytest.approx(np.sqrt(area(par)), rel=TWO_SCALE)
        assert np.allclose(pushed[i, 1:], 0.0, atol=TWO_SCALE)
    assert np.allclose(pp.pull(pushed), e0, rtol=0, atol=TWO_SCALE)
    # p(s, t) = sum of c_ij s^i t^j over i + j < k: its parent coefficients by exact projection.
    powers = [(i, j) for i in range(k) for j in range(k) if i + j < k]
    c = rng.normal(size=len(powers))

    def poly(st):
        s, t = st[:, 0], st[:, 1]
        return sum(ci * s**i * t**j for ci, (i, j) in zip(c, powers, strict=True))

    o, u, v = parent
    x, w = np.polynomial.legendre.leggauss(6)
    x, w = 0.5 * (x + 1), 0.5 * w
    aa, bb = np.meshgrid(x, x, indexing="ij")
    st = o + aa.reshape(-1, 1) * u + bb.reshape(-1, 1) * v
    b = area(parent) * np.einsum("q,q,qa->a", np.outer(w, w).ravel(), poly(st), basis_at(k, parent, st))
    children = pp.push(b)
    for i, (piece, par) in enumerate(zip(split.pieces, split.parallelograms, strict=True)):
        pts = np.asarray(piece.representative_point().coords)[:1]
        pts = np.concatenate([pts, np.asarray(piece.exterior.coords)])
        assert np.allclose(basis_at(k, par, pts) @ children[i], poly(pts), atol=POLY)
    assert np.allclose(pp.pull(children), b, atol=POLY)


def test_recut_nonconvex_piece_with_extended_cells():
    # float64: an L-shaped piece on its parallelogram (the unit square) is cut again; the
    # extended cells tile the parent, so a constant survives push and pull [HA04 3.2.5].
    ell = Polygon([(0, 0), (1, 0), (1, 0.5), (0.5, 0.5), (0.5, 1), (0, 1)])
    parent = (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    split = split_patch(ell, Polygon([(0.2, -1), (2, -1), (2, 2), (0.3, 2)]), max_vertices=10)
    assert split is not None
    with pytest.raises(ValueError, match="tile the parent"):
        special_push_pull(3, parent, split.parallelograms, split.pieces)
    cover = extend_to_cover(split.parallelograms, parent, split.pieces)
    for k in (1, 2, 3):
        pp = special_push_pull(k, parent, cover.parallelograms, cover.cells)
        e0 = np.zeros(k * k)
        e0[0] = 1.0
        assert np.allclose(pp.pull(pp.push(e0)), e0, atol=TWO_SCALE)
        assert pp.error <= ENERGY


def test_too_coarse_rules_are_refined_or_rejected():
    # float64: a 1-point first pass fails the energy checks for M3; the rules are doubled until
    # they pass; without refinements it raises. The checks only see the constant (row and
    # column 0 of D, exact at 4 points); the higher entries of D need the default exact rule,
    # which is why it is the default: order 4 is still visibly off there.
    rng = np.random.default_rng(30)
    parent = random_parent(rng)
    split = random_split(rng, parent)
    exact = special_push_pull(3, parent, split.parallelograms, split.pieces)
    refined = special_push_pull(3, parent, split.parallelograms, split.pieces, order=1)
    assert refined.order > 1 and refined.error <= ENERGY
    assert refined.order == 4
    assert np.allclose(refined.C, exact.C, atol=QUAD)  # 4 points: exact to degree 7 per variable
    assert np.allclose(refined.D[:, 0, :], exact.D[:, 0, :], atol=QUAD)
    assert np.allclose(refined.D[:, :, 0], exact.D[:, :, 0], atol=QUAD)
    assert not np.allclose(refined.D, exact.D, atol=1e-6)
    with pytest.raises(ValueError, match="did not conserve energy"):
        special_push_pull(3, parent, split.parallelograms, split.pieces, order=1, max_refinements=0)


def test_regular_split_matches_basis_push_matrices():
    # float64: four quarter cells of the unit square reproduce wavjax.basis.push_matrices.
    from wavjax.basis import CHILD_OFFSETS, push_matrices

    parent = (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    for k in (1, 2, 3):
        kids = [(np.array(off), np.array([0.5, 0.0]), np.array([0.0, 0.5])) for off in CHILD_OFFSETS]
        cells = [parallelogram_polygon(c) for c in kids]
        pp = special_push_pull(k, parent, kids, cells)
        P = push_matrices(k)
        assert np.allclose(pp.C, P, atol=REGULAR)
        assert np.allclose(pp.D, np.transpose(P, (0, 2, 1)), atol=REGULAR)


def test_bad_input():
    parent = (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    kid = (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    cell = parallelogram_polygon(kid)
    with pytest.raises(ValueError, match="k must"):
        special_push_pull(9, parent, [kid], [cell])
    with pytest.raises(ValueError, match="children"):
        special_push_pull(2, parent, [kid], [])
    flipped = (np.zeros(2), np.array([0.0, 1.0]), np.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="parent"):
        special_push_pull(2, flipped, [kid], [cell])
    with pytest.raises(ValueError, match="children\\[0\\]"):
        special_push_pull(2, parent, [flipped], [cell])
    with pytest.raises(ValueError, match="tile"):
        special_push_pull(2, parent, [kid, kid], [cell, cell])


def _box_integral(cell, f, n=400):
    """int_cell f by brute force: the unit square in n x n boxes, each box's exact part in the cell (shapely) times
    f at that part's centroid (second order in 1 / n, independent of the push-pull's rules)."""
    g = np.arange(n) / n
    s0, t0 = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    parts = shapely.intersection(shapely.box(s0, t0, s0 + 1 / n, t0 + 1 / n), cell)
    a = shapely.area(parts)
    keep = a > 0
    c = shapely.get_coordinates(shapely.centroid(parts[keep]))
    return np.einsum("q,q...->...", a[keep], f(c))


def test_flush_pieces_push_pull_against_brute_force_projection_float64():
    """The unit square cut along slanted lines, each piece on its flush parallelogram (overhanging the square, not
    the line): C against the projection of each parent basis function over the child's parallelogram by the midpoint
    rule on 60 x 60 points (Gram and right-hand side alike; second order: to 2e-3 of the largest entry; a sheared
    child's span does not hold the parent's polynomial, so this is a projection, not a reproduction), D against
    brute-force integrals over the cells (``_box_integral``, to 2e-4 of the largest entry), and a constant pushed
    then pulled back."""
    k = 3
    unit = (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    for a, d in [((0.3, 0.0), (0.45, 1.0)), ((0.0, 0.35), (1.0, 0.4)), ((0.62, 0.0), (-0.7, 0.7))]:
        a, d = np.array(a), np.array(d) / np.linalg.norm(d)
        nrm = np.array([-d[1], d[0]])
        half = Polygon([a - 5 * d, a + 5 * d, a + 5 * d + 5 * nrm, a - 5 * d + 5 * nrm])
        split = split_patch(shapely.box(0, 0, 1, 1), half, max_vertices=8)
        pars = [flush_parallelogram(p, d) for p in split.pieces]
        pp = special_push_pull(k, unit, pars, split.pieces)
        assert pp.error <= ENERGY
        for i, (par, cell) in enumerate(zip(pars, split.pieces, strict=True)):
            o, u, v = par
            g = (np.arange(60) + 0.5) / 60
            A, B = (x.ravel()[:, None] for x in np.meshgrid(g, g, indexing="ij"))
            st = o + A * u + B * v
            phi_c, phi_p = basis_at(k, par, st), basis_at(k, unit, st)
            # least squares of phi_p on the child's basis with the midpoints' weights is not an L2 projection,
            # so compare with the Gram-weighted solve on the same points: the midpoint rule of both sides
            w = np.full(len(st), area(par) / len(st))
            G = phi_c.T @ (w[:, None] * phi_c)
            ref_C = np.linalg.solve(G, phi_c.T @ (w[:, None] * phi_p))
            assert np.max(np.abs(pp.C[i] - ref_C)) <= 2e-3 * np.max(np.abs(ref_C))
            ref_D = _box_integral(
                cell, lambda p, par=par: basis_at(k, unit, p)[:, :, None] * basis_at(k, par, p)[:, None, :]
            )
            assert np.max(np.abs(pp.D[i] - ref_D)) <= 2e-4 * np.max(np.abs(ref_D)), np.max(np.abs(pp.D[i] - ref_D))
        b = np.eye(k * k)[0]  # a constant on the parent: pushed and pulled back exactly
        assert np.allclose(pp.pull(pp.push(b)), b, atol=ENERGY)
