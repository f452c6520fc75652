"""Discontinuity meshing inside the solver [HA04 3.2]: against the exact direct light, float64."""

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax.hierarchy import SplitKind
from wavjax.reference.exact import exact_direct_radiosity
from wavjax.scenes import cube_rgb, figure2_area, figure2_point

SETTINGS = dict(basis="M3", eps=3e-3, min_area=1e-3, dtype="float64")


def _floor_error(scene, sol, pts, ref):
    B = sol.radiosity(pts, "floor")
    return float(np.sqrt(np.sum((B - ref) ** 2) / np.sum(ref**2)))


@pytest.fixture(scope="module")
def figure2_runs():
    out = {}
    for name, scene in (("point", figure2_point()), ("area", figure2_area())):
        runs = {d: wj.solve(scene, wj.SolverConfig(discontinuities=d, **SETTINGS)) for d in (False, True)}
        pts = runs[False].surface_points("floor", 64)
        ref = exact_direct_radiosity(scene, "floor", pts)
        out[name] = {d: (r, _floor_error(scene, r, pts, ref)) for d, r in runs.items()}
    return out


def test_figure2a_point_light_fewer_patches_and_no_larger_error(figure2_runs):
    (plain, e_plain), (disc, e_disc) = figure2_runs["point"][False], figure2_runs["point"][True]
    assert disc.stats["discontinuities"]["introduced"] > 0
    assert e_disc <= e_plain, (e_disc, e_plain)
    assert 5 * disc.stats["patches"] <= plain.stats["patches"], (disc.stats["patches"], plain.stats["patches"])


def test_figure2b_area_light_no_larger_error_no_more_patches(figure2_runs):
    (plain, e_plain), (disc, e_disc) = figure2_runs["area"][False], figure2_runs["area"][True]
    assert disc.stats["discontinuities"]["introduced"] > 0
    assert e_disc <= e_plain, (e_disc, e_plain)
    assert disc.stats["patches"] <= plain.stats["patches"]
    assert disc.stats["links"] < plain.stats["links"]


def test_special_matrices_are_counted_in_memory(figure2_runs):
    disc = figure2_runs["area"][True][0]
    h = disc.hierarchy
    assert disc.stats["discontinuities"]["special_bytes"] == h.special_bytes > 0
    assert disc.stats["memory_bytes"] == h.memory_bytes()


CUBE_DM = dict(basis="M3", eps=1e-2, discontinuities=True, dtype="float64")


@pytest.fixture(scope="module")
def cube_dm():
    """``cube_dm(lights)``: cube_rgb's DM solve (CUBE_DM), once per module for the tests that read it."""
    done = {}

    def get(lights):
        if lights not in done:
            done[lights] = wj.solve(cube_rgb(lights), wj.SolverConfig(**CUBE_DM))
        return done[lights]

    return get


def test_discontinuity_work_skipped_where_nothing_occludes():
    sol = wj.solve(wj.scenes.furnace_box(rho=0.5), wj.SolverConfig(basis="M2", discontinuities=True, dtype="float64"))
    d = sol.stats["discontinuities"]
    assert d["computed"] == 0 and d["introduced"] == 0 and d["two_oracle_tests"] == 0


