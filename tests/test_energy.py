"""The independent energy check (wavjax.energy): exact references, closed scenes, a broken kernel, contact.

Every test states its dtype. References: Lambert's contour formula and polygon solid angles (closed forms),
closure of form factors in a closed box (they sum to one from every point).
"""

import os
import warnings

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")  # before OpenGL is imported (the gl visibility backend)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from conftest import break_transport, tol  # noqa: E402

import wavjax as wj  # noqa: E402
from wavjax import energy  # noqa: E402
from wavjax.reference.exact import ff_perpendicular_rectangles  # noqa: E402
from wavjax.scene import PointLight, Scene  # noqa: E402
from wavjax.scenes import box_faces, rectangle  # noqa: E402


def _room(rho_floor, rho=0.5, E=10.0, size=1.0):
    faces = []
    for f in box_faces((0, 0, 0), (size,) * 3, inward=True, prefix="", reflectance=(rho,) * 3):
        rho_f = (rho_floor,) * 3 if f.name == "bottom" else f.reflectance
        E_f = (E,) * 3 if f.name == "top" else f.emission
        faces.append(wj.Surface(vertices=f.vertices, reflectance=rho_f, emission=E_f, name=f.name))
    return Scene(faces, name="closed_room")


def _solve(scene, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", energy.EnergyWarning)
        return wj.solve(scene, wj.SolverConfig(**kw))


# -- closed forms (float64) -------------------------------------------------------------------------------------
def test_solid_angle_and_lambert_closed_forms_float64():
    sq = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    # a cube face from the cube's centre: 4 pi / 6
    om = energy.polygon_solid_angle(np.array([[0, 0, 1.0]]), sq)
    assert om[0] == pytest.approx(4 * np.pi / 6, rel=1e-12)
    # non-convex L-shape = square minus a quarter (fan decomposition of a simple polygon)
    L_shape = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]], float)
    p = np.array([[0.3, 0.4, 0.7]])
    sq2 = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]], float)
    quarter = np.array([[1, 1, 0], [2, 1, 0], [2, 2, 0], [1, 2, 0]], float)
    want = energy.polygon_solid_angle(p, sq2) - energy.polygon_solid_angle(p, quarter)
    assert energy.polygon_solid_angle(p, L_shape)[0] == pytest.approx(want[0], rel=1e-12)
    # perpendicular unit squares sharing an edge, from the floor: F = 0.20004 (closed form), by Gauss on Lambert
    from wavjax.quadrature import gauss_square

    st, w = gauss_square(8)
    y = np.c_[st, np.zeros(len(st))]
    wall = np.array([[0, 0, 0], [0, 0, 1], [0, 1, 1], [0, 1, 0]], float)  # x = 0, facing +x
    F = np.sum(w * energy.lambert_form_factor(y, np.array([0, 0, 1.0]), wall))
    assert F == pytest.approx(ff_perpendicular_rectangles(1.0, 1.0, 1.0), rel=2e-4)


def test_area_link_power_float64():
    """Unoccluded link powers against the closed form, over either patch subdivided (float64)."""
    from wavjax.quadrature import fine_square

    st, w = fine_square(3)
    floor = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float)
    wall = np.array([[[0, 0, 0], [0, 1, 0], [0, 0, 1]]], float)
    U = np.ones((1, 1, 3))  # radiosity 1 on a unit square: coefficient sqrt(A) * 1
    exact = ff_perpendicular_rectangles(1.0, 1.0, 1.0)
    P = energy.area_link_power(wall, floor, U, np.ones((1, len(st))), 1, st, w)
    assert P[0, 0] == pytest.approx(exact, rel=1e-4)
    # the wall in 4 x 4 pieces (the receiver-side branch for a larger emitter)
    o, u, v = wall[0]
    kids = np.array([[o + i / 4 * u + j / 4 * v, u / 4, v / 4] for i in range(4) for j in range(4)])
    P = energy.area_link_power(kids, np.repeat(floor, 16, 0), np.repeat(U, 16, 0), np.ones((16, len(st))), 1, st, w)
    assert P[:, 0].sum() == pytest.approx(exact, rel=1e-4)


# -- the check in a solve ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_grazing_point_light_delivers_its_power(dtype):
    """A point light 1e-6 above a 2 x 2 plane sends it almost exactly 2 pi I: delivered within 1 %."""
    plane = rectangle((0, 0, 0), (1, 0, 0), (0, 1, 0), reflectance=(0.5,) * 3, name="plane")
    p = np.array([0.1, 0.2, 1e-6])
    scene = Scene([plane], [PointLight(p, (1.0,) * 3, name="light")])
    sol = _solve(scene, basis="M2", eps=1e-2, min_area=1e-4, dtype=dtype)
    exact = float(energy.polygon_solid_angle(p[None], plane.vertices)[0])
    first = sol.history[0]
    assert first["delivered"][0] == pytest.approx(exact, rel=1e-2)
    assert abs(sol.stats["energy_error"][0]) < 1e-2
    assert sol.stats["energy_checked"] == 1.0


