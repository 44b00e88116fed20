"""Running a scenario: build, initialise, simulate, and collect the logs."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import TextIO

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from dozer_drake.build.diagram import (
    SOLVE_LOG,
    build_diagram,
    find_system,
    logged_outputs,
    set_initial_state,
)
from dozer_drake.build.scenario_physics import desired_elevation
from dozer_drake.control.records import SolveLog
from dozer_drake.model import kinematics
from dozer_drake.scenario import Scenario
from dozer_drake.systems.terrain import TerrainBodyMotion


@dataclass
class SimulationResult:
    scenario: Scenario
    logs: dict[str, np.ndarray]
    """Per logged signal (see build.diagram.logged_outputs): samples x channels; "time" holds the
    times."""
    wall_time_s: float
    integrator_steps: int
    solve_log: SolveLog | None = None
    """The NMPC's per-solve records (None for the test law)."""
    solver_options: dict | None = None
    """Every option the NMPC's solver was given (None for the test law)."""
    final_ground_m: np.ndarray | None = None
    """Terrain runs: the ground heights on the terrain's grid at the end, as the blade cut them
    (TerrainBodyMotion's state; None without terrain)."""

    # Series derived from the logs, each computed once (metrics, outputs, plots and Meshcat
    # all read them). Signs are actual - desired.
    @cached_property
    def desired_elevation_m(self) -> np.ndarray:
        """Desired world elevation of the edge at each logged sample (m).

        NMPC: scenario.reference at t (time domain) or at the plant's edge x (space domain).
        Test law: the elevation its joint reference asks for, the forward kinematics of
        theta1_ref with the logged body pose (the test law tracks a joint angle, not
        scenario.reference)."""
        scenario, logs = self.scenario, self.logs
        if scenario.controller == "test_law":
            edge = kinematics.edge_in_world(scenario.plant.arm, logs["body_pose"],
                                            logs["joint_reference"][:, 0])
            return edge[:, 1]
        return desired_elevation(scenario.reference).at_edge(logs["time"],
                                                              logs["edge_position"][:, 0])

    @cached_property
    def world_error_m(self) -> np.ndarray:
        """World-frame elevation error of the plant's blade edge, edge_z - desired (m)."""
        return self.logs["edge_position"][:, 1] - self.desired_elevation_m

    @cached_property
    def joint_reference_rad(self) -> np.ndarray:
        """theta1_ref at each logged sample (rad): the previewer's reference_now (NMPC) or the
        test law's joint reference."""
        if self.scenario.controller == "nmpc":
            return self.logs["reference_now"][:, 0]
        return self.logs["joint_reference"][:, 0]

    @cached_property
    def joint_error_rad(self) -> np.ndarray:
        """Joint 1 error theta1 - theta1_ref (rad) at each logged sample."""
        return self.logs["joint_state"][:, 0] - self.joint_reference_rad


@dataclass
class Progress:
    """Where a running simulation is, as handed to a progress callback."""

    sim_time_s: float
    duration_s: float
    wall_s: float
    """Wall time since the simulation started advancing (s)."""
    solves: int | None
    """NMPC solves so far (None for the test law)."""
    median_solve_ms: float | None
    """Median wall time of those solves (ms); None without solves."""
    done: bool = False
    """True for the last call, once the simulation has reached duration_s."""

    def line(self) -> str:
        text = (f"t = {self.sim_time_s:6.2f} / {self.duration_s:g} s   wall {self.wall_s:7.1f} s")
        if self.solves is not None:
            text += f"   solves {self.solves:5d}"
            if self.median_solve_ms is not None:
                text += f"   median solve {self.median_solve_ms:7.1f} ms"
        return text


ProgressCallback = Callable[[Progress], None]


def print_progress(stream: TextIO | None = None) -> ProgressCallback:
    """A progress callback that prints `Progress.line()`: one line rewritten in place on a
    terminal, one line per call otherwise (logs, pipes)."""

    def report(progress: Progress) -> None:
        out = stream if stream is not None else sys.stdout
        if out.isatty():
            out.write("\r\033[K" + progress.line() + ("\n" if progress.done else ""))
        else:
            out.write(progress.line() + "\n")
        out.flush()

    return report


def simulate(scenario: Scenario, meshcat: Meshcat | None = None,
             progress: bool | ProgressCallback = False,
             progress_interval_s: float = 0.5,
             realtime_rate: float | None = None) -> SimulationResult:
    """Builds the scenario's diagram, simulates it for scenario.duration_s and collects the logs.

    progress: False (quiet), True (print a line to stdout every progress_interval_s of simulated
    time, see `print_progress`) or a callback taking a `Progress`. Progress is reported from a
    simulator monitor, so it leaves the integration (steps, events, logs) unchanged.
    realtime_rate: the simulator's target realtime rate (1: simulated time no faster than wall
    time), for watching the run live in Meshcat, whose view is then updated while recording;
    None runs as fast as it can. It slows the run but leaves its results unchanged.
    """
    diagram = build_diagram(scenario, meshcat)
    simulator = Simulator(diagram)
    ApplySimulatorConfig(scenario.simulator, simulator)
    if realtime_rate is not None:
        simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    set_initial_state(diagram, context, scenario)
    visualizer = find_system(diagram, "machine/meshcat_visualizer") if meshcat else None
    if visualizer is not None:
        visualizer.StartRecording(set_transforms_while_recording=realtime_rate is not None)
    nmpc = scenario.controller == "nmpc"
    report = print_progress() if progress is True else (progress or None)

    def solve_log() -> SolveLog:
        controller = find_system(diagram, "controller")
        latest = controller.GetOutputPort("solve_record").Eval(
            controller.GetMyContextFromRoot(context))
        return SolveLog.from_vector_log(find_system(diagram, SOLVE_LOG).FindLog(context), latest)

    def snapshot(t: float, done: bool = False) -> Progress:
        solves, median = None, None
        if nmpc:
            log = solve_log()
            solves = len(log)
            median = float(np.median(log.array("wall_ms"))) if solves else None
        return Progress(t, scenario.duration_s, time.perf_counter() - start, solves, median,
                        done)

    if report is not None:
        next_report = [progress_interval_s]

        def monitor(root_context):
            t = root_context.get_time()
            if t >= next_report[0] and t < scenario.duration_s:
                report(snapshot(t))
                next_report[0] = progress_interval_s * (np.floor(t / progress_interval_s) + 1)

        simulator.set_monitor(monitor)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(scenario.duration_s)
    wall = time.perf_counter() - start
    if report is not None:
        report(snapshot(context.get_time(), done=True))
    if visualizer is not None:
        visualizer.StopRecording()
        visualizer.PublishRecording()
    logs = {}
    for name in logged_outputs(scenario):
        log = find_system(diagram, f"log_{name}").FindLog(context)
        logs[name] = log.data().T.copy()
        logs.setdefault("time", log.sample_times().copy())
    steps = simulator.get_integrator().get_num_steps_taken()
    source = find_system(diagram, "machine/body_motion")
    final_ground = (source.heights(source.GetMyContextFromRoot(context))
                    if isinstance(source, TerrainBodyMotion) else None)
    if not nmpc:
        return SimulationResult(scenario, logs, wall, steps, final_ground_m=final_ground)
    options = find_system(diagram, "controller/nmpc").solver_options()
    return SimulationResult(scenario, logs, wall, steps, solve_log(), options, final_ground)
