"""Transport blocks per second: kernels.transport_blocks and area_link_kernel, M1/M2/M3, float32.

Random well-separated patch pairs (full supports, full visibility), 3 Gauss points
per axis, batches of L links; compile time is excluded (one warm-up call), the
figure is the median over repeats. Prints figures, asserts nothing.

Each kernel is timed in both variants: ``near`` (singularity subtraction with
Lambert's exact form factor: what every link whose patches are close takes, and in
the solves measured in benchmarks/README.md nearly all of them) and ``far`` (plain
Gauss product quadrature, only for links with kernels.far_field true). The pairs
here are all far-field by that criterion, but the near variant does the same work
on them as on close pairs.

    .venv/bin/python benchmarks/bench_kernels.py [--links 4096] [--repeats 7] [--dtype float32] [--q 3]

Goal (issue 2): >= 2 M M3 transport blocks/s on the 2-core CPU machine.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from wavjax.kernels import N_TEST, area_link_kernel, transport_blocks


def make_links(L, k, q, dtype, seed=0):
    rng = np.random.default_rng(seed)
    rec = np.zeros((L, 3, 3))
    emi = np.zeros((L, 3, 3))
    rec[:, 0] = rng.uniform(0, 4, size=(L, 3)) * [1, 1, 0]
    rec[:, 1] = [0.2, 0, 0]
    rec[:, 2] = [0, 0.2, 0]
    emi[:, 0] = rng.uniform(0, 4, size=(L, 3)) * [1, 1, 0] + [0, 0, 2.0]
    emi[:, 1] = [0, 0.2, 0]
    emi[:, 2] = [0.2, 0, 0]  # facing down
    Q, F, T = q * q, 4 * q * q, N_TEST * N_TEST
    d = np.dtype(dtype)
    one = lambda *s: np.ones(s, d)  # noqa: E731
    U = rng.normal(size=(L, k * k, 3)).astype(d)
    area_args = (
        rec.astype(d),
        emi.astype(d),
        U,
        np.full((L, 3), 0.5, d),
        one(L, Q),
        one(L, Q),
        one(L, F),
        one(L),
        one(L, T),
        one(L, Q),
        one(L, T),
        np.ones(L, bool),
    )
    tb_args = (rec.astype(d), emi.astype(d), one(L, Q), one(L), one(L, Q), np.ones(L, bool))
    return area_args, tb_args


def timeit(fn, repeats):
    jax.block_until_ready(fn())  # compile + warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--q", type=int, default=3)
    args = ap.parse_args()
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    L, q = args.links, args.q
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {args.dtype}, q = {q}, L = {L} links per call")
    print(f"{'basis':6s} {'kernel':18s} {'variant':7s} {'median ms':>10s} {'blocks/s':>12s}")
    rates = {}
    for basis, k in (("M1", 1), ("M2", 2), ("M3", 3)):
        area_args, tb_args = make_links(L, k, q, args.dtype)
        for name, fn in (
            ("transport_blocks", lambda a=tb_args, k=k, near=True: transport_blocks(*a, k=k, q=q, near=near)),
            ("area_link_kernel", lambda a=area_args, k=k, near=True: area_link_kernel(*a, k=k, q=q, near=near)),
        ):
            for variant in ("near", "far"):
                t = timeit(lambda fn=fn, v=variant: fn(near=v == "near"), args.repeats)
                rates[(basis, name, variant)] = L / t
                print(f"{basis:6s} {name:18s} {variant:7s} {1e3 * t:10.2f} {L / t:12.3e}")
    goal = 2e6
    for variant in ("near", "far"):
        r = rates[("M3", "transport_blocks", variant)]
        print(f"M3 transport_blocks ({variant}): {r:.3e} blocks/s = {r / goal:.2f} x the 2 M/s goal")


if __name__ == "__main__":
    main()
