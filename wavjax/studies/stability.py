"""Numerical stability cases: stiff furnaces, scale, contact, grazing light, dynamic range, degenerate
geometry and many tiny patches, each in float32 and float64.

Every case builds its scene, solves it and compares with an exact answer
where one exists. A case either returns finite values with its energy
balance, or a clear error (a ``ValueError`` whose message names the
culprit); a crash or a NaN is a failure of the solver. ``run_cases`` gathers
``CaseResult`` rows and ``markdown`` writes the table of figures/stability.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config import SolverConfig
from ..reference.exact import exact_direct_radiosity, ff_perpendicular_rectangles, furnace_radiosity
from ..runtime import enable_compilation_cache, enable_x64
from ..scene import PointLight, Scene, Surface
from ..scenes import box_faces, figure2_area, figure2_point, furnace_box, rectangle

__all__ = ["CaseResult", "CASES", "FAST_CASES", "run_case", "run_cases", "markdown", "balance_rel", "solve_checked"]

DTYPES = ("float32", "float64")


@dataclass
class CaseResult:
    case: str
    setting: str
    dtype: str
    status: str  # "ok" (finite, within the stated accuracy), "inaccurate" (finite, outside it), "error: ..." (clear)
    result: str  # what was measured, in words and numbers
    error: float  # the case's accuracy figure (relative), nan where none
    tol: float  # the accuracy the case asks for
    balance_rel: float  # max |balance_residual| / max emitted power
    finite: bool
    seconds: float  # solve time (compile excluded); nan for an error
    shots: int = 0
    patches: int = 0


def balance_rel(stats: dict) -> float:
    """Energy balance residual (emitted - absorbed - unshot - escaped) relative to the emitted power."""
    emitted = float(np.max(stats["emitted_power"]))
    return float(np.max(np.abs(stats["balance_residual"]))) / emitted if emitted > 0 else 0.0


def solve_checked(scene: Scene, cfg: SolverConfig):
    """Solve; returns the Solution (raises only ValueError, which the caller reports as a clear error)."""
    from ..solver import solve

    if cfg.dtype == "float64":  # each case runs in both dtypes by design
        enable_x64()

    return solve(scene, cfg)


def _rel_l2(a, b) -> float:
    nb = float(np.linalg.norm(b))
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b))) / nb if nb > 0 else float(np.linalg.norm(a))


def _result(case, setting, dtype, sol, values, err, tol, text) -> CaseResult:
    finite = bool(np.all(np.isfinite(values))) and math.isfinite(balance_rel(sol.stats))
    ok = finite and (not math.isfinite(tol) or (math.isfinite(err) and err <= tol))
    st = sol.stats
    return CaseResult(
        case,
        setting,
        dtype,
        "ok" if ok else ("inaccurate" if finite else "NaN/inf"),
        text,
        err,
        tol,
        balance_rel(st),
        finite,
        st["solve_seconds"],
        st["shots"],
        st["patches"],
    )


def _exact_case(case, setting, dtype, scene, cfg, surfaces, tol, n=24, mask=None) -> CaseResult:
    """Solve and compare with exact_direct_radiosity on the given surfaces (relative L2 over points)."""
    sol = solve_checked(scene, cfg)
    Bs, Rs = [], []
    for s in surfaces:
        pts = sol.surface_points(s, n)
        if mask is not None:
            pts = pts[mask(pts)]
        Bs.append(sol.radiosity(pts, s))
        Rs.append(exact_direct_radiosity(scene, s, pts))
    B, R = np.concatenate(Bs), np.concatenate(Rs)
    err = _rel_l2(B, R)
    return _result(case, setting, dtype, sol, B, err, tol, f"L2 error vs exact direct {err:.2e}, max B {np.max(B):.3g}")


# -- cases: each (dtype) -> list[CaseResult] --------------------------------------------------------------------


def stiff(dtype: str, rhos=(0.9, 0.99, 0.999), max_shots: int = 600) -> list[CaseResult]:
    """Closed furnace box, rho near 1: B = E / (1 - rho); progressive shooting needs ~ln(tol)/ln(rho) rounds."""
    out = []
    for rho in rhos:
        scene = furnace_box(rho=rho, emission=1.0)
        cfg = SolverConfig(basis="M1", eps=1e-2, min_area=1e-2, dtype=dtype, max_shots=max_shots, shoot_tol=1e-4)
        sol = solve_checked(scene, cfg)
        pts = sol.surface_points(0, 8)
        B = sol.radiosity(pts, 0)
        exact = furnace_radiosity(1.0, rho)
        err = abs(float(np.mean(B)) - exact) / exact  # the uniform answer: its mean is the energy figure
        err_max = float(np.max(np.abs(B - exact))) / exact
        unshot = float(np.max(sol.stats["unshot_power"])) / float(np.max(sol.stats["emitted_power"]))
        # a closed box lets nothing escape: negative escaped power is power the shots created
        escaped = float(np.min(sol.stats["escaped_power"])) / float(np.max(sol.stats["emitted_power"]))
        done = "converged" if sol.stats["shots"] < max_shots else f"stopped at max_shots={max_shots}"
        # unshot power U would still have added rho U / (1 - rho) of radiosity power: the accuracy asked is
        # 1e-3 plus that deficit, relative (B_exact x area = emitted / (1 - rho)), i.e. rho x unshot fraction
        tol = 1e-3 + rho * unshot
        res = _result(
            "stiff",
            f"furnace rho={rho:g}",
            dtype,
            sol,
            B,
            err,
            tol,
            f"B={np.mean(B):.5g} (exact {exact:.5g}), mean rel err {err:.2e} (max {err_max:.1e}), {done}, "
            f"unshot {unshot:.1e}, escaped {escaped:+.1e} of emitted",
        )
        if sol.stats["shots"] >= max_shots:
            res.status = "stopped (max_shots)"  # the table says how far it got; not counted as converged
        out.append(res)
    return out


def scale(dtype: str, factors=(1e-3, 1e3)) -> list[CaseResult]:
    """Figure 2 (point and area light) scaled by 1e-3 and 1e3: radiosity unchanged (min_area scaled by f^2)."""
    out = []
    for make in (figure2_point, figure2_area):
        base_scene = make()
        cfg0 = SolverConfig(basis="M3", eps=1e-2, min_area=1e-3, dtype=dtype)
        sol0 = solve_checked(base_scene, cfg0)
        pts0 = sol0.surface_points("floor", 24)
        B0 = sol0.radiosity(pts0, "floor")
        for f in factors:
            scene = base_scene.scaled(f)
            sol = solve_checked(scene, cfg0.replace(min_area=1e-3 * f * f))
            B = sol.radiosity(pts0 * f, "floor")
            err = _rel_l2(B, B0)
            out.append(
                _result(
                    "scale",
                    f"{base_scene.name} x {f:g}",
                    dtype,
                    sol,
                    B,
                    err,
                    1e-4 if dtype == "float64" else 1e-3,
                    f"L2 change vs unscaled {err:.2e}, patches {sol.stats['patches']} vs {sol0.stats['patches']}",
                )
            )
    return out


def _box_on_floor_scene() -> Scene:
    floor = rectangle((2, 2, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.5,) * 3, name="floor")
    box = box_faces(
        (1.5, 1.5, 0.0), (2.5, 2.5, 0.7), inward=False, prefix="box_", reflectance=(0.0,) * 3, skip=("bottom",)
    )
    light = rectangle(
        (2.6, 2.3, 2.0), (0, 0.25, 0), (0.25, 0, 0), reflectance=(0, 0, 0), emission=(30.0,) * 3, name="light"
    )
    return Scene([floor, *box, light], name="box_on_floor")


def _box_at_wall_scene() -> Scene:
    floor = rectangle((2, 2, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.0,) * 3, name="floor")
    wall = rectangle((0, 2, 1.5), (0, 2, 0), (0, 0, 1.5), reflectance=(0.5,) * 3, name="wall")  # faces +x
    box = box_faces(
        (0.0, 1.5, 0.5), (0.6, 2.5, 1.1), inward=False, prefix="box_", reflectance=(0.0,) * 3, skip=("west",)
    )
    return Scene([floor, wall, *box], [PointLight((2.0, 2.3, 2.5), (20.0,) * 3, name="light")], name="box_at_wall")


def _perpendicular_scene(w=1.0, h=1.0, length=1.0, rho=0.5) -> Scene:
    floor = rectangle((w / 2, length / 2, 0), (w / 2, 0, 0), (0, length / 2, 0), reflectance=(rho,) * 3, name="floor")
    # the wall stands on the floor's edge x = 0 and faces +x (into the wedge), emitting E = 1
    wall = rectangle(
        (0, length / 2, h / 2), (0, length / 2, 0), (0, 0, h / 2), reflectance=(0,) * 3, emission=(1,) * 3, name="wall"
    )
    return Scene([floor, wall], name="perpendicular")


def contact(dtype: str) -> list[CaseResult]:
    """Occluder standing on the receiver, box touching a wall, perpendicular patches sharing an edge."""
    out = []
    cfg = SolverConfig(basis="M2", eps=1e-3, min_area=1e-3, dtype=dtype)
    # The box faces are black (rho 0): the floor / wall get only direct light, so exact_direct_radiosity is exact.
    out.append(
        _exact_case(
            "contact", "box standing on the floor (area light)", dtype, _box_on_floor_scene(), cfg, ["floor"], 0.1
        )
    )
    out.append(
        _exact_case("contact", "box touching a wall (point light)", dtype, _box_at_wall_scene(), cfg, ["wall"], 0.1)
    )
    scene = _perpendicular_scene()
    sol = solve_checked(scene, cfg)
    F = ff_perpendicular_rectangles(1.0, 1.0, 1.0)  # wall -> floor; mean floor B = rho E A_w F / A_f
    pts = sol.surface_points("floor", 24)
    B = sol.radiosity(pts, "floor")
    R = exact_direct_radiosity(scene, "floor", pts)
    err = _rel_l2(B, R)
    mean_B = float(np.mean(B[:, 0]))
    out.append(
        _result(
            "contact",
            "perpendicular patches sharing an edge",
            dtype,
            sol,
            B,
            err,
            0.05,
            f"L2 error vs exact {err:.2e}; grid mean of floor B {mean_B:.4f} vs rho E F_wall->floor = {0.5 * F:.4f}",
        )
    )
    return out


def grazing(dtype: str) -> list[CaseResult]:
    """A point light in the receiver's plane (B = 0), a coplanar area light (B = 0), a point light 1e-6 above."""
    out = []
    cfg = SolverConfig(basis="M2", eps=1e-2, min_area=1e-4, dtype=dtype)
    plane = rectangle((0, 0, 0), (1, 0, 0), (0, 1, 0), reflectance=(0.5,) * 3, name="plane")
    scene = Scene([plane], [PointLight((2.0, 0.0, 0.0), (10.0,) * 3, name="light")], name="light_in_plane")
    sol = solve_checked(scene, cfg)
    B = sol.radiosity(sol.surface_points("plane", 16), "plane")
    out.append(
        _result(
            "grazing",
            "point light in the receiver's plane",
            dtype,
            sol,
            B,
            float(np.max(np.abs(B))),
            1e-12,
            f"max |B| = {np.max(np.abs(B)):.2e} (exact 0)",
        )
    )
    lamp = rectangle((2.0, 0, 0), (0.5, 0, 0), (0, 0.5, 0), reflectance=(0,) * 3, emission=(10.0,) * 3, name="lamp")
    scene = Scene([plane, lamp], name="coplanar_area_light")
    sol = solve_checked(scene, cfg)
    B = sol.radiosity(sol.surface_points("plane", 16), "plane")
    out.append(
        _result(
            "grazing",
            "area light coplanar with the receiver",
            dtype,
            sol,
            B,
            float(np.max(np.abs(B))),
            1e-12,
            f"max |B| = {np.max(np.abs(B)):.2e} (exact 0), skipped receivers {sol.stats['skipped_receivers']}",
        )
    )
    h = 1e-6
    scene = Scene([plane], [PointLight((0.1, 0.2, h), (1.0,) * 3, name="light")], name="light_1e-6_above")
    sol = solve_checked(scene, cfg)
    pts = sol.surface_points("plane", 16)
    far = np.linalg.norm(pts[:, :2] - [0.1, 0.2], axis=1) > 0.2
    B = sol.radiosity(pts, "plane")
    R = exact_direct_radiosity(scene, "plane", pts)
    err = _rel_l2(B[far], R[far])
    # a 2 x 2 plane under a light at height h receives almost exactly half of 4 pi I
    P_in = float(sol.stats["absorbed_power"][0]) / 0.5
    out.append(
        _result(
            "grazing",
            "point light 1e-6 above the surface",
            dtype,
            sol,
            B,
            err,
            0.05,
            f"L2 error vs exact (points > 0.2 from the foot) {err:.2e}; incident power {P_in:.4f} "
            f"(exact {2 * np.pi * _plane_fraction(h):.4f})",
        )
    )
    return out


