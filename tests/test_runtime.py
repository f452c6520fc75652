"""The JAX boundary: importing wavjax sets nothing, float64 is asked for explicitly, compile time from JAX's events.

Subprocesses give a fresh JAX (the suite itself runs with x64 on, see conftest).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np

from wavjax.runtime import CompileClock


def _fresh(code: str, **env: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
        env={**os.environ, **env},
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_changes_no_jax_setting_and_float64_needs_x64():
    r = _fresh(
        """
        import json, jax
        before = (jax.config.jax_compilation_cache_dir, jax.config.jax_enable_x64)
        import wavjax as wj
        from wavjax.scenes import open_plane_point
        after = (jax.config.jax_compilation_cache_dir, jax.config.jax_enable_x64)
        try:
            wj.solve(open_plane_point(), wj.SolverConfig(dtype="float64", eps=0.5, min_area=1.0))
            err = None
        except wj.X64Error as exc:
            err = str(exc)
        print(json.dumps(dict(same=before == after, x64=jax.config.jax_enable_x64, err=err)))
        """
    )
    assert r["same"] and not r["x64"]
    assert r["err"] and "dtype" in r["err"] and "enable_x64" in r["err"]


def test_enable_compilation_cache_sets_the_folder(tmp_path):
    r = _fresh(
        f"""
        import json, jax, wavjax as wj
        folder = wj.enable_compilation_cache({str(tmp_path / "c")!r})
        print(json.dumps(dict(folder=str(folder), dir=jax.config.jax_compilation_cache_dir)))
        """,
        WAVJAX_JAX_CACHE="",
    )
    assert r["folder"] == r["dir"] == str(tmp_path / "c")


def test_compilation_cache_off_by_environment_wins_over_a_path(tmp_path):
    r = _fresh(
        f"""
        import json, jax, wavjax as wj
        folder = wj.enable_compilation_cache({str(tmp_path / "c")!r})
        print(json.dumps(dict(folder=folder, dir=jax.config.jax_compilation_cache_dir)))
        """,
        WAVJAX_JAX_CACHE="off",
    )
    assert r["folder"] is None and not r["dir"]
    assert not (tmp_path / "c").exists()


def test_compile_clock_sees_every_jit_and_not_warm_calls():
    """float32: a new jitted function's first call is compile time; the second call of the same shape is not."""

    @jax.jit
    def f(x):
        return jnp.cumsum(jnp.sin(x) * 3.0) + 1.25  # a function no other test compiles

    x = jnp.asarray(np.linspace(0.0, 1.0, 37), jnp.float32)
    with CompileClock() as cold:
        f(x).block_until_ready()
    with CompileClock() as warm:
        f(x).block_until_ready()
    assert cold.count >= 3 and cold.seconds > 0.0  # traced, lowered, compiled
    assert warm.count == 0 and warm.seconds == 0.0


def test_solve_stats_bill_compilation_cold_and_none_warm():
    """float32, fresh process without the persistent cache: the first solve compiles, the same solve again does not."""
    r = _fresh(
        """
        import json, wavjax as wj
        from wavjax.scenes import open_plane_point
        cfg = wj.SolverConfig(basis="M1", eps=0.2, min_area=0.5)
        runs = [wj.solve(open_plane_point(size=3.0), cfg).stats for _ in range(2)]
        keys = ("seconds", "compile_seconds", "solve_seconds")
        print(json.dumps([{k: st[k] for k in keys} for st in runs]))
        """
    )
    first, again = r
    assert first["compile_seconds"] > 0.0 and again["compile_seconds"] == 0.0
    for st in (first, again):
        assert st["solve_seconds"] == st["seconds"] - st["compile_seconds"] and st["solve_seconds"] >= 0.0


_EXE_RUN = """
import hashlib, json, sys
import jax.monitoring
import numpy as np
import wavjax.visibility.ray as ray
from wavjax.runtime import enable_compilation_cache, enable_executable_cache, executable_cache
enable_compilation_cache({xla!r})
folder = enable_executable_cache({folder!r}) if {folder!r} else None
traced = []
jax.monitoring.register_event_duration_secs_listener(
    lambda e, d, **kw: traced.append(kw.get("fun_name")) if e.endswith("jaxpr_trace_duration") else None)
rng = np.random.default_rng(7)
L, P, S, C = 8, 5, 16, 8
x = rng.uniform(-1, 1, (L, P, 3)); x[..., 2] = 0.0
y = rng.uniform(-1, 1, (L, S, 3)); y[..., 2] = 2.0
w = rng.uniform(0.5, 1.0, (L, S))
tris = rng.uniform(-1, 1, (L, C, 9)); tris[..., 2::3] = rng.uniform(0.2, 1.8, (L, C, 3))
tv = rng.uniform(size=(L, C)) < 0.8
f = ray.link_fractions(x, y, w, tris, tv)
c = executable_cache() or type("Off", (), dict(loaded=0, exported=0))
print(json.dumps(dict(folder=str(folder), loaded=c.loaded, exported=c.exported, traced=traced,
                      digest=hashlib.sha256(np.asarray(f, np.float32).tobytes()).hexdigest(),
                      mean=float(np.mean(f)))))
"""