@pytest.mark.parametrize("lights", ["point", "area"])
def test_three_coloured_lights_intersecting_discontinuities(lights, cube_dm):
    scene = cube_rgb(lights)
    sol = cube_dm(lights)
    h = sol.hierarchy
    d = sol.stats["discontinuities"]
    assert d["introduced"] >= 3
    # a piece cut again by another light's boundary [HA04 3.2.5]
    piece = h.kind[: h.size] == SplitKind.PIECE
    recut = [i for i in range(h.size) if piece[i] and piece[h.parent[i]]]
    assert recut
    # against a finer regular solve (full global illumination: the cube reflects light onto the floor)
    fine = wj.solve(scene, wj.SolverConfig(basis="M3", eps=1e-3, min_area=1e-4, dtype="float64"))
    plain = wj.solve(scene, wj.SolverConfig(basis="M3", eps=1e-2, dtype="float64"))
    pts = fine.surface_points("floor", 40)
    ref = fine.radiosity(pts, "floor")
    B = sol.radiosity(pts, "floor")
    assert np.all(np.isfinite(B))
    err = lambda b: np.sqrt(np.sum((b - ref) ** 2) / np.sum(ref**2))  # noqa: E731
    # measured: point 0.20 vs 0.26 regular, area 0.0572 vs 0.0567; 10 % slack covers the area case's tie
    assert err(B) <= 1.1 * err(plain.radiosity(pts, "floor")), (err(B), err(plain.radiosity(pts, "floor")))
    em = np.array(sol.stats["emitted_power"])
    # power is integrated exactly over the pieces (support moments); the special push-pull projects
    # across pieces, measured residual 2e-6 of the emitted power
    assert np.all(np.abs(np.array(sol.stats["balance_residual"])) <= tol("float64", "dm_balance") * em)


def test_pieces_stay_valid_and_the_display_covers_every_surface(tmp_path):
    """float32 solve (geometry float64): three area lights cut pieces again and again.

    At these settings pieces once came out self-intersecting (a pinched outline crossed by rounding in
    the map to the piece's own (s, t)), save/load rounded supports to 6 decimals, and the render failed
    in GEOS. Now: every support is valid, survives save/load bit for bit, and the display triangles of
    each surface sum to its area (1e-9 relative: nothing lost, nothing drawn twice)."""
    from wavjax.display.gl import patch_triangles
    from wavjax.render import patch_set

    scene = cube_rgb("area")
    sol = wj.solve(scene, wj.SolverConfig(basis="M3", eps=2e-3, min_area=5e-4, discontinuities=True))
    h = sol.hierarchy
    assert sol.stats["discontinuities"]["introduced"] >= 10
    assert all(s is None or s.is_valid for s in h.support)
    back = wj.Solution.load(sol.save(tmp_path / "cube"))
    assert [None if s is None else s.wkb for s in back.hierarchy.support] == [
        None if s is None else s.wkb for s in h.support
    ]
    patches = patch_set(sol)
    pid, _, st = patch_triangles(patches)
    world = patches.origin[pid] + st[:, :1] * patches.u[pid] + st[:, 1:] * patches.v[pid]
    a, b, c = world[0::3], world[1::3], world[2::3]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    per_surface = np.bincount(patches.surface_id[pid[0::3]], weights=area, minlength=len(scene.surfaces))
    np.testing.assert_allclose(per_surface, [s.area for s in scene.surfaces], rtol=tol("float64", "mesh_area"))
    img = wj.render(
        sol, {"position": [6.0, -2.0, 4.0], "look_at": [2.0, 2.0, 0.4], "up": [0, 0, 1], "fov": 45.0}, 64, 48
    )
    assert np.isfinite(img).all() and img.max() > 0


def test_a_lamp_box_does_not_shadow_its_own_light():
    """float64: a lamp modelled as a box whose bottom face emits, over a floor with a cube. The lamp's faces
    are one small solid, so its other faces join the occluders of the discontinuity splits (the emitting
    face itself is left out); none of them may darken the floor: with discontinuities it agrees with the
    regular solve, and right under the lamp it is lit."""
    from dataclasses import replace

    from wavjax.scenes import _floor, box_faces

    lamp = box_faces((1.8, 1.8, 2.0), (2.2, 2.2, 2.2), inward=False, prefix="lamp_", reflectance=(0.5,) * 3)
    lamp = [replace(f, emission=np.full(3, 50.0)) if f.name == "lamp_bottom" else f for f in lamp]
    cube = box_faces((1.2, 1.2, 0.0), (1.6, 1.6, 0.4), inward=False, prefix="cube_", reflectance=(0.5,) * 3,
                     skip=("bottom",))  # fmt: skip
    scene = wj.Scene([_floor()] + lamp + cube)
    cfg = dict(basis="M3", eps=1e-2, min_area=1e-3, dtype="float64", max_shots=1)
    dm = wj.solve(scene, wj.SolverConfig(discontinuities=True, **cfg))
    plain = wj.solve(scene, wj.SolverConfig(**cfg))
    assert dm.stats["discontinuities"]["introduced"] >= 1
    pts = plain.surface_points("floor", 32)
    B, ref = dm.radiosity(pts, "floor"), plain.radiosity(pts, "floor")
    under = np.linalg.norm(pts[:, :2] - 2.0, axis=1) < 0.3  # right under the lamp: lit, nothing between
    assert np.all(B[under] > 0.5 * ref[under])
    assert np.sqrt(np.sum((B - ref) ** 2) / np.sum(ref**2)) < 0.1


