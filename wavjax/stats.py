"""What a solve reports: the counters its parts bump while it runs, and ``SolveStats``, the record that
becomes ``Solution.stats`` (``to_dict``: the public keys of shared/API.md, JSON-ready)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Counters", "SolveStats"]


@dataclass
class Counters:
    """Work done so far, bumped by the solver and its parts (oracle, visibility, discontinuity driver)."""

    links: int = 0
    refined_receiver: int = 0
    refined_emitter: int = 0
    vis_points: int = 0
    vis_culled_points: int = 0
    vis_rays: int = 0
    vis_known_points: int = 0  # points on pieces known to be wholly lit or in the umbra: no query
    kernel_calls: int = 0
    far_links: int = 0  # area links evaluated with the far-field kernel (kernels.far_field)
    near_links: int = 0  # ... and with the singularity subtraction
    pairs_without_occluders: int = 0
    pairs_with_occluders: int = 0
    pairs_batched: int = 0  # surface pairs whose shaft candidates came from culling.ShaftBatch
    pairs_batch_fallbacks: int = 0  # ... of them, done by shaft_candidates inside it (non-convex, flat shafts)
    skipped_receivers: int = 0
    disc_two_oracle: int = 0  # links whose refinement was tested without visibility
    disc_computed: int = 0  # shadow regions computed (one interaction each)
    disc_introduced: int = 0  # discontinuity splits made
    disc_event_splits: int = 0  # ... of them along an EV / VE event line inside a penumbra (dm_event_lines)
    disc_discarded: int = 0  # computed but not used (split not simple enough, or failed)


@dataclass
class SolveStats:
    """One solve's figures. Powers are per channel (W, f[3]); ``energy`` holds the independent energy check's
    keys (wavjax.energy), ``visibility_backend`` the backend's own keys (visibility.backends)."""

    patches: int
    leaves: int
    memory_bytes: int
    seconds: float
    compile_seconds: float
    shots: int
    emitted: np.ndarray
    absorbed: np.ndarray
    unshot: np.ndarray
    escaped: np.ndarray
    counters: Counters
    visibility: str
    discontinuities: bool
    special_bytes: int
    devices: int
    energy: dict = field(default_factory=dict)
    visibility_backend: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        c = self.counters
        # the bookkeeping identity, true by construction (escaped is what a shot did not deliver); the
        # independent check is ``energy_error`` (wavjax.energy)
        balance = self.emitted - self.absorbed - self.unshot - self.escaped
        return self.energy | {
            "patches": int(self.patches),
            "leaves": int(self.leaves),
            "links": int(c.links),
            "memory_bytes": self.memory_bytes,
            "seconds": self.seconds,
            "compile_seconds": self.compile_seconds,
            "solve_seconds": self.seconds - self.compile_seconds,
            "shots": int(self.shots),
            "emitted_power": self.emitted.tolist(),
            "absorbed_power": self.absorbed.tolist(),
            "unshot_power": self.unshot.tolist(),
            "escaped_power": self.escaped.tolist(),
            "balance_residual": balance.tolist(),
            "refined_receiver": c.refined_receiver,
            "refined_emitter": c.refined_emitter,
            "kernel_calls": c.kernel_calls,
            "devices": self.devices,  # devices every link batch was sharded over (all processes)
            "area_links_far": c.far_links,  # area-link evaluations by the far-field kernel (kernels.far_field)
            "area_links_near": c.near_links,  # ... and by the near-field one (singularity subtraction)
            "visibility": {
                "backend": self.visibility,
                "points": c.vis_points,
                "culled_points": c.vis_culled_points,
                "queried_points": c.vis_points - c.vis_culled_points - c.vis_known_points,
                "known_points": c.vis_known_points,  # answered from the discontinuity mesh [HA04 4.3]
                "rays": c.vis_rays,
                "pairs_with_occluders": c.pairs_with_occluders,
                "pairs_without_occluders": c.pairs_without_occluders,
                "pairs_batched": c.pairs_batched,
                "pairs_batch_fallbacks": c.pairs_batch_fallbacks,
                **self.visibility_backend,
            },
            "skipped_receivers": c.skipped_receivers,
            "discontinuities": {
                "enabled": self.discontinuities,
                "two_oracle_tests": c.disc_two_oracle,
                "computed": c.disc_computed,
                "introduced": c.disc_introduced,
                "event_splits": c.disc_event_splits,
                "discarded": c.disc_discarded,
                "special_bytes": int(self.special_bytes),
            },
        }
