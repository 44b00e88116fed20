"""The state estimator's side of a run (pure functions of a SimulationResult with the EKF's
logs, `Scenario.sensing.estimator: ekf`): the world error split in two, the pitch offset's
convergence and the estimate's consistency (fig_estimation.png: analysis.plotting).

Split: with the true body pose P and joint angle theta, and theta_ref the previewer's reference
computed from the estimate (reference_now),

    world error = [z_edge(P, theta) - z_edge(P, theta_ref)] + [z_edge(P, theta_ref) - desired]
                   control's own share                       what the estimate costs

and, apart, the estimation error: the edge elevation from the estimate (z, pitch, theta1 of the
EKF, x as read) minus the true one at the estimate's time stamp (measurement_age_s earlier).
"""

from __future__ import annotations

import numpy as np

from dozer_drake.build.scenario_physics import controller_params
from dozer_drake.model import ekf, kinematics
from dozer_drake.simulation import SimulationResult

NOTES = {
    "estimation_error": "edge z from the EKF's estimate (its z, pitch, theta1; body x as read) "
                        "minus the true edge z at the estimate's time stamp "
                        "(measurement_age_s before the log time); m",
    "control_share": "true edge z minus the edge z the previewer's reference theta1_ref "
                     "(computed from the estimate) would give on the true body: the world "
                     "error without what the estimate costs; m",
    "estimate_share": "world error minus control_share: edge z at theta1_ref on the true body "
                      "minus the desired elevation; m",
    "pitch_offset": "the EKF's IMU pitch offset at the end, its error against the plant's "
                    "sensors.body.pitch_bias_rad and its standard deviation; halving_s: first "
                    "time its standard deviation is half its prior (None: never)",
    "nees_inside_95": "fraction of samples whose NEES over [z, pitch, pitch_offset, theta1, "
                      "theta1_dot] lies in the two-sided 95 % chi-square band of 5 degrees of "
                      "freedom (0.95 when the covariance is right)",
}
_SUBSET = [ekf.Z, ekf.PITCH, ekf.OFFSET, ekf.THETA, ekf.THETA_DOT]


def _delayed(t: np.ndarray, values: np.ndarray, age: float) -> np.ndarray:
    """values (rows at t) at t - age, linear between samples (held at the start)."""
    values = np.asarray(values, dtype=float)
    columns = values if values.ndim > 1 else values[:, None]
    out = np.column_stack([np.interp(t - age, t, c) for c in columns.T])
    return out if values.ndim > 1 else out[:, 0]


def estimation_series(result: SimulationResult) -> dict[str, np.ndarray] | None:
    """Per log sample: estimation_error, control_share, estimate_share (m), the estimate's
    errors against the truth at its stamp (z, pitch, offset), their standard deviations and
    the subset NEES. None without the EKF's logs."""
    logs, scenario = result.logs, result.scenario
    if "estimate" not in logs:
        return None
    t, age = logs["time"], scenario.measurement_age_s()
    arm = controller_params(scenario).arm
    estimate = logs["estimate"]
    covariance = logs["estimate_covariance"].reshape(-1, ekf.N, ekf.N)
    pose_then = _delayed(t, logs["body_pose"], age)
    joint_then = _delayed(t, logs["joint_state"], age)
    estimated_pose = np.column_stack([pose_then[:, 0], estimate[:, ekf.Z],
                                      estimate[:, ekf.PITCH]])
    edge_estimated = kinematics.edge_in_world(arm, estimated_pose, estimate[:, ekf.THETA])[:, 1]
    edge_then = kinematics.edge_in_world(scenario.plant.arm, pose_then, joint_then[:, 0])[:, 1]
    plant_arm = scenario.plant.arm
    theta_ref = logs["reference_now"][:, 0]
    edge_at_ref = kinematics.edge_in_world(plant_arm, logs["body_pose"], theta_ref)[:, 1]
    control = logs["edge_position"][:, 1] - edge_at_ref
    truth = np.zeros_like(estimate)
    truth[:, ekf.Z], truth[:, ekf.PITCH] = pose_then[:, 1], pose_then[:, 2]
    truth[:, ekf.OFFSET] = scenario.sensors.body.pitch_bias_rad
    if scenario.sensing.reads_acceleration():
        truth[:, ekf.ACCELERATION_BIAS] = scenario.sensing.accelerometer.bias_m_s2
    truth[:, ekf.THETA], truth[:, ekf.THETA_DOT] = joint_then[:, 0], joint_then[:, 1]
    error = estimate - truth
    sub = error[:, _SUBSET]
    block = covariance[:, _SUBSET][:, :, _SUBSET]
    nees = np.einsum("ki,ki->k", sub, np.linalg.solve(block, sub[:, :, None])[:, :, 0])
    sigma = np.sqrt(np.maximum(np.diagonal(covariance, axis1=1, axis2=2), 0.0))
    return {"time": t, "estimation_error": edge_estimated - edge_then, "control_share": control,
            "estimate_share": result.world_error_m - control, "error": error, "sigma": sigma,
            "nees": nees, "valid": t >= age}


def estimation_metrics(result: SimulationResult) -> dict:
    """metrics.json keys of the estimator (see NOTES); {} without the EKF."""
    series = estimation_series(result)
    if series is None:
        return {}
    valid = series["valid"]
    t, sigma = series["time"], series["sigma"][:, ekf.OFFSET]
    halved = np.nonzero(sigma <= 0.5 * result.scenario.sensing.ekf.pitch_offset_prior_rad)[0]
    low, high = ekf.chi_square_quantile(0.025, 5), ekf.chi_square_quantile(0.975, 5)
    nees = series["nees"][valid]

    def peak(name):
        return float(np.max(np.abs(series[name][valid])))

    def rms(name):
        return float(np.sqrt(np.mean(series[name][valid] ** 2)))

    return {"estimation_error_max_m": peak("estimation_error"),
            "estimation_error_rms_m": rms("estimation_error"),
            "control_share_max_m": peak("control_share"),
            "control_share_rms_m": rms("control_share"),
            "estimate_share_max_m": peak("estimate_share"),
            "pitch_offset_estimate_end_rad": float(result.logs["estimate"][-1, ekf.OFFSET]),
            "pitch_offset_error_end_rad": float(series["error"][-1, ekf.OFFSET]),
            "pitch_offset_sigma_end_rad": float(sigma[-1]),
            "pitch_offset_halving_s": float(t[halved[0]]) if halved.size else None,
            "nees_inside_95": float(np.mean((nees >= low) & (nees <= high))),
            "estimation_notes": NOTES}