def test_area_light_pieces_known_lit_or_umbra_make_no_visibility_query(figure2_runs):
    """[HA04 4.3], float64: with discontinuity meshing, patches wholly lit or in the umbra are answered
    without a query, and the area-light solve queries no more points than the regular one."""
    plain, disc = figure2_runs["area"][False][0], figure2_runs["area"][True][0]
    v_plain, v_disc = plain.stats["visibility"], disc.stats["visibility"]
    assert v_disc["known_points"] > 0 and v_plain["known_points"] == 0
    assert v_disc["queried_points"] == v_disc["points"] - v_disc["culled_points"] - v_disc["known_points"]
    assert v_disc["queried_points"] <= v_plain["queried_points"]


def test_known_sides_give_the_solution_the_queries_give(monkeypatch, cube_dm):
    """float64, three area lights over a cube: answering known pieces without a query changes nothing
    (the shadow regions are exact: V = 1 outside the shadow, V = 0 in an EEE-free umbra)."""
    from wavjax.discontinuity.driver import DiscontinuityDriver

    scene = cube_rgb("area")
    cfg = wj.SolverConfig(**CUBE_DM)
    known = cube_dm("area")  # solved before the patch below
    monkeypatch.setattr(DiscontinuityDriver, "known_sides", lambda self, *a: None)
    queried = wj.solve(scene, cfg)
    pts = known.surface_points("floor", 40)
    assert known.stats["visibility"]["known_points"] > 0.3 * known.stats["visibility"]["points"]
    assert queried.stats["visibility"]["known_points"] == 0
    assert known.stats["visibility"]["queried_points"] < 0.7 * queried.stats["visibility"]["queried_points"]
    assert known.stats["leaves"] == queried.stats["leaves"]
    np.testing.assert_allclose(
        known.radiosity(pts, "floor"), queried.radiosity(pts, "floor"), rtol=0, atol=tol("float64", "known_sides")
    )


def _box_two_lights(rho_red: float):
    """A 4 m floor of reflectance (rho_red, 0.5, 0.5), a unit box on it and two 0.3 m square area lights,
    red and green, 3 m up (two of the [HA04] Figure 5 lights)."""
    from wavjax.scenes import box_faces, rectangle

    floor = rectangle((2, 2, 0), (2, 0, 0), (0, 2, 0), reflectance=(rho_red, 0.5, 0.5), name="floor")
    box = box_faces((1.5, 1.5, 0), (2.5, 2.5, 1), inward=False, prefix="box_", reflectance=(0.6,) * 3, skip=("bottom",))
    lights = [
        rectangle((2.0, 3.2, 3.0), (0, 0.15, 0), (0.15, 0, 0), reflectance=0.0, emission=(100, 0, 0), name="red"),
        rectangle((0.961, 1.4, 3.0), (0, 0.15, 0), (0.15, 0, 0), reflectance=0.0, emission=(0, 100, 0), name="green"),
    ]
    return wj.Scene([floor, *box, *lights])


