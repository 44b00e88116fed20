"""What a run leaves on disk.

A run's folder holds everything needed to know what made it: ``scenario.yaml`` (every field the
run used, machine parameters and command-line overrides included, written by `dump_scenario`),
``metrics.json`` (tracking, solve-time and timing metrics, see dozer_drake.analysis.metrics),
``timeseries.npz`` and ``timeseries.csv`` (every logged signal in raw SI units, plus the world
and joint errors), and for NMPC runs ``solves.csv`` (one row per solve). Figures and the Meshcat
recording go next to them (see `run_to_folder`).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load
from pydrake.geometry import Meshcat

from dozer_drake.analysis import metrics
from dozer_drake.control.records import FIELD_NAMES as SOLVE_COLUMNS
from dozer_drake.loading import load_scenario, with_solver
from dozer_drake.scenario import Scenario, dump_scenario
from dozer_drake.simulation import ProgressCallback, SimulationResult, simulate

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
    "edge_force": ["f_x_n", "f_z_n"],
    "reference_now": ["theta1_ref_rad", "desired_edge_z_m"],
    "preview": ["theta1_ref_k_rad"],
    "world_desired_z": ["m"],
    "world_error": ["m"],
    "joint_error": ["rad"],
}
"""Column names (with units) of each array in timeseries.npz, rows being samples. `preview`
has one column per step k = 1..Np of the horizon. The last three are derived (see
dozer_drake.analysis.metrics): the desired world elevation of the edge, the world error edge_z -
desired, and the joint error theta1 - theta1_ref."""


def timeseries(result: SimulationResult) -> dict[str, np.ndarray]:
    """The logged signals and the derived errors, as written to timeseries.npz."""
    series = dict(result.logs)
    series["world_desired_z"] = result.desired_elevation_m[:, None]
    series["world_error"] = result.world_error_m[:, None]
    series["joint_error"] = result.joint_error_rad[:, None]
    return series


DERIVED_SERIES = ("world_desired_z", "world_error", "joint_error")


def _csv_columns(name: str, width: int) -> list[str]:
    """CSV headers of one series: "t_s", "signal.column_unit", or "derived_unit"."""
    if name == "preview":
        return [f"preview.theta1_ref_k{k}_rad" for k in range(1, width + 1)]
    names = TIMESERIES_COLUMNS.get(name, [])
    if len(names) != width:
        names = [str(i) for i in range(width)]
    if name == "time":
        return names
    separator = "_" if name in DERIVED_SERIES else "."
    return [f"{name}{separator}{column}" for column in names]


def write_timeseries_csv(series: dict[str, np.ndarray], path: Path) -> Path:
    """One row per logged sample, one column per channel ("signal.column_unit")."""
    names = ["time"] + [name for name in series if name != "time"]
    columns, header = [], []
    for name in names:
        values = np.asarray(series[name], dtype=float)
        values = values[:, None] if values.ndim == 1 else values
        columns.append(values)
        header += _csv_columns(name, values.shape[1])
    np.savetxt(path, np.hstack(columns), delimiter=",", header=",".join(header), comments="",
               fmt="%.9g")
    return path




def write_solves_csv(result: SimulationResult, path: Path) -> Path:
    """One row per NMPC solve: the fields of control.records.SolveRecord."""
    with open(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(SOLVE_COLUMNS)
        for record in result.solve_log.records:
            writer.writerow([getattr(record, name) for name in SOLVE_COLUMNS])
    return path


def write_run_outputs(result: SimulationResult, out_dir: str | Path,
                      run_metrics: dict | None = None) -> dict[str, Path]:
    """Writes scenario.yaml, metrics.json (run_metrics, computed if not given), timeseries.npz,
    timeseries.csv and (NMPC) solves.csv into out_dir (created if needed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"scenario": out / "scenario.yaml", "metrics": out / "metrics.json",
             "timeseries": out / "timeseries.npz", "timeseries_csv": out / "timeseries.csv"}
    scenario_yaml = dump_scenario(result.scenario)
    paths["scenario"].write_text(scenario_yaml)
    if run_metrics is None:
        run_metrics = metrics.compute_metrics(result)
    run_metrics = run_metrics | {
        "scenario_file": "scenario.yaml",
        "timeseries_columns": TIMESERIES_COLUMNS,
        "scenario_used": yaml_load(data=scenario_yaml),
    }
    paths["metrics"].write_text(json.dumps(run_metrics, indent=2) + "\n")
    series = timeseries(result)
    np.savez_compressed(paths["timeseries"], **series)
    write_timeseries_csv(series, paths["timeseries_csv"])
    if result.solve_log is not None:
        paths["solves"] = write_solves_csv(result, out / "solves.csv")
    return paths


@dataclass
class RunFolder:
    """What `run_to_folder` did: the result, its metrics and every file it wrote."""

    result: SimulationResult
    out_dir: Path
    metrics: dict
    files: list[Path] = field(default_factory=list)

    def report(self) -> str:
        """A few lines for a script to print."""
        m = self.metrics
        lines = metrics.summary_lines(m)
        lines.append(f"  pressures (MPa): p_a {m['pressure_a_range_mpa'][0]:.2f}.."
                     f"{m['pressure_a_range_mpa'][1]:.2f}, p_b {m['pressure_b_range_mpa'][0]:.2f}"
                     f"..{m['pressure_b_range_mpa'][1]:.2f}")
        lines.append(f"outputs in {self.out_dir}/:")
        lines += [f"  {path.name}" for path in self.files]
        return "\n".join(lines)


def run_to_folder(scenario: str | Scenario, out_dir: str | Path | None = None,
                  use_meshcat: bool = False, solver: str | None = None,
                  progress: bool | ProgressCallback = False, meshcat: Meshcat | None = None,
                  realtime_rate: float | None = None) -> RunFolder:
    """Simulates a scenario (a Scenario, shipped name or YAML path; `solver` replaces its
    NMPC solver by that short name, see `loading.with_solver`) and writes its outputs
    (`write_run_outputs`), the figures for its controller (`plotting.plot_run`) and, with
    use_meshcat or a given meshcat, a Meshcat recording (meshcat.html) showing the ground as
    cut, the blade edge's world path and its desired path (`visualization.draw_run`). out_dir
    defaults to out/<scenario name>; progress and realtime_rate (watch the run live in the
    meshcat at that rate) are passed to `simulate`."""
    from dozer_drake.analysis import plotting
    from dozer_drake.analysis import visualization

    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario, solver=solver)
    elif solver is not None:
        scenario = with_solver(scenario, solver)
    out = Path(out_dir) if out_dir is not None else Path("out") / scenario.name
    if meshcat is None and use_meshcat:
        meshcat = visualization.start_meshcat()
    if meshcat is not None:
        visualization.prepare_scene(meshcat, scenario)
    result = simulate(scenario, meshcat, progress=progress, realtime_rate=realtime_rate)
    run_metrics = metrics.compute_metrics(result)
    files = list(write_run_outputs(result, out, run_metrics).values())
    files += plotting.plot_run(result, out)
    if meshcat is not None:
        visualization.draw_run(meshcat, result)
        files.append(visualization.save_recording_html(meshcat, out / "meshcat.html"))
    return RunFolder(result, out, run_metrics, files)