def _plane_fraction(h, half=1.0, x0=0.1, y0=0.2) -> float:
    """Fraction of 2 pi I received by the square [-half, half]^2 from a point at (x0, y0, h): exact, by the
    point-to-rectangle solid-angle formula integrated as the sum of four corner rectangles."""

    def corner(a, b):  # projected solid angle / (2 pi) of the rectangle [0,a]x[0,b] seen from height h above a corner
        return math.atan(a * b / (h * math.sqrt(a * a + b * b + h * h))) / (2 * math.pi) if a > 0 and b > 0 else 0.0

    xs, ys = (half - x0, half + x0), (half - y0, half + y0)
    # irradiance integral of a point source over a plane = intensity x solid angle subtended; /(2 pi) normalises
    return sum(corner(a, b) for a in xs for b in ys)


def dynamic_range(dtype: str) -> list[CaseResult]:
    """Two point lights whose intensities differ by 1e6, over two floors separated by a black wall."""
    a = rectangle((0, 0, 0), (1, 0, 0), (0, 1, 0), reflectance=(0.5,) * 3, name="dim_floor")
    b = rectangle((6, 0, 0), (1, 0, 0), (0, 1, 0), reflectance=(0.5,) * 3, name="bright_floor")
    wall = rectangle((3, 0, 2), (0, 0, 2), (0, 2, 0), reflectance=(0,) * 3, name="wall")
    scene = Scene(
        [a, b, wall],
        [PointLight((0.2, 0.1, 1.0), (1.0,) * 3, name="dim"), PointLight((6.1, -0.2, 1.0), (1e6,) * 3, name="bright")],
        name="range_1e6",
    )
    out = []
    # shoot_tol is relative to the strongest emitter: at 1e-3 the dim light (1e-6 of it) is never shot
    for shoot_tol in (1e-3, 1e-8):
        cfg = SolverConfig(basis="M3", eps=1e-3, min_area=1e-3, dtype=dtype, shoot_tol=shoot_tol)
        sol = solve_checked(scene, cfg)
        shooters = {h["shooter"] for h in sol.history}
        for s in ("dim_floor", "bright_floor"):
            pts = sol.surface_points(s, 24)
            B = sol.radiosity(pts, s)
            R = exact_direct_radiosity(scene, s, pts)
            err = _rel_l2(B, R)
            out.append(
                _result(
                    "range",
                    f"intensities 1 and 1e6, shoot_tol={shoot_tol:g}: {s}",
                    dtype,
                    sol,
                    B,
                    err,
                    1e-2,
                    f"L2 error vs exact {err:.2e} (B up to {np.max(R):.3g}); dim light shot: {'dim' in shooters}",
                )
            )
    return out