@pytest.mark.slow
@pytest.mark.parametrize("dm", [False, True])
def test_floor_radiosity_is_smooth_in_the_reflectance(dm):
    """float64, M3, eps 5e-3, min_area 2e-3: the floor's radiosity summed over a grid, per unit of its
    reflectance (red: S / rho_red; green, whose reflectance stays 0.5: S), re-solved at 21 red reflectances
    from 0.40 to 0.60, changes by at most 1 % between neighbours: no refinement decision flips a whole
    region of the mesh."""
    g = (np.arange(32) + 0.5) / 32 * 4.0
    pts = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    pts = np.c_[pts, np.zeros(len(pts))]
    rhos = np.linspace(0.40, 0.60, 21)
    cfg = wj.SolverConfig(basis="M3", eps=5e-3, min_area=2e-3, dtype="float64", discontinuities=dm)
    S = np.array([wj.solve(_box_two_lights(r), cfg).radiosity(pts, "floor").sum(axis=0) for r in rhos])
    per_rho = np.c_[S[:, 0] / rhos, S[:, 1]]
    steps = np.abs(np.diff(per_rho, axis=0)) / per_rho[:-1]
    assert np.all(steps <= 0.01), (steps.max(axis=0), np.argmax(steps, axis=0))


def test_point_light_pieces_are_known_lit_or_umbra(figure2_runs):
    """[HA04 4.3], float64: a point light's umbra is its whole shadow, so every discontinuity piece of the
    floor (and every leaf under one) is known lit or dark, and the DM solve queries fewer points than the
    regular one."""
    plain, disc = figure2_runs["point"][False][0], figure2_runs["point"][True][0]
    h = disc.hierarchy
    leaves = [int(n) for n in h.leaves() if h.surface[n] == 0 and h.support_kind(int(n)) == "piece"]
    assert leaves
    sides = [h.known.get(n, ()) for n in leaves]
    assert all(any(k == ("light", 0) and s in (0.0, 1.0) for k, _, s in side) for side in sides), sides
    assert {s for side in sides for _, _, s in side} == {0.0, 1.0}
    assert disc.stats["visibility"]["queried_points"] < plain.stats["visibility"]["queried_points"]


def _eee_band_scene():
    """A floor, one area light, two separate occluders at different heights: the floor's shadow holds an EEE band."""
    from wavjax.discontinuity import shadow_regions
    from wavjax.geometry import surface_parallelogram
    from wavjax.scenes import rectangle

    c, s = np.cos(np.pi / 5), np.sin(np.pi / 5)
    floor = rectangle((2, 2, 0), (2, 0, 0), (0, 2, 0), reflectance=0.5, name="floor")
    low = rectangle((1.8, 2.0, 1.0), (0.45, 0, 0), (0, 0.45, 0), reflectance=0.5, name="low")
    high = rectangle((2.4, 2.3, 1.6), (0.35 * c, 0.35 * s, 0), (-0.35 * s, 0.35 * c, 0), reflectance=0.5, name="high")
    light = rectangle((2.1, 2.1, 3.0), (0, 0.3, 0), (0.3, 0, 0), reflectance=0.0, emission=(50, 50, 50), name="light")
    band = shadow_regions(
        surface_parallelogram(floor)[0], light.vertices, [low.vertices, high.vertices], refine_eee=False
    )
    assert band.n_eee >= 1  # the scene has what the shortcuts are for
    return wj.Scene([floor, low, high, light])


