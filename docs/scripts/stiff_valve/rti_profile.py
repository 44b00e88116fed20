"""The RTI's feedback phase (NmpcController._solve with a prepared linearisation): CPU time per
call (time.thread_time) and a cProfile of only those calls. Usage: rti_profile.py SCENARIO [--set k=v]"""
import cProfile, pstats, sys, time
import numpy as np
import dozer_drake
from dozer_drake.systems import nmpc as nmpc_mod
name = sys.argv[1]
sets = dict(a.split("=", 1) for a in sys.argv[2:] if "=" in a)
prof = cProfile.Profile()
cpu, wall, prepared = [], [], []
orig = nmpc_mod.NmpcController._solve
PROFILE = "--profile" in sys.argv
def _solve(self, *args, **kw):
    if PROFILE: prof.enable()
    c0, w0 = time.thread_time(), time.perf_counter()
    out = orig(self, *args, **kw)
    c1, w1 = time.thread_time(), time.perf_counter()
    if PROFILE: prof.disable()
    cpu.append(c1 - c0); wall.append(w1 - w0); prepared.append(out[1].prepared)
    return out
nmpc_mod.NmpcController._solve = _solve
from dozer_drake.nmpc_settings import Rti
import dataclasses
sc = dozer_drake.load_scenario(name)
sc = dozer_drake.with_overrides(sc, {"nmpc.timing.deadline_ms": "inf", **sets})
sc = dataclasses.replace(sc, nmpc=dataclasses.replace(sc.nmpc, solver=Rti()))
r = dozer_drake.simulate(sc)
cpu, wall, prepared = np.array(cpu) * 1e3, np.array(wall) * 1e3, np.array(prepared)
c = cpu[prepared]; w = wall[prepared]
we = np.abs(r.world_error_m).max() * 1e3
print(f"{name}: max world error {we:.4f} mm; failures {r.solve_log.failures}; prepared feedbacks {prepared.sum()}/{len(prepared)}: "
      f"CPU ms median {np.median(c):.4f} p99 {np.percentile(c, 99):.4f} max {c.max():.4f}; "
      f"wall ms median {np.median(w):.4f} p99 {np.percentile(w, 99):.4f}")
if PROFILE:
    pstats.Stats(prof).sort_stats("tottime").print_stats(25)
