"""One solve over several processes with jax.distributed: link batches sharded across every process.

The host-side hierarchy is replicated, not partitioned: every process runs the same deterministic
driver on the same scene and config, so all of them make the same refinement decisions and only the
kernel batches (the arithmetic) cross processes, one all-gather per batch (see wavjax/sharding.py). A stored-
link (galerkin) solve's linear system runs inside one jitted loop on process-local arrays: each process
solves it over its own devices, with the same result.
Partitioning the hierarchy would need the shooting loop, shapely splits and push-pull distributed too,
for scenes whose tree does not fit one host; this scene scale does not need it.

Launch (two local processes on loopback, two CPU devices each; one command per process):

    for i in 0 1; do XLA_FLAGS=--xla_force_host_platform_device_count=2 .venv/bin/python -m wavjax.distributed \\
        --coordinator 127.0.0.1:23456 --num-processes 2 --process-id $i \\
        configs/scenes/figure2_point.toml --basis M2 --eps 2e-2 --out /tmp/wj_dist/solution & done; wait

Process 0 writes the solution (``Solution.save``: <out>.npz and <out>.json); the others only compute.
"""

from __future__ import annotations

import argparse

import jax

__all__ = ["initialize", "main"]


def initialize(coordinator: str, num_processes: int, process_id: int) -> None:
    """jax.distributed.initialize with the CPU collectives (gloo) that the per-batch all-gather needs."""
    if not isinstance(num_processes, int) or num_processes < 1:
        raise ValueError(f"num_processes: must be a positive int, got {num_processes!r}")
    if not isinstance(process_id, int) or not 0 <= process_id < num_processes:
        raise ValueError(f"process_id: must be in 0..{num_processes - 1}, got {process_id!r}")
    if not isinstance(coordinator, str) or ":" not in coordinator:
        raise ValueError(f"coordinator: must be 'host:port', got {coordinator!r}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wavjax.distributed", description=__doc__.splitlines()[0])
    ap.add_argument("scene", help="scene file (anything wavjax.load_scene reads)")
    ap.add_argument("--coordinator", required=True, help="host:port of process 0")
    ap.add_argument("--num-processes", type=int, required=True)
    ap.add_argument("--process-id", type=int, required=True)
    ap.add_argument("--basis", default="M3")
    ap.add_argument("--eps", type=float, default=1e-2)
    ap.add_argument("--min-area", type=float, default=1e-3)
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--method", default="shooting", help="shooting | galerkin")
    ap.add_argument("--visibility", default="ray", help="ray | exact | gl | none")
    ap.add_argument("--block", type=int, default=None, help="links per kernel block (default sharding.BLOCK)")
    ap.add_argument("--out", required=True, help="path stem process 0 saves the solution to")
    args = ap.parse_args(argv)
    initialize(args.coordinator, args.num_processes, args.process_id)
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import wavjax as wj
    from wavjax import sharding

    if args.block is not None:
        if args.block < 1:
            raise ValueError(f"--block: must be a positive int, got {args.block}")
        sharding.BLOCK = args.block
    scene = wj.load_scene(args.scene)
    cfg = wj.SolverConfig(
        basis=args.basis,
        eps=args.eps,
        min_area=args.min_area,
        dtype=args.dtype,
        method=args.method,
        visibility=args.visibility,
    )
    sol = wj.solve(scene, cfg)
    if jax.process_index() == 0:
        path = sol.save(args.out)
        print(f"{path}: {sol.stats['patches']} patches, {sol.stats['links']} links, {sol.stats['devices']} devices")
    jax.distributed.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