def degenerate(dtype: str) -> list[CaseResult]:
    """Slivers of near-zero area (as receiver and as occluder), nearly parallel boundaries, a too-thin sliver."""
    out = []
    cfg = SolverConfig(basis="M2", eps=1e-2, min_area=1e-5, dtype=dtype)
    light = PointLight((0.5, 0.3, 1.0), (5.0,) * 3, name="light")
    # a 1 m x 1e-4 m sliver triangle (area / diameter^2 = 5e-5)
    sliver = Surface([[0, 0, 0], [1, 0, 0], [1, 1e-4, 0]], reflectance=(0.5,) * 3, name="sliver")
    floor = rectangle((0.5, 0.5, -0.01), (0.5, 0, 0), (0, 0.5, 0), reflectance=(0.5,) * 3, name="floor")
    out.append(
        _exact_case(
            "degenerate",
            "sliver triangle receiver (1 m x 1e-4 m)",
            dtype,
            Scene([sliver], [light]),
            cfg,
            ["sliver"],
            0.05,
            n=64,
        )
    )
    occ = Surface(
        [[0.2, 0.4, 0.5], [0.8, 0.4, 0.5], [0.8, 0.40001, 0.5]], reflectance=(0.5,) * 3, name="sliver_occluder"
    )
    out.append(
        _exact_case(
            "degenerate",
            "sliver occluder (6e-1 m x 1e-5 m) over a floor",
            dtype,
            Scene([floor, occ], [light]),
            cfg,
            ["floor"],
            0.05,
        )
    )
    # a quadrilateral whose two long edges meet at 1e-4 rad: its enclosing parallelogram is ill-conditioned
    wedge = Surface([[0, 0, 0], [1, 0, 0], [1, 2e-4, 0], [0, 1e-4, 0]], reflectance=(0.5,) * 3, name="wedge")
    out.append(
        _exact_case(
            "degenerate",
            "nearly parallel boundaries (edges 1e-4 rad apart)",
            dtype,
            Scene([wedge], [light]),
            cfg,
            ["wedge"],
            0.05,
            n=64,
        )
    )
    t0 = time.perf_counter()
    try:
        Surface([[0, 0, 0], [1, 0, 0], [1, 1e-12, 0]], name="too_thin")
        out.append(
            CaseResult(
                "degenerate",
                "sliver below the area tolerance",
                dtype,
                "accepted (unexpected)",
                "",
                math.nan,
                math.nan,
                math.nan,
                True,
                math.nan,
            )
        )
    except ValueError as exc:
        out.append(
            CaseResult(
                "degenerate",
                "sliver below the area tolerance (1e-12 wide)",
                dtype,
                f"error: {exc}",
                "rejected at scene construction",
                math.nan,
                math.nan,
                math.nan,
                True,
                time.perf_counter() - t0,
            )
        )
    return out


