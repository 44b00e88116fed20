"""One setting over every shipped NMPC scenario (deadline off): max world error and rollouts per solve.
Usage: [STIFF_SCALE=z0] study.py LABEL OUT.jsonl [path=value ...]"""
import json, os, sys
import numpy as np
from dozer_drake.model import prediction
if os.environ.get("STIFF_SCALE"):
    prediction.STIFF_SCALE = float(os.environ["STIFF_SCALE"])
import dozer_drake
label, out = sys.argv[1], sys.argv[2]
sets = dict(a.split("=", 1) for a in sys.argv[3:])
names = os.environ.get("SCENARIOS", "trench load stationary trench_terrain trench_soil").split()
for name in names:
    sc = dozer_drake.load_scenario(name)
    sc = dozer_drake.with_overrides(sc, {"nmpc.timing.deadline_ms": "inf", **sets})
    r = dozer_drake.simulate(sc)
    ev = [rec.cost_evaluations for rec in r.solve_log.records]
    row = {"label": label, "scenario": name, "sets": sets, "stiff_scale": prediction.STIFF_SCALE,
           "max_mm": float(1e3 * np.max(np.abs(r.world_error_m))),
           "rms_mm": float(1e3 * np.sqrt(np.mean(r.world_error_m ** 2))),
           "rollouts": float(np.mean(ev)), "failures": int(r.solve_log.failures)}
    print(json.dumps(row), flush=True)
    with open(out, "a") as f:
        f.write(json.dumps(row) + "\n")
