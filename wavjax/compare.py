"""An independent path tracer beside wavjax: the same scene in Mitsuba 3, radiosity at the same points.

Conversion (``to_mitsuba_dict``) keeps wavjax's physics exactly:

- every Surface becomes a triangle mesh with the polygon's own counter-clockwise vertex order, so Mitsuba's
  geometric normal is wavjax's front normal; no vertex normals, no ``twosided``: Mitsuba's ``diffuse`` BSDF
  reflects on the front side only and is black on the back, and the back still blocks rays (opaque);
- diffuse reflectance rho per RGB channel (``*_rgb`` variants: no spectral upsampling);
- an emitting surface gets an ``area`` emitter of radiance E / pi (wavjax's emission is exitance, W/m^2,
  Lambertian), which Mitsuba emits from the front side only;
- a PointLight becomes a ``point`` emitter with the same intensity (W/sr).

Radiosity at a point x with front normal n is measured by a radiance probe: a ray from x + h n along -n,
handed to Mitsuba's ``path`` integrator, returns the outgoing radiance L_o(x) = B(x) / pi of a diffuse
surface (emission at the first hit plus next-event estimation of point and area lights with MIS, then
indirect light, all Mitsuba's own code). B = pi L_o, averaged over ``spp`` independent samples per point.
Why probes and not orthographic views or irradiance meters: a pixel of a view is a filtered average over its
footprint (shadow edges come out blurred), Mitsuba's ``irradiancemeter`` averages over a whole shape, and a
probe gives an unbiased estimate at exactly the sample points where wavjax's errors are measured, on any
polygon (masked supports included), with Mitsuba's light sampling doing the direct light.

The probes run vectorised in the ``llvm_ad_rgb`` variant (needs Debian's ``libllvm19``); without it the
``scalar_rgb`` variant traces them one ray at a time (correct, about 100x slower).

Mitsuba is optional (the ``[reference]`` extra); importing this module does not import it.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .geometry import triangulate_polygon_2d
from .scene import Scene

__all__ = [
    "MitsubaUnavailable",
    "MitsubaEstimate",
    "mitsuba_variant",
    "to_mitsuba_dict",
    "to_mitsuba",
    "mitsuba_radiosity",
    "direct_light_error",
    "PROBE_OFFSET",
]

PROBE_OFFSET = 1e-5  # probe origins sit this far (x scene radius) in front of their point
VARIANTS = ("llvm_ad_rgb", "scalar_rgb")  # preferred first
_PASS_RAYS = 1 << 20  # rays per vectorised pass (memory stays ~100 MB)


class MitsubaUnavailable(ImportError):
    """Mitsuba 3 is not installed, or none of its RGB variants runs here."""


_variant_cache: dict[str, str] = {}


_PROBE_SCRIPT = """
import sys, mitsuba as mi
mi.set_variant(sys.argv[1])
sc = mi.load_dict({"type": "scene", "s": {"type": "rectangle"}})
si = sc.ray_intersect(mi.Ray3f(mi.Point3f(0.2, 0.2, 1.0), mi.Vector3f(0.0, 0.0, -1.0)))
print("ok" if bool(si.is_valid()[0] if hasattr(si.is_valid(), "__len__") else si.is_valid()) else "no")
"""


def _works(variant: str) -> bool:
    """Trace one ray in a child process: a JIT variant with the wrong libLLVM aborts the whole process."""
    import subprocess
    import sys

    try:
        r = subprocess.run(
            [sys.executable, "-c", _PROBE_SCRIPT, variant], capture_output=True, text=True, timeout=120, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0 and r.stdout.strip().endswith("ok")


def _buffer(mi, arr: np.ndarray):
    """A flat mesh buffer in the active variant's array type (numpy is what the scalar variant takes)."""
    flat = np.ascontiguousarray(arr).ravel()
    if mi.variant().startswith("scalar"):
        return flat
    return (mi.UInt32 if flat.dtype == np.uint32 else mi.Float)(flat)


