"""Running a scenario: build, initialise, simulate, and collect the logs."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from dozer_drake.diagram import build_diagram, logged_outputs, set_initial_state
from dozer_drake.nmpc import SolveLog
from dozer_drake.scenario import Scenario


@dataclass
class SimulationResult:
    scenario: Scenario
    logs: dict[str, np.ndarray]
    """Per logged signal (see diagram.logged_outputs): samples x channels; "time" holds the
    times."""
    wall_time_s: float
    integrator_steps: int
    solve_log: SolveLog | None = None
    """The NMPC's per-solve records (None for the test law)."""


def simulate(scenario: Scenario, meshcat: Meshcat | None = None) -> SimulationResult:
    diagram = build_diagram(scenario, meshcat)
    simulator = Simulator(diagram)
    ApplySimulatorConfig(scenario.simulator, simulator)
    context = simulator.get_mutable_context()
    set_initial_state(diagram, context, scenario)
    visualizer = diagram.GetSubsystemByName("meshcat_visualizer") if meshcat else None
    if visualizer is not None:
        visualizer.StartRecording(set_transforms_while_recording=False)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(scenario.duration_s)
    wall = time.perf_counter() - start
    if visualizer is not None:
        visualizer.StopRecording()
        visualizer.PublishRecording()
    logs = {}
    for name in logged_outputs(scenario):
        log = diagram.GetSubsystemByName(f"log_{name}").FindLog(context)
        logs[name] = log.data().T.copy()
        logs.setdefault("time", log.sample_times().copy())
    steps = simulator.get_integrator().get_num_steps_taken()
    solve_log = (diagram.GetSubsystemByName("controller").solve_log
                 if scenario.controller == "nmpc" else None)
    return SimulationResult(scenario, logs, wall, steps, solve_log)