def tiny_patches(dtype: str, n: int = 100, rho: float = 0.0, max_shots: int = 100_000) -> list[CaseResult]:
    """n x n = 10,000 tiny coplanar squares (1 cm) under a point light: B = rho I h / r^3 on each."""
    size = 0.01
    surfs = [
        rectangle(
            ((i + 0.5) * size, (j + 0.5) * size, 0),
            (size / 2, 0, 0),
            (0, size / 2, 0),
            reflectance=(max(rho, 0.0),) * 3,
            name=f"t{i}_{j}",
        )
        for i in range(n)
        for j in range(n)
    ]
    c = n * size / 2
    scene = Scene(surfs, [PointLight((c, c, 0.5), (1.0,) * 3, name="light")], name=f"tiny_{n * n}")
    cfg = SolverConfig(basis="M1", eps=1e-1, min_area=size * size, dtype=dtype, max_shots=max_shots)
    sol = solve_checked(scene, cfg)
    rng = np.random.default_rng(0)
    picks = rng.choice(len(surfs), 50, replace=False)
    errs, vals = [], []
    for k in picks:
        s = surfs[k].name
        p = sol.surface_points(s, 2)
        B = sol.radiosity(p, s)
        R = exact_direct_radiosity(Scene([surfs[k]], scene.point_lights), s, p)
        vals.append(B)
        errs.append(np.abs(B - R).max() / max(R.max(), 1e-30))
    err = float(np.max(errs))
    res = _result(
        "tiny patches",
        f"{n * n} squares of 1 cm, rho={rho:g}",
        dtype,
        sol,
        np.concatenate(vals),
        err,
        1e-2 if rho > 0 else 1e-3,
        f"max rel err on 50 patches {err:.2e}; {sol.stats['shots']} shots, {sol.stats['patches']} patches",
    )
    return [res]


