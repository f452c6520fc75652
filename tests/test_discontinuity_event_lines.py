"""EV / VE event lines inside area-light penumbrae (discontinuity.event_lines), float64.

The lines are checked against the exact irradiance (wavjax.reference.exact, clipping plus Lambert's formula) by
finite differences: across a line a derivative of the irradiance jumps, along it (and across no line) nothing
does. A solve that splits along them converges and conserves energy.
"""

import numpy as np
import pytest
import shapely
from conftest import tol

import wavjax as wj
from wavjax.discontinuity import shadow_regions
from wavjax.discontinuity.event_lines import event_lines, event_segments
from wavjax.geometry import Parallelogram
from wavjax.hierarchy import SplitKind
from wavjax.reference.exact import direct_irradiance_area, exact_direct_radiosity
from wavjax.scenes import figure2_area

H = 2e-3  # finite-difference step, m (the floor is 4 m wide: 5e-4 in (s, t))
UP = np.array([0.0, 0.0, 1.0])


def _setup(angle):
    floor, occ, light = figure2_area(angle=angle).surfaces
    v = floor.vertices
    par = Parallelogram(v[0], v[1] - v[0], v[3] - v[0])
    regions = shadow_regions(par, light.vertices, [occ.vertices])
    lines = event_lines(par, light.vertices, [occ.vertices], regions.penumbra)
    return par, light.vertices, [occ.vertices], regions, lines


def _one_sided(par, light, occ, x, d):
    """First and second derivatives of the exact irradiance at x along unit d, from each side (a quadratic
    through 4 points on each side): (g-, g+, c-, c+)."""
    k = np.arange(-3, 4)
    E = direct_irradiance_area(x + (k * H)[:, None] * d, UP, light, 40.0, occ)
    lo = np.polyfit(k[:4] * H, E[:4], 2)
    hi = np.polyfit(k[3:] * H, E[3:], 2)
    return lo[1], hi[1], 2 * lo[0], 2 * hi[0]


def _frame(par, line, f):
    xy = np.asarray(line.coords)
    a, b = par.point(*xy[0]), par.point(*xy[-1])
    t = (b - a) / np.linalg.norm(b - a)
    return a + f * (b - a), t, np.cross(UP, t)


def _far_from(par, regions, lines, rng, n, gap=0.01):
    pen = regions.penumbra
    out = []
    while len(out) < n:
        st = rng.uniform(0.0, 1.0, 2)
        p = shapely.Point(st)
        if pen.contains(p) and pen.boundary.distance(p) > gap and min(line.distance(p) for line in lines) > gap:
            out.append(par.point(*st))
    return out


def test_turned_occluder_lines_are_where_the_second_derivative_jumps_float64():
    """Occluder turned 25 deg (no edge parallel to a light edge): the irradiance is C1 across each line, its
    second derivative across jumps; along the line and across no line it is continuous (to O(H))."""
    par, light, occ, regions, lines = _setup(25.0)
    assert len(lines) >= 16
    kinds = {k for k, _ in event_segments(par, light, occ)}
    assert kinds == {"EV", "VE"}
    jumps, along, grads, d1 = [], [], [], []
    for line in lines:
        x, t, n = _frame(par, line, 0.5)
        g_lo, g_hi, c_lo, c_hi = _one_sided(par, light, occ, x, n)
        jumps.append(abs(c_hi - c_lo))
        d1.append(abs(g_hi - g_lo))
        grads.append(max(abs(g_lo), abs(g_hi), 1e-3))
        _, _, a_lo, a_hi = _one_sided(par, light, occ, x, t)
        along.append(abs(a_hi - a_lo))
    rng = np.random.default_rng(1)
    control = []
    for x in _far_from(par, regions, lines, rng, 12):
        for d in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])):
            _, _, c_lo, c_hi = _one_sided(par, light, occ, x, d)
            control.append(abs(c_hi - c_lo))
    jumps, along, control = np.array(jumps), np.array(along), np.array(control)
    # measured: jumps 3.6 .. 6.4 (m^-2 in irradiance units), control and along <= 0.11, first derivative's
    # jump <= 7e-5 of the gradient's scale 1e-2 .. 1 (C1: what is left is the O(H) error of the one-sided fits)
    assert jumps.min() > 20 * max(control.max(), along.max()), (jumps.min(), control.max(), along.max())
    assert np.all(np.array(d1) <= 1e-3 * np.maximum(np.array(grads), 1.0)), max(d1)