def test_closed_box_point_light_escapes_little_float64():
    """A point light at the centre of a closed box: the light's shot arrives exactly (1e-3 of its power);
    the total escaped power stays below 1e-3 of the emitted, or the solve warns."""
    faces = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=(0.5,) * 3)
    scene = Scene(faces, [PointLight((0.5, 0.5, 0.5), (1.0,) * 3)])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sol = wj.solve(scene, wj.SolverConfig(basis="M3", dtype="float64", max_shots=1))
    assert sol.history[0]["delivered"][0] == pytest.approx(4 * np.pi, rel=1e-3)
    assert sol.stats["energy_check"]["closed"]
    esc = np.max(np.abs(sol.stats["escaped_power"])) / np.max(sol.stats["emitted_power"])
    warned = any(issubclass(w.category, energy.EnergyWarning) for w in caught)
    assert esc < 1e-3 or warned


def _closed_box_point(max_shots):
    faces = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=(0.5,) * 3)
    scene = Scene(faces, [PointLight((0.5, 0.5, 0.5), (1.0,) * 3)])
    return _solve(scene, basis="M3", dtype="float64", eps=1e-2, min_area=1e-2, max_shots=max_shots)


def test_closed_box_point_light_wall_shots_deliver_their_power_float64():
    """A point light in a closed box (M3, eps 1e-2, min_area 1e-2, 4 shots): the walls' shots, whose links
    nothing occludes, deliver their power (exact link powers) and less than 1e-3 of the emitted escapes.
    Measured: wall shots 0.99933-0.99999 of their power, escaped 1.2e-4; kernel quadrature alone 0.9895-0.9912,
    2.6e-3."""
    sol = _closed_box_point(4)
    for row in sol.history[1:]:
        ratio = np.asarray(row["delivered"]) / np.asarray(row["shot_power"])
        assert np.all(np.abs(ratio - 1) < 1e-3), ratio
    em = np.max(sol.stats["emitted_power"])
    assert np.max(np.abs(sol.stats["escaped_power"])) / em < tol("float64", "closed_escape")
    assert sol.stats["energy_checked"] == 1.0
    assert np.max(np.abs(sol.stats["energy_error"])) < tol("float64", "closed_escape")


def test_furnace_m1_shots_deliver_their_power_float64():
    """M1 furnace (rho 0.9, eps 3e-2, 12 shots): links from inner emitter nodes carry the power of the leaves
    under them, so coarse and fine links of a shot add up to its power. Measured: shots 0.99973-1.00007 of
    their power, energy_error +1.4e-4 after 30 shots; with the node's own coefficients 0.9992-1.0077, +1.8e-2
    (rho 0.9 amplifies it tenfold at convergence: B 3 % high)."""
    sol = _solve(wj.scenes.furnace_box(rho=0.9), basis="M1", dtype="float64", eps=3e-2, max_shots=12)
    for row in sol.history:
        ratio = np.asarray(row["delivered"]) / np.asarray(row["shot_power"])
        assert np.all(np.abs(ratio - 1) < tol("float64", "shot_energy_exact")), (row["shot"], ratio)
    assert sol.stats["energy_checked"] == 1.0
    assert np.max(np.abs(sol.stats["energy_error"])) < tol("float64", "closed_escape")


@pytest.mark.slow  # a converged furnace: 200 shots (about 1.5 min)
def test_furnace_m1_rho09_converged_float64():
    """M1 furnace at rho 0.9 (eps 5e-2, min_area 1e-2), converged: each face's mean radiosity (its power over
    its area) is E / (1 - rho) within 1 %, the energy error below 1e-3. Measured: faces -0.21 % to -0.05 %,
    energy_error -4.2e-4; with the emitter nodes' own coefficients +9.9 % energy created (faces about +10 %).
    Pointwise M1 B is piecewise constant and not bounded this way (up to 34 % off at cell centres here)."""
    sol = _solve(wj.scenes.furnace_box(rho=0.9), basis="M1", dtype="float64", eps=5e-2, min_area=1e-2)
    assert sol.stats["converged"]
    h = sol.hierarchy
    leaves = h.leaves()
    face = np.zeros((6, 3))
    np.add.at(face, h.surface[leaves], h.power(leaves, h.B))
    area = np.array([s.area for s in sol.scene.surfaces])[:, None]
    assert np.max(np.abs(face / area / 10.0 - 1.0)) < tol("float64", "furnace_energy")
    assert np.max(np.abs(sol.stats["energy_error"])) < tol("float64", "closed_escape")