def test_patches_wholly_in_the_penumbra_of_an_eee_band_skip_their_own_regions(monkeypatch):
    """float64, one area light over two separate occluders at different heights (an EEE band on the floor):
    a split candidate lying wholly outside the shadow, or inside it and clear of U_sup, is discarded without
    the patch's own (EEE-refined) regions, and the mesh and B are the same to the bit as with those regions."""
    from wavjax.discontinuity import driver
    from wavjax.discontinuity.driver import DiscontinuityDriver

    scene = _eee_band_scene()
    cfg = wj.SolverConfig(basis="M3", dtype="float64", discontinuities=True, visibility="ray", eps=2e-3, min_area=5e-3)
    fired = []
    monkeypatch.setattr(driver, "SHADOW_ONLY", False)  # this shortcut alone (SHADOW_ONLY: the next test)
    check = DiscontinuityDriver._wholly_penumbra_or_lit
    monkeypatch.setattr(
        DiscontinuityDriver, "_wholly_penumbra_or_lit", lambda self, *a: fired.append(check(self, *a)) or fired[-1]
    )
    new = wj.solve(scene, cfg)
    monkeypatch.setattr(DiscontinuityDriver, "_wholly_penumbra_or_lit", lambda self, *a: False)
    old = wj.solve(scene, cfg)
    assert any(fired) and new.stats["discontinuities"]["computed"] < old.stats["discontinuities"]["computed"]
    assert new.stats["discontinuities"]["introduced"] == old.stats["discontinuities"]["introduced"] > 0
    ho, hn = old.hierarchy, new.hierarchy
    assert ho.size == hn.size
    for f in ("origin", "u", "v", "m_q", "m_t", "moment", "B"):
        np.testing.assert_array_equal(getattr(hn, f)[: hn.size], getattr(ho, f)[: ho.size])


def _split_of(found, patch, max_vertices):
    """``_split_along_shadow``'s choice of region and split for found = (regions, shadow) or None: (along the
    umbra?, the split) or None."""
    from wavjax.discontinuity.split import split_patch

    if found is None:
        return None
    regions, shadow = found
    for region in [regions.umbra, shadow] if regions.umbra_exact else [shadow]:
        if not region.is_empty:
            split = split_patch(patch, region, max_vertices=max_vertices)
            if split is not None and not any(len(p.interiors) for p in split.pieces):
                return region is regions.umbra, split
    return None


def _assert_same_splits_and_radiosity(compared, new, old, scene):
    """A driver shortcut's solve (new) against the path it skips (old): at every firing the two (own, shortcut)
    splits of ``compared`` are both or neither, along the shadow (the umbra cannot meet the patch), with the same
    sides and pieces within 1e-12 of the patch's area; fewer regions computed (the check's own regions, computed
    beside the shortcut, count in the new solve's), the same splits introduced, the same node count, and B within
    1e-12 of max B at 500 random points per surface (not a 2^-n grid: points on leaf borders pick either side's
    polynomial by rounding)."""
    from shapely import symmetric_difference

    from wavjax.geometry import surface_parallelogram

    for a, b in compared:
        assert (a is None) == (b is None)
        if a is not None:
            assert a[0] is b[0] is False
            assert a[1].inside == b[1].inside and len(a[1].pieces) == len(b[1].pieces)
            for p, q in zip(a[1].pieces, b[1].pieces, strict=True):
                assert symmetric_difference(p, q).area <= 1e-12
    dn, do = new.stats["discontinuities"], old.stats["discontinuities"]
    assert dn["computed"] - len(compared) < do["computed"] and dn["introduced"] == do["introduced"] > 0
    assert new.hierarchy.size == old.hierarchy.size
    rng = np.random.default_rng(0)
    for i, surf in enumerate(scene.surfaces):
        st = rng.uniform(0.01, 0.99, (500, 2))
        x = surface_parallelogram(surf)[0].point(st[:, 0], st[:, 1])
        Bo, Bn = old.radiosity(x, i, clamp=True), new.radiosity(x, i, clamp=True)
        np.testing.assert_allclose(Bn, Bo, rtol=0, atol=1e-12 * float(np.abs(Bo).max()))