def independent_energy_error(stats: dict) -> tuple[float, str]:
    """Largest |energy_error| over the channels (wavjax.energy) and how it was obtained.

    A solver without the check (an older one) is measured where the exact answer needs nothing else: in a
    closed scene every shot's power must arrive, so the error is -escaped / emitted."""
    if "energy_error" in stats:
        checked = stats.get("energy_checked", 1.0)
        return float(np.max(np.abs(stats["energy_error"]))), f"checked {checked:.0%} of the shot power"
    em = float(np.max(stats["emitted_power"]))
    return float(np.max(np.abs(stats["escaped_power"]))) / em, "closed scene: -escaped / emitted"


def _room(rho, rho_floor=None, E=10.0) -> Scene:
    """Closed 1 m room, inward faces, the ceiling emits E, the floor's reflectance rho_floor (else rho)."""
    faces = []
    for f in box_faces((0, 0, 0), (1.0,) * 3, inward=True, prefix="", reflectance=(rho,) * 3):
        rf = (rho_floor,) * 3 if (f.name == "bottom" and rho_floor is not None) else f.reflectance
        faces.append(Surface(f.vertices, rf, (E,) * 3 if f.name == "top" else (0, 0, 0), name=f.name))
    return Scene(faces, name="closed_room")


def _room_box() -> Scene:
    """``_room(0.5)`` with a 0.4 x 0.4 x 0.3 box (no bottom) standing on its floor: every shot is occluded."""
    faces = list(_room(0.5).surfaces)
    faces += box_faces((0.3, 0.3, 0), (0.7, 0.7, 0.3), False, "box_", (0.5,) * 3, skip=("bottom",))
    return Scene(faces, name="closed_room_box")


