"""Tests of wavjax.sharding: link batches split over several local devices. All float64 (kernels in the
solver's float64 mode; the ray visibility kernel is float32 by design).

Several CPU devices exist only if XLA_FLAGS asks for them before jax is imported, so the comparison runs
in a subprocess (tests/sharding_worker.py, 4 forced host devices) that solves each scene twice, on one
device and split over four, and replays every kernel's largest batch over 4 and over 3 devices (3 needs
padding of the block count). Every comparison is exact (==): a batch is computed in blocks whose size does
not depend on the device count, each device running the same single-device program, so no result may
change by a single bit with the number of devices.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from functools import cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wavjax as wj
from wavjax import sharding

ROOT = Path(__file__).resolve().parents[1]
KERNELS = {
    "area_link_kernel",
    "point_link_kernel",
    "transport_blocks",
    "point_vectors",
    "_link_fractions",
    "_vff_flat",
    "_vff_flat_w",  # exact visibility weighted by a non-constant shooter's unshot radiosity
    "_emitter_side",  # power_kernel: the oracle's exact power checks
    "_receiver_side",
}
SOLVES = ("figure2_point", "figure2_area_galerkin", "figure2_area_exact")


@cache
def _worker(tmp: str) -> dict:
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", PYTHONPATH=str(ROOT))
    env.pop("JAX_PLATFORMS", None)
    path = Path(tmp) / "sharding.npz"
    subprocess.run([sys.executable, str(ROOT / "tests" / "sharding_worker.py"), str(path)], env=env, check=True)
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    return _worker(str(tmp_path_factory.mktemp("sharding")))


@pytest.mark.slow
def test_every_kernel_sharded_equals_one_device(worker):
    """float64 (ray visibility float32): each kernel's largest batch of the one-device solves, replayed on 4
    and on 3 devices, gives the one-device outputs bit for bit."""
    assert int(worker["local_devices"]) == 4
    assert set(worker["kernels"].tolist()) == KERNELS
    keys = [k[: -len("/one")] for k in worker if k.startswith("kernel/") and k.endswith("/one")]
    assert len(keys) >= 2 * 12
    for key in keys:
        one, many = worker[key + "/one"], worker[key + "/many"]
        assert one.shape == many.shape and one.dtype == many.dtype, key
        assert np.isfinite(many).all(), key
        np.testing.assert_array_equal(many, one, err_msg=key)
    # the batches span several blocks of the worker's 32 links, so the devices each computed a share
    assert max(int(worker[f"rows/{name}"]) for name in KERNELS) > 4 * 32


@pytest.mark.slow
@pytest.mark.parametrize("scene", SOLVES)
def test_whole_solve_sharded_equals_one_device(worker, scene):
    """float64: a whole solve (and its freeze and frozen solve) on 4 devices equals the one-device solve
    bit for bit: the same refinement, radiosity, energy and frozen operator."""
    get = lambda key, tag: worker[f"{scene}/{key}/{tag}"]  # noqa: E731
    assert int(get("devices", "one")) == 1 and int(get("devices", "many")) == 4
    for key in ("size", "links"):
        assert int(get(key, "one")) == int(get(key, "many")), key
    assert np.abs(get("B", "one")).max() > 0
    for key in ("B", "emitted", "absorbed", "frozen_K", "frozen_v", "frozen_X"):
        if f"{scene}/{key}/one" in worker:
            np.testing.assert_array_equal(get(key, "many"), get(key, "one"), err_msg=key)
    assert scene == "figure2_area_exact" or f"{scene}/frozen_X/one" in worker


def test_blocks_do_not_depend_on_the_device_count():
    """The block size is the batch's alone; the padded rows are a multiple of devices x block."""
    for rows in (1, 16, 100, 256, 600, 4096, 10_000):
        B = sharding.block_rows(rows)
        assert B == min(rows, sharding.BLOCK)
        for n in (1, 2, 3, 4):
            b, per, padded = sharding.layout(rows, n)
            assert b == B and padded == n * per * B and padded >= rows and (per - 1) * n * B < rows
    assert sharding.layout(600, 4, block=256) == (256, 1, 1024) and sharding.local_rows(4096, 4, 256) == 1024


def test_one_device_blocks_equal_per_block_calls(x64, monkeypatch):
    """float64, one device: a batch of several blocks equals the kernel called on each zero-padded block."""
    monkeypatch.setattr(sharding, "BLOCK", 256)
    f = jax.jit(lambda x, valid: jnp.where(valid[:, None], 2.0 * x + jnp.sin(x) * x, 0.0))
    r = np.random.default_rng(0)
    X, V = r.standard_normal((600, 3)), r.random(600) < 0.9
    with sharding.limit(1):
        assert sharding.devices() == 1
        got = sharding.call(f, X, V)
    assert isinstance(got, np.ndarray) and got.shape == (600, 3)
    B = 256
    Xp, Vp = np.concatenate([X, np.zeros((3 * B - 600, 3))]), np.concatenate([V, np.zeros(3 * B - 600, bool)])
    ref = np.concatenate([np.asarray(f(Xp[i : i + B], Vp[i : i + B])) for i in range(0, 3 * B, B)])[:600]
    np.testing.assert_array_equal(got, ref)


def test_per_link_inside_jit_equals_plain(x64):
    """float64, one device: per_link over blocks inside jit equals the unblocked product."""
    r = np.random.default_rng(1)
    K, idx, X = r.standard_normal((300, 4, 4)), r.integers(0, 50, 300), r.standard_normal((50, 4, 3))
    f = jax.jit(lambda K, i, X: sharding.per_link(lambda K, i, X: K @ X[i], (K, i), (X,), block=64))
    np.testing.assert_allclose(np.asarray(f(K, idx, X)), np.matmul(K, X[idx]), rtol=1e-14, atol=1e-14)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="sharding.limit"):
        with sharding.limit(0):
            pass
    with pytest.raises(ValueError, match="sharding.call: n must be"):
        sharding.call(jnp.sin, np.zeros(4), n=jax.local_device_count() + 1)
    with pytest.raises(ValueError, match="leading link axis"):
        sharding.call(jnp.add, np.zeros(4), np.zeros(5))
    with pytest.raises(ValueError, match="block_rows"):
        sharding.block_rows(0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_process_solve_equals_one_process(worker, tmp_path):
    """float64: figure2_point solved by two processes on loopback (jax.distributed, gloo, 2 CPU devices
    each) equals, bit for bit, the one-process solves on 4 devices and on 1."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", PYTHONPATH=str(ROOT))
    env.pop("JAX_PLATFORMS", None)
    port, out = _free_port(), tmp_path / "solution"
    cmd = [sys.executable, "-m", "wavjax.distributed", str(ROOT / "configs/scenes/figure2_point.toml")]
    cmd += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--basis", "M2", "--eps", "2e-2"]
    cmd += ["--min-area", "2e-2", "--dtype", "float64", "--block", "32", "--out", str(out)]
    procs = [subprocess.Popen(cmd + ["--process-id", str(i)], env=env, cwd=ROOT) for i in range(2)]
    try:
        assert [p.wait(timeout=300) for p in procs] == [0, 0]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    sol = wj.Solution.load(out.with_suffix(".npz"))
    h = sol.hierarchy
    assert sol.stats["devices"] == 4
    assert h.size == int(worker["figure2_point/size/many"])
    np.testing.assert_array_equal(h.B[: h.size], worker["figure2_point/B/many"])
    np.testing.assert_array_equal(h.B[: h.size], worker["figure2_point/B/one"])
