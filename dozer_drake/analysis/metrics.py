"""Tracking and timing metrics of a run, computed from its SimulationResult (pure functions).

The world-frame error is measured where the MultibodyPlant puts the blade's cutting edge
(logs["edge_position"], from BladeEdgeSensor), against the scenario's desired elevation
(reference.DesiredElevation, rebuilt from scenario.reference) at the current time (time domain)
or at the edge's current world x (space domain). Nothing in it comes from the controller's
model. Signs are actual - desired throughout.
"""

from __future__ import annotations

import math
from importlib import metadata

import numpy as np

from dozer_drake.analysis.estimation import estimation_metrics
from dozer_drake.analysis.faults import fault_metrics
from dozer_drake.build.faults import MONITORED
from dozer_drake.control.backends import counts_iterations, solver_name
from dozer_drake.simulation import SimulationResult

SETTLE_S = 1.0
"""world_error_max_after_1s_m ignores the samples before this time (s)."""

METRIC_NOTES = {
    "flow_gain_estimate_end": "with estimator.flow_gain.enabled: the FlowGainObserver's "
                              "estimate of the plant's valve flow over the model's at the end",
    "fault": "the controller's fault state (FaultSupervisor, logged as 'fault'): kinds flagged "
             "(code(input)), first flagged, time in the safe state (centre commanded), whether "
             "the last sample is fault-free, how long after the fault cleared the world error "
             "last left 2 mm, when the valve driver centred a command the controller still "
             "sent, the deepest world error below the design, the outcome named; s, m",
    "world_error": "edge_z - desired, edge from the MultibodyPlant's blade-edge frame "
                   "(BladeEdgeSensor), desired from scenario.reference at t (time domain) or "
                   "at the edge's world x (space domain); m",
    "joint_error": "theta1 - theta1_ref now (NMPC: previewer's reference_now for the measured "
                   "body pose; test law: joint_reference); rad",
    "solve_ms": "wall time of each NMPC solve, set-up and preconditioner included, the cold "
                "first solve too; ms",
    "rollouts_mean": "mean number of prediction-model rollouts (cost and gradient at distinct "
                     "points, the warm start's included) per solve: the effort of the Drake "
                     "solvers and RTI, which call the model for every evaluation; None for the "
                     "CasADi and acados peers, whose model runs inside the solver",
    "solver_iterations_mean": "mean number of the solver's own iterations per solve, where it "
                              "reports them (the CasADi and acados peers); None "
                              "for SNOPT and IPOPT through Drake, which report no count",
    "solver_inexact": "solves stopped by the iteration limit whose feasible, improved plan was "
                      "applied",
    "solver_failures": "solves whose result was not used (solver failure, non-finite "
                       "solution or exception): the shifted previous plan was applied",
    "solver_options": "every option the NMPC's solver was given (Drake SolverOptions by "
                      "solver, or the CasADi peer's nlpsol options)",
    "rollout_us_median": "median over the solves of model_ms / cost_evaluations: the wall "
                         "time of one prediction-model rollout with its sensitivities (us; "
                         "Drake solvers only)",
    "model_time_share": "share of the NMPC's solve time spent in the prediction model's "
                        "rollouts (values and sensitivities); the rest is the solver, Drake's "
                        "MathematicalProgram and the Python callbacks",
    "joint_constrained_solves": "solves that solved the program with the joint-range "
                                "constraint (nmpc.problem.joint_range_constraint)",
    "deadline_misses": "solves that returned later than nmpc.timing.deadline_ms after they "
                       "started (wall_ms > deadline_ms); deadline_overshoot_max_ms is "
                       "max(wall_ms - deadline_ms), negative when every solve kept it",
    "deadline_stops": "solves stopped at the deadline (they returned within it and applied "
                      "their best feasible plan, or the shifted plan: see solver_failures)",
    "preparation_ms": "solver !Rti with its preparation: wall time of the preparation "
                      "phase run after each command (the next solve's linearisation at the "
                      "predicted state): it delays no command, solve_ms (the feedback phase) "
                      "does; prepared_solves counts the solves whose feedback used one; ms",
    "solver_ms": "the solver's own time per solve as it reports it (acados's time_tot; its "
                 "feedback phase with acados-rti), median; preparation_solver_ms_median the "
                 "same for acados's preparation phase; None where the solver reports none: "
                 "solve_ms - solver_ms is the interface around the solver; ms",
    "delay_ms": "computation delay applied in the simulation: from a solve's start to the "
                "instant its command acts (nmpc.timing.command_timing; 0 for 'start')",
    "realtime_factor": "simulated s per wall s (> 1: faster than real time)",
    "world_error_max_last_2s_m": "max |world error| over the run's last 2 s (steady state in "
                                 "the shipped scenarios); m",
    "preview_error": "previewer's predicted body pose for t + Np Ts minus the plant's body pose "
                     "then (z in m, pitch in rad)",
    "reference_mismatch_max_m": "max |desired recomputed here - desired logged by the "
                                "previewer| (NMPC only): 0 in the time domain, small in the "
                                "space domain, where the previewer locates the edge with its "
                                "model's kinematics",
}


