"""Experiment (not landed, see README.md): coarse-emitter links of the M1 furnace given the power of the leaves under
their emitter. Usage: PYTHONPATH=$PWD .venv/bin/python unlanded/furnace_leaf_power_experiment.py SHOTS"""
import sys, time, warnings, numpy as np
import wavjax as wj; wj.enable_x64()
from wavjax import scenes, exact_power, energy, oracle as O
warnings.simplefilter("ignore")
orig_epe = O.Oracle._emitter_power_error
def epe(self, e_b, r_b, ok, exact, scale):
    # recompute leaves' power per link (as the oracle does) and stash it
    h = self.h
    fine = np.full((len(e_b), 3), np.nan)
    sel = np.nonzero(ok & (h.n_children[e_b] > 0))[0]
    for i in sel:
        nodes = np.concatenate(h.descendants_by_level(np.array([e_b[i]])))
        lf = nodes[(h.n_children[nodes] == 0) & ~h.empty[nodes]]
        P = energy.area_link_power(h.geom(np.repeat(r_b[i], len(lf))), h.geom(lf), h.U[lf], h.m_q[lf], self.solver.k, self.solver.st_q, self.solver.w_q)
        fine[i] = np.nansum(P, axis=0)
    self.last_fine = fine
    return orig_epe(self, e_b, r_b, ok, exact, scale)
O.Oracle._emitter_power_error = epe
orig_correct = exact_power.correct
import wavjax.solver as S
def corr(h, e, r, dH, V, rho, k, q, known=None):
    dR, dH = orig_correct(h, e, r, dH, V, rho, k, q, known)
    fine = S._ORACLE.last_fine
    el = exact_power.eligible(h, e, r, V) & np.isfinite(fine).all(1)
    s = np.sqrt(h.area[r]) * h.moment[r, 0]
    dH[el, 0, :] = fine[el] / s[el, None]
    return rho[:, None, :] * dH, dH
exact_power.correct = corr
orig_init = O.Oracle.__init__
def init(self, solver):
    orig_init(self, solver); S._ORACLE = self; self.last_fine = None
O.Oracle.__init__ = init
t = time.time()
sol = wj.solve(scenes.furnace_box(rho=0.9), wj.SolverConfig(basis="M1", dtype="float64", max_shots=int(sys.argv[1])))
em = np.max(sol.stats["emitted_power"])
print("shots", sol.stats["shots"], "patches", sol.stats["patches"], "escaped", sol.stats["escaped_power"][0]/em, "energy_error", sol.stats["energy_error"][0], "t %.1f" % (time.time()-t))
print([round(np.asarray(h["delivered"])[0] / np.asarray(h["shot_power"])[0], 5) for h in sol.history])