def mitsuba_variant(preferred: str | None = None):
    """Import mitsuba and set a working RGB variant (``preferred``, else llvm_ad_rgb, else scalar_rgb).

    Returns the mitsuba module. Raises MitsubaUnavailable when it is not installed or nothing runs.
    """
    try:
        import mitsuba as mi
    except ImportError as exc:
        raise MitsubaUnavailable(
            "wavjax.compare needs Mitsuba 3: pip install 'wavjax[reference]' (or mitsuba==3.9.1)"
        ) from exc
    choices = (preferred,) if preferred else VARIANTS
    if preferred is not None and preferred not in VARIANTS:
        raise ValueError(f"variant: {preferred!r} is not one of {', '.join(VARIANTS)}")
    for v in choices:
        ok = _variant_cache.get(v)
        if ok is None:
            ok = _variant_cache[v] = "ok" if _works(v) else "no"
        if ok == "ok":
            mi.set_variant(v)
            return mi
    raise MitsubaUnavailable(
        f"no Mitsuba variant of {', '.join(choices)} runs here (llvm_ad_rgb needs Debian's libllvm19)"
    )


def _triangles(surface) -> tuple[np.ndarray, np.ndarray]:
    """Vertices f[k, 3] and counter-clockwise triangles i[m, 3] of a surface's polygon."""
    tri = triangulate_polygon_2d(surface.polygon2d)
    if len(tri) == 0:
        raise ValueError(f"surface {surface.name!r}: its polygon triangulates to nothing")
    return surface.vertices, tri


def to_mitsuba_dict(scene: Scene, mi=None) -> dict:
    """The Mitsuba scene dictionary of a wavjax Scene (see the module docstring for the physics)."""
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a wavjax Scene, got {type(scene).__name__}")
    mi = mi or mitsuba_variant()
    d: dict = {"type": "scene"}
    for i, s in enumerate(scene.surfaces):
        verts, tri = _triangles(s)
        # the triangles must keep the polygon's orientation: Mitsuba's front is the right-hand side
        n = np.cross(verts[tri[:, 1]] - verts[tri[:, 0]], verts[tri[:, 2]] - verts[tri[:, 0]])
        if np.any(n @ s.normal <= 0):
            raise ValueError(f"surface {s.name!r}: a triangle of its polygon faces backwards")
        props = mi.Properties()
        props["bsdf"] = mi.load_dict(
            {"type": "diffuse", "reflectance": {"type": "rgb", "value": s.reflectance.tolist()}}
        )
        if s.is_emitter:
            props["emitter"] = mi.load_dict(
                {"type": "area", "radiance": {"type": "rgb", "value": (s.emission / math.pi).tolist()}}
            )
        mesh = mi.Mesh(f"surface_{i}", len(verts), len(tri), props=props, has_vertex_normals=False)
        params = mi.traverse(mesh)
        params["vertex_positions"] = _buffer(mi, np.asarray(verts, np.float32))
        params["faces"] = _buffer(mi, np.asarray(tri, np.uint32))
        params.update()
        d[f"surface_{i}"] = mesh
    for j, p in enumerate(scene.point_lights):
        if np.any(p.intensity > 0):
            d[f"point_{j}"] = {
                "type": "point",
                "position": p.position.tolist(),
                "intensity": {"type": "rgb", "value": p.intensity.tolist()},
            }
    d["integrator"] = {"type": "path", "max_depth": -1}
    return d


def to_mitsuba(scene: Scene, variant: str | None = None):
    """The Mitsuba scene (``mi.Scene``) of a wavjax Scene, in a working RGB variant."""
    mi = mitsuba_variant(variant)
    return mi.load_dict(to_mitsuba_dict(scene, mi))


