"""Shared test settings: per-dtype tolerances (one place), x64 and seeded generators.

Every numeric test states its dtype; tolerances are looked up here by dtype and
by what is compared, never written ad hoc in a test. The suite runs with JAX's
64-bit mode on (``wj.enable_x64()``, as an application asking for float64 does),
so ``SolverConfig(dtype="float64")`` needs no ceremony; float32 tests still build
float32 arrays. The persistent compilation cache is off (see below); the CLI turns it on.
"""

from __future__ import annotations

import os

# No persistent compilation cache anywhere in the suite, also where a test calls the CLI or a study in-process
# (they turn it on): the suite's own runs stay independent of what an earlier run left on disk.
os.environ["WAVJAX_JAX_CACHE"] = "off"

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import wavjax as wj  # noqa: E402

wj.enable_x64()

# Tolerances by dtype. Each entry is a relative (or stated absolute) bound, with
# the comparison it serves; the solver-level ones are the project's accuracy targets.
TOL = {
    "float64": {
        "basis_orthonormal": 1e-12,  # Gauss integral of phi_a phi_b vs identity (absolute)
        "two_scale": 1e-12,  # pull(push(x)) == x, integral preserved (relative)
        "quadrature": 1e-12,  # Gauss rules on polynomials they integrate exactly (relative)
        "geometry": 1e-12,  # parallelograms, projections (relative to the scene size)
        "lambert": 1e-10,  # kernel's Lambert form factor vs the exact reference (relative)
        "kernel_quadrature": 1e-6,  # kernel blocks vs brute-force Gauss of high order (relative)
        "form_factor": 1e-4,  # solver's received / emitted power vs closed-form form factors
        "point_plane_l2": 5e-3,  # M3 point light over an open plane, relative L2
        "furnace_default": 2e-2,  # furnace B = E/(1-rho) at the default eps (relative, max over points)
        "furnace_tight": 5e-3,  # furnace at a tighter eps
        "direct_l2": 5e-2,  # Figure 2 area light vs exact direct radiosity, relative L2
        "direct_l2_haar": 0.15,  # the same with M1 (piecewise constants) on Figure 2(a) at eps 3e-3
        "shot_energy": 1e-2,  # each shot in a closed scene delivers what it shoots (relative)
        "shot_energy_exact": 5e-4,  # the same where every link is unoccluded (exact link powers, relative)
        "closed_escape": 1e-3,  # power escaped from a closed scene, or created in it, relative to the emitted
        "furnace_energy": 1e-2,  # a converged furnace against B = E / (1 - rho), relative, max over points
        "balance": 1e-9,  # emitted = absorbed + unshot + escaped (relative to emitted)
        "ray_fraction": 0.0,  # ray backend vs numpy Moller-Trumbore away from edges: identical
        "exact_visibility": 1e-10,  # exact visibility kernel vs the shapely reference form factor (absolute)
        "exact_direct_l2": 1e-2,  # Figure 2 M3 solve, visibility="exact", eps 1e-3, vs exact direct light
        "regression": 1e-9,  # a solve against its committed result (tests/data; same code, another CPU)
    },
    "float32": {
        "lambert": 2e-5,
        "kernel_quadrature": 1e-4,
        "furnace_default": 2e-2,
        "furnace_tight": 5e-3,
        "balance": 1e-5,
        "point_plane_l2": 5e-3,
    },
}

