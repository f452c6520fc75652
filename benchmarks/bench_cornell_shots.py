"""Per shot and per receiver: the power each surface received against the shot's reference, for the closed
boxes of tests/test_masked_emitters.py (no visibility: an order-12 Lambert reference per receiver, cell-fraction
weights on a masked shooter, so per receiver within about 0.06 % of the shot, in total exact) and the Cornell
box (ray visibility: the per-shot Monte Carlo reference of wavjax.energy_occluded, per surface). float64.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_cornell_shots.py SCENE BASIS MAX_SHOTS [key=value ...]

SCENE: box_tri, box_quad (the ceiling's top_a emitting), tribox_<face> (tests' _triangle_box), cornell_tri,
cornell_quad, room (tests/test_footprints.py's block room, floor emitting); key=value pairs go to SolverConfig.
Prints each shot's loss (shot - delivered) and its six largest receiver gaps (reference - received, % of the
shot / the reference's share), then the gaps summed over shots; saves the rows to /tmp/nearfield/diag_*.npy.
Wraps Solver._shoot (a measurement hook, not an API).
"""

import os
import sys
import time

sys.path.insert(0, "tests")
import numpy as np

import wavjax as wj
from wavjax import energy
from wavjax import solver as S
from wavjax.basis import legendre_2d
from wavjax.energy import clip_polygon, lambert_form_factor
from wavjax.energy_occluded import MCReference
from wavjax.quadrature import gauss_square, mask_weights

wj.enable_x64()
name, basis, nshots = sys.argv[1], sys.argv[2], int(sys.argv[3])
kw = {}
for a in sys.argv[4:]:
    k, v = a.split("=")
    try:
        v = float(v) if "." in v or "e" in v else int(v)
    except ValueError:
        pass
    kw[k] = v
if name.startswith("box"):  # box_tri / box_quad (triangle emitter top_a)
    from test_masked_emitters import _box

    scene = _box(name == "box_tri")
    kw.setdefault("visibility", "none")
    kw.setdefault("min_area", 4e-3)
elif name.startswith("tribox_"):
    from test_masked_emitters import _triangle_box

    scene = _triangle_box(name[7:])
    kw.setdefault("visibility", "none")
    kw.setdefault("min_area", 4e-3)
elif name.startswith("cornell"):
    from wavjax.scenes import cornell_box

    scene = cornell_box(name == "cornell_tri")
elif name.startswith("room"):
    from test_footprints import _room

    scene = _room(emit="room_bottom")
ORDER = 12


def per_receiver_ref(sv, shooter, receivers):
    h, sc = sv.h, sv.scene
    surf = sc.surfaces[shooter]
    nodes = np.concatenate(h.descendants_by_level(h.roots[[shooter]]))
    leaves = nodes[h.n_children[nodes] == 0]
    st, w = gauss_square(ORDER)
    m = np.ones((len(leaves), len(st)))
    for i in np.nonzero([h.support[int(n)] is not None for n in leaves])[0]:
        m[i] = mask_weights(h.support[int(leaves[i])], (0.0, 1.0, 0.0, 1.0), ORDER)
    y = (
        h.origin[leaves, None] + st[None, :, 0, None] * h.u[leaves, None] + st[None, :, 1, None] * h.v[leaves, None]
    ).reshape(-1, 3)
    Lq = legendre_2d(h.k, st[:, 0], st[:, 1])
    u_y = np.einsum("qa,nac->nqc", Lq, h.U[leaves]) / np.sqrt(h.area[leaves])[:, None, None]
    wA = (w[None] * m * h.area[leaves][:, None]).reshape(-1)
    wu = wA[:, None] * u_y.reshape(-1, 3)
    out = np.zeros((len(sc.surfaces), 3))
    c, n = surf.vertices[0], surf.normal
    for r in receivers:
        rs = sc.surfaces[r]
        cl = clip_polygon(rs.vertices, c, n)
        if len(cl) < 3:
            continue
        front = (y - rs.vertices[0]) @ rs.normal > 0
        F = np.where(front, lambert_form_factor(y, n, cl), 0.0)
        out[r] = (wu * F[:, None]).sum(0)
    return out