def test_aligned_occluder_lines_are_where_the_gradient_jumps_float64():
    """Occluder edges parallel to the light's (angle 0): the EV lines are where the gradient itself jumps."""
    par, light, occ, regions, lines = _setup(0.0)
    assert len(lines) >= 4
    d1, control = [], []
    for line in lines:
        for f in (0.25, 0.5, 0.75):
            x, t, n = _frame(par, line, f)
            g_lo, g_hi, _, _ = _one_sided(par, light, occ, x, n)
            d1.append(abs(g_hi - g_lo))
    for x in _far_from(par, regions, lines, np.random.default_rng(2), 12):
        for d in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])):
            g_lo, g_hi, _, _ = _one_sided(par, light, occ, x, d)
            control.append(abs(g_hi - g_lo))
    # measured: gradient jumps 0.42 on every line, control <= 1e-6
    assert min(d1) > 1e3 * max(control), (min(d1), max(control))


def test_lines_lie_strictly_inside_the_penumbra_float64():
    """Two occluders (the second a non-convex L, taken by its own edges): every line point is in the penumbra,
    none in the umbra or outside the shadow, none along the penumbra's boundary."""
    floor, occ, light = figure2_area().surfaces
    v = floor.vertices
    par = Parallelogram(v[0], v[1] - v[0], v[3] - v[0])
    ell = np.array([[0.5, 0.5], [1.2, 0.5], [1.2, 0.8], [0.8, 0.8], [0.8, 1.3], [0.5, 1.3]])
    ell = np.c_[ell, np.full(len(ell), 0.6)]
    occs = [occ.vertices, ell]
    regions = shadow_regions(par, light.vertices, occs)
    lines = event_lines(par, light.vertices, occs, regions.penumbra)
    assert len(lines) > 16
    pts = np.concatenate([np.asarray(line.interpolate(np.linspace(0.02, 0.98, 9), normalized=True)) for line in lines])
    pts = shapely.points(np.array([[p.x, p.y] for p in pts]))
    assert np.all(shapely.covers(regions.penumbra, pts))
    assert not np.any(shapely.contains(regions.umbra, pts))
    assert np.all(shapely.distance(regions.penumbra.boundary, pts) > 1e-9)


def test_event_lines_reject_bad_input():
    floor, occ, light = figure2_area().surfaces
    v = floor.vertices
    par = Parallelogram(v[0], v[1] - v[0], v[3] - v[0])
    with pytest.raises(ValueError, match="light"):
        event_segments(par, light.vertices - np.array([0, 0, 3.0]), [occ.vertices])  # behind the floor
    with pytest.raises(ValueError, match="light"):
        event_segments(par, light.vertices[::-1], [occ.vertices])  # facing up, away from the floor
    with pytest.raises(ValueError, match=r"occluders\[0\]"):
        event_segments(par, light.vertices, [np.array([[0, 0, 1.0], [1, 0, np.nan], [0, 1, 1.0]])])
    with pytest.raises(ValueError, match="receiver"):
        event_segments("floor", light.vertices, [occ.vertices])
    with pytest.raises(ValueError, match="penumbra"):
        event_lines(par, light.vertices, [occ.vertices], [])


def test_occluder_parts_outside_the_slab_project_nothing_float64():
    """An occluder above the light, or below the floor, has no event line; one crossing the floor keeps only its
    part above it."""
    floor, occ, light = figure2_area().surfaces
    v = floor.vertices
    par = Parallelogram(v[0], v[1] - v[0], v[3] - v[0])
    assert event_segments(par, light.vertices, [occ.vertices + np.array([0, 0, 1.5])]) == []
    assert event_segments(par, light.vertices, [occ.vertices - np.array([0, 0, 1.5])]) == []
    wall = np.array([[1.0, 1.0, -0.5], [1.5, 1.0, -0.5], [1.5, 1.0, 0.5], [1.0, 1.0, 0.5]])
    segs = event_segments(par, light.vertices, [wall])
    assert segs and all(np.all(np.isfinite(s)) for _, s in segs)