TOL["float32"].update(
    {
        "mitsuba_float32": 1e-5,  # Mitsuba's float32 estimate of an exact (noise-free) value, relative
        "same_error_twice": 1e-6,  # one float32 error measure computed by two routes (relative)
        "same_error_twice_abs": 1e-9,  # its absolute floor, where the error is near zero
        "gmres_floor": 1e-5,  # float32 GMRES stopped at its rounding floor vs a float64 dense solve (relative)
        "link_layout": 1e-6,  # the frozen matvec on two paddings of the same links (a few ulp), relative max
        "ray_weighted_fraction": 1e-6,  # the float32 ray backend's weighted visible fraction vs numpy (absolute)
        "ray_scale_invariance": 1e-6,  # ray fractions of a scene scaled by 1e-4 and 1e4 vs unscaled (absolute)
        "umbra_vs_lit": 1e-3,  # radiosity in a point light's umbra (indirect light only) of a lit point's
        "gl_one_sample_of_256": 1.0 / 256,  # a GL area fraction of 256 samples vs a 16 x 16 grid: one sample
        "study_balance": 1e-4,  # a stability study's solve: balance relative to emitted
        "wedge_balance": 1e-8,  # masked weights of a 1e-4 rad wedge vs the coefficient power (measured 4e-9)
        "stiff_furnace_m1": 5e-3,  # M1 furnace at rho 0.9 shot to convergence: mean B vs exact (measured 0.13 %)
    }
)