rows = []
orig = S.Solver._shoot


def shoot(self, shooter, is_light):
    h = self.h
    H0 = self.H_in[: h.size].copy()
    n0 = h.size
    ref_surf = None
    if self.cfg.visibility == "none" and not is_light:
        n = len(self.scene.surfaces)
        recv = [r for r in range(n) if r != shooter]
        ref_surf = per_receiver_ref(self, shooter, recv)
    t = time.perf_counter()
    P, d = orig(self, shooter, is_light)
    H = self.H_in[: h.size].copy()
    H[:n0] -= H0
    got = energy.received_power(h, H, len(self.scene.surfaces))
    last = self.audit.last
    if isinstance(last, MCReference):
        ref_surf = last.per_surface
    rows.append(
        dict(
            shooter=self.scene.surfaces[shooter].name if not is_light else "light",
            P=np.asarray(P),
            d=np.asarray(d),
            got=got,
            ref=ref_surf,
            s=time.perf_counter() - t,
        )
    )
    r = rows[-1]
    tot_ref = "" if ref_surf is None else f" ref {ref_surf.sum(0)[1] / P[1]:+.4%}"
    print(
        f"shot {len(rows):3d} {r['shooter']:10s} P {P[1]:.4e} lost {(P[1] - d[1]) / P[1]:+.4%}{tot_ref}  {r['s']:.1f}s",
        flush=True,
    )
    if ref_surf is not None:
        dd = (ref_surf - got)[:, 1] / P[1]
        nm = [s.name for s in self.scene.surfaces]
        print(
            "     "
            + "  ".join(f"{nm[i]} {dd[i]:+.3%}/{ref_surf[i, 1] / P[1]:.2%}" for i in np.argsort(-np.abs(dd))[:6]),
            flush=True,
        )
    return P, d


S.Solver._shoot = shoot
cfg = wj.SolverConfig(basis=basis, dtype="float64", max_shots=nshots, **kw)
t0 = time.perf_counter()
sol = wj.solve(scene, cfg)
st = sol.stats
print(
    "escaped/emitted",
    np.array(st["escaped_power"]) / np.array(st["emitted_power"]),
    "energy_error",
    st.get("energy_error"),
    "shots",
    st["shots"],
    "patches",
    st["patches"],
    f"{time.perf_counter() - t0:.0f}s",
)
names = [s.name for s in scene.surfaces]
# worst receivers: sum over shots of (ref - got) [G]
if all(r["ref"] is not None for r in rows):
    deficit = sum((r["ref"] - r["got"])[:, 1] for r in rows)
    em = st["emitted_power"][1]
    order = np.argsort(-np.abs(deficit))
    print("receiver deficit (ref - got) summed over shots, % of emitted (G):")
    for i in order[:12]:
        print(f"  {names[i]:12s} {deficit[i] / em:+.4%}")
    # per shot per receiver worst
    print("worst (shot, receiver) deficits, % of shot power (G):")
    cells = [
        (k, i, (r["ref"][i, 1] - r["got"][i, 1]) / r["P"][1]) for k, r in enumerate(rows) for i in range(len(names))
    ]
    cells.sort(key=lambda c: -abs(c[2]))
    for k, i, v in cells[:15]:
        share = rows[k]["ref"][i, 1] / rows[k]["P"][1]
        print(f"  shot {k + 1:3d} {rows[k]['shooter']:10s} -> {names[i]:12s} {v:+.4%}  (ref {share:.4%})")
os.makedirs("/tmp/nearfield", exist_ok=True)
keep = [dict(shooter=r["shooter"], P=r["P"], d=r["d"], got=r["got"], ref=r["ref"]) for r in rows]
np.save(f"/tmp/nearfield/diag_{name}_{basis}.npy", np.array(keep, dtype=object), allow_pickle=True)
