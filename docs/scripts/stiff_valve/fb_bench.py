"""CPU time per layer of the RTI feedback on a prepared trench-like problem (loop of N calls)."""
import time, dataclasses, sys
import numpy as np
import dozer_drake
from dozer_drake.build.scenario_physics import controller_params
from dozer_drake.model import physics
from dozer_drake.model.prediction import model_state
from dozer_drake.systems.nmpc import NmpcController
from dozer_drake.nmpc_settings import Rti
from dozer_drake.control.ocp import solve_ocp, shifted_plan
sc = dozer_drake.load_scenario("trench")
sc = dozer_drake.with_overrides(sc, {"nmpc.timing.deadline_ms": "inf"})
sc = dataclasses.replace(sc, nmpc=dataclasses.replace(sc.nmpc, solver=Rti()))
params = controller_params(sc)
ctrl = NmpcController(params, sc.nmpc, physics.joint_range(params.arm, params.cylinder))
state = np.array([0.05, 0.02, 2.0e6, 8.0e6, 0.1, 0.0])
x0 = model_state(*state)
ref = x0[0] + 0.002 * np.arange(1, 11)
plan = np.full(5, 0.2)
prepared, _ = ctrl.prepare(x0, ref, 0.0, 0.0, plan)
vec = ctrl.backend.prepared_vector(prepared)
N = 3000
def cpu(fn):
    fn()
    t = time.thread_time()
    for _ in range(N): fn()
    return (time.thread_time() - t) / N * 1e6
problem = ctrl.problem_at(x0, ref, 0.0, 0.0, prepared=prepared)
print(f"backend.feedback   {cpu(lambda: ctrl.backend.feedback(problem, prepared)):7.1f} us CPU")
print(f"solve_ocp          {cpu(lambda: solve_ocp(ctrl.backend, ctrl.problem_at(x0, ref, 0.0, 0.0, prepared=prepared), plan, 0)):7.1f} us CPU")
print(f"controller.solve   {cpu(lambda: ctrl.solve(0.0, state, ref, 0.0, plan, 0.0, prepared=vec)):7.1f} us CPU")
if "--profile" in sys.argv:
    import cProfile, pstats
    pr = cProfile.Profile(); pr.enable()
    for _ in range(N): ctrl.solve(0.0, state, ref, 0.0, plan, 0.0, prepared=vec)
    pr.disable(); pstats.Stats(pr).sort_stats("tottime").print_stats(30)