# Unit-level comparisons (I/O, display, references, geometry helpers), each with the reason for its size.
TOL["float64"].update(
    {
        "exact": 0.0,  # an identity that holds to the last bit
        "radiometry": 1e-12,  # exitance from radiance (pi L) and similar one- or two-operation conversions (relative)
        "arith": 1e-12,  # a few float64 operations from exact or decimal inputs (relative, or absolute at scale 1)
        "material_colour": 1e-9,  # material RGB after grey, pattern or colour-space maths on decimal text (absolute)
        "colour_8bit": 1e-8,  # colours read from 8-bit mesh files against k / 255 (absolute)
        "colour_byte_grid": 1e-9,  # reflectance x 255 of an 8-bit source colour lies on the integers (absolute)
        "float32_field": 1e-7,  # a value that went through a float32 file field (glTF factors) (relative)
        "quoted_6_digits": 2e-5,  # a scene file's values written to 6 significant digits, against their source
        "continuity_across_edge": 1e-7,  # a leaf interpolant 1e-9 either side of a shared edge: slope x 2e-9 + rounding
        "render_centre_pixel": 1e-3,  # a float32 render's centre pixel against the radiosity at the exact centre
        "few_ulps": 1e-15,  # a closed form, or one sum in another order, for values near 1: a few ulps
        "lambert_corner": 1e-13,  # Lambert's contour vs the corner closed form, moved: eps |x| / min(edge, distance)
        "lambert_clipped": 1e-11,  # the contour over shapely-clipped pieces: clipping rounds the vertices (absolute)
        "lambert_integrated": 1e-12,  # closed form vs a 40 x 40 Gauss integral of Lambert's point factor (absolute)
        "lambert_integrated_edge": 1e-10,  # the same across a shared edge: graded Gauss on a singular integrand
        "howell_table": 5e-6,  # Howell's catalogue gives form factors to 5 digits (absolute)
        "far_field_limit": 1e-5,  # F -> A / (pi c^2) at c = 1000 side lengths (relative)
        "reciprocity": 1e-14,  # w F(w, h) = h F(h, w) for form factors of order 0.1-1 (absolute)
        "tall_wall_limit": 1e-3,  # a wall 1e4 tall and long takes half the floor's power, to O(1 / size) (absolute)
        "region_ff": 1e-13,  # visible-region form factor vs F(light) - F(occluder), the same contours (absolute)
        "point_light_exact": 1e-14,  # rho I h / r^3 in closed form vs the reference's evaluation (relative)
        "edge_kernel": 1e-12,  # the polygon-edge kernel on a unit square vs the parallelogram one (of the max entry)
        "edge_padding": 1e-14,  # edges padded to 8 vs the 4 real ones: zero lanes, another summation order (of max)
        "triangle_lambert": 1e-10,  # triangle emitters' Lambert blocks vs the reference, in front (of the block scale)
        "own_projection": 1e-14,  # a point inside a polygon is its own nearest point (absolute, coordinates < 1)
        "fitted_weights": 1e-14,  # moment-fitted node weights integrate the polynomials they fit (least squares)
        "receive_rule": 1e-11,  # a support's projection rule on the node space's polynomials vs the exact projection
        "masked_receiver_block": 1e-2,  # a triangle receiver's block vs its exact projection, emitter 1.5 m away (L2)
        "push_pull_power": 1e-12,  # root power vs the leaves' after push-pull of random coefficients (of sum |P|)
        "shot_delivery": 1e-3,  # a triangle emitter's shot in a closed box at the default eps: escaped / emitted
        "shot_delivery_shadowed": 3e-3,  # the same with ray visibility and blocks casting shadows
        "holed_poly_power": 1e-5,  # polygon_power's rule over a holed square vs a converged Gauss sum (relative)
        "holed_visibility_bias": 1e-2,  # ray visible fraction around a footprint, 16 samples: mean bias (absolute)
        "wall_contact": 1e-9,  # a generated furniture vertex counts as on a room wall within this (absolute, m)
        "fitted_parallelogram": 1e-9,  # parallelograms fitted to polygons by least squares: areas, angles (relative)
        "export_vertex_value": 1e-5,  # exported vertex values vs radiosity looked up 1e-6 of the way to the centre
        "ply_position": 1e-5,  # PLY vertex positions, written as float32 (absolute, metres)
        "ply_value": 1e-6,  # PLY linear radiosity, written as float32 (relative and absolute)
        "shared_vertex_spread": 1e-6,  # one vertex's values as written by each patch sharing it (of max(1, |B|))
        "split_direct_abs": 1e-14,  # exact direct light where it is near zero (absolute, W/m^2)
        "converged_ref": 1e-2,  # a converged reference at its own stopping tolerance 1e-2
        "padded_batch": 1e-13,  # a padded batch's real rows vs the unpadded kernel: another fusion's rounding
        "denormal_floor": 1e-300,  # an absolute floor so exact zeros compare equal (no real tolerance)
        "far_field": 1e-4,  # far-field Gauss blocks vs singularity-subtracted ones beyond FAR_RATIO (its design bound)
        "dim_light_share": 0.05,  # a 1e-6 W light's rho I h / r^3 read as a difference of two solves at eps 1e-3
        "gl_sample_count": 1e-12,  # a GL area fraction that counts whole sample columns, vs that count (absolute)
        "gl_vs_ray_grazing": 1e-3,  # share of points where the GL and float32 ray point tests differ (grazing)
        "transform": 1e-15,  # 4x4 xform matrices from degrees and scales, entries of order 1 (absolute)
        "transform_chain": 1e-14,  # an xform applied to a point or composed thrice, entries up to ~6 (absolute)
        "import_geometry": 1e-9,  # imported scene after feet-to-metre scaling and xform chains (area, normal, centre)
        "quoted_extent": 1e-6,  # scene extents compared with the 5-6 decimals they are quoted to (absolute)
        "lamp_power_match": 1e-4,  # an area panel sized so E A / pi matches a point light's I to 4 digits (relative)
        "shadow_region": 1e-12,  # shadow regions in the unit (s, t) square: what a set identity or closed form leaves
        "shadow_projection": 1e-13,  # a point light's shadow vs its projected polygon (area, unit square)
        "shadow_projection_exact": 1e-14,  # a shadow scaled by a power of two: exact to a few ulps (unit square)
        "eee_refined_subset": 1e-9,  # the EEE-refined umbra inside U_sup: shapely clips of its polylines (area)
        "split_area": 1e-12,  # a split's pieces, cells and parallelograms: areas, what a set identity leaves (of patch)
        "rule_sum": 1e-14,  # a composite rule's weights or cell areas summing to 1 (relative)
        "piece_mask": 1e-13,  # per-cell fractions of a piece from shapely areas, of order 1 (absolute)
        "st_round_trip": 1e-13,  # polygon coordinates mapped onto a parallelogram and back to (s, t) < 1 (absolute)
        "special_pp_energy": 1e-6,  # special push-pull's own energy check (its default rtol): what it refines to
        "fan_integral": 1e-10,  # D entries and piece integrals vs a fan-triangulated conical rule of another order
        "fan_integral_abs": 1e-12,  # its absolute floor, for integrals near zero
        "polynomial_reproduction": 1e-11,  # degree < k polynomials pushed onto pieces, evaluated back (absolute)
        "regular_special_push": 1e-13,  # special push-pull on the four quarters vs basis.push_matrices (absolute)
        "dm_balance": 1e-5,  # a DM solve's balance residual, of emitted: the special push-pull projects across pieces
        "mesh_area": 1e-9,  # display triangles of a DM mesh summed per surface vs the surface's area (relative)
        "known_sides": 1e-12,  # known sides vs every point queried: the same V, other batches (absolute, W/m^2)
        "moments_green": 1e-14,  # support moments by Green's theorem vs the triangulated Gauss rule (absolute)
        "child_links_batched": 1e-14,  # children made in one array pass vs the per-link loop (relative and absolute)
        "exact_direct_point": 1e-12,  # the exact direct reference of a point light vs rho I h / r^3 (relative)
        "study_balance": 1e-9,  # a stability study's solve: balance relative to emitted
        "wedge_balance": 1e-8,  # masked weights of a 1e-4 rad wedge vs the coefficient power (measured 4e-9)
        "stiff_furnace_m1": 5e-3,  # M1 furnace at rho 0.9 shot to convergence: mean B vs exact (measured 0.13 %)
        "contact_closed_form": 0.05,  # mean floor radiosity by a perpendicular wall vs rho E F (Howell C-14)
        "exact_full_occlusion": 1e-14,  # exact visible form factor under a large occluder, of the unoccluded one
        "exact_unoccluded_fraction": 1e-12,  # exact visible fraction with occluders off the shaft (absolute)
        "clustering_same": 1e-9,  # clustered vs unclustered radiosity, relative max-abs (the same links survive)
        "clustering_balance": 1e-8,  # emitted - absorbed - escaped, relative to emitted (solved to 1e-11)
        "clustering_furnace": 1e-2,  # max relative error vs E / (1 - rho)
        "gauss_seidel_furnace": 1e-2,  # max relative error of B vs E / (1 - rho) (the refinement's accuracy, eps 1e-3)
        "gauss_seidel_same": 1e-9,  # Gauss-Seidel vs GMRES leaf coefficients on the same links, relative max-abs
        "gmres_dense": 1e-9,  # restarted GMRES (cold or warm start) vs a dense solve of the same system, relative max
        "link_layout": 1e-14,  # the frozen matvec on two paddings of the same links (a few ulp), relative max
        "inverse_homogeneous": 1e-10,  # T(S) = J S (relative)
        "inverse_homogeneous_abs": 1e-14,  # its absolute floor where B is near zero
        "inverse_fit": 1e-6,  # recovered emission / reflectance from an exact target (relative)
        "frozen_reproduce": 1e-3,  # frozen B vs solution.radiosity, max over a surface's points / max |B| there
        "frozen_replay": 1e-10,  # shooting replayed with the recomputed blocks vs the solver's coefficients
        "frozen_kernel": 1e-12,  # point_vectors vs point_link_kernel's dR
        "frozen_linear": 1e-10,  # B(aE1 + bE2) vs aB(E1) + bB(E2)
        "frozen_transpose": 1e-12,  # <A x, y> vs <x, A^T y>
        "frozen_fd": 1e-7,  # gradient vs the difference of two frozen solves (linear in E: only solve tolerance)
        "backend_lit_umbra": 5e-7,  # a backend's V where all or none of the emitter is seen: float32 ratio, 4 ulps of 1
    }
)