@pytest.mark.parametrize("basis", ["M1", "M2", "M3"])
def test_closed_room_dark_floor_float64(basis):
    """Closed room, ceiling emits, dark floor (rho = 1e-3): the delivered power of the first shot is the
    emitted power within 1 % (all of it arrives somewhere), and the independent check agrees."""
    sol = _solve(_room(1e-3), basis=basis, eps=1e-2, min_area=1e-3, dtype="float64", max_shots=1)
    P = np.asarray(sol.history[0]["shot_power"])
    D = np.asarray(sol.history[0]["delivered"])
    assert np.all(np.abs(D - P) <= 1e-2 * P), (D, P)
    assert sol.stats["energy_checked"] == 1.0
    assert np.max(np.abs(sol.stats["energy_error"])) < 1e-2


def test_check_catches_a_broken_kernel_float64(monkeypatch):
    """Transport perturbed by 5 %: the bookkeeping still balances, the independent check sees it and warns."""
    break_transport(monkeypatch)
    scene = _room(0.5)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sol = wj.solve(scene, wj.SolverConfig(basis="M1", eps=2.5e-2, min_area=1e-2, dtype="float64", max_shots=1))
    em = np.max(sol.stats["emitted_power"])
    assert np.max(np.abs(sol.stats["balance_residual"])) < 1e-9 * em  # the identity cannot see it
    assert np.max(sol.stats["energy_error"]) > 0.03
    assert any(issubclass(w.category, energy.EnergyWarning) for w in caught)


def test_check_unperturbed_is_quiet_float64():
    """The same room without the perturbation: energy error below 1 %, no warning (first shot)."""
    # at eps 5e-2 this shot lets 0.16 % escape and the closed-scene warning (above 0.1 %) rightly fires
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sol = wj.solve(_room(0.5), wj.SolverConfig(basis="M1", eps=2.5e-2, min_area=1e-2, dtype="float64", max_shots=1))
    assert np.max(np.abs(sol.stats["energy_error"])) < 1e-2
    assert not any(issubclass(w.category, energy.EnergyWarning) for w in caught)


# -- contact shadows ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("vis", ["ray", "gl"])
@pytest.mark.parametrize(
    "gap,facing", [(0.0, "down"), (1e-6, "up"), (1e-6, "down"), (1e-4, "up"), (1e-2, "up"), (1e-2, "down")]
)
def test_plate_on_floor_casts_contact_shadow_float64(gap, facing, vis):
    """A black plate lying on the floor (gap 0 ... 1e-2): the floor under it gets no direct light (ray, gl).
    At gap 0 the plate faces the floor (its underside lies on it); one facing up at gap 0 is a coincident
    surface, not an occluder (next test)."""
    floor = rectangle((0, 0, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.5,) * 3, name="floor")
    u, v = ((0.5, 0, 0), (0, 0.4, 0)) if facing == "up" else ((0, 0.4, 0), (0.5, 0, 0))
    plate = rectangle((0.3, 0.2, gap), u, v, reflectance=(0,) * 3, name="plate")
    assert plate.normal[2] == (1.0 if facing == "up" else -1.0)
    scene = Scene([floor, plate], [PointLight((0.2, 0.1, 2.0), (10.0,) * 3, name="light")])
    sol = _solve(scene, basis="M2", visibility=vis, dtype="float64")
    s, t = np.meshgrid(np.linspace(0.0, 0.6, 7), np.linspace(0.0, 0.4, 5))
    pts = np.c_[s.ravel(), t.ravel(), np.zeros(s.size)]
    B = sol.radiosity(pts, "floor")[:, 0]
    B_lit = 0.5 * 10.0 * 2.0 / (0.05 + 4.0) ** 1.5  # rho I h / r^3 under the light
    assert np.max(B) <= 1e-3 * B_lit


@pytest.mark.parametrize("vis", ["ray", "gl"])
def test_plate_facing_up_at_gap_0_is_no_occluder_float64(vis):
    """A grey plate lying in the floor's plane and facing up (gap 0) shades neither the floor nor itself: the
    segment to the light only touches its plane at the end, as the exact reference says (reference.exact) and
    the exact backend solves (a coincident surface is not a contact occluder)."""
    floor = rectangle((0, 0, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.5,) * 3, name="floor")
    plate = rectangle((0.3, 0.2, 0.0), (0.5, 0, 0), (0, 0.4, 0), reflectance=(0.5,) * 3, name="plate")
    scene = Scene([floor, plate], [PointLight((0.2, 0.1, 2.0), (10.0,) * 3, name="light")])
    s, t = np.meshgrid(np.linspace(0.35, 0.75, 5), np.linspace(0.25, 0.55, 4))
    pts = np.c_[s.ravel(), t.ravel(), np.zeros(s.size)]
    got = _solve(scene, basis="M2", visibility=vis, dtype="float64", max_shots=1)
    want = _solve(scene, basis="M2", visibility="exact", dtype="float64", max_shots=1)
    for name in ("floor", "plate"):
        b, b_ex = got.radiosity(pts, name)[:, 0], want.radiosity(pts, name)[:, 0]
        assert np.min(b_ex) > 0.5  # lit: rho I h / r^3 is about 1.2 there
        np.testing.assert_allclose(b, b_ex, rtol=1e-6, err_msg=name)