def _energy_row(setting, dtype, sol, err, how, tol, extra="") -> CaseResult:
    res = _result("energy", setting, dtype, sol, np.array(sol.stats["absorbed_power"]), err, tol, "")
    res.result = f"independent energy error {err:.2e} ({how}){extra}"
    return res


def energy_cases(dtype: str, rhos=(0.0, 0.5, 0.9, 0.99, 0.999), max_shots: int = 60, plates: bool = True):
    """The independent energy check (wavjax.energy) on closed rooms, dark floors, a point light in a closed
    box, contact plates (the shadow under a black plate on the floor) and seeded random scenes."""
    import warnings

    out = []

    def run(scene, **kw):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return solve_checked(scene, SolverConfig(dtype=dtype, **kw))

    for rho in rhos:
        sol = run(_room(rho), basis="M1", eps=1e-2, min_area=1e-2, max_shots=max_shots, shoot_tol=1e-4)
        err, how = independent_energy_error(sol.stats)
        out.append(_energy_row(f"closed room rho={rho:g} (M1, {sol.stats['shots']} shots)", dtype, sol, err, how, 1e-2))
    for basis in ("M1", "M2", "M3"):
        for rf in (1e-3, 0.0):
            sol = run(_room(0.5, rf), basis=basis, eps=1e-2, min_area=1e-2, max_shots=max_shots)
            err, how = independent_energy_error(sol.stats)
            out.append(_energy_row(f"dark floor rho={rf:g}, walls 0.5 ({basis})", dtype, sol, err, how, 1e-2))
    faces = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=(0.5,) * 3)
    sol = run(Scene(faces, [PointLight((0.5, 0.5, 0.5), (1.0,) * 3)]), basis="M3", eps=1e-2, max_shots=max_shots)
    err, how = independent_energy_error(sol.stats)
    esc = float(np.max(np.abs(sol.stats["escaped_power"]))) / float(np.max(sol.stats["emitted_power"]))
    out.append(_energy_row("point light in a closed box (M3)", dtype, sol, err, how, 1e-3, f"; escaped {esc:.1e}"))
    sol = run(_room_box(), basis="M3", eps=2e-2, min_area=1e-2, max_shots=min(max_shots, 20))
    err, how = independent_energy_error(sol.stats)
    se = float(np.max(sol.stats["energy_check"]["mc_stderr"]))
    setting = f"closed room with a box on the floor (M3, ray, {sol.stats['shots']} shots)"
    out.append(_energy_row(setting, dtype, sol, err, how, 1e-2, f"; Monte Carlo standard error {se:.1e}"))
    if plates:
        for vis in ("ray", "gl"):
            for gap in (0.0, 1e-6, 1e-4, 1e-2):
                out.append(_plate_row(dtype, vis, gap, run))
    rng = np.random.default_rng(7)
    for i in range(4):
        scene = _random_scene(rng, i)
        sol = run(scene, basis="M2", eps=5e-2, min_area=2e-2, max_shots=30)
        err, how = independent_energy_error(sol.stats) if "energy_error" in sol.stats else (math.nan, "no check")
        lo = min(float(np.min(sol.radiosity(sol.surface_points(j, 8), j))) for j in range(len(scene.surfaces)))
        hi = max(float(np.max(sol.radiosity(sol.surface_points(j, 8), j))) for j in range(len(scene.surfaces)))
        esc = float(np.min(sol.stats["escaped_power"])) / float(np.max(sol.stats["emitted_power"]))
        extra = f"; min escaped {esc:+.1e} (created if < 0); min/max B {lo / max(hi, 1e-300):+.2f}"
        out.append(_energy_row(f"random scene {i} (seed 7, M2)", dtype, sol, err, how, 1e-2, extra))
    return out


