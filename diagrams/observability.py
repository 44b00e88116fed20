"""How fast the EKF can learn the chassis IMU's pitch offset, per sensor suite (issue 20): a
covariance analysis along the ideal run of a scenario (the body on its prescribed path, the
blade edge exactly on its reference), with the filter's model from the `sensing` study's
settings. Noise-free readings of that trajectory are fed to `model.ekf.advance`, so the
covariance is the one the filter carries along it: the offset's standard deviation over time
(deg), and when it first falls to half and to a fifth of its prior. A markdown table.

    python diagrams/observability.py [--scenarios stationary trench] [--suites imu_only laser ...]
"""

import argparse
import math

import numpy as np

from dozer_drake.build.estimation import ekf_model
from dozer_drake.build.scenario_physics import body_path, desired_elevation
from dozer_drake.build.world_sensing import laser_plane_elevation
from dozer_drake.loading import load_scenario, load_study
from dozer_drake.model import ekf, kinematics, measurements


def offset_sigma(name: str, suite: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Times (s), the offset's standard deviation (rad) at each, and its prior (rad). A suite
    ending in "@z" also reads the body's elevation (sensing.ekf.reads_body_elevation)."""
    study = load_study("sensing")
    known = suite.endswith("@z")
    suite = suite.removesuffix("@z")
    variant = {"sensing.estimator": "ekf", "sensing.ekf.reads_body_elevation": known}
    variant |= {} if suite == "imu_only" else {"sensing.suite": suite}
    scenario = load_scenario(name, overrides=dict(study.overrides) | variant)
    model, P0 = ekf_model(scenario)
    arm, h = scenario.plant.arm, model.h
    path, desired = body_path(scenario.body_motion), desired_elevation(scenario.reference)
    steps = round(scenario.duration_s / h)
    times = h * np.arange(steps + 1)
    poses = np.array([path.evaluate(t, 0) for t in times])
    rates = np.array([path.evaluate(t, 1) for t in times])
    accelerations = np.array([path.evaluate(t, 2) for t in times])
    theta = np.zeros(steps + 1)
    for k, (t, pose) in enumerate(zip(times, poses)):
        guess = 0.0
        for _ in range(5):  # the edge's x depends on theta1 (space domain)
            edge_x = kinematics.edge_in_world(arm, pose, guess)[0]
            guess = float(kinematics.joint_angle_for_edge_elevation(
                arm, pose, desired.at_edge(t, edge_x)[0])[0])
        theta[k] = guess
    theta_rate = np.gradient(theta, h)
    laser = scenario.sensing.laser
    plane = (laser_plane_elevation(scenario), laser.plane_slope, laser.transmitter_x_m)

    def imu(k):
        return np.array([poses[k, 0], poses[k, 1], poses[k, 2], rates[k, 0], rates[k, 1],
                         rates[k, 2], theta[k], theta_rate[k], accelerations[k, 1]])

    def message(sensor, k):
        if sensor.kind == "laser":
            height = measurements.laser_height(arm, sensor.point, plane, poses[k], theta[k])
            return np.array([k * h, float(height), 1.0])
        position = measurements.antenna_position(arm, sensor.mount, sensor.point, poses[k],
                                                 theta[k])
        return np.concatenate([[k * h], np.tile(np.append(position, 1.0), sensor.antennas)])

    x0 = np.zeros(ekf.N)
    x0[[ekf.Z, ekf.PITCH, ekf.Z_DOT, ekf.PITCH_DOT, ekf.THETA, ekf.THETA_DOT]] = imu(0)[
        [1, 2, 4, 5, 6, 7]]
    memory = ekf.initial_memory(model, 0, x0, P0, imu(0))
    period = round(1.0 / (scenario.sensing.gnss.rate_hz * h))
    held = [np.array([-1.0] + [0.0] * (2 if s.kind == "laser" else 3 * s.antennas))
            for s in model.world]
    sigma = [math.sqrt(P0[ekf.OFFSET, ekf.OFFSET])]
    for k in range(1, steps + 1):
        if k % period == 0:
            held = [message(s, k) for s in model.world]
        memory = ekf.advance(model, memory, imu(k), held)
        sigma.append(math.sqrt(memory.steps[-1].P[ekf.OFFSET, ekf.OFFSET]))
    return times, np.array(sigma), scenario.sensing.ekf.pitch_offset_prior_rad


def first_time(times, sigma, level) -> str:
    below = np.nonzero(sigma <= level)[0]
    return f"{times[below[0]]:.2f}" if below.size else "never"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["stationary", "trench"])
    parser.add_argument("--suites", nargs="+",
                        default=["imu_only", "laser", "gnss_blade", "gnss_cab",
                                 "laser+gnss_cab", "laser@z", "gnss_blade@z", "gnss_cab@z"])
    args = parser.parse_args()
    print("| scenario | suite | offset sigma at 1 / 5 / 10 s (deg) | half the prior at (s) | "
          "a fifth at (s) |")
    print("|---|---|---|---|---|")
    for name in args.scenarios:
        for suite in args.suites:
            times, sigma, prior = offset_sigma(name, suite)
            at = [sigma[min(np.searchsorted(times, s), len(sigma) - 1)] for s in (1, 5, 10)]
            print(f"| {name} | {suite} | "
                  + " / ".join(f"{math.degrees(v):.4f}" for v in at)
                  + f" | {first_time(times, sigma, prior / 2)} | "
                  f"{first_time(times, sigma, prior / 5)} |", flush=True)
