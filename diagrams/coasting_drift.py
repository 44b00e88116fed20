"""How far a coasted joint drifts from the truth (the measurement behind
`FaultHandling.coast_s`), in mm of edge at the arm's lever, for coasts of 1 to 25 samples.

From a run folder of `dozer-drake run` (its timeseries.npz and scenario.yaml):
  - open loop, any run: from every sample of the logged true state, the NMPC's model stepped
    under the logged commands, the pressures and the spool reset to the logged truth at each
    sample (as `systems.state_coaster.ModelCoaster` does with valid pressures); the worst
    edge drift over the run's start samples;
  - with --fault-start S, a run with sensors on (measured_state logged) whose joint was silent
    from S on: the coasted angle the controller read against the true one (of the instant
    the reading stands for: `Scenario.measurement_age_s` earlier), within T of S.

    dozer-drake run trench --set nmpc.timing.deadline_ms=.inf --out /tmp/trench
    python diagrams/coasting_drift.py /tmp/trench
    dozer-drake run trench --set sensors.enabled=true --set fault_handling.coast_s=5 \\
        --set 'faults=[!SensorDropout {sensor: joint, start_s: 2.0, end_s: 7.0}]' \\
        --set nmpc.timing.deadline_ms=.inf --out /tmp/trench_dropout
    python diagrams/coasting_drift.py /tmp/trench_dropout --fault-start 2.0
"""

import argparse
from pathlib import Path

import numpy as np

from dozer_drake.build.scenario_physics import controller_params
from dozer_drake.loading import load_scenario
from dozer_drake.model.backends import make_prediction_model
from dozer_drake.model.kinematics import edge_in_world
from dozer_drake.model.prediction import model_state

SAMPLES = (1, 5, 10, 15, 18, 19, 20, 25)


def edge_lever_m(arm, pose, theta1, step=1e-6) -> float:
    """How far the edge's elevation moves per rad of theta1 (central difference)."""
    return abs(edge_in_world(arm, pose, theta1 + step)[1]
               - edge_in_world(arm, pose, theta1 - step)[1]) / (2 * step)


def open_loop_drift(logs, scenario) -> dict[int, float]:
    """The worst edge drift (m, signed) of the model coasted over n samples, per n."""
    params = controller_params(scenario)
    ts = scenario.nmpc.timing.sample_time_s
    model = make_prediction_model(params, ts, scenario.nmpc.model)
    per = round(ts / (logs["time"][1] - logs["time"][0]))

    def state(i):
        joint, p, spool = logs["joint_state"][i], logs["pressures"][i], logs["spool"][i]
        return model_state(joint[0], joint[1], p[0], p[1], spool[0], spool[1])

    worst = dict.fromkeys(SAMPLES, 0.0)
    for k in range((len(logs["time"]) - 1) // per - max(SAMPLES)):
        x = state(k * per)
        for n in range(1, max(SAMPLES) + 1):
            # A logged command is the one held before that instant's update: one log period
            # after t_k it is u_k.
            x = model.advance(x, logs["command"][(k + n - 1) * per + 1, 0], ts)
            i = (k + n) * per
            x = np.concatenate([x[:2], state(i)[2:]])
            if n in worst:
                lever = edge_lever_m(params.arm, logs["body_pose"][i], logs["joint_state"][i, 0])
                drift = (x[0] - logs["joint_state"][i, 0]) * lever
                worst[n] = drift if abs(drift) > abs(worst[n]) else worst[n]
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--fault-start", type=float, default=None)
    args = parser.parse_args()
    logs = np.load(args.run / "timeseries.npz")
    scenario = load_scenario(args.run / "scenario.yaml")
    ts = scenario.nmpc.timing.sample_time_s
    if args.fault_start is None:
        for n, drift in open_loop_drift(logs, scenario).items():
            print(f"coast {n * ts:.2f} s: worst edge drift {1e3 * drift:+.2f} mm")
        return
    t = logs["time"]
    lever = edge_lever_m(controller_params(scenario).arm, logs["body_pose"][0],
                         logs["joint_state"][0, 0])
    # The state read at t is the sensors' of t - age (their hold and bus delay).
    shift = round(scenario.measurement_age_s() / (t[1] - t[0]))
    off = np.abs(logs["measured_state"][shift:, 0] - logs["joint_state"][:t.size - shift, 0])
    t = t[shift:]
    print(f"before the fault: |read - true| up to {1e3 * off[t < args.fault_start].max():.3f} "
          "mrad")
    for n in SAMPLES:
        within = (t >= args.fault_start) & (t <= args.fault_start + n * ts + 1e-9)
        print(f"within {n * ts:.2f} s: |coasted - true| up to {1e3 * off[within].max():.3f} mrad"
              f" = {1e3 * lever * off[within].max():.2f} mm of edge")


if __name__ == "__main__":
    main()