@pytest.fixture(scope="module")
def event_solves():
    """figure2_area, exact visibility, M3 + DM without and with event lines; the event splits' children kept."""
    from wavjax.discontinuity.driver import DiscontinuityDriver

    scene = figure2_area()
    base = dict(basis="M3", eps=1e-4, min_area=1e-5, visibility="exact", dtype="float64", discontinuities=True)
    introduce = DiscontinuityDriver._introduce
    event_kids = []

    def recording(self, r, split, sides):
        kids = introduce(self, r, split, sides)
        if sides is None and kids is not None:
            event_kids.extend(int(k) for k in kids)
        return kids

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(DiscontinuityDriver, "_introduce", recording)
        runs = {ev: wj.solve(scene, wj.SolverConfig(dm_event_lines=ev, **base)) for ev in (False, True)}
    pts = runs[False].surface_points("floor", 64)
    ref = exact_direct_radiosity(scene, "floor", pts)
    err = {ev: float(np.linalg.norm(r.radiosity(pts, "floor") - ref) / np.linalg.norm(ref)) for ev, r in runs.items()}
    return runs, err, event_kids


def test_solve_with_event_lines_converges_and_conserves_energy_float64(event_solves):
    runs, err, kids = event_solves
    sol = runs[True]
    d = sol.stats["discontinuities"]
    assert d["event_splits"] > 0 and runs[False].stats["discontinuities"]["event_splits"] == 0
    assert len(kids) >= 2 * d["event_splits"]
    # measured (eps 1e-4): 0.144 % with event lines, 0.144 % without; the exact direct light is the reference
    assert err[True] <= 1.25 * err[False] and err[True] <= 2e-3, err
    em = np.array(sol.stats["emitted_power"])
    assert np.all(np.abs(np.array(sol.stats["balance_residual"])) <= tol("float64", "dm_balance") * em)
    # the independent energy check (exact point-polygon power for the light's shot, Monte Carlo for the others):
    # within 3 of its standard errors, and equal to that of the solve without event lines (measured -0.433 % both,
    # standard error 0.39 %: the Monte Carlo part, not the mesh)
    e_ev, e_dm = np.array(sol.stats["energy_error"]), np.array(runs[False].stats["energy_error"])
    assert np.all(np.abs(e_ev) <= 3 * np.array(sol.stats["energy_check"]["mc_stderr"])), e_ev
    assert np.all(np.abs(e_ev - e_dm) <= 1e-4), (e_ev, e_dm)


def test_event_line_pieces_fill_their_parallelograms_and_record_no_side_float64(event_solves):
    """An event split's pieces are whole parallelograms (no overhang reaching across the line) and record no
    known side (both sides see part of the light)."""
    runs, _, kids = event_solves
    h = runs[True].hierarchy
    assert kids
    assert all(h.support[k] is None for k in kids)
    assert not any(k in h.known for k in kids)


@pytest.fixture(scope="module")
def overhang_solves():
    """figure2_area, exact visibility, M3 + DM + event lines with pieces that overhang their parallelograms
    (``driver.EVENT_WHOLE = False``), their samples beyond the support kept (``EVENT_SMOOTH``, and then on
    parallelograms flush with their cut: ``EVENT_FLUSH``) or moved inside (on their smallest parallelograms)."""
    from wavjax.discontinuity import driver
    from wavjax.solver import METHODS

    scene = figure2_area()
    cfg = wj.SolverConfig(
        basis="M3", eps=1e-4, min_area=1e-5, visibility="exact", dtype="float64", discontinuities=True,
        dm_event_lines=True,
    )  # fmt: skip
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(driver, "EVENT_WHOLE", False)
        for smooth in (True, False):
            mp.setattr(driver, "EVENT_SMOOTH", smooth)
            solver = METHODS["shooting"](scene, cfg)
            sol = solver.run()
            pts = sol.surface_points("floor", 64)
            ref = exact_direct_radiosity(scene, "floor", pts)
            err = float(np.linalg.norm(sol.radiosity(pts, "floor") - ref) / np.linalg.norm(ref))
            out[smooth] = (solver, sol, err)
    return out