def reference_mismatch(result: SimulationResult) -> float | None:
    """max |desired elevation recomputed here - the one the previewer logged| (m), NMPC only."""
    if result.scenario.controller != "nmpc":
        return None
    logged = result.logs["reference_now"][:, 1]
    return float(np.max(np.abs(result.desired_elevation_m - logged)))


def _max_abs(values: np.ndarray) -> float | None:
    return float(np.max(np.abs(values))) if values.size else None


def _rms(values: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(values**2))) if values.size else None


def _range(values: np.ndarray) -> list[float]:
    return [float(np.min(values)), float(np.max(values))]


def _rollout_us_median(log) -> float | None:
    """Median over the solves of their mean rollout time (us); None without rollouts."""
    evaluations = log.array("cost_evaluations")
    timed = (evaluations > 0) & (log.array("model_ms") > 0)
    if not np.any(timed):
        return None
    return float(np.median(1e3 * log.array("model_ms")[timed] / evaluations[timed]))


def solve_metrics(result: SimulationResult) -> dict:
    """NMPC solve statistics; every value None for the test law (or a run without solves)."""
    keys = ("solves", "solve_ms_median", "solve_ms_p95", "solve_ms_p99", "solve_ms_max",
            "solve_ms_mean",
            "rollouts_mean", "rollouts_max", "solver_iterations_mean",
            "solver_failures", "solver_inexact", "solver_statuses", "model_time_share",
            "rollout_us_median",
            "joint_constrained_solves",
            "deadline_ms", "deadline_misses", "deadline_overshoot_max_ms", "deadline_stops",
            "delay_ms_median", "delay_ms_max",
            "preparation_ms_median", "preparation_ms_p99", "preparation_ms_max",
            "preparation_rollouts_mean", "prepared_solves",
            "solver_ms_median", "preparation_solver_ms_median")
    log = result.solve_log
    if log is None or not log.records:
        return dict.fromkeys(keys)
    wall_ms = log.array("wall_ms")
    evaluations = log.array("cost_evaluations")
    # A peer's record counts its solver's iterations (OcpBackend.counts_iterations).
    peer = counts_iterations(result.scenario.nmpc.solver)
    return {
        "solves": len(log.records),
        "solve_ms_median": float(np.median(wall_ms)),
        "solve_ms_p95": float(np.percentile(wall_ms, 95)),
        "solve_ms_p99": float(np.percentile(wall_ms, 99)),
        "solve_ms_max": float(np.max(wall_ms)),
        "solve_ms_mean": float(np.mean(wall_ms)),
        "rollouts_mean": None if peer else float(np.mean(evaluations)),
        "rollouts_max": None if peer else int(np.max(evaluations)),
        "solver_iterations_mean": float(np.mean(evaluations)) if peer else None,
        "solver_failures": int(log.failures),
        "solver_inexact": int(log.inexact),
        "solver_statuses": log.statuses(),
        "model_time_share": float(np.sum(log.array("model_ms")) / np.sum(wall_ms)),
        "rollout_us_median": None if peer else _rollout_us_median(log),
        "joint_constrained_solves": int(np.sum(log.array("joint_constrained"))),
        **deadline_metrics(log, result.scenario.nmpc.timing.deadline_s),
        **preparation_metrics(log),
        "solver_ms_median": _reported_median(log.array("solver_ms")),
        "preparation_solver_ms_median": _reported_median(log.array("preparation_solver_ms")),
    }


