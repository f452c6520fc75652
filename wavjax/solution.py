"""A solved radiosity: the patch trees with their coefficients, evaluation, save/load."""

from __future__ import annotations

import hashlib
import json
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from .basis import CHILD_OFFSETS, legendre_2d
from .checks import reject_tracer
from .config import SolverConfig
from .geometry import to_st
from .hierarchy import SplitKind
from .scene import Scene, SceneError, scene_digest

__all__ = [
    "Solution",
    "SolutionFileError",
    "SolutionVersionError",
    "SolutionChecksumError",
    "SolutionMismatchError",
    "MissingLinksError",
    "PointsOffSurfaceError",
    "FORMAT_VERSION",
    "ShotLinks",
    "SHOOTER_KINDS",
    "scene_to_dict",
]

SHOOTER_KINDS = ("surface", "light")  # what a shot's ``shooter`` indexes: scene.surfaces or scene.point_lights


@dataclass
class ShotLinks:
    """The accepted links of one shot (recorded with ``record_links``)."""

    shooter: int  # index into scene.surfaces or scene.point_lights, as shooter_kind says
    emitter: np.ndarray  # node index (or -1 for a point light)
    receiver: np.ndarray
    V_q: np.ndarray  # f[L, Q] visible fractions at the receiver's quadrature nodes
    shooter_kind: str = "surface"  # one of SHOOTER_KINDS
    # links whose constant row comes from power links (source node, receiver, rule): see wavjax.exact_power
    exact: np.ndarray | None = None  # b[L]
    power_emitter: np.ndarray | None = None  # i[M]
    power_receiver: np.ndarray | None = None  # i[M]
    power_rule: np.ndarray | None = None  # u8[M]
    power_rows: np.ndarray | None = None  # f[M, n2] their rows where a solve kept them (galerkin), else None

    def __post_init__(self):
        if self.shooter_kind not in SHOOTER_KINDS:
            raise ValueError(f"ShotLinks.shooter_kind must be one of {SHOOTER_KINDS}, got {self.shooter_kind!r}")
        if int(self.shooter) < 0:
            raise ValueError(f"ShotLinks.shooter must be an index >= 0 (shooter_kind says what of), got {self.shooter}")

    @property
    def is_light(self) -> bool:
        return self.shooter_kind == "light"