def _plate_row(dtype, vis, gap, run) -> CaseResult:
    floor = rectangle((0, 0, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.5,) * 3, name="floor")
    plate = rectangle((0.3, 0.2, gap), (0.5, 0, 0), (0, 0.4, 0), reflectance=(0,) * 3, name="plate")
    scene = Scene([floor, plate], [PointLight((0.2, 0.1, 2.0), (10.0,) * 3, name="light")], name="plate")
    setting = f"black plate on the floor, gap {gap:g} ({vis})"
    try:
        sol = run(scene, basis="M2", visibility=vis)
    except Exception as exc:  # the gl backend needs OSMesa: say so in the row
        return CaseResult(
            "energy",
            setting,
            dtype,
            f"error: {type(exc).__name__}",
            str(exc)[:80],
            math.nan,
            1e-3,
            math.nan,
            True,
            math.nan,
        )
    s, t = np.meshgrid(np.linspace(0.0, 0.6, 7), np.linspace(0.0, 0.4, 5))
    pts = np.c_[s.ravel(), t.ravel(), np.zeros(s.size)]
    B = sol.radiosity(pts, "floor")[:, 0]
    B_lit = 0.5 * 10.0 * 2.0 / (0.05 + 4.0) ** 1.5
    r = float(np.max(B)) / B_lit
    res = _result("energy", setting, dtype, sol, B, r, 1e-3, "")
    res.result = f"max B under the plate {r:.3f} of the lit maximum (exact 0)"
    return res


def _random_scene(rng, i) -> Scene:
    """A few random axis-aligned rectangles, one emitting, and a point light."""
    axes = np.eye(3)
    surfaces = []
    for j in range(int(rng.integers(2, 5))):
        k = int(rng.integers(3))
        nrm = axes[k] * (1 if rng.random() < 0.5 else -1)
        a = np.roll(nrm, 1) * rng.uniform(0.2, 1.0)
        b = np.cross(nrm, a) / np.linalg.norm(a) * rng.uniform(0.2, 1.0)
        rho = float(rng.choice([0.0, 1e-3, 0.5, 0.9]))
        E = (5.0,) * 3 if j == 0 else (0, 0, 0)
        surfaces.append(rectangle(rng.uniform(-1, 1, 3), a, b, reflectance=(rho,) * 3, emission=E, name=f"s{j}"))
    return Scene(surfaces, [PointLight(rng.uniform(-1, 1, 3), (2.0,) * 3, name="light")], name=f"random{i}")


CASES: dict[str, Callable[[str], list[CaseResult]]] = {
    "stiff": stiff,
    "scale": scale,
    "contact": contact,
    "grazing": grazing,
    "range": dynamic_range,
    "degenerate": degenerate,
    "tiny patches": tiny_patches,
    "energy": energy_cases,
}
FAST_CASES = ("scale", "contact", "grazing", "range", "degenerate")


def run_case(name: str, dtype: str, **kw) -> list[CaseResult]:
    """One case in one dtype; a ValueError from the solver becomes an ``error:`` row (a clear error)."""
    if name not in CASES:
        raise ValueError(f"stability case {name!r} unknown; known: {', '.join(CASES)}")
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {DTYPES}, got {dtype!r}")
    t0 = time.perf_counter()
    try:
        return CASES[name](dtype, **kw)
    except ValueError as exc:
        return [
            CaseResult(
                name,
                "(whole case)",
                dtype,
                f"error: {exc}",
                "",
                math.nan,
                math.nan,
                math.nan,
                True,
                time.perf_counter() - t0,
            )
        ]


