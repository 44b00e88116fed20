"""Shipped scenarios and what a run leaves on disk.

A run's folder holds everything needed to know what made it: ``scenario.yaml`` (every field the
run used, machine parameters included, written by `dump_scenario`), ``timeseries.npz`` (every
logged signal, raw SI units) and ``summary.json`` (timing and headline metrics). Figures and the
Meshcat recording go next to them (see `run_to_folder`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import metadata, resources
from pathlib import Path

import numpy as np

from dozer_drake.scenario import Scenario, dump_scenario, load_scenario
from dozer_drake.simulation import SimulationResult, simulate

TIMESERIES_COLUMNS = {
    "time": ["t_s"],
    "joint_state": ["theta1_rad", "theta1_dot_rad_s"],
    "joint_reference": ["theta1_ref_rad", "theta1_ref_dot_rad_s"],
    "pressures": ["p_a_pa", "p_b_pa"],
    "piston": ["x_m", "x_dot_m_s"],
    "spool": ["x_v", "x_v_dot_1_s"],
    "command": ["u"],
    "body_pose": ["x_m", "z_m", "pitch_rad"],
    "edge_position": ["x_m", "z_m"],
}
"""Column names (with units) of each array in timeseries.npz, rows being samples."""


def shipped_scenario_names() -> list[str]:
    """Names of the scenarios shipped in dozer_drake/scenarios/ (file names without .yaml)."""
    folder = resources.files("dozer_drake") / "scenarios"
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def shipped_scenario_path(name: str) -> str:
    """Path of the shipped scenario file `name` (with or without .yaml)."""
    stem = name[: -len(".yaml")] if name.endswith(".yaml") else name
    path = resources.files("dozer_drake") / "scenarios" / f"{stem}.yaml"
    if not path.is_file():
        raise ValueError(f"{name!r} is neither a scenario file nor a shipped scenario: shipped are "
                         f"{', '.join(shipped_scenario_names())}")
    return str(path)


def resolve_scenario(name_or_path: str) -> Scenario:
    """Loads a scenario from a YAML file path, or else by its shipped name (see
    `shipped_scenario_names`)."""
    path = Path(name_or_path)
    if path.is_file():
        return load_scenario(filename=str(path))
    if len(path.parts) > 1:
        raise FileNotFoundError(f"scenario file {name_or_path!r} does not exist")
    return load_scenario(filename=shipped_scenario_path(name_or_path))


def joint_error(result: SimulationResult) -> np.ndarray:
    """Joint 1 tracking error theta1_ref - theta1 (rad) at each logged sample."""
    logs = result.logs
    return logs["joint_reference"][:, 0] - logs["joint_state"][:, 0]


def _range(values: np.ndarray) -> list[float]:
    return [float(np.min(values)), float(np.max(values))]


def run_summary(result: SimulationResult) -> dict:
    """Timing of the run and its headline metrics, JSON-ready."""
    scenario, logs = result.scenario, result.logs
    error = joint_error(result)
    pressures_mpa = logs["pressures"] / 1e6
    command = logs["command"][:, 0]
    cylinder = scenario.plant.cylinder
    wall = result.wall_time_s
    return {
        "scenario": scenario.name,
        "scenario_file": "scenario.yaml",
        "drake_version": _drake_version(),
        "sim_duration_s": scenario.duration_s,
        "wall_time_s": wall,
        "realtime_factor": scenario.duration_s / wall if wall > 0 else math.inf,
        "integrator": scenario.simulator.integration_scheme,
        "integrator_steps": result.integrator_steps,
        "log_samples": int(logs["time"].size),
        "max_abs_joint_error_rad": float(np.max(np.abs(error))),
        "rms_joint_error_rad": float(np.sqrt(np.mean(error**2))),
        "pressure_a_range_mpa": _range(pressures_mpa[:, 0]),
        "pressure_b_range_mpa": _range(pressures_mpa[:, 1]),
        "supply_return_relief_mpa": [cylinder.supply_pressure_pa / 1e6,
                                     cylinder.return_pressure_pa / 1e6,
                                     cylinder.relief_pressure_pa / 1e6],
        "max_abs_command": float(np.max(np.abs(command))),
        "command_saturated_fraction": float(np.mean(np.abs(command) >= 1.0 - 1e-9)),
        "piston_range_m": _range(logs["piston"][:, 0]),
        "edge_elevation_range_m": _range(logs["edge_position"][:, 1]),
        "timeseries_columns": TIMESERIES_COLUMNS,
    }


def _drake_version() -> str:
    try:
        return metadata.version("drake")
    except metadata.PackageNotFoundError:
        return "unknown"


def write_run_outputs(result: SimulationResult, out_dir: str | Path) -> dict[str, Path]:
    """Writes scenario.yaml, timeseries.npz and summary.json into out_dir (created if needed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"scenario": out / "scenario.yaml", "timeseries": out / "timeseries.npz",
             "summary": out / "summary.json"}
    paths["scenario"].write_text(dump_scenario(result.scenario))
    np.savez_compressed(paths["timeseries"], **result.logs)
    paths["summary"].write_text(json.dumps(run_summary(result), indent=2) + "\n")
    return paths


@dataclass
class RunFolder:
    """What `run_to_folder` did: the result and every file it wrote."""

    result: SimulationResult
    out_dir: Path
    files: list[Path] = field(default_factory=list)

    def report(self) -> str:
        """A few lines for a script to print."""
        summary = run_summary(self.result)
        lines = [
            f"scenario {summary['scenario']}: {summary['sim_duration_s']:g} s simulated in "
            f"{summary['wall_time_s']:.2f} s wall (x{summary['realtime_factor']:.2f} realtime, "
            f"{summary['integrator_steps']} {summary['integrator']} steps)",
            f"  joint 1 error: max {summary['max_abs_joint_error_rad'] * 1e3:.1f} mrad, "
            f"rms {summary['rms_joint_error_rad'] * 1e3:.1f} mrad; max |u| "
            f"{summary['max_abs_command']:.2f}",
            f"  pressures (MPa): p_a {summary['pressure_a_range_mpa'][0]:.2f}.."
            f"{summary['pressure_a_range_mpa'][1]:.2f}, p_b "
            f"{summary['pressure_b_range_mpa'][0]:.2f}..{summary['pressure_b_range_mpa'][1]:.2f}",
            f"outputs in {self.out_dir}/:",
        ]
        lines += [f"  {path.name}" for path in self.files]
        return "\n".join(lines)


def run_to_folder(name_or_path: str, out_dir: str | Path | None = None,
                  use_meshcat: bool = False) -> RunFolder:
    """Simulates a scenario (shipped name or YAML path) and writes its outputs, figures and, with
    use_meshcat, a Meshcat recording (meshcat.html) showing the ground and the blade edge's world
    path. out_dir defaults to out/<scenario name>."""
    from dozer_drake import plotting, visualization

    scenario = resolve_scenario(name_or_path)
    out = Path(out_dir) if out_dir is not None else Path("out") / scenario.name
    meshcat = None
    if use_meshcat:
        meshcat = visualization.start_meshcat()
        visualization.draw_ground(meshcat, visualization.travel_x_range(scenario))
    result = simulate(scenario, meshcat)
    files = list(write_run_outputs(result, out).values())
    files += plotting.plot_plant_run(result, out)
    if meshcat is not None:
        visualization.draw_run_paths(meshcat, result)
        files.append(visualization.save_recording_html(meshcat, out / "meshcat.html"))
    return RunFolder(result, out, files)
