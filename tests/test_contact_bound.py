"""The physical bound on galerkin link blocks at surfaces in contact.

With the orthonormal bases phi_0 = 1/sqrt(A), a link's rho-free constant-constant term is K_00 = sqrt(A_e / A_r)
F(e->r) <= sqrt(min(A_e, A_r) / max(A_e, A_r)) (both form factors <= 1), and every entry |K_ab| <= s_a s_b times
that (``transport.block_bound``). The office k = 4 solve had links between surfaces in contact whose quadrature
blocks break it (a mode of rho T with |lambda| ~ 1.43). The scene here is a closed room with a whiteboard (a thin
box against a wall, its bottom face in contact with the wall) and a thin table leg standing on the floor.
"""

from __future__ import annotations

from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wavjax as wj
from wavjax.scenes import box_faces, rectangle
from wavjax.transport import FrozenTransport


def _contact_room() -> wj.Scene:
    faces = box_faces((0, 0, 0), (2, 2, 2), inward=True, prefix="", reflectance=(0.7, 0.6, 0.5))
    # the whiteboard's back face is the wall (skipped); its bottom face touches the wall along an edge
    faces += box_faces(
        (0, 0.5, 1.0), (0.04, 1.5, 1.3), inward=False, prefix="wb_", reflectance=(0.8,) * 3, skip=("west",)
    )
    # a leg on the floor: its four sides touch the floor along an edge
    faces += box_faces(
        (0.9, 0.9, 0), (0.94, 0.94, 0.5), inward=False, prefix="leg_", reflectance=(0.5,) * 3, skip=("bottom",)
    )
    faces.append(
        rectangle((1, 1, 1.99), (0.25, 0, 0), (0, -0.25, 0), reflectance=(0, 0, 0), emission=(50,) * 3, name="lamp")
    )
    return wj.Scene(faces, name="contact_room")


@cache
def _solved():
    # min_area 1e-2: the whiteboard bottom (0.04 m2) and the leg's sides (0.02 m2) stop at once or after one split
    cfg = wj.SolverConfig(method="galerkin", basis="M3", dtype="float64", eps=1e-1, min_area=1e-2)
    return wj.solve(_contact_room(), cfg)


def _spectral_radius(sol, steps: int = 200, tail: int = 20) -> float:
    """|lambda|max of rho T on the final stored links: power iteration (float64), the mean growth of the last
    ``tail`` steps (a period-2 mode, as in the office, still gives its modulus)."""
    fr = FrozenTransport(sol)
    op = fr.op
    rho = jnp.asarray(fr._args(None, None, None)[2])
    step = jax.jit(lambda x: op._transport(x, rho))
    x = np.zeros((fr.NL, fr.n2, 3))
    x[: len(fr.leaves), 0, :] = 1.0
    x = jnp.asarray(x / np.linalg.norm(x))
    norms = []
    for _ in range(steps):
        y = step(x)
        n = float(jnp.linalg.norm(y))
        norms.append(n)
        x = y / n
    return float(np.exp(np.mean(np.log(norms[-tail:]))))


def test_contact_links_over_the_bound_are_counted_float64():
    """float64: galerkin's stats count the links over ``transport.block_bound`` per solved pass. On this scene the
    first pass's operator has contact links whose K_00 breaks the bound (ratio ~1.85, i.e. a quadrature "form factor"
    F(e->r) of ~1.85 x the largest possible), the oracle refines them away later; the final operator's spectral
    radius stays below the largest reflectance."""
    sol = _solved()
    g = sol.stats["galerkin"]
    n_solved = len(g["links_over_bound"])
    assert n_solved == len(g["links_over_bound_00"]) == len(g["over_bound_max_ratio"]) >= 2
    assert g["links_over_bound"][0] > 0 and g["links_over_bound_00"][0] > 0  # measured: 4 and 4
    assert g["over_bound_max_ratio"][0] > 1.5  # measured: 1.854
    assert g["links_over_bound"][-1] == 0 and g["over_bound_max_ratio"][-1] <= 1.0
    assert _spectral_radius(sol) < 0.8  # max rho


@pytest.mark.xfail(
    strict=True,
    reason="contact links (small emitter touching a large receiver node) get quadrature blocks over the "
    "physical bound in the first pass's operator; counted (stats['galerkin']['links_over_bound']), not yet fixed",
)
def test_no_pass_has_links_over_the_bound_float64():
    """float64: no solved pass's operator has a link over the bound (the fix: such links must take an exact rule or
    be refined before they are solved)."""
    g = _solved().stats["galerkin"]
    assert all(n == 0 for n in g["links_over_bound"]), g["links_over_bound"]
