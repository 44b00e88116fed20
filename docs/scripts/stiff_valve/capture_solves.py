"""Run a scenario (deadline off) and keep every solve's problem data, plan and the plant logs.
Usage: capture_solves.py SCENARIO OUT.npz [--set path=value ...]"""
import sys
import numpy as np
import os
from dozer_drake.model import prediction
if os.environ.get("STIFF_SCALE"): prediction.STIFF_SCALE = float(os.environ["STIFF_SCALE"])
import dozer_drake
from dozer_drake.systems import nmpc as nmpc_mod

name, out = sys.argv[1], sys.argv[2]
sets = {}
for a in sys.argv[3:]:
    k, v = a.split("=", 1); sets[k] = v
captured = []
orig = nmpc_mod.NmpcController._solve
def _solve(self, *args, **kw):
    plan, record, problem = orig(self, *args, **kw)
    d = problem.data
    captured.append((record.time_s, np.array(d.x0), np.array(d.reference), d.tau_ext, d.pitch,
                     np.array(plan), record.cost_evaluations, record.cost))
    return plan, record, problem
nmpc_mod.NmpcController._solve = _solve
sc = dozer_drake.load_scenario(name)
sc = dozer_drake.with_overrides(sc, {"nmpc.timing.deadline_ms": "inf", **sets})
r = dozer_drake.simulate(sc)
t = np.array([c[0] for c in captured])
np.savez(out, t=t, x0=np.array([c[1] for c in captured]), ref=np.array([c[2] for c in captured]),
         tau=np.array([c[3] for c in captured]), pitch=np.array([c[4] for c in captured]),
         plan=np.array([c[5] for c in captured]), rollouts=np.array([c[6] for c in captured]),
         cost=np.array([c[7] for c in captured]),
         time=r.logs["time"], joint_state=r.logs["joint_state"], world_error=r.world_error_m,
         **{f"log_{k}": v for k, v in r.logs.items() if isinstance(v, np.ndarray) and v.ndim <= 2})
we = np.abs(r.world_error_m)
print(f"{name}: max world error {1e3*we.max():.4f} mm at t={r.logs['time'][we.argmax()]:.3f}; "
      f"rollouts/solve {np.mean([c[6] for c in captured]):.3f}; logs: {sorted(r.logs)}")