def _reported_median(values: np.ndarray) -> float | None:
    """The median of the times a solver reported (> 0), None without any (a solver that
    reports none records 0)."""
    reported = values[values > 0]
    return float(np.median(reported)) if reported.size else None


def preparation_metrics(log) -> dict:
    """The real-time iteration's preparation phases (see METRIC_NOTES); None without any."""
    preparation_ms = log.array("preparation_ms")
    if not np.any(preparation_ms > 0):
        return {"preparation_ms_median": None, "preparation_ms_p99": None,
                "preparation_ms_max": None, "preparation_rollouts_mean": None,
                "prepared_solves": 0}
    return {
        "preparation_ms_median": float(np.median(preparation_ms)),
        "preparation_ms_p99": float(np.percentile(preparation_ms, 99)),
        "preparation_ms_max": float(np.max(preparation_ms)),
        "preparation_rollouts_mean": float(np.mean(log.array("preparation_rollouts"))),
        "prepared_solves": int(np.sum(log.array("prepared"))),
    }


def deadline_metrics(log, deadline_s: float) -> dict:
    """How the solves kept Nmpc's deadline (see METRIC_NOTES), and the computation delay the
    simulation applied to their commands."""
    wall_ms, delay_ms = log.array("wall_ms"), log.array("delay_ms")
    deadline_ms = 1e3 * deadline_s
    return {
        "deadline_ms": deadline_ms if math.isfinite(deadline_ms) else None,
        "deadline_misses": int(np.sum(wall_ms > deadline_ms)),
        "deadline_overshoot_max_ms": (float(np.max(wall_ms - deadline_ms))
                                      if math.isfinite(deadline_ms) else None),
        "deadline_stops": int(np.sum(log.array("deadline_stop"))),
        "delay_ms_median": float(np.median(delay_ms)),
        "delay_ms_max": float(np.max(delay_ms)),
    }


def preview_pose_errors(result: SimulationResult) -> dict:
    """How well the previewer predicted the body's pose one horizon ahead: the logged
    prediction for t + Np Ts against the plant's body pose at that time (NMPC runs only)."""
    logs, scenario = result.logs, result.scenario
    if "horizon_end_pose" not in logs:
        return {"preview_z_error_max_m": None, "preview_pitch_error_max_rad": None}
    t = logs["time"]
    ahead = t + (scenario.nmpc.problem.prediction_horizon
                 * scenario.nmpc.timing.sample_time_s)
    inside = ahead <= t[-1]
    actual = np.array([np.interp(ahead[inside], t, logs["body_pose"][:, i]) for i in range(3)]).T
    error = logs["horizon_end_pose"][inside] - actual
    return {"preview_z_error_max_m": _max_abs(error[:, 1]),
            "preview_pitch_error_max_rad": _max_abs(error[:, 2])}