def pytest_addoption(parser):
    parser.addoption(
        "--regen", action="store_true", default=False, help="rewrite the committed reference data under tests/data"
    )


@pytest.fixture
def regen(request) -> bool:
    """True under ``pytest --regen``: tests with committed references write them instead of comparing."""
    return bool(request.config.getoption("--regen"))


@pytest.fixture
def strict_promotion():
    """JAX's strict dtype promotion for the test (no silent mixed-precision promotion)."""
    with jax.numpy_dtype_promotion("strict"):
        yield


@pytest.fixture(autouse=True)
def _float64_tests_promote_strictly(request):
    """Tests named ``*float64*`` (or parametrised with it), and float64 tests asking for ``x64``, run under strict
    dtype promotion (a float32 operand in them is an error)."""
    name = request.node.name
    wants = "float64" in name or ("x64" in request.fixturenames and "float32" not in name)
    if wants and not request.node.get_closest_marker("standard_promotion"):
        with jax.numpy_dtype_promotion("strict"):
            yield
    else:
        yield


def break_transport(monkeypatch, factor: float = 1.05) -> None:
    """Perturb the area transport by ``factor``: the kernel's delivery and the exact power links alike (links
    with exact power would otherwise repair the kernel's constant term). For tests of the energy check."""
    from wavjax import exact_power
    from wavjax import solver as solver_mod

    real = solver_mod.area_link_kernel
    real_apply = exact_power.apply

    def broken(*args, **kw):
        dR, er, ee, P = real(*args, **kw)
        return dR * factor, er, ee, P * factor

    def broken_apply(*args, **kw):
        dR, dH, exact, links = real_apply(*args, **kw)
        f = np.where(exact, factor, 1.0)[:, None, None]
        return dR * f, dH * f, exact, links

    monkeypatch.setattr(solver_mod, "area_link_kernel", broken)
    monkeypatch.setattr(exact_power, "apply", broken_apply)