def test_event_pieces_keep_their_samples_beyond_the_support_float64(overhang_solves):
    """Masked event pieces (and their regular descendants) sample visibility at their own quadrature nodes beyond
    the support; shadow pieces move theirs to the nearest point inside (a lit piece is not darkened)."""
    solver, _, _ = overhang_solves[True]
    h = solver.h
    ev = np.array(sorted(solver.dm.event_pieces), np.int64)
    assert len(ev) and np.all(solver.dm.pieces_smooth(ev))
    masked = np.array([i for i in range(h.size) if h.support[i] is not None and not h.empty[i]], np.int64)
    smooth = solver.dm.pieces_smooth(masked)
    assert smooth.any() and (~smooth).any()  # both kinds of masked nodes are in this mesh
    st = np.concatenate([solver.st_q, 0.5 + (solver.st_t - 0.5) * (1.0 - 2e-4)])
    got = solver._inside_st(masked, st)
    outside = ~shapely.intersects_xy(
        np.array([h.support[i] for i in masked], dtype=object)[:, None], st[None, :, 0], st[None, :, 1]
    )
    assert outside[smooth].any() and outside[~smooth].any()
    kept = np.all(np.abs(got - st[None]) <= 0.0, axis=2)
    assert np.all(kept[smooth])  # every sample of an event piece where it was
    assert not np.any(kept[~smooth] & outside[~smooth])  # every outside sample of a shadow piece moved


def test_event_pieces_with_their_own_samples_are_more_accurate_and_smaller_float64(overhang_solves):
    """Against the exact direct light (64 x 64 points on the floor), eps 1e-4. Measured: 0.125 % in 590 KB with the
    samples kept on flush parallelograms (0.124 % in 628 KB while a flush piece cut again grew a child across the
    new line, before ``extend_to_cover``'s direction; 0.127 % in 659 KB on the smallest parallelograms), 0.197 %
    in 1,026 KB with them moved inside (the nearest point's visibility adds a kink along the line, which the
    projection over the parallelogram sees and the oracle refines)."""
    s_solver, s_sol, s_err = overhang_solves[True]
    c_solver, c_sol, c_err = overhang_solves[False]
    assert s_err <= 1.5e-3 and s_err <= 0.75 * c_err, (s_err, c_err)
    assert s_solver.h.memory_bytes() <= 0.8 * c_solver.h.memory_bytes()
    em = np.array(s_sol.stats["emitted_power"])
    assert np.all(np.abs(np.array(s_sol.stats["balance_residual"])) <= tol("float64", "dm_balance") * em)


def test_flush_event_pieces_overhang_beyond_the_patch_not_across_their_cut_float64(overhang_solves):
    """With ``EVENT_FLUSH`` the two pieces of an event split of a whole patch live on parallelograms that meet only
    along the cut (their overlap's area under 1e-9 of the patch's), each containing its piece; where a piece does
    not fill its parallelogram, the overhang lies outside the patch."""
    solver, _, _ = overhang_solves[True]
    h = solver.h
    parents = sorted({int(h.parent[k]) for k in solver.dm.event_pieces})
    whole = [p for p in parents if h.support[p] is None]
    assert len(whole) >= 10
    n_over = 0
    for p in whole:
        pars = []
        for kid in h.children(p):
            o, u, v = h.frame_in(int(kid), p)
            par = shapely.Polygon([o, o + u, o + u + v, o + v])
            pars.append(par)
            if h.support[kid] is not None:
                local = np.stack([u, v], axis=1)
                ring = np.asarray(h.support[kid].exterior.coords)
                piece = shapely.Polygon(o + ring @ local.T)  # the piece in the parent's (s, t)
                assert shapely.difference(piece, par).area <= 1e-9
                overhang = shapely.difference(par, piece)
                assert shapely.intersection(overhang, shapely.box(0, 0, 1, 1)).area <= 1e-9
                n_over += overhang.area > 1e-6
        for i in range(len(pars)):
            for j in range(i):
                assert shapely.intersection(pars[i], pars[j]).area <= 1e-9
    assert n_over >= 10


def _assert_floor_error_and_balance(scene, sol, max_err: float) -> None:
    """The floor's relative L2 error against the exact direct light at 64 x 64 points is at most max_err, and the
    energy balance holds to the DM tolerance (float64)."""
    pts = sol.surface_points("floor", 64)
    ref = exact_direct_radiosity(scene, "floor", pts)
    err = float(np.linalg.norm(sol.radiosity(pts, "floor") - ref) / np.linalg.norm(ref))
    assert err <= max_err, err
    em = np.array(sol.stats["emitted_power"])
    assert np.all(np.abs(np.array(sol.stats["balance_residual"])) <= tol("float64", "dm_balance") * em)