class Solution:
    def __init__(self, scene: Scene, config: SolverConfig, hierarchy, stats: dict, links=None, history=None):
        self.scene = scene
        self.config = config
        self.hierarchy = hierarchy
        self.stats = stats
        self.links = links or []
        self.history = history or []

    # -- evaluation -----------------------------------------------------------------------------------------
    def locate(self, points: np.ndarray, surface, clamp: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Leaf node containing each point and the point's (s, t) in that leaf: (i[N], f[N, 2]).

        Points farther than ``ON_SURFACE_RTOL`` x the surface's diameter from its plane or from its polygon
        raise ``PointsOffSurfaceError``; ``clamp=True`` moves them to the nearest point of the polygon."""
        h = self.hierarchy
        si = self.scene.surface_index(surface)
        if not isinstance(clamp, (bool, np.bool_)):
            raise ValueError(f"clamp must be True or False, got {clamp!r}")
        reject_tracer(points, "points")
        try:
            pts = np.asarray(points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"points must be numbers of shape (N, 3): {exc}") from exc
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points contain NaN or inf")
        pts = _on_surface(self.scene.surfaces[si], pts, bool(clamp))
        root = int(h.roots[si])
        node = np.full(len(pts), root, np.int64)
        st = to_st(h.par(root), pts)
        while True:
            inner = h.n_children[node] > 0
            if not inner.any():
                return node, st
            for n in np.unique(node[inner]):
                sel = np.nonzero(node == n)[0]
                kids = h.children(int(n))
                if np.all(h.kind[kids] == SplitKind.REGULAR):  # a regular 2x2 split: the quarter holds the point
                    c = (st[sel, 0] >= 0.5).astype(int) + 2 * (st[sel, 1] >= 0.5).astype(int)
                    node[sel] = kids[c]
                    st[sel] = 2.0 * st[sel] - 2.0 * CHILD_OFFSETS[c]
                else:  # pieces, or quarters of a polygonal support: the child whose support is nearest the point
                    world = h.par(int(n)).point(st[sel, 0], st[sel, 1])
                    best = np.full(len(sel), -1)
                    dist = np.full(len(sel), np.inf)
                    for kid in kids:
                        kst = to_st(h.par(int(kid)), world)
                        sup = h.support[int(kid)]
                        geom = sup if sup is not None else shapely.box(0, 0, 1, 1)
                        d = shapely.distance(geom, shapely.points(kst))
                        better = d < dist
                        best[better], dist[better] = kid, d[better]
                    node[sel] = best
                    for kid in np.unique(best):
                        m = best == kid
                        st[sel[m]] = to_st(h.par(int(kid)), world[m])

    def radiosity(self, points, surface, clamp: bool = False) -> np.ndarray:
        """Radiosity (W/m^2, RGB) at points on a surface (index or name), from the leaf wavelets: f[N, 3].

        Points off the surface's plane or outside its polygon raise ``PointsOffSurfaceError`` (a ValueError)
        unless ``clamp=True``, which evaluates at the nearest point of the polygon instead."""
        h = self.hierarchy
        node, st = self.locate(points, surface, clamp)
        L = legendre_2d(h.k, st[:, 0], st[:, 1])
        return np.einsum("na,nac->nc", L, h.B[node]) / np.sqrt(h.area[node])[:, None]

    def surface_points(self, surface, n: int = 64, margin: float = 1e-6) -> np.ndarray:
        """A regular grid of n x n points over the real part of a surface: f[M, 3] (helper for errors)."""
        si = self.scene.surface_index(surface)
        h = self.hierarchy
        par = h.par(int(h.roots[si]))
        x = (np.arange(n) + 0.5) / n
        s, t = np.meshgrid(x, x, indexing="ij")
        st = np.stack([s.ravel(), t.ravel()], axis=1)
        sup = h.support[int(h.roots[si])]
        if sup is not None:
            st = st[shapely.contains_xy(sup, st[:, 0], st[:, 1])]
        return par.point(st[:, 0], st[:, 1])

    # -- display -----------------------------------------------------------------------------------------------
    def patch_arrays(self) -> dict:
        """Leaf patches for display: origin/u/v f[P,3], polygons (support in the patch's (s,t) or None),
        coeffs f[P,k*k,3] with B(s,t) = sum coeffs[i*k+j] L_i(s) L_j(t), order, surface_id.

        A leaf whose support has several parts (a concave input polygon cut by a regular split) gives one
        entry per part, all with the leaf's coefficients; a part with holes is given as its constrained
        Delaunay triangles (each an entry), since a display polygon is a single ring."""
        h = self.hierarchy
        leaves = h.leaves()
        leaves = leaves[~h.empty[leaves]]
        rows, polys = [], []
        for i in leaves:
            sup = h.support[int(i)]
            if sup is None:
                rows.append(i)
                polys.append(None)
                continue
            for part in shapely.get_parts(sup):
                if part.geom_type != "Polygon" or part.area <= 0:
                    continue
                rings = shapely.get_parts(shapely.constrained_delaunay_triangles(part)) if part.interiors else [part]
                for ring in rings:
                    rows.append(i)
                    polys.append(np.asarray(ring.exterior.coords)[:-1])
        rows = np.asarray(rows, dtype=np.int64)
        return dict(
            origin=h.origin[rows].copy(),
            u=h.u[rows].copy(),
            v=h.v[rows].copy(),
            polygons=polys,
            coeffs=h.B[rows] / np.sqrt(h.area[rows])[:, None, None],
            order=h.k,
            surface_id=h.surface[rows].copy(),
        )

    # -- save / load ------------------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write ``<path>.npz`` (arrays) and ``<path>.json`` (config, stats, history, scene); returns the npz path.

        Format ``FORMAT_VERSION``: the hierarchy, the recorded links (``record_links``: what ``freeze``
        needs) and the shot history; the json holds the npz's SHA-256, the scene's digest and a checksum
        of itself, so that ``load`` can tell a damaged file or a pair from two solves. Both files are
        written atomically, the npz first: a crash between them leaves a pair that ``load`` refuses."""
        from .io.atomic import atomic_path, write_text

        path = Path(path)
        h = self.hierarchy
        n = h.size
        arrays = {name: getattr(h, name)[:n] for name in h._array_names()}
        arrays["mats"] = np.stack(h.mats)
        arrays["roots"] = h.roots
        arrays.update(_links_to_arrays(self.links, h.q * h.q))
        # hex WKB, exact: WKT rounds (6 decimals by default), which moves vertices and can make a
        # near-degenerate piece invalid after loading
        supports = [None if s is None else shapely.to_wkb(s, hex=True) for s in h.support]
        npz = path.with_suffix(".npz")
        with atomic_path(npz) as tmp:
            np.savez_compressed(tmp, **arrays)
            digest = file_sha256(tmp)
        meta = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "config": self.config.to_dict(),
            "stats": self.stats,
            "history": self.history,
            "supports": supports,
            "special_bytes": h.special_bytes,
            "scene": scene_to_dict(self.scene),
            "scene_digest": scene_digest(self.scene),
            "npz_sha256": digest,
            "arrays": {k: [list(np.shape(v)), np.asarray(v).dtype.str] for k, v in arrays.items()},
        }
        meta = json.loads(json.dumps(meta))  # the form load will see (tuples as lists), for the checksum
        meta["checksum"] = meta_checksum(meta)
        write_text(path.with_suffix(".json"), json.dumps(meta, indent=1))
        return npz

    @classmethod
    def load(cls, path) -> Solution:
        """A solution saved by ``save``; ``SolutionFileError`` (a ValueError) names what is wrong otherwise:
        a missing, empty, truncated or altered file, another format version, or an npz and a json that
        do not belong together."""
        from .hierarchy import Hierarchy

        path = Path(path)
        npz, js = path.with_suffix(".npz"), path.with_suffix(".json")
        for p in (npz, js):
            if not p.exists():
                raise SolutionFileError(f"solution file {p} does not exist")
            if not p.is_file():
                raise SolutionFileError(f"solution file {p} is not a file")
            if p.stat().st_size == 0:
                raise SolutionFileError(f"solution file {p} is empty (0 bytes): an interrupted write?")
        meta = _read_meta(js)
        if file_sha256(npz) != meta["npz_sha256"]:
            raise SolutionChecksumError(
                f"{npz} does not match {js}: its SHA-256 differs from the one the json records "
                "(the arrays were changed, truncated, or come from another solve)"
            )
        try:
            with np.load(npz, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
            raise SolutionFileError(f"{npz}: cannot read the arrays: {type(exc).__name__}: {exc}") from exc
        arrays = _upgrade_arrays(arrays, meta["version"])
        try:
            scene = _scene_from_dict(meta["scene"])
            config = SolverConfig.from_dict(meta["config"])
        except ValueError as exc:
            raise SolutionFileError(f"{js}: the saved scene or config is invalid: {exc}") from exc
        if scene_digest(scene) != meta["scene_digest"]:
            raise SolutionMismatchError(f"{js}: the saved scene does not match its recorded digest")
        h = Hierarchy(scene, config.k, config.q, footprints=config.footprints)
        _check_arrays(npz, arrays, meta, h, len(scene.surfaces), len(scene.point_lights))
        n = len(arrays["area"])
        h._grow(n)
        h.size = n
        for name in h._array_names():
            getattr(h, name)[:n] = arrays[name]
        h.mats = list(arrays["mats"])
        h.roots = arrays["roots"].astype(np.int64)
        try:
            h.support = [None if s is None else _geometry(s) for s in meta["supports"]]
        except (TypeError, ValueError, shapely.errors.GEOSException) as exc:
            raise SolutionFileError(f"{js}: a saved patch support cannot be read: {exc}") from exc
        h.special_bytes = meta["special_bytes"]
        links = _links_from_arrays(arrays)
        return cls(scene, config, h, meta["stats"], links, meta["history"])


FORMAT_NAME = "wavjax-solution"
# 3: split kinds and shooter kinds stored; 2: implied by matrix indices and shooter signs; 1: no version key, links
FORMAT_VERSION = 3
READ_VERSIONS = (2, 3)  # load converts an older version's arrays to the current form
_META_KEYS = (
    "config", "stats", "history", "supports", "special_bytes", "scene", "scene_digest", "npz_sha256", "arrays",
)  # fmt: skip
_LINK_ARRAYS = ("link_shooter", "link_shooter_kind", "link_count", "link_emitter", "link_receiver", "link_V_q")


class SolutionFileError(ValueError):
    """A solution file that cannot be loaded as it is: missing, damaged, or not the pair it claims."""


class SolutionVersionError(SolutionFileError):
    """A solution file written in another format version."""


class SolutionChecksumError(SolutionFileError):
    """A solution file whose contents do not match its recorded checksum."""


class SolutionMismatchError(SolutionFileError):
    """Arrays and metadata that do not belong together (another solve's, or inconsistent sizes)."""


class MissingLinksError(ValueError):
    """A solution without the recorded links that ``freeze`` needs."""


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def meta_checksum(meta: dict) -> str:
    body = {k: v for k, v in meta.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _read_meta(js: Path) -> dict:
    try:
        meta = json.loads(js.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise SolutionFileError(f"{js}: not UTF-8 text (damaged?): {exc}") from exc
    except json.JSONDecodeError as exc:
        raise SolutionFileError(f"{js}: not valid JSON (truncated or damaged?): {exc}") from exc
    if not isinstance(meta, dict):
        raise SolutionFileError(f"{js}: expected a JSON object, got {type(meta).__name__}")
    if "version" not in meta:
        raise SolutionVersionError(
            f"{js}: no format version: written by an older wavjax (format 1 keeps no links and no checksum); "
            f"solve again to write format {FORMAT_VERSION}"
        )
    if meta.get("format") != FORMAT_NAME or meta["version"] not in READ_VERSIONS:
        raise SolutionVersionError(
            f"{js}: format {meta.get('format')!r} version {meta['version']!r}; this wavjax reads "
            f"{FORMAT_NAME!r} versions {', '.join(map(str, READ_VERSIONS))}"
        )
    missing = [k for k in (*_META_KEYS, "checksum") if k not in meta]
    if missing:
        raise SolutionFileError(f"{js}: missing key(s) {', '.join(map(repr, missing))}")
    if meta["checksum"] != meta_checksum(meta):
        raise SolutionChecksumError(f"{js}: checksum mismatch: the metadata was altered or damaged")
    return meta


def _check_arrays(npz: Path, arrays: dict, meta: dict, h, n_surfaces: int, n_lights: int) -> None:
    """Every array present, with the shape and dtype the json records, sized consistently with the scene,
    the basis and the stats; indices in range."""
    need = (*h._array_names(), "mats", "roots", *_LINK_ARRAYS)
    missing = [k for k in need if k not in arrays]
    if missing:
        raise SolutionMismatchError(f"{npz}: missing array(s) {', '.join(map(repr, missing))}")
    for k, (shape, dtype) in meta["arrays"].items():
        if k not in arrays:
            raise SolutionMismatchError(f"{npz}: array {k!r} recorded in the json is missing")
        if list(arrays[k].shape) != list(shape) or arrays[k].dtype.str != dtype:
            raise SolutionMismatchError(
                f"{npz}: array {k!r} is {arrays[k].shape} {arrays[k].dtype.str}, the json records {shape} {dtype}"
            )
    n = len(arrays["area"])
    bad = [k for k in h._array_names() if len(arrays[k]) != n]
    if bad:
        raise SolutionMismatchError(f"{npz}: arrays {bad} do not have the {n} rows of 'area'")
    if meta["stats"].get("patches", n) != n:
        raise SolutionMismatchError(f"{npz}: {n} patches, but the stats say {meta['stats'].get('patches')}")
    if len(meta["supports"]) != n:
        raise SolutionMismatchError(f"{npz}: {n} patches, but {len(meta['supports'])} supports in the json")
    if arrays["B"].shape[1:] != (h.n2, 3) or arrays["U"].shape[1:] != (h.n2, 3):
        raise SolutionMismatchError(f"{npz}: coefficients {arrays['B'].shape[1:]} do not fit basis k={h.k}")
    roots = arrays["roots"]
    if roots.shape != (n_surfaces,) or (n and (roots.min() < 0 or roots.max() >= n)):
        raise SolutionMismatchError(f"{npz}: roots {roots.shape} do not fit {n_surfaces} surfaces and {n} patches")
    for k in ("parent", "first_child"):
        if n and (arrays[k].min() < -1 or arrays[k].max() >= n):
            raise SolutionMismatchError(f"{npz}: {k!r} indices outside the {n} patches")
    if n and (arrays["surface"].min() < 0 or arrays["surface"].max() >= n_surfaces):
        raise SolutionMismatchError(f"{npz}: 'surface' indices outside the {n_surfaces} surfaces")
    kind = arrays["kind"]
    if n and (kind.max() >= len(SplitKind) or np.any((kind == SplitKind.ROOT) != (arrays["parent"] < 0))):
        raise SolutionMismatchError(f"{npz}: 'kind' holds values that are not split kinds of their nodes")
    cnt, e, r, V = (arrays[k] for k in ("link_count", "link_emitter", "link_receiver", "link_V_q"))
    L = len(r)
    if len(arrays["link_shooter"]) != len(cnt) or int(cnt.sum()) != L or len(e) != L or len(V) != L:
        raise SolutionMismatchError(f"{npz}: link arrays of inconsistent lengths")
    if V.ndim != 2 or V.shape[1] != h.Q:
        raise SolutionMismatchError(f"{npz}: link_V_q {V.shape} does not fit {h.Q} quadrature nodes")
    if L and (r.min() < 0 or r.max() >= n or e.min() < -1 or e.max() >= n):
        raise SolutionMismatchError(f"{npz}: link node indices outside the {n} patches")
    sh, light = arrays["link_shooter"], arrays["link_shooter_kind"]
    if len(light) != len(sh) or (len(sh) and light.max() >= len(SHOOTER_KINDS)):
        raise SolutionMismatchError(f"{npz}: link_shooter_kind is not one of {SHOOTER_KINDS} per shot")
    count = np.where(light == SHOOTER_KINDS.index("light"), n_lights, n_surfaces)
    if len(sh) and (sh.min() < 0 or np.any(sh >= count)):
        raise SolutionMismatchError(f"{npz}: link shooters outside the scene's surfaces and lights")
    if "link_power_count" in arrays:
        pc, pe, pr = (arrays[k] for k in ("link_power_count", "link_power_emitter", "link_power_receiver"))
        M = int(pc.sum())
        if len(pc) != len(cnt) or len(arrays["link_exact"]) != L or len(pe) != M or len(pr) != M:
            raise SolutionMismatchError(f"{npz}: power link arrays of inconsistent lengths")
        if M and (min(pe.min(), pr.min()) < 0 or max(pe.max(), pr.max()) >= n):
            raise SolutionMismatchError(f"{npz}: power link node indices outside the {n} patches")


def _upgrade_arrays(arrays: dict, version: int) -> dict:
    """The arrays of a file in an older readable format, in the current format's form."""
    if version < 3 and {"parent", "push_idx", "pull_idx"} <= arrays.keys():
        # format 2: matrices 0-3 are the regular pushes, 4-7 the regular pulls, later ones special
        push, pull = arrays["push_idx"], arrays["pull_idx"]
        kind = np.where(pull >= 8, SplitKind.MASKED, SplitKind.REGULAR)
        kind = np.where(push >= 8, SplitKind.PIECE, kind)
        arrays["kind"] = np.where(arrays["parent"] < 0, SplitKind.ROOT, kind).astype(np.uint8)
    if version < 3 and "link_shooter" in arrays:
        # format 2: a point light j shot as -(1 + j)
        sh = arrays["link_shooter"]
        arrays["link_shooter_kind"] = (sh < 0).astype(np.uint8)
        arrays["link_shooter"] = np.where(sh < 0, -1 - sh, sh)
    return arrays


def _links_to_arrays(links, Q: int) -> dict:
    """Recorded links (a list of ``ShotLinks``) as flat arrays: per shot its shooter and link count."""
    return {
        "link_shooter": np.array([sl.shooter for sl in links], np.int64),
        "link_shooter_kind": np.array([SHOOTER_KINDS.index(sl.shooter_kind) for sl in links], np.uint8),
        "link_count": np.array([len(sl.receiver) for sl in links], np.int64),
        "link_emitter": np.concatenate([np.asarray(sl.emitter, np.int64) for sl in links] or [np.zeros(0, np.int64)]),
        "link_receiver": np.concatenate([np.asarray(sl.receiver, np.int64) for sl in links] or [np.zeros(0, np.int64)]),
        "link_V_q": np.concatenate([np.asarray(sl.V_q) for sl in links] or [np.zeros((0, Q))]),
        **_power_links_to_arrays(links),
    }


def _power_links_to_arrays(links) -> dict:
    """The power links of each shot (``ShotLinks.exact`` and ``power_*``; absent: none) as flat arrays."""
    z = np.zeros(0, np.int64)
    get = lambda sl, f, n, dt: np.zeros(n, dt) if getattr(sl, f) is None else np.asarray(getattr(sl, f), dt)  # noqa: E731
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
    return {
        "link_exact": cat([get(sl, "exact", len(sl.receiver), bool) for sl in links], np.uint8),
        "link_power_count": np.array([len(get(sl, "power_emitter", 0, np.int64)) for sl in links], np.int64),
        "link_power_emitter": cat([get(sl, "power_emitter", 0, np.int64) for sl in links] or [z], np.int64),
        "link_power_receiver": cat([get(sl, "power_receiver", 0, np.int64) for sl in links] or [z], np.int64),
        "link_power_rule": cat([get(sl, "power_rule", 0, np.uint8) for sl in links] or [z], np.uint8),
    }


def _links_from_arrays(arrays: dict) -> list:
    ends = np.cumsum(arrays["link_count"])
    starts = ends - arrays["link_count"]
    links = [
        ShotLinks(
            shooter=int(s),
            emitter=arrays["link_emitter"][a:b],
            receiver=arrays["link_receiver"][a:b],
            V_q=arrays["link_V_q"][a:b],
            shooter_kind=SHOOTER_KINDS[int(kind)],
        )
        for s, kind, a, b in zip(arrays["link_shooter"], arrays["link_shooter_kind"], starts, ends, strict=True)
    ]
    if "link_power_count" in arrays:  # solutions saved before power links have none
        pe = np.cumsum(arrays["link_power_count"])
        for sl, a, b, pa, pb in zip(links, starts, ends, pe - arrays["link_power_count"], pe, strict=True):
            sl.exact = arrays["link_exact"][a:b].astype(bool)
            sl.power_emitter = arrays["link_power_emitter"][pa:pb]
            sl.power_receiver = arrays["link_power_receiver"][pa:pb]
            sl.power_rule = arrays["link_power_rule"][pa:pb]
    return links


ON_SURFACE_RTOL = 1e-6  # points within this fraction of the surface's diameter count as on it


class PointsOffSurfaceError(ValueError):
    """Evaluation points that do not lie on the surface they are given for."""


def _on_surface(surf, pts: np.ndarray, clamp: bool) -> np.ndarray:
    """The points, checked to lie on the surface's polygon (or moved onto it with clamp): f[N, 3]."""
    centre, e1, e2 = surf.frame
    d = pts - centre
    diam = float(np.max(np.linalg.norm(surf.vertices - centre, axis=1))) * 2.0
    tol = ON_SURFACE_RTOL * diam
    height = d @ surf.normal
    xy = np.stack([d @ e1, d @ e2], axis=1)
    poly = shapely.Polygon(surf.polygon2d)
    out = shapely.distance(poly, shapely.points(xy)) if len(xy) else np.zeros(0)
    bad = (np.abs(height) > tol) | (out > tol)
    if not bad.any():
        return pts
    if not clamp:
        i = int(np.argmax(bad))
        raise PointsOffSurfaceError(
            f"{int(bad.sum())} of {len(pts)} point(s) are not on surface {surf.name!r}: point {i} "
            f"{pts[i].tolist()} lies {abs(height[i]):.3g} off its plane and {out[i]:.3g} outside its polygon "
            f"(tolerance {tol:.3g}); pass clamp=True to evaluate at the nearest point of the polygon"
        )
    far = np.nonzero(out > 0)[0]
    if len(far):
        near = shapely.get_coordinates(shapely.shortest_line(poly, shapely.points(xy[far])))[0::2]
        xy[far] = near
    return centre + xy[:, :1] * e1 + xy[:, 1:] * e2


def _geometry(text: str):
    """A support saved as hex WKB."""
    return shapely.from_wkb(text)


def scene_to_dict(scene: Scene) -> dict:
    """The scene as the JSON-ready dict a saved solution keeps (names, vertices, colours, lights)."""
    return {
        "name": scene.name,
        "surfaces": [
            dict(
                name=s.name,
                vertices=s.vertices.tolist(),
                reflectance=s.reflectance.tolist(),
                emission=s.emission.tolist(),
            )
            for s in scene.surfaces
        ],
        "point_lights": [
            dict(name=p.name, position=p.position.tolist(), intensity=p.intensity.tolist()) for p in scene.point_lights
        ],
    }


def _scene_from_dict(d: dict) -> Scene:
    from .scene import PointLight, Surface

    try:
        return Scene(
            [Surface(**s) for s in d["surfaces"]],
            [PointLight(**p) for p in d["point_lights"]],
            name=d.get("name", "scene"),
        )
    except (KeyError, TypeError) as exc:
        raise SceneError(f"saved scene is malformed: {exc}") from exc
