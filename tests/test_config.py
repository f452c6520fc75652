"""Solver settings (wavjax.config) and TOML configs (wavjax.io.config): bad values and unknown keys are named."""

from __future__ import annotations

import textwrap
import warnings
from pathlib import Path

import pytest

import wavjax as wj
from wavjax.config import DEFAULT_QUAD, ConfigError, SolverConfig
from wavjax.io.config import load_config, load_scene_config
from wavjax.io.errors import SkippedInputWarning


def test_defaults_match_the_api():
    c = SolverConfig()
    assert (c.basis, c.eps, c.min_area, c.discontinuities, c.visibility, c.dtype) == (
        "M3",
        1e-2,
        1e-3,
        False,
        "ray",
        "float32",
    )
    assert c.k == 3 and c.q == DEFAULT_QUAD["M3"]
    assert SolverConfig(basis="M1").q == DEFAULT_QUAD["M1"] and SolverConfig(quad_order=5).q == 5
    assert SolverConfig.from_dict(c.to_dict()) == c
    assert c.replace(eps=1e-3).eps == 1e-3 and wj.SolverConfig is SolverConfig


@pytest.mark.parametrize(
    "kw, key",
    [
        (dict(basis="M9"), "basis"),
        (dict(visibility="raytrace"), "visibility"),
        (dict(dtype="float16"), "dtype"),
        (dict(eps=0.0), "eps"),
        (dict(eps=-1e-3), "eps"),
        (dict(eps=float("nan")), "eps"),
        (dict(eps=float("inf")), "eps"),
        (dict(eps="small"), "eps"),
        (dict(eps=True), "eps"),
        (dict(min_area=0), "min_area"),
        (dict(shoot_tol=-1.0), "shoot_tol"),
        (dict(samples=0), "samples"),
        (dict(samples=2.5), "samples"),
        (dict(max_shots=0), "max_shots"),
        (dict(max_batch=8), "max_batch"),
        (dict(max_vertices=2), "max_vertices"),
        (dict(quad_order=-1), "quad_order"),
        (dict(quad_order=9), "quad_order"),
        (dict(discontinuities="yes"), "discontinuities"),
        (dict(record_links=1), "record_links"),
        (dict(progress=None), "progress"),
    ],
)
def test_bad_solver_settings_name_the_key(kw, key):
    with pytest.raises(ValueError) as info:
        SolverConfig(**kw)
    assert isinstance(info.value, ConfigError)
    assert str(info.value).startswith(f"{key}:"), str(info.value)


def test_unknown_solver_keys_are_rejected_by_name():
    with pytest.raises(ValueError, match="unknown key.*'epsilon'") as info:
        SolverConfig.from_dict({"epsilon": 1e-3, "basis": "M2"})
    assert "eps" in str(info.value)  # the known keys are listed
    with pytest.raises(ValueError, match="'minarea'"):
        SolverConfig().replace(minarea=1.0)


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_run_config_loads_scene_and_solver(tmp_path):
    p = write(
        tmp_path,
        "run.toml",
        """
        generator = "furnace_box"
        generator_args = { rho = 0.25 }
        [solver]
        basis = "M2"
        eps = 0.005
        """,
    )
    rc = load_config(p)
    assert rc.solver.basis == "M2" and rc.solver.eps == 0.005
    assert len(rc.scene.surfaces) == 6 and rc.scene.surfaces[0].reflectance.tolist() == [0.25] * 3