def compute_metrics(result: SimulationResult) -> dict:
    """Every metric of the run, JSON-ready (see METRIC_NOTES for definitions)."""
    scenario, logs = result.scenario, result.logs
    t = logs["time"]
    e_world, e_joint = result.world_error_m, result.joint_error_rad
    settled = t >= SETTLE_S
    i_max = int(np.argmax(np.abs(e_world)))
    wall = result.wall_time_s
    cylinder = scenario.plant.cylinder
    command = logs["command"][:, 0]
    nmpc = scenario.controller == "nmpc"
    metrics = {
        "scenario": scenario.name,
        "solver": solver_name(scenario.nmpc.solver) if nmpc else None,
        "solver_options": result.solver_options,
        "controller": scenario.controller,
        "reference_domain": scenario.reference.domain if nmpc else None,
        "world_error_max_m": _max_abs(e_world),
        "world_error_rms_m": _rms(e_world),
        "world_error_max_after_1s_m": _max_abs(e_world[settled]),
        "world_error_max_time_s": float(t[i_max]),
        "world_error_max_last_2s_m": _max_abs(e_world[t >= t[-1] - 2.0]),
        **preview_pose_errors(result),
        "joint_error_max_rad": _max_abs(e_joint),
        "joint_error_rms_rad": _rms(e_joint),
        **solve_metrics(result),
        "sim_duration_s": scenario.duration_s,
        "sim_wall_s": wall,
        "realtime_factor": scenario.duration_s / wall if wall > 0 else math.inf,
        "integrator": scenario.simulator.integration_scheme,
        "integrator_steps": result.integrator_steps,
        "log_samples": int(t.size),
        "reference_mismatch_max_m": reference_mismatch(result),
        "max_abs_command": float(np.max(np.abs(command))),
        "command_saturated_fraction": float(np.mean(np.abs(command) >= 1.0 - 1e-9)),
        "pressure_a_range_mpa": _range(logs["pressures"][:, 0] / 1e6),
        "pressure_b_range_mpa": _range(logs["pressures"][:, 1] / 1e6),
        "supply_return_relief_mpa": [cylinder.supply_pressure_pa / 1e6,
                                     cylinder.return_pressure_pa / 1e6,
                                     cylinder.relief_pressure_pa / 1e6],
        "piston_range_m": _range(logs["piston"][:, 0]),
        "edge_elevation_range_m": _range(logs["edge_position"][:, 1]),
        "drake_version": drake_version(),
        "notes": METRIC_NOTES,
        **estimation_metrics(result),
    }
    if "fault" in logs:  # a test law's over LCM stays in its controller process
        metrics |= fault_metrics(t, logs["fault"], e_world, command,
                                 logs["driver_command"][:, 0] if "driver_command" in logs
                                 else None, list(MONITORED),
                                 logs["driver_plan_element"][:, 0]
                                 if "driver_plan_element" in logs else None)
    if "flow_gain_estimate" in logs:
        metrics["flow_gain_estimate_end"] = float(logs["flow_gain_estimate"][-1, 0])
    return metrics


def drake_version() -> str:
    try:
        return metadata.version("drake")
    except metadata.PackageNotFoundError:
        return "unknown"


def summary_lines(metrics: dict) -> list[str]:
    """A few human-readable lines of the headline metrics."""
    m = metrics
    solver = f" ({m['solver']})" if m["solver"] else ""
    lines = [
        f"scenario {m['scenario']}{solver}: {m['sim_duration_s']:g} s simulated in "
        f"{m['sim_wall_s']:.1f} s wall (realtime factor {m['realtime_factor']:.3g}, "
        f"{m['integrator_steps']} {m['integrator']} steps)",
        f"  world edge elevation error: max {1e3 * m['world_error_max_m']:.2f} mm "
        f"(at t = {m['world_error_max_time_s']:.2f} s), rms {1e3 * m['world_error_rms_m']:.2f} "
        f"mm, max after {SETTLE_S:g} s {1e3 * (m['world_error_max_after_1s_m'] or 0.0):.2f} mm",
        f"  joint 1 error: max {1e3 * m['joint_error_max_rad']:.2f} mrad, rms "
        f"{1e3 * m['joint_error_rms_rad']:.2f} mrad; max |u| {m['max_abs_command']:.2f}",
    ]
    if m["solves"]:
        lines.append(
            f"  NMPC solves: {m['solves']}, wall ms median {m['solve_ms_median']:.1f} / p95 "
            f"{m['solve_ms_p95']:.1f} / max {m['solve_ms_max']:.1f}; "
            + (f"rollouts per solve {m['rollouts_mean']:.1f}" if m["rollouts_mean"] is not None
               else f"solver iterations per solve {m['solver_iterations_mean']:.1f}")
            + f"; failures {m['solver_failures']}; deadline "
            f"{m['deadline_ms'] or math.inf:g} ms: {m['deadline_misses']} missed, "
            f"{m['deadline_stops']} stopped there; delay applied median "
            f"{m['delay_ms_median']:.1f} ms")
        if m.get("preparation_ms_median") is not None:
            lines.append(
                f"  RTI preparation (after each command): median "
                f"{m['preparation_ms_median']:.2f} / p99 {m['preparation_ms_p99']:.2f} ms, "
                f"{m['preparation_rollouts_mean']:.1f} rollouts; {m['prepared_solves']} solves "
                "fed back from a prepared linearisation")
    return lines