@dataclass
class MitsubaEstimate:
    """Mitsuba's radiosity at sample points: per surface name, the mean and its standard error."""

    values: dict[str, np.ndarray]  # name -> f[N, 3] RGB radiosity (W/m^2)
    stderr: dict[str, np.ndarray]  # name -> f[N, 3] standard error of the mean
    spp: int
    seconds: float  # wall time of the probes, less Dr.Jit's kernel compilation; scene conversion excluded
    compile_seconds: float  # Dr.Jit's code generation and LLVM compilation during the probes
    variant: str
    settings: dict = field(default_factory=dict)

    def stacked(self) -> np.ndarray:
        return np.concatenate([self.values[s] for s in self.values])

    def stacked_stderr(self) -> np.ndarray:
        return np.concatenate([self.stderr[s] for s in self.stderr])


def _check_points(scene: Scene, points: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name -> (points f[N, 3] float64, unit normal f[3]); points must lie on their surface's plane."""
    if not isinstance(points, dict) or not points:
        raise ValueError("points: give a dict surface name -> f[N, 3] (e.g. Reference.points)")
    out = {}
    for name, pts in points.items():
        s = scene.surfaces[scene.surface_index(name)]
        p = np.asarray(pts, np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise ValueError(f"points[{name!r}]: expected finite f[N, 3], got shape {p.shape}")
        off = np.abs((p - s.frame[0]) @ s.normal)
        size = float(np.ptp(s.vertices, axis=0).max())
        if off.size and float(off.max()) > 1e-6 * size:
            raise ValueError(f"points[{name!r}]: a point lies {float(off.max()):.3g} off the surface's plane")
        out[s.name] = (p, s.normal)
    return out


_samplers: dict[str, object] = {}


def _sampler(mi):
    """One sampler per variant, reused: Dr.Jit reuses a compiled kernel only once the sampler's state has settled."""
    if mi.variant() not in _samplers:
        _samplers[mi.variant()] = mi.load_dict({"type": "independent"})
    return _samplers[mi.variant()]


def _probe_llvm(mi, msc, integrator, o: np.ndarray, d: np.ndarray, spp: int, seed: int):
    """Sum and sum of squares f[N, 3] of spp radiance samples along rays (o, d), vectorised passes."""
    import drjit as dr

    n = len(o)
    per_pass = max(1, min(spp, _PASS_RAYS // max(n, 1)))
    s1 = np.zeros((n, 3))
    s2 = np.zeros((n, 3))
    done = 0
    compile_ms = 0.0
    sampler = _sampler(mi)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # drop what came before
    while done < spp:
        k = min(per_pass, spp - done)
        oo = np.repeat(o, k, axis=0).astype(np.float32)
        dd = np.repeat(d, k, axis=0).astype(np.float32)
        sampler.seed(dr.opaque(mi.UInt32, (seed * 7919 + done) % (1 << 32)), n * k)
        ray = mi.RayDifferential3f(mi.Point3f(oo[:, 0], oo[:, 1], oo[:, 2]), mi.Vector3f(dd[:, 0], dd[:, 1], dd[:, 2]))
        L, _, _ = integrator.sample(msc, sampler, ray)
        dr.eval(L)  # one kernel for the three channels
        L = np.asarray(L, np.float64).reshape(3, n, k).transpose(1, 2, 0)
        s1 += L.sum(axis=1)
        s2 += (L * L).sum(axis=1)
        done += k
        compile_ms += sum(h.get("codegen_time", 0.0) + h.get("backend_time", 0.0) for h in dr.kernel_history())
    return s1, s2, 1e-3 * compile_ms


def _probe_scalar(mi, msc, integrator, o: np.ndarray, d: np.ndarray, spp: int, seed: int):
    """As _probe_llvm, one ray at a time (the scalar variant has no vectorised rays)."""
    n = len(o)
    s1 = np.zeros((n, 3))
    s2 = np.zeros((n, 3))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, 1)
    for i in range(n):
        ray = mi.RayDifferential3f(mi.Point3f(*o[i]), mi.Vector3f(*d[i]))
        for _ in range(spp):
            L, _, _ = integrator.sample(msc, sampler, ray)
            v = np.array([L[0], L[1], L[2]], np.float64)
            s1[i] += v
            s2[i] += v * v
            sampler.advance()
    return s1, s2, 0.0


def mitsuba_radiosity(
    scene: Scene,
    points: dict,
    spp: int,
    *,
    variant: str | None = None,
    seed: int = 0,
    mi_scene=None,
    warmup: bool = True,
    max_depth: int = -1,
) -> MitsubaEstimate:
    """Mitsuba's path-traced radiosity B = pi L_o at sample points (radiance probes, see the module docstring).

    points: surface name -> f[N, 3] on that surface (e.g. ``Reference.points``); spp: samples per point.
    ``max_depth``: Mitsuba's path length (-1: unbounded, Russian roulette; 2: direct light only).
    ``mi_scene`` reuses a converted scene; ``warmup`` traces one sample per point first (twice), so that
    Mitsuba's kernels are compiled before the timed probes; whatever compilation still happens in them is
    measured by Dr.Jit's kernel history and reported as ``compile_seconds``, apart from ``seconds``, as
    wavjax's ``solve_seconds`` leaves out JAX's compilation.
    """
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
        raise ValueError(f"spp: a positive integer (samples per point), got {spp!r}")
    pts = _check_points(scene, points)
    mi = mitsuba_variant(variant)
    msc = mi_scene if mi_scene is not None else mi.load_dict(to_mitsuba_dict(scene, mi))
    if (
        isinstance(max_depth, bool)
        or not isinstance(max_depth, (int, np.integer))
        or not (max_depth == -1 or max_depth >= 1)
    ):
        raise ValueError(f"max_depth: -1 (unbounded) or a positive integer, got {max_depth!r}")
    integrator = msc.integrator() if max_depth == -1 else mi.load_dict({"type": "path", "max_depth": int(max_depth)})
    h = PROBE_OFFSET * max(scene.bounding_radius, 1e-12)
    o = np.concatenate([p + h * n for p, n in pts.values()])
    d = np.concatenate([np.broadcast_to(-n, p.shape) for p, n in pts.values()])
    probe = _probe_llvm if mi.variant().startswith("llvm") else _probe_scalar
    if warmup and probe is _probe_llvm:
        for w in range(2):  # the second call compiles the kernel that every later call reuses
            probe(mi, msc, integrator, o, d, 1, seed + 1_000_003 + w)
    t0 = time.perf_counter()
    s1, s2, compile_seconds = probe(mi, msc, integrator, o, d, int(spp), seed)
    seconds = time.perf_counter() - t0 - compile_seconds
    mean = s1 / spp
    var = np.maximum(s2 / spp - mean * mean, 0.0) * (spp / max(spp - 1, 1))
    B, err = math.pi * mean, math.pi * np.sqrt(var / spp)
    values, stderr, start = {}, {}, 0
    for name, (p, _) in pts.items():
        values[name] = B[start : start + len(p)]
        stderr[name] = err[start : start + len(p)]
        start += len(p)
    return MitsubaEstimate(
        values,
        stderr,
        int(spp),
        seconds,
        compile_seconds,
        mi.variant(),
        {"seed": seed, "probe_offset": h, "max_depth": max_depth},
    )


def direct_light_error(solution, surfaces, n: int = 24) -> dict:
    """Error of a solution's direct light against the exact direct light (float64), on surfaces' n x n grids.

    The scene is solved again with the same settings for its emitters' own shots only (so the solution holds
    the direct light and nothing else), then compared with ``exact_direct_radiosity`` at the grid points:
    relative L2 over every point and channel, and max |error| / max reference. Needs emitters that do not
    reflect (point lights, rho = 0 panels): otherwise a light's first shot would carry reflected light too.
    """
    from .convergence import ConvergenceWarning
    from .reference.converged import relative_l2, sample_points
    from .reference.exact import exact_direct_radiosity
    from .solver import solve

    scene = solution.scene
    for s in scene.surfaces:
        if s.is_emitter and np.any(s.reflectance > 0):
            raise ValueError(f"direct_light_error: emitting surface {s.name!r} reflects; no clean direct part")
    emitters = {p.name for p in scene.point_lights if np.any(p.intensity > 0)} | {
        s.name for s in scene.surfaces if s.is_emitter
    }
    t0 = time.perf_counter()
    with warnings.catch_warnings():  # stopping after the emitters' shots is the point here, not a failure
        warnings.simplefilter("ignore", ConvergenceWarning)
        direct = solve(scene, solution.config.replace(max_shots=len(emitters), progress=False))
    shooters = {h["shooter"] for h in direct.history}
    if shooters != emitters:
        raise ValueError(f"direct_light_error: the first shots were {sorted(shooters)}, not the emitters")
    pts = sample_points(scene, surfaces, n)
    B = np.concatenate([direct.radiosity(p, s) for s, p in pts.items()])
    R = np.concatenate([exact_direct_radiosity(scene, s, p) for s, p in pts.items()])
    peak = float(np.max(np.abs(R)))
    return {
        "reference": "exact direct light (wavjax.reference.exact_direct_radiosity, float64)",
        "measured": "the emitters' own shots, solved again with the same settings",
        "surfaces": list(pts),
        "points_per_axis": int(n),
        "l2_error": relative_l2(B, R),
        "max_error": float(np.max(np.abs(B - R))) / peak if peak > 0 else 0.0,
        "seconds": time.perf_counter() - t0,
    }


# --------------------------------------------------------------------------- error against time, both renderers

COMPARE_COLUMNS = [
    "renderer",
    "method",
    "setting",
    "seconds",
    "compile_seconds",
    "l2_error",
    "max_error",
    "noise",
    "patches",
]
DEFAULT_SPP = (4, 16, 64, 256, 1024, 4096)
DEFAULT_METHODS = ("M3", "M3+dm")
ERROR_LEVELS = (0.1, 0.03, 0.01, 0.003)


def _parse_method(m: str) -> tuple[str, bool]:
    basis, _, dm = m.partition("+")
    if basis not in ("M1", "M2", "M3") or dm not in ("", "dm"):
        raise ValueError(f"methods: {m!r} is not one of M1, M2, M3, optionally with '+dm' (e.g. M3+dm)")
    return basis, dm == "dm"


@dataclass
class CompareResult:
    rows: list[dict]
    csv: object
    plot: object
    reference: object
    table: list[dict]


def _errors(B: np.ndarray, R: np.ndarray) -> tuple[float, float]:
    from .reference.converged import relative_l2

    peak = float(np.max(np.abs(R)))
    return relative_l2(B, R), float(np.max(np.abs(B - R))) / peak if peak > 0 else float("inf")


def time_to_reach(rows: list[dict], renderer: str, level: float) -> tuple[float, str] | None:
    """The shortest measured time at which a renderer's error is <= level, with the run's method and setting."""
    ok = [r for r in rows if r["renderer"] == renderer and float(r["l2_error"]) <= level]
    if not ok:
        return None
    best = min(ok, key=lambda r: float(r["seconds"]))
    return float(best["seconds"]), f"{best['method']} {best['setting']}"


def speed_table(rows: list[dict], levels=ERROR_LEVELS) -> list[dict]:
    """Per error level: the time each renderer needed to reach it (measured runs only) and which is faster."""
    out = []
    for lv in levels:
        w, m = time_to_reach(rows, "wavjax", lv), time_to_reach(rows, "mitsuba", lv)
        if w and m:
            faster, ratio = ("wavjax", m[0] / w[0]) if w[0] <= m[0] else ("mitsuba", w[0] / m[0])
        else:
            faster, ratio = ("wavjax" if w else "mitsuba" if m else "neither"), None
        out.append({"level": lv, "wavjax": w, "mitsuba": m, "faster": faster, "ratio": ratio})
    return out


def read_compare_csv(path) -> list[dict]:
    """The rows of a compare.csv, values as written (``speed_table`` reads the numbers it needs)."""
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _fmt_seconds(t: float) -> str:
    return f"{t:.2g} s" if t < 10 else f"{t:.0f} s"


def speed_table_markdown(scenes: dict, levels=ERROR_LEVELS) -> str:
    """The README's table: per scene (label -> compare rows) and error level, who reaches it first, by how much."""
    out = [
        "| scene (reference) | L2 error | wavjax: time (setting) | Mitsuba: time (spp) | faster |",
        "|---|---|---|---|---|",
    ]
    for label, rows in scenes.items():
        for r in speed_table(rows, levels):
            w, m = r["wavjax"], r["mitsuba"]
            ws = f"{_fmt_seconds(w[0])} ({w[1]})" if w else "not reached"
            ms = f"{_fmt_seconds(m[0])} ({m[1].split()[-1]})" if m else "not reached"
            if r["ratio"] is not None:
                verdict = f"**{r['faster']}**, {r['ratio']:.1f}x"
            else:
                verdict = "-" if r["faster"] == "neither" else f"**{r['faster']}** (only one)"
            out.append(f"| {label} | {100 * r['level']:g} % | {ws} | {ms} | {verdict} |")
    return "\n".join(out)


def plot_compare(rows: list[dict], path, title: str = "") -> object:
    """Log-log relative L2 error against time: a curve per wavjax method and one for Mitsuba (spp labelled)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.4), dpi=110)
    colours = {"M1": "C0", "M2": "C1", "M3": "C2"}
    for method in sorted({r["method"] for r in rows if r["renderer"] == "wavjax"}):
        sel = [r for r in rows if r["renderer"] == "wavjax" and r["method"] == method]  # in the sweep's order
        x, y = [float(r["seconds"]) for r in sel], [float(r["l2_error"]) for r in sel]
        ax.loglog(
            x, y, "s--" if "dm" in method else "o-", color=colours.get(method[:2]), ms=4, label=f"wavjax {method}"
        )
    sel = [r for r in rows if r["renderer"] == "mitsuba"]  # in the order of spp
    if sel:
        x, y = [float(r["seconds"]) for r in sel], [float(r["l2_error"]) for r in sel]
        ax.loglog(x, y, "^-", color="C3", ms=4, label="Mitsuba 3 path tracer")
        noise = [float(r["noise"]) for r in sel]
        if any(v > 0 for v in noise):  # where the error leaves the noise, Mitsuba and the reference disagree
            ax.loglog(x, noise, ":", color="C3", lw=1, label="Mitsuba's own noise (standard error)")
        for r, xi, yi in zip(sel, x, y, strict=True):
            ax.annotate(r["setting"], (xi, yi), textcoords="offset points", xytext=(3, 3), fontsize=6, color="C3")
    ax.set_xlabel("time (s; JIT compilation excluded for both)")
    ax.set_ylabel("relative L2 error")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def run_compare(
    config_path,
    spp=DEFAULT_SPP,
    methods=DEFAULT_METHODS,
    values=None,
    out_dir=None,
    progress=True,
    seed=0,
    repeat: int = 1,
) -> CompareResult:
    """wavjax (methods x the sweep's values) and Mitsuba (spp list) on a sweep config's scene, timed in this
    process and measured against the sweep's reference at the same points; writes compare.csv and compare.png.
    ``repeat``: runs per setting; the time reported is their median (the error is that of the first run).
    """
    import csv
    from pathlib import Path

    from .runtime import enable_x64
    from .solver import solve
    from .studies.sweep import load_sweep, sweep_reference

    rc, spec = load_sweep(config_path)
    if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
        raise ValueError(f"repeat: a positive integer, got {repeat!r}")
    spp = [int(s) for s in spp]
    if not spp or any(s < 1 for s in spp):
        raise ValueError(f"spp: give positive sample counts, got {spp!r}")
    parsed = [(m, *_parse_method(m)) for m in methods]
    values = list(spec.values if values is None else values)
    out = Path(out_dir).resolve() if out_dir is not None else spec.out_dir
    out.mkdir(parents=True, exist_ok=True)
    scene, base = rc.scene, rc.solver.replace(progress=False)
    mi = mitsuba_variant()  # fail before any solve when Mitsuba is missing
    if spec.reference == "converged" or base.dtype == "float64":  # the converged reference solves in float64
        enable_x64()
    ref = sweep_reference(scene, spec)
    R = ref.stacked()
    say = print if progress else (lambda *a, **k: None)
    rows = []
    for name, basis, dm in parsed:
        for v in values:
            cfg = base.replace(basis=basis, discontinuities=dm, **{spec.param: v})
            sol = solve(scene, cfg)
            times = [sol.stats["solve_seconds"]] + [solve(scene, cfg).stats["solve_seconds"] for _ in range(repeat - 1)]
            B = np.concatenate([sol.radiosity(ref.points[s], s) for s in ref.points])
            l2, mx = _errors(B, R)
            st = sol.stats
            row = dict(renderer="wavjax", method=name, setting=f"{spec.param}={v:g}", seconds=float(np.median(times)))
            row.update(
                compile_seconds=st["compile_seconds"], l2_error=l2, max_error=mx, noise="", patches=st["patches"]
            )
            rows.append(row)
            say(f"wavjax {name} {spec.param}={v:g}: {np.median(times):.3g} s, L2 {l2:.3g}")
    msc = mi.load_dict(to_mitsuba_dict(scene, mi))
    mitsuba_radiosity(scene, ref.points, 1, mi_scene=msc, seed=seed + 999)  # compile Mitsuba's kernels once
    for k in spp:
        est = mitsuba_radiosity(scene, ref.points, k, mi_scene=msc, seed=seed + k, warmup=False)
        times = [est.seconds] + [
            mitsuba_radiosity(scene, ref.points, k, mi_scene=msc, seed=seed + k + i, warmup=False).seconds
            for i in range(1, repeat)
        ]
        B = est.stacked()
        l2, mx = _errors(B, R)
        noise = float(np.linalg.norm(est.stacked_stderr()) / np.linalg.norm(R))
        row = dict(renderer="mitsuba", method=est.variant, setting=f"spp={k}", seconds=float(np.median(times)))
        row.update(compile_seconds=est.compile_seconds, l2_error=l2, max_error=mx, noise=noise, patches="")
        rows.append(row)
        say(f"mitsuba {est.variant} spp={k}: {np.median(times):.3g} s, L2 {l2:.3g} (its own noise {noise:.3g})")
    csv_path = out / "compare.csv"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, COMPARE_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    title = f"{scene.name}: wavjax and Mitsuba 3 against the {ref.kind} reference, {len(R)} points"
    plot = plot_compare(rows, out / "compare.png", title)
    return CompareResult(rows, csv_path, plot, ref, speed_table(rows))


def main(argv=None) -> int:
    """``python -m wavjax compare CONFIG [--spp ...] [--methods ...] [--values ...] [--out DIR]``."""
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m wavjax compare",
        description="Error against time of wavjax settings and Mitsuba 3 sample counts on a sweep config's scene, "
        "both timed in this process against the sweep's reference (compare.csv, compare.png).",
    )
    p.add_argument("config", help="TOML sweep config (a [sweep] table: receivers, points, reference, values)")
    p.add_argument("--spp", type=int, nargs="+", default=list(DEFAULT_SPP), help="Mitsuba samples per point")
    p.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), help="wavjax methods, e.g. M2 M3 M3+dm")
    p.add_argument("--values", type=float, nargs="+", help="values of the swept setting (default: the config's)")
    p.add_argument("--out", help="output folder (default: the config's out_dir)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=1, help="runs per setting; the median time is reported")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    res = run_compare(a.config, a.spp, a.methods, a.values, a.out, progress=not a.quiet, seed=a.seed, repeat=a.repeat)
    for row in res.table:
        w, m = row["wavjax"], row["mitsuba"]
        ws = f"{w[0]:.3g} s ({w[1]})" if w else "not reached"
        ms = f"{m[0]:.3g} s ({m[1]})" if m else "not reached"
        ratio = f", {row['ratio']:.3g}x faster" if row["ratio"] else ""
        print(f"  L2 <= {row['level']:g}: wavjax {ws}, Mitsuba {ms}: {row['faster']}{ratio}")
    print(f"wrote {res.csv}\nwrote {res.plot}")
    return 0
