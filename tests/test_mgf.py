"""MGF reader (wavjax.io.mgf): the subset of the classic test scenes, exact geometry, named errors.

Geometry and colour checks are in float64 on the host (no solve): tolerances are stated per check.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax.io.errors import IncludeError, LoaderLimitError, SkippedInputWarning
from wavjax.io.mgf import read_mgf, xyY_to_rgb
from wavjax.scenes import cornell_box

ARITH = tol("float64", "arith")
GEOMETRY = tol("float64", "geometry")
MATERIAL_COLOUR = tol("float64", "material_colour")
QUOTED_6_DIGITS = tol("float64", "quoted_6_digits")


SCENES = Path(__file__).resolve().parents[1] / "configs" / "scenes"


def _write(tmp_path: Path, text: str, name: str = "scene.mgf") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


SQUARE = """m grey =
  sides 1
  rd 0.5
v a =
  p 0 0 0
v b =
  p 1 0 0
v c =
  p 1 1 0
v d =
  p 0 1 0
"""


def test_neutral_colour_is_grey_and_round_trips():
    # float64: the equal-energy white maps to equal RGB to 1e-12
    np.testing.assert_allclose(xyY_to_rgb(1 / 3, 1 / 3, 0.5), [0.5, 0.5, 0.5], atol=ARITH)
    rgb = xyY_to_rgb(0.556142, 0.338226, 0.208783)  # the Cornell red, written to 6 digits
    np.testing.assert_allclose(rgb, [0.63, 0.065, 0.05], rtol=QUOTED_6_DIGITS)


def test_cornell_box_mgf_is_the_python_cornell_box():
    scene = wj.load_scene(SCENES / "cornell_box.mgf")
    ref = cornell_box(triangles=False)
    assert len(scene.surfaces) == len(ref.surfaces) == 21
    # the same polygons (vertex sets to 1e-12 m), reflectances and emission to the 6 digits written (2e-5)
    key = lambda s: tuple(np.round(s.vertices.mean(axis=0), 9))  # noqa: E731
    for a, b in zip(sorted(scene.surfaces, key=key), sorted(ref.surfaces, key=key), strict=True):
        np.testing.assert_allclose(np.sort(a.vertices, axis=0), np.sort(b.vertices, axis=0), atol=GEOMETRY)
        np.testing.assert_allclose(a.normal, b.normal, atol=GEOMETRY)
        np.testing.assert_allclose(a.reflectance, b.reflectance, rtol=QUOTED_6_DIGITS, atol=MATERIAL_COLOUR)
        np.testing.assert_allclose(a.emission, b.emission, rtol=QUOTED_6_DIGITS)
    assert scene.metadata["skipped"] == []


def test_corridor_arrays_includes_and_holes():
    with warnings.catch_warnings():
        warnings.simplefilter("error", SkippedInputWarning)  # the scene uses only what the reader represents
        scene = wj.load_scene(SCENES / "corridor.mgf")
    lights = [s for s in scene.surfaces if s.is_emitter]
    # the fixture included four times along x, 3 m apart, 1 cm below the ceiling, facing down (exact)
    np.testing.assert_allclose(sorted(s.vertices.mean(axis=0)[0] for s in lights), [1.5, 4.5, 7.5, 10.5])
    for s in lights:
        np.testing.assert_allclose(s.normal, [0, 0, -1], atol=GEOMETRY)
        np.testing.assert_allclose(s.vertices[:, 2], 2.49, atol=GEOMETRY)
    # the south wall (y = 0, facing +y) is the wall minus three 1.2 m x 1.1 m windows, as simple pieces
    south = [s for s in scene.surfaces if np.allclose(s.vertices[:, 1], 0.0) and s.normal[1] > 0.5]
    assert sum(s.area for s in south) == pytest.approx(12 * 2.5 - 3 * 1.2 * 1.1, rel=GEOMETRY)
    panels = [s for s in scene.surfaces if np.allclose(s.vertices[:, 1], -0.15)]
    np.testing.assert_allclose(sorted(s.vertices.mean(axis=0)[0] for s in panels), [2.0, 6.0, 10.0], atol=GEOMETRY)
    # closed room: the surfaces' areas add up to the corridor's walls plus the recesses' reveals
    reveals = 3 * 2 * (1.2 + 1.1) * 0.15
    shell = 2 * 12 * 2 + 2 * 12 * 2.5 + 2 * 2 * 2.5
    assert sum(s.area for s in scene.surfaces if not s.is_emitter) == pytest.approx(shell + reveals, rel=GEOMETRY)


def test_transforms_nest_in_order_and_mirrors_keep_the_front(tmp_path):
    p = _write(
        tmp_path, SQUARE + "xf -t 10 0 0\n  xf -s 2 -rz 90\n    f a b c d\n  xf\n  xf -mz\n    f a b c d\n  xf\nxf\n"
    )
    a, b = read_mgf(p).surfaces
    # inner transform first: scale 2, rotate 90 about z, then translate by 10 along x (exact to 1e-12)
    np.testing.assert_allclose(a.vertices[1], [10, 2, 0], atol=GEOMETRY)
    np.testing.assert_allclose(a.area, 4.0)
    np.testing.assert_allclose(a.normal, [0, 0, 1], atol=GEOMETRY)
    # a mirror in z turns the vertex order round so the face still faces away from its material's side
    np.testing.assert_allclose(b.normal, [0, 0, -1], atol=GEOMETRY)


def test_array_and_include_with_transform(tmp_path):
    _write(tmp_path, SQUARE + "f a b c d\n", "tile.mgf")
    p = _write(tmp_path, "xf -t 0 0 1 -a 3 -t 2 0 0 -a 2 -t 0 5 0\n  i tile.mgf -s 0.5\nxf\n")
    scene = read_mgf(p)
    centres = np.array(sorted(tuple(s.vertices.mean(axis=0)) for s in scene.surfaces))
    expect = sorted((0.25 + 2 * i, 0.25 + 5 * j, 1.0) for i in range(3) for j in range(2))
    np.testing.assert_allclose(centres, expect, atol=GEOMETRY)
    assert len({s.name for s in scene.surfaces}) == 6


def test_continuation_lines_comments_and_objects(tmp_path):
    p = _write(tmp_path, SQUARE + "# a comment\no room\n  o wall\n    f a b \\\n      c d\n  o\no\n")
    (s,) = read_mgf(p).surfaces
    assert s.name == "room/wall.1"
    assert s.area == pytest.approx(1.0)


def test_skipped_input_is_reported(tmp_path):
    p = _write(
        tmp_path,
        "m shiny =\n  rd 0.3\n  ed 100\n  rs 0.2 0.05\n"
        + SQUARE.split("\n", 3)[3]
        + "v e =\n  p 0 0 1\nf a b c d\nsph e 0.5\ncct 3000\n",
    )
    with pytest.warns(SkippedInputWarning, match="4 item"):
        scene = wj.load_scene(p)
    skipped = " | ".join(scene.metadata["skipped"])
    for word in ("two-sided", "rs 0.2 0.05", "sph", "cct"):
        assert word in skipped
    assert len(scene.surfaces) == 1


@pytest.mark.parametrize(
    "text, error, words",
    [
        (SQUARE + "f a b x\n", ValueError, ["scene.mgf:12", "'x'", "not defined"]),
        (SQUARE + "v e =\nf a b e\n", ValueError, ["'e'", "no position"]),
        (SQUARE + "frob 1 2\n", ValueError, ["scene.mgf:12", "unknown MGF entity 'frob'"]),
        (SQUARE + "xf -t 1 0 0\nf a b c d\n", ValueError, ["scene.mgf:12", "not closed"]),
        (SQUARE + "xf\n", ValueError, ["not open"]),
        (SQUARE + "o room\nf a b c d\n", ValueError, ["object context", "not closed"]),
        (SQUARE + "xf -t 1 0\nf a b c d\nxf\n", ValueError, ["'-t'"]),
        (SQUARE + "xf -a 1000000000\nf a b c d\nxf\n", LoaderLimitError, ["copies"]),
        (SQUARE + "v e =\n  p 0.5 0.5 1\nf a b c e\n", ValueError, ["scene.mgf:14", "not planar"]),
        (SQUARE + "f a b\n", ValueError, ["at least 3 vertices"]),
        ("m red =\n  c\n    cxy 0.7 0.29\n  rd 0.9\n", ValueError, ["scene.mgf:4", "outside [0, 1)"]),
        ("c\n  cxy 0.8 0.5\n", ValueError, ["not a chromaticity"]),
        ("m x =\n  rd -0.1\n", ValueError, ["rd must be >= 0"]),
        ("m x =\n  sides 3\n", ValueError, ["sides must be 1 or 2"]),
        ("m missing\n", ValueError, ["material 'missing' is not defined"]),
        ("m x =\n  rd 0.5\n", ValueError, ["no polygons"]),
        (SQUARE + "i nowhere.mgf\n", ValueError, ["not found", "nowhere.mgf"]),
        (SQUARE + "p 1 2 nan\n", ValueError, ["not finite"]),
    ],
)
def test_bad_input_names_the_culprit(tmp_path, text, error, words):
    p = _write(tmp_path, text)
    with pytest.raises(error) as info:
        read_mgf(p)
    for w in words:
        assert w in str(info.value)


def test_include_cycle_and_binary_garbage(tmp_path):
    _write(tmp_path, SQUARE + "i b.mgf\n", "a.mgf")
    _write(tmp_path, "i a.mgf\n", "b.mgf")
    with pytest.raises(IncludeError, match="includes itself"):
        read_mgf(tmp_path / "a.mgf")
    (tmp_path / "g.mgf").write_bytes(bytes(range(256)))
    with pytest.raises(ValueError, match="not an MGF text file"):
        wj.load_scene(tmp_path / "g.mgf")


def test_reader_options_are_checked(tmp_path):
    p = _write(tmp_path, SQUARE + "f a b c d\n")
    assert read_mgf(p, scale=2.0).surfaces[0].area == pytest.approx(4.0)
    with pytest.raises(ValueError, match="scale must be a positive number"):
        read_mgf(p, scale=0)
    with pytest.raises(ValueError, match="efficacy"):
        read_mgf(p, efficacy=float("nan"))
