"""Prints the edge's world error (max / RMS, mm) with and without delay compensation, on the
stationary and trench scenarios, for sensors ideal, realistic without biases and realistic,
each with a 10 ms bus delay and a 20 ms valve dead time (the README's table).

    python diagrams/delay_compensation.py [--duration S]     # 12 runs of 10 s: about 8 min
"""

import argparse

from dozer_drake.analysis.metrics import compute_metrics
from dozer_drake.loading import load_scenario
from dozer_drake.simulation import simulate

DELAYS = {"sensors.enabled": True, "delays.measurement_s": 0.01,
          "delays.valve_dead_time_s": 0.02}
NO_BIAS = {"sensors.pressure.bias_pa": [0.0, 0.0], "sensors.body.pitch_bias_rad": 0.0,
           "sensors.joint.rate_bias_rad_s": 0.0, "sensors.body.pitch_rate_bias_rad_s": 0.0}
IDEAL = NO_BIAS | {
    "sensors.joint.angle_noise_rad": 0.0, "sensors.joint.rate_noise_rad_s": 0.0,
    "sensors.joint.angle_resolution_rad": 0.0, "sensors.pressure.noise_pa": 0.0,
    "sensors.pressure.resolution_bits": 0, "sensors.body.pitch_noise_rad": 0.0,
    "sensors.body.pitch_rate_noise_rad_s": 0.0, "sensors.body.speed_noise_m_s": 0.0}
SENSORS = {"ideal": IDEAL, "realistic without biases": NO_BIAS, "realistic": {}}


def world_error_mm(name: str, overrides: dict) -> tuple[float, float, float]:
    metrics = compute_metrics(simulate(load_scenario(name, overrides=overrides)))
    return (1e3 * metrics["world_error_max_m"], 1e3 * metrics["world_error_rms_m"],
            metrics["rollouts_mean"])


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    print("| scenario | sensors | compensation off (max / RMS mm, rollouts per solve) | on |")
    print("|---|---|---|---|")
    for name in ("stationary", "trench"):
        for label, sensors in SENSORS.items():
            cells = []
            for compensate in (False, True):
                overrides = DELAYS | sensors | {"delays.compensate": compensate,
                                                "duration_s": args.duration}
                cells.append("{:.2f} / {:.2f} ({:.1f})".format(*world_error_mm(name, overrides)))
            print(f"| {name} | {label} | {cells[0]} | {cells[1]} |", flush=True)