def test_patches_clear_of_an_eee_bands_umbra_split_along_the_surfaces_shadow(monkeypatch):
    """float64, the EEE-band scene: a split candidate that crosses the shadow clear of U_sup is split along the
    surface's mapped shadow (``driver.SHADOW_ONLY``), without the patch's own EEE-refined regions. At every such
    candidate the split the own regions give (the old path, computed beside it) is the same: both split or
    neither, the same pieces' sides, each piece within 1e-12 of the patch's area (rounding of the affine map);
    fewer regions computed, the same splits introduced, the same node count, and B within 1e-12 of max B at 500
    random points per surface (measured 5e-16: the pieces' parallelograms may start at another corner)."""
    from wavjax.discontinuity import driver
    from wavjax.discontinuity.driver import DiscontinuityDriver

    compared = []
    shortcut = DiscontinuityDriver._clear_of_umbra_sup

    def checked(self, shooter, e, r, light, patch):
        out = shortcut(self, shooter, e, r, light, patch)
        if out is not None:
            own = self._regions_on(shooter, False, e, r, light, mapped=False)
            compared.append(
                (_split_of(own, patch, self.cfg.max_vertices), _split_of(out, patch, self.cfg.max_vertices))
            )
        return out

    scene = _eee_band_scene()
    cfg = wj.SolverConfig(basis="M3", dtype="float64", discontinuities=True, visibility="ray", eps=2e-3, min_area=5e-3)
    monkeypatch.setattr(DiscontinuityDriver, "_clear_of_umbra_sup", checked)
    new = wj.solve(scene, cfg)
    monkeypatch.setattr(driver, "SHADOW_ONLY", False)
    old = wj.solve(scene, cfg)
    splits = [(a, b) for a, b in compared if a is not None or b is not None]
    assert len(splits) >= 1  # the shortcut split something here
    _assert_same_splits_and_radiosity(compared, new, old, scene)


@pytest.mark.parametrize("max_work", [90, 250])
def test_patches_whose_umbra_refinement_would_stop_split_along_the_surfaces_shadow(monkeypatch, max_work):
    """float64, the EEE-band scene with a small MAX_UMBRA_WORK: a split candidate meeting U_sup whose own EEE
    refinement is predicted to stop before testing a point (``driver.PREDICT_STOP``: the surface's band on the patch
    and the pieces whose shadow meets it, ``events.umbra_work_ahead``) is split along the surface's mapped shadow.
    At every firing the patch's own regions (computed beside it) have their refinement stopped (umbra_exact False)
    and give the same split: both or neither, the same sides, pieces within 1e-12 of the patch's area; the solve
    computes fewer regions than with PREDICT_STOP off, introduces the same splits, has the same node count, and B
    within 1e-12 of max B at 500 random points per surface."""
    import shapely

    from wavjax.discontinuity import driver
    from wavjax.discontinuity.driver import DiscontinuityDriver

    compared, own_exact = [], []
    predict = DiscontinuityDriver._refinement_stops

    def checked(self, shooter, e, r, light):
        out = predict(self, shooter, e, r, light)
        if out:
            h = self.h
            patch = h.support[r] if h.support[r] is not None else shapely.box(0, 0, 1, 1)
            own = self._regions_on(shooter, False, e, r, light, mapped=False)
            mapped = self._mapped(self._surface_regions(shooter, False, e, int(h.surface[r]), light), r)
            own_exact.append(own[0].umbra_exact)
            mv = self.cfg.max_vertices
            compared.append((_split_of(own, patch, mv), _split_of(mapped, patch, mv)))
        return out

    scene = _eee_band_scene()
    cfg = wj.SolverConfig(basis="M3", dtype="float64", discontinuities=True, visibility="ray", eps=2e-3, min_area=5e-3)
    monkeypatch.setattr(driver, "MAX_UMBRA_WORK", max_work)
    monkeypatch.setattr(DiscontinuityDriver, "_refinement_stops", checked)
    new = wj.solve(scene, cfg)
    monkeypatch.setattr(driver, "PREDICT_STOP", False)
    old = wj.solve(scene, cfg)
    assert len(compared) >= 1 and not any(own_exact)  # it fired, and every own refinement it skipped would stop
    _assert_same_splits_and_radiosity(compared, new, old, scene)
