"""TOML configs: scenes (``configs/scenes/*.toml``) and runs (scene + solver + cameras + output).

A scene config has exactly one geometry source (``generator``, ``radiance``,
``mesh``, or ``scene`` naming another scene config) plus optional extra
``[[surface]]`` and ``[[point_light]]`` entries and ``[camera.NAME]`` tables.
A run config may add ``[solver]`` (SolverConfig keys) and ``[output]``.
Unknown keys are errors that name the key and the file.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..config import SolverConfig
from ..scene import PointLight, Scene, SceneError, Surface
from .errors import MAX_INCLUDE_DEPTH, IncludeError

__all__ = ["RunConfig", "load_config", "load_scene_config"]

SCENE_KEYS = {
    "name",
    "generator",
    "generator_args",
    "radiance",
    "mesh",
    "scene",
    "scale",
    "surface_units",
    "segments",
    "surface",
    "point_light",
    "camera",
    "description",
}
RUN_KEYS = {"solver", "output", "sweep", "experiment"}
OUTPUT_KEYS = {"surfaces", "resolution", "camera", "width", "height", "wireframe", "exposure", "reference"}


@dataclass
class RunConfig:
    path: Path
    scene: Scene
    solver: SolverConfig
    cameras: dict = field(default_factory=dict)  # name -> dict(position, look_at, up, fov)
    output: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)  # sweep / experiment tables for experiment scripts
    skipped: list = field(default_factory=list)  # loader warnings (file, line, word)


def _read(path: Path) -> dict:
    if not path.exists():
        raise ValueError(f"config file {path} does not exist")
    if not path.is_file():
        raise ValueError(f"config file {path} is not a file")
    try:
        return tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a TOML text file (not UTF-8: {exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: invalid TOML: {exc}") from exc


def _check_keys(d: dict, allowed: set, where: str):
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ValueError(
            f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(sorted(allowed))}"
        )


def _entries(items, cls, keys, where):
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise ValueError(f"{where}[{i}] must be a table")
        _check_keys(item, keys, f"{where}[{i}]")
        try:
            out.append(cls(**item))
        except TypeError as exc:  # a required key is missing
            raise ValueError(f"{where}[{i}]: {exc}") from exc
        except ValueError as exc:
            raise SceneError(f"{where}[{i}]: {exc}") from exc
    return out


def load_scene_config(
    path, data: dict | None = None, allowed_extra: set = frozenset(), _chain: tuple = ()
) -> tuple[Scene, dict, list]:
    """Scene, cameras and loader warnings of a scene config (or the scene part of a run config).

    ``scale`` multiplies the lengths of the geometry source (generator, radiance, mesh or scene);
    ``[[surface]]`` and ``[[point_light]]`` entries are in the final units, so ``scale`` with
    ``[[surface]]`` entries is refused as ambiguous unless ``surface_units = "final"`` says so."""
    from ..scenes import GENERATORS

    path = Path(path)
    real = path.resolve()
    if real in _chain:
        raise IncludeError(f"{path}: scene includes itself ({' > '.join(p.name for p in (*_chain, real))})")
    if len(_chain) >= MAX_INCLUDE_DEPTH:
        raise IncludeError(f"{path}: scene configs nested more than {MAX_INCLUDE_DEPTH} deep")
    _chain = (*_chain, real)
    d = _read(path) if data is None else data
    _check_keys(d, SCENE_KEYS | set(allowed_extra), str(path))
    sources = [k for k in ("generator", "radiance", "mesh", "scene") if k in d]
    extra_surfaces = d.get("surface", [])
    if len(sources) > 1:
        raise ValueError(f"{path}: give one geometry source, not {' and '.join(sources)}")
    base = path.parent
    surfaces: list[Surface] = []
    lights: list[PointLight] = []
    cameras: dict = {}
    skipped: list = []
    scale = d.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
        raise ValueError(f"{path}: scale: must be a positive finite number, got {scale!r}")
    scale = float(scale)
    units = d.get("surface_units")
    if units is not None and units != "final":
        raise ValueError(f'{path}: surface_units: only "final" ([[surface]] entries not scaled), got {units!r}')
    if scale != 1.0 and extra_surfaces and units is None:
        raise ValueError(
            f"{path}: scale = {scale:g} with [[surface]] entries: scale applies to the geometry source only and "
            '[[surface]] vertices are taken in final units; give them scaled and say surface_units = "final", '
            "or drop scale"
        )
    if scale != 1.0 and not sources:
        raise ValueError(
            f"{path}: scale = {scale:g} but no geometry source (generator, radiance, mesh, scene) to scale"
        )
    if "generator" in d:
        name = d["generator"]
        if name not in GENERATORS:
            raise ValueError(f"{path}: generator: unknown {name!r}; known: {', '.join(sorted(GENERATORS))}")
        args = d.get("generator_args", {})
        try:
            gen = GENERATORS[name](**args)
        except TypeError as exc:
            raise ValueError(f"{path}: generator_args for {name!r}: {exc}") from exc
        if scale != 1.0:
            gen = gen.scaled(scale)
        surfaces, lights = list(gen.surfaces), list(gen.point_lights)
    elif "radiance" in d:
        from .radiance import load_radiance

        files = d["radiance"] if isinstance(d["radiance"], list) else [d["radiance"]]
        segments = d.get("segments", 12)
        if isinstance(segments, bool) or not isinstance(segments, int):
            raise ValueError(f"{path}: segments: must be an integer >= 3, got {segments!r}")
        res = load_radiance([base / f for f in files], segments=segments, scale=scale)
        surfaces, skipped = list(res.surfaces), list(res.skipped)
    elif "mesh" in d:
        from .mesh import read_mesh

        res = read_mesh(base / d["mesh"], scale=scale)
        surfaces, skipped = list(res.surfaces), list(res.skipped)
    elif "scene" in d:
        inner, cameras, skipped = load_scene_config(base / d["scene"], _chain=_chain)
        if scale != 1.0:
            inner = inner.scaled(scale)
        surfaces, lights = list(inner.surfaces), list(inner.point_lights)
    elif not extra_surfaces:
        raise ValueError(f"{path}: no geometry: give generator, radiance, mesh, scene or [[surface]] entries")
    surfaces += _entries(extra_surfaces, Surface, {"name", "vertices", "reflectance", "emission"}, f"{path}: surface")
    lights += _entries(d.get("point_light", []), PointLight, {"name", "position", "intensity"}, f"{path}: point_light")
    for cname, cam in d.get("camera", {}).items():
        if not isinstance(cam, dict):
            raise ValueError(f"{path}: camera.{cname} must be a table")
        _check_keys(cam, {"position", "look_at", "up", "fov"}, f"{path}: camera.{cname}")
        _check_camera(cam, f"{path}: camera.{cname}")
        cameras[cname] = cam
    try:
        scene = Scene(
            surfaces, lights, name=d.get("name", path.stem), metadata={"source": str(path), "skipped": skipped}
        )
    except SceneError as exc:
        raise SceneError(f"{path}: {exc}") from exc
    return scene, cameras, skipped


def _check_camera(cam: dict, where: str) -> None:
    """A camera table that the renderer accepts, checked at load time rather than after the solve."""
    from ..display.camera import Camera

    try:
        Camera.from_dict(cam)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from exc


def check_output(output: dict, scene: Scene, cameras: dict, where: str) -> None:
    """``[output]`` values checked before the solve (they are used only after it)."""
    if not isinstance(output, dict):
        raise ValueError(f"{where} must be a table")
    for key, lo, hi in (("resolution", 2, 4096), ("width", 1, 16384), ("height", 1, 16384)):
        v = output.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi):
            raise ValueError(f"{where}: {key}: an integer in [{lo}, {hi}], got {v!r}")
    if "wireframe" in output and not isinstance(output["wireframe"], bool):
        raise ValueError(f"{where}: wireframe: true or false, got {output['wireframe']!r}")
    exp = output.get("exposure")
    if exp is not None and (
        isinstance(exp, bool) or not isinstance(exp, (int, float)) or not math.isfinite(exp) or exp <= 0
    ):
        raise ValueError(f"{where}: exposure: a positive finite number, got {exp!r}")
    surfs = output.get("surfaces")
    if surfs is not None:
        if not isinstance(surfs, list) or not all(isinstance(x, str) for x in surfs):
            raise ValueError(f"{where}: surfaces: a list of surface names, got {surfs!r}")
        for name in surfs:
            try:
                scene.surface_index(name)
            except ValueError as exc:
                raise ValueError(f"{where}: surfaces: {exc}") from exc
    cam = output.get("camera")
    if cam is not None and (not isinstance(cam, str) or cam not in cameras):
        raise ValueError(
            f"{where}: camera: {cam!r} is not a camera of the config (has: {', '.join(sorted(cameras)) or 'none'})"
        )


def load_config(path) -> RunConfig:
    """A run config: scene (inline or by reference) plus [solver], [output] and experiment tables."""
    path = Path(path)
    d = _read(path)
    solver = d.get("solver", {})
    if not isinstance(solver, dict):
        raise ValueError(f"{path}: [solver] must be a table")
    scene, cameras, skipped = load_scene_config(path, d, allowed_extra=RUN_KEYS)
    output = d.get("output", {})
    if not isinstance(output, dict):
        raise ValueError(f"{path}: [output] must be a table")
    _check_keys(output, OUTPUT_KEYS, f"{path}: [output]")
    check_output(output, scene, cameras, f"{path}: [output]")
    try:
        cfg = SolverConfig.from_dict(solver, where=f"{path}: [solver]")
    except ValueError as exc:
        msg = str(exc)
        raise type(exc)(msg if msg.startswith(f"{path}:") else f"{path}: [solver] {msg}") from exc
    extra = {k: d[k] for k in ("sweep", "experiment") if k in d}
    return RunConfig(path, scene, cfg, cameras, output, extra, skipped)