def tol(dtype: str, what: str) -> float:
    """The tolerance for comparing ``what`` in ``dtype`` (KeyError if none is defined)."""
    return TOL[dtype][what]


def _proc_count(path: str, default: int) -> int:
    """Lines of a /proc file (or its one integer, for a /proc/sys value); ``default`` where Linux has none."""
    try:
        with open(path) as f:
            text = f.read()
    except OSError:
        return default
    return int(text) if path.startswith("/proc/sys/") else text.count("\n")


def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


# Compiled kernels are kept across modules (most modules solve the same padded shapes, and recompiling them per
# module cost minutes) until the process nears these limits; then they are dropped after the module.
MAP_SHARE = 0.4  # of vm.max_map_count: the suite's peak module compiles well under the rest
RSS_LIMIT = 6 << 30  # bytes of resident memory (the CI machine has 24 GiB)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_kernels():
    """Drop JAX's compiled executables after a module once the process holds many. Each one holds about six memory
    mappings; the whole suite compiles thousands, and past the kernel's limit (vm.max_map_count, 65530) XLA's
    compiler segfaulted late in the run (tests/test_visibility_exact.py, the last module)."""
    yield
    limit = _proc_count("/proc/sys/vm/max_map_count", 65530)
    if _proc_count("/proc/self/maps", 0) > MAP_SHARE * limit or _rss_bytes() > RSS_LIMIT:
        jax.clear_caches()


@pytest.fixture
def x64():
    """Enable float64 in JAX for the test (on for the whole suite already; kept so tests can say they need it)."""
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", before)


@pytest.fixture
def rng():
    """A seeded numpy generator (each test gets the same stream)."""
    return np.random.default_rng(20040621)


@pytest.fixture(scope="session")
def furnace_solve():
    """``furnace_solve(rho, eps, dtype)``: the furnace box (E = 1) solved with ``SolverConfig(eps=eps,
    dtype=dtype)`` (M3, the other settings default) once per run: several tests in several modules read it."""
    from wavjax.scenes import furnace_box

    done = {}

    def get(rho: float, eps: float, dtype: str):
        key = (rho, eps, dtype)
        if key not in done:
            done[key] = wj.solve(furnace_box(rho=rho, emission=1.0), wj.SolverConfig(basis="M3", eps=eps, dtype=dtype))
        return done[key]

    return get


def pytest_terminal_summary(terminalreporter):
    """The process's memory mappings at the end (see _release_compiled_kernels), where Linux reports them."""
    try:
        with open("/proc/self/maps") as f:
            n = sum(1 for _ in f)
    except OSError:
        return
    terminalreporter.write_line(f"memory mappings at the end of the run: {n}")