def run_cases(names=None, dtypes=DTYPES, options: dict | None = None, progress: bool = False) -> list[CaseResult]:
    """Every case (or ``names``) in every dtype; ``options`` maps a case name to keyword arguments."""
    names = list(CASES) if names is None else list(names)
    options = options or {}
    jobs = [(n, d) for n in names for d in dtypes]
    it = jobs
    if progress:
        from tqdm import tqdm

        it = tqdm(jobs, desc="stability", unit="case")
    out = []
    for n, d in it:
        out += run_case(n, d, **options.get(n, {}))
    return out


def _fmt(x, spec=".2e") -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def markdown(results: list[CaseResult], header: str = "") -> str:
    """The results as a markdown table (case, setting, dtype, status, result, balance, time)."""
    lines = [header] if header else []
    lines += [
        "| case | setting | dtype | status | result | energy balance (rel.) | solve time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        status = r.status.replace("|", "/").replace("\n", " ")
        lines.append(
            f"| {r.case} | {r.setting} | {r.dtype} | {status} | {r.result} | {_fmt(r.balance_rel)} "
            f"| {_fmt(r.seconds, '.2f')} |"
        )
    return "\n".join(lines) + "\n"


EXPERIMENT_KEYS = {"cases", "dtypes", "out", "options", "notes"}


def load_experiment(path) -> dict:
    """A stability config: ``[experiment]`` with cases, dtypes, out (relative to the file) and
    ``[experiment.options.CASE]``
    (keyword arguments); unknown keys and cases are errors naming them."""
    import tomllib
    from pathlib import Path

    path = Path(path)
    if not path.exists():
        raise ValueError(f"config file {path} does not exist")
    d = tomllib.loads(path.read_text())
    unknown = sorted(set(d) - {"experiment"})
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {unknown}; a stability config has only [experiment]")
    e = d.get("experiment", {})
    bad = sorted(set(e) - EXPERIMENT_KEYS)
    if bad:
        raise ValueError(f"{path}: [experiment]: unknown key(s) {bad}; allowed: {sorted(EXPERIMENT_KEYS)}")
    cases = e.get("cases", list(CASES))
    for c in cases:
        if c not in CASES:
            raise ValueError(f"{path}: [experiment] cases: unknown case {c!r}; known: {', '.join(CASES)}")
    dtypes = e.get("dtypes", list(DTYPES))
    for dt in dtypes:
        if dt not in DTYPES:
            raise ValueError(f"{path}: [experiment] dtypes: {dt!r} is not one of {DTYPES}")
    options = e.get("options", {})
    for c in options:
        if c not in CASES:
            raise ValueError(f"{path}: [experiment.options]: unknown case {c!r}")
    if "out" not in e:
        raise ValueError(f"{path}: [experiment] out: give the markdown file to write")
    notes = e.get("notes", "")
    if not isinstance(notes, str):
        raise ValueError(f"{path}: [experiment] notes: a string (markdown written below the table)")
    return dict(cases=cases, dtypes=dtypes, options=options, out=(path.parent / e["out"]).resolve(), notes=notes)


def main(argv=None) -> int:
    """``python experiments/stability.py configs/experiments/stability.toml``: run the cases, write the table."""
    import argparse
    import platform

    p = argparse.ArgumentParser(description="numerical stability cases -> markdown table")
    p.add_argument("config")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    enable_compilation_cache()
    exp = load_experiment(a.config)
    t0 = time.perf_counter()
    results = run_cases(exp["cases"], exp["dtypes"], exp["options"], progress=not a.quiet)
    header = (
        "# Numerical stability\n\n"
        f"Generated by `python experiments/stability.py {a.config}` ({time.perf_counter() - t0:.0f} s on "
        f"{platform.machine()}, CPU). Status: ok = finite and within the case's stated accuracy; inaccurate = finite "
        "and energy-balanced but outside it; error = a clear ValueError naming the culprit. Energy balance: "
        "max |emitted - absorbed - unshot - escaped| / emitted. Times: solve seconds, compile excluded.\n"
    )
    out = exp["out"]
    notes = f"\n{exp['notes'].strip()}\n" if exp["notes"].strip() else ""
    out.write_text(markdown(results, header) + notes)
    print(f"wrote {out}")
    return 0