@pytest.mark.parametrize(
    "text, words",
    [
        ('generator = "furnace_box"\ncolour = 1\n', ["'colour'", "unknown key"]),
        ('generator = "furnace_box"\n[solver]\nepsilon = 0.1\n', ["[solver]", "'epsilon'"]),
        ('generator = "furnace_box"\n[solver]\neps = -1.0\n', ["[solver]", "eps"]),
        ('generator = "furnace_box"\n[output]\nformat = "png"\n', ["[output]", "'format'"]),
        ('generator = "nope"\n', ["generator", "'nope'"]),
        ('generator = "furnace_box"\ngenerator_args = { rhoo = 0.5 }\n', ["generator_args", "rhoo"]),
        (
            'generator = "furnace_box"\n[[surface]]\nname = "s"\nvertices = [[0,0,0],[1,0,0],[1,1,0]]\nshine = 1\n',
            ["surface[0]", "'shine'"],
        ),
        ('generator = "furnace_box"\n[[point_light]]\nposition = [0,0,1]\nintensity = 1\ncolor = 1\n', ["'color'"]),
        ('generator = "furnace_box"\n[camera.main]\nposition = [0,0,1]\nzoom = 2\n', ["camera.main", "'zoom'"]),
        ("eps = [\n", ["invalid TOML"]),
        ("name = 'empty'\n", ["no geometry"]),
    ],
)
def test_bad_toml_names_the_file_and_key(tmp_path, text, words):
    p = write(tmp_path, "bad.toml", text)
    with pytest.raises(ValueError) as info:
        load_config(p)
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)
    if "invalid TOML" not in words and "no geometry" not in words:
        assert "bad.toml" in msg, msg


def test_scene_config_rejects_run_tables_and_missing_files(tmp_path):
    p = write(tmp_path, "scene.toml", 'generator = "furnace_box"\n[solver]\neps = 0.1\n')
    with pytest.raises(ValueError, match="'solver'"):
        load_scene_config(p)
    assert len(wj.load_scene(p).surfaces) == 6  # load_scene accepts a run config's scene part
    with pytest.raises(ValueError, match="does not exist"):
        load_config(tmp_path / "missing.toml")


@pytest.mark.parametrize(
    "text, words",
    [
        ('generator = "furnace_box"\n[[surface]]\nname = "s"\nvertices = [[0,0,0],[1,0,0]]\n', ["'s'", "3 vertices"]),
        ('generator = "furnace_box"\n[[surface]]\nname = "s"\n', ["surface[0]", "vertices"]),
        ('generator = "furnace_box"\n[[point_light]]\nposition = [0,0,1]\n', ["point_light[0]", "intensity"]),
    ],
)
def test_bad_toml_entries_name_the_file(tmp_path, text, words):
    p = write(tmp_path, "bad.toml", text)
    with pytest.raises(ValueError) as info:
        load_config(p)
    for w in words + ["bad.toml"]:
        assert w in str(info.value), (w, str(info.value))


SCENE_CONFIGS = sorted((Path(__file__).parent.parent / "configs" / "scenes").glob("*.toml"))


@pytest.mark.parametrize("path", SCENE_CONFIGS, ids=lambda p: p.stem)
def test_every_committed_scene_config_loads(path):
    """Each scene the paper configs name loads (a loader check must not refuse a shipped scene)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SkippedInputWarning)
        scene = wj.load_scene(path)
    assert len(scene.surfaces) > 0


def test_scale_with_surface_entries_needs_their_units_said(tmp_path):
    body = """
        generator = "furnace_box"
        scale = 2.0
        [[surface]]
        name = "lamp"
        vertices = [[0, 0, 0.5], [0.1, 0, 0.5], [0.1, 0.1, 0.5], [0, 0.1, 0.5]]
        reflectance = [0, 0, 0]
        emission = [1, 1, 1]
    """
    p = tmp_path / "s.toml"
    p.write_text(textwrap.dedent(body))
    with pytest.raises(ValueError, match='surface_units = "final"'):
        load_scene_config(p)
    p.write_text(textwrap.dedent(body).replace("scale = 2.0", 'scale = 2.0\nsurface_units = "final"'))
    scene, _, _ = load_scene_config(p)
    lamp = next(s for s in scene.surfaces if s.name == "lamp")
    assert lamp.vertices[1][0] == 0.1  # as written, not scaled
    p.write_text(textwrap.dedent(body).replace("scale = 2.0", 'scale = 2.0\nsurface_units = "metres"'))
    with pytest.raises(ValueError, match="surface_units"):
        load_scene_config(p)