def test_shadow_pieces_flush_with_a_straight_cut_float64():
    """``driver.SHADOW_FLUSH`` (M3 + DM, no event lines, figure2_area, exact visibility, eps 1e-4): shadow splits
    along one straight cut put both pieces on parallelograms flush with it (they meet only along the cut, the
    overhang outside the patch), those pieces keep their samples (``pieces_smooth``), energy balances, and the
    error against the exact light stays within 0.16 % (measured 0.151 % in 540 KB; without: 0.144 % in 608 KB;
    at equal error 0.82-0.93x its memory over eps 1e-3 .. 1e-5, benchmarks/bench_event_pieces.py)."""
    from wavjax.discontinuity import driver
    from wavjax.solver import METHODS

    scene = figure2_area()
    cfg = wj.SolverConfig(
        basis="M3", eps=1e-4, min_area=1e-5, visibility="exact", dtype="float64", discontinuities=True
    )  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(driver, "SHADOW_FLUSH", True)
        solver = METHODS["shooting"](scene, cfg)
        sol = solver.run()
    h = solver.h
    flush = np.array(sorted(solver.dm.flush_pieces), np.int64)
    assert len(flush) >= 10 and np.all(solver.dm.pieces_smooth(flush))
    n_over = 0
    for p in sorted({int(h.parent[k]) for k in flush}):
        if h.support[p] is not None:
            continue
        pars = []
        for kid in h.children(p):
            o, u, v = h.frame_in(int(kid), p)
            pars.append(shapely.Polygon([o, o + u, o + u + v, o + v]))
            if h.support[kid] is not None:
                ring = np.asarray(h.support[kid].exterior.coords)
                piece = shapely.Polygon(o + ring @ np.stack([u, v], axis=1).T)
                assert shapely.difference(piece, pars[-1]).area <= 1e-9
                overhang = shapely.difference(pars[-1], piece)
                assert shapely.intersection(overhang, shapely.box(0, 0, 1, 1)).area <= 1e-9
                n_over += overhang.area > 1e-6
        assert shapely.intersection(pars[0], pars[1]).area <= 1e-9
    assert n_over >= 5
    _assert_floor_error_and_balance(scene, sol, 1.6e-3)


def test_flush_shadow_and_event_pieces_together_float64():
    """``SHADOW_FLUSH`` and flush event pieces together (figure2_area, exact visibility, M3, eps 1e-4): a flush
    piece cut again keeps its children flush with the new cut, each on its side (``extend_to_cover`` with the
    cut's direction: otherwise a child's grown parallelogram reaches across the line), the error
    stays within 0.15 % (measured 0.127 % in 761 KB), energy balances, and every split's special push-pull is
    recomputed from the outlines the hierarchy keeps (``special_from_outlines``) to 1e-10 of the stored one."""
    from wavjax.discontinuity import driver
    from wavjax.solver import METHODS

    scene = figure2_area()
    cfg = wj.SolverConfig(
        basis="M3", eps=1e-4, min_area=1e-5, visibility="exact", dtype="float64", discontinuities=True,
        dm_event_lines=True,
    )  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(driver, "SHADOW_FLUSH", True)
        mp.setattr(driver, "EVENT_WHOLE", False)
        solver = METHODS["shooting"](scene, cfg)
        sol = solver.run()
    h, dm = solver.h, solver.dm
    recut = [r for r in dm.flush_cut if h.support[r] is not None]
    assert len(recut) >= 5
    for r in recut:  # children on their own side of the cut, in r's (s, t)
        d = dm.flush_cut[r]
        nrm = np.array([-d[1], d[0]])
        proj = []
        for kid in h.children(r).tolist():
            o, u, v = h.frame_in(kid, r)
            proj.append(np.array([o, o + u, o + u + v, o + v]) @ nrm)
        lo, hi = sorted(proj, key=np.mean)
        assert lo.max() <= hi.min() + 1e-9
    mats = np.stack(h.mats)
    n_split = 0
    for r in sorted({int(h.parent[k]) for k in np.nonzero(h.kind[: h.size] == SplitKind.PIECE)[0]}):
        pp = dm.special_from_outlines(r)
        kids = h.children(r)
        np.testing.assert_allclose(pp.C, mats[h.push_idx[kids]], rtol=0, atol=1e-10)
        np.testing.assert_allclose(pp.D, mats[h.pull_idx[kids]], rtol=0, atol=1e-10)
        n_split += 1
    mem = h.memory_breakdown()
    assert mem["n_special_splits"] == n_split and mem["nodes"] + mem["special"] == h.memory_bytes()
    assert 0 < mem["outlines"] < mem["special"]
    _assert_floor_error_and_balance(scene, sol, 1.5e-3)
