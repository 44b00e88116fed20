"""Re-solve captured closed-loop problems with SNOPT on the ETD and the RK4 model (numpy backend),
same warm start: plans, each plan's cost under both models, rollouts.
Usage: resolve.py CAPTURE.npz SCENARIO t0 t1"""
import sys, dataclasses
import numpy as np
import dozer_drake
from dozer_drake.build.scenario_physics import controller_params
from dozer_drake.model import physics, prediction
from dozer_drake.systems.nmpc import NmpcController
from dozer_drake.control.ocp import solve_ocp

cap = np.load(sys.argv[1]); name = sys.argv[2]; t0, t1 = float(sys.argv[3]), float(sys.argv[4])
sc = dozer_drake.load_scenario(name)
sc = dozer_drake.with_overrides(sc, {"nmpc.timing.deadline_ms": "inf", "nmpc.model.backend": "numpy"})
params = controller_params(sc)
jr = physics.joint_range(params.arm, params.cylinder)
ctrl = NmpcController(params, sc.nmpc, jr)
t = cap["t"]
def with_scale(z0, fn):
    prediction.STIFF_SCALE = z0
    try: return fn()
    finally: prediction.STIFF_SCALE = 1.0
for k in range(len(t)):
    if not (t0 <= t[k] <= t1): continue
    x0, ref, tau, pitch, prev = cap["x0"][k], cap["ref"][k], cap["tau"][k], cap["pitch"][k], cap["plan"][k-1]
    out = {}
    for label, z0 in (("etd", 1.0), ("rk4", 1e12)):
        def run():
            p = ctrl.problem_at(x0, ref, tau, pitch)
            r = solve_ocp(ctrl.backend, p, prev, ctrl._gauss_newton_steps)
            return r, p.rollouts
        out[label] = with_scale(z0, run)
    costs = {}
    for plan_label in out:
        for model_label, z0 in (("etd", 1.0), ("rk4", 1e12)):
            costs[(plan_label, model_label)] = with_scale(z0, lambda: ctrl.problem_at(x0, ref, tau, pitch).cost(out[plan_label][0].plan))
    pe, pr = out["etd"][0].plan, out["rk4"][0].plan
    print(f"t={t[k]:.2f} pa={x0[2]:.3f} | etd plan {np.array2string(pe, precision=3)} ({out['etd'][1]} ro, {out['etd'][0].status}) "
          f"| rk4 plan {np.array2string(pr, precision=3)} ({out['rk4'][1]} ro, {out['rk4'][0].status}) | "
          f"J_etd(etd) {costs[('etd','etd')]:.4f} J_etd(rk4) {costs[('rk4','etd')]:.4f} J_rk4(rk4) {costs[('rk4','rk4')]:.4f} J_rk4(etd) {costs[('etd','rk4')]:.4f}", flush=True)