def test_executable_cache_a_new_process_neither_traces_nor_lowers_the_kernel(tmp_path):
    """float32 ``ray.link_fractions`` through ``sharding.call``: without the executable cache, with it (the kernel
    traced, lowered and written) and in a new process (read back: the kernel not traced, only the wrapper that
    calls it): the same fractions bit for bit."""
    xla, folder = str(tmp_path / "xla"), tmp_path / "exe"
    plain = _fresh(_EXE_RUN.format(xla=xla, folder=None), WAVJAX_JAX_CACHE="")
    first = _fresh(_EXE_RUN.format(xla=xla, folder=str(folder)), WAVJAX_JAX_CACHE="")
    second = _fresh(_EXE_RUN.format(xla=xla, folder=str(folder)), WAVJAX_JAX_CACHE="")
    assert plain["folder"] == "None" and plain["loaded"] == 0 and first["folder"] == second["folder"] == str(folder)
    assert "_link_fractions" in plain["traced"] and "_link_fractions" in first["traced"]
    assert (first["loaded"], first["exported"]) == (0, 1)
    assert (second["loaded"], second["exported"]) == (1, 0) and "_link_fractions" not in second["traced"]
    assert 0.0 < plain["mean"] < 1.0  # some segments blocked, some not: the comparison says something
    assert plain["digest"] == first["digest"] == second["digest"]
    assert len(list(folder.glob("*.exported"))) == 1


def test_executable_cache_keys_shapes_statics_and_module_constants(tmp_path, monkeypatch):
    """float32: another shape, another static argument or another value of a module constant the kernel reads
    while traced (``ray.B_EPS``) lowers anew, never reuses a file; an unreadable file is warned about and
    lowered again, with the same answers."""
    import warnings

    import wavjax.visibility.ray as ray
    from wavjax import runtime, sharding

    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (16, 4, 3)).astype(np.float32)
    y = x + rng.uniform(-1, 1, (16, 4, 3)).astype(np.float32)
    tris = rng.uniform(-1, 1, (16, 8, 9)).astype(np.float32)
    tv = np.ones((16, 8), bool)
    none = np.zeros((16, 8), bool), np.zeros((16, 4), bool)

    def hits(rows=16, chunk=4):
        return np.asarray(sharding.call(ray._link_hits, x[:rows], y[:rows], tris[:rows], tv[:rows],
                                        none[0][:rows], none[1][:rows], chunk=chunk))  # fmt: skip

    want = hits()
    assert 0 < want.mean() < 1
    monkeypatch.setenv("WAVJAX_JAX_CACHE", str(tmp_path))
    assert runtime.enable_executable_cache() == tmp_path / "executables"
    try:
        cache = runtime.executable_cache()
        assert np.array_equal(hits(), want) and cache.exported == 1
        assert np.array_equal(hits(), want) and cache.exported == 1  # from memory
        hits(rows=8)
        hits(chunk=8)
        assert cache.exported == 3 and cache.loaded == 0
        runtime.enable_executable_cache()  # a new process's cache object: memory empty, the files read back
        assert np.array_equal(hits(), want) and runtime.executable_cache().loaded == 1
        with monkeypatch.context() as m:
            m.setattr(ray, "B_EPS", 1e-3)
            runtime.enable_executable_cache()
            hits()
            assert runtime.executable_cache().exported == 1 and runtime.executable_cache().loaded == 0
        files = sorted(tmp_path.joinpath("executables").glob("*.exported"))
        assert len(files) == 4
        for f in files:
            f.write_bytes(f.read_bytes()[:100])  # truncated
        runtime.enable_executable_cache()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert np.array_equal(hits(), want)
        assert runtime.executable_cache().exported == 1 and any("unreadable" in str(w.message) for w in caught)
        monkeypatch.setenv("WAVJAX_JAX_CACHE", "off")
        assert runtime.enable_executable_cache(tmp_path / "x") is None and runtime.executable_cache() is None
    finally:
        runtime.disable_executable_cache()
