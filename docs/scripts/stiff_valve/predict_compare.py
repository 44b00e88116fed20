"""Open-loop prediction error of model variants against the plant, from a captured closed loop.
For each solve in [t0, t1]: roll out the model from the solve's x0 with the commands actually
applied over the next Np samples; compare theta (and p_a) to the plant's at those instants.
Usage: predict_compare.py CAPTURE.npz SCENARIO t0 t1"""
import sys
import numpy as np
import dozer_drake
from dozer_drake.build.scenario_physics import controller_params
from dozer_drake.model import prediction
from dozer_drake.model.prediction import PredictionModel, ModelSmoothing

cap = np.load(sys.argv[1]); name = sys.argv[2]; t0, t1 = float(sys.argv[3]), float(sys.argv[4])
sc = dozer_drake.load_scenario(name)
params = controller_params(sc)
ts = sc.nmpc.timing.sample_time_s
m = sc.nmpc.model
base = ModelSmoothing(m.friction_smoothing_m_s, m.opening_smoothing, m.limit_valve_smoothing_pa)
def smooth(w): return ModelSmoothing(base.friction_velocity_m_s, base.opening_smoothing, w)
variants = {  # name: (smoothing, substeps, stiff_scale)
    "etd 2e5 /6": (smooth(2e5), 6, 1.0),
    "rk4 2e5 /6": (smooth(2e5), 6, 1e12),
    "etd 1e5 /6": (smooth(1e5), 6, 1.0),
    "rk4 1e5 /6": (smooth(1e5), 6, 1e12),
    "etd 2e5 /200": (smooth(2e5), 200, 1.0),
    "etd 1e5 /200": (smooth(1e5), 200, 1.0),
    "etd 2e4 /200": (smooth(2e4), 200, 1.0),
}
t, x0s, plans, taus, pitches = cap["t"], cap["x0"], cap["plan"], cap["tau"], cap["pitch"]
cmd = plans[:, 0]
time, js = cap["time"], cap["joint_state"]
Np = sc.nmpc.problem.prediction_horizon
pa_log = cap["log_pressures"] if "log_pressures" in cap else None
idx = [k for k in range(len(t)) if t0 <= t[k] <= t1 and k + Np < len(t)]
res = {}
for vname, (smo, sub, z0) in variants.items():
    prediction.STIFF_SCALE = z0
    model = PredictionModel(params, ts, sub, smo)
    errs, perrs = [], []
    for k in idx:
        x = np.array(x0s[k]); th = []
        pa = []
        for j in range(Np):
            x = model.step(x, cmd[k + j], taus[k], pitches[k]); th.append(x[0]); pa.append(x[2])
        tj = t[k] + ts * np.arange(1, Np + 1)
        # the plant's state at those instants is the next solves' x0 (measured, no delay)
        th_plant = x0s[k + 1:k + Np + 1, 0]; pa_plant = x0s[k + 1:k + Np + 1, 2]
        errs.append(np.array(th) - th_plant); perrs.append(np.array(pa) - pa_plant)
    res[vname] = (np.array(errs), np.array(perrs))
    e, pe = res[vname]
    print(f"{vname:14s} theta err over horizon: rms {1e6*np.sqrt(np.mean(e**2)):8.2f} urad, "
          f"max {1e6*np.max(np.abs(e)):8.2f} urad, at step 1 rms {1e6*np.sqrt(np.mean(e[:,0]**2)):7.2f}; "
          f"p_a step1 rms {1e3*np.sqrt(np.mean(pe[:,0]**2)):.1f} kPa, max {1e3*np.max(np.abs(pe[:,0])):.1f}", flush=True)
prediction.STIFF_SCALE = 1.0
print("per solve (t, p_a plant MPa, theta err at step 1/5/10 urad per variant):")
for n, k in enumerate(idx):
    row = f"t={t[k]:.2f} pa={x0s[k,2]:.3f} u={cmd[k]:+.3f} "
    for vname in variants:
        e = res[vname][0][n]
        row += f"| {e[0]*1e6:+6.1f} {e[4]*1e6:+7.1f} {e[9]*1e6:+7.1f} "
    print(row)
